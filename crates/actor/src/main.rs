use clap::Parser;

/// An actor of a hindsight run (or, with --test, the evaluator).
#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: protocol::config::ProcessArgs,
    /// Actor index, distinct per actor of a run.
    #[arg(long, default_value_t = 0)]
    id: u32,
    /// How often the launcher has restarted this actor: a restarted actor
    /// draws new training episodes instead of its predecessor's.
    #[arg(long, default_value_t = 0)]
    incarnation: u32,
    /// Behind a link on another host: sends at most half an inbox's worth
    /// of episodes the replay has not acknowledged, and sends again what it
    /// hears nothing of.
    #[arg(long)]
    remote: bool,
    /// Evaluator mode: deterministic policy, episodes scored, never stored.
    #[arg(long)]
    test: bool,
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    let result = args.common.load().and_then(|cfg| {
        if args.test {
            actor::service::run_evaluator(&cfg)
        } else {
            actor::service::run_actor(&cfg, args.id, args.incarnation, args.remote)
        }
    });
    protocol::config::exit_with(if args.test { "evaluator" } else { "actor" }, result)
}
