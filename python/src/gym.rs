//! A Gymnasium goal environment as a [`sim::GoalEnv`], for the actors of a
//! run with `env.kind = "gymnasium"`: the actor's loop (policy, episodes,
//! shared memory) stays Rust and calls into Python once per reset and step.

use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::PyTuple;
use sim::{EnvSpec, GoalEnv, Obs, StepInfo};

/// `hindsight.bridge.Stepper` over `gymnasium.make(id)`, with the spec the
/// launcher probed. A Python exception, or an observation that is not
/// finite or not of the spec's size, ends the process with its traceback in
/// the actor's log: the launcher restarts it as any crashed actor.
pub struct PyGoalEnv {
    stepper: Py<PyAny>,
    spec: EnvSpec,
    obs: Obs,
    action: Py<PyArray1<f32>>,
}

/// Prints the Python traceback and ends the actor: `GoalEnv` has no error
/// path, and an env that raised is in no state to step on.
fn fatal(py: Python<'_>, what: &str, e: PyErr) -> ! {
    e.print(py);
    panic!("the Gymnasium environment failed in {what}: {e}");
}

/// `stepper.method(*args)`, a tuple, or the end of the actor.
fn call<'py>(
    py: Python<'py>,
    stepper: &Py<PyAny>,
    method: &str,
    args: impl pyo3::call::PyCallArgs<'py>,
) -> Bound<'py, PyTuple> {
    stepper
        .bind(py)
        .call_method1(method, args)
        .and_then(|r| r.cast_into::<PyTuple>().map_err(PyErr::from))
        .unwrap_or_else(|e| fatal(py, method, e))
}

impl PyGoalEnv {
    pub fn new(py: Python<'_>, id: &str, spec: EnvSpec) -> PyResult<PyGoalEnv> {
        let bridge = py.import("hindsight.bridge")?;
        let stepper = bridge.getattr("Stepper")?.call1((id,))?.unbind();
        let action = PyArray1::<f32>::zeros(py, spec.act_dim, false).unbind();
        Ok(PyGoalEnv {
            stepper,
            spec,
            obs: Obs::default(),
            action,
        })
    }

    fn take_obs(&mut self, py: Python<'_>, what: &str, parts: &Bound<'_, PyTuple>) {
        let sizes = [self.spec.obs_dim, self.spec.goal_dim, self.spec.goal_dim];
        let targets = [
            &mut self.obs.observation,
            &mut self.obs.achieved_goal,
            &mut self.obs.desired_goal,
        ];
        for (k, (out, n)) in targets.into_iter().zip(sizes).enumerate() {
            let item = parts.get_item(k).unwrap_or_else(|e| fatal(py, what, e));
            let arr: PyReadonlyArray1<f32> = item.extract().unwrap_or_else(|e| fatal(py, what, e));
            let v = arr.as_slice().unwrap_or_else(|e| fatal(py, what, e.into()));
            assert!(
                v.len() == n && v.iter().all(|x| x.is_finite()),
                "the Gymnasium environment's {what} gave {} values where {n} finite ones belong: {v:?}",
                v.len()
            );
            out.clear();
            out.extend_from_slice(v);
        }
    }
}

impl GoalEnv for PyGoalEnv {
    fn spec(&self) -> EnvSpec {
        self.spec
    }

    fn reset(&mut self, seed: u64) -> &Obs {
        Python::attach(|py| {
            let parts = call(py, &self.stepper, "reset", (seed,));
            self.take_obs(py, "reset", &parts);
        });
        &self.obs
    }

    fn step(&mut self, action: &[f32]) -> StepInfo {
        Python::attach(|py| {
            let a = self.action.bind(py);
            {
                let mut w = a.readwrite();
                w.as_slice_mut()
                    .unwrap_or_else(|e| fatal(py, "step", e.into()))
                    .copy_from_slice(action);
            }
            let parts = call(py, &self.stepper, "step", (a,));
            self.take_obs(py, "step", &parts);
            let flags: (f32, bool, bool, bool) = parts
                .get_slice(3, 7)
                .extract()
                .unwrap_or_else(|e| fatal(py, "step", e));
            StepInfo {
                reward: flags.0,
                terminated: flags.1,
                truncated: flags.2,
                is_success: flags.3,
            }
        })
    }

    fn obs(&self) -> &Obs {
        &self.obs
    }
}

/// `python -m hindsight.actor ARGS`: the `actor` binary's arguments and
/// loop, over `env.id`'s Gymnasium environment.
#[pyfunction]
pub fn run_actor(py: Python<'_>, argv: Vec<String>) -> PyResult<u8> {
    use clap::Parser;
    protocol::init_logging();
    let args = match actor::cli::Args::try_parse_from(
        std::iter::once("python -m hindsight.actor".to_string()).chain(argv),
    ) {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return Ok(2);
        }
    };
    // The loop runs without the interpreter's lock; each call into the env
    // takes it.
    Ok(py.detach(|| {
        actor::cli::run(&args, &|cfg| {
            let (id, spec) = (cfg.env.id.clone(), cfg.env.spec);
            Box::new(move |_training| {
                let spec = spec.ok_or_else(|| {
                    anyhow::anyhow!(
                        "env.spec is missing: the launcher probes it before any actor starts"
                    )
                })?;
                Python::attach(|py| PyGoalEnv::new(py, &id, spec))
                    .map(|e| Box::new(e) as Box<dyn GoalEnv>)
                    .map_err(|e| {
                        Python::attach(|py| e.print(py));
                        anyhow::anyhow!("cannot make the Gymnasium environment {id}: {e}")
                    })
            })
        })
    }))
}

/// Seconds per step of `env_id` stepped as a run's actor steps it (Rust
/// calling the Python env through [`PyGoalEnv`], zero actions, a reset
/// every episode): the bridge's cost beside the env's own step, for
/// `bench/bridge_overhead.py`.
#[pyfunction]
pub fn bridge_step_seconds(
    py: Python<'_>,
    env_id: &str,
    spec: &str,
    steps: usize,
) -> PyResult<f64> {
    let spec: EnvSpec = serde_json::from_str(spec)
        .map_err(|e| pyo3::exceptions::PyValueError::new_err(format!("not a spec: {e}")))?;
    let mut env = PyGoalEnv::new(py, env_id, spec)?;
    let action = vec![0.0f32; spec.act_dim];
    py.detach(|| {
        env.reset(1);
        let t = std::time::Instant::now();
        for i in 0..steps {
            let s = env.step(&action);
            if s.terminated || s.truncated {
                env.reset(i as u64 + 2);
            }
        }
        Ok(t.elapsed().as_secs_f64() / steps.max(1) as f64)
    })
}
