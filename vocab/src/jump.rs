//! Stamps that jump: a time series (odometry, a `/tf` edge, a sensor's clouds) whose
//! new sample is far from its newest either restarted (a bag that loops, a player
//! restarted at another instant, a sensor back after a long gap) or is one sample
//! with a wrong stamp. One sample cannot tell which, so a [`JumpGate`] holds it out
//! of the series (the caller drops it) and restarts the series only when the next
//! sample confirms the jump: it comes after the held one and within the gate's
//! forward bound of it. A sample near the series' newest again forgets the held
//! one, so one outlier stamp (an odometry stamped an hour ahead) evicts nothing.
//!
//! ```
//! use v2xpnp_vocab::jump::{Gate, JumpGate};
//!
//! const S: i64 = 1_000_000_000;
//! let mut g = JumpGate::new(S, S);
//! assert_eq!(g.check(None, 0), Gate::Take);
//! assert_eq!(g.check(Some(0), 3600 * S), Gate::Held { newest_ns: 0 }); // one outlier
//! assert_eq!(g.check(Some(0), S / 10), Gate::Take); // the series goes on
//! assert_eq!(g.check(Some(S / 10), -60 * S), Gate::Held { newest_ns: S / 10 });
//! assert_eq!(g.check(Some(S / 10), -60 * S + S / 10), Gate::Restart); // a real jump
//! ```

/// What [`JumpGate::check`] says of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gate {
    /// Within the bounds of the series' newest (or the series is empty): take it.
    Take,
    /// A jump from the newest (`newest_ns`) that no sample confirms yet: drop it;
    /// it is held to confirm a jump with the next sample.
    Held {
        /// The series' newest stamp (ns).
        newest_ns: i64,
    },
    /// The held sample and this one agree on a jump: restart the series from this
    /// sample (the held one was dropped).
    Restart,
}

/// One series' gate (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JumpGate {
    back_ns: i64,
    ahead_ns: i64,
    held: Option<i64>,
}

impl JumpGate {
    /// A sample more than `back_ns` before or `ahead_ns` after the newest is a jump.
    pub fn new(back_ns: i64, ahead_ns: i64) -> Self {
        Self {
            back_ns,
            ahead_ns,
            held: None,
        }
    }

    /// Where a sample at `t_ns` goes, given the series' newest stamp (`None`: empty).
    pub fn check(&mut self, newest_ns: Option<i64>, t_ns: i64) -> Gate {
        let Some(newest) = newest_ns else {
            self.held = None;
            return Gate::Take;
        };
        if t_ns >= newest.saturating_sub(self.back_ns)
            && t_ns <= newest.saturating_add(self.ahead_ns)
        {
            self.held = None;
            return Gate::Take;
        }
        match self.held {
            Some(h) if t_ns > h && t_ns.checked_sub(h).is_some_and(|d| d <= self.ahead_ns) => {
                self.held = None;
                Gate::Restart
            }
            _ => {
                self.held = Some(t_ns);
                Gate::Held { newest_ns: newest }
            }
        }
    }

    /// The stamp held, if any.
    pub fn held(&self) -> Option<i64> {
        self.held
    }

    /// Forgets the held sample (the series was cleared).
    pub fn clear(&mut self) {
        self.held = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: i64 = 1_000_000_000;

    #[test]
    fn outliers_either_way_are_held_and_forgotten() {
        let mut g = JumpGate::new(S, S);
        assert_eq!(g.check(Some(10 * S), 10 * S + S), Gate::Take, "the bound");
        assert_eq!(g.check(Some(10 * S), 9 * S), Gate::Take, "the bound");
        for outlier in [10 * S + S + 1, 9 * S - 1, i64::MAX, i64::MIN] {
            assert_eq!(
                g.check(Some(10 * S), outlier),
                Gate::Held { newest_ns: 10 * S }
            );
            assert_eq!(g.held(), Some(outlier));
            assert_eq!(g.check(Some(10 * S), 10 * S + 1), Gate::Take);
            assert_eq!(g.held(), None, "a sample near the newest forgets it");
        }
    }

    #[test]
    fn a_second_sample_confirms_a_jump() {
        let mut g = JumpGate::new(S, S);
        // A loop: back 60 s, then on from there.
        assert!(matches!(g.check(Some(60 * S), 0), Gate::Held { .. }));
        assert_eq!(g.check(Some(60 * S), S / 10), Gate::Restart);
        // Two outliers that do not agree restart nothing: each is held in turn.
        assert!(matches!(g.check(Some(S), 100 * S), Gate::Held { .. }));
        assert!(matches!(g.check(Some(S), 50 * S), Gate::Held { .. }));
        assert!(matches!(g.check(Some(S), 52 * S), Gate::Held { .. }));
        assert_eq!(g.check(Some(S), 52 * S + 1), Gate::Restart);
        // The same stamp twice is no confirmation.
        assert!(matches!(g.check(Some(S), 9 * S), Gate::Held { .. }));
        assert!(matches!(g.check(Some(S), 9 * S), Gate::Held { .. }));
        g.clear();
        assert_eq!(g.held(), None);
        assert_eq!(g.check(None, 123), Gate::Take);
    }
}
