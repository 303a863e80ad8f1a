//! The actor process's command line, shared by the `actor` binary and the
//! Python bridge's actor (`python -m hindsight.actor`), which takes the
//! same arguments and steps a Gymnasium environment instead.

use crate::service::MakeEnv;
use clap::Parser;
use protocol::RunConfig;

/// An actor of a hindsight run (or, with --test, the evaluator).
#[derive(Parser)]
pub struct Args {
    #[command(flatten)]
    pub common: protocol::config::ProcessArgs,
    /// Actor index, distinct per actor of a run.
    #[arg(long, default_value_t = 0)]
    pub id: u32,
    /// How often the launcher has restarted this actor: a restarted actor
    /// draws new training episodes instead of its predecessor's.
    #[arg(long, default_value_t = 0)]
    pub incarnation: u32,
    /// Behind a link on another host: sends at most half an inbox's worth
    /// of episodes the replay has not acknowledged, and sends again what it
    /// hears nothing of.
    #[arg(long)]
    pub remote: bool,
    /// Evaluator mode: deterministic policy, episodes scored, never stored.
    #[arg(long)]
    pub test: bool,
    /// Scores this checkpoint's policy on `--episodes` fresh test episodes
    /// and prints the result as JSON (what `hindsight evaluate` shows),
    /// instead of joining a run.
    #[arg(long, value_name = "CHECKPOINT", conflicts_with = "test")]
    pub evaluate: Option<std::path::PathBuf>,
    /// Episodes for `--evaluate`.
    #[arg(long, default_value_t = 1000, requires = "evaluate")]
    pub episodes: usize,
}

impl Args {
    pub fn role(&self) -> &'static str {
        if self.evaluate.is_some() {
            "evaluate"
        } else if self.test {
            "evaluator"
        } else {
            "actor"
        }
    }
}

/// Runs the actor or evaluator `args` name over the environments `make`
/// makes for the run's configuration; the process's exit status
/// ([`protocol::config::exit_code`]).
pub fn run(args: &Args, make: &dyn Fn(&RunConfig) -> MakeEnvOwned) -> u8 {
    let result = args.common.load().and_then(|cfg| {
        let envs = make(&cfg);
        let make: MakeEnv = &*envs;
        if let Some(checkpoint) = &args.evaluate {
            let e = crate::evaluate::evaluate_policy_with(&cfg, checkpoint, args.episodes, make)?;
            println!("{}", serde_json::to_string_pretty(&e)?);
            Ok(())
        } else if args.test {
            crate::service::run_evaluator_with(&cfg, make)
        } else {
            crate::service::run_actor_with(&cfg, args.id, args.incarnation, args.remote, make)
        }
    });
    protocol::config::exit_code(args.role(), result)
}

/// A [`MakeEnv`] that owns what it captures.
pub type MakeEnvOwned = Box<dyn Fn(bool) -> anyhow::Result<Box<dyn sim::GoalEnv>>>;
