//! Counting and logging what a node drops: every dropped input is counted under its
//! reason and logged as a `tracing` warning, at most once per reason every
//! [`LOG_INTERVAL`] (with the number dropped since), so a flood of bad input cannot
//! flood the log.

use std::collections::BTreeMap;
use std::fmt;
use std::time::{Duration, Instant};

/// Shortest time between two warnings of the same reason.
pub const LOG_INTERVAL: Duration = Duration::from_secs(5);

/// Drop counts by reason, with rate-limited warnings.
#[derive(Debug)]
pub struct Drops {
    node: String,
    counts: BTreeMap<&'static str, u64>,
    last_log: BTreeMap<&'static str, (Instant, u64)>,
}

impl Drops {
    /// Counters for the node `node` (its name prefixes the warnings).
    pub fn new(node: impl Into<String>) -> Self {
        Self {
            node: node.into(),
            counts: BTreeMap::new(),
            last_log: BTreeMap::new(),
        }
    }

    /// Counts one drop of `reason` and logs it with `detail` unless this reason was
    /// logged less than [`LOG_INTERVAL`] ago.
    pub fn drop(&mut self, reason: &'static str, detail: impl fmt::Display) {
        let n = self.counts.entry(reason).or_insert(0);
        *n += 1;
        let total = *n;
        let now = Instant::now();
        match self.last_log.get(reason) {
            Some((at, logged_total)) if now.duration_since(*at) < LOG_INTERVAL => {
                let _ = logged_total;
            }
            Some((_, logged_total)) => {
                let since = total - logged_total;
                tracing::warn!(
                    "{}: dropped ({reason}): {detail} [{since} of this kind since the last \
                     warning, {total} in all]",
                    self.node
                );
                self.last_log.insert(reason, (now, total));
            }
            None => {
                tracing::warn!("{}: dropped ({reason}): {detail}", self.node);
                self.last_log.insert(reason, (now, total));
            }
        }
    }

    /// Counts `n` drops of `reason` at once (messages known lost, such as a gap in a
    /// peer's sequence numbers), logged as [`Drops::drop`] logs one.
    pub fn drop_n(&mut self, reason: &'static str, n: u64, detail: impl fmt::Display) {
        if n == 0 {
            return;
        }
        *self.counts.entry(reason).or_insert(0) += n - 1;
        self.drop(reason, detail);
    }

    /// How many were dropped for `reason`.
    pub fn count(&self, reason: &str) -> u64 {
        self.counts.get(reason).copied().unwrap_or(0)
    }

    /// Every reason with its count.
    pub fn counts(&self) -> &BTreeMap<&'static str, u64> {
        &self.counts
    }

    /// `reason=count, ...` (empty when nothing was dropped).
    pub fn summary(&self) -> String {
        self.counts
            .iter()
            .map(|(r, n)| format!("{r}={n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_by_reason() {
        let mut d = Drops::new("/n");
        for i in 0..3 {
            d.drop("stale", i);
        }
        d.drop("decode", "x");
        assert_eq!(d.count("stale"), 3);
        assert_eq!(d.count("decode"), 1);
        assert_eq!(d.count("other"), 0);
        assert_eq!(d.summary(), "decode=1, stale=3");
        d.drop_n("lost", 5, "a gap");
        d.drop_n("lost", 0, "nothing");
        assert_eq!(d.count("lost"), 5);
        assert_eq!(d.counts().get("lost"), Some(&5));
    }
}
