//! Message layouts: fixed `#[repr(C)]` headers followed by one `[f32]`
//! slice. Receivers call the `validate_*` functions before touching a
//! payload; a failure is a counted, named [`Reject`], never a panic.

use crate::PROTOCOL_VERSION;
use crate::stats::{STATS_BOUND, Source, StatsMsg};
use iceoryx2::prelude::ZeroCopySend;

/// Flag on an episode: produced by the evaluator (never to be stored).
pub const EPISODE_TEST: u32 = 1;
/// Flag on a policy snapshot: the run's last; receivers finish and exit.
pub const POLICY_FINAL: u32 = 1;

/// Sizes that both ends derive from the run configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Dims {
    pub obs: usize,
    pub goal: usize,
    /// Floats per action (1 for a discrete action index).
    pub act: usize,
    pub max_steps: usize,
}

#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct EpisodeHeader {
    pub protocol_version: u32,
    pub flags: u32,
    pub run_id: u64,
    pub actor_id: u32,
    pub env_index: u32,
    pub episode_id: u64,
    pub policy_version: u64,
    pub steps: u32,
    pub obs_dim: u32,
    pub goal_dim: u32,
    pub act_dim: u32,
    /// 1 when the episode's final step is a success.
    pub success: u32,
    pub payload_len: u32,
    /// Tag of this header (with this field 0) and the payload, under the
    /// key of this actor's channel, which it and the replay alone hold
    /// (from the join token, for an actor behind a link: [`crate::auth`]).
    pub tag: crate::auth::Tag,
}

impl EpisodeHeader {
    /// The header of a `steps`-step episode of this run, with the layout
    /// fields filled in; the sender sets who, which and how it went.
    pub fn new(d: &Dims, run_id: u64, steps: usize) -> Self {
        EpisodeHeader {
            protocol_version: PROTOCOL_VERSION,
            run_id,
            steps: steps as u32,
            obs_dim: d.obs as u32,
            goal_dim: d.goal as u32,
            act_dim: d.act as u32,
            payload_len: episode_len(d, steps) as u32,
            ..Default::default()
        }
    }
}

/// Episode payload: `obs[(T+1)*O] | achieved[(T+1)*G] | desired[G] | actions[T*A]`.
pub fn episode_len(d: &Dims, steps: usize) -> usize {
    (steps + 1) * (d.obs + d.goal) + d.goal + steps * d.act
}

/// Borrowed parts of a validated episode payload.
#[derive(Debug, Clone, Copy)]
pub struct EpisodeView<'a> {
    pub steps: usize,
    pub obs: &'a [f32],
    pub achieved: &'a [f32],
    pub desired: &'a [f32],
    pub actions: &'a [f32],
}

