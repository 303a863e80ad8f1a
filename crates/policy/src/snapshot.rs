//! Policy snapshots: the learner's [`PolicyOut`] sends them, every actor's
//! and the evaluator's [`PolicyIn`] takes the newest valid one. Both speak
//! of a snapshot through [`SnapshotInfo`], so what one side writes and the
//! other reads is one type.

use crate::PolicyNet;
use anyhow::Result;
use protocol::transport::{self, SlicePublisher, SliceSubscriber};
use protocol::{Dims, POLICY_FINAL, PolicyHeader, RejectCounter, RunConfig};
use std::time::Instant;

/// What a snapshot says beside its weights and normaliser statistics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SnapshotInfo {
    pub version: u64,
    /// The learner's env-step count when it sent the snapshot.
    pub env_steps: u64,
    pub updates: u64,
    /// The run's last policy: its budget is spent.
    pub final_: bool,
}

impl SnapshotInfo {
    fn of(h: &PolicyHeader) -> Self {
        SnapshotInfo {
            version: h.version,
            env_steps: h.env_steps,
            updates: h.updates,
            final_: h.flags & POLICY_FINAL != 0,
        }
    }
}

/// Where policy snapshots go, and what every snapshot of this run shares.
pub struct PolicyOut {
    pub publisher: SlicePublisher<PolicyHeader>,
    pub run_id: u64,
    pub learner_id: u64,
    pub dims: Dims,
    pub layout_hash: u64,
    /// The newest snapshot sent: what `resend` sends again.
    pub last: Option<(SnapshotInfo, Vec<f32>, Vec<f32>)>,
}

impl PolicyOut {
    /// Sends one snapshot (header, normaliser statistics, weights) and
    /// keeps a copy.
    pub fn send(&mut self, info: SnapshotInfo, norm: &[f32], weights: &[f32]) -> Result<()> {
        self.send_once(info, norm, weights)?;
        let (n, w) = match self.last.take() {
            Some((_, mut n, mut w)) => {
                n.clear();
                w.clear();
                n.extend_from_slice(norm);
                w.extend_from_slice(weights);
                (n, w)
            }
            None => (norm.to_vec(), weights.to_vec()),
        };
        self.last = Some((info, n, w));
        Ok(())
    }

    /// Sends the newest snapshot again, as it was; false with none sent yet.
    pub fn resend(&self) -> Result<bool> {
        match &self.last {
            Some((info, norm, weights)) => self.send_once(*info, norm, weights).map(|()| true),
            None => Ok(false),
        }
    }

    fn send_once(&self, info: SnapshotInfo, norm: &[f32], weights: &[f32]) -> Result<()> {
        let d = &self.dims;
        let len = protocol::policy_len(d, weights.len());
        let mut header = PolicyHeader {
            flags: if info.final_ { POLICY_FINAL } else { 0 },
            version: info.version,
            layout_hash: self.layout_hash,
            env_steps: info.env_steps,
            updates: info.updates,
            ..PolicyHeader::new(d, self.run_id, self.learner_id, weights.len())
        };
        if let Some(key) = &protocol::auth::keys().policy_signing {
            protocol::auth::sign_policy(&mut header, &[norm, weights], key);
        }
        transport::send_slice_with(&self.publisher, header, len, |buf| {
            let (n, w) = buf.split_at_mut(norm.len());
            n.copy_from_slice(norm);
            w.copy_from_slice(weights);
        })?;
        Ok(())
    }
}

/// Snapshot latencies an actor keeps for its percentiles.
const LATENCIES_KEPT: usize = 1000;

/// The newest policy a process that acts holds.
pub struct PolicyIn {
    pub net: PolicyNet,
    /// The snapshot loaded into `net`; none before the first.
    pub held: Option<SnapshotInfo>,
    /// Send-to-load time of the newest snapshot, milliseconds.
    pub latency_ms: f64,
    /// The same of the last `LATENCIES_KEPT` snapshots, oldest first.
    latencies: std::collections::VecDeque<f64>,
    /// When the held snapshot was taken (how far the learner can have gone since).
    taken: Instant,
    /// The run's policy key (`run.policy_key`): snapshots must be signed
    /// with its private half; none for pieces started by hand.
    key: Option<protocol::auth::VerifyingKey>,
}

impl PolicyIn {
    pub fn new(net: PolicyNet, cfg: &RunConfig) -> Self {
        PolicyIn {
            net,
            held: None,
            latency_ms: 0.0,
            latencies: Default::default(),
            taken: Instant::now(),
            key: cfg.policy_key(),
        }
    }

    /// Median and 99th percentile of the last `LATENCIES_KEPT` snapshots'
    /// send-to-load times, milliseconds (0 before the first).
    pub fn latency_percentiles(&self) -> (f64, f64) {
        let mut v: Vec<f64> = self.latencies.iter().copied().collect();
        if v.is_empty() {
            return (0.0, 0.0);
        }
        v.sort_by(f64::total_cmp);
        let at = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        (at(0.5), at(0.99))
    }

    pub fn version(&self) -> Option<u64> {
        self.held.map(|h| h.version)
    }

    /// The held snapshot's env steps; 0 before the first.
    pub fn env_steps(&self) -> u64 {
        self.held.map_or(0, |h| h.env_steps)
    }

    pub fn updates(&self) -> u64 {
        self.held.map_or(0, |h| h.updates)
    }

    /// Whether the held snapshot is the run's last.
    pub fn is_final(&self) -> bool {
        self.held.is_some_and(|h| h.final_)
    }

    /// Takes the newest valid snapshot waiting on the subscriber, if any:
    /// well-formed, from the run's learner, its version ahead of the one
    /// held by no more than the learner could have gone since. True when
    /// a new one was loaded.
    pub fn poll(
        &mut self,
        sub: &SliceSubscriber<PolicyHeader>,
        d: &Dims,
        cfg: &RunConfig,
        rejects: &mut RejectCounter,
    ) -> Result<bool> {
        let mut changed = false;
        // Bounded: a flood of snapshots cannot keep this process from its work.
        for _ in 0..64 {
            let Some(s) = sub
                .receive()
                .map_err(|e| anyhow::anyhow!("policy receive: {e:?}"))?
            else {
                break;
            };
            let h = *s.user_header();
            if self.version().is_some_and(|v| h.version <= v) {
                continue;
            }
            let checked = protocol::validate_policy(
                &h,
                s.payload(),
                d,
                cfg.run.run_id,
                self.net.layout_hash(),
                self.net.n_weights(),
            )
            .and_then(|parts| {
                // Whoever knows the run's fields can fill them in; only the
                // learner can sign.
                if let Some(key) = &self.key
                    && !protocol::auth::policy_signed(&h, s.payload(), key)
                {
                    return Err(protocol::Reject::Unauthenticated);
                }
                protocol::check_snapshot(
                    &h,
                    cfg.run.learner_id,
                    self.version(),
                    self.taken.elapsed().as_secs_f64(),
                    cfg.restore_version_jump(),
                )
                .map(|()| parts)
            });
            match checked {
                Ok((norm, weights)) => {
                    self.net.load(norm, weights);
                    self.held = Some(SnapshotInfo::of(&h));
                    self.latency_ms = protocol::now_ns().saturating_sub(h.sent_ns) as f64 / 1e6;
                    if self.latencies.len() == LATENCIES_KEPT {
                        self.latencies.pop_front();
                    }
                    self.latencies.push_back(self.latency_ms);
                    self.taken = Instant::now();
                    changed = true;
                }
                Err(r) => rejects.record("policy snapshot", r),
            }
        }
        Ok(changed)
    }
}
