use clap::Parser;

/// The replay service of a hindsight run: stores episodes, relabels goals
/// in hindsight, serves minibatches to the learner.
#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: protocol::config::ProcessArgs,
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    protocol::config::exit_with(
        "replay",
        args.common
            .load()
            .and_then(|cfg| replay::service::run(&cfg)),
    )
}
