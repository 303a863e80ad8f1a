//! Property tests of every validator and of config parsing: whatever a
//! peer sends or a user writes, validation answers (never panics), and what
//! it accepts holds what the checks promise.

use crate::*;
use proptest::prelude::*;

const D: Dims = Dims {
    obs: 3,
    goal: 2,
    act: 1,
    max_steps: 6,
};

/// Any f32, the awkward ones often.
fn any_value() -> impl Strategy<Value = f32> {
    prop_oneof![
        400 => -1.0f32..1.0,
        4 => -2.0f32..2.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(-1e30f32),
        1 => any::<f32>(),
    ]
}

fn payload(max: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(any_value(), 0..max)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn episodes_are_answered_and_what_passes_is_whole(
        version in prop_oneof![4 => Just(PROTOCOL_VERSION), 1 => any::<u32>()],
        flags in prop_oneof![4 => Just(0u32), 1 => Just(EPISODE_TEST), 1 => any::<u32>()],
        run in prop_oneof![4 => Just(7u64), 1 => any::<u64>()],
        steps in prop_oneof![4 => 1u32..=6, 1 => 0u32..10],
        dims in prop_oneof![4 => Just((3u32, 2u32, 1u32)), 1 => (0u32..5, 0u32..5, 0u32..3)],
        declared in prop_oneof![4 => Just(None), 1 => any::<u32>().prop_map(Some)],
        raw in payload(120),
        exact in prop::bool::weighted(0.7),
        bound in 0.5f32..100.0,
    ) {
        // Mostly the length the header's steps ask for, so the checks past
        // the length are reached too.
        let mut p = raw;
        if exact {
            p.resize(episode_len(&D, steps as usize), 0.5);
        }
        let h = EpisodeHeader {
            protocol_version: version,
            flags,
            run_id: run,
            steps,
            obs_dim: dims.0,
            goal_dim: dims.1,
            act_dim: dims.2,
            payload_len: declared.unwrap_or(p.len() as u32),
            ..Default::default()
        };
        if let Ok(v) = validate_episode(&h, &p, &D, 7) {
            prop_assert!(v.steps >= 1 && v.steps <= D.max_steps);
            prop_assert_eq!(p.len(), episode_len(&D, v.steps));
            prop_assert!(p.iter().all(|x| x.is_finite()));
            if validate_values(&v, bound).is_ok() {
                prop_assert!(v.obs.iter().chain(v.achieved).chain(v.desired).all(|x| x.abs() <= bound));
            }
            for discrete in [None, Some(3usize)] {
                if validate_actions(v.actions, discrete).is_ok() {
                    let in_space = v.actions.iter().all(|&a| match discrete {
                        Some(n) => a >= 0.0 && a < n as f32 && a.fract() == 0.0,
                        None => (-1.0..=1.0).contains(&a),
                    });
                    prop_assert!(in_space);
                }
            }
        }
    }

    #[test]
    fn batches_are_answered_and_what_passes_is_plausible(
        run in prop_oneof![4 => Just(7u64), 1 => any::<u64>()],
        size in prop_oneof![4 => Just(4u32), 1 => 0u32..9],
        declared in prop_oneof![4 => Just(None), 1 => any::<u32>().prop_map(Some)],
        raw in payload(120),
        exact in prop::bool::weighted(0.7),
        discrete in prop_oneof![Just(None), Just(Some(3usize))],
    ) {
        let mut p = raw;
        if exact {
            p.resize(batch_len(&D, 4), 0.0);
        }
        let h = BatchHeader {
            protocol_version: PROTOCOL_VERSION,
            batch_size: size,
            run_id: run,
            obs_dim: 3,
            goal_dim: 2,
            act_dim: 1,
            payload_len: declared.unwrap_or(p.len() as u32),
            ..Default::default()
        };
        if let Ok(v) = validate_batch(&h, &p, &D, 7, 4) {
            prop_assert_eq!(p.len(), batch_len(&D, 4));
            prop_assert!(p.iter().all(|x| x.is_finite()));
            let bounds = BatchBounds { discrete_actions: discrete, reward_range: (-1.0, 0.0), value_bound: 1.5 };
            if validate_batch_values(&v, &bounds).is_ok() {
                prop_assert!(v.reward.iter().all(|r| (-1.0..=0.0).contains(r)));
                prop_assert!(v.done.iter().all(|&d| d == 0.0 || d == 1.0));
                prop_assert!(v.obs.iter().chain(v.next_obs).chain(v.goal).chain(v.norm).all(|x| x.abs() <= 1.5));
            }
        }
    }

    #[test]
    fn stats_are_answered_and_what_passes_is_in_range(
        source in 0u32..6,
        values in prop::collection::vec(
            prop_oneof![
                3 => (0u64..1_000_000).prop_map(|v| v as f64),
                2 => 0.0f64..1.0,
                1 => -1e300f64..1e300,
                1 => Just(f64::NAN),
                1 => Just(2e15),
            ],
            STATS_VALUES,
        ),
        pad in any::<bool>(),
    ) {
        let mut m = ReplayStats::default().message(7, 0, 1);
        m.source = source;
        m.values.copy_from_slice(&values);
        if pad {
            // As real senders do: the slots past the source's fields are 0.
            let used = match Source::from_u32(source) {
                Some(Source::Replay) => ReplayStats::NAMES.len(),
                Some(Source::Learner) => LearnerStats::NAMES.len(),
                Some(Source::Actor) => ActorStats::NAMES.len(),
                Some(Source::Evaluator) => EvalStats::NAMES.len(),
                None => STATS_VALUES,
            };
            m.values[used..].fill(0.0);
        }
        if let Ok(src) = validate_stats(&m, 7) {
            let signed = ["mean_q", "actor_loss"].map(LearnerStats::slot);
            for (i, v) in m.values.iter().enumerate() {
                prop_assert!(v.is_finite() && v.abs() <= STATS_BOUND);
                prop_assert!(*v >= 0.0 || (src == Source::Learner && signed.contains(&Some(i))));
            }
            if src == Source::Evaluator {
                prop_assert!((0.0..=1.0).contains(&m.values[EvalStats::slot("success_rate").unwrap_or(0)]));
            }
        }
    }

    #[test]
    fn snapshot_versions_move_forward_by_a_plausible_step(
        version in any::<u64>(),
        held in prop_oneof![Just(None), (0u64..1_000_000).prop_map(Some)],
        since in 0.0f64..100.0,
        jump in 0u64..100,
        id in prop_oneof![Just(5u64), any::<u64>()],
    ) {
        let h = PolicyHeader { version, learner_id: id, ..Default::default() };
        if check_snapshot(&h, 5, held, since, jump).is_ok() {
            prop_assert_eq!(id, 5);
            prop_assert!(version <= MAX_VERSION);
            if let Some(v) = held {
                prop_assert!(version <= v + jump + 1 + (MAX_VERSIONS_PER_S * since) as u64);
            }
        }
    }

    #[test]
    fn requests_are_answered(
        size in any::<u32>(),
        run in prop_oneof![Just(7u64), any::<u64>()],
        learner in prop_oneof![Just(3u64), any::<u64>()],
    ) {
        let r = BatchRequest {
            protocol_version: PROTOCOL_VERSION,
            batch_size: size,
            run_id: run,
            learner_id: learner,
            ..Default::default()
        };
        if validate_request(&r, 7, 3, 256).is_ok() {
            prop_assert!((1..=256).contains(&size) && run == 7 && learner == 3);
        }
    }
}

