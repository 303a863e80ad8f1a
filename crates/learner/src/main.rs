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
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    protocol::config::exit_with(
        "learner",
        args.common.load().and_then(|cfg| match args.bench {
            Some(seconds) => {
                let r = learner::bench::run(&cfg, seconds)?;
                println!(
                    "{} {} backend={} batch={} hidden={:?} threads={} kernels={} cpu={:?}: {} updates in {:.1} s = {:.1} updates/s",
                    cfg.env.kind,
                    cfg.learner.algo,
                    cfg.learner.backend,
                    cfg.learner.batch_size,
                    cfg.learner.hidden,
                    std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "all".into()),
                    learner::bench::gemm_kernels(),
                    learner::bench::cpu_model(),
                    r.updates,
                    r.seconds,
                    r.updates_per_s
                );
                Ok(())
            }
            None => learner::service::run(&cfg, args.checkpoint_dir.as_deref(), args.env_steps_seen),
        }),
    )
}
