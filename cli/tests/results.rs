//! The shipped weights reproduce `models/RESULTS.md`: the held-out `vc` seed 100 bag
//! is simulated again (deterministic: the same bytes as the one evaluated), evaluated
//! with the shipped weights, and compared with the committed report
//! `models/results/vc_seed100.json` (what `v2xpnp eval` wrote for the table).

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn run(args: &[&str]) -> String {
    let mut out = Vec::new();
    let mut full = vec!["v2xpnp"];
    full.extend_from_slice(args);
    v2xpnp_cli::run_args(full, &mut out).unwrap();
    String::from_utf8(out).unwrap()
}

#[test]
fn shipped_weights_reproduce_the_committed_results_on_a_held_out_seed() {
    let weights = repo().join("models/weights/lite.safetensors");
    let expected_path = repo().join("models/results/vc_seed100.json");
    assert!(weights.is_file(), "{} is shipped", weights.display());
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&expected_path).unwrap()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("test_vc_100.mcap");
    let bag_s = bag.to_str().unwrap();
    run(&[
        "simulate",
        "--preset",
        "vc",
        "--seed",
        "100",
        "--duration-secs",
        "20",
        "--beams",
        "16",
        "--azimuth-resolution-deg",
        "1.2",
        "--out",
        bag_s,
    ]);
    let json = dir.path().join("eval.json");
    run(&[
        "eval",
        "--data",
        bag_s,
        "--mode",
        "vc",
        "--methods",
        "no_fusion,late,v2xpnp",
        "--json",
        json.to_str().unwrap(),
        "--quiet",
    ]);
    let got: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for method in ["no_fusion", "late", "v2xpnp"] {
        for (key, tolerance) in [
            ("ap30", 0.5),
            ("ap50", 0.5),
            ("ap70", 0.5),
            ("ade", 0.05),
            ("fde", 0.05),
            ("mr", 1.0),
            ("epa", 1.0),
        ] {
            let e = expected["vc"][method][key].as_f64();
            let g = got["vc"][method][key].as_f64();
            match (e, g) {
                (Some(e), Some(g)) => assert!(
                    (e - g).abs() <= tolerance,
                    "vc.{method}.{key}: committed {e}, measured {g}"
                ),
                (e, g) => assert_eq!(e, g, "vc.{method}.{key}"),
            }
        }
    }
}
