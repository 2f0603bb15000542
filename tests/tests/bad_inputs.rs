//! Issue 14's bad-input suite (item 6: 30 cases, the agent node's inputs) and item
//! 2's check through the real processes: crafted bags played into real `agent_node`s.
//!
//! A launch (one per [`CASES_PER_LAUNCH`] cases: iceoryx2's subscriber limit per
//! service) runs one agent node per case over iceoryx2 (one host, no DDS), each on
//! its own copy of cav1's clouds, odometry and mount from the sample bag, relabelled
//! to the case's agent (`cav1` is the clean run; case `k` is `cav<10 + k>`, frames
//! `cav<10 + k>/lidar` and `cav<10 + k>/base_link`), with one bad input at the step
//! at 1.5 s. `v2xpnp record` keeps the features. Each case asserts that every node
//! stayed up (the launch ends cleanly, every node logs its exit line), that the
//! reason is counted (the node's drop summary at exit), that the grid holds (the
//! case's feature stamps are the clean run's, less the bad step where it is
//! skipped), and that the features of the steps the bad input does not touch (whose
//! `history_frames: 2` slots miss it) equal the clean run's.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;

use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature;
use v2xpnp_msgs::geometry_msgs::TransformStamped;
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagReader, BagWriter, WriterOptions};
use v2xpnp_tests::{bin, repo, run_launch};

const STEP: i64 = 500_000_000;
const HOUR: i64 = 3_600_000_000_000;

/// One message of an agent's copy, before it is written.
#[derive(Clone)]
enum Msg {
    Cloud(PointCloud2),
    Odom(Box<Odometry>),
    /// CDR bytes on the cloud topic that are no PointCloud2.
    RawCloud(Vec<u8>),
}

/// (log time, message) of one agent, in log-time order.
type Stream = Vec<(u64, Msg)>;

/// What a case does to the messages logged at the bad step's instant.
struct Case {
    name: &'static str,
    tamper: fn(i64, &mut Stream),
    /// The drop summary at exit.
    drops: &'static str,
    /// Whether the step at the bad instant is skipped.
    skipped: bool,
    /// Whether the bad step's feature differs where present (a cloud changed, or
    /// its pose interpolated from the odometry around it when its own is dropped).
    changes_the_step: bool,
}

fn is_cloud(m: &Msg) -> bool {
    matches!(m, Msg::Cloud(_))
}

fn clouds(s: &mut Stream, f: impl Fn(&mut PointCloud2)) {
    for (_, m) in s.iter_mut() {
        if let Msg::Cloud(c) = m {
            f(c);
        }
    }
}

fn odoms(s: &mut Stream, f: impl Fn(&mut Odometry)) {
    for (_, m) in s.iter_mut() {
        if let Msg::Odom(o) = m {
            f(o);
        }
    }
}

fn first_cloud(s: &Stream) -> PointCloud2 {
    s.iter()
        .find_map(|(_, m)| match m {
            Msg::Cloud(c) => Some(c.clone()),
            _ => None,
        })
        .unwrap()
}

fn first_odom(s: &Stream) -> Odometry {
    s.iter()
        .find_map(|(_, m)| match m {
            Msg::Odom(o) => Some((**o).clone()),
            _ => None,
        })
        .unwrap()
}

