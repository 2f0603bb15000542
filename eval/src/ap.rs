//! Average precision of BEV rotated boxes at an IoU threshold, the V2X-Real /
//! OpenCOOD protocol with detections sorted globally by score.
//!
//! 1. Per frame, detections are taken in descending score order; each one takes
//!    the still unmatched ground-truth box with which it has the highest IoU, if
//!    that IoU is `>= threshold` (a true positive), else it is a false positive.
//!    Ground truth with no detection is a miss. This is OpenCOOD's
//!    `caluclate_tp_fp` (written anew here).
//! 2. The `(score, tp)` pairs of all frames are sorted by score, descending, across
//!    frames (OpenCOOD issue #104: the original per-frame concatenation skews the
//!    curve); ties keep the order in which frames, then detections, were added.
//! 3. Cumulative TP and FP give precision `tp / (tp + fp)` and recall
//!    `tp / num_gt` after each detection.
//! 4. All-point interpolated AP (VOC 2010 and later): pad recall with 0 before and
//!    1 after, precision with 0 and 0, replace each precision by the largest one at
//!    equal or higher recall, and sum `(r_i - r_{i-1}) * p_i` over every index where
//!    recall changes (OpenCOOD's `voc_ap`).
//!
//! AP values here are fractions in `[0, 1]`; the report converts to percent.

use nalgebra::DMatrix;

use crate::iou::{iou_matrix, Box2};

/// The IoU thresholds the report gives (AP@0.3, AP@0.5, AP@0.7).
pub const AP_IOU_THRESHOLDS: [f64; 3] = [0.3, 0.5, 0.7];

/// Detection indices in descending score order; ties keep the given order.
pub fn score_order(scores: &[f64]) -> Vec<usize> {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    order
}

/// Greedy matching of one frame, taking the detections (rows of `ious`) in the
/// given `order`; rows not in `order` stay unmatched. Each detection takes the
/// unmatched ground truth (column) of highest IoU if it is `>= iou_threshold`
/// (the first such column on a tie). Returns, for each row, its column.
pub fn greedy_match_in_order(
    ious: &DMatrix<f64>,
    order: &[usize],
    iou_threshold: f64,
) -> Vec<Option<usize>> {
    let (n, m) = ious.shape();
    let mut gt_taken = vec![false; m];
    let mut det_to_gt = vec![None; n];
    for &d in order {
        let mut best: Option<(usize, f64)> = None;
        for (g, taken) in gt_taken.iter().enumerate() {
            if *taken {
                continue;
            }
            let v = ious[(d, g)];
            if best.is_none_or(|(_, bv)| v > bv) {
                best = Some((g, v));
            }
        }
        if let Some((g, v)) = best {
            if v >= iou_threshold {
                gt_taken[g] = true;
                det_to_gt[d] = Some(g);
            }
        }
    }
    det_to_gt
}

/// Greedy matching of one frame with every detection, in descending score order.
pub fn greedy_match(ious: &DMatrix<f64>, scores: &[f64], iou_threshold: f64) -> Vec<Option<usize>> {
    greedy_match_in_order(ious, &score_order(scores), iou_threshold)
}

/// A precision/recall curve: one point after each detection, in global score order.
#[derive(Debug, Clone, PartialEq)]
pub struct PrCurve {
    /// Recall after each detection.
    pub recall: Vec<f64>,
    /// Precision after each detection.
    pub precision: Vec<f64>,
}