impl<'a> EpisodeView<'a> {
    pub fn split(d: &Dims, steps: usize, p: &'a [f32]) -> Self {
        let (obs, rest) = p.split_at((steps + 1) * d.obs);
        let (achieved, rest) = rest.split_at((steps + 1) * d.goal);
        let (desired, actions) = rest.split_at(d.goal);
        EpisodeView {
            steps,
            obs,
            achieved,
            desired,
            actions,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct PolicyHeader {
    pub protocol_version: u32,
    pub flags: u32,
    pub run_id: u64,
    /// The run's learner (`run.learner_id`, handed out by the launcher):
    /// actors take snapshots from it only.
    pub learner_id: u64,
    pub version: u64,
    pub layout_hash: u64,
    /// Environment steps in replay when this snapshot was taken.
    pub env_steps: u64,
    pub updates: u64,
    /// `now_ns()` at the learner when sent: receivers measure delivery latency.
    pub sent_ns: u64,
    pub obs_dim: u32,
    pub goal_dim: u32,
    pub n_weights: u32,
    pub payload_len: u32,
    /// The learner's Ed25519 signature of this header (with this field 0)
    /// and the payload ([`crate::auth`]); 0 from a piece started by hand.
    pub signature: crate::auth::Signature,
}

impl PolicyHeader {
    /// The header of a snapshot of `n_weights` weights from this run's
    /// learner, stamped with the send time; the sender sets which snapshot.
    pub fn new(d: &Dims, run_id: u64, learner_id: u64, n_weights: usize) -> Self {
        PolicyHeader {
            protocol_version: PROTOCOL_VERSION,
            run_id,
            learner_id,
            sent_ns: crate::now_ns(),
            obs_dim: d.obs as u32,
            goal_dim: d.goal as u32,
            n_weights: n_weights as u32,
            payload_len: policy_len(d, n_weights) as u32,
            ..Default::default()
        }
    }
}

/// Policy payload: `obs_mean[O] | obs_std[O] | goal_mean[G] | goal_std[G] | weights[n]`.
pub fn policy_len(d: &Dims, n_weights: usize) -> usize {
    2 * (d.obs + d.goal) + n_weights
}

#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct BatchRequest {
    pub protocol_version: u32,
    pub batch_size: u32,
    pub run_id: u64,
    /// The run's learner (`run.learner_id`): replay serves no one else, so
    /// that a stranger's requests can neither take the rate limiter's
    /// budget nor crowd the learner's out of the queue.
    pub learner_id: u64,
    pub seq: u64,
    pub sent_ns: u64,
    /// Tag under the key replay and learner share ([`crate::auth`]).
    pub tag: crate::auth::Tag,
}

impl BatchRequest {
    /// Request `seq` of this run's learner, stamped with the send time.
    pub fn new(run_id: u64, learner_id: u64, batch_size: usize, seq: u64) -> Self {
        BatchRequest {
            protocol_version: PROTOCOL_VERSION,
            batch_size: batch_size as u32,
            run_id,
            learner_id,
            seq,
            sent_ns: crate::now_ns(),
            tag: [0; 2],
        }
    }
}

/// The replay's word to an actor that it took the actor's episodes up to
/// `episode_id` (the newest taken) out of its inbox. An actor behind a
/// link waits for it before it sends more than an inbox's worth, and sends
/// again what it never hears of: across a network nothing else pushes back
/// or tells a lost episode from one in flight.
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct InboxAck {
    pub protocol_version: u32,
    pub actor_id: u32,
    pub run_id: u64,
    pub episode_id: u64,
    /// Tag of this acknowledgement (with this field 0) under the key of the
    /// actor's channel, as its episodes carry.
    pub tag: crate::auth::Tag,
}

impl InboxAck {
    pub fn new(run_id: u64, actor_id: u32, episode_id: u64) -> Self {
        InboxAck {
            protocol_version: PROTOCOL_VERSION,
            actor_id,
            run_id,
            episode_id,
            tag: [0; 2],
        }
    }
}

impl crate::auth::Tagged for EpisodeHeader {
    fn tag_mut(&mut self) -> &mut crate::auth::Tag {
        &mut self.tag
    }
}

impl crate::auth::Tagged for InboxAck {
    fn tag_mut(&mut self) -> &mut crate::auth::Tag {
        &mut self.tag
    }
}

#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[repr(C)]
pub struct BatchHeader {
    pub protocol_version: u32,
    pub batch_size: u32,
    pub run_id: u64,
    pub seq: u64,
    /// When the learner sent the request this batch answers.
    pub request_sent_ns: u64,
    /// Transitions ever inserted (the run's environment-step count).
    pub env_steps: u64,
    pub episodes: u64,
    pub stored: u64,
    pub obs_dim: u32,
    pub goal_dim: u32,
    pub act_dim: u32,
    pub payload_len: u32,
    /// Tag of this header (with this field 0) and the payload, under the
    /// key replay and learner share ([`crate::auth`]).
    pub tag: crate::auth::Tag,
}

impl crate::auth::Tagged for BatchRequest {
    fn tag_mut(&mut self) -> &mut crate::auth::Tag {
        &mut self.tag
    }
}

impl crate::auth::Tagged for BatchHeader {
    fn tag_mut(&mut self) -> &mut crate::auth::Tag {
        &mut self.tag
    }
}

impl BatchHeader {
    /// The header of the batch answering `req`, with the layout fields
    /// filled in; the sender sets the replay's counters.
    pub fn answering(req: &BatchRequest, d: &Dims) -> Self {
        let b = req.batch_size as usize;
        BatchHeader {
            protocol_version: PROTOCOL_VERSION,
            batch_size: req.batch_size,
            run_id: req.run_id,
            seq: req.seq,
            request_sent_ns: req.sent_ns,
            obs_dim: d.obs as u32,
            goal_dim: d.goal as u32,
            act_dim: d.act as u32,
            payload_len: batch_len(d, b) as u32,
            ..Default::default()
        }
    }
}

/// Batch payload: `obs[B*O] | goal[B*G] | act[B*A] | reward[B] | next_obs[B*O] | done[B] | norm stats[2O+2G]`.
pub fn batch_len(d: &Dims, b: usize) -> usize {
    batch_columns(d, b).iter().sum::<usize>() + 2 * (d.obs + d.goal)
}

/// Lengths of the batch payload's columns, in order, before the normaliser
/// statistics: the one definition of the layout, for readers
/// ([`BatchView::split`]) and writers alike.
pub fn batch_columns(d: &Dims, b: usize) -> [usize; 6] {
    [b * d.obs, b * d.goal, b * d.act, b, b * d.obs, b]
}

#[derive(Debug, Clone, Copy)]
pub struct BatchView<'a> {
    pub batch: usize,
    pub obs: &'a [f32],
    pub goal: &'a [f32],
    pub act: &'a [f32],
    pub reward: &'a [f32],
    pub next_obs: &'a [f32],
    pub done: &'a [f32],
    pub norm: &'a [f32],
}

impl<'a> BatchView<'a> {
    pub fn split(d: &Dims, b: usize, p: &'a [f32]) -> Self {
        let [o, g, a, r, o2, dn] = batch_columns(d, b);
        let (obs, rest) = p.split_at(o);
        let (goal, rest) = rest.split_at(g);
        let (act, rest) = rest.split_at(a);
        let (reward, rest) = rest.split_at(r);
        let (next_obs, rest) = rest.split_at(o2);
        let (done, norm) = rest.split_at(dn);
        BatchView {
            batch: b,
            obs,
            goal,
            act,
            reward,
            next_obs,
            done,
            norm,
        }
    }
}

/// A batch payload being written, split into its columns (the layout of
/// [`batch_columns`]); the writer's side of [`BatchView`].
pub struct BatchOut<'a> {
    pub obs: &'a mut [f32],
    pub goal: &'a mut [f32],
    pub act: &'a mut [f32],
    pub reward: &'a mut [f32],
    pub next_obs: &'a mut [f32],
    pub done: &'a mut [f32],
}

