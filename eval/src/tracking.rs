//! Stable object ids across steps, and how often they switch.
//!
//! [`Tracker`] gives each step's detections the id of the object they continue. The
//! fusion node publishes these ids as `PredictedObject.object_id`, and `v2xpnp eval`
//! runs the same code offline.
//!
//! - **Prediction**: a track is where its last detection's predicted trajectory puts
//!   it at the new stamp. The trajectory starts at the detection's centre (time 0)
//!   and has one point every `period_secs`; between points it is interpolated
//!   linearly, and past the last point the last segment's velocity continues. A
//!   detection without a trajectory is predicted at constant velocity (the velocity
//!   between its last two matched centres), or at its last position when it has only
//!   been seen once.
//! - **Association**: a track's distance to a detection is the smaller of the
//!   detection centre's distances to the track's prediction and to its last centre
//!   (so an object standing still keeps its id when the model predicts it moving:
//!   the untrained network's first predicted points are 5-25 m off); pairs farther
//!   apart than `gate_m` are not allowed. The assignment forms the most gated pairs,
//!   then the smallest total distance ([`crate::assignment::match_within`], the
//!   Hungarian algorithm).
//! - **Life**: a matched track takes the detection (centre, trajectory, stamp). A
//!   detection left unmatched opens a new track with a new id. A track left unmatched
//!   coasts on its last prediction for up to `max_missed` steps, then is dropped.
//! - **Ids**: [`TrackId`], 16 bytes derived from `(ego id, n)`, where `n` counts the
//!   tracks this tracker opened since its start or last reset: two FNV-1a 64 hashes
//!   with the RFC 4122 version 8 (custom) and variant bits set. So a replay of the
//!   same detections gives the same ids.
//! - **Time going back** (a looping bag, a replay restart) resets the tracker: every
//!   track is forgotten and `n` starts again at 0, so each pass over a bag publishes
//!   the same ids. A step at the same stamp as the last one is associated with zero
//!   elapsed time.
//!
//! [`IdSwitches`] counts identity switches against ground truth the CLEAR-MOT way
//! (Bernardin and Stiefelhagen 2008), matching by BEV centre distance: each frame a
//! ground-truth object keeps the track it was matched to last when that track is
//! still detected within the gate and not taken; the others are matched by the
//! Hungarian algorithm on centre distance within the gate. A switch is a ground-truth
//! object matched to another track id than at its previous match (gaps allowed).

use std::collections::{BTreeMap, BTreeSet, HashMap};

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use v2xpnp_vocab::{fnv1a, FNV_OFFSET};

use crate::assignment::match_within;

/// A 128-bit object id (UUID-like, version 8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct TrackId(pub [u8; 16]);

impl TrackId {
    /// The id of the `n`-th track the tracker of `ego` opened.
    pub fn new(ego: &str, n: u64) -> Self {
        Self::from_key(ego, &n.to_le_bytes())
    }

    /// 16 bytes of two FNV-1a 64 hashes of `ego` then `key`, with the version 8 and
    /// RFC 4122 variant bits set.
    pub fn from_key(ego: &str, key: &[u8]) -> Self {
        let mut bytes = Vec::with_capacity(ego.len() + 1 + key.len());
        bytes.extend_from_slice(ego.as_bytes());
        bytes.push(0);
        bytes.extend_from_slice(key);
        let a = fnv1a(FNV_OFFSET, &bytes);
        let b = fnv1a(a ^ 0x9e37_79b9_7f4a_7c15, &bytes);
        let mut uuid = [0u8; 16];
        uuid[..8].copy_from_slice(&a.to_be_bytes());
        uuid[8..].copy_from_slice(&b.to_be_bytes());
        uuid[6] = (uuid[6] & 0x0f) | 0x80; // version 8 (custom)
        uuid[8] = (uuid[8] & 0x3f) | 0x80; // RFC 4122 variant
        Self(uuid)
    }
}