/// All-point interpolated AP of a precision/recall curve (VOC 2010 and later).
///
/// ```
/// use v2xpnp_eval::ap::voc_average_precision;
/// // TP, FP, TP, FP against 3 ground-truth objects (worked out in the tests): 5/9.
/// let recall = [1.0 / 3.0, 1.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0];
/// let precision = [1.0, 0.5, 2.0 / 3.0, 0.5];
/// assert!((voc_average_precision(&recall, &precision) - 5.0 / 9.0).abs() < 1e-12);
/// ```
pub fn voc_average_precision(recall: &[f64], precision: &[f64]) -> f64 {
    let n = recall.len().min(precision.len());
    let mut mrec = Vec::with_capacity(n + 2);
    let mut mpre = Vec::with_capacity(n + 2);
    mrec.push(0.0);
    mpre.push(0.0);
    mrec.extend_from_slice(&recall[..n]);
    mpre.extend_from_slice(&precision[..n]);
    mrec.push(1.0);
    mpre.push(0.0);
    // Precision envelope: monotone non-increasing in the index (recall order).
    for i in (0..mpre.len() - 1).rev() {
        mpre[i] = mpre[i].max(mpre[i + 1]);
    }
    (1..mrec.len())
        .filter(|&i| mrec[i] != mrec[i - 1])
        .map(|i| (mrec[i] - mrec[i - 1]) * mpre[i])
        .sum()
}

/// One score bin of [`ApAccumulator::reliability`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ReliabilityBin {
    /// Lower score bound (inclusive).
    pub lo: f64,
    /// Upper score bound (exclusive, but for the last bin).
    pub hi: f64,
    /// Detections in the bin.
    pub detections: usize,
    /// True positives among them.
    pub true_positives: usize,
    /// Sum of their scores (mean = sum / detections).
    pub score_sum: f64,
}

impl ReliabilityBin {
    /// Share of true positives, `None` for an empty bin.
    pub fn precision(&self) -> Option<f64> {
        (self.detections > 0).then(|| self.true_positives as f64 / self.detections as f64)
    }

    /// Mean score, `None` for an empty bin.
    pub fn mean_score(&self) -> Option<f64> {
        (self.detections > 0).then(|| self.score_sum / self.detections as f64)
    }
}

/// A Platt scaling fit ([`ApAccumulator::platt_fit`]): calibrated score `sigmoid(scale
/// * logit(score) + shift)`. The shape of `post.score_calibration` in a model config.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PlattScaling {
    /// Factor on the score's logit.
    pub scale: f64,
    /// Added to the scaled logit.
    pub shift: f64,
}

fn logit(p: f64) -> f64 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// Expected calibration error of reliability bins: the detection-weighted mean of
/// `|precision - mean score|` (0 for a calibrated detector; `None` without
/// detections).
pub fn expected_calibration_error(bins: &[ReliabilityBin]) -> Option<f64> {
    let n: usize = bins.iter().map(|b| b.detections).sum();
    (n > 0).then(|| {
        bins.iter()
            .filter_map(|b| Some((b.precision()? - b.mean_score()?).abs() * b.detections as f64))
            .sum::<f64>()
            / n as f64
    })
}

/// Accumulates the true and false positives of many frames at one IoU threshold.
#[derive(Debug, Clone, PartialEq)]
pub struct ApAccumulator {
    iou_threshold: f64,
    /// `(score, is_true_positive)` in the order added.
    scored: Vec<(f64, bool)>,
    num_gt: usize,
}

impl ApAccumulator {
    /// An empty accumulator for AP at `iou_threshold`.
    pub fn new(iou_threshold: f64) -> Self {
        Self {
            iou_threshold,
            scored: Vec::new(),
            num_gt: 0,
        }
    }

    /// The IoU threshold.
    pub fn iou_threshold(&self) -> f64 {
        self.iou_threshold
    }

    /// Add one frame from its boxes.
    pub fn add_frame(&mut self, det_boxes: &[Box2], det_scores: &[f64], gt_boxes: &[Box2]) {
        let ious = iou_matrix(det_boxes, gt_boxes);
        self.add_frame_ious(&ious, det_scores);
    }

    /// Add one frame from its `detections x ground truth` IoU matrix (the row count
    /// must equal `det_scores.len()`).
    pub fn add_frame_ious(&mut self, ious: &DMatrix<f64>, det_scores: &[f64]) {
        debug_assert_eq!(ious.nrows(), det_scores.len());
        let order = score_order(det_scores);
        let det_to_gt = greedy_match_in_order(ious, &order, self.iou_threshold);
        for &d in &order {
            self.scored.push((det_scores[d], det_to_gt[d].is_some()));
        }
        self.num_gt += ious.ncols();
    }

