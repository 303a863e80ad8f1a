//! The policy network, its flat `[f32]` form (what snapshots carry) and
//! input normalisation: what acting needs, shared by the learner (which
//! trains these networks) and the actors and evaluator (which run them).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, tanh};
use burn::tensor::{Device, Tensor, TensorData};

/// A ReLU multilayer perceptron with a linear output layer.
#[derive(Module, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    /// `sizes`: input, hidden..., output.
    pub fn new(sizes: &[usize], device: &Device) -> Self {
        let layers = sizes
            .windows(2)
            .map(|w| LinearConfig::new(w[0], w[1]).init(device))
            .collect();
        Mlp { layers }
    }

    /// No layers: a placeholder while a network is moved through an optimiser.
    pub fn empty() -> Self {
        Mlp { layers: Vec::new() }
    }

    pub fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            x = l.forward(x);
            if i != last {
                x = relu(x);
            }
        }
        x
    }
}

/// Identifies a network's shape; snapshots carry it so that a receiver
/// never loads weights into a network of another shape.
pub fn layout_hash(kind: &str, sizes: &[usize]) -> u64 {
    protocol::fnv1a(&format!("{kind}:{sizes:?}"))
}

/// Number of floats in the flat form of an MLP of these sizes.
pub fn n_weights(sizes: &[usize]) -> usize {
    sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
}

struct Collect<'a>(&'a mut Vec<f32>);

impl ModuleVisitor for Collect<'_> {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let data = param.val().into_data();
        self.0
            .extend_from_slice(data.as_slice::<f32>().expect("float parameters are f32"));
    }
}

/// Replaces each parameter with the next floats of `flat`, from `at` on.
pub struct FlatLoader<'a> {
    pub flat: &'a [f32],
    pub at: usize,
}

impl ModuleMapper for FlatLoader<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let flat = self.flat;
        let at = &mut self.at;
        param.map(|t| {
            let shape = t.shape();
            let n = shape.num_elements();
            let data = TensorData::new(flat[*at..*at + n].to_vec(), shape);
            *at += n;
            let device = t.device();
            let fresh = Tensor::<D>::from_data(data, &device);
            if t.is_require_grad() {
                fresh.require_grad()
            } else {
                fresh
            }
        })
    }
}

/// Parameters in visit order (deterministic), as one flat vector.
pub fn to_flat<M: Module>(m: &M, out: &mut Vec<f32>) {
    out.clear();
    m.visit(&mut Collect(out));
}

/// Replaces every parameter with the next floats of `flat`.
pub fn from_flat<M: Module>(m: M, flat: &[f32]) -> M {
    let mut l = FlatLoader { flat, at: 0 };
    let m = m.map(&mut l);
    assert_eq!(l.at, flat.len(), "flat weights do not fit the network");
    m
}

/// Normalises one or more rows in place: `clip((x - mean) / std, ±clip)`.
pub fn normalize_rows(x: &mut [f32], mean: &[f32], std: &[f32], clip: f32) {
    let d = mean.len();
    for row in x.chunks_mut(d) {
        for i in 0..d {
            row[i] = ((row[i] - mean[i]) / std[i]).clamp(-clip, clip);
        }
    }
}

/// How network inputs are normalised: the statistics
/// (`obs_mean | obs_std | goal_mean | goal_std`) and the clip of the result.
#[derive(Debug, Clone, Copy)]
pub struct Norm<'a> {
    pub stats: &'a [f32],
    pub clip: f32,
}

/// Network input rows `observation ‖ goal` for `rows` pairs, normalised
/// with `norm` when given.
pub fn fill_inputs(
    out: &mut Vec<f32>,
    obs: &[f32],
    goal: &[f32],
    norm: Option<Norm>,
    (o, g): (usize, usize),
    rows: usize,
) {
    out.clear();
    for r in 0..rows {
        out.extend_from_slice(&obs[r * o..(r + 1) * o]);
        out.extend_from_slice(&goal[r * g..(r + 1) * g]);
    }
    if let Some(Norm { stats, clip }) = norm {
        let (om, rest) = stats.split_at(o);
        let (os, rest) = rest.split_at(o);
        let (gm, gs) = rest.split_at(g);
        for row in out.chunks_mut(o + g) {
            let (ro, rg) = row.split_at_mut(o);
            normalize_rows(ro, om, os, clip);
            normalize_rows(rg, gm, gs, clip);
        }
    }
}

/// Neutral normaliser statistics (mean 0, std 1): what policy v0 carries.
pub fn identity_norm(obs_dim: usize, goal_dim: usize) -> Vec<f32> {
    let mut norm = vec![0.0; 2 * (obs_dim + goal_dim)];
    norm[obs_dim..2 * obs_dim].fill(1.0);
    norm[2 * obs_dim + goal_dim..].fill(1.0);
    norm
}

