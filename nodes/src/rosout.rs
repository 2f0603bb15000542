//! `/rosout`: a node's log lines as `rcl_interfaces/msg/Log`, as rclcpp publishes
//! them, so `ros2 topic echo /rosout` and rqt_console show them.
//!
//! - [`RosoutLayer`] is a `tracing` layer (installed by
//!   [`crate::node::init_tracing`] beside the terminal output, behind the same
//!   level filter) that queues each event: level DEBUG 10 (TRACE too), INFO 20,
//!   WARN 30, ERROR 40 (`tracing` has no FATAL 50), the message with its other
//!   fields as `key=value`, the source file and line, the module path as
//!   `function`, and the wall-clock time of the event as `stamp` (rcutils stamps
//!   every record with the system time, also under `use_sim_time`).
//! - [`Rosout::start`] publishes the queue on `/rosout` ([`Qos::rosout`]: reliable,
//!   transient local, keep last 1000, lifespan 10 s) from a thread of its own, with
//!   `name` the node's logger name ([`logger_name`]: `cav1.agent_node` for
//!   `/cav1/agent_node`, as rcl names a node's logger). Lines logged before it
//!   starts (loading the model) are kept, the newest [`QUEUE_LINES`].
//! - Never blocks the node: a full queue drops the oldest line. Events of the DDS
//!   stack (`rustdds`, `ros2_client`, `mio`) and of the publishing thread itself
//!   are not queued, so publishing a line cannot log a line to publish.

use std::cell::Cell;
use std::collections::VecDeque;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, OnceLock};
use std::thread::JoinHandle;
use std::time::Duration;

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::layer::{Context, Layer};
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::rcl_interfaces::Log;
use v2xpnp_ros::{topics, Qos};

use crate::transport::{self, Transport, TransportExt, TypedPublisher};

/// Lines the queue keeps (rcl's `/rosout` history depth).
pub const QUEUE_LINES: usize = 1000;

/// How long [`Rosout`] waits, when dropped, for the readers to acknowledge the
/// last lines.
pub const FLUSH_WAIT: Duration = Duration::from_secs(1);

/// Targets whose events never go to `/rosout` (the DDS stack under the
/// publisher).
const SKIPPED_TARGETS: &[&str] = &["rustdds", "ros2_client", "mio"];

/// The logger name rcl gives the node `fqn`: without the leading `/`, the other
/// `/` as `.` (`/cav1/agent_node` is `cav1.agent_node`).
pub fn logger_name(fqn: &str) -> String {
    fqn.trim_start_matches('/').replace('/', ".")
}

/// The `rcl_interfaces/msg/Log` level of a `tracing` level.
pub fn level_byte(level: Level) -> u8 {
    match level {
        Level::ERROR => Log::ERROR,
        Level::WARN => Log::WARN,
        Level::INFO => Log::INFO,
        Level::DEBUG | Level::TRACE => Log::DEBUG,
    }
}

/// One queued line, everything but the logger name.
#[derive(Debug, Clone, PartialEq)]
struct Line {
    stamp_ns: i64,
    level: u8,
    msg: String,
    file: String,
    function: String,
    line: u32,
}

/// Log lines waiting for `/rosout`.
#[derive(Debug, Default)]
pub struct RosoutQueue {
    lines: Mutex<VecDeque<Line>>,
    ready: Condvar,
    dropped: AtomicU64,
}

