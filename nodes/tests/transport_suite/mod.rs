//! The transport conformance suite: one set of checks, generic over a backend
//! factory, run by `transport_inproc.rs`, `transport_iceoryx2.rs` and
//! `transport_dds.rs` (the latter inside private network namespaces).
//!
//! Each check creates its endpoints from fresh transports of the factory (one per
//! simulated process: a node, a participant), waits until they are connected, and
//! asserts what every backend must do.

#![allow(clippy::unwrap_used, clippy::expect_used, dead_code)]

use std::time::{Duration, Instant};

use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::geometry_msgs::{Point, Pose};
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::{cdr, TypeInfo};
use v2xpnp_nodes::transport::{Publisher, Subscriber, Transport, TransportError, TransportExt};
use v2xpnp_ros::{History, Qos};

/// A backend under test.
pub struct Backend {
    /// Creates a transport (a node, a participant) of the backend; transports of one
    /// factory talk to each other.
    pub make: Box<dyn Fn() -> Box<dyn Transport>>,
    /// How long endpoints may take to find each other.
    pub connect_timeout: Duration,
    /// Extra time after both sides report a connection (DDS: the other side's
    /// discovery may lag).
    pub settle: Duration,
    /// Whether a topic's type is enforced across endpoints (not by DDS, where a
    /// writer of another type simply never matches).
    pub enforces_types: bool,
}

impl Backend {
    fn transport(&self) -> Box<dyn Transport> {
        (self.make)()
    }
}

