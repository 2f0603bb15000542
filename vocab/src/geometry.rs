//! Frames and poses: the model frame every network input lives in, angles, and the
//! one checked conversion between ROS poses / transforms and nalgebra isometries.
//!
//! Frame vocabulary (ARCHITECTURE.md uses the same words):
//! - `map`: the world frame of odometry, ground truth and the fusion node's outputs.
//! - `base_link`: an agent's body frame (on the ground under a CAV, at the foot of an
//!   RSU pole); `<agent>/lidar`: its sensor, in `base_link` by `/tf_static`.
//! - the **model frame**: `base_link` levelled to its yaw and raised by
//!   [`MODEL_FRAME_HEIGHT_M`], so a 5 m RSU and a 1.9 m CAV roof LiDAR see the road at
//!   the same `z` and share one grid, voxelizer range and anchor height. Every grid of
//!   the network (pillars, BEV maps, anchors, decoded boxes) is in the model frame;
//!   [`Pose2`] is its pose in `map` and [`points_to_model`] moves a cloud into it.

use nalgebra::{Isometry3, Quaternion as NQuaternion, Translation3, UnitQuaternion};
use v2xpnp_msgs::geometry_msgs::{Point, Pose, Quaternion, Transform, Vector3};

/// Height of every agent's model frame above its `base_link` (m).
pub const MODEL_FRAME_HEIGHT_M: f64 = 1.9;

/// How far from a cloud's stamp the poses used for it may be (ns). The one odometry
/// / tf lookup policy of the agent node, the bag reader and the renderer
/// ([`pose_at`]): at a pose's own stamp that pose; between two poses at most twice
/// this apart, their interpolation (lerp + slerp, as tf2 does); otherwise the nearest
/// pose within this tolerance; otherwise none.
pub const POSE_TOLERANCE_NS: i64 = 100_000_000;

/// The result of [`pose_at`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PoseLookup {
    /// The pose at the stamp, and the index of the entry nearest to it.
    Found(Isometry3<f64>, usize),
    /// The nearest entry is `dt_ns` away: farther than [`POSE_TOLERANCE_NS`].
    TooFar {
        /// Its distance in time (ns).
        dt_ns: i64,
    },
    /// No entries.
    Empty,
}

/// The pose at `t` from `n` poses sorted by stamp (`stamp_of(i)` ns, `pose_of(i)`),
/// by the policy of [`POSE_TOLERANCE_NS`].
pub fn pose_at(
    n: usize,
    stamp_of: impl Fn(usize) -> i64,
    pose_of: impl Fn(usize) -> Isometry3<f64>,
    t: i64,
) -> PoseLookup {
    // First entry at or after t (by hand: the callers hold slices and VecDeques,
    // and std's partition_point needs one of them, not an index accessor).
    let (mut lo, mut hi) = (0, n);
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if stamp_of(mid) < t {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    let before = lo.checked_sub(1);
    let after = (lo < n).then_some(lo);
    let Some(nearest) = [before, after]
        .into_iter()
        .flatten()
        .min_by_key(|&i| (stamp_of(i) - t).abs())
    else {
        return PoseLookup::Empty;
    };
    let dt_ns = (stamp_of(nearest) - t).abs();
    if dt_ns == 0 {
        return PoseLookup::Found(pose_of(nearest), nearest);
    }
    if let (Some(a), Some(b)) = (before, after) {
        let (ta, tb) = (stamp_of(a), stamp_of(b));
        if tb > ta && tb - ta <= 2 * POSE_TOLERANCE_NS {
            let f = (t - ta) as f64 / (tb - ta) as f64;
            return PoseLookup::Found(pose_of(a).lerp_slerp(&pose_of(b), f), nearest);
        }
    }
    if dt_ns <= POSE_TOLERANCE_NS {
        PoseLookup::Found(pose_of(nearest), nearest)
    } else {
        PoseLookup::TooFar { dt_ns }
    }
}

/// Wraps an angle to `(-pi, pi]` (the simulator's formula: its bags are bit-exact
/// across releases, so this exact rounding is part of the contract).
pub fn wrap_angle(a: f64) -> f64 {
    let x = a.rem_euclid(std::f64::consts::TAU);
    if x > std::f64::consts::PI {
        x - std::f64::consts::TAU
    } else {
        x
    }
}

/// A levelled pose in `map` (a model frame): position (m) and yaw (rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    /// x in map (m).
    pub x: f64,
    /// y in map (m).
    pub y: f64,
    /// z in map (m).
    pub z: f64,
    /// Yaw (rad, counter-clockwise from the map's x axis).
    pub yaw: f64,
}

