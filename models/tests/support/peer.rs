//! The PyTorch peer's venv for the tests that run it (models' parity check, the
//! pipeline's DDP training check; included with `#[path]`).

use std::path::{Path, PathBuf};

/// `.deps/peer-venv/bin/python` under `root`, or `None` (after printing SKIPPED)
/// when `scripts/setup.sh --peer` has not made it.
///
/// # Panics
/// When it is missing and `V2XPNP_REQUIRE_PEER=1`.
pub fn python(root: &Path) -> Option<PathBuf> {
    let python = root.join(".deps/peer-venv/bin/python");
    if python.exists() {
        return Some(python);
    }
    let msg = format!(
        "{} is missing: run scripts/setup.sh --peer (the PyTorch peer's venv)",
        python.display()
    );
    assert!(
        std::env::var("V2XPNP_REQUIRE_PEER").as_deref() != Ok("1"),
        "{msg}"
    );
    println!("SKIPPED: {msg}");
    None
}