impl<'a> BatchOut<'a> {
    /// The columns of a `b`-transition payload, and the room after them
    /// for the normaliser statistics.
    pub fn split(d: &Dims, b: usize, p: &'a mut [f32]) -> (Self, &'a mut [f32]) {
        let [o, g, a, r, o2, dn] = batch_columns(d, b);
        let (obs, rest) = p.split_at_mut(o);
        let (goal, rest) = rest.split_at_mut(g);
        let (act, rest) = rest.split_at_mut(a);
        let (reward, rest) = rest.split_at_mut(r);
        let (next_obs, rest) = rest.split_at_mut(o2);
        let (done, norm) = rest.split_at_mut(dn);
        (
            BatchOut {
                obs,
                goal,
                act,
                reward,
                next_obs,
                done,
            },
            norm,
        )
    }
}

/// Why a message was refused. Each has its own counter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reject {
    Version,
    Run,
    Dims,
    Steps,
    Length,
    NonFinite,
    Layout,
    Flags,
    Action,
    Range,
    Identity,
    Unrequested,
    Unauthenticated,
}

impl Reject {
    pub const ALL: [Reject; 13] = [
        Reject::Version,
        Reject::Run,
        Reject::Dims,
        Reject::Steps,
        Reject::Length,
        Reject::NonFinite,
        Reject::Layout,
        Reject::Flags,
        Reject::Action,
        Reject::Range,
        Reject::Identity,
        Reject::Unrequested,
        Reject::Unauthenticated,
    ];
    pub fn name(self) -> &'static str {
        match self {
            Reject::Version => "protocol version mismatch",
            Reject::Run => "message from another run",
            Reject::Dims => "dimensions differ from the run's",
            Reject::Steps => "step count out of range",
            Reject::Length => "payload length does not match the header",
            Reject::NonFinite => "payload holds NaN or infinity",
            Reject::Layout => "network layout differs",
            Reject::Flags => "unknown flags",
            Reject::Action => "action outside the action space",
            Reject::Range => "a value no process of this kind can report",
            Reject::Identity => {
                "sender is not the run's (learner id, or a pid the launcher did not start)"
            }
            Reject::Unrequested => "a batch answering none of the learner's outstanding requests",
            Reject::Unauthenticated => "not signed or tagged with the run's key for it",
        }
    }
}

/// Counts rejects per reason and logs the first few of each.
#[derive(Debug, Default, Clone)]
pub struct RejectCounter {
    counts: [u64; Reject::ALL.len()],
}

