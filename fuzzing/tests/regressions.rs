//! Replays on stable what the fuzzers found and start from: every committed case of
//! `regressions/<target>/` (inputs that once crashed, hung or allocated without bound,
//! kept after the fix) and the generated seeds of [`v2xpnp_fuzzing::seeds`], through
//! the same harnesses the cargo-fuzz targets run. A harness panics on a failure.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use v2xpnp_fuzzing::TARGETS;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

#[test]
fn committed_regression_cases_pass() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("regressions");
    let mut n = 0;
    for (target, harness) in TARGETS {
        let Ok(entries) = std::fs::read_dir(dir.join(target)) else {
            continue;
        };
        for entry in entries {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "md") {
                continue;
            }
            let data = std::fs::read(&path).unwrap();
            eprintln!("{target}: {}", path.display());
            harness(&data);
            n += 1;
        }
    }
    eprintln!("{n} regression cases");
}

#[test]
fn seeds_pass_and_cover_every_target() {
    let seeds = v2xpnp_fuzzing::seeds(root()).unwrap();
    for (target, harness) in TARGETS {
        let mine: Vec<&Vec<u8>> = seeds
            .iter()
            .filter(|(t, _)| *t == target)
            .map(|(_, s)| s)
            .collect();
        assert!(!mine.is_empty(), "no seed for {target}");
        for s in mine {
            harness(s);
        }
    }
}

#[test]
fn every_cdr_type_has_a_seed() {
    let seeds = v2xpnp_fuzzing::seeds(root()).unwrap();
    let picked: std::collections::BTreeSet<usize> = seeds
        .iter()
        .filter(|(t, _)| *t == "cdr_messages")
        .map(|(_, s)| usize::from(s[0]) % v2xpnp_fuzzing::CDR_TYPES.len())
        .collect();
    // Clock, AgentState and PredictedObjects are not in the sample bag; the rest are.
    for (i, ty) in v2xpnp_fuzzing::CDR_TYPES.iter().enumerate() {
        if ["Clock", "AgentState", "PredictedObjects"]
            .iter()
            .any(|s| ty.ends_with(s))
        {
            continue;
        }
        assert!(picked.contains(&i), "no seed of {ty}");
    }
}

#[test]
fn feature_seeds_decode() {
    // The seeds must reach the payload decoder, not stop at validation.
    let seeds = v2xpnp_fuzzing::seeds(root()).unwrap();
    let mut n = 0;
    for (_, s) in seeds
        .iter()
        .filter(|(t, s)| *t == "cdr_messages" && s[0] == 4)
    {
        let msg: v2xpnp_msgs::v2xpnp_msgs::BevFeature = v2xpnp_msgs::cdr::decode(&s[1..]).unwrap();
        v2xpnp_msgs::feature::decode(&msg).unwrap();
        n += 1;
    }
    assert_eq!(n, 3);
}
