//! Inputs a node waits for: when nothing has arrived on an input for [`SILENT_AFTER`]
//! (since the node started, or since its last message), the node logs which topic,
//! type and QoS it is waiting for, once, then every [`REPEAT`] while the input stays
//! silent, and once more when it comes back. A latched input (`/tf_static`, the map)
//! is watched until its first message only. Wall time: a replay that pauses is
//! reported the same way as a driver that never started.

use std::time::{Duration, Instant};

use v2xpnp_ros::{Durability, Qos, Reliability};

/// Silence on an input before the first log line.
pub const SILENT_AFTER: Duration = Duration::from_secs(5);

/// Silence between two log lines of the same input.
pub const REPEAT: Duration = Duration::from_secs(60);

/// `reliable, keep last 20`, `best effort, keep last 5`, `reliable, transient local,
/// keep last 1`: a QoS profile as a log line names it.
pub fn describe_qos(q: &Qos) -> String {
    let r = match q.reliability {
        Reliability::BestEffort => "best effort",
        Reliability::Reliable => "reliable",
        other => other.as_str(),
    };
    let d = match q.durability {
        Durability::TransientLocal => ", transient local",
        _ => "",
    };
    format!("{r}{d}, keep last {}", q.depth)
}

#[derive(Debug)]
struct Input {
    topic: String,
    type_name: &'static str,
    qos: Qos,
    latched: bool,
    hint: String,
    received: u64,
    last: Instant,
    last_log: Option<Instant>,
}

/// The inputs of one node (see the module docs).
#[derive(Debug)]
pub struct InputWatch {
    node: String,
    inputs: Vec<Input>,
}

/// One input as [`InputWatch::states`] reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputState {
    /// Which input.
    pub id: InputId,
    /// Its topic.
    pub topic: String,
    /// Messages received so far.
    pub received: u64,
    /// How long it has been silent, when at least [`SILENT_AFTER`].
    pub silent: Option<Duration>,
}

/// One input of an [`InputWatch`], returned by [`InputWatch::add`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InputId(usize);

impl InputWatch {
    /// No inputs yet, for the node `node` (its name prefixes the log lines).
    pub fn new(node: impl Into<String>) -> Self {
        Self {
            node: node.into(),
            inputs: Vec::new(),
        }
    }

    /// Watches `topic` of `type_name` subscribed with `qos`, from `now`; `hint` (may
    /// be empty) ends its log line.
    pub fn add(
        &mut self,
        topic: &str,
        type_name: &'static str,
        qos: &Qos,
        hint: &str,
        now: Instant,
    ) -> InputId {
        self.inputs.push(Input {
            topic: topic.to_owned(),
            type_name,
            qos: *qos,
            latched: qos.durability == Durability::TransientLocal,
            hint: hint.to_owned(),
            received: 0,
            last: now,
            last_log: None,
        });
        InputId(self.inputs.len() - 1)
    }

    /// `n` messages arrived on `id` at `now`; returns the line logged when the input
    /// comes back after a warning.
    pub fn seen(&mut self, id: InputId, n: usize, now: Instant) -> Option<String> {
        let node = &self.node;
        let i = self.inputs.get_mut(id.0)?;
        if n == 0 {
            return None;
        }
        i.received += n as u64;
        i.last = now;
        let back = i
            .last_log
            .take()
            .map(|_| format!("{node}: {} ({}) is arriving now", i.topic, i.type_name));
        if let Some(line) = &back {
            tracing::info!("{line}");
        }
        back
    }

    /// Messages received on `id` so far.
    pub fn received(&self, id: InputId) -> u64 {
        self.inputs.get(id.0).map_or(0, |i| i.received)
    }

    /// Every input at `now`, in the order they were added (for `/diagnostics`):
    /// `silent` is how long it has had nothing when that is at least
    /// [`SILENT_AFTER`] (a latched input that has arrived is never silent).
    pub fn states(&self, now: Instant) -> Vec<InputState> {
        self.inputs
            .iter()
            .enumerate()
            .map(|(k, i)| {
                let quiet = now.saturating_duration_since(i.last);
                InputState {
                    id: InputId(k),
                    topic: i.topic.clone(),
                    received: i.received,
                    silent: (!(i.latched && i.received > 0) && quiet >= SILENT_AFTER)
                        .then_some(quiet),
                }
            })
            .collect()
    }

