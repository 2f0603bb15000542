//! The lookups of [`crate::ScenarioBag`], the one reader of scenario bags (the
//! samples of training and evaluation, and one instant for `v2xpnp render`):
//! odometry, `/tf_static`, the vector map, the metadata's agents and the message
//! nearest an instant, so that a bag reads the same way everywhere.

use std::collections::BTreeMap;
use std::path::Path;

use nalgebra::Isometry3;
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{read_points, Points, ReadOptions as CloudReadOptions};
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::VectorMap;
use v2xpnp_msgs::{cdr, RosMessage};
use v2xpnp_ros::topics;
use v2xpnp_rosbag::{BagError, BagReader, RawMessage, ReadOptions};
use v2xpnp_vocab::geometry::{iso_of_pose, iso_of_transform};
use v2xpnp_vocab::{pose_at, AgentType, PoseLookup};

use crate::{AgentMeta, DataError, Result};

/// The names of the scenario metadata records, the simulator's first.
pub const METADATA_NAMES: [&str; 2] =
    [crate::simbag::METADATA_NAME, crate::opencood::METADATA_NAME];

/// The scenario metadata: the simulator's record, else the converter's.
pub fn scenario_metadata(reader: &BagReader) -> Option<&BTreeMap<String, String>> {
    METADATA_NAMES
        .iter()
        .find_map(|n| reader.metadata_record(n))
        .map(|m| &m.entries)
}

/// Parses `name:index:kind,...` (the simulator's and the converter's `agents` entry);
/// entries without a numeric index are skipped, a missing kind follows the index.
pub fn parse_agents(entry: &str) -> Vec<AgentMeta> {
    entry
        .split(',')
        .filter_map(|a| {
            let mut parts = a.split(':');
            let name = parts.next()?.to_string();
            let index: i32 = parts.next()?.parse().ok()?;
            let kind = match parts.next() {
                Some("rsu") => AgentType::Rsu,
                Some(_) => AgentType::Cav,
                None => AgentType::of_index(i64::from(index)),
            };
            Some(AgentMeta { name, index, kind })
        })
        .collect()
}

/// Odometry of `topic` as `(header stamp, map_from_base)`, sorted by stamp; every
/// message, or those logged in `[start_ns, end_ns)`. Empty when the bag lacks the topic.
pub fn odometry(
    reader: &BagReader,
    topic: &str,
    log_window: Option<(u64, u64)>,
) -> Result<Vec<(i64, Isometry3<f64>)>> {
    if reader.topic(topic).is_none() {
        return Ok(Vec::new());
    }
    let messages = match log_window {
        Some((start, end)) => reader.messages_between::<Odometry>(topic, start, end)?,
        None => reader.messages::<Odometry>(topic)?,
    };
    let mut poses = Vec::new();
    for o in messages {
        let o = o?;
        let stamp = o.msg.header.stamp.as_nanos();
        let pose = iso_of_pose(&o.msg.pose.pose).ok_or_else(|| DataError::NotAScenario {
            path: reader.path().to_path_buf(),
            what: format!("{topic} at {stamp} ns: a non-finite value or a zero quaternion"),
        })?;
        poses.push((stamp, pose));
    }
    poses.sort_by_key(|(t, _)| *t);
    Ok(poses)
}

/// The pose at `stamp_ns` of odometry sorted by stamp, by the one lookup policy
/// (`v2xpnp_vocab::pose_at`, the nodes' too).
pub fn pose_in(poses: &[(i64, Isometry3<f64>)], stamp_ns: i64) -> Option<Isometry3<f64>> {
    match pose_at(poses.len(), |i| poses[i].0, |i| poses[i].1, stamp_ns) {
        PoseLookup::Found(pose, _) => Some(pose),
        PoseLookup::TooFar { .. } | PoseLookup::Empty => None,
    }
}

/// `/tf_static` as `(parent, child) -> parent_from_child` (the last message wins);
/// `None` where a transform is not finite or has a zero quaternion.
pub type StaticTransforms = BTreeMap<(String, String), Option<Isometry3<f64>>>;

/// The bag's [`StaticTransforms`] (empty when it has no `/tf_static`).
pub fn static_transforms(reader: &BagReader) -> Result<StaticTransforms> {
    let mut statics = BTreeMap::new();
    if reader.topic(topics::TF_STATIC).is_some() {
        for tf in reader.messages::<TFMessage>(topics::TF_STATIC)? {
            for t in tf?.msg.transforms {
                let iso = iso_of_transform(&t.transform);
                statics.insert((t.header.frame_id, t.child_frame_id), iso);
            }
        }
    }
    Ok(statics)
}

