use clap::Parser;

/// The learner of a hindsight run: trains on replay's minibatches and
/// broadcasts policy snapshots to the actors.
#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: protocol::config::ProcessArgs,
    /// Folder for checkpoints (safetensors): the final policy, and the
    /// training state, which a learner started again on the same run goes on from.
    #[arg(long)]
    checkpoint_dir: Option<std::path::PathBuf>,
    /// Env steps the run's replay had reached when this learner started (a
    /// learner joining a run under way; the launcher passes it): batches may
    /// claim up to this plus what this learner's sampling lets replay add.
    #[arg(long, default_value_t = 0)]
    env_steps_seen: u64,
    /// Instead of joining a run: time SECONDS of updates on synthetic
    /// minibatches of the preset's shapes and print updates/s.
    #[arg(long, value_name = "SECONDS")]
    bench: Option<f64>,
    /// Instead of joining a run: time SECONDS of a register-only FMA loop
    /// on `learner.threads` threads at once (the cores' ceiling); with
    /// `--bench`, also the DDPG update's share of it.
    #[arg(long, value_name = "SECONDS")]
    peak: Option<f64>,
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    protocol::config::exit_with(
        "learner",
        args.common.load().and_then(|cfg| {
            if args.bench.is_none() && args.peak.is_none() {
                return learner::service::run(
                    &cfg,
                    args.checkpoint_dir.as_deref(),
                    args.env_steps_seen,
                );
            }
            let bench = args
                .bench
                .map(|s| learner::bench::run(&cfg, s))
                .transpose()?;
            let peak = args
                .peak
                .map(|s| learner::peak::measure(cfg.learner.threads.max(1), s));
            println!(
                "{}",
                learner::bench::report(&cfg, bench.as_ref(), peak.as_ref())
            );
            Ok(())
        }),
    )
}
