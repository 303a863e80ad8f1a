//! The final policy, kept on the head after the learner has gone. The
//! learner publishes its final snapshot once and exits; an actor behind a
//! link that was down at that moment, or one restarted after it, would
//! never receive it. So the launcher keeps the learner's own final
//! snapshot (signed by the learner: it is relayed as it came, nothing of
//! it is made here) and sends it again every second until every remote
//! actor reports that it holds it.

use anyhow::Result;
use protocol::PolicyHeader;
use protocol::transport::{self, Domain, SlicePublisher, SliceSubscriber};
use std::time::{Duration, Instant};

/// How often the final snapshot goes out again.
const RESEND_EVERY: Duration = Duration::from_secs(1);

pub struct FinalRelay {
    watch: SliceSubscriber<PolicyHeader>,
    key: Option<protocol::auth::VerifyingKey>,
    run_id: u64,
    learner_id: u64,
    held: Option<(PolicyHeader, Vec<f32>)>,
    publisher: Option<SlicePublisher<PolicyHeader>>,
    last_sent: Option<Instant>,
    /// Times the final snapshot went out again.
    pub resent: u64,
}

impl FinalRelay {
    pub fn new(domain: &Domain, cfg: &protocol::RunConfig) -> Result<Self> {
        Ok(FinalRelay {
            watch: domain.policy_subscriber()?,
            key: cfg.policy_key(),
            run_id: cfg.run.run_id,
            learner_id: cfg.run.learner_id,
            held: None,
            publisher: None,
            last_sent: None,
            resent: 0,
        })
    }

    /// Looks at the newest snapshot; keeps it when it is the run learner's
    /// final one, signed by it. Others are not copied.
    pub fn watch(&mut self) {
        while let Ok(Some(s)) = self.watch.receive() {
            let h = *s.user_header();
            if h.flags & protocol::POLICY_FINAL == 0
                || h.run_id != self.run_id
                || h.learner_id != self.learner_id
            {
                continue;
            }
            let signed = match &self.key {
                Some(k) => protocol::auth::policy_signed(&h, s.payload(), k),
                None => true, // a run without keys: pieces started by hand
            };
            if signed
                && self
                    .held
                    .as_ref()
                    .is_none_or(|(o, _)| h.version >= o.version)
            {
                self.held = Some((h, s.payload().to_vec()));
            }
        }
    }

    /// The version of the final snapshot held, if any.
    pub fn version(&self) -> Option<u64> {
        self.held.as_ref().map(|(h, _)| h.version)
    }

    /// Sends the final snapshot again, once a second at most.
    pub fn resend(&mut self, domain: &Domain) -> Result<()> {
        let Some((h, payload)) = &self.held else {
            return Ok(());
        };
        if self.last_sent.is_some_and(|t| t.elapsed() < RESEND_EVERY) {
            return Ok(());
        }
        if self.publisher.is_none() {
            self.publisher = Some(domain.policy_publisher(payload.len())?);
        }
        if let Some(p) = &self.publisher {
            transport::send_slice(p, *h, payload)?;
            self.resent += 1;
        }
        self.last_sent = Some(Instant::now());
        Ok(())
    }
}
