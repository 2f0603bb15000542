//! One-off measurements (not run by default; no timed assertions):
//!
//! ```text
//! cargo test --release -p v2xpnp-nodes --test transport_bench -- --ignored --nocapture --test-threads=1
//! ```
//!
//! For iceoryx2 and DDS (the latter inside a private network namespace): the
//! latency of a 300 KB sample (the size of a BevFeature) published at 20 Hz, and a
//! 5 MB cloud at 10 Hz for 3 s (delivered count, latency, achieved rate). Latency is
//! receive time minus the publisher's timestamp, both from this host's clock; the
//! publisher and subscriber are two transports (nodes, participants) of one process.

#![allow(clippy::unwrap_used, clippy::expect_used)]

mod transport_suite;

use std::time::{Duration, Instant};

use v2xpnp_msgs::cdr;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_nodes::netns;
use v2xpnp_nodes::transport::dds::{DdsConfig, DdsTransport};
use v2xpnp_nodes::transport::iceoryx::{IceoryxConfig, IceoryxTransport};
use v2xpnp_nodes::transport::{Transport, TransportExt};
use v2xpnp_ros::Qos;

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
    let bytes = cdr::encode(&transport_suite::cloud(len, 1)).unwrap();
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

#[test]
#[ignore = "a measurement: run with --ignored --nocapture"]
fn bench_iceoryx2() {
    let config = IceoryxConfig {
        prefix: format!("v2xt_bench_{}_", std::process::id()),
        ..IceoryxConfig::default()
    };
    run_all("iceoryx2", &|| {
        Box::new(IceoryxTransport::new(&config).unwrap())
    });
}

#[test]
#[ignore = "a measurement: run with --ignored --nocapture"]
fn bench_dds() {
    if !netns::isolate("bench_dds") {
        return;
    }
    run_all("dds", &|| {
        Box::new(DdsTransport::new(&DdsConfig::default()).unwrap())
    });
}

/// A burst of 300 x 500 KB back to back (reliable, keep last 300), with DDS's
/// default pacing and without it.
#[test]
#[ignore = "a measurement: run with --ignored --nocapture"]
fn bench_dds_burst() {
    use v2xpnp_nodes::transport::Pacing;
    if !netns::isolate("bench_dds_burst") {
        return;
    }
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
        let bytes = cdr::encode(&transport_suite::cloud(500_000, 2)).unwrap();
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
