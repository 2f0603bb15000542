//! Identity switches of a method's steps on a bag: the fusion node's tracker
//! ([`v2xpnp_eval::tracking::Tracker`]) over the steps' detections, scored against
//! the bag's ground-truth ids ([`v2xpnp_eval::tracking::IdSwitches`]: CLEAR-MOT,
//! BEV centre distance within 2 m).
//!
//! The ground truth of a step is the one [`crate::scoring`] scores detections
//! against (vehicles, not the ego, seen by the mode's agents or the ego, inside the
//! paper's range around the ego). The tracker sees every detection of the step, as
//! the node's does. Besides the tracker's ids, the same counter scores ids made new
//! at every step (the fusion node's ids before the tracker: a hash of the ego, the
//! stamp and the index), whose switch rate is 100% by construction.

use anyhow::{Context, Result};
use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_eval::range::{isometry_from_xy_yaw, EvalRange};
use v2xpnp_eval::tracking::{IdSwitches, Observation, TrackId, Tracker, TrackerConfig};
use v2xpnp_vocab::CollaborationMode;

use crate::scene::participants;
use crate::scoring::{ground_truth_boxes, ScoredStep, Visibility};

/// Ground truth and detections are matched within this BEV centre distance (m).
pub const MATCH_DISTANCE_M: f64 = 2.0;

/// Identity switches of one method on one bag.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackScore {
    /// With the tracker's ids.
    pub tracked: IdSwitches,
    /// With new ids at every step.
    pub per_step: IdSwitches,
}

impl Default for TrackScore {
    /// An empty score (matching within [`MATCH_DISTANCE_M`]).
    fn default() -> Self {
        Self {
            tracked: IdSwitches::new(MATCH_DISTANCE_M),
            per_step: IdSwitches::new(MATCH_DISTANCE_M),
        }
    }
}

impl TrackScore {
    /// Adds another bag's score.
    pub fn merge(&mut self, other: &TrackScore) {
        self.tracked.merge(&other.tracked);
        self.per_step.merge(&other.per_step);
    }
}

/// Runs the tracker over `steps` (in time order) and counts identity switches
/// against the ground truth `visibility` selects (see the module docs).
///
/// # Errors
///
/// When the mode has no ego in `bag`.
pub fn track_steps(
    bag: &ScenarioBag,
    steps: &[ScoredStep],
    mode: CollaborationMode,
    visibility: Visibility,
    cfg: TrackerConfig,
) -> Result<TrackScore> {
    let (ego, parts) = participants(mode, bag)
        .with_context(|| format!("{}: no ego for mode {}", bag.path().display(), mode.name()))?;
    let ego_name = bag.agents[ego].name.as_str();
    let names: Vec<&str> = match visibility {
        Visibility::Mode => parts.iter().map(|&i| bag.agents[i].name.as_str()).collect(),
        Visibility::Ego => vec![ego_name],
    };
    let sample_cfg = SampleConfig::default();
    let range = EvalRange::default();
    let mut tracker = Tracker::new(ego_name, cfg);
    let mut score = TrackScore::default();
    for s in steps {
        let obs: Vec<Observation<'_>> = s
            .detections
            .iter()
            .map(|d| Observation {
                center_m: [d.center_m[0], d.center_m[1]],
                trajectory_m: &d.trajectory_m,
            })
            .collect();
        let ids = tracker.step(s.stamp_ns as i64, &obs);
        let map_from_ego = isometry_from_xy_yaw(s.ego.x, s.ego.y, s.ego.yaw);
        let objects = bag.objects_at(s.stamp_ns, &sample_cfg);
        let truth: Vec<(u64, [f64; 2])> = range
            .filter_ground_truth(
                &map_from_ego,
                &ground_truth_boxes(&objects, ego_name, &names),
            )
            .iter()
            .map(|g| (g.id, g.bbox.center_xy))
            .collect();
        let tracked: Vec<([f64; 2], TrackId)> = obs
            .iter()
            .zip(&ids)
            .map(|(o, id)| (o.center_m, *id))
            .collect();
        let per_step: Vec<([f64; 2], TrackId)> = obs
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let mut key = s.stamp_ns.to_le_bytes().to_vec();
                key.extend_from_slice(&(i as u64).to_le_bytes());
                (o.center_m, TrackId::from_key(ego_name, &key))
            })
            .collect();
        score.tracked.add_frame(&truth, &tracked);
        score.per_step.add_frame(&truth, &per_step);
    }
    score.tracked.end_sequence();
    score.per_step.end_sequence();
    Ok(score)
}
