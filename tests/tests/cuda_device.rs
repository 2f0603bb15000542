//! Asking for a GPU where there is none fails, with the reason, in every entry point
//! that takes a device (issue 15 item 1): `v2xpnp eval --device`, `v2xpnp train
//! --device` and the nodes' `device` parameter all go through
//! `v2xpnp_models::device::parse_device`, and none of them falls back to the CPU.
//!
//! On a machine without a GPU (and in the default CPU-only build, always) `cuda`
//! fails with "CUDA is not available", saying whether this build links libtorch_cuda
//! (readelf -d of the binary decides which reason is expected). Where libtorch sees a
//! GPU (a `scripts/cargo_cuda.sh` build on a GPU machine), `cuda:64`, a device past
//! the last one, must fail instead.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::{Command, Output, Stdio};

use v2xpnp_tests::{bin, repo};

fn text(out: &Output) -> String {
    format!(
        "status {}\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn links_libtorch_cuda(exe: &std::path::Path) -> bool {
    let out = Command::new("readelf").arg("-d").arg(exe).output().unwrap();
    assert!(out.status.success(), "readelf -d {}", exe.display());
    String::from_utf8_lossy(&out.stdout).contains("Shared library: [libtorch_cuda.so]")
}

/// What the error must say for `spec` here.
fn expected(spec: &str, build_links_cuda: bool) -> Vec<String> {
    if v2xpnp_models::device::parse_device("cuda").is_ok() {
        return vec![
            format!("device {spec:?}: only "),
            "CUDA device(s) visible".into(),
        ];
    }
    let mut e = vec![
        format!("device {spec:?}: CUDA is not available: "),
        "; use device cpu".into(),
    ];
    if build_links_cuda {
        e.push("this build links ".into());
        e.push("libtorch_cuda.so".into());
    } else {
        e.push("this build links libtorch for the CPU only".into());
        e.push("scripts/setup.sh --cuda".into());
    }
    e
}

fn assert_fails_with(out: &Output, what: &str, expected: &[String]) {
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{what} succeeded:\n{}", text(out));
    for e in expected {
        assert!(
            stderr.contains(e.as_str()),
            "{what}: no {e:?} in\n{}",
            text(out)
        );
    }
}

#[test]
fn asking_for_cuda_without_a_gpu_fails_with_the_reason() {
    let gpu = v2xpnp_models::device::parse_device("cuda").is_ok();
    let spec = if gpu { "cuda:64" } else { "cuda" };
    let v2xpnp = bin("v2xpnp");
    let cuda_build = links_libtorch_cuda(&v2xpnp);
    // The test binary and the binaries come from the same build.
    assert_eq!(
        v2xpnp_models::device::links_libtorch_cuda(),
        cuda_build,
        "this test and {} disagree on libtorch_cuda",
        v2xpnp.display()
    );
    let want = expected(spec, cuda_build);
    let bag = repo().join("bags/sample_vc.mcap");
    let out_dir = tempfile::tempdir().unwrap();

    let eval = Command::new(&v2xpnp)
        .args(["eval", "--methods", "v2xpnp", "--device", spec, "--data"])
        .arg(&bag)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_fails_with(&eval, "v2xpnp eval --device", &want);

    let train = Command::new(&v2xpnp)
        .args(["train", "--quiet", "--device", spec, "--data"])
        .arg(&bag)
        .arg("--out-dir")
        .arg(out_dir.path().join("train"))
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert_fails_with(&train, "v2xpnp train --device", &want);

    // The nodes load the model before they open a transport: nothing is published.
    for (node, extra) in [
        ("agent_node", &[][..]),
        ("fusion_node", &["-p", "collaboration_mode:=vc"][..]),
    ] {
        let out = Command::new(bin(node))
            .args([
                "--ros-args",
                "-r",
                "__ns:=/cav1",
                "-p",
                "agent_id:=cav1",
                "-p",
                "agent_type:=cav",
                "-p",
                "agent_index:=1",
                "-p",
                "transport:=iceoryx2",
                "-p",
            ])
            .arg(format!("device:={spec}"))
            .args(extra)
            .env(
                "V2XPNP_ICEORYX2_PREFIX",
                format!("v2xt_cuda_{}_", std::process::id()),
            )
            .stdin(Stdio::null())
            .output()
            .unwrap();
        assert_fails_with(&out, &format!("{node} -p device:={spec}"), &want);
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("parameter `device`"),
            "{node} names the parameter:\n{}",
            text(&out)
        );
    }
}
