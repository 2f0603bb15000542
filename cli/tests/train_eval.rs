//! `v2xpnp train` and `v2xpnp eval` end to end on the committed sample bag (a few
//! iterations: this checks the plumbing, checkpoints, resume, the report's shape and
//! the errors, not the accuracy; models/RESULTS.md has the accuracy).

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn run(args: &[&str]) -> anyhow::Result<String> {
    let mut out = Vec::new();
    let mut full = vec!["v2xpnp"];
    full.extend_from_slice(args);
    v2xpnp_cli::run_args(full, &mut out)?;
    Ok(String::from_utf8(out).unwrap())
}

#[test]
fn train_resume_and_eval_on_the_sample_bag() {
    let dir = tempfile::tempdir().unwrap();
    let bag = repo().join("bags/sample_vc.mcap");
    let bag = bag.to_str().unwrap();
    let out_dir = dir.path().join("w");
    let out_s = out_dir.to_str().unwrap();
    let args = [
        "train",
        "--data",
        bag,
        "--out-dir",
        out_s,
        "--detect-iters",
        "4",
        "--fuse-iters",
        "4",
        "--multi-step-fraction",
        "0.5",
        "--recalibrate-bn",
        "2",
        "--fcooper-iters",
        "2",
        "--checkpoint-every",
        "2",
        "--quiet",
        "--seed",
        "3",
    ];
    let text = run(&args).unwrap();
    assert!(text.contains("lite.safetensors"), "{text}");
    let weights = out_dir.join("lite.safetensors");
    let fcooper = out_dir.join("lite_fcooper.safetensors");
    assert!(weights.is_file() && fcooper.is_file());
    assert!(out_dir.join("stage1.safetensors").is_file());
    // One metrics line per iteration of every stage, all finite.
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 4 + 4 + 2);
    assert!(lines
        .iter()
        .all(|l| l["loss"].as_f64().unwrap().is_finite()));
    assert_eq!(lines[0]["stage"], "detect");
    assert_eq!(lines[9]["stage"], "fcooper");
    // Half the stage-3 scenes went through multi-step communication.
    let multi: Vec<bool> = lines[4..8]
        .iter()
        .map(|l| l["multi_step"].as_bool().unwrap())
        .collect();
    assert_eq!(multi, vec![false, true, false, true], "{lines:?}");

    // Resuming a finished run changes nothing.
    let before = std::fs::read(&weights).unwrap();
    let mut resumed = args.to_vec();
    resumed.push("--resume");
    run(&resumed).unwrap();
    assert_eq!(std::fs::read(&weights).unwrap(), before);

    // A run from these weights without stage 1 writes no stage-1 file.
    let again = dir.path().join("again");
    let text = run(&[
        "train",
        "--data",
        bag,
        "--out-dir",
        again.to_str().unwrap(),
        "--init",
        weights.to_str().unwrap(),
        "--detect-iters",
        "0",
        "--fuse-iters",
        "1",
        "--recalibrate-bn",
        "0",
        "--fcooper-iters",
        "0",
        "--quiet",
    ])
    .unwrap();
    assert!(again.join("lite.safetensors").is_file(), "{text}");
    assert!(!again.join("stage1.safetensors").exists());

    // A corrupt checkpoint position is an error naming the file.
    std::fs::write(out_dir.join("checkpoint.json"), "{not json").unwrap();
    let err = run(&resumed).unwrap_err();
    assert!(format!("{err:#}").contains("checkpoint.json"), "{err:#}");

    // Evaluation: the JSON has mode -> method -> the seven metrics.
    let json = dir.path().join("eval.json");
    let text = run(&[
        "eval",
        "--data",
        bag,
        "--mode",
        "vc",
        "--weights",
        weights.to_str().unwrap(),
        "--fcooper-weights",
        fcooper.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
        "--quiet",
    ])
    .unwrap();
    assert!(
        text.contains("V2XPnP") && text.contains("No Fusion"),
        "{text}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for method in [
        "no_fusion",
        "late",
        "early",
        "fcooper",
        "v2xpnp",
        "v2xpnp_multistep",
    ] {
        let m = &report["vc"][method];
        for key in ["ap30", "ap50", "ap70", "ade", "fde", "mr", "epa"] {
            assert!(
                m.get(key).is_some(),
                "vc.{method}.{key} missing in {report}"
            );
        }
    }
}

