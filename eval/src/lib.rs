//! Evaluation metrics of v2xpnp-ros, as SPEC section 5 and the paper's section 4.1
//! define them:
//!
//! - **AP** at IoU 0.3, 0.5 and 0.7 on BEV rotated boxes, all-point interpolated,
//!   detections sorted globally by score across frames ([`ap`], on [`iou`](mod@iou));
//! - **ADE**, **FDE** over the 3 s horizon and **MR** (FDE > 2 m) on true positives
//!   matched at IoU 0.5 ([`prediction`]);
//! - **EPA** = (hits - 0.5 false positives) / ground truth, matching by BEV centre
//!   distance <= 2 m with the Hungarian algorithm, ground truth counted only where
//!   its whole future is known ([`epa`], on [`assignment`]);
//! - the evaluation range x in [-70, 70] m, y in [-40, 40] m around the ego
//!   ([`range`]);
//! - accumulation over frames and scenarios, the paper's table and the JSON report
//!   ([`report`]);
//! - stable object ids across steps (the fusion node's and `v2xpnp eval`'s tracker)
//!   and identity switches per ground-truth track, CLEAR-MOT style ([`tracking`]).
//!
//! Each module's documentation states the exact definition, including the choices
//! the paper leaves open. The crate is pure Rust: no tch, no transport.
//!
//! ```
//! use v2xpnp_eval::{Box2, Detection, EvalConfig, Evaluator, GroundTruthBox, MethodInfo, Report};
//! use v2xpnp_vocab::CollaborationMode;
//!
//! // One car driving +x at 10 m/s: future centres at 0.5 s .. 3 s (2 Hz, 6 steps).
//! let future: Vec<[f64; 2]> = (1..=6).map(|k| [5.0 * k as f64, 0.0]).collect();
//! let car = Box2::new([0.0, 0.0], 4.5, 1.8, 0.0);
//! let truth = GroundTruthBox::new(7, car, 1, future.clone());
//! // A perfect detection, and a false positive far away.
//! let hit = Detection::new(car, 0.9, 1, future.clone());
//! let ghost = Detection::new(Box2::new([30.0, 20.0], 4.5, 1.8, 0.0), 0.8, 1, future);
//!
//! let mut ev = Evaluator::new(EvalConfig::default());
//! ev.add_frame(&[hit, ghost], &[truth])?;
//! let m = ev.metrics();
//! assert_eq!(m.ap50, Some(100.0)); // the TP ranks first: precision 1 up to recall 1
//! assert_eq!(m.ade, Some(0.0));
//! assert_eq!(m.epa, Some(50.0)); // (1 - 0.5 * 1) / 1
//!
//! let mut report = Report::new();
//! report.insert(CollaborationMode::Vc, MethodInfo::new("v2xpnp", "V2XPnP", true, true), m);
//! assert!(report.to_table().contains("| V2XPnP |"));
//! assert!(report.to_json_pretty()?.contains("\"vc\""));
//! # Ok::<(), v2xpnp_eval::EvalError>(())
//! ```

pub mod ap;
pub mod assignment;
pub mod epa;
pub mod iou;
pub mod object;
pub mod prediction;
pub mod range;
pub mod report;
pub mod tracking;

pub use ap::{
    expected_calibration_error, ApAccumulator, PlattScaling, ReliabilityBin, AP_IOU_THRESHOLDS,
};
pub use epa::{EpaAccumulator, EpaConfig};
pub use iou::{iou, iou_matrix, Box2};
pub use object::{ClassFilter, ClassId, Detection, GroundTruthBox, AUTOWARE_VEHICLE_CLASSES};
pub use prediction::{PredictionAccumulator, PredictionConfig};
pub use range::{isometry2_from_3d, isometry_from_xy_yaw, EvalRange, RangeRule};
pub use report::{
    parse_json_report, Calibration, EvalConfig, EvalCounts, Evaluator, JsonReport, MethodInfo,
    MethodResult, Metrics, Report,
};
pub use tracking::{IdSwitches, Observation, TrackId, Tracker, TrackerConfig};

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A detection's box, score or trajectory holds NaN or infinity.
    #[error("detection {index}: non-finite {field}")]
    NonFiniteDetection {
        /// Index in the frame's detections.
        index: usize,
        /// `box`, `score` or `trajectory`.
        field: &'static str,
    },
    /// A ground-truth box or one of its known future positions holds NaN or infinity.
    #[error("ground truth {index} (id {id}): non-finite {field}")]
    NonFiniteGroundTruth {
        /// Index in the frame's ground truth.
        index: usize,
        /// Track id.
        id: u64,
        /// `box` or `future`.
        field: &'static str,
    },
    /// A predicted trajectory does not have one point per horizon step.
    #[error("detection {index}: trajectory has {got} steps, the horizon has {expected}")]
    TrajectoryLength {
        /// Index in the frame's detections.
        index: usize,
        /// The configured horizon.
        expected: usize,
        /// Points given.
        got: usize,
    },
    /// A ground-truth future or its validity mask does not match the horizon.
    #[error(
        "ground truth {index} (id {id}): future has {future} steps and {valid} validity flags, the horizon has {expected}"
    )]
    FutureLength {
        /// Index in the frame's ground truth.
        index: usize,
        /// Track id.
        id: u64,
        /// The configured horizon.
        expected: usize,
        /// Future points given.
        future: usize,
        /// Validity flags given.
        valid: usize,
    },
    /// Two evaluators with different settings cannot be merged.
    #[error("cannot merge evaluators with different configurations")]
    ConfigMismatch,
    /// JSON (de)serialisation.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
}
