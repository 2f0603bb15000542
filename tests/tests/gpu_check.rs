//! The prepared GPU check (issue 15 item 3): `scripts/release/gpu_check.sh` (shipped as
//! the release's `bin/gpu_check.sh`; `package.rs` checks that it is there) runs on the
//! CPU here with small sizes, against this build's `v2xpnp` (`V2XPNP_CHECK_BIN`), and
//! its one results file holds every part with numbers: the agent step and the 4-agent
//! fusion in fp32, fp16 (forced on here) reported as not supported with libtorch's
//! reason, a training burst's samples per second, and node latency marked as not
//! included. Lite only: the paper configuration takes minutes a step on 2 CPU cores
//! (the script passes `--config paper` the same way).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Stdio};

use serde_json::Value;
use v2xpnp_tests::{bin, repo};

fn positive(v: &Value, what: &str) -> f64 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what} is not a number: {v}"));
    assert!(x.is_finite() && x > 0.0, "{what} = {x}");
    x
}

#[test]
fn gpu_check_writes_every_part_with_numbers_on_the_cpu() {
    let work = tempfile::tempdir().unwrap();
    let results = work.path().join("results.json");
    let out = Command::new("bash")
        .arg(repo().join("scripts/release/gpu_check.sh"))
        .args(["--device", "cpu", "--out"])
        .arg(&results)
        .env("V2XPNP_CHECK_BIN", bin("v2xpnp"))
        .env("V2XPNP_CHECK_CONFIGS", "lite")
        .env("V2XPNP_CHECK_POINTS", "20000")
        .env("V2XPNP_CHECK_ITERS", "2")
        .env("V2XPNP_CHECK_WARMUP", "1")
        .env("V2XPNP_CHECK_TRAIN_ITERS", "3")
        .env("V2XPNP_CHECK_FP16", "1")
        .env("V2XPNP_CHECK_PART_TIMEOUT", "120")
        .env("V2XPNP_CHECK_TRAIN_TIMEOUT", "120")
        .current_dir(work.path())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let log = format!(
        "status {}\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&results)
        .unwrap_or_else(|e| panic!("no {}: {e}\n{log}", results.display()));
    let json: Value =
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("not JSON: {e}\n{text}\n{log}"));
    assert!(out.status.success(), "gpu_check.sh failed:\n{log}\n{text}");
    assert_eq!(json["device"], "cpu", "{text}");
    assert_eq!(json["targets_ms"]["paper_agent_step_median"], 15, "{text}");
    let parts = json["parts"].as_object().unwrap();
    let mut names: Vec<&str> = parts.keys().map(String::as_str).collect();
    names.sort_unstable();
    assert_eq!(
        names,
        [
            "node_latency",
            "step/lite/fp16",
            "step/lite/fp32",
            "train/lite",
        ],
        "{text}"
    );
    let config = "lite";
    let step = &parts[&format!("step/{config}/fp32")];
    assert_eq!(step["status"], "measured", "{text}");
    assert_eq!(step["config"], config);
    assert_eq!(step["points"], 20000);
    assert_eq!(step["iterations"], 2);
    positive(&step["parameters"], "parameters");
    let ms = &step["ms"];
    let agent = positive(&ms["agent_step"]["median"], "agent step");
    let enc = positive(&ms["agent_encode_sweep"]["median"], "encode");
    positive(&ms["agent_fuse_history_compress"]["median"], "fuse");
    let ego = positive(&ms["fusion_4_agents"]["median"], "fusion");
    let total = positive(&ms["step_total"]["median"], "total");
    assert!(enc <= agent && agent <= total && ego <= total, "{step}");
    assert!(positive(&ms["step_total"]["max"], "max") >= total, "{step}");

    // fp16: the network builds its inputs in fp32 (pillars, poses, masks), so with
    // the VarStore in half precision libtorch refuses the first layer; the check
    // says so with libtorch's message instead of an error or a number. (When the
    // network gains an fp16 path, this becomes a measurement.)
    let half = &parts[&format!("step/{config}/fp16")];
    assert_eq!(half["precision"], "fp16", "{text}");
    assert_eq!(half["status"], "not supported", "{text}");
    let reason = half["reason"].as_str().unwrap();
    assert!(
        reason.contains("dtype") && reason.contains("Half") && !reason.contains("frame #"),
        "{reason}"
    );
    assert!(half.get("ms").is_none(), "{half}");

    let train = &parts[&format!("train/{config}")];
    assert_eq!(train["status"], "measured", "{text}");
    assert_eq!(train["iterations"], 3);
    let rate = positive(&train["samples_per_sec"], "samples/s");
    let its = positive(&train["iterations_per_sec"], "iterations/s");
    assert!((rate - its * 2.0).abs() < 1e-9 * rate, "batch 2: {train}");
    positive(&train["final_loss"], "loss");
    assert!(positive(&train["wall_secs"], "wall") >= positive(&train["timed_secs"], "timed"));
    assert_eq!(parts["node_latency"]["status"], "not included", "{text}");
}
