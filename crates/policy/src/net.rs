//! The policy network, its flat `[f32]` form (what snapshots carry) and
//! input normalisation: what acting needs, shared by the learner (which
//! trains these networks) and the actors and evaluator (which run them).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::{relu, tanh};
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use rand_distr::StandardNormal;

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

/// What a policy network's outputs mean, and so how an action is drawn
/// from them: each algorithm names the head its acting network has, and
/// actors and the evaluator act through it without knowing the algorithm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Head {
    /// One Q value per discrete action (DQN); the policy is the argmax.
    QValues,
    /// `tanh` of the outputs is the action (the deterministic actor of
    /// DDPG and TD3).
    Tanh,
    /// A mean and a log standard deviation per action entry; the action is
    /// `tanh` of a Gaussian sample, or of the mean when acting greedily
    /// (SAC's squashed Gaussian policy).
    SquashedGaussian,
}

/// The squashed Gaussian's log standard deviation is clamped to this range
/// (as Stable-Baselines3 and the SAC authors' code clamp it).
pub const LOG_STD_RANGE: (f32, f32) = (-20.0, 2.0);

/// How an actor departs from its policy's greedy action.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Explore {
    /// Probability of a uniformly random action (DQN: epsilon-greedy).
    pub random_eps: f64,
    /// The deterministic `tanh` head: Gaussian noise of this standard
    /// deviation on each entry, then clipped to [-1, 1].
    pub noise_std: f64,
    /// A stochastic head samples its own distribution (otherwise it acts
    /// with its mean).
    pub sample: bool,
}

impl Explore {
    /// The evaluator's deterministic policy.
    pub const NONE: Explore = Explore {
        random_eps: 0.0,
        noise_std: 0.0,
        sample: false,
    };
}