impl RejectCounter {
    pub fn record(&mut self, what: &str, r: Reject) {
        let i = Reject::ALL.iter().position(|x| *x == r).unwrap_or(0);
        self.counts[i] += 1;
        if self.counts[i] <= 5 || self.counts[i].is_power_of_two() {
            tracing::warn!(reason = r.name(), count = self.counts[i], "rejected {what}");
        }
    }
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
    pub fn count(&self, r: Reject) -> u64 {
        self.counts[Reject::ALL.iter().position(|x| *x == r).unwrap_or(0)]
    }
}

/// Actions must lie in the action space: continuous entries in [-1, 1],
/// discrete ones an index in `0..n`. A finite but wild action would train
/// the critic on what no actor can do.
pub fn validate_actions(actions: &[f32], discrete: Option<usize>) -> Result<(), Reject> {
    let ok = match discrete {
        Some(n) => actions
            .iter()
            .all(|&a| a >= 0.0 && a < n as f32 && a.fract() == 0.0),
        None => actions.iter().all(|a| (-1.0..=1.0).contains(a)),
    };
    if ok { Ok(()) } else { Err(Reject::Action) }
}

fn all_finite(p: &[f32]) -> bool {
    p.iter().all(|v| v.is_finite())
}

pub fn validate_episode<'a>(
    h: &EpisodeHeader,
    payload: &'a [f32],
    d: &Dims,
    run_id: u64,
) -> Result<EpisodeView<'a>, Reject> {
    if h.protocol_version != PROTOCOL_VERSION {
        return Err(Reject::Version);
    }
    if h.run_id != run_id {
        return Err(Reject::Run);
    }
    if h.flags & !EPISODE_TEST != 0 {
        return Err(Reject::Flags);
    }
    if (h.obs_dim as usize, h.goal_dim as usize, h.act_dim as usize) != (d.obs, d.goal, d.act) {
        return Err(Reject::Dims);
    }
    let steps = h.steps as usize;
    if steps == 0 || steps > d.max_steps {
        return Err(Reject::Steps);
    }
    let len = episode_len(d, steps);
    if h.payload_len as usize != len || payload.len() != len {
        return Err(Reject::Length);
    }
    if !all_finite(payload) {
        return Err(Reject::NonFinite);
    }
    Ok(EpisodeView::split(d, steps, payload))
}

pub fn validate_policy<'a>(
    h: &PolicyHeader,
    payload: &'a [f32],
    d: &Dims,
    run_id: u64,
    layout_hash: u64,
    n_weights: usize,
) -> Result<(&'a [f32], &'a [f32]), Reject> {
    if h.protocol_version != PROTOCOL_VERSION {
        return Err(Reject::Version);
    }
    if h.run_id != run_id {
        return Err(Reject::Run);
    }
    if h.flags & !POLICY_FINAL != 0 {
        return Err(Reject::Flags);
    }
    if (h.obs_dim as usize, h.goal_dim as usize) != (d.obs, d.goal) {
        return Err(Reject::Dims);
    }
    if h.layout_hash != layout_hash || h.n_weights as usize != n_weights {
        return Err(Reject::Layout);
    }
    let len = policy_len(d, n_weights);
    if h.payload_len as usize != len || payload.len() != len {
        return Err(Reject::Length);
    }
    if !all_finite(payload) {
        return Err(Reject::NonFinite);
    }
    Ok(payload.split_at(2 * (d.obs + d.goal)))
}

/// Versions a learner may publish per second at the most: it publishes once
/// every `learner.publish_every` updates, a few thousand updates a second.
pub const MAX_VERSIONS_PER_S: f64 = 1000.0;
/// No run publishes more versions than this.
pub const MAX_VERSION: u64 = 1 << 40;

/// Whether a well-formed snapshot may be taken: it comes from the run's
/// learner, and its version lies no further ahead of the one held than the
/// learner could have gone since (`since_s` seconds; `restore_jump`: the
/// step a restored learner makes over its predecessor's versions).
pub fn check_snapshot(
    h: &PolicyHeader,
    learner_id: u64,
    held: Option<u64>,
    since_s: f64,
    restore_jump: u64,
) -> Result<(), Reject> {
    if h.learner_id != learner_id {
        return Err(Reject::Identity);
    }
    let reach = match held {
        Some(v) => v
            .saturating_add(restore_jump + 1)
            .saturating_add((MAX_VERSIONS_PER_S * since_s.clamp(0.0, 1e9)) as u64),
        None => MAX_VERSION,
    };
    if h.version > reach.min(MAX_VERSION) {
        return Err(Reject::Range);
    }
    Ok(())
}

