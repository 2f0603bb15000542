//! Scores detections (in `map`) against a scenario bag's ground truth, the same way
//! for `v2xpnp eval`, the demo and the node tests.
//!
//! Ground truth of a step: the bag's objects at that stamp of the merged vehicle
//! class ([`crate::scene::VEHICLE_CLASSES`]), without the ego's own body, seen by at
//! least one agent of the collaboration mode, inside the paper's range around the
//! ego (x in [-70, 70] m, y in [-40, 40] m, by centre), with their 6 future centres.

use anyhow::{bail, Context, Result};
use v2xpnp_data::{GtObject, SampleConfig, ScenarioBag};
use v2xpnp_eval::range::{isometry_from_xy_yaw, EvalRange};
use v2xpnp_eval::{Box2, Detection as EvalDetection, EvalConfig, Evaluator, GroundTruthBox};
use v2xpnp_models::runtime::Detection;
use v2xpnp_vocab::Pose2;

use v2xpnp_vocab::CollaborationMode;

use crate::scene::{is_vehicle, participants};

/// The class every detection and ground-truth box is scored as.
const VEHICLE: u8 = 1;

/// One step of a method's output.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredStep {
    /// The step's stamp (the ego's cloud stamp), ns.
    pub stamp_ns: u64,
    /// The ego's model frame at that stamp.
    pub ego: Pose2,
    /// Detections in `map`.
    pub detections: Vec<Detection>,
}

/// Ground-truth boxes in `map` (see the module docs).
pub fn ground_truth_boxes(
    objects: &[GtObject],
    ego_name: &str,
    seen_by_any: &[&str],
) -> Vec<GroundTruthBox> {
    objects
        .iter()
        .filter(|o| is_vehicle(o.class) && o.agent_id != ego_name)
        .filter(|o| o.seen_by.iter().any(|s| seen_by_any.contains(&s.as_str())))
        .map(|o| {
            GroundTruthBox::new(
                u64::from(o.id),
                Box2::new(
                    [o.center_m[0], o.center_m[1]],
                    o.size_m[0],
                    o.size_m[1],
                    o.yaw_rad,
                ),
                VEHICLE,
                o.future_xy_m
                    .iter()
                    .zip(&o.future_valid)
                    .map(|(p, v)| if *v { *p } else { [0.0, 0.0] })
                    .collect(),
            )
            .with_valid(o.future_valid.clone())
        })
        .collect()
}

/// Detections as the evaluator takes them.
pub fn eval_detections(dets: &[Detection]) -> Vec<EvalDetection> {
    dets.iter()
        .map(|d| {
            EvalDetection::new(
                Box2::new(
                    [d.center_m[0], d.center_m[1]],
                    d.size_m[0],
                    d.size_m[1],
                    d.yaw_rad,
                ),
                f64::from(d.score),
                VEHICLE,
                d.trajectory_m.clone(),
            )
        })
        .collect()
}

/// Adds every step to a fresh evaluator with the default settings (EPA counts
/// detections scoring above 0.6, as VAD's code).
pub fn score_steps(
    bag: &ScenarioBag,
    steps: &[ScoredStep],
    mode: CollaborationMode,
) -> Result<Evaluator> {
    score_steps_with(bag, steps, mode, &EvalConfig::default())
}

/// Which ground-truth objects a step is scored against.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Visibility {
    /// Seen by at least one agent of the collaboration mode (the paper's rule).
    #[default]
    Mode,
    /// Seen by the ego itself (single-agent detection quality).
    Ego,
}

/// Adds every step to a fresh evaluator with `config`.
pub fn score_steps_with(
    bag: &ScenarioBag,
    steps: &[ScoredStep],
    mode: CollaborationMode,
    config: &EvalConfig,
) -> Result<Evaluator> {
    score_steps_visible(bag, steps, mode, config, Visibility::Mode)
}

/// Adds every step to a fresh evaluator with `config`, against the objects
/// `visibility` selects.
pub fn score_steps_visible(
    bag: &ScenarioBag,
    steps: &[ScoredStep],
    mode: CollaborationMode,
    config: &EvalConfig,
    visibility: Visibility,
) -> Result<Evaluator> {
    let (ego, participants) = participants(mode, bag)
        .with_context(|| format!("{}: no ego for mode {}", bag.path().display(), mode.name()))?;
    let names: Vec<&str> = match visibility {
        Visibility::Mode => participants
            .iter()
            .map(|&i| bag.agents[i].name.as_str())
            .collect(),
        Visibility::Ego => vec![bag.agents[ego].name.as_str()],
    };
    let cfg = SampleConfig::default();
    let mut eval = Evaluator::new(config.clone());
    let range = EvalRange::default();
    for s in steps {
        let objects = bag.objects_at(s.stamp_ns, &cfg);
        if objects.is_empty() {
            bail!(
                "{}: no ground truth at {} ns (a step must fall on a frame)",
                bag.path().display(),
                s.stamp_ns
            );
        }
        let gts = ground_truth_boxes(&objects, &bag.agents[ego].name, &names);
        let dets = eval_detections(&s.detections);
        let map_from_ego = isometry_from_xy_yaw(s.ego.x, s.ego.y, s.ego.yaw);
        eval.add_frame_in_range(&dets, &gts, &range, &map_from_ego)
            .with_context(|| format!("{} at {} ns", bag.path().display(), s.stamp_ns))?;
    }
    Ok(eval)
}
