//! Between ROS messages and the model's types: poses, the fusion node's outputs
//! (autoware `PredictedObjects` and `MarkerArray`) and back to [`Detection`]s (for
//! scoring recorded outputs).
//!
//! `PredictedObjects` as the fusion node writes them (frame `map`, stamp = the ego's
//! feature stamp):
//! - `object_id`: the detection's track id from the fusion node's tracker
//!   ([`v2xpnp_eval::tracking`]): stable from step to step while the object is
//!   tracked, 16 bytes derived from `(ego id, track counter)` with the RFC 4122
//!   version 8 / variant bits set, so a replay gives the same ids.
//! - `existence_probability` = the detection score; one classification `CAR` with
//!   that probability (the model detects the merged vehicle class).
//! - `kinematics.initial_pose_with_covariance.pose`: the box centre and heading
//!   (covariance zeros: not estimated); `initial_twist_with_covariance.twist.linear.x`:
//!   speed along the heading from the first predicted step.
//! - one `predicted_paths` entry: the current pose, then the predicted centres
//!   `time_step` = `head.future_period_secs` apart, each facing the direction of
//!   travel; `confidence` = the score.
//! - `shape`: `BOUNDING_BOX`, `dimensions` = (length, width, height).

use v2xpnp_eval::tracking::{Observation, TrackId};
use v2xpnp_models::runtime::Detection;
use v2xpnp_msgs::autoware_perception_msgs::{
    ObjectClassification, PredictedObject, PredictedObjectKinematics, PredictedObjects,
    PredictedPath, Shape,
};
use v2xpnp_msgs::builtin_interfaces::{Duration as RosDuration, Time};
use v2xpnp_msgs::geometry_msgs::{Point, Pose, Vector3};
use v2xpnp_msgs::std_msgs::{ColorRGBA, Header};
use v2xpnp_msgs::unique_identifier_msgs::UUID;
use v2xpnp_msgs::visualization_msgs::{Marker, MarkerArray};

/// What the tracker sees of the detections: BEV centres and predicted trajectories.
pub fn observations(detections: &[Detection]) -> Vec<Observation<'_>> {
    detections
        .iter()
        .map(|d| Observation {
            center_m: [d.center_m[0], d.center_m[1]],
            trajectory_m: &d.trajectory_m,
        })
        .collect()
}

/// Heading from `a` to `b`, or `fallback` when they (nearly) coincide.
fn heading(a: [f64; 2], b: [f64; 2], fallback: f64) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    if dx.hypot(dy) < 0.05 {
        fallback
    } else {
        dy.atan2(dx)
    }
}

/// The autoware objects of one fusion step (see the module docs); `ids[i]` is
/// detection `i`'s track id (all zeros where `ids` is short).
pub fn predicted_objects(
    detections: &[Detection],
    ids: &[TrackId],
    stamp_ns: i64,
    future_period_secs: f64,
) -> PredictedObjects {
    let objects = detections
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let center = [d.center_m[0], d.center_m[1]];
            let mut path = vec![Pose::from_xyz_yaw(
                d.center_m[0],
                d.center_m[1],
                d.center_m[2],
                d.yaw_rad,
            )];
            let mut prev = center;
            let mut yaw = d.yaw_rad;
            for p in &d.trajectory_m {
                yaw = heading(prev, *p, yaw);
                path.push(Pose::from_xyz_yaw(p[0], p[1], d.center_m[2], yaw));
                prev = *p;
            }
            let speed = d.trajectory_m.first().map_or(0.0, |p| {
                let (dx, dy) = (p[0] - center[0], p[1] - center[1]);
                (dx * d.yaw_rad.cos() + dy * d.yaw_rad.sin()) / future_period_secs.max(1e-6)
            });
            let mut kinematics = PredictedObjectKinematics::default();
            kinematics.initial_pose_with_covariance.pose = path[0].clone();
            kinematics.initial_twist_with_covariance.twist.linear.x = speed;
            kinematics.predicted_paths = vec![PredictedPath {
                path,
                time_step: RosDuration::from_secs_f64(future_period_secs),
                confidence: d.score,
            }];
            PredictedObject {
                object_id: UUID {
                    uuid: ids.get(i).map_or([0; 16], |id| id.0),
                },
                existence_probability: d.score,
                classification: vec![ObjectClassification {
                    label: ObjectClassification::CAR,
                    probability: d.score,
                }],
                kinematics,
                shape: Shape {
                    r#type: Shape::BOUNDING_BOX,
                    dimensions: Vector3 {
                        x: d.size_m[0],
                        y: d.size_m[1],
                        z: d.size_m[2],
                    },
                    ..Default::default()
                },
            }
        })
        .collect();
    PredictedObjects {
        header: Header::new(Time::from_nanos(stamp_ns), "map"),
        objects,
    }
}