/// Layer sizes of an MLP: `input → hidden… → output`.
pub fn mlp_sizes(input: usize, hidden: &[usize], output: usize) -> Vec<usize> {
    let mut s = vec![input];
    s.extend_from_slice(hidden);
    s.push(output);
    s
}

/// What a policy network's outputs mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Head {
    /// One Q value per discrete action (DQN); the policy is the argmax.
    QValues,
    /// `tanh` of the outputs is the action (DDPG actor).
    Tanh,
}

impl Head {
    pub fn name(self) -> &'static str {
        match self {
            Head::QValues => "dqn",
            Head::Tanh => "ddpg-actor",
        }
    }

    /// The head a [`name`](Head::name) stands for.
    pub fn parse(name: &str) -> Option<Head> {
        [Head::QValues, Head::Tanh]
            .into_iter()
            .find(|h| h.name() == name)
    }
}

/// What actors run: the policy network on the inference device, with the
/// normaliser statistics it was trained with.
pub struct PolicyNet {
    pub net: Mlp,
    pub head: Head,
    pub sizes: Vec<usize>,
    pub obs_dim: usize,
    pub goal_dim: usize,
    /// `obs_mean | obs_std | goal_mean | goal_std`.
    pub norm: Vec<f32>,
    /// `Some(clip)`: inputs are normalised, then clipped to ±clip.
    pub norm_clip: Option<f32>,
    device: Device,
    input: Vec<f32>,
}

impl PolicyNet {
    pub fn new(
        (obs_dim, goal_dim): (usize, usize),
        hidden: &[usize],
        n_out: usize,
        head: Head,
        norm_clip: Option<f32>,
        device: Device,
    ) -> Self {
        let sizes = mlp_sizes(obs_dim + goal_dim, hidden, n_out);
        PolicyNet {
            net: Mlp::new(&sizes, &device),
            head,
            sizes,
            obs_dim,
            goal_dim,
            norm: identity_norm(obs_dim, goal_dim),
            norm_clip,
            device,
            input: Vec::new(),
        }
    }

    pub fn layout_hash(&self) -> u64 {
        layout_hash(self.head.name(), &self.sizes)
    }

    pub fn n_weights(&self) -> usize {
        n_weights(&self.sizes)
    }

    pub fn n_out(&self) -> usize {
        *self.sizes.last().expect("sizes has an output")
    }

    /// Loads a snapshot's normaliser statistics and weights.
    pub fn load(&mut self, norm: &[f32], weights: &[f32]) {
        self.norm.copy_from_slice(norm);
        let net = std::mem::replace(&mut self.net, Mlp::empty());
        self.net = from_flat(net, weights);
    }

    /// Network outputs for `rows` (observation, goal) pairs, after the
    /// head's activation (`tanh` for a DDPG actor).
    pub fn forward(&mut self, obs: &[f32], goal: &[f32], rows: usize) -> Vec<f32> {
        let norm = self.norm_clip.map(|clip| Norm {
            stats: &self.norm,
            clip,
        });
        fill_inputs(
            &mut self.input,
            obs,
            goal,
            norm,
            (self.obs_dim, self.goal_dim),
            rows,
        );
        let x = Tensor::<2>::from_data(
            TensorData::new(self.input.clone(), [rows, self.obs_dim + self.goal_dim]),
            &self.device,
        );
        let mut y = self.net.forward(x);
        if self.head == Head::Tanh {
            y = tanh(y);
        }
        y.into_data().try_to_vec::<f32>().expect("f32 output")
    }

    /// Greedy action index per row (Q-value head).
    pub fn greedy(&mut self, obs: &[f32], goal: &[f32], rows: usize) -> Vec<usize> {
        let q = self.forward(obs, goal, rows);
        q.chunks(self.n_out()).map(argmax).collect()
    }
}

/// Index of the largest value (the first of equals): a greedy DQN action.
pub fn argmax(row: &[f32]) -> usize {
    row.iter()
        .enumerate()
        .fold(
            (0, f32::NEG_INFINITY),
            |b, (i, &v)| if v > b.1 { (i, v) } else { b },
        )
        .0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flat_round_trip_keeps_outputs() {
        let dev = Device::flex();
        let sizes = [4, 8, 3];
        let a = Mlp::new(&sizes, &dev);
        let mut flat = Vec::new();
        to_flat(&a, &mut flat);
        assert_eq!(flat.len(), n_weights(&sizes));
        let b = from_flat(Mlp::new(&sizes, &dev), &flat);
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.1f32, -0.2, 0.3, 0.5], [1, 4]), &dev);
        let ya = a
            .forward(x.clone())
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        let yb = b.forward(x).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(ya, yb);
    }

    #[test]
    fn normalisation_clips() {
        let mut x = [10.0, 1.0];
        normalize_rows(&mut x, &[0.0, 1.0], &[1.0, 2.0], 5.0);
        assert_eq!(x, [5.0, 0.0]);
    }
}
