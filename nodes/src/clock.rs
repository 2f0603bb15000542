//! The time a node runs on, injected so that the node logic runs the same on a bag
//! replay (sim time from `/clock`), live (the system clock) and in tests (a manual
//! clock).
//!
//! Nodes stamp their outputs with the stamps of their inputs; the clock only decides
//! when a fusion step stops waiting for late peers and notices time jumping back (a
//! bag that loops or restarts), which clears the nodes' state.

use std::fmt;
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

use v2xpnp_msgs::rosgraph_msgs::Clock as ClockMsg;
use v2xpnp_ros::{topics, Qos};

use crate::transport::{Result, Transport, TransportError, TransportExt, TypedSubscriber};

/// A backward jump of sim time larger than this clears a node's state (ns).
pub const JUMP_BACK_NS: i64 = 1_000_000_000;

/// ROS time as a node sees it.
pub trait Clock: Send + fmt::Debug {
    /// Now, in ns since the epoch; `None` while sim time has not started (no `/clock`
    /// received yet).
    fn now_ns(&mut self) -> Option<i64>;
    /// Takes the size of the largest backward jump (ns, positive) seen since the last
    /// call, if time went back by more than [`JUMP_BACK_NS`].
    fn take_jump_back(&mut self) -> Option<i64>;
}

/// The system clock (`use_sim_time: false`).
#[derive(Debug, Default, Clone, Copy)]
pub struct SystemClock;

impl Clock for SystemClock {
    fn now_ns(&mut self) -> Option<i64> {
        Some(
            SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_nanos() as i64)
                .unwrap_or(0),
        )
    }
    fn take_jump_back(&mut self) -> Option<i64> {
        None
    }
}

/// Sim time: the newest `/clock` message (`use_sim_time: true`).
#[derive(Debug)]
pub struct SimClock {
    sub: TypedSubscriber<ClockMsg>,
    now: Option<i64>,
    jump: Option<i64>,
}

impl SimClock {
    /// Subscribes to `/clock` on `transport`.
    ///
    /// # Errors
    ///
    /// When the subscription cannot be created.
    pub fn new(transport: &dyn Transport) -> Result<Self> {
        Ok(Self {
            sub: transport.subscriber::<ClockMsg>(topics::CLOCK, &Qos::reliable(10))?,
            now: None,
            jump: None,
        })
    }

    fn drain(&mut self) {
        loop {
            match self.sub.try_recv() {
                Ok(Some(m)) => self.set(m.msg.clock.as_nanos()),
                Ok(None) => return,
                Err(e @ TransportError::Decode { .. }) => tracing::warn!("{e}"),
                Err(e) => {
                    tracing::warn!("/clock: {e}");
                    return;
                }
            }
        }
    }

    fn set(&mut self, t: i64) {
        if let Some(now) = self.now {
            if now - t > JUMP_BACK_NS {
                self.jump = Some(self.jump.unwrap_or(0).max(now - t));
            }
        }
        self.now = Some(t);
    }
}

impl Clock for SimClock {
    fn now_ns(&mut self) -> Option<i64> {
        self.drain();
        self.now
    }
    fn take_jump_back(&mut self) -> Option<i64> {
        self.drain();
        self.jump.take()
    }
}

/// A clock the test sets by hand; clones share the time.
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    inner: Arc<Mutex<(Option<i64>, Option<i64>)>>,
}

impl ManualClock {
    /// A clock that has not started.
    pub fn new() -> Self {
        Self::default()
    }
    /// Sets the time (a jump back larger than [`JUMP_BACK_NS`] is reported).
    pub fn set(&self, t: i64) {
        let mut g = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(now) = g.0 {
            if now - t > JUMP_BACK_NS {
                g.1 = Some(now - t);
            }
        }
        g.0 = Some(t);
    }
}

impl Clock for ManualClock {
    fn now_ns(&mut self) -> Option<i64> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner()).0
    }
    fn take_jump_back(&mut self) -> Option<i64> {
        self.inner
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .1
            .take()
    }
}

/// The clock of a node: sim time from `/clock` on `transport` when `use_sim_time`,
/// else the system clock.
///
/// # Errors
///
/// When the `/clock` subscription cannot be created.
pub fn open(use_sim_time: bool, transport: &dyn Transport) -> Result<Box<dyn Clock>> {
    Ok(if use_sim_time {
        Box::new(SimClock::new(transport)?)
    } else {
        Box::new(SystemClock)
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::transport::inproc::InprocTransport;
    use v2xpnp_msgs::builtin_interfaces::Time;

    #[test]
    fn sim_time_follows_clock_and_reports_jumps_back() {
        let bus = InprocTransport::new();
        let mut clock = SimClock::new(&bus).unwrap();
        assert_eq!(clock.now_ns(), None);
        let p = bus
            .publisher::<ClockMsg>(topics::CLOCK, &Qos::reliable(10))
            .unwrap();
        for t in [5_000_000_000i64, 6_000_000_000, 5_900_000_000] {
            p.publish(&ClockMsg {
                clock: Time::from_nanos(t),
            })
            .unwrap();
        }
        assert_eq!(clock.now_ns(), Some(5_900_000_000));
        assert_eq!(clock.take_jump_back(), None, "0.1 s back is no jump");
        p.publish(&ClockMsg {
            clock: Time::from_nanos(1_000_000_000),
        })
        .unwrap();
        assert_eq!(clock.take_jump_back(), Some(4_900_000_000));
        assert_eq!(clock.take_jump_back(), None);
        assert_eq!(clock.now_ns(), Some(1_000_000_000));
    }

    #[test]
    fn manual_clock_is_shared_by_clones() {
        let c = ManualClock::new();
        let mut d = c.clone();
        assert_eq!(d.now_ns(), None);
        c.set(3_000_000_000);
        c.set(1_000_000_000);
        assert_eq!(d.now_ns(), Some(1_000_000_000));
        assert_eq!(d.take_jump_back(), Some(2_000_000_000));
    }
}
