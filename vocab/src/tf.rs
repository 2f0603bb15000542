//! A transform tree as tf2 keeps it: fixed edges from `/tf_static`, time series from
//! `/tf`, and lookups of `target_from_source` at a stamp through the tree (up from
//! both frames to their common ancestor), each moving edge interpolated by the one
//! pose policy ([`pose_at`], [`POSE_TOLERANCE_NS`]: the agent node's odometry uses
//! the same).
//!
//! ```
//! use nalgebra::Isometry3;
//! use v2xpnp_vocab::tf::TfBuffer;
//!
//! let mut tf = TfBuffer::new();
//! tf.set_static("base_link", "lidar", Isometry3::translation(0.5, 0.0, 1.9));
//! tf.push("map", "base_link", 0, Isometry3::translation(10.0, 0.0, 0.0));
//! tf.push("map", "base_link", 100_000_000, Isometry3::translation(11.0, 0.0, 0.0));
//! let l = tf.lookup("map", "lidar", 50_000_000)?;
//! assert!((l.target_from_source.translation.x - 11.0).abs() < 1e-9); // 10.5 + 0.5
//! assert_eq!(l.newest_ns, Some(100_000_000));
//! # Ok::<(), v2xpnp_vocab::tf::TfError>(())
//! ```

use std::collections::{BTreeMap, VecDeque};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::geometry::{pose_at, PoseLookup, POSE_TOLERANCE_NS};
use crate::jump::{Gate, JumpGate};

/// How much history a moving edge keeps, ns before its newest sample (tf2's default
/// cache is 10 s). A sample older than that arriving later is a jump (a bag that
/// loops, a restarted publisher, or one wrong stamp: [`JumpGate`]).
pub const TF_KEEP_NS: i64 = 10_000_000_000;

/// A moving edge's sample more than this after its newest is a jump ([`JumpGate`]):
/// held out of the edge until the next sample confirms it, so one sample stamped
/// far ahead cannot push the edge's good samples out of [`TF_KEEP_NS`].
pub const TF_JUMP_AHEAD_NS: i64 = 1_000_000_000;

/// What [`TfBuffer::push`] did with a sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TfPush {
    /// Added to its edge; `new_edge` when the edge is new or changed (kind, parent).
    Added {
        /// Whether the edge is new or changed.
        new_edge: bool,
    },
    /// Not added: its stamp jumps from the edge's newest (`newest_ns`) by more than
    /// [`TF_KEEP_NS`] back or [`TF_JUMP_AHEAD_NS`] ahead, and no sample confirms
    /// the jump yet ([`JumpGate`]).
    Held {
        /// The edge's newest sample (ns).
        newest_ns: i64,
    },
    /// The held sample and this one agree on a jump: the edge restarted from this
    /// sample.
    Restarted,
}

impl TfPush {
    /// Whether the edge is new or changed (a restart included).
    pub fn is_new(self) -> bool {
        matches!(self, TfPush::Added { new_edge: true } | TfPush::Restarted)
    }
}

/// Longest parent chain walked (tf2 stops at 1000; a loop in the tree ends here).
const MAX_DEPTH: usize = 64;

/// Why a lookup failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TfError {
    /// No transform names this frame (as parent or child).
    #[error("frame `{frame}` is unknown (no /tf or /tf_static transform names it)")]
    UnknownFrame {
        /// The frame.
        frame: String,
    },
    /// Both frames are known but belong to different trees.
    #[error("frames `{target}` and `{from}` are not connected by transforms")]
    NotConnected {
        /// The target frame.
        target: String,
        /// The source frame (the one looked up in `target`).
        from: String,
    },
    /// A moving edge on the path has no sample within the policy's tolerance.
    #[error(
        "no transform {parent} -> {child} brackets {stamp_ns} ns{}",
        match dt_ns {
            Some(dt) => format!(
                " (the nearest is {:.0} ms away, limit {} ms)",
                *dt as f64 * 1e-6,
                POSE_TOLERANCE_NS / 1_000_000
            ),
            None => String::new(),
        }
    )]
    NoSample {
        /// Parent frame of the edge.
        parent: String,
        /// Child frame of the edge.
        child: String,
        /// The stamp looked up (ns).
        stamp_ns: i64,
        /// Distance to the nearest sample (ns), when there is one.
        dt_ns: Option<i64>,
    },
}

