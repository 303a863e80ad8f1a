//! The `hindsight` command line: each subcommand's flags, turned into the
//! options of the library function that does the work.

use crate::Outcome;
use crate::tools::{compare, sweep};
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
    Launch(LaunchArgs),
    /// Run actors for the head of a run on another host: joins its run over
    /// the network, waits for the head if it is not there (yet), and ends
    /// with the run.
    Join(JoinArgs),
    /// Run one preset over several seeds (and comparison axes), one run after
    /// another; finished runs are kept and skipped when the sweep is rerun.
    Sweep(SweepArgs),
    /// Learning curves of several sources on one figure (mean and band
    /// across seeds), with a table of their headline figures beside it.
    Compare(CompareArgs),
    /// Where a run's time went: CPU seconds and context switches per
    /// process, and the learner's and the replay's time per activity.
    Profile(ProfileArgs),
    /// A run while random processes of it are killed with SIGKILL: reports
    /// restarts, rejects, lost episodes and peak memory per process kind.
    Soak(SoakArgs),
    /// The HER paper's Fig. 1: bit flipping, DQN with and without HER,
    /// final test success against the number of bits.
    BitsFigure(BitsFigureArgs),
    /// Transport benchmarks (episodes/s into replay, minibatch and snapshot latency).
    Bench(BenchArgs),
    /// Internal: the subscriber side of the snapshot benchmark.
    #[command(hide = true)]
    BenchListen(BenchListenArgs),
    /// Draw an episode of a trained arm policy as a PNG sheet (side view over
    /// top view, left to right in time).
    Render(RenderArgs),
    /// Play a trained arm policy on fresh test episodes and write them as an
    /// animated GIF: the arm, the object and the goal in 3-D perspective,
    /// a frame per step, with the step and whether the goal is reached.
    Animate(AnimateArgs),
    /// Score a trained arm policy on many fresh test episodes (JSON on
    /// stdout); for PickAndPlace, also split by goals on the table and in
    /// the air; for every object task, by the goal's distance from the object.
    Evaluate(EvaluateArgs),
    /// Check a preset (with overrides) and print it resolved.
    Check(CheckArgs),
    /// TensorBoard event files for runs that have none (committed results,
    /// runs from before the launcher wrote them): one `tensorboard/` folder
    /// beside each `metrics.jsonl` under DIR. A launch writes its own as it goes.
    Tensorboard(TensorboardArgs),
}

#[derive(clap::Args)]
struct LaunchArgs {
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
}

#[derive(clap::Args)]
struct JoinArgs {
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
}

#[derive(clap::Args)]
struct SweepArgs {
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
}

#[derive(clap::Args)]
struct CompareArgs {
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
}

#[derive(clap::Args)]
struct ProfileArgs {
    /// The run's folder.
    run: PathBuf,
    /// From this epoch on (its metrics line) instead of the run's start:
    /// leaves out the start, where replay fills before training.
    #[arg(long)]
    from_epoch: Option<u64>,
}

#[derive(clap::Args)]
struct SoakArgs {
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
}

#[derive(clap::Args)]
struct BitsFigureArgs {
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
}

#[derive(clap::Args)]
struct BenchArgs {
    /// Seconds of publishing per episode-rate figure.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Subscriber process counts for the snapshot figure.
    #[arg(long, value_delimiter = ',', default_value = "1,4,8")]
    subscribers: Vec<usize>,
}

#[derive(clap::Args)]
struct BenchListenArgs {
    #[arg(long)]
    run_id: u64,
    #[arg(long)]
    count: u64,
}

#[derive(clap::Args)]
struct RenderArgs {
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
}

#[derive(clap::Args)]
struct AnimateArgs {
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
}

#[derive(clap::Args)]
struct EvaluateArgs {
    /// A run folder: its config.toml and checkpoints/policy-final.safetensors.
    #[arg(long)]
    run_dir: PathBuf,
    /// Another checkpoint of that run instead of the final one.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    #[arg(long, default_value_t = 500)]
    episodes: usize,
}

