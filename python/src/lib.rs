//! `hindsight._native`: the simulator's environments for Python. The
//! Gymnasium classes in `hindsight/` wrap these; physics, rewards and
//! pictures stay the Rust ones, so a task behaves the same whether the
//! launcher or a Python library steps it.

mod gym;

use numpy::ndarray::{Array1, Array2, Array3, ArrayD, IxDyn};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArrayDyn, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sim::animate::{Renderer, SIZE, bitflip_frame};
use sim::{BitFlip, EnvKind, EnvSpec, GoalEnv, Obs, StepInfo, Task};

fn kind_of(task: &str) -> PyResult<EnvKind> {
    EnvKind::parse(task).ok_or_else(|| {
        let names: Vec<&str> = EnvKind::ALL.iter().map(|k| k.name()).collect();
        PyValueError::new_err(format!(
            "unknown task {task:?}: one of {}",
            names.join(", ")
        ))
    })
}

fn checked_bits(kind: EnvKind, bits: usize) -> PyResult<usize> {
    if kind == EnvKind::Bitflip && !(1..=4096).contains(&bits) {
        return Err(PyValueError::new_err(format!(
            "bit flipping needs n in 1..=4096, not {bits}"
        )));
    }
    Ok(bits)
}

fn spec_dict<'py>(py: Python<'py>, kind: EnvKind, s: &EnvSpec) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("task", kind.name())?;
    d.set_item("obs_dim", s.obs_dim)?;
    d.set_item("goal_dim", s.goal_dim)?;
    d.set_item("act_dim", s.act_dim)?;
    d.set_item("discrete_actions", s.discrete_actions)?;
    d.set_item("max_steps", s.max_steps)?;
    d.set_item("terminate_on_success", s.terminate_on_success)?;
    d.set_item("reward_range", s.reward_range)?;
    let threshold = Task::of(kind).map(|_| sim::arm::DISTANCE_THRESHOLD);
    d.set_item("distance_threshold", threshold)?;
    d.set_item("render_size", (SIZE.1, SIZE.0))?;
    Ok(d)
}

/// A float action of the spec's length, every entry finite: a NaN would
/// pass the arm's clamp and poison the physics.
fn checked_action<'a>(spec: &EnvSpec, action: &'a [f32]) -> PyResult<&'a [f32]> {
    if action.len() != spec.act_dim {
        return Err(PyValueError::new_err(format!(
            "an action has {} entries here, not {}",
            spec.act_dim,
            action.len()
        )));
    }
    if let Some(v) = action.iter().find(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "actions must be finite, not {v}"
        )));
    }
    if let Some(n) = spec.discrete_actions {
        let a = action[0];
        if a.fract() != 0.0 || a < 0.0 || a >= n as f32 {
            return Err(PyValueError::new_err(format!(
                "a discrete action is an index in 0..{n}, not {a}"
            )));
        }
    }
    Ok(action)
}

/// `reward` of `achieved` against `desired`, both `(..., goal_dim)`, in
/// the leading shape: as Gymnasium's `compute_reward`, and as
/// Stable-Baselines3's `HerReplayBuffer` calls it on whole batches.
/// `goal_dim`: the environment's, or None to take the arrays' own.
fn rewards<'py>(
    py: Python<'py>,
    goal_dim: Option<usize>,
    reward: sim::Reward,
    achieved: PyReadonlyArrayDyn<'py, f32>,
    desired: PyReadonlyArrayDyn<'py, f32>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let shape = achieved.shape().to_vec();
    if shape != desired.shape() {
        return Err(PyValueError::new_err(format!(
            "achieved {:?} and desired {:?} goals differ in shape",
            shape,
            desired.shape()
        )));
    }
    let g = goal_dim.or(shape.last().copied()).unwrap_or(0);
    if g == 0 || shape.last() != Some(&g) {
        return Err(PyValueError::new_err(format!(
            "goals are arrays of shape (..., {g}), not {shape:?}"
        )));
    }
    // Row by row from a contiguous copy: any strides numpy hands over.
    let a: Vec<f32> = achieved.as_array().iter().copied().collect();
    let d: Vec<f32> = desired.as_array().iter().copied().collect();
    let out: Vec<f32> = a
        .chunks_exact(g)
        .zip(d.chunks_exact(g))
        .map(|(a, d)| reward.of(a, d))
        .collect();
    let lead = IxDyn(&shape[..shape.len() - 1]);
    let arr =
        ArrayD::from_shape_vec(lead, out).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

type ObsArrays<'py> = (
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<f32>>,
);

fn obs_arrays<'py>(py: Python<'py>, o: &Obs) -> ObsArrays<'py> {
    (
        PyArray1::from_slice(py, &o.observation),
        PyArray1::from_slice(py, &o.achieved_goal),
        PyArray1::from_slice(py, &o.desired_goal),
    )
}

