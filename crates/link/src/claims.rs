//! Which actor ids each actor host runs, as the head's link keeps them: an
//! actor host names its ids (and a random id of its own, kept across its
//! link's restarts) when it asks for the run's configuration, and is
//! refused ids that the head runs itself or that another host's actors
//! still report under.

use std::collections::HashMap;
use std::ops::Range;
use std::time::{Duration, Instant};

/// An actor whose stats came within this long still runs.
pub const ACTIVE_FOR: Duration = Duration::from_secs(10);

#[derive(Default)]
pub struct Claims {
    /// Per actor id: the host that claimed it ("" when its actor reported
    /// before any host claimed it) and when its stats last came.
    ids: HashMap<u32, (String, Option<Instant>)>,
}

impl Claims {
    /// An actor of `id` reported at `now`.
    pub fn active(&mut self, id: u32, now: Instant) {
        self.ids
            .entry(id)
            .or_insert_with(|| (String::new(), None))
            .1 = Some(now);
    }

    /// Host `host` asks for `ids`; the head's actor hosts may run `remote`.
    /// Err: why not.
    pub fn claim(
        &mut self,
        host: &str,
        ids: &Range<u32>,
        remote: &Range<u32>,
        now: Instant,
    ) -> Result<(), String> {
        if host.is_empty() {
            return Err("an actor host names a host id of its own".into());
        }
        if ids.is_empty() || ids.start < remote.start || ids.end > remote.end {
            return Err(format!(
                "actor ids {}..{} are not the actor hosts' to run: they run {}..{} (the head runs 0..{} itself)",
                ids.start, ids.end, remote.start, remote.end, remote.start
            ));
        }
        for id in ids.clone() {
            if let Some((owner, Some(seen))) = self.ids.get(&id)
                && owner != host
                && now.saturating_duration_since(*seen) < ACTIVE_FOR
            {
                return Err(format!(
                    "actor {id} already runs on another actor host (it reported {:.0} s ago): give this host ids no other runs",
                    now.saturating_duration_since(*seen).as_secs_f64()
                ));
            }
        }
        // A claim counts as its actors' word until they report: a second
        // host for the same ids is refused before they have started.
        for id in ids.clone() {
            let e = self.ids.entry(id).or_insert_with(|| (String::new(), None));
            e.0 = host.to_string();
            e.1 = Some(e.1.map_or(now, |seen| seen.max(now)));
        }
        Ok(())
    }
}

/// The query parameters an actor host asks with, and their reading.
pub fn params(ids: &Range<u32>, host: &str) -> String {
    format!("ids={}..{};host={host}", ids.start, ids.end)
}

pub fn parse_ids(text: &str) -> Option<Range<u32>> {
    let (a, b) = text.split_once("..")?;
    Some(a.parse().ok()?..b.parse().ok()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_id_goes_to_one_host_while_its_actor_runs() {
        let mut c = Claims::default();
        let t = Instant::now();
        let remote = 2..6;
        assert!(c.claim("a", &(0..2), &remote, t).is_err(), "the head's own");
        assert!(c.claim("a", &(4..7), &remote, t).is_err(), "past the run's");
        c.claim("a", &(2..4), &remote, t).unwrap();
        // Refused before a's actors have reported at all.
        let e = c.claim("b", &(3..4), &remote, t).unwrap_err();
        assert!(e.contains("actor 3 already runs"), "{e}");
        assert!(c.claim("", &(4..5), &remote, t).is_err(), "no host id");
        c.active(2, t);
        let e = c.claim("b", &(2..3), &remote, t).unwrap_err();
        assert!(e.contains("actor 2 already runs"), "{e}");
        // The same host again (its link restarted), and another for free ids.
        c.claim("a", &(2..4), &remote, t).unwrap();
        c.claim("b", &(4..6), &remote, t).unwrap();
        // Once host a's actors are silent, its ids may go to another.
        c.claim("b", &(2..3), &remote, t + ACTIVE_FOR).unwrap();
        // An actor that reports without a claim holds its id too.
        c.active(5, t + ACTIVE_FOR);
        assert!(c.claim("c", &(5..6), &remote, t + ACTIVE_FOR).is_err());
        assert_eq!(parse_ids("2..4"), Some(2..4));
        assert_eq!(parse_ids("x"), None);
        assert_eq!(params(&(2..4), "ab"), "ids=2..4;host=ab");
    }
}
