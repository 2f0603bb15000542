//! Transport measurements (no timed assertions; these were ignored tests before,
//! issue 12):
//!
//! ```text
//! cargo bench -p v2xpnp-nodes --bench transport                      # all three
//! cargo bench -p v2xpnp-nodes --bench transport -- iceoryx2 dds_burst
//! ```
//!
//! - `iceoryx2` and `dds` (the latter inside a private network namespace): the
//!   latency of a 300 KB sample (the size of a BevFeature) published at 20 Hz (100
//!   samples), and a 5 MB cloud at 10 Hz for 3 s (delivered count, latency, achieved
//!   rate). Latency is receive time minus the publisher's timestamp, both from this
//!   host's clock; the publisher and subscriber are two transports (nodes,
//!   participants) of one process.
//! - `dds_burst` (in a namespace of its own): 300 x 500 KB back to back (reliable,
//!   keep last 300), with DDS's default pacing and without it.
//!
//! Each DDS measurement re-executes this binary with `--inside=NAME` in a private
//! network namespace of its own (`v2xpnp_nodes::netns::command`; root needed).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::print_stdout)]

use std::time::{Duration, Instant};

use v2xpnp_msgs::cdr;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_nodes::netns;
use v2xpnp_nodes::transport::dds::{DdsConfig, DdsTransport};
use v2xpnp_nodes::transport::iceoryx::{IceoryxConfig, IceoryxTransport};
use v2xpnp_nodes::transport::{Pacing, Transport, TransportExt};
use v2xpnp_ros::Qos;

const MEASUREMENTS: [&str; 3] = ["iceoryx2", "dds", "dds_burst"];

// The conformance suite's synthetic cloud, so the bench moves the same bytes.
#[path = "../tests/transport_suite/mod.rs"]
#[allow(unused_imports)]
mod transport_suite;
use transport_suite::cloud;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Publishes `count` samples of `len` bytes every `period` and reports.
fn measure(
    name: &str,
    tp: &dyn Transport,
    ts: &dyn Transport,
    len: usize,
    count: usize,
    period: Duration,
) {
    let topic = format!("/bench/s{len}");
    let qos = Qos::reliable(10);
    let mut sub = ts.subscriber::<PointCloud2>(&topic, &qos).unwrap();
    let publisher = tp.publisher::<PointCloud2>(&topic, &qos).unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while publisher.matched_subscribers() == 0 || sub.matched_publishers() == 0 {
        assert!(Instant::now() < deadline, "no connection");
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(500));
    let bytes = cdr::encode(&cloud(len, 1)).unwrap();
    let receiver = std::thread::spawn(move || {
        let mut latencies = Vec::new();
        let end = Instant::now() + period * count as u32 + Duration::from_secs(5);
        while latencies.len() < count && Instant::now() < end {
            if let Some(s) = sub
                .raw()
                .recv_raw_timeout(Duration::from_millis(100))
                .unwrap()
            {
                let source = s.info.source_time_ns.unwrap_or(s.info.receive_time_ns);
                latencies.push(s.info.receive_time_ns.saturating_sub(source) as f64 * 1e-6);
            }
        }
        latencies
    });
    let start = Instant::now();
    for i in 0..count {
        let at = start + period * i as u32;
        if let Some(wait) = at.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        publisher.raw().publish_raw(&bytes).unwrap();
    }
    let publish_secs = start.elapsed().as_secs_f64();
    let mut latencies = receiver.join().unwrap();
    let received = latencies.len();
    latencies.sort_by(|a, b| a.total_cmp(b));
    println!(
        "BENCH {name}: {len} B x {count} every {:?}: received {received}/{count}, latency ms p50 {:.3} p90 {:.3} max {:.3}, {:.1} MB/s offered",
        period,
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.9),
        latencies.last().copied().unwrap_or(f64::NAN),
        (len * count) as f64 / publish_secs / 1e6,
    );
}

