//! The PyTorch peer's parity check (issue 15 item 4, `peer/torch/README.md`): the tch
//! network on fixed synthetic inputs (`examples/parity_dump.rs`, included here as a
//! module) against the independent eager-PyTorch implementation in `peer/torch`, which
//! loads the same safetensors weights and config:
//!
//! 1. the shipped `lite` weights: every intermediate map, the head outputs and the
//!    decoded detections (count, order, boxes, scores, trajectories);
//! 2. the seeded initial weights (whose multi-agent attention has live query, key and
//!    relation weights; the shipped ones have them decayed to zero): the maps.
//!
//! Each run also proves the tolerance can fail: weights moved by 1e-2 must be caught.
//! Tolerances are `peer/torch/parity_check.py`'s. Needs `scripts/setup.sh --peer`
//! (`.deps/peer-venv`); without it the test says SKIPPED and passes, unless
//! `V2XPNP_REQUIRE_PEER=1`, which makes a missing peer a failure.
//!
//! Run it: `cargo test --release -p v2xpnp-models --test torch_peer -- --nocapture`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test

#[allow(dead_code)] // reason: its `main` and flag parsing are the example's
#[path = "../examples/parity_dump.rs"]
mod parity_dump;

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "support/peer.rs"]
mod peer;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn check(python: &Path, dump: &Path, weights: &Path, extra: &[&str]) {
    let root = repo();
    let out = Command::new(python)
        .arg(root.join("peer/torch/parity_check.py"))
        .arg(dump)
        .arg("--config")
        .arg(root.join("models/configs/lite.yaml"))
        .arg("--weights")
        .arg(weights)
        .args(extra)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(
        out.status.success() && stdout.contains("parity: PASS"),
        "parity check failed ({}):\n{stdout}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_pytorch_peer_computes_the_same_network() {
    let root = repo();
    let Some(python) = peer::python(&root) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let shipped = root.join("models/weights/lite.safetensors");
    let base = parity_dump::Args {
        config: root.join("models/configs/lite.yaml"),
        weights: shipped.clone(),
        out: Some(dir.path().join("shipped.safetensors")),
        ..Default::default()
    };
    parity_dump::run(&base).unwrap();
    check(
        &python,
        &dir.path().join("shipped.safetensors"),
        &shipped,
        &[],
    );

    let seeded = dir.path().join("seeded_weights.safetensors");
    let args = parity_dump::Args {
        weights: "seeded".into(),
        save_weights: Some(seeded.clone()),
        out: Some(dir.path().join("seeded.safetensors")),
        ..base
    };
    parity_dump::run(&args).unwrap();
    check(
        &python,
        &dir.path().join("seeded.safetensors"),
        &seeded,
        &["--skip-detections"],
    );
}
