//! Accumulation over frames and scenarios, the final metrics, the paper's table and
//! the JSON report.
//!
//! An [`Evaluator`] takes frames one at a time (all scenarios of one collaboration
//! mode and method go through one evaluator, or through several that are
//! [merged](Evaluator::merge)); [`Evaluator::metrics`] gives [`Metrics`]. A
//! [`Report`] collects metrics per collaboration mode and method, prints the
//! paper's table (`Method | E2E | Map | AP@0.5 | ADE | FDE | MR | EPA` per mode)
//! and writes JSON `mode -> method -> {"ap30", "ap50", "ap70", "ade", "fde", "mr",
//! "epa"}`.

use std::collections::BTreeMap;
use std::fmt;

use nalgebra::Isometry2;
use serde::ser::SerializeMap;
use serde::{Deserialize, Serialize, Serializer};
use v2xpnp_vocab::CollaborationMode;

use crate::ap::{
    expected_calibration_error, greedy_match_in_order, score_order, ApAccumulator, PlattScaling,
    ReliabilityBin, AP_IOU_THRESHOLDS,
};
use crate::epa::{EpaAccumulator, EpaConfig};
use crate::iou::{iou_matrix, Box2};
use crate::object::{ClassFilter, Detection, GroundTruthBox};
use crate::prediction::{displacement_errors, PredictionAccumulator, PredictionConfig};
use crate::range::EvalRange;
use crate::EvalError;

/// Settings of an evaluation. Loads from YAML/JSON; unknown keys are rejected and
/// missing ones take the defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalConfig {
    /// Future steps of every trajectory and ground-truth future (paper: 3 s at
    /// 2 Hz = 6).
    pub horizon_steps: usize,
    /// Classes evaluated (merged).
    pub classes: ClassFilter,
    /// ADE, FDE and MR.
    pub prediction: PredictionConfig,
    /// EPA.
    pub epa: EpaConfig,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            horizon_steps: 6,
            classes: ClassFilter::All,
            prediction: PredictionConfig::default(),
            epa: EpaConfig::default(),
        }
    }
}

/// The metrics of one method in one collaboration mode, in the paper's units:
/// AP, MR and EPA in percent, ADE and FDE in metres. `None` where a metric is
/// undefined (no ground truth, or no matched object with a known future).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Metrics {
    /// AP at IoU 0.3, percent.
    pub ap30: Option<f64>,
    /// AP at IoU 0.5, percent.
    pub ap50: Option<f64>,
    /// AP at IoU 0.7, percent.
    pub ap70: Option<f64>,
    /// Average displacement error on matched true positives, metres.
    pub ade: Option<f64>,
    /// Final displacement error on matched true positives, metres.
    pub fde: Option<f64>,
    /// Miss rate (FDE > 2 m) on matched true positives, percent.
    pub mr: Option<f64>,
    /// End-to-end perception and prediction accuracy, percent.
    pub epa: Option<f64>,
}

/// The counts behind [`Metrics`], for logs and sanity checks.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalCounts {
    /// Frames added.
    pub frames: usize,
    /// Ground-truth boxes (after the class filter).
    pub ground_truth: usize,
    /// Detections (after the class filter).
    pub detections: usize,
    /// True positives at IoU 0.3, 0.5, 0.7.
    pub true_positives: [usize; 3],
    /// ADE/FDE/MR sums and counts.
    pub prediction: PredictionAccumulator,
    /// EPA hits, false positives and counted ground truth.
    pub epa: EpaAccumulator,
}

/// Accumulates detections and ground truth over frames and scenarios.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluator {
    cfg: EvalConfig,
    ap: [ApAccumulator; 3],
    prediction: PredictionAccumulator,
    epa: EpaAccumulator,
    frames: usize,
    detections: usize,
    duplicates: usize,
}

/// How far scores are from meaning "probability of a true positive", and how many
/// detections repeat an object already found ([`Evaluator::calibration`]).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Calibration {
    /// Ten score bins over `[0, 1]`, true positives at IoU 0.5.
    pub bins: Vec<ReliabilityBin>,
    /// Expected calibration error over the bins (`None` without detections).
    pub ece: Option<f64>,
    /// Detections.
    pub detections: usize,
    /// Ground-truth objects.
    pub ground_truth: usize,
    /// False positives at IoU 0.5 that overlap (IoU >= 0.5) an object a higher-scoring
    /// detection already matched: boxes NMS left twice on one object.
    pub duplicates: usize,
    /// The Platt scaling that would calibrate these scores (true positives at IoU
    /// 0.5), for `post.score_calibration`; `None` where no fit exists.
    pub platt: Option<PlattScaling>,
}

fn finite2(p: [f64; 2]) -> bool {
    p[0].is_finite() && p[1].is_finite()
}