impl std::fmt::Display for TrackId {
    /// `xxxxxxxx-xxxx-xxxx-xxxx-xxxxxxxxxxxx`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (i, b) in self.0.iter().enumerate() {
            if matches!(i, 4 | 6 | 8 | 10) {
                f.write_str("-")?;
            }
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

/// The tracker's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// Largest distance between a track's prediction and a detection's centre that
    /// continues the track, metres.
    pub gate_m: f64,
    /// Steps a track without a detection is kept (coasting on its prediction).
    pub max_missed: u32,
    /// Time between two trajectory points, seconds (`head.future_period_secs`).
    pub period_secs: f64,
}

impl Default for TrackerConfig {
    /// A 2.5 m gate, two missed steps, trajectory points 0.5 s apart.
    fn default() -> Self {
        Self {
            gate_m: 2.5,
            max_missed: 2,
            period_secs: 0.5,
        }
    }
}

/// One detection as the tracker sees it (in a fixed frame, `map`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation<'a> {
    /// BEV centre, metres.
    pub center_m: [f64; 2],
    /// Predicted future centres, `period_secs` apart, the first one period ahead.
    pub trajectory_m: &'a [[f64; 2]],
}

#[derive(Debug, Clone)]
struct Track {
    id: TrackId,
    stamp_ns: i64,
    center_m: [f64; 2],
    trajectory_m: Vec<[f64; 2]>,
    /// From the last two matched centres (the fallback without a trajectory).
    velocity: Option<[f64; 2]>,
    missed: u32,
}

impl Track {
    /// Where this track is at `stamp_ns` (see the module docs).
    fn predict(&self, stamp_ns: i64, period_secs: f64) -> [f64; 2] {
        let dt = (stamp_ns - self.stamp_ns) as f64 * 1e-9;
        if dt <= 0.0 {
            return self.center_m;
        }
        if !self.trajectory_m.is_empty() && period_secs > 0.0 {
            let u = dt / period_secs;
            let points = self.trajectory_m.len();
            let at = |k: usize| {
                if k == 0 {
                    self.center_m
                } else {
                    self.trajectory_m[k - 1]
                }
            };
            // Segment [k, k + 1] of the path (centre, trajectory...); the last one
            // extended past its end.
            let k = (u.floor() as usize).min(points - 1);
            let (a, b) = (at(k), at(k + 1));
            let s = u - k as f64;
            return [a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s];
        }
        match self.velocity {
            Some(v) => [self.center_m[0] + v[0] * dt, self.center_m[1] + v[1] * dt],
            None => self.center_m,
        }
    }
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

/// Stable ids for one ego's detections (see the module docs).
#[derive(Debug, Clone)]
pub struct Tracker {
    ego: String,
    cfg: TrackerConfig,
    tracks: Vec<Track>,
    opened: u64,
    last_stamp_ns: Option<i64>,
    resets: u64,
}

impl Tracker {
    /// A tracker of the ego `ego` (its agent id seeds the ids).
    pub fn new(ego: &str, cfg: TrackerConfig) -> Self {
        Self {
            ego: ego.to_string(),
            cfg,
            tracks: Vec::new(),
            opened: 0,
            last_stamp_ns: None,
            resets: 0,
        }
    }

    /// The settings.
    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    /// Changes the settings from the next step on; the tracks are kept.
    pub fn set_config(&mut self, cfg: TrackerConfig) {
        self.cfg = cfg;
    }

    /// Forgets every track; ids start again at the first one.
    pub fn reset(&mut self) {
        self.tracks.clear();
        self.opened = 0;
        self.last_stamp_ns = None;
    }

    /// Resets caused by time going back.
    pub fn time_jump_resets(&self) -> u64 {
        self.resets
    }

    /// Tracks alive (matched this step or coasting).
    pub fn live_tracks(&self) -> usize {
        self.tracks.len()
    }

    /// Tracks opened since the start or the last reset.
    pub fn opened(&self) -> u64 {
        self.opened
    }