/// An episode's observations and goals lie within the environment's bound
/// (its spec's `value_bound`): finite but absurd values would reach the
/// networks raw where inputs are not normalised.
pub fn validate_values(view: &EpisodeView, bound: f32) -> Result<(), Reject> {
    let within = |v: &[f32]| v.iter().all(|x| x.abs() <= bound);
    if within(view.obs) && within(view.achieved) && within(view.desired) {
        Ok(())
    } else {
        Err(Reject::Range)
    }
}

pub fn validate_batch<'a>(
    h: &BatchHeader,
    payload: &'a [f32],
    d: &Dims,
    run_id: u64,
    batch_size: usize,
) -> Result<BatchView<'a>, Reject> {
    if h.protocol_version != PROTOCOL_VERSION {
        return Err(Reject::Version);
    }
    if h.run_id != run_id {
        return Err(Reject::Run);
    }
    if (h.obs_dim as usize, h.goal_dim as usize, h.act_dim as usize) != (d.obs, d.goal, d.act) {
        return Err(Reject::Dims);
    }
    if h.batch_size as usize != batch_size {
        return Err(Reject::Steps);
    }
    let len = batch_len(d, batch_size);
    if h.payload_len as usize != len || payload.len() != len {
        return Err(Reject::Length);
    }
    if !all_finite(payload) {
        return Err(Reject::NonFinite);
    }
    let view = BatchView::split(d, batch_size, payload);
    // Normalised inputs divide by these: a zero would poison every weight.
    let (obs_std, goal_std) = (
        &view.norm[d.obs..2 * d.obs],
        &view.norm[2 * d.obs + d.goal..],
    );
    if !obs_std.iter().chain(goal_std).all(|&s| s > 0.0) {
        return Err(Reject::Range);
    }
    Ok(view)
}

/// What a batch's columns can truthfully hold, from the environment's spec.
#[derive(Debug, Clone, Copy)]
pub struct BatchBounds {
    /// `Some(n)`: actions are indices in `0..n`; else each in [-1, 1].
    pub discrete_actions: Option<usize>,
    /// Every reward lies in this closed range (`compute_reward`'s values).
    pub reward_range: (f32, f32),
    /// Observations, goals and the normaliser's means and stds lie within ±this.
    pub value_bound: f32,
}

/// Beside [`validate_batch`]'s shape checks: actions in the action space,
/// rewards in their range, dones 0 or 1, values within the bound. A batch
/// that fails would teach the learner something no environment can do.
pub fn validate_batch_values(v: &BatchView, b: &BatchBounds) -> Result<(), Reject> {
    validate_actions(v.act, b.discrete_actions)?;
    let (lo, hi) = b.reward_range;
    let bounded = |x: &[f32]| x.iter().all(|v| v.abs() <= b.value_bound);
    let plausible = v.reward.iter().all(|r| (lo..=hi).contains(r))
        && v.done.iter().all(|&d| d == 0.0 || d == 1.0)
        && bounded(v.obs)
        && bounded(v.goal)
        && bounded(v.next_obs)
        && bounded(v.norm);
    if !plausible {
        return Err(Reject::Range);
    }
    Ok(())
}

pub fn validate_request(
    r: &BatchRequest,
    run_id: u64,
    learner_id: u64,
    max_batch: usize,
) -> Result<(), Reject> {
    if r.protocol_version != PROTOCOL_VERSION {
        return Err(Reject::Version);
    }
    if r.run_id != run_id {
        return Err(Reject::Run);
    }
    if r.learner_id != learner_id {
        return Err(Reject::Identity);
    }
    if r.batch_size == 0 || r.batch_size as usize > max_batch {
        return Err(Reject::Steps);
    }
    Ok(())
}

/// An acknowledgement for one of this run's `actors` actors.
pub fn validate_ack(a: &InboxAck, run_id: u64, actors: usize) -> Result<(), Reject> {
    if a.protocol_version != PROTOCOL_VERSION {
        return Err(Reject::Version);
    }
    if a.run_id != run_id {
        return Err(Reject::Run);
    }
    if a.actor_id as usize >= actors {
        return Err(Reject::Identity);
    }
    Ok(())
}

pub fn validate_stats(s: &StatsMsg, run_id: u64) -> Result<Source, Reject> {
    if s.protocol_version != PROTOCOL_VERSION {
        return Err(Reject::Version);
    }
    if s.run_id != run_id {
        return Err(Reject::Run);
    }
    let src = Source::from_u32(s.source).ok_or(Reject::Flags)?;
    if !s.values.iter().all(|v| v.is_finite()) {
        return Err(Reject::NonFinite);
    }
    if !s.values.iter().all(|v| v.abs() <= STATS_BOUND) || !src.plausible(&s.values) {
        return Err(Reject::Range);
    }
    Ok(src)
}

