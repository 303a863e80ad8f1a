//! The `hindsight` command line: each subcommand's flags, turned into the
//! options of the library function that does the work.

use crate::{Outcome, compare, sweep};
use clap::{Parser, Subcommand};
use protocol::run_folder::RunFolder;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// hindsight: distributed Hindsight Experience Replay.
#[derive(Parser)]
#[command(version)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// How runs are started, shared by launch, sweep and bits-figure.
#[derive(clap::Args)]
struct Runner {
    /// Folder holding the replay, learner and actor binaries (default: next to this one).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// No per-epoch progress lines.
    #[arg(long)]
    quiet: bool,
}

#[derive(Subcommand)]
enum Cmd {
    /// Start a run: replay, learner, actors and evaluator, until the budget is spent.
    Launch {
        /// Preset name (deploy/presets/NAME.toml) or path [default: reach].
        #[arg(long, conflicts_with = "resume")]
        preset: Option<String>,
        /// `section.key=value` overrides, e.g. `--set replay.strategy=none`
        /// (with --resume, only `run.total_env_steps`).
        #[arg(long = "set")]
        set: Vec<String>,
        /// Run folder (default: RUNS/NAME-DATE-TIME).
        #[arg(long, conflicts_with = "resume")]
        run_dir: Option<PathBuf>,
        /// Go on with the run in RUN_DIR after its launcher or machine went
        /// down: same run id, learner state, replay snapshot, counters, and
        /// metrics.jsonl appended, until its budget is spent.
        #[arg(long, value_name = "RUN_DIR")]
        resume: Option<PathBuf>,
        #[arg(long, default_value = "runs")]
        runs: PathBuf,
        /// Head of a run that spans hosts: listen for actor hosts on this
        /// zenoh endpoint, e.g. `quic/10.0.0.1:7447`, the address they
        /// connect to (see `hindsight join`).
        #[arg(long)]
        listen: Option<String>,
        /// With --listen: the actors this host runs itself, ids 0..K; the
        /// run's others (K..run.actors) join from actor hosts [default: all].
        #[arg(long, requires = "listen")]
        local_actors: Option<usize>,
        /// With --listen: the run's join token, 16 or more letters and
        /// digits [default: a new random one, printed and kept in the run
        /// folder's link-token].
        #[arg(long, requires = "listen")]
        token: Option<String>,
        /// With --listen: plain TCP (a tcp/ endpoint) instead of TLS:
        /// nothing encrypted, the head not authenticated.
        #[arg(long, requires = "listen")]
        plain_tcp: bool,
        #[command(flatten)]
        runner: Runner,
    },
    /// Run actors for the head of a run on another host: joins its run over
    /// the network, waits for the head if it is not there (yet), and ends
    /// with the run.
    Join {
        /// The head's endpoint, e.g. `quic/10.0.0.1:7447`.
        #[arg(long)]
        head: String,
        /// The run's join token, as the head printed it (or set HINDSIGHT_TOKEN).
        #[arg(long)]
        token: Option<String>,
        /// The SHA-256 of the head's certificate, as the head printed it:
        /// a head with another certificate is refused.
        #[arg(long, required_unless_present = "plain_tcp")]
        cert_sha256: Option<String>,
        /// Plain TCP (a tcp/ endpoint) instead of TLS: nothing encrypted,
        /// the head not authenticated.
        #[arg(long, conflicts_with = "cert_sha256")]
        plain_tcp: bool,
        /// Actors to run here.
        #[arg(long)]
        actors: usize,
        /// The first of their ids: this host runs FIRST..FIRST+ACTORS.
        #[arg(long)]
        first_actor: usize,
        /// This host's folder: the run's config.toml, logs, pids
        /// [default: RUNS/join-DATE-TIME].
        #[arg(long)]
        run_dir: Option<PathBuf>,
        #[arg(long, default_value = "runs")]
        runs: PathBuf,
        #[command(flatten)]
        runner: Runner,
    },
    /// Run one preset over several seeds (and comparison axes), one run after
    /// another; finished runs are kept and skipped when the sweep is rerun.
    Sweep {
        #[arg(long)]
        preset: String,
        /// Seeds, e.g. `--seeds 1,2,3`: each is `run.seed` of one run per configuration.
        #[arg(long, value_delimiter = ',', required = true)]
        seeds: Vec<u64>,
        /// `section.key=value` overrides for every run.
        #[arg(long = "set")]
        set: Vec<String>,
        /// A comparison axis, `section.key=v1,v2`; several multiply.
        #[arg(long)]
        axis: Vec<String>,
        /// Sweep folder (default: RUNS/sweep-PRESET, plus the axes' keys).
        #[arg(long)]
        dir: Option<PathBuf>,
        /// Start no run: rewrite aggregate/ from the runs already finished.
        #[arg(long)]
        aggregate_only: bool,
        /// The figure draws each seed's 5-epoch moving mean of test success.
        #[arg(long)]
        smooth: bool,
        #[arg(long, default_value = "runs")]
        runs: PathBuf,
        #[command(flatten)]
        runner: Runner,
    },
    /// Learning curves of several sources on one figure (mean and band
    /// across seeds), with a table of their headline figures beside it.
    Compare {
        /// `LABEL=FILE[,FILE…]`: one JSON-lines file per seed (a run's
        /// metrics.jsonl, or a reference script's output with its keys).
        #[arg(long = "series", required = true)]
        series: Vec<String>,
        #[arg(long)]
        title: String,
        /// Where the x axis ends (env steps).
        #[arg(long)]
        budget: u64,
        /// The figure (PNG); the table is written beside it as .md.
        #[arg(long)]
        out: PathBuf,
        /// The figure draws each seed's 5-epoch moving mean of test success.
        #[arg(long)]
        smooth: bool,
    },
    /// A run while random processes of it are killed with SIGKILL: reports
    /// restarts, rejects, lost episodes and peak memory per process kind.
    Soak {
        /// Minutes of kills.
        #[arg(long, default_value_t = 30.0)]
        minutes: f64,
        /// Mean seconds between two kills (exponential gaps).
        #[arg(long, default_value_t = 20.0)]
        kill_every_s: f64,
        /// Minutes the run may take after the kills to finish its budget.
        #[arg(long, default_value_t = 10.0)]
        finish_minutes: f64,
        #[arg(long, default_value = "bitflip15")]
        preset: String,
        /// `section.key=value` overrides (e.g. a budget that lasts the soak).
        #[arg(long = "set")]
        set: Vec<String>,
        /// The soak's run folder (new).
        #[arg(long, default_value = "runs/soak")]
        run_dir: PathBuf,
        /// Seed of the kill schedule.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[command(flatten)]
        runner: Runner,
    },
    /// The HER paper's Fig. 1: bit flipping, DQN with and without HER,
    /// final test success against the number of bits.
    BitsFigure {
        #[arg(long, value_delimiter = ',', default_value = "5,10,15,20,30,40,50")]
        bits: Vec<usize>,
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        seeds: Vec<u64>,
        /// Env-step budget of a run per bit: n bits get n times this.
        #[arg(long, default_value_t = 20_000)]
        steps_per_bit: u64,
        #[arg(long, default_value = "bitflip15")]
        preset: String,
        #[arg(long = "set")]
        set: Vec<String>,
        #[arg(long, default_value = "runs/bits-figure")]
        dir: PathBuf,
        /// Start no run: redraw the figure from the runs already finished.
        #[arg(long)]
        aggregate_only: bool,
        #[command(flatten)]
        runner: Runner,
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
    /// Play a trained arm policy on fresh test episodes and write them as an
    /// animated GIF: the arm, the object and the goal in 3-D perspective,
    /// a frame per step, with the step and whether the goal is reached.
    Animate {
        /// A run folder: its config.toml and checkpoints/policy-final.safetensors.
        #[arg(long)]
        run_dir: PathBuf,
        /// Another checkpoint of that run instead of the final one.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        #[arg(long, default_value_t = 3)]
        episodes: usize,
        #[arg(long, default_value = "episodes.gif")]
        out: PathBuf,
    },
    /// Score a trained arm policy on many fresh test episodes (JSON on
    /// stdout); for PickAndPlace, also split by goals on the table and in
    /// the air; for every object task, by the goal's distance from the object.
    Evaluate {
        /// A run folder: its config.toml and checkpoints/policy-final.safetensors.
        #[arg(long)]
        run_dir: PathBuf,
        /// Another checkpoint of that run instead of the final one.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        #[arg(long, default_value_t = 500)]
        episodes: usize,
    },
    /// Check a preset (with overrides) and print it resolved.
    Check {
        #[arg(long)]
        preset: String,
        #[arg(long = "set")]
        set: Vec<String>,
    },
    /// TensorBoard event files for runs that have none (committed results,
    /// runs from before the launcher wrote them): one `tensorboard/` folder
    /// beside each `metrics.jsonl` under DIR. A launch writes its own as it goes.
    Tensorboard { dir: PathBuf },
}

/// Parses the command line and runs the subcommand it names.
pub fn main() -> ExitCode {
    protocol::init_logging();
    match Cli::parse().cmd {
        Cmd::Launch {
            preset,
            set,
            run_dir,
            resume,
            runs,
            listen,
            local_actors,
            token,
            plain_tcp,
            runner,
        } => {
            let opts = crate::LaunchOptions {
                preset: preset.unwrap_or_else(|| "reach".into()),
                overrides: set,
                run_dir: resume.clone().or(run_dir),
                runs_root: runs,
                bin_dir: runner.bin_dir,
                quiet: runner.quiet,
                resume: resume.is_some(),
                head: listen.map(|listen| crate::HeadOptions {
                    listen,
                    local_actors,
                    token,
                    plain_tcp,
                }),
            };
            outcome(crate::launch(&opts).map(|(o, _)| o))
        }
        Cmd::Join {
            head,
            token,
            cert_sha256,
            // clap's: a join without --cert-sha256 is one over plain TCP.
            plain_tcp: _,
            actors,
            first_actor,
            run_dir,
            runs,
            runner,
        } => {
            let Some(token) = token.or_else(|| std::env::var("HINDSIGHT_TOKEN").ok()) else {
                return outcome(Err(anyhow::anyhow!(
                    "--token: the run's join token is needed (the head printed it; or set HINDSIGHT_TOKEN)"
                )));
            };
            let o = crate::join::JoinOptions {
                head,
                token,
                cert_sha256,
                actors,
                first_actor,
                run_dir,
                runs_root: runs,
                bin_dir: runner.bin_dir,
                quiet: runner.quiet,
            };
            outcome(crate::join::join(&o))
        }
        Cmd::Sweep {
            preset,
            seeds,
            set,
            axis,
            dir,
            aggregate_only,
            smooth,
            runs,
            runner,
        } => outcome(sweep_cmd(
            preset,
            seeds,
            set,
            &axis,
            dir,
            (aggregate_only, smooth),
            &runs,
            runner,
        )),
        Cmd::Compare {
            series,
            title,
            budget,
            out,
            smooth,
        } => {
            let series = match series
                .iter()
                .map(|s| compare::parse_series(s))
                .collect::<anyhow::Result<Vec<_>>>()
            {
                Ok(s) => s,
                Err(e) => return outcome(Err(e)),
            };
            let o = compare::CompareOptions {
                series,
                title,
                budget,
                out,
                smooth,
            };
            outcome(compare::compare(&o).map(|t| {
                print!("{t}");
                crate::Outcome::Finished
            }))
        }
        Cmd::Soak {
            minutes,
            kill_every_s,
            finish_minutes,
            preset,
            set,
            run_dir,
            seed,
            runner,
        } => {
            let o = |bin_dir| crate::soak::SoakOptions {
                preset,
                overrides: set,
                run_dir,
                duration: std::time::Duration::from_secs_f64(minutes.max(0.0) * 60.0),
                kill_every_s,
                finish_within: std::time::Duration::from_secs_f64(finish_minutes.max(0.0) * 60.0),
                seed,
                bin_dir,
            };
            let bin_dir = runner
                .bin_dir
                .map(Ok)
                .unwrap_or_else(crate::default_bin_dir);
            outcome(bin_dir.and_then(|d| soak_cmd(&o(d))))
        }
        Cmd::BitsFigure {
            bits,
            seeds,
            steps_per_bit,
            preset,
            set,
            dir,
            aggregate_only,
            runner,
        } => {
            let o = sweep::SweepOptions {
                plan: sweep::bits_plan(&preset, &set, &bits, steps_per_bit),
                seeds,
                dir,
                bin_dir: runner.bin_dir,
                quiet: runner.quiet,
                smooth: false,
                aggregate_only,
            };
            let r = sweep::sweep(&o).and_then(|out| {
                sweep::draw_bits_figure(&o, &bits, steps_per_bit)?;
                println!("figure: {}", o.dir.join("aggregate/bits.png").display());
                Ok(out)
            });
            outcome(r)
        }
        Cmd::Bench {
            seconds,
            subscribers,
        } => {
            let bin_dir = std::env::current_exe()
                .ok()
                .and_then(|p| p.parent().map(|p| p.to_path_buf()))
                .unwrap_or_default();
            let o = crate::bench::BenchOptions {
                seconds,
                subscribers,
                bin_dir,
            };
            report(crate::bench::run(&o))
        }
        Cmd::BenchListen { run_id, count } => report(crate::bench::listen(run_id, count)),
        Cmd::Render {
            run_dir,
            checkpoint,
            seed,
            columns,
            out,
        } => {
            let ck = checkpoint.unwrap_or_else(|| RunFolder(&run_dir).final_policy());
            let r = actor::render::render_policy(
                &RunFolder(&run_dir).config(),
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
        Cmd::Animate {
            run_dir,
            checkpoint,
            episodes,
            out,
        } => {
            let ck = checkpoint.unwrap_or_else(|| RunFolder(&run_dir).final_policy());
            let r =
                actor::render::animate_policy(&RunFolder(&run_dir).config(), &ck, episodes, &out)
                    .map(|won| {
                        let n = won.iter().filter(|w| **w).count();
                        println!(
                            "{}: {} episodes, {n} ended at the goal",
                            out.display(),
                            won.len()
                        );
                    });
            report(r)
        }
        Cmd::Evaluate {
            run_dir,
            checkpoint,
            episodes,
        } => {
            let ck = checkpoint.unwrap_or_else(|| RunFolder(&run_dir).final_policy());
            report(evaluate(&RunFolder(&run_dir).config(), &ck, episodes))
        }
        Cmd::Tensorboard { dir } => report(crate::tensorboard::from_metrics(&dir).map(|files| {
            for f in &files {
                println!("{}", f.display());
            }
            println!(
                "{} event files; view them with: tensorboard --logdir {}",
                files.len(),
                dir.display()
            );
        })),
        Cmd::Check { preset, set } => match algos::load(&preset, &set) {
            Ok(cfg) => {
                print!("{}", cfg.to_toml());
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("hindsight: {e:#}");
                ExitCode::from(2)
            }
        },
    }
}

#[allow(clippy::too_many_arguments)]
fn sweep_cmd(
    preset: String,
    seeds: Vec<u64>,
    overrides: Vec<String>,
    axis: &[String],
    dir: Option<PathBuf>,
    (aggregate_only, smooth): (bool, bool),
    runs: &std::path::Path,
    runner: Runner,
) -> anyhow::Result<Outcome> {
    let axes = axis
        .iter()
        .map(|a| sweep::parse_axis(a))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let o = sweep::SweepOptions {
        dir: dir.unwrap_or_else(|| sweep::default_dir(runs, &preset, &axes)),
        plan: sweep::Plan {
            preset,
            overrides,
            variants: sweep::variants(&axes),
        },
        seeds,
        bin_dir: runner.bin_dir,
        quiet: runner.quiet,
        smooth,
        aggregate_only,
    };
    sweep::sweep(&o)
}

/// Runs the soak and prints its report.
fn soak_cmd(o: &crate::soak::SoakOptions) -> anyhow::Result<Outcome> {
    let r = crate::soak::soak(o)?;
    println!("{}", serde_json::to_string_pretty(&r).unwrap_or_default());
    Ok(if r.outcome == Some(Outcome::Finished) {
        Outcome::Finished
    } else {
        Outcome::Failed
    })
}

/// Exit codes of a run or sweep: 0 finished, 1 failed, 130 interrupted, 2 refused.
fn outcome(r: anyhow::Result<crate::Outcome>) -> ExitCode {
    match r {
        Ok(crate::Outcome::Finished) => ExitCode::SUCCESS,
        Ok(crate::Outcome::Interrupted) => ExitCode::from(130),
        Ok(crate::Outcome::Failed) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("hindsight: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn report(r: anyhow::Result<()>) -> ExitCode {
    match r {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hindsight: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// `hindsight evaluate`: our tasks in this process, a Gymnasium run's
/// through its Python.
fn evaluate(config: &Path, checkpoint: &Path, episodes: usize) -> anyhow::Result<()> {
    let cfg = actor::trained::run_config(config)?;
    if cfg.env.kind == protocol::config::EnvKind::Gymnasium {
        return crate::gymnasium::evaluate(&cfg, config, checkpoint, episodes);
    }
    let e = actor::evaluate::evaluate_policy(config, checkpoint, episodes)?;
    println!("{}", serde_json::to_string_pretty(&e)?);
    Ok(())
}
