//! The run's learning curve as a PNG: test success (bold, a dot per epoch)
//! and train success (pale) against environment steps, from 0 to the
//! budget, titled with the task, HER strategy and seed.

use plot::{Chart, Line};
use protocol::RunConfig;
use protocol::config::{EnvKind, HerStrategy};
use std::path::Path;

/// A metrics line's point on the curve: (env steps, test success, train success).
pub fn point(l: &crate::outputs::MetricsLine) -> (f64, f64, Option<f64>) {
    (l.env_steps as f64, l.test_success, l.train_success)
}

/// "push, HER future (k = 4)" or "bitflip n = 15, no HER": what a run trains.
pub fn describe(cfg: &RunConfig) -> String {
    let task = match cfg.env.kind {
        EnvKind::Bitflip => format!("bitflip n = {}", cfg.env.bits),
        // The HER paper's aid to exploration on this task (some training
        // episodes start with the cube between the fingers) changes what the
        // agent trains on: the figure says so.
        EnvKind::PickAndPlace if cfg.env.grasped_start > 0.0 => format!(
            "pick_and_place, cube held at {} of training starts",
            cfg.env.grasped_start
        ),
        EnvKind::Gymnasium => cfg.env.id.clone(),
        kind => kind.to_string(),
    };
    let her = match cfg.replay.strategy {
        HerStrategy::None => "no HER".to_string(),
        HerStrategy::Future | HerStrategy::Episode | HerStrategy::Random => format!(
            "HER {} (k = {})",
            format!("{:?}", cfg.replay.strategy).to_lowercase(),
            cfg.replay.k
        ),
        HerStrategy::Final => "HER final".to_string(),
    };
    format!("{task}, {her}")
}

/// Keys whose value a figure already shows: in `describe`, on the x axis
/// (the budget), or in the title's seeds.
const SHOWN: [&str; 6] = [
    "env.bits",
    "env.grasped_start",
    "replay.strategy",
    "replay.k",
    "run.total_env_steps",
    "run.seed",
];

/// The `--set` overrides (`key=value`) a figure's title must add to
/// `describe` for the reader to know what ran: those it does not show.
pub fn unshown(overrides: &[String]) -> Vec<&str> {
    overrides
        .iter()
        .map(String::as_str)
        .filter(|o| {
            !o.split_once('=')
                .is_some_and(|(k, _)| SHOWN.contains(&k.trim()))
        })
        .collect()
}

/// Points are (env steps, test success, train success if known).
pub fn draw(cfg: &RunConfig, points: &[(f64, f64, Option<f64>)], out: &Path) -> anyhow::Result<()> {
    let mut test = Line::new(
        "test success",
        plot::OURS,
        points.iter().map(|p| (p.0, p.1)).collect(),
    );
    test.dots = true;
    // Ours in every figure is one colour: train success is its pale twin.
    let mut train = Line::new(
        "train success (exploring)",
        plot::OURS,
        points
            .iter()
            .filter_map(|p| p.2.map(|t| (p.0, t)))
            .collect(),
    );
    train.width = 1;
    train.opacity = 0.5;
    let chart = Chart {
        title: format!("{}, seed {}", describe(cfg), cfg.run.seed),
        x_label: "environment steps".into(),
        y_label: "success rate".into(),
        x_range: (0.0, cfg.run.total_env_steps as f64),
        y_range: (0.0, 1.0),
        lines: vec![test, train],
        size: (720, 420),
    };
    plot::draw_chart(&chart, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_title_names_the_task_its_aid_and_the_strategy() {
        let pnp = RunConfig::load("pick_and_place", &[]).unwrap();
        assert_eq!(describe(&pnp), "pick_and_place, HER future (k = 4)");
        let held = RunConfig::load("pick_and_place", &["env.grasped_start=0.5".into()]).unwrap();
        assert_eq!(
            describe(&held),
            "pick_and_place, cube held at 0.5 of training starts, HER future (k = 4)"
        );
        let bits = RunConfig::load("bitflip15", &["replay.strategy=none".into()]).unwrap();
        assert_eq!(describe(&bits), "bitflip n = 15, no HER");
    }

    #[test]
    fn a_title_adds_the_overrides_it_does_not_show() {
        let sets: Vec<String> = [
            "env.bits=30",
            "run.total_env_steps=300000",
            "run.epoch_env_steps=15000",
        ]
        .map(String::from)
        .into();
        assert_eq!(unshown(&sets), ["run.epoch_env_steps=15000"]);
    }
}