/// A successful [`TfBuffer::lookup`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TfLookup {
    /// The transform taking points of the source frame into the target frame.
    pub target_from_source: Isometry3<f64>,
    /// The oldest of the newest samples of the moving edges on the path (ns), `None`
    /// when the path is static only. A caller that wants samples on both sides of
    /// its stamp waits while this is before the stamp.
    pub newest_ns: Option<i64>,
}

#[derive(Debug, Clone)]
enum Edge {
    Static(Isometry3<f64>),
    Moving(VecDeque<(i64, Isometry3<f64>)>, JumpGate),
}

#[derive(Debug, Clone)]
struct Link {
    parent: String,
    edge: Edge,
}

/// The transform tree (see the module docs): each child frame has one parent.
#[derive(Debug, Clone, Default)]
pub struct TfBuffer {
    links: BTreeMap<String, Link>,
}

impl TfBuffer {
    /// An empty tree.
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets the fixed transform `parent_from_child` (`/tf_static`); replaces what
    /// `child` had (another parent, a moving edge). Returns whether the edge is new
    /// or changed its parent.
    pub fn set_static(
        &mut self,
        parent: &str,
        child: &str,
        parent_from_child: Isometry3<f64>,
    ) -> bool {
        let new = self.links.get(child).is_none_or(|l| l.parent != parent);
        self.links.insert(
            child.to_owned(),
            Link {
                parent: parent.to_owned(),
                edge: Edge::Static(parent_from_child),
            },
        );
        new
    }

    /// Adds a sample of the moving transform `parent_from_child` at `stamp_ns`
    /// (`/tf`), in stamp order (a sample at a stamp already held replaces it). A
    /// static edge or another parent of `child` is replaced. A sample more than
    /// [`TF_KEEP_NS`] before or [`TF_JUMP_AHEAD_NS`] after the edge's newest is held
    /// out ([`TfPush::Held`]) until the next sample confirms the jump, which
    /// restarts the edge ([`TfPush::Restarted`]).
    pub fn push(
        &mut self,
        parent: &str,
        child: &str,
        stamp_ns: i64,
        parent_from_child: Isometry3<f64>,
    ) -> TfPush {
        let fresh = || Link {
            parent: parent.to_owned(),
            edge: Edge::Moving(VecDeque::new(), JumpGate::new(TF_KEEP_NS, TF_JUMP_AHEAD_NS)),
        };
        let link = self.links.entry(child.to_owned()).or_insert_with(fresh);
        let mut new = false;
        if link.parent != parent || matches!(link.edge, Edge::Static(_)) {
            *link = fresh();
            new = true;
        }
        let Edge::Moving(samples, gate) = &mut link.edge else {
            return TfPush::Added { new_edge: new };
        };
        new |= samples.is_empty();
        let restarted = match gate.check(samples.back().map(|&(n, _)| n), stamp_ns) {
            Gate::Take => false,
            Gate::Held { newest_ns } => return TfPush::Held { newest_ns },
            Gate::Restart => {
                samples.clear();
                true
            }
        };
        let at = samples.partition_point(|&(s, _)| s < stamp_ns);
        if samples.get(at).is_some_and(|&(s, _)| s == stamp_ns) {
            samples[at].1 = parent_from_child;
        } else {
            samples.insert(at, (stamp_ns, parent_from_child));
        }
        if let Some(&(newest, _)) = samples.back() {
            while samples
                .front()
                .is_some_and(|&(s, _)| s < newest - TF_KEEP_NS)
            {
                samples.pop_front();
            }
        }
        if restarted {
            TfPush::Restarted
        } else {
            TfPush::Added { new_edge: new }
        }
    }

    /// Forgets every moving sample (time jumped back); fixed edges stay.
    pub fn clear_moving(&mut self) {
        self.links.retain(|_, l| matches!(l.edge, Edge::Static(_)));
    }

    /// Whether any transform names `frame`.
    pub fn knows(&self, frame: &str) -> bool {
        self.links.contains_key(frame) || self.links.values().any(|l| l.parent == frame)
    }

    /// The frames from `frame` up to its root, `frame` first.
    fn chain<'a>(&'a self, frame: &'a str) -> Vec<&'a str> {
        let mut out = vec![frame];
        let mut f = frame;
        while let Some(l) = self.links.get(f) {
            if out.len() > MAX_DEPTH || out.contains(&l.parent.as_str()) {
                break;
            }
            f = &l.parent;
            out.push(f);
        }
        out
    }

