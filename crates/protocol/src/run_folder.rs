//! The run folder's layout: every file and folder a run writes, named once
//! here, for the launcher that makes the folder, the services that write
//! into it, and the commands and tests that read it.

use std::path::{Path, PathBuf};

/// The resolved configuration every process of the run reads.
pub const CONFIG: &str = "config.toml";
/// One line per evaluated epoch.
pub const METRICS: &str = "metrics.jsonl";
/// The run's totals and headline figures, written when it ends.
pub const SUMMARY: &str = "summary.json";
pub const CURVE: &str = "curve.png";
/// One line per launch: the first and every `--resume`.
pub const LAUNCHES: &str = "launches.jsonl";
/// What `hindsight soak` measured.
pub const SOAK: &str = "soak.json";
pub const CHECKPOINTS: &str = "checkpoints";
pub const LOGS: &str = "logs";
/// One file per running process, named by its role, holding its pid.
pub const PIDS: &str = "pids";
/// In [`CHECKPOINTS`]: the learner's training state.
pub const LEARNER_STATE: &str = "learner-state.safetensors";
/// In [`CHECKPOINTS`]: the policy the learner ended the run with.
pub const FINAL_POLICY: &str = "policy-final.safetensors";
/// In [`CHECKPOINTS`]: a policy kept on the way (`learner.keep_policy_every`),
/// named by the env steps it was kept at.
pub fn kept_policy(env_steps: u64) -> String {
    format!("policy-{env_steps}-steps.safetensors")
}
/// In [`CHECKPOINTS`]: the replay's store.
pub const REPLAY_SNAPSHOT: &str = "replay.safetensors";

/// Paths inside one run folder.
#[derive(Debug, Clone, Copy)]
pub struct RunFolder<'a>(pub &'a Path);

impl RunFolder<'_> {
    pub fn config(self) -> PathBuf {
        self.0.join(CONFIG)
    }
    pub fn metrics(self) -> PathBuf {
        self.0.join(METRICS)
    }
    pub fn summary(self) -> PathBuf {
        self.0.join(SUMMARY)
    }
    pub fn curve(self) -> PathBuf {
        self.0.join(CURVE)
    }
    pub fn launches(self) -> PathBuf {
        self.0.join(LAUNCHES)
    }
    pub fn soak(self) -> PathBuf {
        self.0.join(SOAK)
    }
    pub fn checkpoints(self) -> PathBuf {
        self.0.join(CHECKPOINTS)
    }
    pub fn logs(self) -> PathBuf {
        self.0.join(LOGS)
    }
    /// The log of the process of `role` (`replay`, `learner`, `actor-0`, …).
    pub fn log(self, role: &str) -> PathBuf {
        self.logs().join(format!("{role}.log"))
    }
    pub fn pids(self) -> PathBuf {
        self.0.join(PIDS)
    }
    pub fn pid(self, role: &str) -> PathBuf {
        self.pids().join(role)
    }
    pub fn learner_state(self) -> PathBuf {
        self.checkpoints().join(LEARNER_STATE)
    }
    pub fn final_policy(self) -> PathBuf {
        self.checkpoints().join(FINAL_POLICY)
    }
    pub fn replay_snapshot(self) -> PathBuf {
        self.checkpoints().join(REPLAY_SNAPSHOT)
    }
}
