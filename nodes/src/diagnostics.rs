//! Operability as Autoware nodes have it: a `diagnostic_msgs/DiagnosticArray` on
//! `/diagnostics` once a second and the processing time of every step on
//! `~/debug/processing_time_ms`.
//!
//! - **`/diagnostics`** ([`DIAGNOSTICS_PERIOD`], wall time, so a paused replay still
//!   reports its silent inputs): one `DiagnosticStatus` per node, named as
//!   Autoware's `diagnostic_updater` names them, `<node name>: <check>`
//!   (`agent_node: node_status`), `hardware_id` the agent id, stamped with the
//!   node's clock (sim time under `use_sim_time`). Key-values: `steps`,
//!   `step_time_last_ms`, `step_time_mean_ms`, `step_time_max_ms` (mean and max over
//!   the last [`STEP_WINDOW`] steps), `step_time_budget_ms`, `inputs_silent` (topics
//!   with nothing for [`crate::watch::SILENT_AFTER`], with the seconds, or `none`),
//!   `received:<topic>` per input, `drops_total` and `drops:<reason>` per reason so
//!   far, then what the node adds (the fusion node: `peers_fused_last_step`,
//!   `peers_fused`, `peers_known`, `peers_known_ids`).
//! - **Level**: `ERROR` when the node cannot produce its output: its main input
//!   (the agent's clouds, the fusion node's features) is silent, or a drop of an
//!   [`ERROR_REASONS`] reason since the last report; `WARN` when the last step took
//!   longer than the budget, another input is silent, or something was dropped since
//!   the last report for a reason other than the node's expected ones (the fusion
//!   node's peer selection: `mode`, `stale`, `future`, `out_of_range`, `capacity`,
//!   which a peer out of range causes on every step); else `OK`. `message` names
//!   each cause (`OK` when there is none).
//! - **`~/debug/processing_time_ms`**: `tier4_debug_msgs/Float64Stamped` (Autoware's
//!   own type for this topic: same name, same layout, so Autoware's
//!   processing-time tools read it), one per step: the step's wall time in ms, stamped
//!   with the step's data stamp (the cloud's, the ego feature's), so a recording
//!   pairs it with the step's outputs.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tier4_debug_msgs::Float64Stamped;
use v2xpnp_ros::Qos;

use crate::drops::Drops;
use crate::node::Result;
use crate::transport::{Transport, TransportExt, TypedPublisher};
use crate::watch::{InputId, InputWatch};

/// Time between two `/diagnostics` messages of a node.
pub const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);

/// Steps the mean and max step time are taken over.
pub const STEP_WINDOW: usize = 20;

/// Drop reasons that make a node's status `ERROR`: no output can leave it.
pub const ERROR_REASONS: &[&str] = &["inference", "publish", "transport"];

/// The check's name after `<node name>: `.
pub const CHECK_NAME: &str = "node_status";

/// Step times: the last, and the mean and max over the last [`STEP_WINDOW`].
#[derive(Debug, Clone, Default)]
pub struct StepTimes {
    window: VecDeque<Duration>,
    steps: u64,
}

impl StepTimes {
    /// Records one step.
    pub fn record(&mut self, took: Duration) {
        if self.window.len() == STEP_WINDOW {
            self.window.pop_front();
        }
        self.window.push_back(took);
        self.steps += 1;
    }

    /// Steps recorded.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The last step (ms).
    pub fn last_ms(&self) -> Option<f64> {
        self.window.back().map(ms)
    }

    /// Mean over the window (ms).
    pub fn mean_ms(&self) -> Option<f64> {
        (!self.window.is_empty())
            .then(|| self.window.iter().map(ms).sum::<f64>() / self.window.len() as f64)
    }

    /// Max over the window (ms).
    pub fn max_ms(&self) -> Option<f64> {
        self.window.iter().map(ms).reduce(f64::max)
    }
}