    /// Append another accumulator's frames after this one's.
    pub fn merge(&mut self, other: &ApAccumulator) {
        self.scored.extend_from_slice(&other.scored);
        self.num_gt += other.num_gt;
    }

    /// Ground-truth objects seen.
    pub fn num_gt(&self) -> usize {
        self.num_gt
    }

    /// Detections seen.
    pub fn num_detections(&self) -> usize {
        self.scored.len()
    }

    /// True positives among them.
    pub fn num_true_positives(&self) -> usize {
        self.scored.iter().filter(|(_, tp)| *tp).count()
    }

    /// Platt scaling of the scores: `(scale, shift)` with `p = sigmoid(scale *
    /// logit(score) + shift)` the maximum-likelihood logistic fit of "true positive"
    /// on the score's logit (Newton's method). `None` with fewer than two detections
    /// or without both true and false positives (no fit exists).
    pub fn platt_fit(&self) -> Option<PlattScaling> {
        let tp = self.num_true_positives();
        if self.scored.len() < 2 || tp == 0 || tp == self.scored.len() {
            return None;
        }
        let data: Vec<(f64, f64)> = self
            .scored
            .iter()
            .map(|&(s, t)| (logit(s), if t { 1.0 } else { 0.0 }))
            .collect();
        let (mut a, mut b) = (1.0f64, 0.0f64);
        for _ in 0..100 {
            // Gradient and Hessian of the negative log-likelihood (a tiny ridge keeps
            // the Hessian invertible when the scores are nearly constant).
            let (mut ga, mut gb, mut haa, mut hab, mut hbb) = (0.0, 0.0, 1e-9, 0.0, 1e-9);
            for &(x, y) in &data {
                let p = sigmoid(a * x + b);
                let w = (p * (1.0 - p)).max(1e-12);
                ga += (p - y) * x;
                gb += p - y;
                haa += w * x * x;
                hab += w * x;
                hbb += w;
            }
            let det = haa * hbb - hab * hab;
            if det.abs() < 1e-300 {
                break;
            }
            let da = (hbb * ga - hab * gb) / det;
            let db = (haa * gb - hab * ga) / det;
            a -= da;
            b -= db;
            if !(a.is_finite() && b.is_finite()) {
                return None;
            }
            if da.abs() < 1e-10 && db.abs() < 1e-10 {
                break;
            }
        }
        Some(PlattScaling { scale: a, shift: b })
    }

    /// The precision/recall curve over all frames, detections in global score order.
    /// Recall is 0 everywhere when there is no ground truth.
    pub fn pr_curve(&self) -> PrCurve {
        let mut sorted = self.scored.clone();
        // Stable: equal scores keep the order added.
        sorted.sort_by(|a, b| b.0.total_cmp(&a.0));
        let (mut tp, mut fp) = (0usize, 0usize);
        let mut recall = Vec::with_capacity(sorted.len());
        let mut precision = Vec::with_capacity(sorted.len());
        for (_, is_tp) in sorted {
            if is_tp {
                tp += 1;
            } else {
                fp += 1;
            }
            recall.push(if self.num_gt == 0 {
                0.0
            } else {
                tp as f64 / self.num_gt as f64
            });
            precision.push(tp as f64 / (tp + fp) as f64);
        }
        PrCurve { recall, precision }
    }

