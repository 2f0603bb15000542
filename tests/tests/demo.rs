//! The README's main job, `v2xpnp demo`, end to end on the committed sample bag: the
//! real node processes over iceoryx2 (one host, no DDS), the recorded objects scored,
//! the no-fusion baseline computed from the ego's features of the same recorded run,
//! the picture written.
//!
//! - The table has a V2XPnP (nodes) row and a No Fusion row with numbers.
//! - All three peers are within 50 m of cav1 at the last step and the demo says so.
//! - The PNG decodes (its PNG signature and size).
//! - With the shipped weights, V2XPnP through the nodes beats no fusion on AP@0.5 and
//!   EPA: the gain the demo exists to show (deterministic: the nodes' recordings are
//!   byte-identical run to run, see `nodes_bag`).
//!
//! The binaries (`v2xpnp`, `agent_node`, `fusion_node`) come from this test's target
//! folder; `cargo nextest run --workspace` builds them.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};
use v2xpnp_tests::{bin, repo};

/// AP@0.5 and EPA of the table row whose method starts with `label`.
fn row(table: &str, label: &str) -> (f64, f64) {
    let line = table
        .lines()
        .find(|l| l.trim_start_matches('|').trim_start().starts_with(label))
        .unwrap_or_else(|| panic!("no row {label:?} in:\n{table}"));
    let cells: Vec<&str> = line.split('|').map(str::trim).collect();
    // | Method | E2E | Map | AP@0.5 | ADE | FDE | MR | EPA |
    let num = |i: usize| -> f64 {
        cells[i]
            .parse()
            .unwrap_or_else(|e| panic!("cell {i} of {line:?}: {e}"))
    };
    (num(4), num(8))
}

#[test]
fn demo_runs_and_shows_the_cooperation_gain() {
    for b in ["agent_node", "fusion_node"] {
        bin(b);
    }
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin("v2xpnp"))
        .arg("demo")
        .arg("--out-dir")
        .arg(dir.path())
        .env(
            "V2XPNP_ICEORYX2_PREFIX",
            format!("v2xt_demo_{}_", std::process::id()),
        )
        .current_dir(repo())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "v2xpnp demo failed:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (ap, epa) = row(&text, "V2XPnP (nodes)");
    let (ap_nf, epa_nf) = row(&text, "No Fusion (ego's recorded features)");
    assert!(
        text.contains("cav1 fused cav2, rsu1, rsu2"),
        "all three peers are fused at the last step:\n{text}"
    );
    let png = std::fs::read(dir.path().join("bev.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "bev.png is a PNG");
    let width = u32::from_be_bytes(png[16..20].try_into().unwrap());
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert!(width >= 600 && height >= 600, "{width} x {height}");
    assert!(dir.path().join("output.mcap").is_file());
    if repo().join("models/weights/lite.safetensors").exists() {
        assert!(
            ap > ap_nf && epa > epa_nf,
            "V2XPnP through the nodes (AP@0.5 {ap}, EPA {epa}) does not beat no fusion \
             (AP@0.5 {ap_nf}, EPA {epa_nf}) on the sample:\n{text}"
        );
    } else {
        eprintln!("no shipped weights: the untrained network's metrics are not compared");
    }
}
