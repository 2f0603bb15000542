//! `v2xpnp play` into `v2xpnp record`, two processes, over iceoryx2 and over DDS (in
//! a private network namespace): the recorded bag holds the simulated bag's
//! messages, byte for byte, in order, none missing, and stops cleanly on SIGINT.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use v2xpnp_ros::Durability;
use v2xpnp_rosbag::{BagReader, ReadOptions};

const V2XPNP: &str = env!("CARGO_BIN_EXE_v2xpnp");

/// A small simulated bag: 1 s of the VC preset with 16 beams at 1 degree.
fn simulate(dir: &Path) -> PathBuf {
    let bag = dir.join("sim");
    let status = Command::new(V2XPNP)
        .args([
            "simulate",
            "--preset",
            "vc",
            "--duration-secs",
            "1",
            "--beams",
            "16",
        ])
        .args(["--azimuth-resolution-deg", "1.0", "--out"])
        .arg(&bag)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    bag
}

fn topic_specs(bag: &Path) -> Vec<String> {
    BagReader::open(bag)
        .unwrap()
        .topics()
        .iter()
        .map(|t| format!("{}:{}", t.name, t.type_name))
        .collect()
}

/// Each topic's messages as stored, in log-time order.
fn messages(bag: &Path) -> Vec<(String, String, Vec<u8>)> {
    let reader = BagReader::open(bag).unwrap();
    reader
        .read(&ReadOptions::new())
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (m.topic.to_string(), m.type_name.to_string(), m.data)
        })
        .collect()
}

fn per_topic(messages: &[(String, String, Vec<u8>)]) -> Vec<(String, String, Vec<Vec<u8>>)> {
    let mut topics: Vec<(String, String, Vec<Vec<u8>>)> = Vec::new();
    for (topic, ty, data) in messages {
        match topics.iter_mut().find(|t| &t.0 == topic) {
            Some(t) => t.2.push(data.clone()),
            None => topics.push((topic.clone(), ty.clone(), vec![data.clone()])),
        }
    }
    topics.sort_by(|a, b| a.0.cmp(&b.0));
    topics
}

fn wait_for_line(
    child: &mut Child,
    needle: &str,
) -> (String, BufReader<std::process::ChildStdout>) {
    let mut reader = BufReader::new(child.stdout.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        let n = reader.read_line(&mut line).unwrap();
        assert!(n > 0, "the recorder exited before {needle:?}: {seen}");
        seen.push_str(&line);
        if line.contains(needle) {
            return (seen, reader);
        }
    }
}

/// Records with `record_args` while `play_args` plays `bag`, stops the recorder
/// with SIGINT, and compares the bags.
fn play_into_record(dir: &Path, envs: &[(&str, &str)], play_args: &[&str], record_args: &[&str]) {
    let bag = simulate(dir);
    let out = dir.join("recorded");
    let mut record = Command::new(V2XPNP);
    record
        .arg("record")
        .arg("--out")
        .arg(&out)
        .arg("--topics")
        .args(topic_specs(&bag))
        .args(record_args)
        .envs(envs.iter().copied())
        .stdout(Stdio::piped());
    let mut recorder = record.spawn().unwrap();
    let (_, mut recorder_out) = wait_for_line(&mut recorder, "recording");

    let played = Command::new(V2XPNP)
        .arg("play")
        .arg(&bag)
        .args(["--rate", "2"])
        .args(play_args)
        .envs(envs.iter().copied())
        .output()
        .unwrap();
    let play_stdout = String::from_utf8_lossy(&played.stdout);
    assert!(
        played.status.success(),
        "play failed: {play_stdout}{}",
        String::from_utf8_lossy(&played.stderr)
    );
    assert!(play_stdout.contains("played 142 messages"), "{play_stdout}");

    std::thread::sleep(std::time::Duration::from_millis(500));
    let status = Command::new("kill")
        .args(["-INT", &recorder.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let status = recorder.wait().unwrap();
    let mut rest = String::new();
    recorder_out.read_to_string(&mut rest).unwrap();
    assert!(status.success(), "record failed ({status}): {rest}");
    assert!(rest.contains("recorded 142 messages"), "{rest}");

    let original = per_topic(&messages(&bag));
    let recorded = per_topic(&messages(&out));
    assert_eq!(
        recorded
            .iter()
            .map(|t| (&t.0, &t.1, t.2.len()))
            .collect::<Vec<_>>(),
        original
            .iter()
            .map(|t| (&t.0, &t.1, t.2.len()))
            .collect::<Vec<_>>(),
        "topics, types and counts"
    );
    for (o, r) in original.iter().zip(&recorded) {
        for (i, (a, b)) in o.2.iter().zip(&r.2).enumerate() {
            assert!(
                a == b,
                "{} message {i}: {} bytes became {} bytes",
                o.0,
                a.len(),
                b.len()
            );
        }
    }
    // Latched topics stay latched in the recording.
    let rec = BagReader::open(&out).unwrap();
    for topic in ["/map/vector", "/tf_static"] {
        assert_eq!(
            rec.topic(topic).unwrap().offered_qos_profiles[0].durability,
            Durability::TransientLocal,
            "{topic}"
        );
    }
}

#[test]
fn play_record_over_iceoryx2() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("v2xt_play_{}_", std::process::id());
    play_into_record(
        dir.path(),
        &[("V2XPNP_ICEORYX2_PREFIX", &prefix)],
        &["--transport", "iceoryx2"],
        &["--transport", "iceoryx2"],
    );
}

#[test]
fn play_record_over_dds() {
    // The test binary re-executes this test in a private network namespace; the
    // play and record processes it spawns inherit it.
    if !v2xpnp_nodes::netns::isolate("play_record_over_dds") {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    play_into_record(
        dir.path(),
        &[(
            "RUST_LOG",
            "warn,rustdds::network::udp_sender=error,ros2_client::distributions=error",
        )],
        &[
            "--transport",
            "dds",
            "--reliable",
            "--wait-for-subscribers-secs",
            "20",
            "--delay-secs",
            "1",
        ],
        &["--transport", "dds", "--reliable"],
    );
}