#[derive(clap::Args)]
struct CheckArgs {
    #[arg(long)]
    preset: String,
    #[arg(long = "set")]
    set: Vec<String>,
}

#[derive(clap::Args)]
struct TensorboardArgs {
    dir: PathBuf,
}

/// Parses the command line and runs the subcommand it names.
pub fn main() -> ExitCode {
    protocol::init_logging();
    match Cli::parse().cmd {
        Cmd::Launch(a) => outcome(launch(a)),
        Cmd::Join(a) => outcome(join(a)),
        Cmd::Sweep(a) => outcome(sweep_cmd(a)),
        Cmd::Compare(a) => outcome(compare_cmd(a)),
        Cmd::Profile(a) => {
            report(crate::tools::profile::profile(&a.run, a.from_epoch).map(|t| print!("{t}")))
        }
        Cmd::Soak(a) => outcome(soak_cmd(a)),
        Cmd::BitsFigure(a) => outcome(bits_figure(a)),
        Cmd::Bench(a) => report(bench(a)),
        Cmd::BenchListen(a) => report(crate::tools::bench::listen(a.run_id, a.count)),
        Cmd::Render(a) => report(render(a)),
        Cmd::Animate(a) => report(animate(a)),
        Cmd::Evaluate(a) => {
            let ck = a
                .checkpoint
                .unwrap_or_else(|| RunFolder(&a.run_dir).final_policy());
            report(evaluate(&RunFolder(&a.run_dir).config(), &ck, a.episodes))
        }
        Cmd::Tensorboard(a) => report(tensorboard(&a.dir)),
        Cmd::Check(a) => check(&a),
    }
}

fn launch(a: LaunchArgs) -> anyhow::Result<Outcome> {
    let opts = crate::LaunchOptions {
        preset: a.preset.unwrap_or_else(|| "reach".into()),
        overrides: a.set,
        run_dir: a.resume.clone().or(a.run_dir),
        runs_root: a.runs,
        bin_dir: a.runner.bin_dir,
        quiet: a.runner.quiet,
        resume: a.resume.is_some(),
        head: a.listen.map(|listen| crate::HeadOptions {
            listen,
            local_actors: a.local_actors,
            token: a.token,
            plain_tcp: a.plain_tcp,
        }),
    };
    crate::launch(&opts).map(|(o, _)| o)
}

fn join(a: JoinArgs) -> anyhow::Result<Outcome> {
    // A join without --cert-sha256 is one over plain TCP.
    if a.cert_sha256.is_none() && !a.plain_tcp {
        anyhow::bail!("--cert-sha256: the head's certificate is needed (or --plain-tcp)");
    }
    let Some(token) = a.token.or_else(|| std::env::var("HINDSIGHT_TOKEN").ok()) else {
        anyhow::bail!(
            "--token: the run's join token is needed (the head printed it; or set HINDSIGHT_TOKEN)"
        );
    };
    crate::run::join::join(&crate::run::join::JoinOptions {
        head: a.head,
        token,
        cert_sha256: a.cert_sha256,
        actors: a.actors,
        first_actor: a.first_actor,
        run_dir: a.run_dir,
        runs_root: a.runs,
        bin_dir: a.runner.bin_dir,
        quiet: a.runner.quiet,
    })
}

fn sweep_cmd(a: SweepArgs) -> anyhow::Result<Outcome> {
    let axes = a
        .axis
        .iter()
        .map(|a| sweep::parse_axis(a))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let o = sweep::SweepOptions {
        dir: a
            .dir
            .unwrap_or_else(|| sweep::default_dir(&a.runs, &a.preset, &axes)),
        plan: sweep::Plan {
            preset: a.preset,
            overrides: a.set,
            variants: sweep::variants(&axes),
        },
        seeds: a.seeds,
        bin_dir: a.runner.bin_dir,
        quiet: a.runner.quiet,
        smooth: a.smooth,
        aggregate_only: a.aggregate_only,
    };
    sweep::sweep(&o)
}