/// The error of a static transform that is not finite or has a zero quaternion.
pub fn bad_static_transform(path: &Path, parent: &str, child: &str) -> DataError {
    DataError::NotAScenario {
        path: path.to_path_buf(),
        what: format!("/tf_static {parent} -> {child}: a non-finite value or a zero quaternion"),
    }
}

/// The vector map: the last one logged at or before `at_ns`, else the first
/// (`at_ns` `None`: the first). `None` when the bag has no map.
pub fn vector_map(reader: &BagReader, at_ns: Option<u64>) -> Result<Option<VectorMap>> {
    if reader.topic(topics::MAP).is_none() {
        return Ok(None);
    }
    let mut map = None;
    for m in reader.messages::<VectorMap>(topics::MAP)? {
        let m = m?;
        match at_ns {
            None => return Ok(Some(m.msg)),
            Some(at) => {
                if map.is_none() || m.log_time_ns <= at {
                    map = Some(m.msg);
                }
            }
        }
    }
    Ok(map)
}

/// The message on `topic` logged nearest `stamp_ns`, at most `window_ns` away (the
/// earlier of two as near). `None` when there is none or the bag lacks the topic.
pub fn nearest(
    reader: &BagReader,
    topic: &str,
    stamp_ns: u64,
    window_ns: u64,
) -> Result<Option<RawMessage>> {
    if reader.topic(topic).is_none() {
        return Ok(None);
    }
    let options = ReadOptions::new()
        .topics([topic])
        .start_ns(stamp_ns.saturating_sub(window_ns))
        .end_ns(stamp_ns.saturating_add(window_ns).saturating_add(1));
    let distance = |t: u64| t.abs_diff(stamp_ns);
    let mut best: Option<RawMessage> = None;
    for raw in reader.read(&options)? {
        let raw = raw?;
        if best
            .as_ref()
            .is_none_or(|b| distance(raw.log_time_ns) < distance(b.log_time_ns))
        {
            best = Some(raw);
        }
    }
    Ok(best)
}

/// Decodes a message read from the bag at `path`.
pub fn decode<T: RosMessage>(path: &Path, raw: &RawMessage) -> Result<T> {
    cdr::decode::<T>(&raw.data).map_err(|source| {
        DataError::Bag(BagError::Decode {
            path: path.to_path_buf(),
            topic: raw.topic.to_string(),
            log_time_ns: raw.log_time_ns,
            source,
        })
    })
}

/// A cloud message's header and points (non-finite points skipped).
pub fn cloud(path: &Path, raw: &RawMessage) -> Result<(Header, Points)> {
    let cloud: PointCloud2 = decode(path, raw)?;
    let points =
        read_points(&cloud, &CloudReadOptions::default()).map_err(|source| DataError::Cloud {
            path: path.to_path_buf(),
            topic: raw.topic.to_string(),
            stamp_ns: raw.log_time_ns,
            source,
        })?;
    Ok((cloud.header, points))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    #[test]
    fn pose_interpolates_between_odometry() {
        let a = Isometry3::translation(0.0, 0.0, 0.0);
        let b = Isometry3::translation(10.0, 0.0, 0.0);
        let odom = [(0, a), (100, b)];
        assert!((pose_in(&odom, 50).unwrap().translation.x - 5.0).abs() < 1e-9);
        assert_eq!(pose_in(&odom, -5).unwrap().translation.x, 0.0);
        assert_eq!(pose_in(&odom, 500).unwrap().translation.x, 10.0);
        assert!(pose_in(&[], 0).is_none());
    }

    #[test]
    fn agents_entry_parses() {
        let agents = parse_agents("cav1:1:cav,rsu1:-1:rsu,x,cav2:2");
        let names: Vec<(&str, i32, AgentType)> = agents
            .iter()
            .map(|a| (a.name.as_str(), a.index, a.kind))
            .collect();
        assert_eq!(
            names,
            [
                ("cav1", 1, AgentType::Cav),
                ("rsu1", -1, AgentType::Rsu),
                ("cav2", 2, AgentType::Cav)
            ]
        );
    }
}