/// Every numeric setting the configuration range-checks.
const NUMERIC_KEYS: [&str; 32] = [
    "run.total_env_steps",
    "run.epoch_env_steps",
    "run.actors",
    "run.envs_per_actor",
    "run.eval_episodes",
    "run.stats_interval_ms",
    "run.watchdog_s",
    "env.bits",
    "replay.capacity",
    "replay.min_size",
    "replay.inbox_episodes",
    "replay.k",
    "replay.samples_per_insert",
    "replay.error_band",
    "replay.norm_clip_obs",
    "replay.norm_eps",
    "replay.snapshot_every_s",
    "learner.lr",
    "learner.adam_epsilon",
    "learner.gamma",
    "learner.polyak",
    "learner.batch_size",
    "learner.target_update_every",
    "learner.publish_every",
    "learner.checkpoint_every",
    "learner.keep_policy_every",
    "learner.prefetch",
    "learner.threads",
    "learner.norm_clip",
    "actor.random_eps",
    "actor.noise_std",
    "run.seed",
];

fn preset(name: &str) -> String {
    format!(
        "{}/../../deploy/presets/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn any_setting_is_taken_or_refused_by_name(
        key in prop::sample::select(&NUMERIC_KEYS[..]),
        value in prop_oneof![
            (-10i64..10).prop_map(|v| v.to_string()),
            any::<i64>().prop_map(|v| v.to_string()),
            (-1e3f64..1e3).prop_map(|v| format!("{v:?}")),
            Just("nan".to_string()),
            Just("inf".to_string()),
            Just("-inf".to_string()),
            Just("1e300".to_string()),
            Just("\"text\"".to_string()),
        ],
        name in prop::sample::select(&["bitflip15", "push"][..]),
    ) {
        match RunConfig::load(&preset(name), &[format!("{key}={value}")]) {
            Ok(cfg) => {
                // Taken: the rest of the run's arithmetic holds.
                prop_assert!(cfg.run.total_env_steps >= 1 && cfg.learner.batch_size >= 1);
                prop_assert!(cfg.learner.lr > 0.0 && cfg.learner.lr.is_finite());
                prop_assert!(cfg.replay.error_band.is_finite() && cfg.replay.snapshot_every_s > 0.0);
            }
            Err(e) => {
                let e = format!("{e:#}");
                let leaf = key.rsplit('.').next().unwrap();
                prop_assert!(e.contains(leaf), "{key}={value}: {e}");
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(10_000))]

    /// A run's `config.toml` cut short or with a byte changed anywhere is
    /// refused or read as a valid configuration; never a panic.
    #[test]
    fn a_damaged_config_file_is_refused_or_valid_never_a_panic(
        at in any::<prop::sample::Index>(),
        xor in 1u8..,
        truncate in any::<bool>(),
    ) {
        let text = RunConfig::load(&preset("push"), &[]).unwrap().to_toml();
        let mut bytes = text.into_bytes();
        let i = at.index(bytes.len());
        if truncate {
            bytes.truncate(i);
        } else {
            bytes[i] ^= xor;
        }
        if let Ok(cfg) = RunConfig::from_toml_str(&String::from_utf8_lossy(&bytes), &[]) {
            prop_assert!(cfg.run.total_env_steps >= 1 && cfg.learner.batch_size >= 1);
            prop_assert!(cfg.learner.lr > 0.0 && cfg.learner.lr.is_finite());
            prop_assert!(cfg.replay.error_band.is_finite() && cfg.replay.snapshot_every_s > 0.0);
        }
    }
}
