//! The release (issue 15 item 2): `scripts/package.sh --no-build` packs the binaries
//! of this build (`v2xpnp`, `agent_node`, `fusion_node`, `map_node`, next to this
//! test; `cargo nextest run --workspace` builds them, so nothing is rebuilt here) into
//! a tar.gz, which is unpacked into a temporary prefix and run from there:
//!
//! 1. the archive is at most 64 MiB and holds `bin/`, `lib/` and `share/v2xpnp/`;
//! 2. every binary is stripped and its only rpath is `$ORIGIN/../lib`: nothing points
//!    back into the build tree (`.deps/libtorch`), so before `v2xpnp-link-libtorch`
//!    libtorch does not resolve, and after it (from the build's libtorch, as a user
//!    would from `LIBTORCH`) it resolves from `PREFIX/lib`;
//! 3. `PREFIX/bin/v2xpnp launch PREFIX/share/v2xpnp/launch_yaml/vc.launch.yaml`, from
//!    an empty working directory with a bare environment (no `V2XPNP_*`, no
//!    `LD_LIBRARY_PATH`), resolves every executable, parameter file, config, weights
//!    file and the bag in the prefix (`--dry-run`), then runs the four agent nodes,
//!    cav1's fusion node, `play` and `record` over iceoryx2 (no DDS: no network) on
//!    the sample bag and records PredictedObjects on step stamps.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_rosbag::BagReader;
use v2xpnp_tests::{bin, repo};

const BINARIES: [&str; 4] = ["v2xpnp", "agent_node", "fusion_node", "map_node"];

