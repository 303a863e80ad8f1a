use clap::Parser;

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = actor::cli::Args::parse();
    std::process::ExitCode::from(actor::cli::run(&args, &|cfg| {
        let cfg = cfg.clone();
        Box::new(move |training| actor::service::native_env(&cfg, training))
    }))
}