fn ms(d: &Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn fmt_ms(v: Option<f64>) -> String {
    v.map_or_else(|| "none".into(), |v| format!("{v:.3}"))
}

/// A key-value of a status.
pub fn kv(key: impl Into<String>, value: impl ToString) -> KeyValue {
    KeyValue {
        key: key.into(),
        value: value.to_string(),
    }
}

/// What a node reports besides its timing, inputs and drops.
#[derive(Debug, Clone, Copy)]
pub struct Inputs<'a> {
    /// The node's inputs.
    pub watch: &'a InputWatch,
    /// The input without which the node produces nothing (silent: `ERROR`).
    pub main: InputId,
    /// Its drops.
    pub drops: &'a Drops,
    /// Drop reasons that are normal operation (no `WARN`).
    pub expected: &'a [&'a str],
}

/// A node's `/diagnostics` and processing-time publishers (see the module docs).
#[derive(Debug)]
pub struct Diagnostics {
    name: String,
    hardware_id: String,
    budget_ms: f64,
    diagnostics: TypedPublisher<DiagnosticArray>,
    processing_time: TypedPublisher<Float64Stamped>,
    times: StepTimes,
    next_at: Instant,
    drops_reported: BTreeMap<&'static str, u64>,
    published: u64,
}

/// `~` or `~/x` of the node `fqn` (`/cav1/agent_node`), for callers that did not
/// resolve the name through the node's configuration.
fn expand_private(topic: &str, fqn: &str) -> String {
    match topic.strip_prefix('~') {
        Some(rest) => format!("{}{rest}", fqn.trim_end_matches('/')),
        None => topic.to_owned(),
    }
}

impl Diagnostics {
    /// The publishers of the node `fqn` (`/cav1/agent_node`: its last segment names
    /// its status) for the agent `hardware_id`, with a step-time budget of
    /// `budget_ms`. `processing_time_topic` may be private (`~/debug/..`).
    ///
    /// # Errors
    ///
    /// When a publisher cannot be created.
    pub fn new(
        transport: &dyn Transport,
        fqn: &str,
        hardware_id: &str,
        budget_ms: f64,
        diagnostics_topic: &str,
        processing_time_topic: &str,
    ) -> Result<Self> {
        let diagnostics =
            transport.publisher::<DiagnosticArray>(diagnostics_topic, &Qos::reliable(10))?;
        let processing_time = transport.publisher::<Float64Stamped>(
            &expand_private(processing_time_topic, fqn),
            &Qos::reliable(10),
        )?;
        let short = fqn.rsplit('/').next().unwrap_or(fqn);
        Ok(Self {
            name: format!("{short}: {CHECK_NAME}"),
            hardware_id: hardware_id.to_owned(),
            budget_ms,
            diagnostics,
            processing_time,
            times: StepTimes::default(),
            next_at: Instant::now() + DIAGNOSTICS_PERIOD,
            drops_reported: BTreeMap::new(),
            published: 0,
        })
    }

    /// The status name, `<node name>: node_status`.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The step-time budget (ms) the status compares with.
    pub fn budget_ms(&self) -> f64 {
        self.budget_ms
    }

    /// Changes the step-time budget (a parameter set at run time).
    pub fn set_budget_ms(&mut self, budget_ms: f64) {
        self.budget_ms = budget_ms;
    }

    /// `/diagnostics` messages published so far.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// The step times so far.
    pub fn times(&self) -> &StepTimes {
        &self.times
    }

    /// One step at `stamp_ns` took `took`: recorded and published on the
    /// processing-time topic (a failed publish is returned for the node to count).
    ///
    /// # Errors
    ///
    /// The transport's.
    pub fn step(
        &mut self,
        stamp_ns: i64,
        took: Duration,
    ) -> std::result::Result<(), crate::transport::TransportError> {
        self.times.record(took);
        self.processing_time.publish(&Float64Stamped {
            stamp: Time::from_nanos(stamp_ns),
            data: ms(&took),
        })
    }

    /// Whether the next `/diagnostics` is due at `now`.
    pub fn due(&self, now: Instant) -> bool {
        now >= self.next_at
    }

