//! The evaluation protocol: which simulator seeds train, which choose, which test.
//!
//! Every choice (checkpoint, run, threshold, calibration) is made on
//! [`VALIDATION_SEEDS`]; [`TEST_SEEDS`] are evaluated once per shipped model and
//! never used to choose anything. Training bags use [`TRAIN_BAG_SEEDS`], the
//! simulator stream draws from [`TRAIN_STREAM_SEEDS`]; the four ranges are disjoint
//! (tested), so no scene is in two of them whatever the preset.
//!
//! Seeds 100 and 101 were the only held-out bags of the weights shipped before this
//! protocol and chose between runs; they are validation seeds, not test seeds.

use std::ops::Range;

/// Seeds of the training bags (`models/weights/README.md`).
pub const TRAIN_BAG_SEEDS: Range<u64> = 1..100;
/// Seeds for choosing checkpoints, runs, thresholds and calibration.
pub const VALIDATION_SEEDS: Range<u64> = 100..200;
/// Seeds for the once-per-model test figures of `models/RESULTS.md`.
pub const TEST_SEEDS: Range<u64> = 9_000..9_100;
/// Seeds the simulator stream draws training scenarios from.
pub const TRAIN_STREAM_SEEDS: Range<u64> = 1_000_000..1_000_000_000;

/// Which split a seed belongs to, if any.
pub fn split_of(seed: u64) -> Option<&'static str> {
    [
        (TRAIN_BAG_SEEDS, "train (bags)"),
        (VALIDATION_SEEDS, "validation"),
        (TEST_SEEDS, "test"),
        (TRAIN_STREAM_SEEDS, "train (stream)"),
    ]
    .into_iter()
    .find(|(r, _)| r.contains(&seed))
    .map(|(_, n)| n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_splits_are_disjoint_and_the_old_held_out_seeds_validate() {
        let ranges = [
            TRAIN_BAG_SEEDS,
            VALIDATION_SEEDS,
            TEST_SEEDS,
            TRAIN_STREAM_SEEDS,
        ];
        for (i, a) in ranges.iter().enumerate() {
            for b in &ranges[i + 1..] {
                assert!(a.end <= b.start || b.end <= a.start, "{a:?} overlaps {b:?}");
            }
        }
        assert_eq!(split_of(100), Some("validation"));
        assert_eq!(split_of(101), Some("validation"));
        assert_eq!(split_of(9_000), Some("test"));
        assert_eq!(split_of(14), Some("train (bags)"));
        assert_eq!(split_of(5_000), None);
    }
}
