//! The PyTorch peer's data-parallel trainer (issue 15 item 5, `peer/torch/README.md`)
//! against the Rust trainer, on a fixed stage-3 batch of two scenes of
//! `bags/sample_vc.mcap` (`v2xpnp_pipeline::train::dump_fuse_batch`, the trainer's
//! own forward pass, loss, optimizer and schedule):
//!
//! 1. the peer's loss terms at the dumped weights equal the Rust trainer's, and its
//!    mean loss before each of 3 steps the Rust trainer's on the same batch
//!    (`peer/torch/train_ddp.py`'s tolerances);
//! 2. two processes (`torchrun --nproc_per_node 2`, gloo, one scene each) train 3
//!    steps with gradient all-reduce; both end with byte-identical weights, different
//!    from the initial ones, and a lower loss;
//! 3. the exported file loads strictly into the nodes' runtime and the models crate's
//!    network, whose detections of scene 0 equal the peer's with the same weights
//!    (count; boxes and trajectories to 1e-4 m, scores to 1e-5, parity_check's bounds)
//!    and differ from those of the initial weights (the comparison can fail).
//!
//! Needs `scripts/setup.sh --peer` (`.deps/peer-venv`); without it the test says
//! SKIPPED and passes, unless `V2XPNP_REQUIRE_PEER=1`, which makes that a failure.
//!
//! Run it: `cargo test --release -p v2xpnp-pipeline --test torch_train -- --nocapture`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;

use tch::{Device, Tensor};
use v2xpnp_models::decode::DetectedObject;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::train::{detections_from_dump, dump_fuse_batch, DumpOptions};

#[path = "../../models/tests/support/peer.rs"]
mod peer;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

/// The largest differences (boxes, scores, trajectories) between tch's detections and
/// the peer's, or `None` when their counts differ.
fn differences(ours: &[DetectedObject], peer: &HashMap<String, Tensor>) -> Option<[f64; 3]> {
    let boxes = Vec::<f32>::try_from(&peer["boxes"].reshape([-1])).unwrap();
    let scores = Vec::<f32>::try_from(&peer["scores"]).unwrap();
    let traj = Vec::<f32>::try_from(&peer["trajectories"].reshape([-1])).unwrap();
    if scores.len() != ours.len() {
        return None;
    }
    let max = |a: &mut dyn Iterator<Item = f32>, b: &[f32]| {
        a.zip(b)
            .map(|(x, y)| f64::from((x - y).abs()))
            .fold(0.0, f64::max)
    };
    Some([
        max(&mut ours.iter().flat_map(|d| d.box7), &boxes),
        max(&mut ours.iter().map(|d| d.score), &scores),
        max(
            &mut ours
                .iter()
                .flat_map(|d| d.trajectory.iter().flatten().copied()),
            &traj,
        ),
    ])
}

#[test]
fn the_pytorch_peer_trains_the_fusion_stage_with_ddp() {
    let root = repo();
    let Some(python) = peer::python(&root) else {
        return;
    };
    tch::set_num_threads(2);
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name);
    let config = root.join("models/configs/lite.yaml");
    let cfg = ModelConfig::load(&config).unwrap();
    let opts = DumpOptions {
        model: cfg.clone(),
        bag: root.join("bags/sample_vc.mcap"),
        init: Some(root.join("models/weights/lite.safetensors")),
        seed: 0,
        scenes: 2,
        iters: 3,
        stage_iters: 0,
        fuse_lr: 1e-3,
        pred_scale: 0.1,
        pred_ramp: 0.5,
        out: p("batch.safetensors"),
        weights_out: p("init.safetensors"),
        trained_out: Some(p("rust_trained.safetensors")),
    };
    let summary = dump_fuse_batch(&opts).unwrap();
    println!(
        "train_dump: agents {:?}, positives {:?}, mean loss {:?}",
        summary.agents, summary.positives, summary.losses
    );
    assert!(summary.positives.iter().all(|&n| n > 0));
    assert!(
        summary.agents.iter().all(|&n| n >= 2),
        "{:?}",
        summary.agents
    );

    let out = Command::new(&python)
        .arg(root.join("peer/torch/torchrun.py"))
        .args(["--standalone", "--nproc_per_node", "2"])
        .arg(root.join("peer/torch/train_ddp.py"))
        .arg(p("batch.safetensors"))
        .arg("--weights")
        .arg(p("init.safetensors"))
        .arg("--out-dir")
        .arg(p("ddp"))
        .arg("--config")
        .arg(&config)
        .arg("--rust-trained")
        .arg(p("rust_trained.safetensors"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    assert!(
        out.status.success() && stdout.contains("train_ddp: PASS"),
        "train_ddp failed ({}):\n{stdout}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );

    // Both ranks hold the same weights, and training moved them.
    let r0 = std::fs::read(p("ddp/rank0.safetensors")).unwrap();
    let r1 = std::fs::read(p("ddp/rank1.safetensors")).unwrap();
    assert!(r0 == r1, "the ranks' weights differ");
    let trained = p("ddp/trained.safetensors");
    assert_eq!(std::fs::read(&trained).unwrap(), r0);
    let read = |path: &Path| -> BTreeMap<String, Tensor> {
        Tensor::read_safetensors(path)
            .unwrap()
            .into_iter()
            .collect()
    };
    let (after, before) = (read(&trained), read(&p("init.safetensors")));
    assert!(after.keys().eq(before.keys()), "the exported keys differ");
    let moved = after
        .iter()
        .filter(|(k, _)| !k.ends_with(".running_mean") && !k.ends_with(".running_var"))
        .map(|(k, x)| (x - &before[k]).abs().max().double_value(&[]))
        .fold(0.0, f64::max);
    println!("largest parameter change by the peer's 3 steps: {moved:.3e}");
    assert!(moved > 1e-4, "{moved}");

    // The exported file loads in the nodes' runtime (strict: every tensor, shape).
    Runtime::load(&cfg, Some(&trained), Device::Cpu, FusionMode::Attention).unwrap();
    let peer: HashMap<String, Tensor> = Tensor::read_safetensors(p("ddp/detections.safetensors"))
        .unwrap()
        .into_iter()
        .collect();
    let ours = detections_from_dump(&cfg, &trained, &p("batch.safetensors"), 0).unwrap();
    assert!(!ours.is_empty());
    let d = differences(&ours, &peer);
    println!(
        "detections of scene 0 with the peer's trained weights: tch {}, peer {}, max |diff| boxes / scores / trajectories {d:?}",
        ours.len(),
        peer["scores"].size()[0]
    );
    let [db, ds, dt] = d.expect("the detection counts differ");
    assert!(db <= 1e-4 && ds <= 1e-5 && dt <= 1e-4, "{d:?}");
    // Control: the initial weights' detections are not the trained ones.
    let before =
        detections_from_dump(&cfg, &p("init.safetensors"), &p("batch.safetensors"), 0).unwrap();
    let c = differences(&before, &peer);
    println!("control, the initial weights' detections against the peer's trained: {c:?}");
    assert!(
        c.is_none_or(|[b, s, t]| b > 1e-4 || s > 1e-5 || t > 1e-4),
        "{c:?}"
    );
}