    /// `parent_from_child` of `child`'s edge at `t`, and its newest sample (moving).
    fn edge_at(&self, child: &str, t: i64) -> Result<(Isometry3<f64>, Option<i64>), TfError> {
        let Some(l) = self.links.get(child) else {
            return Err(TfError::UnknownFrame {
                frame: child.to_owned(),
            });
        };
        match &l.edge {
            Edge::Static(iso) => Ok((*iso, None)),
            Edge::Moving(s, _) => {
                let newest = s.back().map(|&(n, _)| n);
                match pose_at(s.len(), |i| s[i].0, |i| s[i].1, t) {
                    PoseLookup::Found(iso, _) => Ok((iso, newest)),
                    PoseLookup::TooFar { dt_ns } => Err(TfError::NoSample {
                        parent: l.parent.clone(),
                        child: child.to_owned(),
                        stamp_ns: t,
                        dt_ns: Some(dt_ns),
                    }),
                    PoseLookup::Empty => Err(TfError::NoSample {
                        parent: l.parent.clone(),
                        child: child.to_owned(),
                        stamp_ns: t,
                        dt_ns: None,
                    }),
                }
            }
        }
    }

    /// `ancestor_from_frame` along `chain` up to `ancestor`, and the oldest newest
    /// sample of its moving edges.
    fn up_to(
        &self,
        chain: &[&str],
        ancestor: &str,
        t: i64,
    ) -> Result<(Isometry3<f64>, Option<i64>), TfError> {
        let mut acc = Isometry3::identity();
        let mut newest: Option<i64> = None;
        for f in chain.iter().take_while(|f| **f != ancestor) {
            let (parent_from_f, n) = self.edge_at(f, t)?;
            acc = parent_from_f * acc;
            newest = match (newest, n) {
                (Some(a), Some(b)) => Some(a.min(b)),
                (a, b) => a.or(b),
            };
        }
        Ok((acc, newest))
    }

    /// `target_from_source` at `t_ns`, through the common ancestor of both frames.
    ///
    /// # Errors
    ///
    /// [`TfError`]: a frame no transform names, frames in different trees, or a
    /// moving edge without a sample near `t_ns`.
    pub fn lookup(&self, target: &str, source: &str, t_ns: i64) -> Result<TfLookup, TfError> {
        if target == source {
            return Ok(TfLookup {
                target_from_source: Isometry3::identity(),
                newest_ns: None,
            });
        }
        for f in [target, source] {
            if !self.knows(f) {
                return Err(TfError::UnknownFrame {
                    frame: f.to_owned(),
                });
            }
        }
        let up_target = self.chain(target);
        let up_source = self.chain(source);
        let Some(ancestor) = up_source.iter().find(|f| up_target.contains(f)).copied() else {
            return Err(TfError::NotConnected {
                target: target.to_owned(),
                from: source.to_owned(),
            });
        };
        let (anc_from_source, n1) = self.up_to(&up_source, ancestor, t_ns)?;
        let (anc_from_target, n2) = self.up_to(&up_target, ancestor, t_ns)?;
        let newest_ns = match (n1, n2) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        Ok(TfLookup {
            target_from_source: anc_from_target.inverse() * anc_from_source,
            newest_ns,
        })
    }
}

