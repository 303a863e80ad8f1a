use clap::{Parser, Subcommand};
use sim::arm::Task;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};

/// Counts heap allocations, so the benchmark can show the step loop makes none.
struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;

/// The arm environments: speed and pictures.
#[derive(Parser)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Env steps/s on one core, random actions, resets included.
    Bench {
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
    /// Reset distributions per task, the Slide puck's coast and strike, the grasp basin and the fingers' response, as JSON: the
    /// figures docs/FETCH.md sets beside MuJoCo Fetch's (bench/peer/fetch_resets.py).
    Fidelity {
        #[arg(long, default_value_t = 2000)]
        resets: usize,
    },
    /// A scripted episode as a PNG sheet (side view over top view, left to right in time).
    Render {
        #[arg(long, default_value = "pick_and_place")]
        task: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 6)]
        columns: usize,
        #[arg(long, default_value = "episode.png")]
        out: std::path::PathBuf,
    },
}

fn main() -> std::process::ExitCode {
    match Cli::parse().cmd {
        Cmd::Bench { seconds } => {
            println!(
                "| task | env steps/s (1 core) | rapier pipeline alone, µs per env step (7 substeps, scene at rest) | heap allocations per env step (resets excluded) | of which inside rapier's pipeline step |"
            );
            println!("| --- | --- | --- | --- | --- |");
            for task in [Task::Reach, Task::Push, Task::Slide, Task::PickAndPlace] {
                let r = sim::arm::bench(task, seconds, || ALLOCS.load(Ordering::Relaxed));
                println!(
                    "| {} | {:.0} | {:.0} | {:.1} | {:.1} |",
                    task.name(),
                    r.steps_per_s,
                    r.physics_us_per_step,
                    r.allocs_per_step,
                    r.physics_allocs_per_step
                );
            }
            std::process::ExitCode::SUCCESS
        }
        Cmd::Fidelity { resets } => {
            use sim::arm::fidelity;
            let tasks: serde_json::Map<String, serde_json::Value> =
                [Task::Reach, Task::Push, Task::Slide, Task::PickAndPlace]
                    .into_iter()
                    .map(|t| {
                        let v = serde_json::to_value(fidelity::reset_stats(t, resets));
                        (t.name().to_string(), v.unwrap_or_default())
                    })
                    .collect();
            let coast: Vec<fidelity::Coast> = [0.5, 1.0, 1.5, 2.0]
                .into_iter()
                .map(fidelity::coast)
                .collect();
            let out = serde_json::json!({
                "resets": tasks,
                "slide_coast": coast,
                "slide_strike": fidelity::strike_probe(),
                "slide_strike_gaps": fidelity::strike_gap_probe(),
                "grasp_basin": fidelity::grasp_basin(),
                "finger_response": fidelity::finger_response(),
            });
            println!("{}", serde_json::to_string_pretty(&out).unwrap_or_default());
            std::process::ExitCode::SUCCESS
        }
        Cmd::Render {
            task,
            seed,
            columns,
            out,
        } => {
            let Some(t) = Task::parse(&task) else {
                eprintln!("sim: unknown task {task:?} (known: reach, push, slide, pick_and_place)");
                return std::process::ExitCode::from(2);
            };
            match sim::render::render_scripted(t, seed, columns, &out) {
                Ok(ok) => {
                    println!(
                        "{}: {} ({})",
                        out.display(),
                        if ok { "success" } else { "no success" },
                        t.name()
                    );
                    std::process::ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("sim: cannot write {}: {e:#}", out.display());
                    std::process::ExitCode::FAILURE
                }
            }
        }
    }
}