impl Pose2 {
    /// The model frame of an agent whose `base_link` is at `map_from_base`.
    pub fn model_frame(map_from_base: &Isometry3<f64>) -> Self {
        let t = map_from_base.translation.vector;
        let (_, _, yaw) = map_from_base.rotation.euler_angles();
        Self {
            x: t.x,
            y: t.y,
            z: t.z + MODEL_FRAME_HEIGHT_M,
            yaw,
        }
    }

    /// The levelled frame a ROS pose describes (position and yaw; roll and pitch are
    /// dropped).
    pub fn of_pose(p: &Pose) -> Self {
        Self {
            x: p.position.x,
            y: p.position.y,
            z: p.position.z,
            yaw: p.orientation.yaw(),
        }
    }

    /// The ROS pose of this frame (yaw only).
    pub fn to_pose(&self) -> Pose {
        Pose::from_xyz_yaw(self.x, self.y, self.z, self.yaw)
    }

    /// As an isometry (`map_from_frame`).
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.x, self.y, self.z),
            UnitQuaternion::from_euler_angles(0.0, 0.0, self.yaw),
        )
    }

    /// `other`'s pose in this frame, planar: `(dx, dy, dyaw)`.
    pub fn relative(&self, other: &Pose2) -> (f64, f64, f64) {
        let [x, y] = self.to_local([other.x, other.y]);
        (x, y, wrap_angle(other.yaw - self.yaw))
    }

    /// A map point in this frame (planar).
    pub fn to_local(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        let (dx, dy) = (p[0] - self.x, p[1] - self.y);
        [c * dx + s * dy, -s * dx + c * dy]
    }

    /// A point of this frame in map (planar).
    pub fn to_map(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.yaw.sin_cos();
        [self.x + c * p[0] - s * p[1], self.y + s * p[0] + c * p[1]]
    }

    /// Planar distance to another pose (m).
    pub fn distance(&self, other: &Pose2) -> f64 {
        (self.x - other.x).hypot(self.y - other.y)
    }
}

/// Moves a cloud from the LiDAR frame (at `map_from_lidar`) into the model frame
/// `frame`, appending to `out`; non-finite points are skipped.
pub fn points_to_model(
    map_from_lidar: &Isometry3<f64>,
    frame: &Pose2,
    xyz: &[[f32; 3]],
    intensity: &[f32],
    out_xyz: &mut Vec<[f32; 3]>,
    out_intensity: &mut Vec<f32>,
) {
    let m = (frame.isometry().inverse() * map_from_lidar).to_homogeneous();
    let r = |i: usize, j: usize| m[(i, j)] as f32;
    out_xyz.reserve(xyz.len());
    out_intensity.reserve(xyz.len());
    for (k, p) in xyz.iter().enumerate() {
        if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()) {
            continue;
        }
        out_xyz.push([
            r(0, 0) * p[0] + r(0, 1) * p[1] + r(0, 2) * p[2] + r(0, 3),
            r(1, 0) * p[0] + r(1, 1) * p[1] + r(1, 2) * p[2] + r(1, 3),
            r(2, 0) * p[0] + r(2, 1) * p[1] + r(2, 2) * p[2] + r(2, 3),
        ]);
        out_intensity.push(intensity.get(k).copied().unwrap_or(0.0));
    }
}

/// An isometry from a ROS pose; `None` when a value is not finite or the quaternion
/// is (near) zero. The quaternion is normalized.
pub fn iso_of_pose(p: &Pose) -> Option<Isometry3<f64>> {
    iso_of(
        [p.position.x, p.position.y, p.position.z],
        [
            p.orientation.w,
            p.orientation.x,
            p.orientation.y,
            p.orientation.z,
        ],
    )
}

/// An isometry from a ROS transform (checked as [`iso_of_pose`]).
pub fn iso_of_transform(t: &Transform) -> Option<Isometry3<f64>> {
    iso_of(
        [t.translation.x, t.translation.y, t.translation.z],
        [t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z],
    )
}