fn box_is_finite(b: &Box2) -> bool {
    finite2(b.center_xy) && b.length.is_finite() && b.width.is_finite() && b.yaw.is_finite()
}

impl Evaluator {
    /// An empty evaluator.
    pub fn new(cfg: EvalConfig) -> Self {
        Self {
            cfg,
            ap: AP_IOU_THRESHOLDS.map(ApAccumulator::new),
            prediction: PredictionAccumulator::default(),
            epa: EpaAccumulator::default(),
            frames: 0,
            detections: 0,
            duplicates: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &EvalConfig {
        &self.cfg
    }

    fn validate(&self, dets: &[Detection], gts: &[GroundTruthBox]) -> Result<(), EvalError> {
        let h = self.cfg.horizon_steps;
        for (index, d) in dets.iter().enumerate() {
            if !box_is_finite(&d.bbox) {
                return Err(EvalError::NonFiniteDetection {
                    index,
                    field: "box",
                });
            }
            if !d.score.is_finite() {
                return Err(EvalError::NonFiniteDetection {
                    index,
                    field: "score",
                });
            }
            if d.trajectory.len() != h {
                return Err(EvalError::TrajectoryLength {
                    index,
                    expected: h,
                    got: d.trajectory.len(),
                });
            }
            if !d.trajectory.iter().all(|&p| finite2(p)) {
                return Err(EvalError::NonFiniteDetection {
                    index,
                    field: "trajectory",
                });
            }
        }
        for (index, g) in gts.iter().enumerate() {
            if !box_is_finite(&g.bbox) {
                return Err(EvalError::NonFiniteGroundTruth {
                    index,
                    id: g.id,
                    field: "box",
                });
            }
            if g.future.len() != h || g.future_valid.len() != h {
                return Err(EvalError::FutureLength {
                    index,
                    id: g.id,
                    expected: h,
                    future: g.future.len(),
                    valid: g.future_valid.len(),
                });
            }
            // Unknown steps may hold anything (NaN placeholders included).
            let known_finite = g
                .future
                .iter()
                .zip(&g.future_valid)
                .all(|(&p, &v)| !v || finite2(p));
            if !known_finite {
                return Err(EvalError::NonFiniteGroundTruth {
                    index,
                    id: g.id,
                    field: "future",
                });
            }
        }
        Ok(())
    }

    /// Add one frame: the detections and ground truth of one ego at one time step,
    /// all in one frame of reference, already limited to the evaluation range (see
    /// [`add_frame_in_range`](Self::add_frame_in_range)).
    ///
    /// # Errors
    /// A non-finite box, score or known position, or a trajectory or future whose
    /// length is not `horizon_steps`. Nothing is added then.
    pub fn add_frame(
        &mut self,
        dets: &[Detection],
        gts: &[GroundTruthBox],
    ) -> Result<(), EvalError> {
        self.validate(dets, gts)?;
        let classes = &self.cfg.classes;
        let dets: Vec<&Detection> = dets.iter().filter(|d| classes.keeps(d.class)).collect();
        let gts: Vec<&GroundTruthBox> = gts.iter().filter(|g| classes.keeps(g.class)).collect();

        let det_boxes: Vec<Box2> = dets.iter().map(|d| d.bbox).collect();
        let gt_boxes: Vec<Box2> = gts.iter().map(|g| g.bbox).collect();
        let scores: Vec<f64> = dets.iter().map(|d| d.score).collect();
        let ious = iou_matrix(&det_boxes, &gt_boxes);

        for acc in &mut self.ap {
            acc.add_frame_ious(&ious, &scores);
        }
        let matched = greedy_match_in_order(&ious, &score_order(&scores), AP_IOU_THRESHOLDS[1]);
        self.duplicates += matched
            .iter()
            .enumerate()
            .filter(|(d, m)| {
                m.is_none() && (0..ious.ncols()).any(|g| ious[(*d, g)] >= AP_IOU_THRESHOLDS[1])
            })
            .count();

        let pc = &self.cfg.prediction;
        let order: Vec<usize> = score_order(&scores)
            .into_iter()
            .filter(|&d| scores[d] >= pc.min_score)
            .collect();
        let det_to_gt = greedy_match_in_order(&ious, &order, pc.iou_threshold);
        for (d, g) in det_to_gt.iter().enumerate() {
            if let Some(g) = g {
                let truth = gts[*g];
                let e =
                    displacement_errors(&dets[d].trajectory, &truth.future, &truth.future_valid);
                self.prediction.add(e, pc.miss_threshold_m);
            }
        }

        self.epa
            .add_frame(&self.cfg.epa, self.cfg.horizon_steps, &dets, &gts);
        self.frames += 1;
        self.detections += dets.len();
        Ok(())
    }

    /// [`add_frame`](Self::add_frame) after keeping only the boxes inside `range`
    /// around the ego, whose pose in the boxes' frame is `map_from_ego`.
    ///
    /// # Errors
    /// As [`add_frame`](Self::add_frame), for the boxes kept.
    pub fn add_frame_in_range(
        &mut self,
        dets: &[Detection],
        gts: &[GroundTruthBox],
        range: &EvalRange,
        map_from_ego: &Isometry2<f64>,
    ) -> Result<(), EvalError> {
        let dets = range.filter_detections(map_from_ego, dets);
        let gts = range.filter_ground_truth(map_from_ego, gts);
        self.add_frame(&dets, &gts)
    }

    /// Append another evaluator's frames (for example one scenario evaluated on
    /// another thread). The result equals adding its frames here, after ours.
    ///
    /// # Errors
    /// [`EvalError::ConfigMismatch`] when the settings differ.
    pub fn merge(&mut self, other: &Evaluator) -> Result<(), EvalError> {
        if self.cfg != other.cfg {
            return Err(EvalError::ConfigMismatch);
        }
        for (a, b) in self.ap.iter_mut().zip(&other.ap) {
            a.merge(b);
        }
        self.prediction.merge(&other.prediction);
        self.epa.merge(&other.epa);
        self.frames += other.frames;
        self.detections += other.detections;
        self.duplicates += other.duplicates;
        Ok(())
    }

    /// Score reliability at IoU 0.5 (ten bins) and duplicate detections so far.
    pub fn calibration(&self) -> Calibration {
        let bins = self.ap[1].reliability(10);
        Calibration {
            ece: expected_calibration_error(&bins),
            bins,
            detections: self.ap[1].num_detections(),
            ground_truth: self.ap[1].num_gt(),
            duplicates: self.duplicates,
            platt: self.ap[1].platt_fit(),
        }
    }

    /// The metrics so far.
    pub fn metrics(&self) -> Metrics {
        let pct = |v: Option<f64>| v.map(|v| 100.0 * v);
        Metrics {
            ap30: pct(self.ap[0].average_precision()),
            ap50: pct(self.ap[1].average_precision()),
            ap70: pct(self.ap[2].average_precision()),
            ade: self.prediction.ade_m(),
            fde: self.prediction.fde_m(),
            mr: pct(self.prediction.miss_rate()),
            epa: pct(self.epa.epa(self.cfg.epa.fp_penalty)),
        }
    }

    /// The counts behind the metrics.
    pub fn counts(&self) -> EvalCounts {
        EvalCounts {
            frames: self.frames,
            ground_truth: self.ap[0].num_gt(),
            detections: self.detections,
            true_positives: [
                self.ap[0].num_true_positives(),
                self.ap[1].num_true_positives(),
                self.ap[2].num_true_positives(),
            ],
            prediction: self.prediction.clone(),
            epa: self.epa.clone(),
        }
    }
}

/// A method's row header in the table.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct MethodInfo {
    /// JSON key and command-line name, e.g. `no_fusion`, `v2xpnp`.
    pub key: String,
    /// Name in the table, e.g. `No Fusion`, `V2XPnP`.
    pub label: String,
    /// End-to-end (one network perceives and predicts).
    pub e2e: bool,
    /// Uses the vector map.
    pub map: bool,
}

impl MethodInfo {
    /// A method row header.
    pub fn new(key: impl Into<String>, label: impl Into<String>, e2e: bool, map: bool) -> Self {
        Self {
            key: key.into(),
            label: label.into(),
            e2e,
            map,
        }
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodResult {
    /// Which method.
    pub method: MethodInfo,
    /// Its metrics.
    pub metrics: Metrics,
}

/// Metrics per collaboration mode and method, in the paper's mode order and the
/// methods' insertion order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Report {
    sections: Vec<(CollaborationMode, Vec<MethodResult>)>,
}

/// The JSON report read back: mode key -> method key -> metrics.
pub type JsonReport = BTreeMap<String, BTreeMap<String, Metrics>>;

/// Parse a JSON report written by [`Report::to_json_pretty`].
///
/// # Errors
/// Malformed JSON or an unexpected shape.
pub fn parse_json_report(json: &str) -> Result<JsonReport, EvalError> {
    Ok(serde_json::from_str(json)?)
}

impl Report {
    /// An empty report.
    pub fn new() -> Self {
        Self::default()
    }