#[cfg(test)]
mod tests {

    #[test]
    fn an_ack_names_an_actor_of_this_run() {
        let ok = InboxAck::new(7, 1, 42);
        assert_eq!(validate_ack(&ok, 7, 2), Ok(()));
        assert_eq!(validate_ack(&ok, 8, 2), Err(Reject::Run));
        assert_eq!(
            validate_ack(&InboxAck::new(7, 2, 42), 7, 2),
            Err(Reject::Identity)
        );
        let old = InboxAck {
            protocol_version: 2,
            ..ok
        };
        assert_eq!(validate_ack(&old, 7, 2), Err(Reject::Version));
    }

    use super::*;
    use crate::stats::*;

    const D: Dims = Dims {
        obs: 3,
        goal: 2,
        act: 1,
        max_steps: 4,
    };

    fn good(steps: u32) -> (EpisodeHeader, Vec<f32>) {
        let len = episode_len(&D, steps as usize);
        (
            EpisodeHeader {
                protocol_version: PROTOCOL_VERSION,
                flags: 0,
                run_id: 7,
                actor_id: 0,
                env_index: 0,
                episode_id: 1,
                policy_version: 0,
                steps,
                obs_dim: 3,
                goal_dim: 2,
                act_dim: 1,
                success: 0,
                payload_len: len as u32,
                tag: [0; 2],
            },
            (0..len).map(|i| i as f32).collect(),
        )
    }

    #[test]
    fn batch_layout_holds_columns_then_normaliser_statistics() {
        let b = 4;
        let p: Vec<f32> = (0..batch_len(&D, b)).map(|i| i as f32).collect();
        let v = BatchView::split(&D, b, &p);
        assert_eq!(
            (
                v.obs.len(),
                v.goal.len(),
                v.act.len(),
                v.reward.len(),
                v.next_obs.len(),
                v.done.len()
            ),
            (12, 8, 4, 4, 12, 4)
        );
        assert_eq!(v.norm.len(), 2 * (D.obs + D.goal));
        assert_eq!(*v.norm.last().unwrap() as usize, p.len() - 1);
    }

    #[test]
    fn accepts_a_good_episode_and_splits_it() {
        let (h, p) = good(4);
        let v = validate_episode(&h, &p, &D, 7).unwrap();
        assert_eq!(v.obs.len(), 15);
        assert_eq!(v.achieved.len(), 10);
        assert_eq!(v.desired, &[25.0, 26.0]);
        assert_eq!(v.actions.len(), 4);
    }

    #[test]
    fn actions_must_lie_in_the_action_space() {
        assert_eq!(validate_actions(&[-1.0, 0.3, 1.0], None), Ok(()));
        assert_eq!(validate_actions(&[0.2, 1.01], None), Err(Reject::Action));
        assert_eq!(validate_actions(&[0.0, 14.0], Some(15)), Ok(()));
        for bad in [15.0, -1.0, 2.5] {
            assert_eq!(validate_actions(&[bad], Some(15)), Err(Reject::Action));
        }
    }

    #[test]
    fn rejects_each_malformed_episode_case() {
        let check = |f: &dyn Fn(&mut EpisodeHeader, &mut Vec<f32>), want: Reject| {
            let (mut h, mut p) = good(3);
            f(&mut h, &mut p);
            assert_eq!(validate_episode(&h, &p, &D, 7).unwrap_err(), want);
        };
        check(&|h, _| h.protocol_version = 99, Reject::Version);
        check(&|h, _| h.run_id = 8, Reject::Run);
        check(&|h, _| h.flags = 4, Reject::Flags);
        check(&|h, _| h.obs_dim = 4, Reject::Dims);
        check(&|h, _| h.act_dim = 2, Reject::Dims);
        check(&|h, _| h.steps = 0, Reject::Steps);
        check(&|h, _| h.steps = 5, Reject::Steps);
        check(&|h, _| h.payload_len += 1, Reject::Length);
        check(&|_, p| p.truncate(p.len() - 1), Reject::Length);
        check(&|h, _| h.steps = 2, Reject::Length);
        check(&|_, p| p[3] = f32::NAN, Reject::NonFinite);
        check(&|_, p| p[0] = f32::INFINITY, Reject::NonFinite);
    }

