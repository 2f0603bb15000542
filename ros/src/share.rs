//! Where the files the executables ship with live: launch files (`launch_yaml/`),
//! parameter files (`launch_yaml/params/`), model configurations (`models/configs/`),
//! weights (`models/weights/`) and the sample bag (`bags/`), in the same layout in
//! the source tree and in an installed prefix (`scripts/package.sh`):
//!
//! ```text
//! PREFIX/bin/{v2xpnp,agent_node,fusion_node,map_node}
//! PREFIX/share/v2xpnp/{launch_yaml,models/configs,models/weights,bags}/...
//! ```
//!
//! [`share_dir`] is `$(find-pkg-share v2xpnp)` of the launch files and the default of
//! every shipped file the commands and nodes take.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The environment variable that names the share directory outright.
pub const SHARE_DIR_ENV: &str = "V2XPNP_SHARE_DIR";

/// The share directory of this process: `$V2XPNP_SHARE_DIR` when set and not empty,
/// else an installed `PREFIX/share/v2xpnp` next to the running executable's
/// `PREFIX/bin`, else the source tree above the executable (`target/release/..` or
/// `target/release/deps/..`: the first ancestor with `launch_yaml/` and
/// `Cargo.toml`), else the source tree this crate was built from.
pub fn share_dir() -> PathBuf {
    let env: BTreeMap<String, String> = std::env::vars()
        .filter(|(k, _)| k == SHARE_DIR_ENV)
        .collect();
    let exe_dir = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(Path::to_path_buf));
    share_dir_from(&env, exe_dir.as_deref())
}

/// [`share_dir`] for a given environment and executable directory.
pub fn share_dir_from(env: &BTreeMap<String, String>, exe_dir: Option<&Path>) -> PathBuf {
    if let Some(dir) = env.get(SHARE_DIR_ENV).filter(|d| !d.is_empty()) {
        return PathBuf::from(dir);
    }
    if let Some(exe_dir) = exe_dir {
        if let Some(prefix) = exe_dir.parent() {
            let installed = prefix.join("share").join("v2xpnp");
            if installed.is_dir() {
                return installed;
            }
        }
        // A source tree: target/release/v2xpnp or target/release/deps/test-binary.
        for dir in exe_dir.ancestors().skip(1) {
            if dir.join("launch_yaml").is_dir() && dir.join("Cargo.toml").is_file() {
                return dir.to_path_buf();
            }
        }
    }
    // The source tree this crate was built from.
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// A shipped file: `rel` (`models/configs/lite.yaml`) under [`share_dir`].
pub fn share_path(rel: impl AsRef<Path>) -> PathBuf {
    share_dir().join(rel)
}

/// A file a user names, ROS 2 style: absolute, or relative to the working directory;
/// a relative path that is not there but is a shipped file (under [`share_dir`]) is
/// the shipped file, so `model_config: models/configs/lite.yaml` works from any
/// directory and in an installed prefix. Anything else is returned as given, for the
/// caller's error to name.
pub fn resolve_user_path(path: &str) -> PathBuf {
    resolve_user_path_in(path, &share_dir())
}

/// [`resolve_user_path`] against a given share directory.
pub fn resolve_user_path_in(path: &str, share: &Path) -> PathBuf {
    let p = Path::new(path);
    if path.is_empty() || p.is_absolute() || p.exists() {
        return p.to_path_buf();
    }
    let shipped = share.join(p);
    if shipped.exists() {
        shipped
    } else {
        p.to_path_buf()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn the_environment_wins() {
        let env = BTreeMap::from([(SHARE_DIR_ENV.to_owned(), "/opt/share".to_owned())]);
        assert_eq!(
            share_dir_from(&env, Some(Path::new("/nowhere/bin"))),
            PathBuf::from("/opt/share")
        );
    }

    #[test]
    fn an_installed_prefix_is_found_next_to_bin() {
        let dir = tempfile::tempdir().unwrap();
        let bin = dir.path().join("bin");
        let share = dir.path().join("share/v2xpnp");
        std::fs::create_dir_all(&bin).unwrap();
        std::fs::create_dir_all(&share).unwrap();
        assert_eq!(share_dir_from(&BTreeMap::new(), Some(&bin)), share);
        // An empty variable does not count.
        let env = BTreeMap::from([(SHARE_DIR_ENV.to_owned(), String::new())]);
        assert_eq!(share_dir_from(&env, Some(&bin)), share);
    }

    #[test]
    fn a_source_tree_is_found_above_target() {
        let dir = tempfile::tempdir().unwrap();
        let exe_dir = dir.path().join("target/release/deps");
        std::fs::create_dir_all(&exe_dir).unwrap();
        std::fs::create_dir_all(dir.path().join("launch_yaml")).unwrap();
        std::fs::write(dir.path().join("Cargo.toml"), "").unwrap();
        assert_eq!(share_dir_from(&BTreeMap::new(), Some(&exe_dir)), dir.path());
    }

    #[test]
    fn user_paths_resolve_from_the_working_directory_then_the_share_directory() {
        let share = tempfile::tempdir().unwrap();
        std::fs::create_dir_all(share.path().join("models/configs")).unwrap();
        std::fs::write(share.path().join("models/configs/only_shipped.yaml"), "").unwrap();
        assert_eq!(
            resolve_user_path_in("models/configs/only_shipped.yaml", share.path()),
            share.path().join("models/configs/only_shipped.yaml")
        );
        // Present in the working directory (the crate folder under cargo test).
        assert_eq!(
            resolve_user_path_in("Cargo.toml", share.path()),
            PathBuf::from("Cargo.toml")
        );
        // Absolute, empty or nowhere: as given.
        for p in ["/etc/none.yaml", "", "models/configs/missing.yaml"] {
            assert_eq!(resolve_user_path_in(p, share.path()), PathBuf::from(p));
        }
    }
}