    /// Associates the detections of the step at `stamp_ns` and returns their ids, in
    /// their order.
    pub fn step(&mut self, stamp_ns: i64, detections: &[Observation<'_>]) -> Vec<TrackId> {
        if self.last_stamp_ns.is_some_and(|last| stamp_ns < last) {
            self.reset();
            self.resets += 1;
        }
        self.last_stamp_ns = Some(stamp_ns);
        let period = self.cfg.period_secs;
        let predicted: Vec<[f64; 2]> = self
            .tracks
            .iter()
            .map(|t| t.predict(stamp_ns, period))
            .collect();
        let cost = DMatrix::from_fn(self.tracks.len(), detections.len(), |i, j| {
            let c = detections[j].center_m;
            distance(predicted[i], c).min(distance(self.tracks[i].center_m, c))
        });
        let track_of_det = {
            let mut v = vec![None; detections.len()];
            for (i, j) in match_within(&cost, self.cfg.gate_m).into_iter().enumerate() {
                if let Some(j) = j {
                    v[j] = Some(i);
                }
            }
            v
        };
        let mut matched = vec![false; self.tracks.len()];
        let mut ids = Vec::with_capacity(detections.len());
        let mut opened = Vec::new();
        for (d, t) in detections.iter().zip(&track_of_det) {
            match *t {
                Some(i) => {
                    let tr = &mut self.tracks[i];
                    let dt = (stamp_ns - tr.stamp_ns) as f64 * 1e-9;
                    tr.velocity = (dt > 0.0).then(|| {
                        [
                            (d.center_m[0] - tr.center_m[0]) / dt,
                            (d.center_m[1] - tr.center_m[1]) / dt,
                        ]
                    });
                    tr.stamp_ns = stamp_ns;
                    tr.center_m = d.center_m;
                    tr.trajectory_m = d.trajectory_m.to_vec();
                    tr.missed = 0;
                    matched[i] = true;
                    ids.push(tr.id);
                }
                None => {
                    let id = TrackId::new(&self.ego, self.opened);
                    self.opened += 1;
                    opened.push(Track {
                        id,
                        stamp_ns,
                        center_m: d.center_m,
                        trajectory_m: d.trajectory_m.to_vec(),
                        velocity: None,
                        missed: 0,
                    });
                    ids.push(id);
                }
            }
        }
        let max_missed = self.cfg.max_missed;
        let mut k = 0;
        self.tracks.retain_mut(|t| {
            let keep = if matched[k] {
                true
            } else {
                t.missed += 1;
                t.missed <= max_missed
            };
            k += 1;
            keep
        });
        self.tracks.extend(opened);
        ids
    }
}

/// Identity switches against ground truth, CLEAR-MOT style (see the module docs).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct IdSwitches {
    /// Ground-truth objects farther than this from a detection are not matched to it,
    /// metres.
    pub gate_m: f64,
    /// Identity switches.
    pub switches: u64,
    /// Ground-truth boxes matched to a detection, over all frames.
    pub matches: u64,
    /// Ground-truth boxes, over all frames.
    pub boxes: u64,
    /// Distinct ground-truth ids seen.
    pub tracks: u64,
    /// Distinct ground-truth ids matched at least once.
    pub matched_tracks: u64,
    #[serde(skip)]
    seen: BTreeSet<u64>,
    #[serde(skip)]
    last: HashMap<u64, TrackId>,
}

impl IdSwitches {
    /// Matching within `gate_m` (2 m: EPA's distance).
    pub fn new(gate_m: f64) -> Self {
        Self {
            gate_m,
            ..Self::default()
        }
    }

