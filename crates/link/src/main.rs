use clap::Parser;
use std::path::PathBuf;

/// The link of one host of a run that spans hosts (started by
/// `hindsight launch --listen` on the head, `hindsight join` on an actor host).
#[derive(Parser)]
struct Args {
    /// Head: the endpoint to listen on, e.g. quic/10.0.0.1:7447.
    #[arg(long, conflicts_with = "head", required_unless_present = "head")]
    listen: Option<String>,
    /// Actor host: the head's endpoint, e.g. quic/10.0.0.1:7447.
    #[arg(long)]
    head: Option<String>,
    /// A file holding the run's join token.
    #[arg(long, required_unless_present = "make_cert")]
    token_file: Option<PathBuf>,
    /// Head: the run's config.toml. Actor host: where to write the one the head sends.
    #[arg(long, required_unless_present = "make_cert")]
    config: Option<PathBuf>,
    /// Head: the certificate (PEM) to listen with.
    #[arg(long, requires = "key", conflicts_with = "head")]
    cert: Option<PathBuf>,
    /// Head: the certificate's private key (PEM).
    #[arg(long, requires = "cert")]
    key: Option<PathBuf>,
    /// Actor host: the SHA-256 of the head's certificate, as the head printed it.
    #[arg(long, conflicts_with = "listen")]
    cert_sha256: Option<String>,
    /// Plain TCP: nothing encrypted, the head not authenticated.
    #[arg(long, conflicts_with_all = ["cert", "cert_sha256"])]
    plain_tcp: bool,
    /// The actors whose episodes this link carries, FIRST..END: on the
    /// head the actor hosts', on an actor host its own [default: all].
    #[arg(long, value_parser = actor_ids)]
    actor_ids: Option<std::ops::Range<u32>>,
    /// Actor host: its own id, under which it claims its actor ids from
    /// the head (its launcher keeps it across the link's restarts).
    #[arg(long, default_value = "")]
    host_id: String,
    /// Head: make (or keep) the certificate for --listen in --cert and
    /// --key, print its fingerprint, and exit.
    #[arg(long, requires_all = ["listen", "cert"])]
    make_cert: bool,
}

fn actor_ids(s: &str) -> Result<std::ops::Range<u32>, String> {
    link::claims::parse_ids(s)
        .filter(|r| !r.is_empty())
        .ok_or_else(|| "FIRST..END with FIRST < END, e.g. 2..4".into())
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    let args = Args::parse();
    let result = (|| {
        if args.make_cert {
            let listen = args.listen.clone().unwrap_or_default();
            protocol::hosts::check_endpoint("--listen", &listen, false)?;
            let (host, _) = link::tls::host_port(&listen)?;
            let (cert, key) = (args.cert.clone(), args.key.clone());
            let fp = link::tls::head_certificate(
                &host,
                &cert.unwrap_or_default(),
                &key.unwrap_or_default(),
            )?;
            println!("{fp}");
            return Ok(());
        }
        let role = match (args.listen, args.head) {
            (Some(listen), _) => {
                link::check_endpoint("--listen", &listen, args.plain_tcp)?;
                let cert = args.cert.zip(args.key);
                if cert.is_none() && !args.plain_tcp {
                    anyhow::bail!("--listen over QUIC needs --cert and --key");
                }
                link::Role::Head { listen, cert }
            }
            (None, Some(head)) => {
                link::check_endpoint("--head", &head, args.plain_tcp)?;
                if let Some(pin) = &args.cert_sha256 {
                    protocol::hosts::check_fingerprint(pin)?;
                } else if !args.plain_tcp {
                    anyhow::bail!("--head over QUIC needs --cert-sha256");
                }
                link::Role::Join {
                    head,
                    pin: args.cert_sha256,
                }
            }
            (None, None) => unreachable!("clap requires one"),
        };
        let token_file = args.token_file.unwrap_or_default();
        let token = std::fs::read_to_string(&token_file)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", token_file.display()))?
            .trim()
            .to_string();
        link::run(&link::Options {
            role,
            token,
            config: args.config.unwrap_or_default(),
            actor_ids: args.actor_ids,
            host_id: args.host_id,
        })
    })();
    if let Err(e) = &result
        && let Some(refused) = e.downcast_ref::<link::HeadRefused>()
    {
        tracing::error!("{refused}");
        eprintln!("link: {refused}");
        return std::process::ExitCode::from(link::HEAD_REFUSED_EXIT);
    }
    protocol::config::exit_with("link", result)
}
