//! What training needs of the networks beyond acting: parameter ids and
//! restoring them, a network's saved training state, Polyak averaging.
//! The networks themselves live in the policy crate.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;
pub use policy::net::*;

struct Ids<'a>(&'a mut Vec<u64>);

impl ModuleVisitor for Ids<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        self.0.push(param.id.val());
    }
}

/// Parameter ids in visit order: the optimiser keys its state by them.
pub fn param_ids<M: Module>(m: &M) -> Vec<u64> {
    let mut ids = Vec::new();
    m.visit(&mut Ids(&mut ids));
    ids
}

struct Restore<'a> {
    load: FlatLoader<'a>,
    ids: &'a [u64],
    k: usize,
}

impl ModuleMapper for Restore<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let id = burn::module::ParamId::from(self.ids[self.k]);
        self.k += 1;
        let loaded = self.load.map_float(param);
        Param::initialized(id, loaded.val())
    }
}

/// Like [`from_flat`], and gives the parameters the saved `ids`, so that
/// an optimiser state saved beside them applies to them again.
pub fn restore_flat<M: Module>(m: M, flat: &[f32], ids: &[u64]) -> M {
    let mut r = Restore {
        load: FlatLoader { flat, at: 0 },
        ids,
        k: 0,
    };
    let m = m.map(&mut r);
    assert_eq!(r.load.at, flat.len(), "flat weights do not fit the network");
    assert_eq!(r.k, ids.len(), "parameter ids do not fit the network");
    m
}

/// One network's training state, as a learner checkpoint holds it.
#[derive(Debug, Clone, PartialEq)]
pub struct NetState {
    pub name: String,
    pub weights: Vec<f32>,
    /// Parameter ids, in the order of `weights`.
    pub ids: Vec<u64>,
    /// The optimiser's state (burn's record bytes), for trained networks.
    pub optim: Option<Vec<u8>>,
}

impl NetState {
    pub fn of<M: Module>(name: &str, m: &M, optim: Option<&burn::optim::ModuleOptimizer>) -> Self {
        let mut weights = Vec::new();
        to_flat(m, &mut weights);
        NetState {
            name: name.to_string(),
            weights,
            ids: param_ids(m),
            optim: optim.map(|o| {
                o.into_bytes()
                    .expect("optimiser state serialises in memory")
                    .to_vec()
            }),
        }
    }
}

/// Finds network `name` among `nets` and checks it fits `like` (same
/// number of weights and parameters).
pub fn take_state<'a, M: Module>(
    nets: &'a [NetState],
    name: &str,
    like: &M,
) -> anyhow::Result<&'a NetState> {
    let s = nets
        .iter()
        .find(|s| s.name == name)
        .ok_or_else(|| anyhow::anyhow!("learner state has no network {name:?}"))?;
    let mut w = Vec::new();
    to_flat(like, &mut w);
    if s.weights.len() != w.len() || s.ids.len() != param_ids(like).len() {
        anyhow::bail!(
            "learner state network {name:?} has {} weights in {} parameters; this run's has {} in {}",
            s.weights.len(),
            s.ids.len(),
            w.len(),
            param_ids(like).len()
        );
    }
    Ok(s)
}

/// An optimiser restored from saved state bytes.
pub fn optim_from(
    fresh: burn::optim::ModuleOptimizer,
    s: &NetState,
) -> anyhow::Result<burn::optim::ModuleOptimizer> {
    match &s.optim {
        Some(b) => fresh
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(b.clone()))
            .map_err(|e| anyhow::anyhow!("optimiser state of {:?}: {e:?}", s.name)),
        None => anyhow::bail!("learner state network {:?} has no optimiser state", s.name),
    }
}

/// Soft target updates, `target ← p · target + (1 − p) · online`, on the
/// flat form (cheap next to an update; done once per cycle).
pub struct Polyak {
    target: Vec<f32>,
    online: Vec<f32>,
}

impl Polyak {
    pub fn new<M: Module>(target: &M) -> Self {
        let mut t = Vec::new();
        to_flat(target, &mut t);
        Polyak {
            target: t,
            online: Vec::new(),
        }
    }

    pub fn step<M: Module, T: Module>(&mut self, online: &M, target: T, p: f32) -> T {
        to_flat(online, &mut self.online);
        for (t, o) in self.target.iter_mut().zip(&self.online) {
            *t = p * *t + (1.0 - p) * o;
        }
        from_flat(target, &self.target)
    }
}