    /// Set a method's metrics in a mode (replacing that method's earlier row).
    pub fn insert(&mut self, mode: CollaborationMode, method: MethodInfo, metrics: Metrics) {
        let pos = match self.sections.iter().position(|(m, _)| *m == mode) {
            Some(pos) => pos,
            None => {
                self.sections.push((mode, Vec::new()));
                self.sections.sort_by_key(|(m, _)| *m);
                self.sections
                    .iter()
                    .position(|(m, _)| *m == mode)
                    .unwrap_or(self.sections.len() - 1)
            }
        };
        let rows = &mut self.sections[pos].1;
        match rows.iter_mut().find(|r| r.method.key == method.key) {
            Some(row) => *row = MethodResult { method, metrics },
            None => rows.push(MethodResult { method, metrics }),
        }
    }

    /// A method's metrics in a mode.
    pub fn get(&self, mode: CollaborationMode, method_key: &str) -> Option<&Metrics> {
        self.rows(mode)
            .iter()
            .find(|r| r.method.key == method_key)
            .map(|r| &r.metrics)
    }

    /// The rows of one mode (empty when absent).
    pub fn rows(&self, mode: CollaborationMode) -> &[MethodResult] {
        self.sections
            .iter()
            .find(|(m, _)| *m == mode)
            .map(|(_, rows)| rows.as_slice())
            .unwrap_or(&[])
    }