impl RosoutQueue {
    fn lock(&self) -> MutexGuard<'_, VecDeque<Line>> {
        self.lines.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn push(&self, line: Line) {
        let mut lines = self.lock();
        if lines.len() >= QUEUE_LINES {
            lines.pop_front();
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
        lines.push_back(line);
        self.ready.notify_one();
    }

    /// Lines dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

thread_local! {
    /// Set on the publishing thread: its own events are not queued.
    static PUBLISHING: Cell<bool> = const { Cell::new(false) };
}

/// The `tracing` layer that queues events for `/rosout` (see the module docs).
#[derive(Debug, Clone)]
pub struct RosoutLayer {
    queue: Arc<RosoutQueue>,
}

impl RosoutLayer {
    /// A layer and the queue it fills.
    pub fn new() -> (Self, Arc<RosoutQueue>) {
        let queue = Arc::new(RosoutQueue::default());
        (
            Self {
                queue: Arc::clone(&queue),
            },
            queue,
        )
    }
}

struct Message {
    text: String,
    fields: String,
}

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.text, "{value:?}");
        } else {
            let _ = write!(self.fields, " {}={value:?}", field.name());
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.text.push_str(value);
        } else {
            let _ = write!(self.fields, " {}={value}", field.name());
        }
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        let target = meta.target();
        let skipped = SKIPPED_TARGETS.iter().any(|t| {
            target
                .strip_prefix(t)
                .is_some_and(|r| r.is_empty() || r.starts_with("::"))
        });
        // `log` records through tracing-log carry the `log` target: judge their
        // module path too.
        let module = meta.module_path().unwrap_or(target);
        let skipped = skipped
            || SKIPPED_TARGETS.iter().any(|t| {
                module
                    .strip_prefix(t)
                    .is_some_and(|r| r.is_empty() || r.starts_with("::"))
            });
        if skipped || PUBLISHING.with(Cell::get) {
            return;
        }
        let mut m = Message {
            text: String::new(),
            fields: String::new(),
        };
        event.record(&mut m);
        m.text.push_str(&m.fields);
        self.queue.push(Line {
            stamp_ns: transport::now_ns() as i64,
            level: level_byte(*meta.level()),
            msg: m.text,
            file: meta.file().unwrap_or_default().to_owned(),
            function: module.to_owned(),
            line: meta.line().unwrap_or(0),
        });
    }
}

static GLOBAL: OnceLock<Arc<RosoutQueue>> = OnceLock::new();

/// Makes `queue` the process's (what [`crate::node::init_tracing`] installs);
/// the first call wins.
pub fn set_global(queue: Arc<RosoutQueue>) {
    let _ = GLOBAL.set(queue);
}

/// The process's queue, if [`set_global`] was called.
pub fn global() -> Option<Arc<RosoutQueue>> {
    GLOBAL.get().cloned()
}

/// Publishes a [`RosoutQueue`] on `/rosout`; dropping it publishes what is left,
/// waits up to [`FLUSH_WAIT`] for the readers and stops.
#[derive(Debug)]
pub struct Rosout {
    stop: Arc<AtomicBool>,
    queue: Arc<RosoutQueue>,
    thread: Option<JoinHandle<()>>,
}

impl Rosout {
    /// Starts publishing `queue` on `transport`'s `/rosout`, the lines named
    /// `logger` ([`logger_name`]).
    ///
    /// # Errors
    ///
    /// When the publisher or its thread cannot be created.
    pub fn start(
        queue: Arc<RosoutQueue>,
        transport: &dyn Transport,
        logger: &str,
    ) -> transport::Result<Self> {
        let publisher = transport.publisher::<Log>(topics::ROSOUT, &Qos::rosout())?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, queue, logger) = (Arc::clone(&stop), Arc::clone(&queue), logger.to_owned());
            std::thread::Builder::new()
                .name("rosout".into())
                .spawn(move || publish_loop(&queue, &publisher, &logger, &stop))
                .map_err(|e| transport::TransportError::Backend {
                    backend: "rosout",
                    topic: topics::ROSOUT.into(),
                    action: "start the publishing thread",
                    message: e.to_string(),
                })?
        };
        Ok(Self {
            stop,
            queue,
            thread: Some(thread),
        })
    }
}