/// The detections a `PredictedObjects` message of ours holds (the inverse of
/// [`predicted_objects`]: centre, size, heading, score; the trajectory is the first
/// path without its first, current, pose).
pub fn detections_of(objects: &PredictedObjects) -> Vec<Detection> {
    objects
        .objects
        .iter()
        .map(|o| {
            let p = &o.kinematics.initial_pose_with_covariance.pose;
            Detection {
                center_m: [p.position.x, p.position.y, p.position.z],
                size_m: [
                    o.shape.dimensions.x,
                    o.shape.dimensions.y,
                    o.shape.dimensions.z,
                ],
                yaw_rad: p.orientation.yaw(),
                score: o.existence_probability,
                trajectory_m: o
                    .kinematics
                    .predicted_paths
                    .first()
                    .map(|path| {
                        path.path
                            .iter()
                            .skip(1)
                            .map(|q| [q.position.x, q.position.y])
                            .collect()
                    })
                    .unwrap_or_default(),
            }
        })
        .collect()
}

fn color(r: f32, g: f32, b: f32) -> ColorRGBA {
    ColorRGBA { r, g, b, a: 1.0 }
}

fn pt(x: f64, y: f64, z: f64) -> Point {
    Point { x, y, z }
}

/// Markers of one fusion step in `map`: a `DELETEALL` first, then per detection a
/// closed `LINE_STRIP` box outline (ns `boxes`), a `TEXT_VIEW_FACING` label
/// `#index score` (ns `labels`) and a `LINE_STRIP` of the predicted centres from the
/// box centre (ns `trajectories`), marker id = the detection's index.
pub fn markers(detections: &[Detection], stamp_ns: i64) -> MarkerArray {
    let header = Header::new(Time::from_nanos(stamp_ns), "map");
    let mut markers = vec![Marker {
        header: header.clone(),
        action: Marker::DELETEALL,
        ..Default::default()
    }];
    let base = |ns: &str, id: usize, kind: i32| Marker {
        header: header.clone(),
        ns: ns.into(),
        id: id as i32,
        r#type: kind,
        action: Marker::ADD,
        pose: Pose::default(),
        lifetime: RosDuration::from_secs_f64(1.0),
        ..Default::default()
    };
    for (i, d) in detections.iter().enumerate() {
        let [cx, cy, cz] = d.center_m;
        let (s, c) = d.yaw_rad.sin_cos();
        let (hl, hw) = (d.size_m[0] / 2.0, d.size_m[1] / 2.0);
        let corners: Vec<Point> = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw), (hl, hw)]
            .iter()
            .map(|(x, y)| pt(cx + c * x - s * y, cy + s * x + c * y, cz))
            .collect();
        let mut outline = base("boxes", i, Marker::LINE_STRIP);
        outline.scale.x = 0.15;
        outline.color = color(0.1, 0.9, 0.2);
        outline.points = corners;
        markers.push(outline);

        let mut text = base("labels", i, Marker::TEXT_VIEW_FACING);
        text.pose = Pose::from_xyz_yaw(cx, cy, cz + d.size_m[2] / 2.0 + 0.5, 0.0);
        text.scale.z = 0.8;
        text.color = color(1.0, 1.0, 1.0);
        text.text = format!("#{i} {:.2}", d.score);
        markers.push(text);

        let mut traj = base("trajectories", i, Marker::LINE_STRIP);
        traj.scale.x = 0.1;
        traj.color = color(1.0, 0.6, 0.0);
        traj.points = std::iter::once(pt(cx, cy, cz))
            .chain(d.trajectory_m.iter().map(|p| pt(p[0], p[1], cz)))
            .collect();
        markers.push(traj);
    }
    MarkerArray { markers }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use v2xpnp_msgs::geometry_msgs::Quaternion;
    use v2xpnp_vocab::Pose2;

    use super::*;

    fn det(x: f64, score: f32) -> Detection {
        Detection {
            center_m: [x, 2.0, 0.8],
            size_m: [4.0, 1.8, 1.5],
            yaw_rad: 0.3,
            score,
            trajectory_m: vec![[x + 1.0, 2.3], [x + 2.0, 2.6]],
        }
    }

    #[test]
    fn objects_round_trip_to_detections() {
        let dets = vec![det(1.0, 0.9), det(-5.0, 0.4)];
        let ids = [TrackId::new("cav1", 3), TrackId::new("cav1", 0)];
        let msg = predicted_objects(&dets, &ids, 1_700_000_000_500_000_000, 0.5);
        assert_eq!(msg.header.frame_id, "map");
        assert_eq!(msg.header.stamp.as_nanos(), 1_700_000_000_500_000_000);
        assert_eq!(msg.objects.len(), 2);
        let o = &msg.objects[0];
        assert_eq!(o.classification[0].label, ObjectClassification::CAR);
        assert_eq!(o.kinematics.predicted_paths[0].path.len(), 3);
        assert_eq!(
            o.kinematics.predicted_paths[0].time_step.as_nanos(),
            500_000_000
        );
        assert_eq!(msg.objects[0].object_id.uuid, ids[0].0);
        assert_eq!(msg.objects[1].object_id.uuid, ids[1].0);
        let back = detections_of(&msg);
        for (a, b) in dets.iter().zip(&back) {
            assert_eq!(a.center_m, b.center_m);
            assert_eq!(a.size_m, b.size_m);
            assert!((a.yaw_rad - b.yaw_rad).abs() < 1e-9);
            assert_eq!(a.score, b.score);
            assert_eq!(a.trajectory_m, b.trajectory_m);
        }
        let obs = observations(&dets);
        assert_eq!(obs[1].center_m, [-5.0, 2.0]);
        assert_eq!(obs[1].trajectory_m, &dets[1].trajectory_m[..]);
    }

    #[test]
    fn markers_start_with_deleteall() {
        let m = markers(&[det(0.0, 0.5)], 7);
        assert_eq!(m.markers.len(), 4);
        assert_eq!(m.markers[0].action, Marker::DELETEALL);
        assert_eq!(m.markers[1].points.len(), 5);
        assert_eq!(m.markers[1].points[0], m.markers[1].points[4]);
        assert_eq!(m.markers[2].r#type, Marker::TEXT_VIEW_FACING);
        assert_eq!(m.markers[3].points.len(), 3);
        assert!(m.markers.iter().all(|k| k.header.frame_id == "map"));
    }

    #[test]
    fn poses_convert() {
        let p = Pose2 {
            x: 1.0,
            y: -2.0,
            z: 1.9,
            yaw: 2.5,
        };
        let back = Pose2::of_pose(&p.to_pose());
        assert!((back.yaw - p.yaw).abs() < 1e-12 && back.x == p.x && back.z == p.z);
        let mut bad = p.to_pose();
        bad.orientation.w = f64::NAN;
        assert!(v2xpnp_vocab::geometry::iso_of_pose(&bad).is_none());
        bad.orientation = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        };
        assert!(v2xpnp_vocab::geometry::iso_of_pose(&bad).is_none());
        let iso = v2xpnp_vocab::geometry::iso_of_pose(&p.to_pose()).unwrap();
        assert!((Pose2::model_frame(&iso).yaw - p.yaw).abs() < 1e-9);
    }
}