    /// Reliability of the scores: the detections binned by score into `bins` equal
    /// bins over `[0, 1]` (a score of 1 in the last), each with its count and true
    /// positives at this accumulator's IoU. A calibrated detector's share of true
    /// positives in a bin equals the bin's mean score.
    pub fn reliability(&self, bins: usize) -> Vec<ReliabilityBin> {
        let bins = bins.max(1);
        let mut out: Vec<ReliabilityBin> = (0..bins)
            .map(|i| ReliabilityBin {
                lo: i as f64 / bins as f64,
                hi: (i + 1) as f64 / bins as f64,
                detections: 0,
                true_positives: 0,
                score_sum: 0.0,
            })
            .collect();
        for &(score, tp) in &self.scored {
            if !score.is_finite() {
                continue;
            }
            let i = ((score.clamp(0.0, 1.0) * bins as f64) as usize).min(bins - 1);
            out[i].detections += 1;
            out[i].true_positives += usize::from(tp);
            out[i].score_sum += score;
        }
        out
    }

    /// All-point interpolated AP in `[0, 1]`; `None` without ground truth (AP is
    /// undefined there). No detections at all give 0.
    pub fn average_precision(&self) -> Option<f64> {
        if self.num_gt == 0 {
            return None;
        }
        let curve = self.pr_curve();
        Some(voc_average_precision(&curve.recall, &curve.precision))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reliability_bins_count_scores_and_true_positives() {
        let mut acc = ApAccumulator::new(0.5);
        let gt = [unit(0.0, 0.0), unit(10.0, 0.0)];
        // A hit at 0.95, its duplicate at 0.9 (a false positive), a hit at 0.35 and a
        // miss at 0.32.
        acc.add_frame(
            &[
                unit(0.0, 0.0),
                unit(0.1, 0.0),
                unit(10.0, 0.0),
                unit(50.0, 0.0),
            ],
            &[0.95, 0.9, 0.35, 0.32],
            &gt,
        );
        let bins = acc.reliability(10);
        assert_eq!(bins.len(), 10);
        assert_eq!((bins[9].detections, bins[9].true_positives), (2, 1));
        assert_eq!((bins[3].detections, bins[3].true_positives), (2, 1));
        assert_eq!(bins[9].precision(), Some(0.5));
        assert!((bins[9].mean_score().unwrap() - 0.925).abs() < 1e-12);
        assert_eq!(bins[0].precision(), None);
        // |0.5 - 0.925| and |0.5 - 0.335|, two detections each.
        let ece = expected_calibration_error(&bins).unwrap();
        assert!((ece - (0.425 + 0.165) / 2.0).abs() < 1e-12, "{ece}");
        assert_eq!(
            expected_calibration_error(&ApAccumulator::new(0.5).reliability(4)),
            None
        );
    }

    fn unit(x: f64, y: f64) -> Box2 {
        Box2::new([x, y], 2.0, 2.0, 0.0)
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn voc_ap_of_tp_fp_tp_fp_is_five_ninths() {
        // 3 GT; detections in score order TP, FP, TP, FP.
        // cum TP 1 1 2 2, cum FP 0 1 1 2
        // recall    1/3 1/3 2/3 2/3
        // precision 1   1/2 2/3 1/2
        // padded: mrec [0, 1/3, 1/3, 2/3, 2/3, 1], mpre [0, 1, 1/2, 2/3, 1/2, 0]
        // envelope mpre [1, 1, 2/3, 2/3, 1/2, 0]
        // recall changes at i = 1, 3, 5: 1/3 * 1 + 1/3 * 2/3 + 1/3 * 0 = 5/9.
        let ap = voc_average_precision(
            &[1. / 3., 1. / 3., 2. / 3., 2. / 3.],
            &[1., 0.5, 2. / 3., 0.5],
        );
        assert!(close(ap, 5.0 / 9.0), "{ap}");
    }

    #[test]
    fn voc_ap_fills_precision_dips_from_the_right() {
        // 2 GT; FP, TP, TP: recall 0, 1/2, 1; precision 0, 1/2, 2/3.
        // mrec [0, 0, 1/2, 1, 1], mpre [0, 0, 1/2, 2/3, 0] -> envelope [2/3, 2/3, 2/3, 2/3, 0]
        // changes at i = 2 (1/2 * 2/3) and i = 3 (1/2 * 2/3): AP = 2/3.
        let ap = voc_average_precision(&[0.0, 0.5, 1.0], &[0.0, 0.5, 2.0 / 3.0]);
        assert!(close(ap, 2.0 / 3.0), "{ap}");
        assert_eq!(voc_average_precision(&[], &[]), 0.0);
    }

    #[test]
    fn detections_are_sorted_globally_across_frames() {
        // Frame A: GT g1, g2; detections 0.9 on g1 (TP), 0.6 far away (FP).
        // Frame B: GT g3; detections 0.8 far away (FP), 0.7 on g3 (TP).
        // Global order 0.9 TP, 0.8 FP, 0.7 TP, 0.6 FP -> AP 5/9 (case above).
        // Concatenating per frame (TP, FP, FP, TP) would give
        // 1/3 * 1 + 1/3 * 1/2 = 1/2 instead.
        let mut acc = ApAccumulator::new(0.5);
        acc.add_frame(
            &[unit(0.0, 0.0), unit(50.0, 0.0)],
            &[0.9, 0.6],
            &[unit(0.0, 0.0), unit(10.0, 0.0)],
        );
        acc.add_frame(
            &[unit(-50.0, 0.0), unit(5.0, 5.0)],
            &[0.8, 0.7],
            &[unit(5.0, 5.0)],
        );
        assert_eq!(acc.num_gt(), 3);
        assert_eq!(acc.num_detections(), 4);
        assert_eq!(acc.num_true_positives(), 2);
        let curve = acc.pr_curve();
        assert_eq!(curve.precision, vec![1.0, 0.5, 2.0 / 3.0, 0.5]);
        let ap = acc.average_precision().unwrap_or(f64::NAN);
        assert!(close(ap, 5.0 / 9.0), "{ap}");
    }

    #[test]
    fn perfect_detections_give_ap_one_and_false_positives_zero() {
        let gts = [unit(0.0, 0.0), unit(10.0, 0.0), unit(20.0, 0.0)];
        let mut perfect = ApAccumulator::new(0.7);
        perfect.add_frame(&gts, &[0.9, 0.5, 0.3], &gts);
        assert_eq!(perfect.average_precision(), Some(1.0));

        let mut wrong = ApAccumulator::new(0.3);
        wrong.add_frame(&[unit(100.0, 0.0), unit(200.0, 0.0)], &[0.9, 0.8], &gts);
        assert_eq!(wrong.average_precision(), Some(0.0));

        let mut nothing = ApAccumulator::new(0.5);
        nothing.add_frame(&[], &[], &gts);
        assert_eq!(nothing.average_precision(), Some(0.0));

        let mut no_gt = ApAccumulator::new(0.5);
        no_gt.add_frame(&[unit(0.0, 0.0)], &[0.9], &[]);
        assert_eq!(no_gt.average_precision(), None);
    }

    #[test]
    fn duplicate_detection_of_one_object_is_a_false_positive() {
        // 1 GT, two identical detections: TP (0.9) then FP (0.8).
        // recall 1, 1; precision 1, 1/2 -> envelope gives AP = 1 * 1 = 1,
        // but the FP is counted.
        let mut acc = ApAccumulator::new(0.5);
        acc.add_frame(
            &[unit(0.0, 0.0), unit(0.0, 0.0)],
            &[0.8, 0.9],
            &[unit(0.0, 0.0)],
        );
        assert_eq!(acc.num_true_positives(), 1);
        assert_eq!(acc.pr_curve().precision, vec![1.0, 0.5]);
        assert_eq!(acc.average_precision(), Some(1.0));
    }

    #[test]
    fn higher_score_claims_first_and_takes_its_best_iou() {
        // GT a at x = 0, b at x = 1.6. Detection d0 (0.9) at x = 1.0 has IoU with a
        // (overlap 1.0 x 2 = 2, 2 / 6 = 1/3) and with b (overlap 1.4 x 2 = 2.8,
        // 2.8 / 5.2 = 0.538): it takes b. d1 (0.5) at x = 1.6 then has only a left
        // (overlap 0.4 x 2 = 0.8, IoU 0.8 / 7.2 = 0.111) -> FP at 0.3.
        let gts = [unit(0.0, 0.0), unit(1.6, 0.0)];
        let dets = [unit(1.0, 0.0), unit(1.6, 0.0)];
        let ious = iou_matrix(&dets, &gts);
        assert!(close(ious[(0, 0)], 1.0 / 3.0));
        assert!(close(ious[(0, 1)], 2.8 / 5.2));
        let m = greedy_match(&ious, &[0.9, 0.5], 0.3);
        assert_eq!(m, vec![Some(1), None]);
        // Swap the scores: d1 takes b (IoU 1), d0 takes a (1/3 >= 0.3).
        let m = greedy_match(&ious, &[0.5, 0.9], 0.3);
        assert_eq!(m, vec![Some(0), Some(1)]);
    }

    #[test]
    fn thresholds_are_inclusive_and_independent() {
        // Overlap 1 x 2 = 2 of two 2 x 2 boxes: IoU 1/3, a TP at 0.3, FP at 0.5, 0.7.
        let gts = [unit(0.0, 0.0)];
        let dets = [unit(1.0, 0.0)];
        let tps: Vec<usize> = AP_IOU_THRESHOLDS
            .iter()
            .map(|&t| {
                let mut a = ApAccumulator::new(t);
                a.add_frame(&dets, &[0.9], &gts);
                a.num_true_positives()
            })
            .collect();
        assert_eq!(tps, vec![1, 0, 0]);
        // Exactly at the threshold is a TP (OpenCOOD rejects only IoU < threshold).
        let ious = DMatrix::from_element(1, 1, 0.5);
        assert_eq!(greedy_match(&ious, &[1.0], 0.5), vec![Some(0)]);
    }

    #[test]
    fn merging_equals_adding_in_sequence() {
        let mut one = ApAccumulator::new(0.5);
        let mut a = ApAccumulator::new(0.5);
        let mut b = ApAccumulator::new(0.5);
        let f1 = (
            [unit(0.0, 0.0), unit(9.0, 0.0)],
            [0.3, 0.8],
            [unit(0.0, 0.0)],
        );
        let f2 = ([unit(4.0, 0.0)], [0.5], [unit(4.0, 0.0), unit(30.0, 0.0)]);
        one.add_frame(&f1.0, &f1.1, &f1.2);
        one.add_frame(&f2.0, &f2.1, &f2.2);
        a.add_frame(&f1.0, &f1.1, &f1.2);
        b.add_frame(&f2.0, &f2.1, &f2.2);
        a.merge(&b);
        assert_eq!(a, one);
    }

    #[test]
    fn platt_fit_recovers_a_known_miscalibration() {
        // Scores s whose true-positive rate is sigmoid(2 logit(s) + 0.5), laid out
        // deterministically: at each of 9 scores, 1,000 detections with that share
        // of true positives.
        let mut acc = ApAccumulator::new(0.5);
        for k in 1..10 {
            let s = k as f64 / 10.0;
            let rate = sigmoid(2.0 * logit(s) + 0.5);
            let tps = (rate * 1000.0).round() as usize;
            for i in 0..1000 {
                acc.scored.push((s, i < tps));
            }
        }
        let fit = acc.platt_fit().unwrap();
        assert!((fit.scale - 2.0).abs() < 0.02, "{fit:?}");
        assert!((fit.shift - 0.5).abs() < 0.02, "{fit:?}");
        // No fit without both outcomes.
        let mut all_tp = ApAccumulator::new(0.5);
        all_tp.scored = vec![(0.3, true), (0.7, true)];
        assert_eq!(all_tp.platt_fit(), None);
        assert_eq!(ApAccumulator::new(0.5).platt_fit(), None);
    }
}