/// An environment as its own type (Python may share it between threads,
/// so it must be `Sync`, which `dyn GoalEnv` does not promise), the arm
/// kept as itself so that `render()` can draw its scene.
enum Scene {
    Arm(Box<sim::Fetch>),
    Bits(BitFlip),
}

impl Scene {
    fn new(kind: EnvKind, bits: usize) -> Scene {
        match Task::of(kind) {
            Some(t) => Scene::Arm(Box::new(sim::Fetch::new(t))),
            None => Scene::Bits(BitFlip::new(bits)),
        }
    }

    fn env(&self) -> &dyn GoalEnv {
        match self {
            Scene::Arm(f) => f.as_ref(),
            Scene::Bits(b) => b,
        }
    }

    fn env_mut(&mut self) -> &mut dyn GoalEnv {
        match self {
            Scene::Arm(f) => f.as_mut(),
            Scene::Bits(b) => b,
        }
    }
}

/// One environment: `reset(seed)`, `step(action)`, `compute_reward`,
/// `render()`.
#[pyclass(module = "hindsight._native")]
struct Env {
    kind: EnvKind,
    scene: Scene,
    /// Arm tasks only, made on the first `render()`.
    renderer: Option<Renderer>,
    steps: usize,
    success: bool,
}

#[pymethods]
impl Env {
    #[new]
    #[pyo3(signature = (task, n = 0))]
    fn new(task: &str, n: usize) -> PyResult<Self> {
        let kind = kind_of(task)?;
        let bits = checked_bits(kind, n)?;
        Ok(Env {
            kind,
            scene: Scene::new(kind, bits),
            renderer: None,
            steps: 0,
            success: false,
        })
    }

    /// Sizes, limits and the reward's threshold, as a dict.
    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, self.kind, &self.scene.env().spec())
    }

    /// Starts an episode; the same seed gives the same episode. Returns
    /// (observation, achieved_goal, desired_goal).
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> ObsArrays<'py> {
        self.steps = 0;
        self.success = false;
        obs_arrays(py, self.scene.env_mut().reset(seed))
    }

    /// One control step. Returns (observation, achieved_goal,
    /// desired_goal, reward, terminated, truncated, is_success).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<f32>>,
        f32,
        bool,
        bool,
        bool,
    )> {
        let env = self.scene.env_mut();
        let spec = env.spec();
        let s = env.step(checked_action(&spec, action.as_slice()?)?);
        self.steps += 1;
        self.success = s.is_success;
        let (o, ag, dg) = obs_arrays(py, self.scene.env().obs());
        Ok((o, ag, dg, s.reward, s.terminated, s.truncated, s.is_success))
    }

    fn compute_reward<'py>(
        &self,
        py: Python<'py>,
        achieved: PyReadonlyArrayDyn<'py, f32>,
        desired: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let spec = self.scene.env().spec();
        rewards(py, Some(spec.goal_dim), spec.reward, achieved, desired)
    }

    /// The scene now as an RGB picture, (height, width, 3) bytes.
    fn render<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let err = |e: anyhow::Error| PyValueError::new_err(format!("{e:#}"));
        let px = match (&self.scene, Task::of(self.kind)) {
            (Scene::Arm(arm), Some(task)) => {
                let renderer = self.renderer.get_or_insert_with(|| Renderer::new(task));
                renderer
                    .frame(&arm.snapshot(), task.name(), self.steps, self.success)
                    .map_err(err)?
            }
            (scene, _) => bitflip_frame(scene.env().obs(), self.steps).map_err(err)?,
        };
        picture(py, px)
    }
}

fn picture(py: Python<'_>, px: Vec<u8>) -> PyResult<Bound<'_, PyArray3<u8>>> {
    let (w, h) = (SIZE.0 as usize, SIZE.1 as usize);
    let arr =
        Array3::from_shape_vec((h, w, 3), px).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(arr.into_pyarray(py))
}

/// Many environments of one task stepped in one call, without the
/// interpreter's lock: (n, dim) arrays in and out.
#[pyclass(module = "hindsight._native")]
struct VecEnv {
    kind: EnvKind,
    envs: Vec<Scene>,
    spec: EnvSpec,
}

type Batch<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
);

type StepBatch<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f32>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
);

impl VecEnv {
    fn gather<'py>(&self, py: Python<'py>) -> Batch<'py> {
        let n = self.envs.len();
        let take = |dim: usize, f: &dyn Fn(&Obs) -> &[f32]| {
            let mut out = Vec::with_capacity(n * dim);
            for e in &self.envs {
                out.extend_from_slice(f(e.env().obs()));
            }
            Array2::from_shape_vec((n, dim), out)
                .expect("every env of a task has the same sizes")
                .into_pyarray(py)
        };
        (
            take(self.spec.obs_dim, &|o| &o.observation),
            take(self.spec.goal_dim, &|o| &o.achieved_goal),
            take(self.spec.goal_dim, &|o| &o.desired_goal),
        )
    }
}