    /// Adds one frame: the ground truth `(id, centre)` and the detections
    /// `(centre, track id)`, in one frame (`map`). Ground-truth ids are those of one
    /// sequence: call [`IdSwitches::end_sequence`] between bags.
    pub fn add_frame(&mut self, truth: &[(u64, [f64; 2])], detections: &[([f64; 2], TrackId)]) {
        self.boxes += truth.len() as u64;
        for (g, _) in truth {
            if self.seen.insert(*g) {
                self.tracks += 1;
            }
        }
        let mut det_of_gt: Vec<Option<usize>> = vec![None; truth.len()];
        let mut taken = vec![false; detections.len()];
        // Keep last correspondences still valid.
        let by_id: BTreeMap<TrackId, usize> = detections
            .iter()
            .enumerate()
            .map(|(j, (_, id))| (*id, j))
            .collect();
        for (i, (g, c)) in truth.iter().enumerate() {
            if let Some(&j) = self.last.get(g).and_then(|id| by_id.get(id)) {
                if !taken[j] && distance(*c, detections[j].0) <= self.gate_m {
                    det_of_gt[i] = Some(j);
                    taken[j] = true;
                }
            }
        }
        // The rest by the Hungarian algorithm.
        let rows: Vec<usize> = (0..truth.len())
            .filter(|&i| det_of_gt[i].is_none())
            .collect();
        let cols: Vec<usize> = (0..detections.len()).filter(|&j| !taken[j]).collect();
        let cost = DMatrix::from_fn(rows.len(), cols.len(), |r, c| {
            distance(truth[rows[r]].1, detections[cols[c]].0)
        });
        for (r, c) in match_within(&cost, self.gate_m).into_iter().enumerate() {
            if let Some(c) = c {
                det_of_gt[rows[r]] = Some(cols[c]);
            }
        }
        for (i, j) in det_of_gt.iter().enumerate() {
            let Some(j) = *j else { continue };
            let (g, id) = (truth[i].0, detections[j].1);
            self.matches += 1;
            match self.last.insert(g, id) {
                Some(prev) if prev != id => self.switches += 1,
                Some(_) => {}
                None => self.matched_tracks += 1,
            }
        }
    }

    /// Ends a sequence (a bag): its ground-truth ids are forgotten, the counts kept.
    pub fn end_sequence(&mut self) {
        self.seen.clear();
        self.last.clear();
    }

    /// Adds another counter's totals (its sequences ended).
    pub fn merge(&mut self, other: &IdSwitches) {
        self.switches += other.switches;
        self.matches += other.matches;
        self.boxes += other.boxes;
        self.tracks += other.tracks;
        self.matched_tracks += other.matched_tracks;
    }

    /// Switches per 100 ground-truth tracks (None without tracks).
    pub fn per_100_tracks(&self) -> Option<f64> {
        (self.tracks > 0).then(|| 100.0 * self.switches as f64 / self.tracks as f64)
    }