    /// The modes present, in the paper's order.
    pub fn modes(&self) -> impl Iterator<Item = CollaborationMode> + '_ {
        self.sections.iter().map(|(m, _)| *m)
    }

    /// The JSON report, pretty-printed.
    ///
    /// # Errors
    /// Only if serialisation fails (it does not for finite or absent values; a
    /// non-finite number becomes `null`).
    pub fn to_json_pretty(&self) -> Result<String, EvalError> {
        Ok(serde_json::to_string_pretty(self)?)
    }

    /// The paper's table, one Markdown table per mode (also readable as plain text).
    pub fn to_table(&self) -> String {
        self.to_string()
    }
}

impl Serialize for Report {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        struct Rows<'a>(&'a [MethodResult]);
        impl Serialize for Rows<'_> {
            fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                let mut map = serializer.serialize_map(Some(self.0.len()))?;
                for r in self.0 {
                    map.serialize_entry(&r.method.key, &r.metrics)?;
                }
                map.end()
            }
        }
        let mut map = serializer.serialize_map(Some(self.sections.len()))?;
        for (mode, rows) in &self.sections {
            map.serialize_entry(mode.name(), &Rows(rows))?;
        }
        map.end()
    }
}

fn fmt_value(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{v:.decimals$}"),
        _ => "-".to_owned(),
    }
}

#[derive(Clone, Copy)]
enum Align {
    Left,
    Center,
    Right,
}

fn pad(s: &str, width: usize, align: Align) -> String {
    let n = s.chars().count();
    let fill = width.saturating_sub(n);
    let (l, r) = match align {
        Align::Left => (0, fill),
        Align::Right => (fill, 0),
        Align::Center => (fill / 2, fill - fill / 2),
    };
    format!("{}{s}{}", " ".repeat(l), " ".repeat(r))
}