    #[test]
    fn rejects_malformed_policy_batch_request_and_stats() {
        let n = 10;
        let len = policy_len(&D, n);
        let mut h = PolicyHeader {
            protocol_version: PROTOCOL_VERSION,
            flags: 0,
            run_id: 7,
            learner_id: 0,
            version: 1,
            layout_hash: 42,
            env_steps: 0,
            updates: 0,
            sent_ns: 0,
            obs_dim: 3,
            goal_dim: 2,
            n_weights: n as u32,
            payload_len: len as u32,
            signature: [0; 8],
        };
        let mut p = vec![0.5; len];
        let (norm, w) = validate_policy(&h, &p, &D, 7, 42, n).unwrap();
        assert_eq!((norm.len(), w.len()), (10, 10));
        assert_eq!(
            validate_policy(&h, &p, &D, 7, 43, n).unwrap_err(),
            Reject::Layout
        );
        assert_eq!(
            validate_policy(&h, &p, &D, 7, 42, 11).unwrap_err(),
            Reject::Layout
        );
        p[1] = f32::NAN;
        assert_eq!(
            validate_policy(&h, &p, &D, 7, 42, n).unwrap_err(),
            Reject::NonFinite
        );
        h.payload_len = 3;
        assert_eq!(
            validate_policy(&h, &p, &D, 7, 42, n).unwrap_err(),
            Reject::Length
        );

        let b = 4;
        let bl = batch_len(&D, b);
        let bh = BatchHeader {
            protocol_version: PROTOCOL_VERSION,
            batch_size: b as u32,
            run_id: 7,
            seq: 0,
            request_sent_ns: 0,
            env_steps: 0,
            episodes: 0,
            stored: 0,
            obs_dim: 3,
            goal_dim: 2,
            act_dim: 1,
            payload_len: bl as u32,
            tag: [0; 2],
        };
        let mut bp = vec![0.0; bl];
        let norm = bl - 2 * (D.obs + D.goal);
        bp[norm + D.obs..norm + 2 * D.obs].fill(1.0);
        bp[norm + 2 * D.obs + D.goal..].fill(1.0);
        assert!(validate_batch(&bh, &bp, &D, 7, b).is_ok());
        // A normaliser standard deviation of 0 (or below) would poison training.
        let mut zero_std = bp.clone();
        zero_std[norm + D.obs] = 0.0;
        assert_eq!(
            validate_batch(&bh, &zero_std, &D, 7, b).unwrap_err(),
            Reject::Range
        );
        assert_eq!(
            validate_batch(&bh, &bp, &D, 7, 5).unwrap_err(),
            Reject::Steps
        );
        assert_eq!(
            validate_batch(&bh, &bp[1..], &D, 7, b).unwrap_err(),
            Reject::Length
        );
        assert_eq!(validate_batch(&bh, &bp, &D, 6, b).unwrap_err(), Reject::Run);

        let r = BatchRequest {
            protocol_version: PROTOCOL_VERSION,
            batch_size: 0,
            run_id: 7,
            learner_id: 3,
            seq: 0,
            sent_ns: 0,
            tag: [0; 2],
        };
        assert_eq!(validate_request(&r, 7, 3, 256).unwrap_err(), Reject::Steps);
        let r = BatchRequest {
            batch_size: 1000,
            ..r
        };
        assert_eq!(validate_request(&r, 7, 3, 256).unwrap_err(), Reject::Steps);
        let r = BatchRequest {
            batch_size: 256,
            ..r
        };
        assert_eq!(validate_request(&r, 7, 3, 256), Ok(()));
        assert_eq!(
            validate_request(&r, 7, 2, 256).unwrap_err(),
            Reject::Identity
        );

        let mut s = StatsMsg {
            protocol_version: PROTOCOL_VERSION,
            source: 9,
            run_id: 7,
            source_id: 0,
            pid: 0,
            seq: 0,
            values: [0.0; STATS_VALUES],
            tag: [0; 2],
        };
        assert_eq!(validate_stats(&s, 7).unwrap_err(), Reject::Flags);
        s.source = 1;
        s.values[3] = f64::NAN;
        assert_eq!(validate_stats(&s, 7).unwrap_err(), Reject::NonFinite);
    }