    /// Logs (as warnings) the inputs that have been silent too long at `now`, and
    /// returns the lines.
    pub fn poll(&mut self, now: Instant) -> Vec<String> {
        let mut lines = Vec::new();
        for i in &mut self.inputs {
            if i.latched && i.received > 0 {
                continue;
            }
            let silent = now.saturating_duration_since(i.last);
            let due = match i.last_log {
                None => silent >= SILENT_AFTER,
                Some(at) => now.saturating_duration_since(at) >= REPEAT,
            };
            if !due {
                continue;
            }
            i.last_log = Some(now);
            let what = if i.received == 0 {
                "nothing received".to_string()
            } else {
                format!("nothing since {} messages", i.received)
            };
            let mut line = format!(
                "{}: waiting for {} ({}, {}): {what} for {:.0} s",
                self.node,
                i.topic,
                i.type_name,
                describe_qos(&i.qos),
                silent.as_secs_f64()
            );
            if !i.hint.is_empty() {
                line.push_str("; ");
                line.push_str(&i.hint);
            }
            tracing::warn!("{line}");
            lines.push(line);
        }
        lines
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn silent_inputs_are_named_once_then_rarely() {
        let t0 = Instant::now();
        let s = Duration::from_secs;
        let mut w = InputWatch::new("/cav1/agent_node");
        let clouds = w.add(
            "/cav1/lidar/points",
            "sensor_msgs/msg/PointCloud2",
            &Qos::sensor_data(),
            "",
            t0,
        );
        let tf = w.add(
            "/tf_static",
            "tf2_msgs/msg/TFMessage",
            &Qos::transient_local(),
            "",
            t0,
        );
        assert!(w.poll(t0 + s(4)).is_empty(), "not silent long enough");
        let lines = w.poll(t0 + s(5));
        assert_eq!(
            lines,
            [
                "/cav1/agent_node: waiting for /cav1/lidar/points (sensor_msgs/msg/PointCloud2, \
                 best effort, keep last 5): nothing received for 5 s",
                "/cav1/agent_node: waiting for /tf_static (tf2_msgs/msg/TFMessage, reliable, \
                 transient local, keep last 1): nothing received for 5 s",
            ]
        );
        assert!(w.poll(t0 + s(6)).is_empty(), "once");
        assert!(w.poll(t0 + s(64)).is_empty());
        assert_eq!(w.poll(t0 + s(65)).len(), 2, "then every REPEAT");
        // A latched input is done after its first message; a stream comes back and
        // can fall silent again.
        assert!(w.seen(tf, 1, t0 + s(66)).is_some());
        assert_eq!(
            w.seen(clouds, 3, t0 + s(66)).as_deref(),
            Some("/cav1/agent_node: /cav1/lidar/points (sensor_msgs/msg/PointCloud2) is arriving now")
        );
        assert_eq!(w.seen(clouds, 1, t0 + s(67)), None, "said once");
        assert_eq!(w.received(clouds), 4);
        assert!(w.poll(t0 + s(71)).is_empty());
        let lines = w.poll(t0 + s(72));
        assert_eq!(lines.len(), 1);
        assert!(
            lines[0].contains("nothing since 4 messages for 5 s"),
            "{}",
            lines[0]
        );
        let states = w.states(t0 + s(72));
        assert_eq!(states[0].id, clouds);
        assert_eq!((states[0].received, states[0].silent), (4, Some(s(5))));
        assert_eq!(
            (states[1].id, states[1].silent),
            (tf, None),
            "latched, arrived"
        );
        assert!(w
            .poll(t0 + s(300))
            .iter()
            .all(|l| !l.contains("/tf_static")));
    }

    #[test]
    fn qos_profiles_read_as_words() {
        assert_eq!(describe_qos(&Qos::reliable(20)), "reliable, keep last 20");
        let mut w = InputWatch::new("/n");
        let t0 = Instant::now();
        w.add(
            "/x",
            "std_msgs/msg/String",
            &Qos::reliable(20),
            "a reliable reader does not match best-effort writers",
            t0,
        );
        let lines = w.poll(t0 + SILENT_AFTER);
        assert!(lines[0].ends_with("; a reliable reader does not match best-effort writers"));
    }
}