/// The isometry of a pose given as position (m) and roll, pitch, yaw (rad, the
/// extrinsic x-y-z convention of ROS `setRPY`); `None` when a value is not finite.
pub fn iso_of_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Option<Isometry3<f64>> {
    if !xyz.iter().chain(&rpy).all(|v| v.is_finite()) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn x(l: &Result<TfLookup, TfError>) -> Option<f64> {
        l.as_ref().ok().map(|l| l.target_from_source.translation.x)
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.to_homogeneous() - b.to_homogeneous()).norm() < 1e-9
    }

    #[test]
    fn moving_edges_interpolate_by_the_pose_policy() {
        let mut tf = TfBuffer::new();
        assert!(tf
            .push("map", "base_link", 0, Isometry3::translation(0.0, 0.0, 0.0))
            .is_new());
        assert!(!tf
            .push(
                "map",
                "base_link",
                100 * MS,
                Isometry3::translation(10.0, 0.0, 0.0)
            )
            .is_new());
        // Out of order: inserted in place.
        tf.push(
            "map",
            "base_link",
            50 * MS,
            Isometry3::translation(4.0, 0.0, 0.0),
        );
        assert_eq!(x(&tf.lookup("map", "base_link", 50 * MS)), Some(4.0));
        let v = x(&tf.lookup("map", "base_link", 75 * MS)).unwrap_or(f64::NAN);
        assert!((v - 7.0).abs() < 1e-9, "{v}");
        // Rotation is slerped.
        tf.push(
            "map",
            "base_link",
            200 * MS,
            Isometry3::from_parts(
                Translation3::new(10.0, 0.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
            ),
        );
        let l = tf.lookup("map", "base_link", 150 * MS);
        let yaw = l.map(|l| l.target_from_source.rotation.euler_angles().2);
        assert!(yaw.is_ok_and(|y| (y - 0.5).abs() < 1e-9));
        // The inverse direction.
        let inv = tf.lookup("base_link", "map", 100 * MS);
        assert_eq!(x(&inv), Some(-10.0));
        assert_eq!(inv.map(|l| l.newest_ns), Ok(Some(200 * MS)));
        // Beyond the newest by more than the tolerance: no sample brackets it.
        assert_eq!(
            tf.lookup("map", "base_link", 350 * MS),
            Err(TfError::NoSample {
                parent: "map".into(),
                child: "base_link".into(),
                stamp_ns: 350 * MS,
                dt_ns: Some(150 * MS)
            })
        );
        // Within the tolerance after the newest: the nearest.
        assert_eq!(x(&tf.lookup("map", "base_link", 260 * MS)), Some(10.0));
        tf.clear_moving();
        assert!(!tf.knows("base_link"));
    }

    #[test]
    fn chains_of_static_and_moving_edges_compose() {
        let mut tf = TfBuffer::new();
        let base_from_kit = Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 2.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let kit_from_lidar = Isometry3::translation(0.0, 0.3, 0.1);
        assert!(tf.set_static("base_link", "sensor_kit", base_from_kit));
        assert!(!tf.set_static("base_link", "sensor_kit", base_from_kit));
        tf.set_static("sensor_kit", "lidar_top", kit_from_lidar);
        tf.push("map", "odom", 0, Isometry3::translation(100.0, 0.0, 0.0));
        tf.push(
            "odom",
            "base_link",
            0,
            Isometry3::translation(5.0, 0.0, 0.0),
        );
        let l = tf.lookup("base_link", "lidar_top", 0);
        let want = base_from_kit * kit_from_lidar;
        assert!(l.is_ok_and(|l| close(&l.target_from_source, &want) && l.newest_ns.is_none()));
        // map -> lidar through the moving edges.
        let l = tf.lookup("map", "lidar_top", 0);
        let want = Isometry3::translation(105.0, 0.0, 0.0) * base_from_kit * kit_from_lidar;
        assert!(l.is_ok_and(|l| close(&l.target_from_source, &want)));
        // Siblings: lidar seen from another sensor under the same base.
        tf.set_static("base_link", "radar", Isometry3::translation(-1.0, 0.0, 0.0));
        let l = tf.lookup("radar", "lidar_top", 0);
        let want = Isometry3::translation(1.0, 0.0, 0.0) * base_from_kit * kit_from_lidar;
        assert!(l.is_ok_and(|l| close(&l.target_from_source, &want)));
        assert_eq!(x(&tf.lookup("lidar_top", "lidar_top", 0)), Some(0.0));
    }

    #[test]
    fn unknown_and_unconnected_frames_are_named() {
        let mut tf = TfBuffer::new();
        tf.set_static("cav1/base_link", "cav1/lidar", Isometry3::identity());
        tf.set_static("cav2/base_link", "cav2/lidar", Isometry3::identity());
        assert_eq!(
            tf.lookup("cav1/base_link", "os_sensor", 0),
            Err(TfError::UnknownFrame {
                frame: "os_sensor".into()
            })
        );
        let e = tf.lookup("cav1/base_link", "cav2/lidar", 0);
        assert!(matches!(e, Err(TfError::NotConnected { .. })));
        assert!(e.is_err_and(|e| e.to_string().contains("not connected")));
        // A moving edge without samples near the stamp names the edge.
        tf.push("map", "cav1/base_link", 0, Isometry3::identity());
        let e = tf.lookup("map", "cav1/lidar", 500 * MS);
        assert!(e.is_err_and(|e| e.to_string()
            == "no transform map -> cav1/base_link brackets 500000000 ns (the nearest is 500 ms away, limit 100 ms)"));
    }

    #[test]
    fn edges_restart_switch_kind_and_parent() {
        let mut tf = TfBuffer::new();
        tf.push(
            "map",
            "b",
            20_000 * MS,
            Isometry3::translation(1.0, 0.0, 0.0),
        );
        // A loop of the bag: 20 s back is held, the next sample from there restarts
        // the edge.
        assert_eq!(
            tf.push("map", "b", 0, Isometry3::translation(2.0, 0.0, 0.0)),
            TfPush::Held {
                newest_ns: 20_000 * MS
            }
        );
        assert_eq!(x(&tf.lookup("map", "b", 20_000 * MS)), Some(1.0));
        assert_eq!(
            tf.push("map", "b", 100 * MS, Isometry3::translation(2.0, 0.0, 0.0)),
            TfPush::Restarted
        );
        assert_eq!(x(&tf.lookup("map", "b", 0)), Some(2.0));
        assert!(tf.lookup("map", "b", 20_000 * MS).is_err());
        // Old samples beyond the keep window are pruned.
        for s in 1..=11 {
            tf.push(
                "map",
                "b",
                s * 1_000 * MS,
                Isometry3::translation(3.0, 0.0, 0.0),
            );
        }
        assert!(tf.lookup("map", "b", 0).is_err());
        assert_eq!(x(&tf.lookup("map", "b", 1_000 * MS)), Some(3.0));
        // Static replaces moving, a new parent replaces the old one.
        tf.set_static("map", "b", Isometry3::translation(4.0, 0.0, 0.0));
        assert_eq!(x(&tf.lookup("map", "b", 123)), Some(4.0));
        assert!(tf
            .push("odom", "b", 0, Isometry3::translation(5.0, 0.0, 0.0))
            .is_new());
        assert_eq!(x(&tf.lookup("odom", "b", 0)), Some(5.0));
        assert!(matches!(
            tf.lookup("map", "b", 0),
            Err(TfError::UnknownFrame { .. })
        ));
        // A loop in the tree ends the walk.
        tf.set_static("b", "odom", Isometry3::identity());
        tf.set_static("x", "y", Isometry3::identity());
        assert!(matches!(
            tf.lookup("x", "b", 0),
            Err(TfError::NotConnected { .. })
        ));
    }

    #[test]
    fn one_sample_stamped_far_ahead_evicts_nothing() {
        let mut tf = TfBuffer::new();
        for k in 0..10 {
            tf.push(
                "map",
                "base_link",
                k * 100 * MS,
                Isometry3::translation(k as f64, 0.0, 0.0),
            );
        }
        // An hour ahead: held, the edge keeps its samples and its newest.
        let hour = 3_600_000 * MS;
        assert_eq!(
            tf.push("map", "base_link", hour, Isometry3::identity()),
            TfPush::Held {
                newest_ns: 900 * MS
            }
        );
        let l = tf.lookup("map", "base_link", 450 * MS);
        assert!(
            l.is_ok_and(|l| (l.target_from_source.translation.x - 4.5).abs() < 1e-9
                && l.newest_ns == Some(900 * MS))
        );
        // The edge goes on; 1 s ahead is no jump, 1 s and 1 ns is.
        assert_eq!(
            tf.push(
                "map",
                "base_link",
                1_000 * MS,
                Isometry3::translation(10.0, 0.0, 0.0)
            ),
            TfPush::Added { new_edge: false }
        );
        assert_eq!(
            tf.push("map", "base_link", 2_000 * MS, Isometry3::identity()),
            TfPush::Added { new_edge: false }
        );
        assert!(matches!(
            tf.push("map", "base_link", 3_000 * MS + 1, Isometry3::identity()),
            TfPush::Held { .. }
        ));
        assert_eq!(x(&tf.lookup("map", "base_link", 0)), Some(0.0));
    }

    #[test]
    fn surveyed_poses_from_xyz_rpy() {
        let iso = iso_of_xyz_rpy([1.0, 2.0, 3.0], [0.0, 0.0, 0.5]);
        let (r, p, y) = iso.map(|i| i.rotation.euler_angles()).unwrap_or_default();
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y - 0.5).abs() < 1e-12);
        let tilted = iso_of_xyz_rpy([0.0; 3], [0.1, -0.2, 0.3]);
        let (r, p, y) = tilted
            .map(|i| i.rotation.euler_angles())
            .unwrap_or_default();
        assert!((r - 0.1).abs() < 1e-12 && (p + 0.2).abs() < 1e-12 && (y - 0.3).abs() < 1e-12);
        assert!(iso_of_xyz_rpy([f64::NAN, 0.0, 0.0], [0.0; 3]).is_none());
        assert!(iso_of_xyz_rpy([0.0; 3], [0.0, f64::INFINITY, 0.0]).is_none());
    }
}
