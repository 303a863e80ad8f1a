use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// hindsight: distributed Hindsight Experience Replay.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start a run: replay, learner, actors and evaluator, until the budget is spent.
    Launch {
        /// Preset name (deploy/presets/NAME.toml) or path.
        #[arg(long, default_value = "reach")]
        preset: String,
        /// `section.key=value` overrides, e.g. `--set replay.strategy=none`.
        #[arg(long = "set")]
        set: Vec<String>,
        /// Run folder (default: RUNS/NAME-DATE-TIME).
        #[arg(long)]
        run_dir: Option<PathBuf>,
        #[arg(long, default_value = "runs")]
        runs: PathBuf,
        /// Folder holding the replay, learner and actor binaries (default: next to this one).
        #[arg(long)]
        bin_dir: Option<PathBuf>,
        /// No progress lines.
        #[arg(long)]
        quiet: bool,
    },
    /// Transport benchmarks (episodes/s into replay, minibatch and snapshot latency).
    Bench {
        /// Seconds of publishing per episode-rate figure.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Subscriber process counts for the snapshot figure.
        #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
        subscribers: Vec<usize>,
    },
    /// Internal: the subscriber side of the snapshot benchmark.
    #[command(hide = true)]
    BenchListen {
        #[arg(long)]
        run_id: u64,
        #[arg(long)]
        count: u64,
    },
    /// Draw an episode of a trained arm policy as a PNG sheet (side view over
    /// top view, left to right in time).
    Render {
        /// A run folder: its config.toml and checkpoints/policy-final.safetensors.
        #[arg(long)]
        run_dir: PathBuf,
        /// Another checkpoint of that run instead of the final one.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 6)]
        columns: usize,
        #[arg(long, default_value = "episode.png")]
        out: PathBuf,
    },
    /// Check a preset (with overrides) and print it resolved.
    Check {
        #[arg(long)]
        preset: String,
        #[arg(long = "set")]
        set: Vec<String>,
    },
}

fn main() -> std::process::ExitCode {
    protocol::init_logging();
    match Cli::parse().cmd {
        Cmd::Launch {
            preset,
            set,
            run_dir,
            runs,
            bin_dir,
            quiet,
        } => {
            let opts = hindsight::LaunchOptions {
                preset,
                overrides: set,
                run_dir,
                runs_root: runs,
                bin_dir,
                quiet,
            };
            match hindsight::launch(&opts) {
                Ok((hindsight::Outcome::Finished, _)) => std::process::ExitCode::SUCCESS,
                Ok((hindsight::Outcome::Interrupted, _)) => std::process::ExitCode::from(130),
                Ok((hindsight::Outcome::Failed, _)) => std::process::ExitCode::FAILURE,
                Err(e) => {
                    eprintln!("hindsight: {e:#}");
                    std::process::ExitCode::from(2)
                }
            }
        }
        Cmd::Bench {
            seconds,
            subscribers,
        } => {
            let bin_dir = std::env::current_exe()
                .ok()
                .and_then(|p| p.parent().map(|p| p.to_path_buf()))
                .unwrap_or_default();
            let o = hindsight::bench::BenchOptions {
                seconds,
                subscribers,
                bin_dir,
            };
            report(hindsight::bench::run(&o))
        }
        Cmd::BenchListen { run_id, count } => report(hindsight::bench::listen(run_id, count)),
        Cmd::Render {
            run_dir,
            checkpoint,
            seed,
            columns,
            out,
        } => {
            let ck =
                checkpoint.unwrap_or_else(|| run_dir.join("checkpoints/policy-final.safetensors"));
            let r = actor::render::render_policy(
                &run_dir.join("config.toml"),
                &ck,
                seed,
                columns,
                &out,
            )
            .map(|ok| {
                println!(
                    "{}: {}",
                    out.display(),
                    if ok { "success" } else { "no success" }
                )
            });
            report(r)
        }
        Cmd::Check { preset, set } => match protocol::RunConfig::load(&preset, &set) {
            Ok(cfg) => {
                print!("{}", cfg.to_toml());
                std::process::ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("hindsight: {e:#}");
                std::process::ExitCode::from(2)
            }
        },
    }
}

fn report(r: anyhow::Result<()>) -> std::process::ExitCode {
    match r {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hindsight: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
