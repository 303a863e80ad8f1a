use clap::Parser;

/// The link of one host of a run that spans hosts (started by
/// `hindsight launch --listen` on the head, `hindsight join` on an actor host).
#[derive(Parser)]
struct Args {
    /// Head: the endpoint to listen on, e.g. tcp/0.0.0.0:7447.
    #[arg(long, conflicts_with = "head", required_unless_present = "head")]
    listen: Option<String>,
    /// Actor host: the head's endpoint, e.g. tcp/10.0.0.1:7447.
    #[arg(long)]
    head: Option<String>,
    /// A file holding the run's join token.
    #[arg(long)]
    token_file: std::path::PathBuf,
    /// Head: the run's config.toml. Actor host: where to write the one the head sends.
    #[arg(long)]
    config: std::path::PathBuf,
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    let result = (|| {
        let role = match (args.listen, args.head) {
            (Some(listen), _) => {
                link::check_endpoint("--listen", &listen)?;
                link::Role::Head { listen }
            }
            (None, Some(head)) => {
                link::check_endpoint("--head", &head)?;
                link::Role::Join { head }
            }
            (None, None) => unreachable!("clap requires one"),
        };
        let token = std::fs::read_to_string(&args.token_file)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", args.token_file.display()))?
            .trim()
            .to_string();
        link::run(&link::Options {
            role,
            token,
            config: args.config,
        })
    })();
    protocol::config::exit_with("link", result)
}
