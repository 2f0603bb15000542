//! Writes the seed corpus of every fuzz target: `fuzz_seeds [OUT]` (default
//! `fuzzing/fuzz/corpus`), one folder per target, one file per seed.

use std::path::{Path, PathBuf};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .ok_or("no repository root")?
        .to_path_buf();
    let out = std::env::args()
        .nth(1)
        .map_or_else(|| root.join("fuzzing/fuzz/corpus"), PathBuf::from);
    let mut counts = std::collections::BTreeMap::new();
    for (target, seed) in v2xpnp_fuzzing::seeds(&root)? {
        let dir = out.join(target);
        std::fs::create_dir_all(&dir)?;
        let n = counts.entry(target).or_insert(0usize);
        std::fs::write(dir.join(format!("seed_{n:03}")), seed)?;
        *n += 1;
    }
    for (target, n) in counts {
        println!("{target}: {n} seeds in {}", out.join(target).display());
    }
    Ok(())
}