#[test]
fn missing_or_mismatched_weights_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let bag = repo().join("bags/sample_vc.mcap");
    let missing = dir.path().join("nope.safetensors");
    let err = run(&[
        "eval",
        "--data",
        bag.to_str().unwrap(),
        "--methods",
        "v2xpnp",
        "--weights",
        missing.to_str().unwrap(),
        "--quiet",
    ])
    .unwrap_err();
    assert!(format!("{err:#}").contains("nope.safetensors"), "{err:#}");

    // Weights of another config: the first mismatched tensor is named.
    let paper = v2xpnp_models::ModelConfig::paper();
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _net = v2xpnp_models::network::V2xpnp::new(
        &vs,
        &paper,
        v2xpnp_models::network::FusionMode::Attention,
    )
    .unwrap();
    let other = dir.path().join("paper.safetensors");
    v2xpnp_models::weights::save(&vs, &other).unwrap();
    let err = run(&[
        "eval",
        "--data",
        bag.to_str().unwrap(),
        "--methods",
        "v2xpnp",
        "--weights",
        other.to_str().unwrap(),
        "--quiet",
    ])
    .unwrap_err();
    let msg = format!("{err:#}");
    assert!(
        msg.contains("paper.safetensors") && msg.contains("tensor `"),
        "{msg}"
    );

    // A bag that does not exist.
    let err = run(&["eval", "--data", "/nonexistent/x.mcap", "--quiet"]).unwrap_err();
    assert!(
        format!("{err:#}").contains("/nonexistent/x.mcap"),
        "{err:#}"
    );
}

#[test]
fn streamed_training_needs_no_bag_and_checks_its_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let out_dir = dir.path().join("s");
    let out_s = out_dir.to_str().unwrap();
    let config = repo().join("models/configs/lite.yaml");
    let common = [
        "train",
        "--stream",
        "--stream-densities",
        "8@2,4@4",
        "--stream-presets",
        "vc",
        "--stream-duration-secs",
        "2.5",
        "--config",
        config.to_str().unwrap(),
        "--out-dir",
        out_s,
        "--quiet",
    ];
    // Stage 1 streamed, then stages 3 and 4 on one simulated scene's cached features.
    let mut args = common.to_vec();
    args.extend([
        "--detect-iters",
        "2",
        "--stream-scenes",
        "1",
        "--fuse-iters",
        "2",
        "--fcooper-iters",
        "1",
        "--recalibrate-bn",
        "1",
    ]);
    let text = run(&args).unwrap();
    assert!(text.contains("lite.safetensors"), "{text}");
    assert!(out_dir.join("lite_fcooper.safetensors").is_file());
    let stages: Vec<String> = std::fs::read_to_string(out_dir.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            assert!(v["loss"].as_f64().unwrap().is_finite(), "{l}");
            v["stage"].as_str().unwrap().to_string()
        })
        .collect();
    assert_eq!(stages, ["detect", "detect", "fuse", "fuse", "fcooper"]);

    // Bad densities and presets name themselves.
    for (flag, value) in [
        ("--stream-densities", "16@0"),
        ("--stream-presets", "nowhere"),
    ] {
        let mut bad = common.to_vec();
        bad.extend([flag, value, "--detect-iters", "1"]);
        let err = format!("{:#}", run(&bad).unwrap_err());
        assert!(err.contains(flag) && err.contains(value), "{err}");
    }
}

#[test]
fn eval_scores_against_what_the_ego_sees_and_writes_the_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let bag = repo().join("bags/sample_vc.mcap");
    let bag = bag.to_str().unwrap();
    let mut truth = Vec::new();
    for gt in ["mode", "ego"] {
        let path = dir.path().join(format!("cal_{gt}.json"));
        let text = run(&[
            "eval",
            "--data",
            bag,
            "--methods",
            "no_fusion",
            "--gt",
            gt,
            "--calibration",
            path.to_str().unwrap(),
            "--quiet",
        ])
        .unwrap();
        assert!(text.contains("Score calibration"), "{text}");
        // The fusion node's tracker over the same steps, and ids new every step.
        assert!(text.contains("Identity switches (CLEAR-MOT"), "{text}");
        let row = text
            .lines()
            .find(|l| l.starts_with("| VC | no_fusion |") && l.matches('|').count() == 10)
            .unwrap_or_else(|| panic!("no identity-switch row: {text}"));
        let cells: Vec<&str> = row.split('|').map(str::trim).collect();
        let (tracked, per_step): (u64, u64) =
            (cells[5].parse().unwrap(), cells[8].parse().unwrap());
        assert!(tracked <= per_step, "{row}");
        let cal: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let c = &cal["vc"]["no_fusion"];
        let bins = c["bins"].as_array().unwrap();
        assert_eq!(bins.len(), 10);
        let binned: u64 = bins.iter().map(|b| b["detections"].as_u64().unwrap()).sum();
        assert_eq!(binned, c["detections"].as_u64().unwrap());
        assert!(binned > 0, "{c}");
        truth.push(c["ground_truth"].as_u64().unwrap());
    }
    // The peers of the sample see objects the ego does not.
    assert!(truth[1] > 0 && truth[1] < truth[0], "{truth:?}");
    let err = run(&["eval", "--data", bag, "--gt", "peers", "--quiet"]).unwrap_err();
    assert!(format!("{err:#}").contains("--gt peers"), "{err:#}");
}