#[pymethods]
impl VecEnv {
    #[new]
    #[pyo3(signature = (task, num_envs, n = 0))]
    fn new(task: &str, num_envs: usize, n: usize) -> PyResult<Self> {
        let kind = kind_of(task)?;
        let bits = checked_bits(kind, n)?;
        if !(1..=4096).contains(&num_envs) {
            return Err(PyValueError::new_err(format!(
                "num_envs must be in 1..=4096, not {num_envs}"
            )));
        }
        Ok(VecEnv {
            kind,
            envs: (0..num_envs).map(|_| Scene::new(kind, bits)).collect(),
            spec: kind.spec(bits),
        })
    }

    fn spec<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        spec_dict(py, self.kind, &self.spec)
    }

    /// Starts an episode in every environment, env i from `seeds[i]`.
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Vec<u64>) -> PyResult<Batch<'py>> {
        if seeds.len() != self.envs.len() {
            return Err(PyValueError::new_err(format!(
                "{} seeds for {} environments",
                seeds.len(),
                self.envs.len()
            )));
        }
        let envs = &mut self.envs;
        py.detach(|| {
            for (e, s) in envs.iter_mut().zip(seeds) {
                e.env_mut().reset(s);
            }
        });
        Ok(self.gather(py))
    }

    /// Steps env i with `actions[i]`, except where `restart[i]`: that one
    /// starts a new episode from `seeds[i]` instead (reward 0, neither
    /// terminated nor truncated), as Gymnasium's next-step autoreset does.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
        restart: PyReadonlyArray1<'py, bool>,
        seeds: PyReadonlyArray1<'py, u64>,
    ) -> PyResult<StepBatch<'py>> {
        let n = self.envs.len();
        let shape = actions.shape();
        if shape != [n, self.spec.act_dim] {
            return Err(PyValueError::new_err(format!(
                "actions of shape ({n}, {}) here, not {shape:?}",
                self.spec.act_dim
            )));
        }
        let (restart, seeds) = (restart.as_slice()?, seeds.as_slice()?);
        if restart.len() != n || seeds.len() != n {
            return Err(PyValueError::new_err(format!(
                "restart and seeds need {n} entries each"
            )));
        }
        let actions = actions.as_array();
        let actions: Vec<f32> = actions.iter().copied().collect();
        for a in actions.chunks_exact(self.spec.act_dim) {
            checked_action(&self.spec, a)?;
        }
        let envs = &mut self.envs;
        let spec = self.spec;
        let infos: Vec<StepInfo> = py.detach(|| {
            envs.iter_mut()
                .zip(actions.chunks_exact(spec.act_dim))
                .zip(restart.iter().zip(seeds))
                .map(|((e, a), (&again, &seed))| {
                    let e = e.env_mut();
                    if again {
                        e.reset(seed);
                        StepInfo {
                            reward: 0.0,
                            terminated: false,
                            truncated: false,
                            is_success: false,
                        }
                    } else {
                        e.step(a)
                    }
                })
                .collect()
        });
        let (o, ag, dg) = self.gather(py);
        let col =
            |f: fn(&StepInfo) -> bool| Array1::from_iter(infos.iter().map(f)).into_pyarray(py);
        Ok((
            o,
            ag,
            dg,
            Array1::from_iter(infos.iter().map(|s| s.reward)).into_pyarray(py),
            col(|s| s.terminated),
            col(|s| s.truncated),
            col(|s| s.is_success),
        ))
    }

    fn compute_reward<'py>(
        &self,
        py: Python<'py>,
        achieved: PyReadonlyArrayDyn<'py, f32>,
        desired: PyReadonlyArrayDyn<'py, f32>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        rewards(
            py,
            Some(self.spec.goal_dim),
            self.spec.reward,
            achieved,
            desired,
        )
    }
}

/// A declared reward (JSON, as a run's configuration holds it) on goals of
/// shape `(..., goal_dim)`: what the replay computes when it relabels.
#[pyfunction]
fn reward_of<'py>(
    py: Python<'py>,
    reward: &str,
    achieved: PyReadonlyArrayDyn<'py, f32>,
    desired: PyReadonlyArrayDyn<'py, f32>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let reward: sim::Reward = serde_json::from_str(reward)
        .map_err(|e| PyValueError::new_err(format!("not a reward: {reward}: {e}")))?;
    rewards(py, None, reward, achieved, desired)
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(reward_of, m)?)?;
    m.add_function(wrap_pyfunction!(gym::run_actor, m)?)?;
    m.add_function(wrap_pyfunction!(gym::bridge_step_seconds, m)?)?;
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    m.add("ARM_MAX_STEPS", sim::arm::MAX_STEPS)?;
    Ok(())
}
