//! The episode store and its hindsight sampler.
//!
//! Whole episodes are kept (T+1 observations and achieved goals, T actions,
//! the desired goal); capacity counts transitions and the oldest episodes go
//! first. Sampling picks a stored transition uniformly (an episode and a
//! step, weighted by length) and with probability `future_p` replaces its
//! goal as the strategy says; the reward is then recomputed by the
//! environment's `compute_reward(achieved, desired)`.

use protocol::config::HerStrategy;
use protocol::{BatchOut, Dims, EpisodeView};
use rand::Rng;
use std::collections::VecDeque;

#[derive(Debug, Clone)]
pub struct Episode {
    pub steps: usize,
    pub obs: Vec<f32>,
    pub achieved: Vec<f32>,
    pub desired: Vec<f32>,
    pub actions: Vec<f32>,
}

impl Episode {
    pub fn from_view(v: &EpisodeView) -> Self {
        Episode {
            steps: v.steps,
            obs: v.obs.to_vec(),
            achieved: v.achieved.to_vec(),
            desired: v.desired.to_vec(),
            actions: v.actions.to_vec(),
        }
    }
}

/// How goals are relabeled.
#[derive(Debug, Clone, Copy)]
pub struct Relabel {
    pub strategy: HerStrategy,
    pub future_p: f64,
    /// Whether a transition that reaches its (relabeled) goal is terminal.
    pub terminal_on_success: bool,
}

pub struct Store {
    dims: Dims,
    capacity: usize,
    episodes: VecDeque<Episode>,
    /// Global index of each stored episode's first transition.
    starts: VecDeque<u64>,
    stored: usize,
    next_start: u64,
    pub inserted_episodes: u64,
    pub evicted_episodes: u64,
}

impl Store {
    pub fn new(dims: Dims, capacity: usize) -> Self {
        Store {
            dims,
            capacity,
            episodes: VecDeque::new(),
            starts: VecDeque::new(),
            stored: 0,
            next_start: 0,
            inserted_episodes: 0,
            evicted_episodes: 0,
        }
    }

    /// A store as a snapshot left it: `episodes` oldest first, and the
    /// counters of everything ever inserted and evicted. Episodes beyond
    /// `capacity` (a smaller capacity than the snapshot's) are evicted.
    pub fn restore(
        dims: Dims,
        capacity: usize,
        episodes: Vec<Episode>,
        inserted_transitions: u64,
        inserted_episodes: u64,
        evicted_episodes: u64,
    ) -> Self {
        let held: u64 = episodes.iter().map(|e| e.steps as u64).sum();
        let mut s = Store::new(dims, capacity);
        s.next_start = inserted_transitions.saturating_sub(held);
        for e in episodes {
            s.insert(e);
        }
        s.next_start = s.next_start.max(inserted_transitions);
        s.inserted_episodes = inserted_episodes.max(s.inserted_episodes);
        s.evicted_episodes += evicted_episodes;
        s
    }

