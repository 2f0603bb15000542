//! The conformance suite against iceoryx2, a two-process round trip, and the
//! clean-up of a crashed publisher's resources.
//!
//! Every test uses its own iceoryx2 prefix (`V2XPNP_ICEORYX2_PREFIX` for the
//! children), so tests running in parallel never meet.

#![allow(clippy::unwrap_used, clippy::expect_used)]

#[macro_use]
mod transport_suite;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use transport_suite::{Backend, ROLE_ENV};
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_nodes::transport::iceoryx::{IceoryxConfig, IceoryxTransport};
use v2xpnp_nodes::transport::{Transport, TransportExt};
use v2xpnp_ros::Qos;

fn unique_prefix(what: &str) -> String {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    format!(
        "v2xt_{}_{}_{}_",
        what,
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    )
}

fn config(prefix: &str) -> IceoryxConfig {
    IceoryxConfig {
        prefix: prefix.to_string(),
        ..IceoryxConfig::default()
    }
}

fn backend() -> Backend {
    let config = config(&unique_prefix("conf"));
    Backend {
        make: Box::new(move || Box::new(IceoryxTransport::new(&config).unwrap())),
        connect_timeout: Duration::from_secs(2),
        settle: Duration::ZERO,
        enforces_types: true,
    }
}

conformance_tests!(backend(), |_| true);

fn role() -> Option<String> {
    std::env::var(ROLE_ENV).ok()
}

/// Child of `two_processes` (does nothing in a normal run).
#[test]
fn child_publisher() {
    if role().as_deref() != Some("iceoryx2_publisher") {
        return;
    }
    let t = IceoryxTransport::new(&IceoryxConfig::from_env().unwrap()).unwrap();
    transport_suite::child_publish(&t);
}

#[test]
fn two_processes() {
    if role().is_some() {
        return;
    }
    let prefix = unique_prefix("two");
    let t = IceoryxTransport::new(&config(&prefix)).unwrap();
    transport_suite::parent_receive(&t, || {
        Command::new(std::env::current_exe().unwrap())
            .args(["child_publisher", "--exact", "--nocapture"])
            .env(ROLE_ENV, "iceoryx2_publisher")
            .env("V2XPNP_ICEORYX2_PREFIX", &prefix)
            .spawn()
            .unwrap()
    });
}

fn one_publisher_config(prefix: &str) -> IceoryxConfig {
    IceoryxConfig {
        max_publishers: 1,
        ..config(prefix)
    }
}

/// Child of `crashed_publisher_is_cleaned_up`: takes the topic's only publisher
/// slot, says READY and waits to be killed.
#[test]
fn child_crashing_publisher() {
    if role().as_deref() != Some("iceoryx2_crash") {
        return;
    }
    let prefix = std::env::var("V2XPNP_ICEORYX2_PREFIX").unwrap();
    let t = IceoryxTransport::new(&one_publisher_config(&prefix)).unwrap();
    let p = t
        .publisher::<Clock>("/crash/clock", &Qos::default())
        .unwrap();
    p.publish(&Clock::default()).unwrap();
    println!("READY");
    std::thread::sleep(Duration::from_secs(60));
}

#[test]
fn crashed_publisher_is_cleaned_up() {
    if role().is_some() {
        return;
    }
    let prefix = unique_prefix("crash");
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["child_crashing_publisher", "--exact", "--nocapture"])
        .env(ROLE_ENV, "iceoryx2_crash")
        .env("V2XPNP_ICEORYX2_PREFIX", &prefix)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let ready = BufReader::new(stdout)
        .lines()
        .map_while(Result::ok)
        .any(|line| line.contains("READY"));
    assert!(ready, "the child never got ready");

    // While it lives, its publisher holds the only slot.
    {
        let t = IceoryxTransport::new(&one_publisher_config(&prefix)).unwrap();
        assert!(t
            .publisher::<Clock>("/crash/clock", &Qos::default())
            .is_err());
    }
    child.kill().unwrap(); // SIGKILL: no destructor runs
    child.wait().unwrap();

    // The next node removes the dead node's resources: the slot is free again.
    let t = IceoryxTransport::new(&one_publisher_config(&prefix)).unwrap();
    assert_eq!(t.dead_nodes().unwrap(), 0);
    let mut sub = t
        .subscriber::<Clock>("/crash/clock", &Qos::default())
        .unwrap();
    let p = t
        .publisher::<Clock>("/crash/clock", &Qos::default())
        .expect("the crashed publisher's slot is free");
    let msg = Clock {
        clock: Time::from_nanos(99),
    };
    p.publish(&msg).unwrap();
    let got = sub.recv_timeout(Duration::from_secs(2)).unwrap().unwrap();
    assert_eq!(got.msg, msg);
}

#[test]
fn discovery_lists_topics_with_types() {
    if role().is_some() {
        return;
    }
    let config = config(&unique_prefix("disc"));
    let a = IceoryxTransport::new(&config).unwrap();
    let b = IceoryxTransport::new(&config).unwrap();
    let _p = a
        .publisher::<Clock>("/disc/clock", &Qos::default())
        .unwrap();
    let topics = b.discover_topics().unwrap();
    assert!(
        topics
            .iter()
            .any(|t| t.topic == "/disc/clock" && t.type_name == "rosgraph_msgs/msg/Clock"),
        "{topics:?}"
    );
}