    /// The node's status at `now` (see the module docs for the keys and levels);
    /// `extra` is appended. Remembers the drop counts, so the next status only
    /// looks at drops after this one.
    pub fn status(
        &mut self,
        now: Instant,
        inputs: Inputs<'_>,
        extra: Vec<KeyValue>,
    ) -> DiagnosticStatus {
        let mut level = DiagnosticStatus::OK;
        let mut causes: Vec<String> = Vec::new();
        let mut raise = |l: u8, cause: String, causes: &mut Vec<String>| {
            level = level.max(l);
            causes.push(cause);
        };
        let t = &self.times;
        let mut values = vec![
            kv("steps", t.steps()),
            kv("step_time_last_ms", fmt_ms(t.last_ms())),
            kv("step_time_mean_ms", fmt_ms(t.mean_ms())),
            kv("step_time_max_ms", fmt_ms(t.max_ms())),
            kv("step_time_budget_ms", format!("{:.3}", self.budget_ms)),
        ];
        if let Some(last) = t.last_ms().filter(|&l| l > self.budget_ms) {
            raise(
                DiagnosticStatus::WARN,
                format!(
                    "step time {last:.1} ms over the {:.1} ms budget",
                    self.budget_ms
                ),
                &mut causes,
            );
        }
        let states = inputs.watch.states(now);
        let silent: Vec<String> = states
            .iter()
            .filter_map(|s| {
                s.silent
                    .map(|d| format!("{} ({:.0} s)", s.topic, d.as_secs_f64()))
            })
            .collect();
        for s in &states {
            if let Some(d) = s.silent {
                let l = if s.id == inputs.main {
                    DiagnosticStatus::ERROR
                } else {
                    DiagnosticStatus::WARN
                };
                raise(
                    l,
                    format!("nothing on {} for {:.0} s", s.topic, d.as_secs_f64()),
                    &mut causes,
                );
            }
        }
        values.push(kv(
            "inputs_silent",
            if silent.is_empty() {
                "none".to_string()
            } else {
                silent.join(", ")
            },
        ));
        for s in &states {
            values.push(kv(format!("received:{}", s.topic), s.received));
        }
        let counts = inputs.drops.counts();
        values.push(kv("drops_total", counts.values().sum::<u64>()));
        for (reason, n) in counts {
            values.push(kv(format!("drops:{reason}"), n));
            let new = n - self.drops_reported.get(reason).copied().unwrap_or(0);
            if new == 0 || inputs.expected.contains(reason) {
                continue;
            }
            let l = if ERROR_REASONS.contains(reason) {
                DiagnosticStatus::ERROR
            } else {
                DiagnosticStatus::WARN
            };
            raise(
                l,
                format!("{new} dropped ({reason}) since the last report"),
                &mut causes,
            );
        }
        self.drops_reported = counts.clone();
        values.extend(extra);
        DiagnosticStatus {
            level,
            name: self.name.clone(),
            message: if causes.is_empty() {
                "OK".into()
            } else {
                causes.join("; ")
            },
            hardware_id: self.hardware_id.clone(),
            values,
        }
    }