    pub fn dims(&self) -> Dims {
        self.dims
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Transitions stored now.
    pub fn len(&self) -> usize {
        self.stored
    }

    pub fn is_empty(&self) -> bool {
        self.stored == 0
    }

    pub fn episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Transitions ever inserted.
    pub fn inserted_transitions(&self) -> u64 {
        self.next_start
    }

    pub fn episode(&self, i: usize) -> &Episode {
        &self.episodes[i]
    }

    pub fn insert(&mut self, ep: Episode) {
        while self.stored + ep.steps > self.capacity {
            match self.episodes.pop_front() {
                Some(old) => {
                    self.starts.pop_front();
                    self.stored -= old.steps;
                    self.evicted_episodes += 1;
                }
                None => break,
            }
        }
        self.stored += ep.steps;
        self.starts.push_back(self.next_start);
        self.next_start += ep.steps as u64;
        self.episodes.push_back(ep);
        self.inserted_episodes += 1;
    }

    /// A stored transition, uniformly: (episode index, step).
    pub fn pick<R: Rng>(&self, rng: &mut R) -> (usize, usize) {
        let first = self.starts[0];
        let u = first + rng.random_range(0..self.stored as u64);
        let e = self.starts.partition_point(|&s| s <= u) - 1;
        (e, (u - self.starts[e]) as usize)
    }

    /// The goal transition (e, t) is trained on: the episode's own, or a
    /// replacement drawn by the strategy. Returns (episode, step) of the
    /// achieved goal to use, or None to keep the desired goal.
    pub fn relabel_source<R: Rng>(
        &self,
        rng: &mut R,
        e: usize,
        t: usize,
        r: &Relabel,
    ) -> Option<(usize, usize)> {
        if r.strategy == HerStrategy::None || !rng.random_bool(r.future_p) {
            return None;
        }
        let steps = self.episodes[e].steps;
        Some(match r.strategy {
            HerStrategy::Final => (e, steps),
            HerStrategy::Future => (e, rng.random_range(t + 1..=steps)),
            HerStrategy::Episode => (e, rng.random_range(0..=steps)),
            HerStrategy::Random => {
                let o = rng.random_range(0..self.episodes.len());
                (o, rng.random_range(0..=self.episodes[o].steps))
            }
            HerStrategy::None => unreachable!(),
        })
    }

    fn goal_of(&self, src: Option<(usize, usize)>, e: usize) -> &[f32] {
        let g = self.dims.goal;
        match src {
            None => &self.episodes[e].desired,
            Some((o, s)) => &self.episodes[o].achieved[s * g..(s + 1) * g],
        }
    }

    /// Fills `out` with `b` relabeled transitions.
    pub fn sample_batch<R: Rng>(
        &self,
        rng: &mut R,
        b: usize,
        relabel: &Relabel,
        reward: &dyn Fn(&[f32], &[f32]) -> f32,
        out: &mut BatchOut,
    ) {
        let Dims {
            obs: o,
            goal: g,
            act: a,
            ..
        } = self.dims;
        for i in 0..b {
            let (e, t) = self.pick(rng);
            let src = self.relabel_source(rng, e, t, relabel);
            let ep = &self.episodes[e];
            let goal = self.goal_of(src, e);
            out.obs[i * o..(i + 1) * o].copy_from_slice(&ep.obs[t * o..(t + 1) * o]);
            out.next_obs[i * o..(i + 1) * o].copy_from_slice(&ep.obs[(t + 1) * o..(t + 2) * o]);
            out.goal[i * g..(i + 1) * g].copy_from_slice(goal);
            out.act[i * a..(i + 1) * a].copy_from_slice(&ep.actions[t * a..(t + 1) * a]);
            // The reward of step t is earned by the goal achieved after it.
            let r = reward(&ep.achieved[(t + 1) * g..(t + 2) * g], goal);
            out.reward[i] = r;
            out.done[i] = (relabel.terminal_on_success && r == 0.0) as u8 as f32;
        }
    }

    /// The transitions the normaliser learns from when an episode arrives:
    /// each of its steps once, with the goal relabeled as sampling would.
    pub fn for_each_relabeled_step<R: Rng>(
        &self,
        rng: &mut R,
        e: usize,
        relabel: &Relabel,
        mut f: impl FnMut(&[f32], &[f32]),
    ) {
        let o = self.dims.obs;
        for t in 0..self.episodes[e].steps {
            let src = self.relabel_source(rng, e, t, relabel);
            f(
                &self.episodes[e].obs[t * o..(t + 1) * o],
                self.goal_of(src, e),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::SmallRng};

    const D: Dims = Dims {
        obs: 1,
        goal: 1,
        act: 1,
        max_steps: 10,
    };

    /// Episode `id` with `steps` steps: observation and achieved goal at
    /// step s both read `id * 100 + s`, so a sample tells where it came from.
    fn episode(id: usize, steps: usize) -> Episode {
        let v = |s: usize| (id * 100 + s) as f32;
        Episode {
            steps,
            obs: (0..=steps).map(v).collect(),
            achieved: (0..=steps).map(v).collect(),
            desired: vec![-1.0 - id as f32],
            actions: (0..steps).map(|s| s as f32).collect(),
        }
    }

    fn draw(strategy: HerStrategy, k: f64, n: usize) -> (Vec<(usize, usize, f32)>, Store) {
        let mut st = Store::new(D, 1000);
        for id in 0..5 {
            st.insert(episode(id, 4 + id));
        }
        let relabel = Relabel {
            strategy,
            future_p: 1.0 - 1.0 / (1.0 + k),
            terminal_on_success: true,
        };
        let mut rng = SmallRng::seed_from_u64(9);
        let mut buf = vec![0.0; protocol::batch_len(&D, n)];
        let (mut out, _) = BatchOut::split(&D, n, &mut buf);
        st.sample_batch(
            &mut rng,
            n,
            &relabel,
            &|a, d| if a == d { 0.0 } else { -1.0 },
            &mut out,
        );
        let rows = (0..n)
            .map(|i| {
                let o = out.obs[i] as usize;
                assert_eq!(out.next_obs[i] as usize, o + 1, "next observation follows");
                assert_eq!(out.act[i] as usize, o % 100, "action of the same step");
                let expect_r = if out.goal[i] == out.next_obs[i] {
                    0.0
                } else {
                    -1.0
                };
                assert_eq!(
                    out.reward[i], expect_r,
                    "reward from the next achieved goal"
                );
                assert_eq!(out.done[i], (expect_r == 0.0) as u8 as f32);
                (o / 100, o % 100, out.goal[i])
            })
            .collect();
        (rows, st)
    }

    /// Share of relabeled rows, and checks each one with `ok(ep, t, goal_ep, goal_step, steps)`.
    fn check(strategy: HerStrategy, ok: impl Fn(usize, usize, usize, usize, usize) -> bool) -> f64 {
        let n = 20_000;
        let (rows, st) = draw(strategy, 4.0, n);
        let mut relabeled = 0;
        for (e, t, g) in rows {
            if g < 0.0 {
                assert_eq!(g, -1.0 - e as f32, "kept goal is the episode's own");
                continue;
            }
            relabeled += 1;
            let (ge, gs) = (g as usize / 100, g as usize % 100);
            assert!(
                ok(e, t, ge, gs, st.episode(e).steps),
                "{strategy:?}: t={t} of ep {e} got goal {ge}/{gs}"
            );
        }
        relabeled as f64 / n as f64
    }

    #[test]
    fn future_draws_from_later_steps_of_the_same_episode() {
        let p = check(HerStrategy::Future, |e, t, ge, gs, steps| {
            ge == e && gs > t && gs <= steps
        });
        assert!((p - 0.8).abs() < 0.02, "future_p for k=4 is 0.8, saw {p}");
    }

    #[test]
    fn final_uses_the_last_achieved_goal() {
        let p = check(HerStrategy::Final, |e, _, ge, gs, steps| {
            ge == e && gs == steps
        });
        assert!((p - 0.8).abs() < 0.02);
    }

    #[test]
    fn episode_draws_anywhere_in_the_same_episode() {
        check(HerStrategy::Episode, |e, _, ge, gs, steps| {
            ge == e && gs <= steps
        });
    }

    #[test]
    fn random_draws_from_any_stored_episode() {
        let (rows, st) = draw(HerStrategy::Random, 4.0, 20_000);
        let mut from_other = 0;
        for (e, _, g) in rows.iter().copied().filter(|r| r.2 >= 0.0) {
            let (ge, gs) = (g as usize / 100, g as usize % 100);
            assert!(ge < 5 && gs <= st.episode(ge).steps);
            from_other += (ge != e) as usize;
        }
        assert!(
            from_other > 10_000,
            "most random goals come from other episodes: {from_other}"
        );
    }

    #[test]
    fn none_never_relabels() {
        let p = check(HerStrategy::None, |_, _, _, _, _| false);
        assert_eq!(p, 0.0);
    }

    #[test]
    fn future_steps_are_uniform_and_all_transitions_are_sampled() {
        // Episode of 4 steps alone; t=0 relabels to steps 1..=4 evenly, and
        // every step t in 0..4 (the last one included) is drawn.
        let mut st = Store::new(D, 100);
        st.insert(episode(0, 4));
        let relabel = Relabel {
            strategy: HerStrategy::Future,
            future_p: 1.0,
            terminal_on_success: false,
        };
        let mut rng = SmallRng::seed_from_u64(3);
        let mut t_counts = [0usize; 4];
        let mut g_counts = [0usize; 5];
        for _ in 0..40_000 {
            let (e, t) = st.pick(&mut rng);
            t_counts[t] += 1;
            if t == 0 {
                let (_, s) = st.relabel_source(&mut rng, e, t, &relabel).unwrap();
                g_counts[s] += 1;
            }
        }
        for c in t_counts {
            assert!((c as f64 - 10_000.0).abs() < 600.0, "{t_counts:?}");
        }
        assert_eq!(g_counts[0], 0);
        for c in &g_counts[1..] {
            assert!((*c as f64 - 2_500.0).abs() < 300.0, "{g_counts:?}");
        }
    }

    #[test]
    fn evicts_oldest_episodes_first_by_transition_count() {
        let mut st = Store::new(D, 10);
        st.insert(episode(0, 4));
        st.insert(episode(1, 4));
        assert_eq!((st.len(), st.episodes()), (8, 2));
        st.insert(episode(2, 4));
        assert_eq!((st.len(), st.episodes(), st.evicted_episodes), (8, 2, 1));
        assert_eq!(st.episode(0).obs[0], 100.0, "episode 0 went first");
        st.insert(episode(3, 9));
        assert_eq!((st.len(), st.episodes(), st.evicted_episodes), (9, 1, 3));
        assert_eq!(st.inserted_transitions(), 21);
        // Sampling still sees only what is stored.
        let mut rng = SmallRng::seed_from_u64(1);
        for _ in 0..100 {
            let (e, t) = st.pick(&mut rng);
            assert_eq!(e, 0);
            assert!(t < 9);
        }
    }
}