fn run_all(name: &str, make: &dyn Fn() -> Box<dyn Transport>) {
    let (tp, ts) = (make(), make());
    measure(name, &*tp, &*ts, 300_000, 100, Duration::from_millis(50));
    measure(name, &*tp, &*ts, 5_000_000, 30, Duration::from_millis(100));
}

fn bench_iceoryx2() {
    let config = IceoryxConfig {
        prefix: format!("v2xt_bench_{}_", std::process::id()),
        ..IceoryxConfig::default()
    };
    run_all("iceoryx2", &|| {
        Box::new(IceoryxTransport::new(&config).unwrap())
    });
}

fn bench_dds() {
    run_all("dds", &|| {
        Box::new(DdsTransport::new(&DdsConfig::default()).unwrap())
    });
}

/// A burst of 300 x 500 KB back to back (reliable, keep last 300), with DDS's
/// default pacing and without it.
fn bench_dds_burst() {
    for (label, pacing) in [
        ("paced (default)", Pacing::default()),
        ("unpaced", Pacing::off()),
    ] {
        let config = DdsConfig {
            pacing,
            ..DdsConfig::default()
        };
        let tp = DdsTransport::new(&config).unwrap();
        let ts = DdsTransport::new(&config).unwrap();
        let topic = format!("/bench/burst_{}", label.len());
        let qos = Qos::reliable(300);
        let mut sub = ts.subscriber::<PointCloud2>(&topic, &qos).unwrap();
        let publisher = tp.publisher::<PointCloud2>(&topic, &qos).unwrap();
        let deadline = Instant::now() + Duration::from_secs(20);
        while publisher.matched_subscribers() == 0 || sub.matched_publishers() == 0 {
            assert!(Instant::now() < deadline, "no connection");
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(Duration::from_millis(500));
        let bytes = cdr::encode(&cloud(500_000, 2)).unwrap();
        let receiver = std::thread::spawn(move || {
            let mut n = 0;
            while sub
                .raw()
                .recv_raw_timeout(Duration::from_secs(3))
                .unwrap()
                .is_some()
            {
                n += 1;
            }
            n
        });
        let start = Instant::now();
        for _ in 0..300 {
            publisher.raw().publish_raw(&bytes).unwrap();
        }
        let secs = start.elapsed().as_secs_f64();
        let n = receiver.join().unwrap();
        println!(
            "BENCH dds burst {label}: 300 x 500 KB published in {secs:.2} s, received {n}/300"
        );
    }
}

/// Runs a DDS measurement in a private network namespace of its own: this binary
/// again, with `--inside=NAME`.
fn in_namespace(name: &str) {
    let exe = std::env::current_exe().unwrap();
    let status = netns::command(&exe)
        .arg(format!("--inside={name}"))
        .status()
        .unwrap_or_else(|e| panic!("cannot run unshare (util-linux, root needed): {e}"));
    assert!(
        status.success(),
        "{name} failed inside its network namespace ({status})"
    );
}

fn main() {
    let mut inside = None;
    let mut selected = Vec::new();
    for a in std::env::args().skip(1) {
        if let Some(name) = a.strip_prefix("--inside=") {
            inside = Some(name.to_string());
        } else if a.starts_with("--") {
            // `cargo bench` passes `--bench`.
        } else if MEASUREMENTS.contains(&a.as_str()) {
            selected.push(a);
        } else {
            panic!("unknown measurement {a:?}, expected some of {MEASUREMENTS:?}");
        }
    }
    if let Some(name) = inside {
        let isolation = netns::Isolation::check();
        assert!(
            isolation.is_private(),
            "--inside={name} outside a private network namespace: {:?}",
            isolation.problems()
        );
        match name.as_str() {
            "dds" => bench_dds(),
            "dds_burst" => bench_dds_burst(),
            other => panic!("--inside={other}: expected dds or dds_burst"),
        }
        return;
    }
    if selected.is_empty() {
        selected = MEASUREMENTS.iter().map(|m| m.to_string()).collect();
    }
    for m in &selected {
        match m.as_str() {
            "iceoryx2" => bench_iceoryx2(),
            name => in_namespace(name),
        }
    }
}