    /// Switches per match after a track's first, in percent: 100 when every step
    /// gives new ids (None without such matches).
    pub fn switch_rate(&self) -> Option<f64> {
        let repeat = self.matches.saturating_sub(self.matched_tracks);
        (repeat > 0).then(|| 100.0 * self.switches as f64 / repeat as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(c: [f64; 2], traj: &[[f64; 2]]) -> Observation<'_> {
        Observation {
            center_m: c,
            trajectory_m: traj,
        }
    }

    const S: i64 = 500_000_000;

    /// A car at x = 10 k moving +x at 10 m/s (5 m per step) with its trajectory.
    fn moving(k: i64, y: f64) -> ([f64; 2], Vec<[f64; 2]>) {
        let x = 5.0 * k as f64;
        ([x, y], (1..=6).map(|n| [x + 5.0 * n as f64, y]).collect())
    }

    #[test]
    fn association_keeps_ids_along_the_prediction() {
        let mut t = Tracker::new("cav1", TrackerConfig::default());
        let mut first = Vec::new();
        for k in 0..6 {
            let (a, ta) = moving(k, 0.0);
            let (b, tb) = moving(k, 4.0);
            // Order swapped every other step: ids follow the objects, not indices.
            let ids = if k % 2 == 0 {
                t.step(k * S, &[obs(a, &ta), obs(b, &tb)])
            } else {
                let mut v = t.step(k * S, &[obs(b, &tb), obs(a, &ta)]);
                v.swap(0, 1);
                v
            };
            if k == 0 {
                first = ids.clone();
                assert_ne!(ids[0], ids[1]);
            }
            assert_eq!(ids, first, "step {k}");
        }
        assert_eq!(t.opened(), 2);
    }

    #[test]
    fn without_a_trajectory_the_last_position_then_constant_velocity_predict() {
        // No trajectories: the last position first (no velocity yet), then the
        // velocity of the last two matches.
        let mut t = Tracker::new("cav1", TrackerConfig::default());
        let a = t.step(0, &[obs([0.0, 0.0], &[])]);
        let b = t.step(S, &[obs([2.0, 0.0], &[])]);
        assert_eq!(a, b, "2 m: within the gate of the last position");
        let c = t.step(2 * S, &[obs([4.0, 0.0], &[])]);
        assert_eq!(a, c, "constant velocity: 4 m/s");
        let d = t.step(3 * S, &[obs([11.0, 0.0], &[])]);
        assert_ne!(a, d, "5 m off the constant-velocity prediction");
    }

    #[test]
    fn an_object_standing_still_keeps_its_id_under_a_wrong_prediction() {
        let mut t = Tracker::new("cav1", TrackerConfig::default());
        // Predicted to leave at 20 m/s, it stays; another car passes where the
        // prediction pointed and takes a new id.
        let go: Vec<[f64; 2]> = (1..=6).map(|n| [10.0 * n as f64, 0.0]).collect();
        let a = t.step(0, &[obs([0.0, 0.0], &go)]);
        let b = t.step(S, &[obs([10.0, 0.5], &[]), obs([0.3, 0.0], &go)]);
        assert_eq!(b[1], a[0]);
        assert_ne!(b[0], a[0]);
    }

    #[test]
    fn a_new_object_gets_a_new_id_and_far_detections_do_not_steal_ids() {
        let mut t = Tracker::new("cav1", TrackerConfig::default());
        let (a, ta) = moving(0, 0.0);
        let first = t.step(0, &[obs(a, &ta)]);
        let (a, ta) = moving(1, 0.0);
        let second = t.step(S, &[obs([40.0, 40.0], &[]), obs(a, &ta)]);
        assert_eq!(second[1], first[0]);
        assert_ne!(second[0], first[0]);
        assert_eq!(second[0], TrackId::new("cav1", 1));
        assert_eq!(first[0], TrackId::new("cav1", 0));
    }

    #[test]
    fn a_track_coasts_on_its_prediction_then_is_dropped() {
        let cfg = TrackerConfig {
            max_missed: 2,
            ..TrackerConfig::default()
        };
        let mut t = Tracker::new("cav1", cfg);
        let (a, ta) = moving(0, 0.0);
        let id = t.step(0, &[obs(a, &ta)])[0];
        // Missed twice: still there, found where its trajectory says at step 3.
        assert!(t.step(S, &[]).is_empty());
        assert!(t.step(2 * S, &[]).is_empty());
        assert_eq!(t.live_tracks(), 1);
        let (a, ta) = moving(3, 0.0);
        assert_eq!(t.step(3 * S, &[obs(a, &ta)])[0], id, "coasted 15 m");
        // Missed three times: dropped.
        for k in 4..7 {
            t.step(k * S, &[]);
        }
        assert_eq!(t.live_tracks(), 0);
        let (a, ta) = moving(7, 0.0);
        assert_ne!(t.step(7 * S, &[obs(a, &ta)])[0], id);
    }

    #[test]
    fn the_prediction_is_extrapolated_past_the_trajectory() {
        let mut t = Tracker::new(
            "cav1",
            TrackerConfig {
                max_missed: 10,
                ..TrackerConfig::default()
            },
        );
        // Two points only (1 s): at 2 s the last segment's 10 m/s continues.
        let id = t.step(0, &[obs([0.0, 0.0], &[[5.0, 0.0], [10.0, 0.0]])])[0];
        t.step(S, &[]);
        t.step(2 * S, &[]);
        t.step(3 * S, &[]);
        assert_eq!(t.step(4 * S, &[obs([20.5, 0.0], &[])])[0], id);
    }

    #[test]
    fn time_going_back_resets_and_replays_give_the_same_ids() {
        let run = |t: &mut Tracker, t0: i64| {
            let mut out = Vec::new();
            for k in 0..4 {
                let (a, ta) = moving(k, 0.0);
                let (b, tb) = moving(2 * k, 10.0);
                out.push(t.step(t0 + k * S, &[obs(a, &ta), obs(b, &tb)]));
            }
            out
        };
        let mut t = Tracker::new("cav1", TrackerConfig::default());
        let first = run(&mut t, 100 * S);
        assert_eq!(t.time_jump_resets(), 0);
        // The bag loops: time goes back to its start.
        let again = run(&mut t, 100 * S);
        assert_eq!(t.time_jump_resets(), 1);
        assert_eq!(first, again);
        // Another tracker of the same ego: the same ids; another ego: others.
        assert_eq!(
            run(&mut Tracker::new("cav1", TrackerConfig::default()), 100 * S),
            first
        );
        let other = run(&mut Tracker::new("cav2", TrackerConfig::default()), 100 * S);
        assert_ne!(other[0][0], first[0][0]);
    }

    #[test]
    fn ids_are_version_8_uuids() {
        let id = TrackId::new("cav1", 0);
        assert_eq!(id.0[6] >> 4, 8);
        assert_eq!(id.0[8] >> 6, 0b10);
        assert_ne!(id, TrackId::new("cav1", 1));
        let s = id.to_string();
        assert_eq!(s.len(), 36);
        assert_eq!(&s[14..15], "8");
    }

    #[test]
    fn id_switches_follow_clear_mot() {
        let (a, b, c) = (
            TrackId::new("e", 0),
            TrackId::new("e", 1),
            TrackId::new("e", 2),
        );
        let mut m = IdSwitches::new(2.0);
        m.add_frame(
            &[(7, [0.0, 0.0]), (8, [10.0, 0.0])],
            &[([0.5, 0.0], a), ([10.0, 0.0], b)],
        );
        // Same ids: no switch.
        m.add_frame(
            &[(7, [1.0, 0.0]), (8, [11.0, 0.0])],
            &[([1.0, 0.0], a), ([11.0, 0.0], b)],
        );
        assert_eq!(m.switches, 0);
        // 7 missed, then found with a new id: one switch (gaps count).
        m.add_frame(&[(7, [2.0, 0.0]), (8, [12.0, 0.0])], &[([12.0, 0.0], b)]);
        m.add_frame(
            &[(7, [3.0, 0.0]), (8, [13.0, 0.0])],
            &[([3.0, 0.0], c), ([13.0, 0.0], b)],
        );
        assert_eq!(m.switches, 1);
        // The last correspondence is kept while valid, even when another detection is
        // closer: 8 stays with b (1.5 m) though c is at 0.1 m.
        m.add_frame(
            &[(7, [30.0, 0.0]), (8, [14.0, 0.0])],
            &[([15.5, 0.0], b), ([14.1, 0.0], c)],
        );
        assert_eq!(m.switches, 1);
        assert_eq!(
            (m.tracks, m.matched_tracks, m.boxes, m.matches),
            (2, 2, 10, 8)
        );
        assert_eq!(m.per_100_tracks(), Some(50.0));
        assert!((m.switch_rate().unwrap() - 100.0 / 6.0).abs() < 1e-9);
        m.end_sequence();
        // A new bag: the same ground-truth id is another object.
        m.add_frame(&[(7, [0.0, 0.0])], &[([0.0, 0.0], b)]);
        assert_eq!((m.switches, m.tracks), (1, 3));
    }

    #[test]
    fn per_step_ids_switch_at_every_match() {
        let mut m = IdSwitches::new(2.0);
        for k in 0..5u64 {
            m.add_frame(&[(1, [0.0, 0.0])], &[([0.0, 0.0], TrackId::new("e", k))]);
        }
        assert_eq!(m.switches, 4);
        assert_eq!(m.switch_rate(), Some(100.0));
    }
}
