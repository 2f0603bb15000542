//! The conformance suite against DDS (ros2-client over RustDDS), a two-process
//! round trip, and the refusal to open a participant outside a private namespace.
//!
//! Every test that opens a participant re-executes itself inside its own network
//! namespace through [`netns::isolate`] (only `lo`, multicast routed to it): no DDS
//! datagram can leave the machine, and parallel tests never meet.

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[macro_use]
mod transport_suite;

use std::process::Command;
use std::time::Duration;

use transport_suite::{Backend, ROLE_ENV};
use v2xpnp_nodes::netns;
use v2xpnp_nodes::transport::dds::{DdsConfig, DdsTransport};

fn backend() -> Backend {
    Backend {
        make: Box::new(|| {
            Box::new(
                DdsTransport::new(&DdsConfig::from_env("v2xpnp_conformance").unwrap()).unwrap(),
            )
        }),
        connect_timeout: Duration::from_secs(15),
        settle: Duration::from_millis(300),
        enforces_types: false,
    }
}

conformance_tests!(backend(), netns::isolate);

/// Child of `two_processes`, started inside the parent's namespace.
#[test]
fn child_publisher() {
    if std::env::var(ROLE_ENV).as_deref() != Ok("dds_publisher") {
        return;
    }
    let t = DdsTransport::new(&DdsConfig::from_env("v2xpnp_child").unwrap()).unwrap();
    transport_suite::child_publish(&t);
}

#[test]
fn two_processes() {
    if std::env::var(ROLE_ENV).is_ok() || !netns::isolate("two_processes") {
        return;
    }
    let t = DdsTransport::new(&DdsConfig::from_env("v2xpnp_parent").unwrap()).unwrap();
    transport_suite::parent_receive(&t, || {
        // A plain child inherits the namespace and the marker.
        Command::new(std::env::current_exe().unwrap())
            .args(["child_publisher", "--exact", "--nocapture"])
            .env(ROLE_ENV, "dds_publisher")
            .spawn()
            .unwrap()
    });
}

/// Inside a private namespace but without the marker, the guard still refuses:
/// the check runs before anything is opened (and, were it broken, the
/// participant would only see this namespace's `lo`).
#[test]
fn refuses_without_the_marker() {
    if !netns::isolate("refuses_without_the_marker") {
        return;
    }
    std::env::remove_var(netns::INSIDE_ENV);
    let result = std::panic::catch_unwind(|| DdsTransport::new(&DdsConfig::default()));
    let err = result.expect_err("DdsTransport::new must panic without the marker");
    let text = err.downcast_ref::<String>().cloned().unwrap_or_default();
    assert!(
        text.contains("refusing to open a DDS participant"),
        "{text}"
    );
    std::env::set_var(netns::INSIDE_ENV, "1");
}

/// In the host's namespace the isolation check fails (no participant is opened).
#[test]
fn host_namespace_fails_the_check() {
    if std::env::var(netns::INSIDE_ENV).is_ok() {
        return;
    }
    let isolation = netns::Isolation::check();
    assert!(!isolation.is_private(), "{isolation:?}");
}

#[test]
fn isolated_namespace_passes_the_check() {
    if !netns::isolate("isolated_namespace_passes_the_check") {
        return;
    }
    let isolation = netns::Isolation::check();
    assert_eq!(isolation.interfaces, ["lo"]);
    assert!(isolation.is_private(), "{isolation:?}");
}

/// The deployment files' cloud QoS: a best-effort (`sensor_data`) reader matches
/// reliable and best-effort writers; a reliable reader matches only reliable ones
/// (SPEC section 8), so the replays' `points_qos: reliable` needs `play --reliable`.
#[test]
fn a_best_effort_reader_matches_reliable_and_best_effort_writers() {
    use v2xpnp_msgs::sensor_msgs::PointCloud2;
    use v2xpnp_nodes::transport::TransportExt;
    use v2xpnp_ros::Qos;
    if !netns::isolate("a_best_effort_reader_matches_reliable_and_best_effort_writers") {
        return;
    }
    let b = backend();
    let (tw, tr) = ((b.make)(), (b.make)());
    let reliable_writer = tw
        .publisher::<PointCloud2>("/qos/reliable", &Qos::reliable(5))
        .unwrap();
    let best_effort_writer = tw
        .publisher::<PointCloud2>("/qos/best_effort", &Qos::sensor_data())
        .unwrap();
    let mut driver_reader_r = tr
        .subscriber::<PointCloud2>("/qos/reliable", &Qos::sensor_data())
        .unwrap();
    let mut driver_reader_b = tr
        .subscriber::<PointCloud2>("/qos/best_effort", &Qos::sensor_data())
        .unwrap();
    let mut replay_reader = tr
        .subscriber::<PointCloud2>("/qos/best_effort", &Qos::reliable(20))
        .unwrap();
    transport_suite::connect(&b, &[reliable_writer.raw()], &[&*driver_reader_r.raw()]);
    transport_suite::connect(&b, &[best_effort_writer.raw()], &[&*driver_reader_b.raw()]);
    let cloud = transport_suite::cloud(100, 7);
    reliable_writer.publish(&cloud).unwrap();
    let got = driver_reader_r
        .recv_timeout(Duration::from_secs(5))
        .unwrap()
        .expect("a best-effort reader takes a reliable writer's cloud");
    assert_eq!(got.msg, cloud);
    // `matched_publishers` counts discovered writers whatever their QoS: what
    // arrives tells. The best-effort reader takes the best-effort writer's clouds,
    // the reliable reader on the same topic none.
    for _ in 0..5 {
        best_effort_writer.publish(&cloud).unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    let got = driver_reader_b
        .recv_timeout(Duration::from_secs(5))
        .unwrap();
    assert_eq!(got.map(|g| g.msg), Some(cloud));
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        replay_reader.try_recv().unwrap().map(|g| g.msg.header),
        None,
        "a reliable reader took a best-effort writer's cloud"
    );
}