/// Waits until every publisher sees `subs` subscribers and every subscriber
/// `pubs` publishers, then the backend's settle time.
pub fn connect(b: &Backend, pubs: &[&dyn Publisher], subs: &[&dyn Subscriber]) {
    let deadline = Instant::now() + b.connect_timeout;
    loop {
        let ok = pubs.iter().all(|p| p.matched_subscribers() >= subs.len())
            && subs.iter().all(|s| s.matched_publishers() >= pubs.len());
        if ok {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "endpoints did not connect within {:?}: publishers see {:?}, subscribers {:?}",
            b.connect_timeout,
            pubs.iter()
                .map(|p| p.matched_subscribers())
                .collect::<Vec<_>>(),
            subs.iter()
                .map(|s| s.matched_publishers())
                .collect::<Vec<_>>()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(b.settle);
}

fn clock(sec: i32, nanosec: u32) -> Clock {
    Clock {
        clock: Time { sec, nanosec },
    }
}

/// A cloud whose CDR encoding is about `len` bytes, with a pattern depending on
/// `seed`.
pub fn cloud(len: usize, seed: u32) -> PointCloud2 {
    PointCloud2 {
        header: Header {
            stamp: Time {
                sec: seed as i32,
                nanosec: 7,
            },
            frame_id: format!("cav{seed}/lidar"),
        },
        height: 1,
        width: (len / 16) as u32,
        point_step: 16,
        row_step: len as u32,
        data: (0..len)
            .map(|i| (i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) as u8)
            .collect(),
        is_dense: true,
        ..PointCloud2::default()
    }
}

fn recv_n(sub: &mut dyn Subscriber, n: usize, timeout: Duration) -> Vec<Vec<u8>> {
    let deadline = Instant::now() + timeout;
    let mut got = Vec::new();
    while got.len() < n {
        let now = Instant::now();
        if now >= deadline {
            break;
        }
        if let Some(s) = sub.recv_raw_timeout(deadline - now).unwrap() {
            got.push(s.data);
        }
    }
    got
}

fn drain(sub: &mut dyn Subscriber) -> Vec<Vec<u8>> {
    let mut got = Vec::new();
    while let Some(s) = sub.try_recv_raw().unwrap() {
        got.push(s.data);
    }
    got
}

fn clocks(raw: &[Vec<u8>]) -> Vec<(i32, u32)> {
    raw.iter()
        .map(|b| {
            let c = cdr::decode::<Clock>(b).unwrap();
            (c.clock.sec, c.clock.nanosec)
        })
        .collect()
}

/// A typed message arrives equal, with its times.
pub fn typed_round_trip(b: &Backend) {
    let (tp, ts) = (b.transport(), b.transport());
    let mut sub = ts
        .subscriber::<Odometry>("/conf/odom", &Qos::default())
        .unwrap();
    let publisher = tp
        .publisher::<Odometry>("/conf/odom", &Qos::default())
        .unwrap();
    connect(b, &[publisher.raw()], &[sub.raw()]);
    let mut odom = Odometry {
        child_frame_id: "cav1/base_link".into(),
        ..Odometry::default()
    };
    odom.header.frame_id = "map".into();
    odom.header.stamp = Time::from_nanos(1_700_000_000_123_456_789);
    odom.pose.pose = Pose {
        position: Point {
            x: 1.5,
            y: -2.0,
            z: 0.25,
        },
        ..Pose::default()
    };
    odom.pose.covariance[7] = 0.5;
    let before = v2xpnp_nodes_now_ns();
    publisher.publish(&odom).unwrap();
    let got = sub
        .recv_timeout(Duration::from_secs(5))
        .unwrap()
        .expect("the message arrives");
    assert_eq!(got.msg, odom);
    assert!(got.info.receive_time_ns >= before);
    if let Some(source) = got.info.source_time_ns {
        assert!(source >= before && source <= got.info.receive_time_ns + 1_000_000);
    }
    assert_eq!(sub.try_recv().unwrap(), None);
}

fn v2xpnp_nodes_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// Samples of many sizes, up to 8 MB, arrive byte for byte.
pub fn many_sizes(b: &Backend) {
    let (tp, ts) = (b.transport(), b.transport());
    let qos = Qos::reliable(4);
    let mut sub = ts.subscriber::<PointCloud2>("/conf/sizes", &qos).unwrap();
    let publisher = tp.publisher::<PointCloud2>("/conf/sizes", &qos).unwrap();
    connect(b, &[publisher.raw()], &[sub.raw()]);
    for (i, len) in [
        0usize, 1, 3, 100, 1400, 1500, 9000, 65_000, 65_543, 300_000, 1_000_000, 5_000_000,
        8_000_000,
    ]
    .into_iter()
    .enumerate()
    {
        let msg = cloud(len, i as u32);
        let bytes = cdr::encode(&msg).unwrap();
        publisher.raw().publish_raw(&bytes).unwrap();
        let got = sub
            .raw()
            .recv_raw_timeout(Duration::from_secs(20))
            .unwrap()
            .unwrap_or_else(|| panic!("the {len}-byte sample did not arrive"));
        assert_eq!(got.data.len(), bytes.len(), "{len}");
        assert!(
            got.data == bytes,
            "the {len}-byte sample changed on the way"
        );
        assert_eq!(cdr::decode::<PointCloud2>(&got.data).unwrap(), msg);
    }
}

/// Samples arrive in publish order: a back-to-back burst within the depth, and a
/// longer paced stream received concurrently.
pub fn ordering(b: &Backend) {
    let (tp, ts) = (b.transport(), b.transport());
    let qos = Qos::reliable(30);
    let mut sub = ts.subscriber::<Clock>("/conf/order", &qos).unwrap();
    let publisher = tp.publisher::<Clock>("/conf/order", &qos).unwrap();
    connect(b, &[publisher.raw()], &[sub.raw()]);
    for i in 0..30 {
        publisher.publish(&clock(1, i)).unwrap();
    }
    let got = clocks(&recv_n(sub.raw(), 30, Duration::from_secs(10)));
    assert_eq!(got, (0..30).map(|i| (1, i)).collect::<Vec<_>>());

    let reader = std::thread::spawn(move || {
        let got = recv_n(sub.raw(), 200, Duration::from_secs(20));
        clocks(&got)
    });
    for i in 0..200 {
        publisher.publish(&clock(2, i)).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let got = reader.join().unwrap();
    assert_eq!(got, (0..200).map(|i| (2, i)).collect::<Vec<_>>());
}

/// A keep-last subscriber that does not read keeps only the newest `depth`.
pub fn keep_last_depth(b: &Backend) {
    let (tp, ts) = (b.transport(), b.transport());
    let qos = Qos::reliable(4);
    let mut sub = ts.subscriber::<Clock>("/conf/keep_last", &qos).unwrap();
    let publisher = tp.publisher::<Clock>("/conf/keep_last", &qos).unwrap();
    connect(b, &[publisher.raw()], &[sub.raw()]);
    for i in 0..12 {
        publisher.publish(&clock(3, i)).unwrap();
    }
    std::thread::sleep(b.settle + Duration::from_millis(300));
    let got = clocks(&drain(sub.raw()));
    assert_eq!(got, (8..12).map(|i| (3, i)).collect::<Vec<_>>());

    // Keep-all keeps everything (up to a backend's buffer).
    let all = Qos {
        history: History::KeepAll,
        ..Qos::reliable(1)
    };
    let mut sub = ts.subscriber::<Clock>("/conf/keep_all", &all).unwrap();
    let publisher = tp.publisher::<Clock>("/conf/keep_all", &all).unwrap();
    connect(b, &[publisher.raw()], &[sub.raw()]);
    for i in 0..16 {
        publisher.publish(&clock(4, i)).unwrap();
    }
    let got = clocks(&recv_n(sub.raw(), 16, Duration::from_secs(10)));
    assert_eq!(got, (0..16).map(|i| (4, i)).collect::<Vec<_>>());
}

/// A transient-local subscriber that joins late gets the publisher's last `depth`
/// samples; a volatile one gets only what comes after it joined.
pub fn transient_local_late_join(b: &Backend) {
    let (tp, ts) = (b.transport(), b.transport());
    let latched = Qos {
        depth: 3,
        ..Qos::transient_local()
    };
    let publisher = tp.publisher::<Clock>("/conf/latched", &latched).unwrap();
    for i in 0..5 {
        publisher.publish(&clock(5, i)).unwrap();
    }
    std::thread::sleep(Duration::from_millis(50));
    let mut late = ts.subscriber::<Clock>("/conf/latched", &latched).unwrap();
    // The history comes when the late subscriber has been connected (DDS: after
    // discovery), possibly in several pieces: let it all arrive before reading.
    connect(b, &[publisher.raw()], &[late.raw()]);
    std::thread::sleep(b.settle);
    let got = clocks(&recv_n(late.raw(), 3, b.connect_timeout));
    assert_eq!(got, vec![(5, 2), (5, 3), (5, 4)]);

    let volatile = Qos {
        depth: 3,
        ..Qos::reliable(3)
    };
    let mut fresh = ts.subscriber::<Clock>("/conf/latched", &volatile).unwrap();
    connect(b, &[publisher.raw()], &[fresh.raw(), late.raw()]);
    assert_eq!(drain(fresh.raw()), Vec::<Vec<u8>>::new());
    publisher.publish(&clock(5, 5)).unwrap();
    assert_eq!(
        clocks(&recv_n(fresh.raw(), 1, Duration::from_secs(5))),
        vec![(5, 5)]
    );
    assert_eq!(
        clocks(&recv_n(late.raw(), 1, Duration::from_secs(5))),
        vec![(5, 5)]
    );
}

/// Several publishers (in several transports) into one subscriber: every sample
/// arrives, each publisher's in its order.
pub fn several_publishers(b: &Backend) {
    const PUBS: i32 = 3;
    const EACH: u32 = 20;
    let ts = b.transport();
    let qos = Qos::reliable(30);
    let mut sub = ts.subscriber::<Clock>("/conf/many", &qos).unwrap();
    let transports: Vec<_> = (0..PUBS).map(|_| b.transport()).collect();
    let publishers: Vec<_> = transports
        .iter()
        .map(|t| t.publisher::<Clock>("/conf/many", &qos).unwrap())
        .collect();
    let raws: Vec<&dyn Publisher> = publishers.iter().map(|p| p.raw()).collect();
    connect(b, &raws, &[sub.raw()]);
    std::thread::scope(|scope| {
        for (id, publisher) in publishers.iter().enumerate() {
            scope.spawn(move || {
                for i in 0..EACH {
                    publisher.publish(&clock(id as i32, i)).unwrap();
                    std::thread::sleep(Duration::from_millis(2));
                }
            });
        }
        let got = clocks(&recv_n(
            sub.raw(),
            (PUBS as u32 * EACH) as usize,
            Duration::from_secs(20),
        ));
        assert_eq!(got.len(), (PUBS as u32 * EACH) as usize, "{got:?}");
        for id in 0..PUBS {
            let mine: Vec<u32> = got.iter().filter(|c| c.0 == id).map(|c| c.1).collect();
            assert_eq!(mine, (0..EACH).collect::<Vec<_>>(), "publisher {id}");
        }
    });
}

/// A sample that does not decode is returned as a decode error naming the topic,
/// and the next one is received normally.
pub fn decode_errors_surface(b: &Backend) {
    let (tp, ts) = (b.transport(), b.transport());
    let mut sub = ts
        .subscriber::<PointCloud2>("/conf/garbage", &Qos::default())
        .unwrap();
    let raw = tp
        .publisher_raw(
            "/conf/garbage",
            TypeInfo::of::<PointCloud2>(),
            &Qos::default(),
        )
        .unwrap();
    connect(b, &[&*raw], &[sub.raw()]);
    raw.publish_raw(&[0, 1, 0, 0, 9, 9, 9]).unwrap();
    let good = cloud(64, 1);
    raw.publish_raw(&cdr::encode(&good).unwrap()).unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let err = loop {
        match sub.recv_timeout(Duration::from_millis(100)) {
            Err(e) => break e,
            Ok(Some(m)) => panic!("garbage decoded as {m:?}"),
            Ok(None) => assert!(Instant::now() < deadline, "nothing arrived"),
        }
    };
    match &err {
        TransportError::Decode {
            topic, type_name, ..
        } => {
            assert_eq!(topic, "/conf/garbage");
            assert_eq!(*type_name, "sensor_msgs/msg/PointCloud2");
        }
        other => panic!("expected a decode error, got {other}"),
    }
    assert!(err.to_string().contains("/conf/garbage"), "{err}");
    let next = sub
        .recv_timeout(Duration::from_secs(5))
        .unwrap()
        .expect("the good sample follows");
    assert_eq!(next.msg, good);
}

/// Raw bytes without a little-endian CDR header and bad topic names are refused;
/// where the backend enforces types, a topic keeps its type.
pub fn refusals(b: &Backend) {
    let t = b.transport();
    let raw = t
        .publisher_raw("/conf/refuse", TypeInfo::of::<Clock>(), &Qos::default())
        .unwrap();
    assert!(matches!(
        raw.publish_raw(&[1, 2]),
        Err(TransportError::NotCdr { .. })
    ));
    assert!(matches!(
        raw.publish_raw(&[0, 0, 0, 0, 1, 2, 3, 4]),
        Err(TransportError::NotCdr { .. })
    ));
    assert!(matches!(
        t.subscriber::<Clock>("no_slash", &Qos::default()),
        Err(TransportError::InvalidTopic { .. })
    ));
    if b.enforces_types {
        let other = b.transport();
        match other.subscriber::<Odometry>("/conf/refuse", &Qos::default()) {
            Err(TransportError::TypeMismatch {
                existing,
                requested,
                ..
            }) => {
                assert_eq!(existing, "rosgraph_msgs/msg/Clock");
                assert_eq!(requested, "nav_msgs/msg/Odometry");
            }
            other => panic!("expected a type mismatch, got {other:?}"),
        }
    }
}

/// Environment variable that makes a test process act as the child of a
/// two-process check.
pub const ROLE_ENV: &str = "V2XPNP_TEST_ROLE";

/// Number and sizes of the samples the child publishes.
pub fn child_sizes() -> Vec<usize> {
    (0..20)
        .map(|i| match i % 4 {
            0 => 10,
            1 => 1_000,
            2 => 300_000,
            _ => 1_500_000,
        })
        .collect()
}

/// The child side: waits for the parent's subscriber, publishes
/// [`child_sizes`] clouds 5 ms apart, waits a little and returns.
pub fn child_publish(t: &dyn Transport) {
    let publisher = t
        .publisher::<PointCloud2>("/conf/two_process", &Qos::reliable(30))
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    while publisher.matched_subscribers() == 0 {
        assert!(
            Instant::now() < deadline,
            "the parent's subscriber never appeared"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(300));
    for (i, len) in child_sizes().into_iter().enumerate() {
        publisher.publish(&cloud(len, i as u32)).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(500));
}

/// The parent side: subscribes, runs `spawn_child` (which starts the child
/// process), receives every cloud intact and in order, and waits for the child.
pub fn parent_receive(t: &dyn Transport, spawn_child: impl FnOnce() -> std::process::Child) {
    let mut sub = t
        .subscriber::<PointCloud2>("/conf/two_process", &Qos::reliable(30))
        .unwrap();
    let mut child = spawn_child();
    let expected = child_sizes();
    let mut got = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(30);
    while got.len() < expected.len() && Instant::now() < deadline {
        if let Some(m) = sub.recv_timeout(Duration::from_millis(200)).unwrap() {
            got.push(m.msg);
        }
    }
    let status = child.wait().unwrap();
    assert!(status.success(), "the child failed: {status}");
    assert_eq!(got.len(), expected.len());
    for (i, (msg, len)) in got.iter().zip(expected).enumerate() {
        assert!(*msg == cloud(len, i as u32), "cloud {i} differs");
    }
}

/// Generates one `#[test]` per conformance check for a backend. `$guard` gets the
/// test's name and returns whether to run the body here (the DDS suite passes
/// [`v2xpnp_nodes::netns::isolate`]).
#[macro_export]
macro_rules! conformance_tests {
    ($backend:expr, $guard:expr) => {
        $crate::conformance_tests!(@each $backend, $guard,
            typed_round_trip, many_sizes, ordering, keep_last_depth,
            transient_local_late_join, several_publishers, decode_errors_surface, refusals);
    };
    (@each $backend:expr, $guard:expr, $($name:ident),+) => {
        $(
            #[test]
            fn $name() {
                let guard: fn(&str) -> bool = $guard;
                if !guard(stringify!($name)) {
                    return;
                }
                $crate::transport_suite::$name(&$backend);
            }
        )+
    };
}