impl Head {
    /// The name checkpoints and snapshot layouts carry. `ddpg-actor` is the
    /// `tanh` head's name from before TD3 shared it, kept so that every
    /// policy written since reads back.
    pub fn name(self) -> &'static str {
        match self {
            Head::QValues => "dqn",
            Head::Tanh => "ddpg-actor",
            Head::SquashedGaussian => "squashed-gaussian",
        }
    }

    /// The head a [`name`](Head::name) stands for.
    pub fn parse(name: &str) -> Option<Head> {
        [Head::QValues, Head::Tanh, Head::SquashedGaussian]
            .into_iter()
            .find(|h| h.name() == name)
    }

    /// Network outputs per row for `actions` (discrete: how many; continuous:
    /// the action's entries).
    pub fn width(self, actions: usize) -> usize {
        match self {
            Head::SquashedGaussian => 2 * actions,
            Head::QValues | Head::Tanh => actions,
        }
    }

    /// Writes the action for one row of network outputs `out` (as
    /// [`PolicyNet::forward`] returns them) into `action`: the greedy
    /// index, or a continuous action in [-1, 1], explored as `explore` says.
    pub fn act<R: Rng>(self, out: &[f32], explore: Explore, rng: &mut R, action: &mut Vec<f32>) {
        let random = explore.random_eps > 0.0 && rng.random_bool(explore.random_eps);
        action.clear();
        match self {
            Head::QValues => {
                let a = if random {
                    rng.random_range(0..out.len())
                } else {
                    argmax(out)
                };
                action.push(a as f32);
            }
            Head::Tanh => {
                for &u in out {
                    let a = if random {
                        rng.random_range(-1.0..=1.0)
                    } else if explore.noise_std > 0.0 {
                        let z: f64 = rng.sample(StandardNormal);
                        u + (explore.noise_std * z) as f32
                    } else {
                        u
                    };
                    action.push(a.clamp(-1.0, 1.0));
                }
            }
            Head::SquashedGaussian => {
                let (mean, log_std) = out.split_at(out.len() / 2);
                for (&m, &s) in mean.iter().zip(log_std) {
                    let a = if random {
                        rng.random_range(-1.0..=1.0)
                    } else if explore.sample {
                        let z: f32 = rng.sample(StandardNormal);
                        let s = s.clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1);
                        (m + s.exp() * z).tanh()
                    } else {
                        m.tanh()
                    };
                    action.push(a);
                }
            }
        }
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

    fn explore(random_eps: f64, noise_std: f64) -> Explore {
        Explore {
            random_eps,
            noise_std,
            sample: true,
        }
    }

    #[test]
    fn continuous_exploration_stays_in_bounds_and_randomises() {
        use rand::SeedableRng;
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        let greedy = [0.3f32, -0.99, 0.0, 0.5];
        let mut action = Vec::new();
        // Noise only: near the policy's action, inside [-1, 1].
        let mut dev = 0.0;
        for _ in 0..2000 {
            Head::Tanh.act(&greedy, explore(0.0, 0.2), &mut rng, &mut action);
            assert!(action.iter().all(|a| (-1.0..=1.0).contains(a)));
            dev += (action[0] - greedy[0]).abs() as f64;
        }
        let mean_dev = dev / 2000.0;
        assert!(mean_dev > 0.1 && mean_dev < 0.2, "mean |noise| {mean_dev}");
        // Random actions only: spread over the whole box.
        let (mut lo, mut hi) = (1.0f32, -1.0f32);
        for _ in 0..2000 {
            Head::Tanh.act(&greedy, explore(1.0, 0.0), &mut rng, &mut action);
            lo = lo.min(action[1]);
            hi = hi.max(action[1]);
        }
        assert!(lo < -0.95 && hi > 0.95, "random actions span [{lo}, {hi}]");
        // Deterministic: the policy's action itself.
        Head::Tanh.act(&greedy, Explore::NONE, &mut rng, &mut action);
        assert_eq!(action, greedy);
    }

    #[test]
    fn a_squashed_gaussian_samples_around_its_mean_and_acts_with_it_greedily() {
        use rand::SeedableRng;
        let mut rng = rand::rngs::SmallRng::seed_from_u64(7);
        // Means 0.5 and -2, standard deviations e^-1 and e^-30 (clamped to e^-20).
        let out = [0.5f32, -2.0, -1.0, -30.0];
        assert_eq!(Head::SquashedGaussian.width(2), 4);
        let mut action = Vec::new();
        Head::SquashedGaussian.act(&out, Explore::NONE, &mut rng, &mut action);
        assert_eq!(action, vec![0.5f32.tanh(), (-2.0f32).tanh()]);
        let n = 4000;
        let (mut sum, mut sq) = (0.0f64, 0.0f64);
        for _ in 0..n {
            Head::SquashedGaussian.act(&out, explore(0.0, 0.9), &mut rng, &mut action);
            assert!((action[1] - (-2.0f32).tanh()).abs() < 1e-6, "{action:?}");
            let u = (action[0] as f64).atanh();
            sum += u;
            sq += u * u;
        }
        // Before the squash: mean 0.5, std e^-1 (0.368); noise_std is not its.
        let mean = sum / n as f64;
        let std = (sq / n as f64 - mean * mean).sqrt();
        assert!((mean - 0.5).abs() < 0.03, "{mean}");
        assert!((std - (-1.0f64).exp()).abs() < 0.02, "{std}");
    }

    #[test]
    fn q_values_act_greedily_or_at_random() {
        use rand::SeedableRng;
        let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
        let mut action = Vec::new();
        Head::QValues.act(&[0.1, 0.7, -0.2], Explore::NONE, &mut rng, &mut action);
        assert_eq!(action, vec![1.0]);
        let mut seen = [false; 3];
        for _ in 0..200 {
            Head::QValues.act(&[0.1, 0.7, -0.2], explore(1.0, 0.0), &mut rng, &mut action);
            seen[action[0] as usize] = true;
        }
        assert_eq!(seen, [true; 3]);
    }

    #[test]
    fn normalisation_clips() {
        let mut x = [10.0, 1.0];
        normalize_rows(&mut x, &[0.0, 1.0], &[1.0, 2.0], 5.0);
        assert_eq!(x, [5.0, 0.0]);
    }
}