    #[test]
    fn snapshots_come_from_the_runs_learner_and_move_forward_plausibly() {
        let h = |learner_id: u64, version: u64| PolicyHeader {
            learner_id,
            version,
            ..Default::default()
        };
        assert_eq!(check_snapshot(&h(5, 3), 5, Some(2), 0.1, 52), Ok(()));
        assert_eq!(
            check_snapshot(&h(6, 3), 5, Some(2), 0.1, 52),
            Err(Reject::Identity)
        );
        // A restored learner's jump passes; u64::MAX never does.
        assert_eq!(check_snapshot(&h(5, 55), 5, Some(2), 0.0, 52), Ok(()));
        assert_eq!(
            check_snapshot(&h(5, 56), 5, Some(2), 0.0, 52),
            Err(Reject::Range)
        );
        assert_eq!(check_snapshot(&h(5, 1_002), 5, Some(2), 1.0, 0), Ok(()));
        assert_eq!(
            check_snapshot(&h(5, u64::MAX), 5, Some(2), 1e9, 52),
            Err(Reject::Range)
        );
        assert_eq!(
            check_snapshot(&h(5, u64::MAX), 5, None, 0.0, 52),
            Err(Reject::Range)
        );
        assert_eq!(check_snapshot(&h(5, 7_000), 5, None, 0.0, 52), Ok(()));
    }

    #[test]
    fn episode_values_stay_within_the_environments_bound() {
        let (h, mut p) = good(2);
        let bound = p.len() as f32;
        let view = validate_episode(&h, &p, &D, 7).unwrap();
        assert_eq!(validate_values(&view, bound), Ok(()));
        assert_eq!(validate_values(&view, 1.0), Err(Reject::Range));
        p[1] = 1e30;
        let view = validate_episode(&h, &p, &D, 7).unwrap();
        assert_eq!(validate_values(&view, bound), Err(Reject::Range));
        assert_eq!(validate_values(&view, f32::MAX), Ok(()));
    }

    #[test]
    fn stats_values_must_be_ones_a_process_could_report() {
        let msg = |source: Source, slot: Option<usize>, v: f64| {
            let mut m = StatsMsg {
                protocol_version: PROTOCOL_VERSION,
                run_id: 7,
                source: source as u32,
                values: [0.0; STATS_VALUES],
                ..Default::default()
            };
            m.values[slot.unwrap_or(STATS_VALUES - 1)] = v;
            validate_stats(&m, 7)
        };
        // A finite but absurd env-step count, negative counters, a rate above 1.
        let steps = ActorStats::slot("env_steps");
        assert_eq!(msg(Source::Actor, steps, -1e300), Err(Reject::Range));
        assert_eq!(
            msg(
                Source::Replay,
                ReplayStats::slot("inserted_transitions"),
                1e300
            ),
            Err(Reject::Range)
        );
        assert_eq!(
            msg(Source::Actor, ActorStats::slot("episodes"), -1.0),
            Err(Reject::Range)
        );
        assert_eq!(
            msg(Source::Evaluator, EvalStats::slot("success_rate"), 1.5),
            Err(Reject::Range)
        );
        assert_eq!(
            msg(Source::Evaluator, EvalStats::slot("is_final"), 0.5),
            Err(Reject::Range)
        );
        // What real processes send passes: the learner's Q values are negative.
        assert_eq!(
            msg(Source::Learner, LearnerStats::slot("mean_q"), -12.5),
            Ok(Source::Learner)
        );
        assert_eq!(
            msg(Source::Learner, LearnerStats::slot("actor_loss"), -3.0),
            Ok(Source::Learner)
        );
        assert_eq!(msg(Source::Actor, steps, 3e6), Ok(Source::Actor));
        assert_eq!(
            msg(Source::Learner, LearnerStats::slot("loss"), -1.0),
            Err(Reject::Range)
        );
    }

    #[test]
    fn reject_counter_counts_per_reason() {
        let mut c = RejectCounter::default();
        c.record("episode", Reject::Length);
        c.record("episode", Reject::Length);
        c.record("episode", Reject::Run);
        assert_eq!(c.total(), 3);
        assert_eq!(c.count(Reject::Length), 2);
    }

    #[test]
    fn headers_have_no_padding_so_their_bytes_are_what_is_tagged() {
        use std::mem::size_of;
        assert_eq!(size_of::<PolicyHeader>(), 8 + 7 * 8 + 4 * 4 + 64);
        assert_eq!(size_of::<BatchRequest>(), 8 + 4 * 8 + 16);
        assert_eq!(size_of::<BatchHeader>(), 8 + 6 * 8 + 4 * 4 + 16);
        assert_eq!(size_of::<StatsMsg>(), 8 + 8 + 8 + 8 + 8 * STATS_VALUES + 16);
        assert_eq!(size_of::<EpisodeHeader>(), 8 + 8 + 8 + 8 + 8 + 6 * 4 + 16);
        assert_eq!(size_of::<InboxAck>(), 8 + 8 + 8 + 16);
    }
}
