use clap::Parser;

/// The learner of a hindsight run: trains on replay's minibatches and
/// broadcasts policy snapshots to the actors.
#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: protocol::config::ProcessArgs,
    /// Folder for the final policy checkpoint (safetensors).
    #[arg(long)]
    checkpoint_dir: Option<std::path::PathBuf>,
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    protocol::config::exit_with(
        "learner",
        args.common
            .load()
            .and_then(|cfg| learner::service::run(&cfg, args.checkpoint_dir.as_deref())),
    )
}
