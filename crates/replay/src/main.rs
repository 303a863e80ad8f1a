use clap::Parser;

/// The replay service of a hindsight run: stores episodes, relabels goals
/// in hindsight, serves minibatches to the learner.
#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: protocol::config::ProcessArgs,
    /// Folder for the store's snapshots (safetensors): written every
    /// `replay.snapshot_every_s` and on the way out, read back at start.
    #[arg(long)]
    snapshot_dir: Option<std::path::PathBuf>,
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    protocol::config::exit_with(
        "replay",
        args.common
            .load()
            .and_then(|cfg| replay::service::run(&cfg, args.snapshot_dir.as_deref())),
    )
}