impl Drop for Rosout {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        self.queue.ready.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn publish_loop(
    queue: &RosoutQueue,
    publisher: &TypedPublisher<Log>,
    logger: &str,
    stop: &AtomicBool,
) {
    PUBLISHING.with(|p| p.set(true));
    loop {
        let (batch, stopping) = {
            let mut lines = queue.lock();
            while lines.is_empty() && !stop.load(Ordering::SeqCst) {
                lines = queue
                    .ready
                    .wait_timeout(lines, Duration::from_millis(200))
                    .map(|(l, _)| l)
                    .unwrap_or_else(|e| e.into_inner().0);
            }
            (
                lines.drain(..).collect::<Vec<_>>(),
                stop.load(Ordering::SeqCst),
            )
        };
        for l in batch {
            let msg = Log {
                stamp: Time::from_nanos(l.stamp_ns),
                level: l.level,
                name: logger.to_owned(),
                msg: l.msg,
                file: l.file,
                function: l.function,
                line: l.line,
            };
            if let Err(e) = publisher.publish(&msg) {
                // Not through tracing: that would queue another line.
                eprintln!("rosout: cannot publish a log line: {e}");
            }
        }
        if stopping {
            let _ = publisher.raw().flush(FLUSH_WAIT);
            return;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::transport::inproc::InprocTransport;
    use tracing_subscriber::prelude::*;

    #[test]
    fn names_and_levels_are_rcl_s() {
        assert_eq!(logger_name("/cav1/agent_node"), "cav1.agent_node");
        assert_eq!(logger_name("/fusion_node"), "fusion_node");
        assert_eq!(
            [
                Level::TRACE,
                Level::DEBUG,
                Level::INFO,
                Level::WARN,
                Level::ERROR
            ]
            .map(level_byte),
            [10, 10, 20, 30, 40]
        );
    }

    #[test]
    fn log_lines_reach_rosout() {
        let bus = InprocTransport::new();
        let mut sub = bus
            .subscriber::<Log>(topics::ROSOUT, &Qos::rosout())
            .unwrap();
        let (layer, queue) = RosoutLayer::new();
        let subscriber = tracing_subscriber::registry()
            .with(tracing_subscriber::filter::LevelFilter::INFO)
            .with(layer);
        let before = transport::now_ns() as i64;
        tracing::subscriber::with_default(subscriber, || {
            // Before the publisher starts: kept.
            tracing::warn!(steps = 3, "early {}", "line");
            let rosout = Rosout::start(Arc::clone(&queue), &bus, "cav1.agent_node").unwrap();
            tracing::info!("second");
            tracing::debug!("filtered out, as on the terminal");
            tracing::error!(target: "rustdds::network", "the DDS stack's own: skipped");
            tracing::error!("third");
            drop(rosout);
        });
        let got: Vec<Log> = std::iter::from_fn(|| sub.try_recv().unwrap().map(|r| r.msg)).collect();
        let texts: Vec<(&str, u8)> = got.iter().map(|l| (l.msg.as_str(), l.level)).collect();
        assert_eq!(
            texts,
            [("early line steps=3", 30), ("second", 20), ("third", 40)]
        );
        for l in &got {
            assert_eq!(l.name, "cav1.agent_node");
            assert!(l.file.ends_with("rosout.rs") && l.line > 0, "{l:?}");
            assert_eq!(l.function, "v2xpnp_nodes::rosout::tests");
            assert!(l.stamp.as_nanos() >= before);
        }
        assert_eq!(queue.dropped(), 0);
    }

    #[test]
    fn a_full_queue_drops_the_oldest() {
        let q = RosoutQueue::default();
        for i in 0..QUEUE_LINES + 5 {
            q.push(Line {
                stamp_ns: i as i64,
                level: 20,
                msg: String::new(),
                file: String::new(),
                function: String::new(),
                line: 0,
            });
        }
        assert_eq!(q.dropped(), 5);
        let lines = q.lock();
        assert_eq!(lines.len(), QUEUE_LINES);
        assert_eq!(lines.front().map(|l| l.stamp_ns), Some(5));
    }
}
