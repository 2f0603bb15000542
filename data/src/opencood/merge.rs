//! Consistent object ids across agents and time, by connected components (SPEC
//! section 6, the V2XPnP processing pipeline).
//!
//! Nodes are the annotated boxes: (agent, frame, the agent's annotation id). Edges:
//! - time: a box and the next box with the same annotation id from the same agent.
//!   Strictly that is the next frame; since an agent's annotation id names one object
//!   for the whole scenario, an id that disappears for a few frames and comes back is
//!   linked too, up to [`MergeOptions::max_gap_frames`] (default: any gap; `1` gives
//!   the strict reading);
//! - agents: two boxes of different agents in the same frame whose rotated BEV IoU
//!   in `map` ([`v2xpnp_eval::iou::iou`], the Sutherland-Hodgman clipping the AP
//!   metric uses too) is above [`MergeOptions::iou_threshold`].
//!
//! Union-find gives the components; each gets one new id, numbered from 0 in the
//! order the components first appear (frame, then agent, then input order). Per
//! frame there is one object per component, from the consensus of its boxes: mean
//! centre, per-axis median size, circular mean of the headings (each first turned by
//! a half turn if it points against the first box's, so an annotator's flipped
//! heading does not cancel), circular means of roll and pitch, the most frequent
//! class (ties: the earliest box's), and `seen_by` the agents whose boxes it holds.
//! Velocity is the finite difference of the consensus centres over the component's
//! neighbouring frames; a component is static when it spans at least
//! [`MergeOptions::static_min_secs`] and its centre never leaves a circle of
//! [`MergeOptions::static_tolerance_m`] around its mean.

use nalgebra::{Point3, Vector3};
use v2xpnp_sim::ObjectClass;

use v2xpnp_eval::iou::{iou, Box2};

/// Disjoint sets over `0..n`, with path halving and union by size.
#[derive(Debug, Clone)]
pub struct UnionFind {
    parent: Vec<usize>,
    size: Vec<usize>,
}

impl UnionFind {
    /// `n` singletons.
    pub fn new(n: usize) -> Self {
        Self {
            parent: (0..n).collect(),
            size: vec![1; n],
        }
    }

    /// The representative of `x`'s set.
    pub fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    /// Joins the sets of `a` and `b`; whether they were apart.
    pub fn union(&mut self, a: usize, b: usize) -> bool {
        let (mut ra, mut rb) = (self.find(a), self.find(b));
        if ra == rb {
            return false;
        }
        if self.size[ra] < self.size[rb] {
            std::mem::swap(&mut ra, &mut rb);
        }
        self.parent[rb] = ra;
        self.size[ra] += self.size[rb];
        true
    }
}

/// One annotated box.
#[derive(Debug, Clone, PartialEq)]
pub struct Annotation {
    /// The annotating agent (an index).
    pub agent: usize,
    /// The frame (an index).
    pub frame: usize,
    /// The agent's own id for the object.
    pub label_id: String,
    /// Box centre in `map`, metres.
    pub center_m: Point3<f64>,
    /// Full length, width, height, metres.
    pub size_m: Vector3<f64>,
    /// ROS roll, pitch, yaw in `map` (`Rz(yaw) Ry(pitch) Rx(roll)`), radians.
    pub rpy_rad: [f64; 3],
    /// Class.
    pub class: ObjectClass,
}

impl Annotation {
    /// The box seen from above.
    pub fn bev(&self) -> Box2 {
        Box2::new(
            [self.center_m.x, self.center_m.y],
            self.size_m.x,
            self.size_m.y,
            self.rpy_rad[2],
        )
    }
}

/// Parameters of [`merge`].
#[derive(Debug, Clone, PartialEq)]
pub struct MergeOptions {
    /// Boxes of different agents in one frame are the same object above this BEV IoU.
    pub iou_threshold: f64,
    /// Largest frame gap over which an agent's annotation id links its boxes; `None`
    /// for any gap, `Some(1)` for consecutive frames only.
    pub max_gap_frames: Option<usize>,
    /// Frame period, for velocities.
    pub frame_period_secs: f64,
    /// Largest wander of a static object's centre around its mean, metres.
    pub static_tolerance_m: f64,
    /// Shortest span for which an object can be called static, seconds.
    pub static_min_secs: f64,
}

impl Default for MergeOptions {
    fn default() -> Self {
        Self {
            iou_threshold: 0.3,
            max_gap_frames: None,
            frame_period_secs: 0.1,
            static_tolerance_m: 0.5,
            static_min_secs: 1.0,
        }
    }
}