fn iso_of(t: [f64; 3], q: [f64; 4]) -> Option<Isometry3<f64>> {
    if !t.iter().chain(&q).all(|v| v.is_finite()) {
        return None;
    }
    let q = NQuaternion::new(q[0], q[1], q[2], q[3]);
    if q.norm() < 1e-6 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(t[0], t[1], t[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// The ROS pose of an isometry (`map_from_x`).
pub fn pose_of_iso(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose {
        position: Point {
            x: t.x,
            y: t.y,
            z: t.z,
        },
        orientation: Quaternion {
            x: q.i,
            y: q.j,
            z: q.k,
            w: q.w,
        },
    }
}

/// The ROS transform of an isometry (`parent_from_child`).
pub fn transform_of_iso(iso: &Isometry3<f64>) -> Transform {
    let p = pose_of_iso(iso);
    Transform {
        translation: Vector3 {
            x: p.position.x,
            y: p.position.y,
            z: p.position.z,
        },
        rotation: p.orientation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, yaw: f64) -> Pose2 {
        Pose2 { x, y, z: 0.0, yaw }
    }

    #[test]
    fn angles_wrap_into_the_half_open_interval() {
        use std::f64::consts::PI;
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5 - 4.0 * PI) - 0.5).abs() < 1e-12);
        for k in -20..20 {
            let w = wrap_angle(f64::from(k) * 0.77);
            assert!(w > -PI && w <= PI, "{w}");
        }
    }

    #[test]
    fn poses_are_looked_up_by_one_policy() {
        let ms = 1_000_000i64;
        let stamps = [0i64, 100 * ms, 600 * ms];
        let poses = [0.0, 10.0, 60.0].map(|x| Isometry3::translation(x, 0.0, 0.0));
        let at = |t| pose_at(3, |i| stamps[i], |i| poses[i], t);
        let x = |l: PoseLookup| match l {
            PoseLookup::Found(p, i) => Some((p.translation.x, i)),
            _ => None,
        };
        // Own stamp, interpolation between close poses, the nearest of far ones.
        assert_eq!(x(at(100 * ms)), Some((10.0, 1)));
        let (v, i) = x(at(40 * ms)).unwrap_or_default();
        assert!((v - 4.0).abs() < 1e-9 && i == 0);
        assert_eq!(x(at(150 * ms)), Some((10.0, 1)), "500 ms gap: nearest");
        assert_eq!(
            x(at(-100 * ms)),
            Some((0.0, 0)),
            "before the first: nearest"
        );
        assert_eq!(at(250 * ms), PoseLookup::TooFar { dt_ns: 150 * ms });
        assert_eq!(
            pose_at(0, |_| 0, |_| Isometry3::identity(), 5),
            PoseLookup::Empty
        );
    }

    #[test]
    fn relative_poses_and_points_agree() {
        let a = pose(10.0, 5.0, 0.5);
        let b = pose(-3.0, 8.0, -2.0);
        let (dx, dy, dyaw) = a.relative(&b);
        // b's origin seen from a, then back to map.
        let back = a.to_map([dx, dy]);
        assert!((back[0] - b.x).abs() < 1e-9 && (back[1] - b.y).abs() < 1e-9);
        assert!((wrap_angle(a.yaw + dyaw) - b.yaw).abs() < 1e-9);
        let p = [4.0, -7.0];
        let q = a.to_map(a.to_local(p));
        assert!((q[0] - p[0]).abs() < 1e-9 && (q[1] - p[1]).abs() < 1e-9);
    }

    #[test]
    fn ros_poses_convert_both_ways_and_bad_ones_are_refused() {
        let iso = Isometry3::from_parts(
            Translation3::new(1.0, -2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 1.3),
        );
        let back = iso_of_pose(&pose_of_iso(&iso)).unwrap_or_else(|| panic!("refused"));
        assert!((back.to_homogeneous() - iso.to_homogeneous()).norm() < 1e-12);
        let back = iso_of_transform(&transform_of_iso(&iso)).unwrap_or_else(|| panic!("refused"));
        assert!((back.to_homogeneous() - iso.to_homogeneous()).norm() < 1e-12);
        let mut bad = pose_of_iso(&iso);
        bad.position.x = f64::NAN;
        assert!(iso_of_pose(&bad).is_none());
        let mut zero = pose_of_iso(&iso);
        zero.orientation = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(iso_of_pose(&zero).is_none());
        let p2 = Pose2::model_frame(&iso);
        let again = Pose2::of_pose(&p2.to_pose());
        assert!((again.yaw - p2.yaw).abs() < 1e-12 && (again.z - p2.z).abs() < 1e-12);
    }
}