fn text(out: &Output) -> String {
    format!(
        "status {}\n--- stdout\n{}\n--- stderr\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// A command with a bare environment: what a user's shell would have, and none of
/// cargo's (`LD_LIBRARY_PATH` with `.deps/libtorch/lib`, `CARGO_MANIFEST_DIR`).
fn bare(program: impl AsRef<std::ffi::OsStr>, cwd: &Path) -> Command {
    let mut c = Command::new(program);
    c.env_clear()
        .env("PATH", "/usr/local/bin:/usr/bin:/bin")
        .env(
            "HOME",
            std::env::var("HOME").unwrap_or_else(|_| "/root".into()),
        )
        .current_dir(cwd)
        .stdin(Stdio::null());
    c
}

fn readelf_dynamic(path: &Path) -> String {
    let out = Command::new("readelf")
        .arg("-d")
        .arg(path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "readelf -d {}: {}",
        path.display(),
        text(&out)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The bag's 2 Hz step stamps (clouds at 10 Hz from 1700000000.0 s for 3 s).
fn step_stamps() -> Vec<i64> {
    (0..6)
        .map(|k| 1_700_000_000_000_000_000 + k * 500_000_000)
        .collect()
}

#[test]
fn the_release_archive_installs_and_launches_the_sample_bag() {
    let bin_dir: PathBuf = bin("v2xpnp").parent().unwrap().to_path_buf();
    for b in BINARIES {
        bin(b);
    }
    let work = tempfile::tempdir().unwrap();
    let out_dir = work.path().join("out");

    // 1. Package.
    let out = Command::new("bash")
        .arg(repo().join("scripts/package.sh"))
        .arg("--no-build")
        .arg("--bin-dir")
        .arg(&bin_dir)
        .arg("--out")
        .arg(&out_dir)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let log = text(&out);
    assert!(out.status.success(), "package.sh --no-build:\n{log}");
    let line = String::from_utf8_lossy(&out.stdout)
        .lines()
        .find(|l| l.starts_with("package: archive "))
        .map(str::to_owned)
        .unwrap_or_else(|| panic!("no archive line:\n{log}"));
    let archive = PathBuf::from(
        line.trim_start_matches("package: archive ")
            .split(": ")
            .next()
            .unwrap(),
    );
    let size = std::fs::metadata(&archive).unwrap().len();
    assert!(
        line.contains(&format!(": {size} bytes")),
        "the printed size is the file's ({size}): {line}"
    );
    assert!(size <= 64 << 20, "{size} bytes, over 64 MiB");
    assert!(
        archive
            .file_name()
            .unwrap()
            .to_string_lossy()
            .ends_with("-linux-x86_64.tar.gz"),
        "{}",
        archive.display()
    );

    // Unpack as a user would, into a prefix of our choosing.
    let prefix = work.path().join("opt/v2xpnp");
    std::fs::create_dir_all(&prefix).unwrap();
    let untar = Command::new("tar")
        .arg("-xzf")
        .arg(&archive)
        .arg("-C")
        .arg(&prefix)
        .arg("--strip-components=1")
        .output()
        .unwrap();
    assert!(untar.status.success(), "tar -xzf: {}", text(&untar));
    let share = prefix.join("share/v2xpnp");
    for rel in [
        "launch_yaml/vc.launch.yaml",
        "launch_yaml/agent.launch.yaml",
        "launch_yaml/params/nodes.yaml",
        "models/configs/lite.yaml",
        "models/weights/lite.safetensors",
        "models/weights/lite_fcooper.safetensors",
        "bags/sample_vc.mcap",
        "README.md",
        "VERSION",
    ] {
        assert!(share.join(rel).is_file(), "share/v2xpnp/{rel} is missing");
    }
    assert!(prefix.join("lib").is_dir(), "no lib/");
    // The prepared GPU check (tests/tests/gpu_check.rs runs it) ships as it is.
    assert_eq!(
        std::fs::read(prefix.join("bin/gpu_check.sh")).unwrap(),
        std::fs::read(repo().join("scripts/release/gpu_check.sh")).unwrap(),
        "bin/gpu_check.sh"
    );
    {
        use std::os::unix::fs::PermissionsExt as _;
        let mode = std::fs::metadata(prefix.join("bin/gpu_check.sh"))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(
            mode & 0o111,
            0o111,
            "bin/gpu_check.sh is executable: {mode:o}"
        );
    }
    assert!(
        std::fs::read_dir(prefix.join("lib"))
            .unwrap()
            .next()
            .is_none(),
        "lib/ ships empty"
    );

    // 2. Stripped, rpath $ORIGIN/../lib only, libtorch NEEDED.
    for b in BINARIES {
        let path = prefix.join("bin").join(b);
        let dynamic = readelf_dynamic(&path);
        assert!(
            dynamic.contains("Library rpath: [$ORIGIN/../lib]"),
            "{b}: {dynamic}"
        );
        assert!(
            !dynamic.contains("RUNPATH") && !dynamic.contains(".deps"),
            "{b}: {dynamic}"
        );
        assert!(
            dynamic.contains("Shared library: [libtorch_cpu.so]"),
            "{b}: {dynamic}"
        );
        let sections = Command::new("readelf")
            .arg("-S")
            .arg(&path)
            .output()
            .unwrap();
        let sections = String::from_utf8_lossy(&sections.stdout);
        assert!(
            !sections.contains(".symtab") && !sections.contains(".debug_line"),
            "{b} is not stripped"
        );
        let installed = std::fs::metadata(&path).unwrap().len();
        let built = std::fs::metadata(bin_dir.join(b)).unwrap().len();
        assert!(installed < built, "{b}: {installed} bytes, built {built}");
    }
    let link = prefix.join("bin/v2xpnp-link-libtorch");
    let check = bare(&link, work.path()).arg("--check").output().unwrap();
    assert!(
        !check.status.success()
            && String::from_utf8_lossy(&check.stdout).contains("libtorch_cpu.so"),
        "before linking, libtorch must not resolve (no path into the build tree):\n{}",
        text(&check)
    );
    let libtorch = repo().join(".deps/libtorch");
    let linked = bare(&link, work.path())
        .env("LIBTORCH", &libtorch)
        .output()
        .unwrap();
    assert!(
        linked.status.success(),
        "v2xpnp-link-libtorch:\n{}",
        text(&linked)
    );
    let lib_torch = prefix.join("lib/libtorch_cpu.so");
    assert!(
        std::fs::symlink_metadata(&lib_torch)
            .unwrap()
            .file_type()
            .is_symlink(),
        "lib/libtorch_cpu.so is a link"
    );
    assert_eq!(
        std::fs::canonicalize(&lib_torch).unwrap(),
        std::fs::canonicalize(libtorch.join("lib/libtorch_cpu.so")).unwrap()
    );
    let ldd = bare("ldd", work.path())
        .arg(prefix.join("bin/v2xpnp"))
        .output()
        .unwrap();
    let ldd_text = String::from_utf8_lossy(&ldd.stdout);
    assert!(
        ldd_text.contains(&format!(
            "libtorch_cpu.so => {}/bin/../lib/libtorch_cpu.so",
            prefix.display()
        )) && !ldd_text.contains("not found"),
        "{}",
        text(&ldd)
    );

    // 3. Launch from the prefix, in an empty working directory.
    let cwd = work.path().join("elsewhere");
    std::fs::create_dir_all(&cwd).unwrap();
    let v2xpnp = prefix.join("bin/v2xpnp");
    let launch_file = share.join("launch_yaml/vc.launch.yaml");
    let dry = bare(&v2xpnp, &cwd)
        .arg("launch")
        .arg(&launch_file)
        .arg("--dry-run")
        .output()
        .unwrap();
    let dry_text = String::from_utf8_lossy(&dry.stdout).into_owned();
    assert!(dry.status.success(), "--dry-run:\n{}", text(&dry));
    for p in [
        prefix.join("bin/agent_node"),
        prefix.join("bin/fusion_node"),
        share.join("launch_yaml/params/nodes.yaml"),
        share.join("models/configs/lite.yaml"),
        share.join("models/weights/lite.safetensors"),
        share.join("bags/sample_vc.mcap"),
    ] {
        assert!(
            dry_text.contains(&p.display().to_string()),
            "{} is not in the dry run:\n{dry_text}",
            p.display()
        );
    }
    assert!(
        dry_text.contains(&format!("{} play", v2xpnp.display())),
        "play is the installed v2xpnp:\n{dry_text}"
    );
    let repo_root = repo().display().to_string();
    assert!(
        !dry_text.contains(&repo_root),
        "the dry run names the source tree {repo_root}:\n{dry_text}"
    );

    let record = work.path().join("outputs.mcap");
    let run = bare(&v2xpnp, &cwd)
        .arg("launch")
        .arg(&launch_file)
        .arg(format!("record:={}", record.display()))
        .args(["rate:=0.5", "play_delay:=3.0", "--color", "never"])
        .env("V2XPNP_TORCH_THREADS", "1")
        .env(
            "V2XPNP_ICEORYX2_PREFIX",
            format!("v2xt_pkg_{}_", std::process::id()),
        )
        .env("RUST_LOG", "warn,agent_node=info,fusion_node=info")
        .output()
        .unwrap();
    let run_text = text(&run);
    assert!(
        run.status.success(),
        "the installed launch failed:\n{run_text}"
    );
    let reader = BagReader::open(&record)
        .unwrap_or_else(|e| panic!("no recording {}: {e}\n{run_text}", record.display()));
    let objects: Vec<PredictedObjects> = reader
        .messages::<PredictedObjects>("/cav1/perception/objects")
        .unwrap_or_else(|e| panic!("no /cav1/perception/objects: {e}\n{run_text}"))
        .map(|m| m.unwrap().msg)
        .collect();
    assert!(
        !objects.is_empty(),
        "nothing on /cav1/perception/objects:\n{run_text}"
    );
    let steps = step_stamps();
    let mut boxes = 0;
    for msg in &objects {
        let stamp = msg.header.stamp.as_nanos();
        assert!(steps.contains(&stamp), "{stamp} is not a step stamp");
        assert_eq!(msg.header.frame_id, "map");
        for o in &msg.objects {
            assert!(o.existence_probability > 0.0 && o.existence_probability <= 1.0);
            assert!(o.shape.dimensions.x > 0.0 && o.shape.dimensions.y > 0.0);
            assert_eq!(o.kinematics.predicted_paths[0].path.len(), 7);
        }
        boxes += msg.objects.len();
    }
    // The shipped weights (share/v2xpnp/models/weights/lite.safetensors, which the
    // launch file takes by default) detect cars in the sample bag (nodes_bag scores
    // them); a node without weights says so.
    assert!(
        boxes > 0,
        "no detections over {} steps:\n{run_text}",
        objects.len()
    );
    assert!(
        !run_text.contains("no `weights` given"),
        "the nodes ran without weights:\n{run_text}"
    );
}