impl fmt::Display for Report {
    /// One Markdown table per mode, in the paper's column order.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const HEADER: [&str; 8] = [
            "Method",
            "E2E",
            "Map",
            "AP@0.5 (%)",
            "ADE (m)",
            "FDE (m)",
            "MR (%)",
            "EPA (%)",
        ];
        const ALIGN: [Align; 8] = [
            Align::Left,
            Align::Center,
            Align::Center,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
            Align::Right,
        ];
        let check = |b: bool| if b { "✓" } else { "" }.to_owned();
        for (k, (mode, rows)) in self.sections.iter().enumerate() {
            if k > 0 {
                writeln!(f)?;
            }
            writeln!(f, "{} ({})", mode.label(), mode.description())?;
            writeln!(f)?;
            let cells: Vec<[String; 8]> = rows
                .iter()
                .map(|r| {
                    let m = &r.metrics;
                    [
                        r.method.label.clone(),
                        check(r.method.e2e),
                        check(r.method.map),
                        fmt_value(m.ap50, 1),
                        fmt_value(m.ade, 2),
                        fmt_value(m.fde, 2),
                        fmt_value(m.mr, 1),
                        fmt_value(m.epa, 1),
                    ]
                })
                .collect();
            let mut width = HEADER.map(|h| h.chars().count());
            for row in &cells {
                for (w, c) in width.iter_mut().zip(row) {
                    *w = (*w).max(c.chars().count());
                }
            }
            let line = |f: &mut fmt::Formatter<'_>, row: &[String; 8]| -> fmt::Result {
                let parts: Vec<String> = (0..8).map(|i| pad(&row[i], width[i], ALIGN[i])).collect();
                writeln!(f, "| {} |", parts.join(" | "))
            };
            line(f, &HEADER.map(str::to_owned))?;
            // Markdown rule: each cell spans its width plus the two padding spaces.
            let rule: Vec<String> = (0..8)
                .map(|i| match ALIGN[i] {
                    Align::Left => "-".repeat(width[i] + 2),
                    Align::Right => format!("{}:", "-".repeat(width[i] + 1)),
                    Align::Center => format!(":{}:", "-".repeat(width[i])),
                })
                .collect();
            writeln!(f, "|{}|", rule.join("|"))?;
            for row in &cells {
                line(f, row)?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::object::AUTOWARE_VEHICLE_CLASSES;
    use crate::range::isometry_from_xy_yaw;

    const H: usize = 6;

    /// A straight path at 5 m per step from (x, y).
    fn path(x: f64, y: f64) -> Vec<[f64; 2]> {
        (1..=H).map(|k| [x + 5.0 * k as f64, y]).collect()
    }

    fn car(x: f64, y: f64) -> Box2 {
        Box2::new([x, y], 4.5, 1.8, 0.0)
    }

    fn gt(id: u64, x: f64, y: f64) -> GroundTruthBox {
        GroundTruthBox::new(id, car(x, y), 1, path(x, y))
    }

    fn perfect(g: &GroundTruthBox, score: f64) -> Detection {
        Detection::new(g.bbox, score, g.class, g.future.clone())
    }

    fn scene(frame: usize) -> Vec<GroundTruthBox> {
        (0..4)
            .map(|k| {
                gt(
                    (frame * 10 + k) as u64,
                    12.0 * k as f64 - 20.0,
                    3.0 * frame as f64,
                )
            })
            .collect()
    }

    #[test]
    fn perfect_detections_give_ap_100_ade_0_epa_100() {
        let mut ev = Evaluator::new(EvalConfig::default());
        for frame in 0..5 {
            let gts = scene(frame);
            let dets: Vec<Detection> = gts.iter().map(|g| perfect(g, 0.9)).collect();
            ev.add_frame(&dets, &gts).unwrap();
        }
        let m = ev.metrics();
        assert_eq!(m.ap30, Some(100.0));
        assert_eq!(m.ap50, Some(100.0));
        assert_eq!(m.ap70, Some(100.0));
        assert_eq!(m.ade, Some(0.0));
        assert_eq!(m.fde, Some(0.0));
        assert_eq!(m.mr, Some(0.0));
        assert_eq!(m.epa, Some(100.0));
        let c = ev.counts();
        assert_eq!((c.frames, c.ground_truth, c.detections), (5, 20, 20));
        assert_eq!(c.true_positives, [20, 20, 20]);
    }

    #[test]
    fn all_false_positives_give_ap_0_and_negative_epa() {
        // 4 GT, 4 detections 100 m away: AP 0; EPA = (0 - 0.5 * 4) / 4 = -50 %.
        // No true positive: ADE, FDE, MR undefined.
        let mut ev = Evaluator::new(EvalConfig::default());
        let gts = scene(0);
        let dets: Vec<Detection> = gts
            .iter()
            .map(|g| {
                let far =
                    GroundTruthBox::new(0, car(g.bbox.center_xy[0], 100.0), 1, path(0.0, 100.0));
                perfect(&far, 0.9)
            })
            .collect();
        ev.add_frame(&dets, &gts).unwrap();
        let m = ev.metrics();
        assert_eq!(m.ap50, Some(0.0));
        assert_eq!(m.epa, Some(-50.0));
        assert_eq!((m.ade, m.fde, m.mr), (None, None, None));
    }

    #[test]
    fn mixed_hand_case_over_two_frames() {
        // Frame 1: GT a (0, 0), b (20, 0). Detections:
        //   d1 score 0.9 on a, shifted 0.5 m in x (IoU: overlap 4.0 x 1.8 of
        //      4.5 x 1.8 boxes = 7.2 / (8.1 + 8.1 - 7.2) = 0.8), trajectory a's
        //      future + (0, 1) -> per-step error 1: ADE 1, FDE 1, a hit.
        //   d2 score 0.4 far away: FP for AP; below EPA's 0.6, so not an EPA FP.
        // Frame 2: GT c (0, 10) with future known for 3 of 6 steps. Detections:
        //   d3 score 0.8 on c exactly, trajectory c's future + (3, 0): ADE 3 over
        //      the 3 known steps, no FDE.
        //   d4 score 0.7 far away: FP for AP and for EPA.
        // AP (any threshold <= 0.8): order 0.9 TP, 0.8 TP, 0.7 FP, 0.4 FP, 3 GT:
        //   recall 1/3 2/3 2/3 2/3, precision 1 1 2/3 1/2 -> AP = 2/3 * 1 = 66.67 %.
        //   At 0.3/0.5 the same; at 0.7 also (IoU 0.8 >= 0.7).
        // ADE = (1 + 3) / 2 = 2; FDE = 1 (d1 only); MR = 0 / 1 = 0.
        // EPA: counted GT a, b (c's future is partial) = 2; hits: d1 = 1;
        //   FP: d4 = 1 (d3 matched c, not an FP) -> (1 - 0.5) / 2 = 25 %.
        let mut ev = Evaluator::new(EvalConfig::default());
        let a = gt(1, 0.0, 0.0);
        let b = gt(2, 20.0, 0.0);
        let mut d1 = perfect(&a, 0.9);
        d1.bbox.center_xy[0] += 0.5;
        for p in &mut d1.trajectory {
            p[1] += 1.0;
        }
        let d2 = perfect(&gt(9, -60.0, 30.0), 0.4);
        ev.add_frame(&[d1, d2], &[a, b]).unwrap();

        let c = gt(3, 0.0, 10.0).with_valid(vec![true, true, true, false, false, false]);
        let mut d3 = perfect(&c, 0.8);
        for p in &mut d3.trajectory {
            p[0] += 3.0;
        }
        let d4 = perfect(&gt(9, 60.0, -30.0), 0.7);
        ev.add_frame(&[d3, d4], &[c]).unwrap();

        let m = ev.metrics();
        for ap in [m.ap30, m.ap50, m.ap70] {
            assert!((ap.unwrap() - 200.0 / 3.0).abs() < 1e-9, "{ap:?}");
        }
        assert!((m.ade.unwrap() - 2.0).abs() < 1e-12);
        assert!((m.fde.unwrap() - 1.0).abs() < 1e-12);
        assert_eq!(m.mr, Some(0.0));
        assert_eq!(m.epa, Some(25.0));
    }

    #[test]
    fn prediction_iou_threshold_is_a_parameter() {
        // A detection with IoU 1/3 (shifted by half a 2 x 2 box) and a 4 m FDE:
        // a TP for prediction at IoU 0.3, not at 0.5.
        let g = GroundTruthBox::new(1, Box2::new([0.0, 0.0], 2.0, 2.0, 0.0), 1, path(0.0, 0.0));
        let mut d = perfect(&g, 0.9);
        d.bbox.center_xy[0] += 1.0;
        d.trajectory[H - 1][1] += 4.0;
        let mut strict = Evaluator::new(EvalConfig::default());
        strict
            .add_frame(std::slice::from_ref(&d), std::slice::from_ref(&g))
            .unwrap();
        assert_eq!(strict.metrics().fde, None);
        let cfg = EvalConfig {
            prediction: PredictionConfig {
                iou_threshold: 0.3,
                ..PredictionConfig::default()
            },
            ..EvalConfig::default()
        };
        let mut loose = Evaluator::new(cfg);
        loose.add_frame(&[d], &[g]).unwrap();
        assert_eq!(loose.metrics().fde, Some(4.0));
        assert_eq!(loose.metrics().mr, Some(100.0));
    }

    #[test]
    fn class_filter_drops_other_classes_from_both_sides() {
        // A pedestrian GT (7) with no detection and a pedestrian FP are ignored by
        // the vehicle filter: the car alone gives perfect scores.
        let cfg = EvalConfig {
            classes: ClassFilter::autoware_vehicles(),
            ..EvalConfig::default()
        };
        let mut ev = Evaluator::new(cfg);
        let car_gt = gt(1, 0.0, 0.0);
        let mut ped_gt = gt(2, 10.0, 0.0);
        ped_gt.class = 7;
        let mut ped_fp = perfect(&gt(3, -30.0, 0.0), 0.9);
        ped_fp.class = 7;
        let mut truck_det = perfect(&car_gt, 0.9);
        truck_det.class = 2; // matching is class-agnostic within the merged set
        ev.add_frame(&[truck_det, ped_fp], &[car_gt, ped_gt])
            .unwrap();
        let m = ev.metrics();
        assert_eq!((m.ap50, m.epa), (Some(100.0), Some(100.0)));
        assert_eq!(ev.counts().ground_truth, 1);
        assert!(AUTOWARE_VEHICLE_CLASSES.contains(&2));
    }

    #[test]
    fn merging_scenarios_equals_one_evaluator() {
        let frames: Vec<(Vec<Detection>, Vec<GroundTruthBox>)> = (0..6)
            .map(|f| {
                let gts = scene(f);
                let mut dets: Vec<Detection> = gts
                    .iter()
                    .take(f % 4 + 1)
                    .map(|g| perfect(g, 0.3 + 0.1 * f as f64))
                    .collect();
                dets.push(perfect(&gt(99, 60.0, 30.0), 0.95 - 0.1 * f as f64));
                (dets, gts)
            })
            .collect();
        let mut one = Evaluator::new(EvalConfig::default());
        let mut first = Evaluator::new(EvalConfig::default());
        let mut second = Evaluator::new(EvalConfig::default());
        for (k, (d, g)) in frames.iter().enumerate() {
            one.add_frame(d, g).unwrap();
            if k < 3 { &mut first } else { &mut second }
                .add_frame(d, g)
                .unwrap();
        }
        first.merge(&second).unwrap();
        assert_eq!(first.metrics(), one.metrics());
        assert_eq!(first.counts(), one.counts());
        let other_cfg = EvalConfig {
            horizon_steps: 4,
            ..EvalConfig::default()
        };
        assert!(matches!(
            first.merge(&Evaluator::new(other_cfg)),
            Err(EvalError::ConfigMismatch)
        ));
    }

    #[test]
    fn range_is_applied_in_the_ego_frame() {
        // Ego at (100, 0) facing +y. GT 50 m east of it (ego y = -50: out), GT 50 m
        // north (ego x = 50: in). A detection on each: only the northern pair counts.
        let ego = isometry_from_xy_yaw(100.0, 0.0, std::f64::consts::FRAC_PI_2);
        let east = gt(1, 150.0, 0.0);
        let north = gt(2, 100.0, 50.0);
        let dets = [perfect(&east, 0.9), perfect(&north, 0.8)];
        let mut ev = Evaluator::new(EvalConfig::default());
        ev.add_frame_in_range(&dets, &[east, north], &EvalRange::default(), &ego)
            .unwrap();
        let c = ev.counts();
        assert_eq!((c.ground_truth, c.detections), (1, 1));
        assert_eq!(ev.metrics().ap50, Some(100.0));
    }

    #[test]
    fn malformed_inputs_are_rejected_with_the_index() {
        let mut ev = Evaluator::new(EvalConfig::default());
        let g = gt(5, 0.0, 0.0);
        let mut short = perfect(&g, 0.9);
        short.trajectory.pop();
        let err = ev
            .add_frame(&[short], std::slice::from_ref(&g))
            .unwrap_err();
        assert!(matches!(
            err,
            EvalError::TrajectoryLength {
                index: 0,
                expected: 6,
                got: 5
            }
        ));
        let nan = perfect(&g, f64::NAN);
        assert!(matches!(
            ev.add_frame(&[nan], std::slice::from_ref(&g)),
            Err(EvalError::NonFiniteDetection { field: "score", .. })
        ));
        let bad_mask = g.clone().with_valid(vec![true; 5]);
        let err = ev.add_frame(&[], &[bad_mask]).unwrap_err();
        assert!(matches!(
            err,
            EvalError::FutureLength {
                id: 5,
                valid: 5,
                ..
            }
        ));
        assert!(err.to_string().contains("id 5"), "{err}");
        // NaN placeholders at unknown steps are fine; at known steps they are not.
        let mut holes = g
            .clone()
            .with_valid(vec![true, true, false, false, false, false]);
        holes.future[4] = [f64::NAN, f64::NAN];
        ev.add_frame(&[], std::slice::from_ref(&holes)).unwrap();
        holes.future_valid[4] = true;
        assert!(ev.add_frame(&[], &[holes]).is_err());
        // Nothing was added by the failed calls.
        assert_eq!(ev.counts().frames, 1);
    }

    fn sample_report() -> Report {
        let m = Metrics {
            ap30: Some(80.04),
            ap50: Some(71.56),
            ap70: Some(40.0),
            ade: Some(1.351),
            fde: Some(2.364),
            mr: Some(31.66),
            epa: Some(48.24),
        };
        let mut r = Report::new();
        r.insert(
            CollaborationMode::V2v,
            MethodInfo::new("v2xpnp", "V2XPnP", true, true),
            m,
        );
        r.insert(
            CollaborationMode::Vc,
            MethodInfo::new("no_fusion", "No Fusion", false, true),
            Metrics::default(),
        );
        r.insert(
            CollaborationMode::Vc,
            MethodInfo::new("v2xpnp", "V2XPnP", true, true),
            m,
        );
        r
    }

    #[test]
    fn json_maps_mode_to_method_to_seven_metrics() {
        let r = sample_report();
        let json = r.to_json_pretty().unwrap();
        let back = parse_json_report(&json).unwrap();
        assert_eq!(back.keys().collect::<Vec<_>>(), vec!["v2v", "vc"]);
        assert_eq!(
            back["vc"].keys().collect::<Vec<_>>(),
            vec!["no_fusion", "v2xpnp"]
        );
        assert_eq!(
            back["vc"]["v2xpnp"],
            *r.get(CollaborationMode::Vc, "v2xpnp").unwrap()
        );
        let raw: serde_json::Value = serde_json::from_str(&json).unwrap();
        let keys: Vec<&String> = raw["vc"]["v2xpnp"].as_object().unwrap().keys().collect();
        let mut want = vec!["ap30", "ap50", "ap70", "ade", "fde", "mr", "epa"];
        want.sort_unstable();
        let mut keys: Vec<&str> = keys.iter().map(|k| k.as_str()).collect();
        keys.sort_unstable();
        assert_eq!(keys, want);
        assert!(raw["vc"]["no_fusion"]["epa"].is_null());
        // Modes are written in the paper's order, whatever the insertion order.
        assert!(json.find("\"vc\"").unwrap() < json.find("\"v2v\"").unwrap());
    }

    #[test]
    fn table_has_the_paper_columns_and_formats() {
        let table = sample_report().to_table();
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines[0], "VC (vehicle-centric)");
        assert_eq!(
            lines[2]
                .split('|')
                .map(str::trim)
                .filter(|s| !s.is_empty())
                .collect::<Vec<_>>(),
            vec![
                "Method",
                "E2E",
                "Map",
                "AP@0.5 (%)",
                "ADE (m)",
                "FDE (m)",
                "MR (%)",
                "EPA (%)"
            ]
        );
        let v2xpnp = lines.iter().find(|l| l.contains("V2XPnP")).unwrap();
        let cells: Vec<&str> = v2xpnp.split('|').map(str::trim).collect();
        assert_eq!(
            &cells[1..9],
            &["V2XPnP", "✓", "✓", "71.6", "1.35", "2.36", "31.7", "48.2"]
        );
        let none = lines.iter().find(|l| l.contains("No Fusion")).unwrap();
        let cells: Vec<&str> = none.split('|').map(str::trim).collect();
        assert_eq!(&cells[2..9], &["", "✓", "-", "-", "-", "-", "-"]);
        assert!(table.contains("V2V (vehicle-to-vehicle)"));
        // The Markdown rule: dashes, with colons only at the cell ends.
        let rule: Vec<&str> = lines[3].split('|').filter(|s| !s.is_empty()).collect();
        assert_eq!(rule.len(), 8, "{}", lines[3]);
        assert!(rule[0].chars().all(|c| c == '-'));
        assert!(rule[1].starts_with(':') && rule[1].ends_with(':'));
        assert!(rule[3].ends_with(':') && !rule[3].starts_with(':'));
        assert!(rule
            .iter()
            .all(|c| c.trim_matches(':').chars().all(|c| c == '-')));
        // Every line of one table has the same width (aligned columns).
        let widths: Vec<usize> = lines[2..6].iter().map(|l| l.chars().count()).collect();
        assert!(widths.windows(2).all(|w| w[0] == w[1]), "{table}");
    }

    #[test]
    fn report_insert_replaces_and_modes_parse() {
        let mut r = sample_report();
        let m = Metrics {
            ap50: Some(1.0),
            ..Metrics::default()
        };
        r.insert(
            CollaborationMode::Vc,
            MethodInfo::new("v2xpnp", "V2XPnP", true, true),
            m,
        );
        assert_eq!(r.rows(CollaborationMode::Vc).len(), 2);
        assert_eq!(r.get(CollaborationMode::Vc, "v2xpnp"), Some(&m));
        assert_eq!(
            r.modes().collect::<Vec<_>>(),
            vec![CollaborationMode::Vc, CollaborationMode::V2v]
        );
        assert_eq!(
            "V2V".parse::<CollaborationMode>().unwrap(),
            CollaborationMode::V2v
        );
        assert_eq!(
            "i2i".parse::<CollaborationMode>().unwrap(),
            CollaborationMode::I2i
        );
        assert!("v2x".parse::<CollaborationMode>().is_err());
        assert!(r.rows(CollaborationMode::Ic).is_empty());
    }

    #[test]
    fn config_loads_with_defaults_and_rejects_unknown_keys() {
        let cfg: EvalConfig = serde_json::from_str(
            r#"{"epa": {"score_threshold": 0.2}, "classes": {"only": [1, 2]}}"#,
        )
        .unwrap();
        assert_eq!(cfg.epa.score_threshold, 0.2);
        assert_eq!(cfg.epa.match_distance_m, 2.0);
        assert_eq!(cfg.horizon_steps, 6);
        assert_eq!(cfg.classes, ClassFilter::Only(vec![1, 2]));
        let err =
            serde_json::from_str::<EvalConfig>(r#"{"epa": {"score_treshold": 0.2}}"#).unwrap_err();
        assert!(err.to_string().contains("score_treshold"), "{err}");
    }
}