fn cases() -> Vec<Case> {
    vec![
        Case {
            name: "a step cloud without z",
            tamper: |_, s| clouds(s, |c| c.fields.retain(|f| f.name != "z")),
            drops: "malformed_cloud=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud of NaNs",
            tamper: |_, s| {
                clouds(s, |c| {
                    let step = c.point_step as usize;
                    for p in c.data.chunks_mut(step) {
                        p[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
                    }
                })
            },
            drops: "no_finite_points=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "no step cloud",
            tamper: |_, s| s.retain(|(_, m)| !is_cloud(m)),
            drops: "no_step_cloud=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "CDR bytes that are no cloud in its place",
            tamper: |_, s| {
                let t = s[0].0;
                s.retain(|(_, m)| !is_cloud(m));
                s.push((t, Msg::RawCloud(vec![0, 1, 0, 0, 9])));
            },
            drops: "malformed_cloud=1, no_step_cloud=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud in an unknown frame",
            tamper: |_, s| clouds(s, |c| c.header.frame_id = "velodyne".into()),
            drops: "no_tf_static=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud stamped an hour ahead",
            tamper: |bad, s| clouds(s, |c| c.header.stamp = Time::from_nanos(bad + HOUR)),
            drops: "no_step_cloud=1, time_jump=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "one more cloud stamped an hour ahead",
            tamper: |bad, s| {
                let mut c = first_cloud(s);
                c.header.stamp = Time::from_nanos(bad + HOUR);
                let t = s[0].0;
                s.push((t, Msg::Cloud(c)));
            },
            drops: "time_jump=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "one more odometry stamped an hour ahead",
            tamper: |bad, s| {
                let mut o = first_odom(s);
                o.header.stamp = Time::from_nanos(bad + HOUR);
                o.pose.pose.position.x += 1e5;
                let t = s[0].0;
                s.insert(0, (t, Msg::Odom(Box::new(o))));
            },
            drops: "time_jump=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "a non-finite odometry at the step",
            tamper: |_, s| odoms(s, |o| o.pose.pose.position.y = f64::NAN),
            drops: "bad_odometry=1",
            skipped: false,
            changes_the_step: true,
        },
        Case {
            name: "the step's odometry of another body frame",
            tamper: |_, s| odoms(s, |o| o.child_frame_id = "cav2/base_link".into()),
            drops: "wrong_frame=1",
            skipped: false,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud stamped an hour back",
            tamper: |bad, s| clouds(s, |c| c.header.stamp = Time::from_nanos(bad - HOUR)),
            drops: "no_step_cloud=1, time_jump=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "one more cloud stamped an hour back",
            tamper: |bad, s| {
                let mut c = first_cloud(s);
                c.header.stamp = Time::from_nanos(bad - HOUR);
                let t = s[0].0;
                s.insert(0, (t, Msg::Cloud(c)));
            },
            drops: "time_jump=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "one more odometry stamped an hour back",
            tamper: |bad, s| {
                let mut o = first_odom(s);
                o.header.stamp = Time::from_nanos(bad - HOUR);
                let t = s[0].0;
                s.insert(0, (t, Msg::Odom(Box::new(o))));
            },
            drops: "time_jump=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "the step's odometry in another world frame",
            tamper: |_, s| odoms(s, |o| o.header.frame_id = "odom".into()),
            drops: "wrong_frame=1",
            skipped: false,
            changes_the_step: true,
        },
        Case {
            name: "the step cloud twice",
            tamper: |_, s| {
                let c = first_cloud(s);
                let t = s[0].0;
                s.push((t, Msg::Cloud(c)));
            },
            drops: "time_backwards=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "a step cloud with its data cut short",
            tamper: |_, s| clouds(s, |c| c.data.truncate(c.data.len() / 2)),
            drops: "malformed_cloud=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud with point_step 0",
            tamper: |_, s| clouds(s, |c| c.point_step = 0),
            drops: "malformed_cloud=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "a point 3e38 m away in the step cloud",
            tamper: |_, s| clouds(s, |c| c.data[0..4].copy_from_slice(&3e38f32.to_le_bytes())),
            drops: "nothing",
            skipped: false,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud stamped before the previous cloud",
            tamper: |bad, s| {
                clouds(s, |c| {
                    c.header.stamp = Time::from_nanos(bad - STEP / 5 - 1_000_000);
                })
            },
            drops: "no_step_cloud=1, time_backwards=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud stamped 0.3 s late",
            tamper: |bad, s| clouds(s, |c| c.header.stamp = Time::from_nanos(bad + 300_000_000)),
            drops: "no_step_cloud=1, time_backwards=3",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "the step's odometry with a zero quaternion",
            tamper: |_, s| {
                odoms(s, |o| {
                    let q = &mut o.pose.pose.orientation;
                    (q.x, q.y, q.z, q.w) = (0.0, 0.0, 0.0, 0.0);
                })
            },
            drops: "bad_odometry=1",
            skipped: false,
            changes_the_step: true,
        },
        Case {
            name: "the step's odometry twice",
            tamper: |_, s| {
                let o = first_odom(s);
                let t = s[0].0;
                s.insert(0, (t, Msg::Odom(Box::new(o))));
            },
            drops: "time_backwards=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "a step cloud without a frame_id (the agent's lidar frame)",
            tamper: |_, s| clouds(s, |c| c.header.frame_id.clear()),
            drops: "nothing",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "an intensity of 3e38 in the step cloud",
            tamper: |_, s| {
                clouds(s, |c| {
                    let at = c
                        .fields
                        .iter()
                        .find(|f| f.name == "intensity")
                        .unwrap()
                        .offset as usize;
                    c.data[at..at + 4].copy_from_slice(&3e38f32.to_le_bytes());
                })
            },
            drops: "nothing",
            skipped: false,
            changes_the_step: true,
        },
        Case {
            name: "a step cloud declaring twice its width",
            tamper: |_, s| clouds(s, |c| c.width *= 2),
            drops: "malformed_cloud=1",
            skipped: true,
            changes_the_step: true,
        },
        Case {
            name: "one more odometry of another body frame an hour ahead",
            tamper: |bad, s| {
                let mut o = first_odom(s);
                o.header.stamp = Time::from_nanos(bad + HOUR);
                o.child_frame_id = "cav2/base_link".into();
                let t = s[0].0;
                s.insert(0, (t, Msg::Odom(Box::new(o))));
            },
            drops: "wrong_frame=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "one more cloud in an unknown frame between steps",
            tamper: |bad, s| {
                let mut c = first_cloud(s);
                c.header.stamp = Time::from_nanos(bad + 1_000_000);
                c.header.frame_id = "velodyne".into();
                let t = s[0].0;
                s.push((t, Msg::Cloud(c)));
            },
            drops: "nothing",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "one more cloud without z between steps",
            tamper: |bad, s| {
                let mut c = first_cloud(s);
                c.header.stamp = Time::from_nanos(bad + 1_000_000);
                c.fields.retain(|f| f.name != "z");
                let t = s[0].0;
                s.push((t, Msg::Cloud(c)));
            },
            drops: "nothing",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "CDR bytes that are no cloud after the step cloud",
            tamper: |_, s| {
                let t = s[0].0;
                s.push((t, Msg::RawCloud(vec![0, 1, 0, 0, 9])));
            },
            drops: "malformed_cloud=1",
            skipped: false,
            changes_the_step: false,
        },
        Case {
            name: "the step's odometry stamped 2 s back",
            tamper: |bad, s| odoms(s, |o| o.header.stamp = Time::from_nanos(bad - 4 * STEP)),
            drops: "time_jump=1",
            skipped: false,
            changes_the_step: true,
        },
    ]
}

/// The case's agent id.
fn agent(k: usize) -> String {
    format!("cav{}", 10 + k)
}

/// `cav1/...` relabelled for `id`.
fn relabel(s: &str, id: &str) -> String {
    s.strip_prefix("cav1/")
        .map_or_else(|| s.to_owned(), |rest| format!("{id}/{rest}"))
}

/// iceoryx2's default of subscribers per service (`/clock`, `/tf_static`) holds a
/// clean agent, this many cases' agents and the recorder.
const CASES_PER_LAUNCH: usize = 9;

#[test]
fn one_bad_input_per_agent_node_skips_at_most_its_step() {
    let all = cases();
    let mut failures = Vec::new();
    for (g, group) in all.chunks(CASES_PER_LAUNCH).enumerate() {
        failures.extend(run_cases(group, g));
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        all.len(),
        failures.join("\n\n")
    );
}

/// One launch: the clean agent and one agent per case; the cases' failures, each
/// with the launch's log.
fn run_cases(cases: &[Case], group: usize) -> Vec<String> {
    bin("agent_node");
    let sample = repo().join("bags/sample_vc.mcap");
    let reader = BagReader::open(&sample).unwrap();
    let mut base: Stream = Vec::new();
    for m in reader
        .messages::<PointCloud2>("/cav1/lidar/points")
        .unwrap()
    {
        let m = m.unwrap();
        base.push((m.log_time_ns, Msg::Cloud(m.msg)));
    }
    for m in reader
        .messages::<Odometry>("/cav1/localization/odometry")
        .unwrap()
    {
        let m = m.unwrap();
        base.push((m.log_time_ns, Msg::Odom(Box::new(m.msg))));
    }
    base.sort_by_key(|(t, m)| (*t, is_cloud(m)));
    let statics: Vec<TransformStamped> = reader
        .messages::<TFMessage>("/tf_static")
        .unwrap()
        .flat_map(|m| m.unwrap().msg.transforms)
        .filter(|t| t.header.frame_id.starts_with("cav1/"))
        .collect();
    assert!(!statics.is_empty(), "cav1's mount in the sample bag");
    let clock: Vec<(u64, Clock)> = reader
        .messages::<Clock>("/clock")
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.log_time_ns, m.msg)
        })
        .collect();
    let t0 = base
        .iter()
        .find_map(|(_, m)| match m {
            Msg::Cloud(c) => Some(c.header.stamp.as_nanos()),
            _ => None,
        })
        .unwrap();
    assert_eq!(t0 % STEP, 0, "the sample bag's clouds are on the grid");
    let bad = t0 + 3 * STEP;

    // The crafted bag: cav1 clean, then one agent per case.
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bad_inputs.mcap");
    let mut w = BagWriter::create_file(&bag, WriterOptions::default()).unwrap();
    w.add_topic::<Clock>("/clock", &Qos::reliable(10)).unwrap();
    w.add_topic::<TFMessage>("/tf_static", &Qos::transient_local())
        .unwrap();
    let ids: Vec<String> = std::iter::once("cav1".to_string())
        .chain((0..cases.len()).map(agent))
        .collect();
    for id in &ids {
        w.add_topic::<PointCloud2>(&format!("/{id}/lidar/points"), &Qos::reliable(20))
            .unwrap();
        w.add_topic::<Odometry>(&format!("/{id}/localization/odometry"), &Qos::reliable(50))
            .unwrap();
    }
    let mut all_statics = Vec::new();
    for id in &ids {
        for t in &statics {
            let mut t = t.clone();
            t.header.frame_id = relabel(&t.header.frame_id, id);
            t.child_frame_id = relabel(&t.child_frame_id, id);
            all_statics.push(t);
        }
    }
    let first_log = base[0].0.min(clock[0].0);
    w.write(
        "/tf_static",
        first_log.saturating_sub(1_000_000),
        &TFMessage {
            transforms: all_statics,
        },
    )
    .unwrap();
    let mut out: Vec<(u64, String, Msg)> = Vec::new();
    for (k, id) in ids.iter().enumerate() {
        let mut stream: Stream = Vec::new();
        let mut at_bad: Stream = Vec::new();
        for (t, m) in &base {
            let stamp = match m {
                Msg::Cloud(c) => c.header.stamp.as_nanos(),
                Msg::Odom(o) => o.header.stamp.as_nanos(),
                _ => unreachable!(),
            };
            if stamp == bad {
                at_bad.push((*t, m.clone()));
            } else {
                stream.push((*t, m.clone()));
            }
        }
        if k > 0 {
            (cases[k - 1].tamper)(bad, &mut at_bad);
        }
        stream.extend(at_bad);
        for (t, mut m) in stream {
            match &mut m {
                Msg::Cloud(c) => c.header.frame_id = relabel(&c.header.frame_id, id),
                Msg::Odom(o) => o.child_frame_id = relabel(&o.child_frame_id, id),
                _ => {}
            }
            out.push((t, id.clone(), m));
        }
    }
    // By log time (stable: each agent's messages keep their order), /clock first at
    // each instant.
    out.sort_by_key(|(t, _, _)| *t);
    let mut clock_at: BTreeMap<u64, &Clock> = clock.iter().map(|(t, c)| (*t, c)).collect();
    for (t, id, m) in &out {
        let due: Vec<u64> = clock_at.range(..=*t).map(|(t, _)| *t).collect();
        for ct in due {
            if let Some(c) = clock_at.remove(&ct) {
                w.write("/clock", ct, c).unwrap();
            }
        }
        match m {
            Msg::Cloud(c) => w.write(&format!("/{id}/lidar/points"), *t, c).unwrap(),
            Msg::Odom(o) => w
                .write(&format!("/{id}/localization/odometry"), *t, &**o)
                .unwrap(),
            Msg::RawCloud(b) => w.write_raw(&format!("/{id}/lidar/points"), *t, b).unwrap(),
        }
    }
    for (ct, c) in clock_at {
        w.write("/clock", ct, c).unwrap();
    }
    w.finish().unwrap();

    // One agent node per id, the player and the recorder in one launch.
    let record = dir.path().join("features.mcap");
    let launch = dir.path().join("bad_inputs.launch.yaml");
    let agent_launch = repo().join("launch_yaml/agent.launch.yaml");
    let mut yaml = String::from("launch:\n");
    for (k, id) in ids.iter().enumerate() {
        let index = if k == 0 { 1 } else { 10 + k - 1 };
        yaml.push_str(&format!(
            "- include:\n    file: {}\n    arg:\n    - {{name: agent, value: {id}}}\n    \
             - {{name: agent_index, value: \"{index}\"}}\n    \
             - {{name: history_frames, value: \"2\"}}\n    \
             - {{name: transport, value: iceoryx2}}\n",
            agent_launch.display()
        ));
    }
    yaml.push_str(&format!(
        r#"- executable:
    name: record
    cmd: v2xpnp record --out {record} --transport iceoryx2 --topics /v2x/bev_features
    output: screen
    sigterm_timeout: "10.0"
- timer:
    period: "8.0"
    children:
    - executable:
        name: play
        cmd: v2xpnp play {bag} --rate 0.25 --transport iceoryx2 --reliable
        output: screen
        on_exit: shutdown
"#,
        record = record.display(),
        bag = bag.display(),
    ));
    std::fs::write(&launch, yaml).unwrap();
    let log = run_launch(
        &launch,
        &format!("v2xt_bad_{group}_"),
        "warn,agent_node=info",
    );
    assert!(
        !log.contains(": respawning in "),
        "a node died and was respawned:\n{log}"
    );

    let rec = BagReader::open(&record).unwrap();
    let mut features: BTreeMap<String, Vec<BevFeature>> = BTreeMap::new();
    for m in rec.messages::<BevFeature>("/v2x/bev_features").unwrap() {
        let f = m.unwrap().msg;
        features.entry(f.agent_id.clone()).or_default().push(f);
    }
    let exit_line = |id: &str| -> String {
        let key = format!("/{id}/agent_node: stopped after ");
        log.lines()
            .rev()
            .find(|l| l.contains(&key))
            .unwrap_or_else(|| panic!("{id}'s agent node logged no exit line:\n{log}"))
            .to_string()
    };
    let stamps =
        |f: &[BevFeature]| -> Vec<i64> { f.iter().map(|f| f.header.stamp.as_nanos()).collect() };
    let clean = features.get("cav1").cloned().unwrap_or_default();
    let grid: Vec<i64> = (0..6).map(|k| t0 + k * STEP).collect();
    assert_eq!(stamps(&clean), grid, "the clean run:\n{log}");
    assert!(
        exit_line("cav1").ends_with("dropped: nothing"),
        "{}",
        exit_line("cav1")
    );
    let mut failures = Vec::new();
    for (k, case) in cases.iter().enumerate() {
        let id = agent(k);
        let line = exit_line(&id);
        let got = features.get(&id).cloned().unwrap_or_default();
        let want_grid: Vec<i64> = grid
            .iter()
            .copied()
            .filter(|&t| !(case.skipped && t == bad))
            .collect();
        let mut problems = Vec::new();
        if !line.ends_with(&format!("dropped: {}", case.drops)) {
            problems.push(format!("drops: {line}"));
        }
        if !line.contains(&format!(", {} steps skipped;", u64::from(case.skipped))) {
            problems.push(format!("skipped: {line}"));
        }
        if stamps(&got) != want_grid {
            problems.push(format!("grid: {:?}", stamps(&got)));
        }
        for f in &got {
            let t = f.header.stamp.as_nanos();
            let i = ((t - t0) / STEP) as usize;
            if !feature::decode(f)
                .unwrap()
                .values
                .iter()
                .all(|v| v.is_finite())
            {
                problems.push(format!("step {i}: a non-finite feature"));
            }
            let touched =
                (case.skipped || case.changes_the_step) && (bad..bad + 2 * STEP).contains(&t);
            if touched {
                continue;
            }
            let (a, b) = (
                feature::decode(f).unwrap().values,
                feature::decode(&clean[i]).unwrap().values,
            );
            let d = a
                .iter()
                .zip(&b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            if a.len() != b.len() || d > 1e-3 {
                problems.push(format!("step {i} differs from the clean run by {d}"));
            }
        }
        if !problems.is_empty() {
            failures.push(format!("{}: {}", case.name, problems.join("; ")));
        }
    }
    if !failures.is_empty() {
        failures.push(format!("(launch {group}'s log)\n{log}"));
    }
    failures
}