    /// Publishes `status` on `/diagnostics`, stamped `stamp_ns` (the node's clock),
    /// and schedules the next one a period after `now`.
    ///
    /// # Errors
    ///
    /// The transport's.
    pub fn publish(
        &mut self,
        now: Instant,
        stamp_ns: i64,
        status: DiagnosticStatus,
    ) -> std::result::Result<(), crate::transport::TransportError> {
        self.next_at = now + DIAGNOSTICS_PERIOD;
        self.published += 1;
        self.diagnostics.publish(&DiagnosticArray {
            header: Header::new(Time::from_nanos(stamp_ns), ""),
            status: vec![status],
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::transport::inproc::InprocTransport;
    use crate::watch::SILENT_AFTER;
    use v2xpnp_msgs::diagnostic_msgs::DiagnosticStatus as S;

    fn value<'a>(s: &'a DiagnosticStatus, key: &str) -> &'a str {
        s.values
            .iter()
            .find(|v| v.key == key)
            .map(|v| v.value.as_str())
            .unwrap_or_else(|| panic!("no key {key} in {:?}", s.values))
    }

    #[test]
    fn levels_follow_budget_silence_and_drops() {
        let bus = InprocTransport::new();
        let mut times = bus
            .subscriber::<Float64Stamped>(
                "/cav1/agent_node/debug/processing_time_ms",
                &Qos::reliable(10),
            )
            .unwrap();
        let mut arrays = bus
            .subscriber::<DiagnosticArray>("/diagnostics", &Qos::reliable(10))
            .unwrap();
        let mut d = Diagnostics::new(
            &bus,
            "/cav1/agent_node",
            "cav1",
            100.0,
            "/diagnostics",
            "~/debug/processing_time_ms",
        )
        .unwrap();
        assert_eq!(d.name(), "agent_node: node_status");
        let t0 = Instant::now();
        let mut watch = InputWatch::new("/cav1/agent_node");
        let clouds = watch.add("/cav1/lidar/points", "x", &Qos::reliable(5), "", t0);
        let odom = watch.add(
            "/cav1/localization/odometry",
            "y",
            &Qos::reliable(5),
            "",
            t0,
        );
        let mut drops = Drops::new("/cav1/agent_node");

        // Nothing yet, nothing silent: OK.
        let s = d.status(
            t0,
            Inputs {
                watch: &watch,
                main: clouds,
                drops: &drops,
                expected: &[],
            },
            vec![kv("extra", 1)],
        );
        assert_eq!((s.level, s.message.as_str()), (S::OK, "OK"));
        assert_eq!(value(&s, "steps"), "0");
        assert_eq!(value(&s, "step_time_last_ms"), "none");
        assert_eq!(value(&s, "inputs_silent"), "none");
        assert_eq!(value(&s, "extra"), "1");
        assert_eq!(s.hardware_id, "cav1");

        // Steps within and then over the budget.
        d.step(5, Duration::from_millis(50)).unwrap();
        d.step(6, Duration::from_millis(150)).unwrap();
        let got = times.try_recv().unwrap().unwrap().msg;
        assert_eq!((got.stamp.as_nanos(), got.data), (5, 50.0));
        watch.seen(clouds, 2, t0);
        watch.seen(odom, 2, t0);
        let s = d.status(
            t0,
            Inputs {
                watch: &watch,
                main: clouds,
                drops: &drops,
                expected: &[],
            },
            vec![],
        );
        assert_eq!(s.level, S::WARN, "{}", s.message);
        assert!(s.message.contains("150.0 ms over the 100.0 ms budget"));
        assert_eq!(value(&s, "step_time_mean_ms"), "100.000");
        assert_eq!(value(&s, "step_time_max_ms"), "150.000");
        assert_eq!(value(&s, "received:/cav1/lidar/points"), "2");

        // A side input silent: WARN; the main one: ERROR. Expected drops do not
        // raise the level, others do once.
        d.step(7, Duration::from_millis(10)).unwrap();
        watch.seen(clouds, 1, t0 + SILENT_AFTER);
        drops.drop("out_of_range", "x");
        let s = d.status(
            t0 + SILENT_AFTER,
            Inputs {
                watch: &watch,
                main: clouds,
                drops: &drops,
                expected: &["out_of_range"],
            },
            vec![],
        );
        assert_eq!(s.level, S::WARN, "{}", s.message);
        assert_eq!(
            value(&s, "inputs_silent"),
            "/cav1/localization/odometry (5 s)"
        );
        assert_eq!(value(&s, "drops:out_of_range"), "1");
        drops.drop("no_odometry", "x");
        let later = t0 + SILENT_AFTER * 2;
        let s = d.status(
            later,
            Inputs {
                watch: &watch,
                main: clouds,
                drops: &drops,
                expected: &[],
            },
            vec![],
        );
        assert_eq!(s.level, S::ERROR, "{}", s.message);
        assert!(s.message.contains("nothing on /cav1/lidar/points for 5 s"));
        assert!(s
            .message
            .contains("1 dropped (no_odometry) since the last report"));
        assert!(!s.message.contains("out_of_range"), "{}", s.message);
        assert_eq!(value(&s, "drops_total"), "2");
        assert!(!d.due(t0));
        d.publish(later, 42, s).unwrap();
        assert!(!d.due(later) && d.due(later + DIAGNOSTICS_PERIOD));
        let a = arrays.try_recv().unwrap().unwrap().msg;
        assert_eq!(a.header.stamp.as_nanos(), 42);
        assert_eq!(a.status.len(), 1);
        assert_eq!(a.status[0].level, S::ERROR);
    }
}