/// One object of one frame after merging.
#[derive(Debug, Clone, PartialEq)]
pub struct MergedObject {
    /// The component's id, the same in every frame.
    pub id: u32,
    /// Most frequent class of its boxes.
    pub class: ObjectClass,
    /// Mean box centre, `map`.
    pub center_m: Point3<f64>,
    /// Median length, width, height.
    pub size_m: Vector3<f64>,
    /// Consensus roll, pitch, yaw (ROS), radians.
    pub rpy_rad: [f64; 3],
    /// Velocity in `map` from the consensus track, m/s.
    pub velocity_mps: Vector3<f64>,
    /// Whether the track never moves (see the module docs).
    pub is_static: bool,
    /// Agents whose boxes it holds, increasing, without repeats.
    pub seen_by: Vec<usize>,
    /// Indices of its annotations in the input, one or more per agent in `seen_by`.
    pub members: Vec<usize>,
}

impl MergedObject {
    /// The consensus box seen from above.
    pub fn bev(&self) -> Box2 {
        Box2::new(
            [self.center_m.x, self.center_m.y],
            self.size_m.x,
            self.size_m.y,
            self.rpy_rad[2],
        )
    }
}

/// What [`merge`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MergeStats {
    /// Boxes in.
    pub annotations: usize,
    /// Components (objects with ids) out.
    pub components: usize,
    /// Time edges that joined two sets.
    pub time_links: usize,
    /// Cross-agent IoU edges above the threshold.
    pub agent_links: usize,
    /// (component, frame) pairs holding two boxes of one agent: distinct objects of
    /// that agent joined through other agents' boxes; they are merged all the same.
    pub same_agent_conflicts: usize,
}

/// The result of [`merge`].
#[derive(Debug, Clone, PartialEq)]
pub struct Merged {
    /// Objects of each frame, by increasing id.
    pub frames: Vec<Vec<MergedObject>>,
    /// The new id of each input annotation.
    pub id_of: Vec<u32>,
    /// Counts.
    pub stats: MergeStats,
}

fn circular_mean(angles: impl Iterator<Item = f64>) -> Option<f64> {
    let (mut s, mut c) = (0.0, 0.0);
    for a in angles {
        s += a.sin();
        c += a.cos();
    }
    (s.hypot(c) > 1e-9).then(|| s.atan2(c))
}

fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let w = (a + std::f64::consts::PI).rem_euclid(t) - std::f64::consts::PI;
    if w <= -std::f64::consts::PI {
        w + t
    } else {
        w
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Groups `annotations` (over `frame_count` frames) into objects with consistent ids.
pub fn merge(annotations: &[Annotation], frame_count: usize, opts: &MergeOptions) -> Merged {
    let n = annotations.len();
    let mut uf = UnionFind::new(n);
    let mut stats = MergeStats {
        annotations: n,
        ..MergeStats::default()
    };

    // time edges: the same agent's same id, in frame order
    let mut by_track: Vec<usize> = (0..n).collect();
    by_track.sort_by(|&a, &b| {
        let (x, y) = (&annotations[a], &annotations[b]);
        (x.agent, &x.label_id, x.frame, a).cmp(&(y.agent, &y.label_id, y.frame, b))
    });
    for w in by_track.windows(2) {
        let (x, y) = (&annotations[w[0]], &annotations[w[1]]);
        if x.agent == y.agent && x.label_id == y.label_id && y.frame > x.frame {
            let gap = y.frame - x.frame;
            if opts.max_gap_frames.is_none_or(|m| gap <= m) && uf.union(w[0], w[1]) {
                stats.time_links += 1;
            }
        }
    }

    // agent edges: rotated BEV IoU between different agents in one frame
    let mut in_frame: Vec<Vec<usize>> = vec![Vec::new(); frame_count];
    for (i, a) in annotations.iter().enumerate() {
        if a.frame < frame_count {
            in_frame[a.frame].push(i);
        }
    }
    for list in &in_frame {
        let boxes: Vec<Box2> = list.iter().map(|&i| annotations[i].bev()).collect();
        for p in 0..list.len() {
            for q in p + 1..list.len() {
                if annotations[list[p]].agent == annotations[list[q]].agent {
                    continue;
                }
                if iou(&boxes[p], &boxes[q]) > opts.iou_threshold {
                    stats.agent_links += 1;
                    uf.union(list[p], list[q]);
                }
            }
        }
    }

    // new ids in order of first appearance
    let mut order: Vec<usize> = (0..n)
        .filter(|&i| annotations[i].frame < frame_count)
        .collect();
    order.sort_by_key(|&i| (annotations[i].frame, annotations[i].agent, i));
    let mut id_of_root = vec![u32::MAX; n];
    let mut id_of = vec![u32::MAX; n];
    let mut next = 0u32;
    for &i in &order {
        let r = uf.find(i);
        if id_of_root[r] == u32::MAX {
            id_of_root[r] = next;
            next += 1;
        }
        id_of[i] = id_of_root[r];
    }
    stats.components = next as usize;

    // consensus per (frame, component)
    let mut frames: Vec<Vec<MergedObject>> = Vec::with_capacity(frame_count);
    for list in &in_frame {
        let mut groups: Vec<(u32, Vec<usize>)> = Vec::new();
        let mut sorted = list.clone();
        sorted.sort_by_key(|&i| (id_of[i], annotations[i].agent, i));
        for i in sorted {
            match groups.last_mut() {
                Some((id, members)) if *id == id_of[i] => members.push(i),
                _ => groups.push((id_of[i], vec![i])),
            }
        }
        let mut objects = Vec::with_capacity(groups.len());
        for (id, members) in groups {
            let obj = consensus(annotations, id, members, &mut stats);
            objects.push(obj);
        }
        frames.push(objects);
    }
    motion(&mut frames, next as usize, opts);
    Merged {
        frames,
        id_of,
        stats,
    }
}

fn consensus(
    annotations: &[Annotation],
    id: u32,
    members: Vec<usize>,
    stats: &mut MergeStats,
) -> MergedObject {
    let boxes: Vec<&Annotation> = members.iter().map(|&i| &annotations[i]).collect();
    let k = boxes.len() as f64;
    let center = boxes
        .iter()
        .fold(Vector3::zeros(), |s, b| s + b.center_m.coords)
        / k;
    let size = Vector3::new(
        median(boxes.iter().map(|b| b.size_m.x).collect()),
        median(boxes.iter().map(|b| b.size_m.y).collect()),
        median(boxes.iter().map(|b| b.size_m.z).collect()),
    );
    let first_yaw = boxes[0].rpy_rad[2];
    let yaw = circular_mean(boxes.iter().map(|b| {
        let y = b.rpy_rad[2];
        if wrap(y - first_yaw).abs() > std::f64::consts::FRAC_PI_2 {
            wrap(y + std::f64::consts::PI)
        } else {
            y
        }
    }))
    .unwrap_or(first_yaw);
    let roll = circular_mean(boxes.iter().map(|b| b.rpy_rad[0])).unwrap_or(boxes[0].rpy_rad[0]);
    let pitch = circular_mean(boxes.iter().map(|b| b.rpy_rad[1])).unwrap_or(boxes[0].rpy_rad[1]);

    // most frequent class; ties go to the earliest box's
    let mut class = boxes[0].class;
    let mut best = 0;
    for b in &boxes {
        let count = boxes.iter().filter(|o| o.class == b.class).count();
        if count > best {
            best = count;
            class = b.class;
        }
    }
    let mut seen_by: Vec<usize> = boxes.iter().map(|b| b.agent).collect();
    let before = seen_by.len();
    seen_by.dedup();
    if seen_by.len() != before {
        stats.same_agent_conflicts += 1;
    }
    MergedObject {
        id,
        class,
        center_m: Point3::from(center),
        size_m: size,
        rpy_rad: [roll, pitch, yaw],
        velocity_mps: Vector3::zeros(),
        is_static: false,
        seen_by,
        members,
    }
}

/// Fills velocities and static flags from each component's consensus track.
fn motion(frames: &mut [Vec<MergedObject>], components: usize, opts: &MergeOptions) {
    // track of each component: (frame, index in frame, centre)
    let mut tracks: Vec<Vec<(usize, usize, Point3<f64>)>> = vec![Vec::new(); components];
    for (f, objects) in frames.iter().enumerate() {
        for (k, o) in objects.iter().enumerate() {
            tracks[o.id as usize].push((f, k, o.center_m));
        }
    }
    let dt = opts.frame_period_secs;
    for track in &tracks {
        let span_secs = match (track.first(), track.last()) {
            (Some(a), Some(b)) => (b.0 - a.0) as f64 * dt,
            _ => continue,
        };
        let mean = track.iter().fold(Vector3::zeros(), |s, t| s + t.2.coords) / track.len() as f64;
        let wander = track
            .iter()
            .map(|t| (t.2.coords - mean).norm())
            .fold(0.0, f64::max);
        let is_static =
            span_secs + 1e-9 >= opts.static_min_secs && wander <= opts.static_tolerance_m;
        for j in 0..track.len() {
            let prev = if j > 0 { track[j - 1] } else { track[j] };
            let next = if j + 1 < track.len() {
                track[j + 1]
            } else {
                track[j]
            };
            let frames_apart = next.0 - prev.0;
            let v = if frames_apart > 0 && !is_static && dt > 0.0 {
                (next.2 - prev.2) / (frames_apart as f64 * dt)
            } else {
                Vector3::zeros()
            };
            let (f, k, _) = track[j];
            frames[f][k].velocity_mps = v;
            frames[f][k].is_static = is_static;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use std::f64::consts::PI;

    use super::*;

    fn ann(agent: usize, frame: usize, id: &str, x: f64, y: f64, yaw: f64) -> Annotation {
        Annotation {
            agent,
            frame,
            label_id: id.to_string(),
            center_m: Point3::new(x, y, 0.8),
            size_m: Vector3::new(4.5, 1.9, 1.6),
            rpy_rad: [0.0, 0.0, yaw],
            class: ObjectClass::Car,
        }
    }

    #[test]
    fn union_find_joins_and_finds() {
        let mut uf = UnionFind::new(5);
        assert!(uf.union(0, 1));
        assert!(uf.union(3, 4));
        assert!(!uf.union(1, 0));
        assert!(uf.union(1, 4));
        let r = uf.find(0);
        assert!([1, 3, 4].iter().all(|&i| uf.find(i) == r));
        assert_ne!(uf.find(2), r);
    }

    #[test]
    fn one_object_seen_by_two_agents_with_different_ids_gets_one_id() {
        // agent 0 calls the car "7", agent 1 calls it "42"; the boxes differ a little
        let a = vec![
            ann(0, 0, "7", 10.0, 5.0, 0.10),
            ann(1, 0, "42", 10.3, 5.1, 0.14),
            ann(0, 1, "7", 11.0, 5.0, 0.10),
            ann(1, 1, "42", 11.2, 4.9, 0.08),
        ];
        let m = merge(&a, 2, &MergeOptions::default());
        assert_eq!(m.stats.components, 1);
        assert_eq!(m.id_of, [0, 0, 0, 0]);
        assert_eq!(m.frames[0].len(), 1);
        let o = &m.frames[0][0];
        assert_eq!(o.seen_by, [0, 1]);
        assert!((o.center_m.x - 10.15).abs() < 1e-12 && (o.center_m.y - 5.05).abs() < 1e-12);
        assert!((o.rpy_rad[2] - 0.12).abs() < 1e-9);
        // 1.0 m and 0.9 m in 0.1 s: 9.5 m/s by the mean track (central difference
        // needs both neighbours; one-sided here)
        assert!(
            (o.velocity_mps.x - 9.5).abs() < 1e-9,
            "{:?}",
            o.velocity_mps
        );
        assert!(!o.is_static);
    }

    #[test]
    fn the_same_id_of_different_agents_is_not_the_same_object() {
        // both agents use id "1", for cars 30 m apart
        let a = vec![
            ann(0, 0, "1", 0.0, 0.0, 0.0),
            ann(1, 0, "1", 30.0, 0.0, 0.0),
        ];
        let m = merge(&a, 1, &MergeOptions::default());
        assert_eq!(m.stats.components, 2);
        assert_eq!(m.frames[0].len(), 2);
        assert_eq!(m.frames[0][0].seen_by, [0]);
        assert_eq!(m.frames[0][1].seen_by, [1]);
    }

    #[test]
    fn ids_chain_through_time_and_through_other_agents() {
        // agent 0 sees the car in frames 0, 1; agent 1 in frames 1, 2: one component
        let a = vec![
            ann(0, 0, "a", 0.0, 0.0, 0.0),
            ann(0, 1, "a", 1.0, 0.0, 0.0),
            ann(1, 1, "b", 1.1, 0.0, 0.0),
            ann(1, 2, "b", 2.0, 0.0, 0.0),
        ];
        let m = merge(&a, 3, &MergeOptions::default());
        assert_eq!(m.stats.components, 1);
        assert!(m.frames.iter().all(|f| f.len() == 1 && f[0].id == 0));
        assert_eq!(m.frames[1][0].seen_by, [0, 1]);
        assert_eq!(m.frames[2][0].seen_by, [1]);
    }

    #[test]
    fn iou_below_the_threshold_keeps_objects_apart() {
        // side by side, overlapping by 0.2 m of 1.9 m width: IoU about 0.06
        let a = vec![ann(0, 0, "1", 0.0, 0.0, 0.0), ann(1, 0, "2", 0.0, 1.7, 0.0)];
        let m = merge(&a, 1, &MergeOptions::default());
        assert_eq!(m.stats.components, 2);
        let loose = MergeOptions {
            iou_threshold: 0.05,
            ..MergeOptions::default()
        };
        assert_eq!(merge(&a, 1, &loose).stats.components, 1);
    }

    #[test]
    fn gaps_link_by_default_and_not_when_strict() {
        let a = vec![ann(0, 0, "5", 0.0, 0.0, 0.0), ann(0, 3, "5", 0.0, 0.0, 0.0)];
        assert_eq!(merge(&a, 4, &MergeOptions::default()).stats.components, 1);
        let strict = MergeOptions {
            max_gap_frames: Some(1),
            ..MergeOptions::default()
        };
        let m = merge(&a, 4, &strict);
        assert_eq!(m.stats.components, 2);
        assert_eq!(m.id_of, [0, 1]);
    }

    #[test]
    fn consensus_takes_median_size_majority_class_and_handles_flipped_heading() {
        let mut a = vec![
            ann(0, 0, "1", 0.0, 0.0, PI - 0.05),
            ann(1, 0, "2", 0.0, 0.0, -PI + 0.05),
            ann(2, 0, "3", 0.0, 0.0, 0.0), // annotated backwards: 180 degrees off
        ];
        a[0].size_m = Vector3::new(4.0, 1.8, 1.5);
        a[1].size_m = Vector3::new(4.4, 2.0, 1.4);
        a[2].size_m = Vector3::new(9.0, 1.9, 1.6);
        a[1].class = ObjectClass::Van;
        a[2].class = ObjectClass::Van;
        let m = merge(&a, 1, &MergeOptions::default());
        assert_eq!(m.stats.components, 1);
        let o = &m.frames[0][0];
        assert_eq!(o.size_m, Vector3::new(4.4, 1.9, 1.5));
        assert_eq!(o.class, ObjectClass::Van);
        // headings near +-pi average to pi, not to 0
        assert!(wrap(o.rpy_rad[2] - PI).abs() < 1e-9, "{}", o.rpy_rad[2]);
        assert_eq!(o.seen_by, [0, 1, 2]);
    }

    #[test]
    fn two_boxes_of_one_agent_joined_through_another_are_counted() {
        // agent 0 has two boxes that agent 1's one long box overlaps both
        let mut long = ann(1, 0, "x", 2.0, 0.0, 0.0);
        long.size_m = Vector3::new(8.0, 1.9, 1.6);
        let a = vec![
            ann(0, 0, "1", 0.0, 0.0, 0.0),
            ann(0, 0, "2", 4.0, 0.0, 0.0),
            long,
        ];
        let m = merge(&a, 1, &MergeOptions::default());
        assert_eq!(m.stats.components, 1);
        assert_eq!(m.stats.same_agent_conflicts, 1);
        assert_eq!(m.frames[0][0].seen_by, [0, 1]);
        assert_eq!(m.frames[0][0].members.len(), 3);
    }

    #[test]
    fn a_parked_car_is_static() {
        let a: Vec<Annotation> = (0..12).map(|f| ann(0, f, "p", 5.0, 5.0, 1.0)).collect();
        let m = merge(&a, 12, &MergeOptions::default());
        assert!(m
            .frames
            .iter()
            .all(|f| f[0].is_static && f[0].velocity_mps == Vector3::zeros()));
        // too short a track to tell
        let m = merge(&a[..5], 5, &MergeOptions::default());
        assert!(!m.frames[0][0].is_static);
    }

    #[test]
    fn ids_follow_first_appearance() {
        let a = vec![
            ann(1, 1, "late", 50.0, 0.0, 0.0),
            ann(0, 0, "early", 0.0, 0.0, 0.0),
            ann(1, 0, "mid", 20.0, 0.0, 0.0),
        ];
        let m = merge(&a, 2, &MergeOptions::default());
        assert_eq!(m.id_of, [2, 0, 1]);
    }
}
