//! Helpers shared by the integration tests.

pub mod crafted;
pub mod python;
/// Sample values for every message type (shared with the msgs crate's own tests).
#[path = "../../msgs/tests/support/sample.rs"]
pub mod sample;

use std::path::{Path, PathBuf};

/// The repository root (above this crate).
///
/// # Panics
/// Never in this layout (the crate lives one level below the root).
#[allow(clippy::expect_used)]
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_path_buf()
}

/// An executable built next to the running test or bench binary
/// (`target/release/deps/NAME-HASH` -> `target/release/NAME`).
///
/// # Panics
/// If it is not built, saying how to build it.
#[allow(clippy::expect_used)]
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the running executable");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>/deps/");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built: run `cargo build --release --bins` (nextest --workspace builds it)",
        path.display()
    );
    path
}

/// Runs `v2xpnp launch LAUNCH` to its end over iceoryx2 (one torch thread, services
/// under `iceoryx2_prefix` plus this process's id, `RUST_LOG` as given) and returns its
/// stdout and stderr; panics with them if the launch fails.
pub fn run_launch(launch: &Path, iceoryx2_prefix: &str, rust_log: &str) -> String {
    let out = std::process::Command::new(bin("v2xpnp"))
        .arg("launch")
        .arg(launch)
        .args(["--color", "never"])
        .env("V2XPNP_TORCH_THREADS", "1")
        .env(
            "V2XPNP_ICEORYX2_PREFIX",
            format!("{iceoryx2_prefix}{}_", std::process::id()),
        )
        .env("RUST_LOG", rust_log)
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap_or_else(|e| panic!("v2xpnp launch {}: {e}", launch.display()));
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "the launch failed:\n{log}");
    log
}