fn compare_cmd(a: CompareArgs) -> anyhow::Result<Outcome> {
    let series = a
        .series
        .iter()
        .map(|s| compare::parse_series(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let o = compare::CompareOptions {
        series,
        title: a.title,
        budget: a.budget,
        out: a.out,
        smooth: a.smooth,
    };
    print!("{}", compare::compare(&o)?);
    Ok(Outcome::Finished)
}

fn bits_figure(a: BitsFigureArgs) -> anyhow::Result<Outcome> {
    let o = sweep::SweepOptions {
        plan: sweep::bits_plan(&a.preset, &a.set, &a.bits, a.steps_per_bit),
        seeds: a.seeds,
        dir: a.dir,
        bin_dir: a.runner.bin_dir,
        quiet: a.runner.quiet,
        smooth: false,
        aggregate_only: a.aggregate_only,
    };
    let out = sweep::sweep(&o)?;
    sweep::draw_bits_figure(&o, &a.bits, a.steps_per_bit)?;
    println!("figure: {}", o.dir.join("aggregate/bits.png").display());
    Ok(out)
}

fn bench(a: BenchArgs) -> anyhow::Result<()> {
    let bin_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|p| p.to_path_buf()))
        .unwrap_or_default();
    crate::tools::bench::run(&crate::tools::bench::BenchOptions {
        seconds: a.seconds,
        subscribers: a.subscribers,
        bin_dir,
    })
}

fn render(a: RenderArgs) -> anyhow::Result<()> {
    let ck = a
        .checkpoint
        .unwrap_or_else(|| RunFolder(&a.run_dir).final_policy());
    let config = RunFolder(&a.run_dir).config();
    let ok = actor::render::render_policy(&config, &ck, a.seed, a.columns, &a.out)?;
    let said = if ok { "success" } else { "no success" };
    println!("{}: {said}", a.out.display());
    Ok(())
}

fn animate(a: AnimateArgs) -> anyhow::Result<()> {
    let ck = a
        .checkpoint
        .unwrap_or_else(|| RunFolder(&a.run_dir).final_policy());
    let config = RunFolder(&a.run_dir).config();
    let won = actor::render::animate_policy(&config, &ck, a.episodes, &a.out)?;
    let n = won.iter().filter(|w| **w).count();
    println!(
        "{}: {} episodes, {n} ended at the goal",
        a.out.display(),
        won.len()
    );
    Ok(())
}

fn tensorboard(dir: &Path) -> anyhow::Result<()> {
    let files = crate::run::tensorboard::from_metrics(dir)?;
    for f in &files {
        println!("{}", f.display());
    }
    println!(
        "{} event files; view them with: tensorboard --logdir {}",
        files.len(),
        dir.display()
    );
    Ok(())
}

fn check(a: &CheckArgs) -> ExitCode {
    match algos::load(&a.preset, &a.set) {
        Ok(cfg) => {
            print!("{}", cfg.to_toml());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("hindsight: {e:#}");
            ExitCode::from(2)
        }
    }
}

/// Runs the soak and prints its report.
fn soak_cmd(a: SoakArgs) -> anyhow::Result<Outcome> {
    let bin_dir = match a.runner.bin_dir {
        Some(d) => d,
        None => crate::default_bin_dir()?,
    };
    let minutes = |m: f64| std::time::Duration::from_secs_f64(m.max(0.0) * 60.0);
    let r = crate::tools::soak::soak(&crate::tools::soak::SoakOptions {
        preset: a.preset,
        overrides: a.set,
        run_dir: a.run_dir,
        duration: minutes(a.minutes),
        kill_every_s: a.kill_every_s,
        finish_within: minutes(a.finish_minutes),
        seed: a.seed,
        bin_dir,
    })?;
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
        return crate::run::gymnasium::evaluate(&cfg, config, checkpoint, episodes);
    }
    let e = actor::evaluate::evaluate_policy(config, checkpoint, episodes)?;
    println!("{}", serde_json::to_string_pretty(&e)?);
    Ok(())
}
