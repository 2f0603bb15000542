//! Samples for training and evaluation, read from scenario bags (`v2xpnp simulate` or
//! `v2xpnp convert opencood`).
//!
//! A sample is one 2 Hz step `t` of a scenario: for every agent its last
//! `history_frames` sweeps at the step period (oldest first; `None` where the bag has
//! none), each with its `map_from_lidar` pose from the agent's own odometry and
//! `/tf_static`; the ground-truth objects at `t` with their future centres over the
//! prediction horizon; and, once per scenario, the vector map. No tch here: the model
//! crate turns samples into tensors.
//!
//! ```no_run
//! use v2xpnp_data::{SampleConfig, ScenarioBag};
//! let bag = ScenarioBag::open("bags/sample_vc.mcap".as_ref())?;
//! for sample in bag.samples(&SampleConfig::default())? {
//!     let sample = sample?;
//!     println!("{} ns: {} objects", sample.stamp_ns, sample.objects.len());
//! }
//! # Ok::<(), v2xpnp_data::DataError>(())
//! ```
//!
//! Writing them too: [`simbag`] turns a simulated scenario into the messages of such a
//! bag (what `v2xpnp simulate` writes), [`opencood`] converts between bags and the
//! OpenCOOD / V2X-Real dataset layout (`v2xpnp convert opencood`, `--format opencood`),
//! [`lanelet2`] reads Lanelet2 maps (Autoware's OSM XML) into the vector map and
//! [`mapfile`] loads a map from such a file or a bag and writes map bags
//! (`v2xpnp map import`).
//! Must not depend on: tch, any transport, the command line.

pub mod lanelet2;
pub mod mapfile;
pub mod opencood;
pub mod read;
pub mod simbag;

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use v2xpnp_msgs::pointcloud::Points;
use v2xpnp_msgs::v2xpnp_msgs::{GroundTruth, VectorMap};
use v2xpnp_ros::topics;
use v2xpnp_rosbag::BagReader;
use v2xpnp_vocab::AgentType;

/// Errors reading samples.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// The bag cannot be read.
    #[error(transparent)]
    Bag(#[from] v2xpnp_rosbag::BagError),
    /// A cloud does not decode.
    #[error("{path}: cloud on {topic} at {stamp_ns} ns: {source}")]
    Cloud {
        /// The bag.
        path: PathBuf,
        /// Its topic.
        topic: String,
        /// Its log time.
        stamp_ns: u64,
        /// Why.
        source: v2xpnp_msgs::pointcloud::PointCloudError,
    },
    /// The bag lacks what a scenario needs.
    #[error("{path}: {what}")]
    NotAScenario {
        /// The bag.
        path: PathBuf,
        /// What is missing.
        what: String,
    },
}

/// `Result` of this crate.
pub type Result<T> = std::result::Result<T, DataError>;

/// One agent of a scenario.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AgentMeta {
    /// Name, e.g. `cav1`.
    pub name: String,
    /// V2X-Real id: >= 0 CAV, < 0 RSU.
    pub index: i32,
    /// CAV or roadside unit.
    pub kind: AgentType,
}

/// One sweep of one agent.
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    /// Stamp of the sweep.
    pub stamp_ns: u64,
    /// Pose of `<agent>/lidar` in `map` (the agent's own, noisy, localization).
    pub map_from_lidar: Isometry3<f64>,
    /// Pose of the agent's `base_link` in `map` at `stamp_ns` (its odometry).
    pub map_from_base: Isometry3<f64>,
    /// Points in `<agent>/lidar` (m).
    pub xyz_m: Vec<[f32; 3]>,
    /// Intensity per point (zeros when the cloud has none).
    pub intensity: Vec<f32>,
}

/// One ground-truth object at the sample's step, with its future.
#[derive(Debug, Clone, PartialEq)]
pub struct GtObject {
    /// Track id, consistent across agents and time.
    pub id: u32,
    /// `GroundTruthObject` class code.
    pub class: u8,
    /// Box centre in `map` (m).
    pub center_m: [f64; 3],
    /// Length, width, height (m).
    pub size_m: [f64; 3],
    /// Heading in `map` (rad).
    pub yaw_rad: f64,
    /// Velocity in `map` (m/s).
    pub velocity_mps: [f64; 3],
    /// Never moves.
    pub is_static: bool,
    /// Agents that see it.
    pub seen_by: Vec<String>,
    /// The agent whose body this is, if any.
    pub agent_id: String,
    /// Future centres in `map` (x, y) at `t + k * future_period` for k = 1..=steps.
    pub future_xy_m: Vec<[f64; 2]>,
    /// Whether each future step is known.
    pub future_valid: Vec<bool>,
}

/// One step of a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The step's stamp (the newest sweep's).
    pub stamp_ns: u64,
    /// `history[agent][k]`: sweeps at `t - (T - 1 - k) * step`, oldest first.
    pub history: Vec<Vec<Option<Sweep>>>,
    /// Ground truth at `t`.
    pub objects: Vec<GtObject>,
}

/// How samples are cut from a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleConfig {
    /// Seconds between steps and between history frames (0.5: 2 Hz).
    pub step_secs: f64,
    /// Sweeps of history with the current one (5).
    pub history_frames: usize,
    /// Future steps of the ground truth (6).
    pub future_steps: usize,
    /// Seconds between future steps (0.5).
    pub future_period_secs: f64,
    /// Skip steps before a full history exists.
    pub require_full_history: bool,
}

impl Default for SampleConfig {
    fn default() -> Self {
        Self {
            step_secs: 0.5,
            history_frames: 5,
            future_steps: 6,
            future_period_secs: 0.5,
            require_full_history: true,
        }
    }
}

/// One agent's cloud placed in `map` ([`ScenarioBag::cloud_near`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedCloud {
    /// Its log time.
    pub log_time_ns: u64,
    /// Its header stamp.
    pub stamp_ns: i64,
    /// Its header frame.
    pub frame_id: String,
    /// Points in `frame_id` (m).
    pub points: Points,
    /// Pose of `frame_id` in `map`: the identity for a cloud in `map`, else the
    /// agent's odometry at the header stamp (the one lookup policy) composed with
    /// `/tf_static` `<agent>/base_link` -> `frame_id`. `None` without odometry then.
    pub map_from_cloud: Option<Isometry3<f64>>,
    /// Whether the frame is known: `map`, the agent's `base_link` or the child of a
    /// `/tf_static` transform from it. An unknown frame is placed as if it were
    /// `base_link`.
    pub frame_known: bool,
}

/// A scenario bag with everything but the clouds loaded.
#[derive(Debug)]
pub struct ScenarioBag {
    path: PathBuf,
    reader: BagReader,
    /// The agents, in the bag metadata's order.
    pub agents: Vec<AgentMeta>,
    /// Index of the ego in `agents`.
    pub ego: usize,
    /// The vector map, if the bag has one (the first logged).
    pub map: Option<VectorMap>,
    metadata: BTreeMap<String, String>,
    statics: read::StaticTransforms,
    base_from_lidar: Vec<Isometry3<f64>>,
    odometry: Vec<Vec<(i64, Isometry3<f64>)>>,
    ground_truth: BTreeMap<u64, GroundTruth>,
    cloud_stamps: Vec<u64>,
}

/// `/<agent>/lidar/points`.
pub fn lidar_topic(agent: &str) -> String {
    topics::agent_topic(agent, topics::LIDAR_POINTS)
}

/// `/<agent>/localization/odometry`.
pub fn odometry_topic(agent: &str) -> String {
    topics::agent_topic(agent, topics::ODOMETRY)
}

impl ScenarioBag {
    /// Opens a bag and loads its agents, map, poses and ground truth. Every agent
    /// must have odometry and the ego clouds (what samples need).
    pub fn open(path: &Path) -> Result<Self> {
        Self::load(path, true)
    }

    /// Opens a bag to look at it rather than cut samples from it (`v2xpnp render`):
    /// as [`ScenarioBag::open`], but an agent without an odometry topic has no
    /// poses, and the ego need not have clouds ([`ScenarioBag::cloud_stamps`] is
    /// then empty).
    pub fn open_tolerant(path: &Path) -> Result<Self> {
        Self::load(path, false)
    }

    fn load(path: &Path, strict: bool) -> Result<Self> {
        let reader = BagReader::open(path)?;
        let not = |what: String| DataError::NotAScenario {
            path: path.to_path_buf(),
            what,
        };
        let meta = read::scenario_metadata(&reader)
            .cloned()
            .unwrap_or_default();
        let mut agents = meta
            .get("agents")
            .map(|a| read::parse_agents(a))
            .unwrap_or_default();
        if agents.is_empty() {
            // Fall back to the cloud topics: /<agent>/lidar/points.
            for t in reader.topics() {
                if let Some(name) = topics::agent_of(&t.name, topics::LIDAR_POINTS) {
                    let kind = AgentType::guess(name, None);
                    let index = match kind {
                        AgentType::Rsu => -1 - agents.len() as i32,
                        AgentType::Cav => agents.len() as i32,
                    };
                    agents.push(AgentMeta {
                        name: name.to_string(),
                        index,
                        kind,
                    });
                }
            }
        }
        if agents.is_empty() {
            return Err(not(
                "no agents: no scenario metadata and no clouds (no /<agent>/lidar/points topic)"
                    .into(),
            ));
        }
        let ego = meta
            .get("ego")
            .and_then(|e| agents.iter().position(|a| &a.name == e))
            .unwrap_or(0);

        let map = read::vector_map(&reader, None)?;
        let statics = read::static_transforms(&reader)?;
        let mut base_from_lidar = Vec::with_capacity(agents.len());
        for a in &agents {
            let pair = (format!("{}/base_link", a.name), format!("{}/lidar", a.name));
            base_from_lidar.push(match statics.get(&pair) {
                None => Isometry3::identity(),
                Some(Some(iso)) => *iso,
                Some(None) => return Err(read::bad_static_transform(path, &pair.0, &pair.1)),
            });
        }
        let mut odometry = Vec::with_capacity(agents.len());
        for a in &agents {
            let topic = odometry_topic(&a.name);
            if strict && reader.topic(&topic).is_none() {
                return Err(not(format!("no {topic}")));
            }
            // Empty without the topic.
            odometry.push(read::odometry(&reader, &topic, None)?);
        }
        let mut ground_truth = BTreeMap::new();
        if reader.topic(topics::GROUND_TRUTH).is_some() {
            for g in reader.messages::<GroundTruth>(topics::GROUND_TRUTH)? {
                let g = g?;
                ground_truth.insert(g.msg.header.stamp.as_nanos().max(0) as u64, g.msg);
            }
        }
        let ego_topic = lidar_topic(&agents[ego].name);
        let cloud_stamps = if reader.topic(&ego_topic).is_some() {
            // From the message indexes: the clouds themselves are read per sample.
            reader.log_times(&ego_topic)?
        } else if strict {
            return Err(not(format!("no {ego_topic} for the ego")));
        } else {
            Vec::new()
        };
        Ok(Self {
            path: path.to_path_buf(),
            reader,
            agents,
            ego,
            map,
            metadata: meta,
            statics,
            base_from_lidar,
            odometry,
            ground_truth,
            cloud_stamps,
        })
    }

    /// The bag's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The ego's sweep stamps.
    pub fn cloud_stamps(&self) -> &[u64] {
        &self.cloud_stamps
    }

    /// The scenario metadata (the simulator's record, else the converter's; empty
    /// without one): `agents`, `ego`, and the simulator's `preset` and `seed`.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Log times of the bag's first and last messages (`None`: no messages).
    pub fn time_bounds(&self) -> Option<(u64, u64)> {
        self.reader.time_bounds()
    }

    /// Log times of the first and last sweeps of all agents (`None`: no sweeps).
    pub fn sweep_bounds(&self) -> Result<Option<(u64, u64)>> {
        let mut bounds: Option<(u64, u64)> = None;
        for a in &self.agents {
            let topic = lidar_topic(&a.name);
            if self.reader.topic(&topic).is_none() {
                continue;
            }
            let times = self.reader.log_times(&topic)?;
            if let (Some(&first), Some(&last)) = (times.first(), times.last()) {
                bounds = Some(bounds.map_or((first, last), |(f, l)| (f.min(first), l.max(last))));
            }
        }
        Ok(bounds)
    }

    /// The vector map in force at log time `stamp_ns`: the last logged at or before
    /// it, else the first ([`ScenarioBag::map`] when the bag has one map message).
    pub fn map_at(&self, stamp_ns: u64) -> Result<Option<VectorMap>> {
        match self.reader.topic(topics::MAP) {
            Some(t) if t.message_count > 1 => read::vector_map(&self.reader, Some(stamp_ns)),
            _ => Ok(self.map.clone()),
        }
    }

    /// Whether the bag has a ground-truth topic.
    pub fn has_ground_truth(&self) -> bool {
        self.reader.topic(topics::GROUND_TRUTH).is_some()
    }

    /// The ground truth logged nearest `stamp_ns`, at most `window_ns` away (the
    /// earlier of two as near; by log time, like [`ScenarioBag::cloud_near`]).
    pub fn ground_truth_near(&self, stamp_ns: u64, window_ns: u64) -> Result<Option<GroundTruth>> {
        match read::nearest(&self.reader, topics::GROUND_TRUTH, stamp_ns, window_ns)? {
            Some(raw) => Ok(Some(read::decode(&self.path, &raw)?)),
            None => Ok(None),
        }
    }

    /// The cloud of `agent` logged nearest `stamp_ns`, at most `window_ns` away (the
    /// earlier of two as near), in its header frame with that frame's pose in `map`.
    /// A `/tf_static` transform of the frame that is not finite is an error.
    pub fn cloud_near(
        &self,
        agent: usize,
        stamp_ns: u64,
        window_ns: u64,
    ) -> Result<Option<PlacedCloud>> {
        let name = &self.agents[agent].name;
        let Some(raw) = read::nearest(&self.reader, &lidar_topic(name), stamp_ns, window_ns)?
        else {
            return Ok(None);
        };
        let (header, points) = read::cloud(&self.path, &raw)?;
        let stamp = header.stamp.as_nanos();
        let frame = header.frame_id;
        let (map_from_cloud, frame_known) = if frame == "map" {
            (Some(Isometry3::identity()), true)
        } else {
            let base = format!("{name}/base_link");
            let (base_from_cloud, known) = match self.statics.get(&(base.clone(), frame.clone())) {
                Some(Some(t)) => (*t, true),
                Some(None) => return Err(read::bad_static_transform(&self.path, &base, &frame)),
                None => (Isometry3::identity(), frame == base),
            };
            let map_from_base = read::pose_in(&self.odometry[agent], stamp);
            (map_from_base.map(|m| m * base_from_cloud), known)
        };
        Ok(Some(PlacedCloud {
            log_time_ns: raw.log_time_ns,
            stamp_ns: stamp,
            frame_id: frame,
            points,
            map_from_cloud,
            frame_known,
        }))
    }

    /// The pose of `agent`'s lidar in `map` at `stamp_ns` (its odometry by the one
    /// lookup policy, `v2xpnp_vocab::POSE_TOLERANCE_NS`).
    pub fn map_from_lidar(&self, agent: usize, stamp_ns: u64) -> Option<Isometry3<f64>> {
        Some(self.map_from_base(agent, stamp_ns)? * self.base_from_lidar[agent])
    }

    /// The pose of `agent`'s `base_link` in `map` at `stamp_ns` (its odometry by
    /// the one lookup policy, `v2xpnp_vocab::POSE_TOLERANCE_NS`).
    pub fn map_from_base(&self, agent: usize, stamp_ns: u64) -> Option<Isometry3<f64>> {
        read::pose_in(self.odometry.get(agent)?, stamp_ns as i64)
    }

    /// Stamps of the steps `samples` yields.
    pub fn step_stamps(&self, cfg: &SampleConfig) -> Vec<u64> {
        let Some(&first) = self.cloud_stamps.first() else {
            return Vec::new();
        };
        let step_ns = (cfg.step_secs * 1e9).round() as u64;
        let history_ns = step_ns * (cfg.history_frames.saturating_sub(1)) as u64;
        let start = if cfg.require_full_history {
            first + history_ns
        } else {
            first
        };
        let mut out = Vec::new();
        let mut t = start;
        while let Some(&s) = self
            .cloud_stamps
            .iter()
            .find(|&&s| s.abs_diff(t) <= 5_000_000)
        {
            out.push(s);
            t += step_ns;
        }
        out
    }

    /// Ground truth at `stamp_ns` with futures.
    pub fn objects_at(&self, stamp_ns: u64, cfg: &SampleConfig) -> Vec<GtObject> {
        let Some(gt) = self.ground_truth.get(&stamp_ns) else {
            return Vec::new();
        };
        let period_ns = (cfg.future_period_secs * 1e9).round() as u64;
        let futures: Vec<HashMap<u32, [f64; 2]>> = (1..=cfg.future_steps as u64)
            .map(|k| {
                self.ground_truth
                    .get(&(stamp_ns + k * period_ns))
                    .map(|g| {
                        g.objects
                            .iter()
                            .map(|o| (o.id, [o.pose.position.x, o.pose.position.y]))
                            .collect()
                    })
                    .unwrap_or_default()
            })
            .collect();
        gt.objects
            .iter()
            .map(|o| {
                let fut: Vec<Option<[f64; 2]>> =
                    futures.iter().map(|f| f.get(&o.id).copied()).collect();
                GtObject {
                    id: o.id,
                    class: o.object_class,
                    center_m: [o.pose.position.x, o.pose.position.y, o.pose.position.z],
                    size_m: [o.dimensions.x, o.dimensions.y, o.dimensions.z],
                    yaw_rad: o.pose.orientation.yaw(),
                    velocity_mps: [o.velocity.x, o.velocity.y, o.velocity.z],
                    is_static: o.is_static,
                    seen_by: o.seen_by.clone(),
                    agent_id: o.agent_id.clone(),
                    future_valid: fut.iter().map(Option::is_some).collect(),
                    future_xy_m: fut
                        .iter()
                        .map(|f| f.unwrap_or([f64::NAN, f64::NAN]))
                        .collect(),
                }
            })
            .collect()
    }

    /// Every step's sample, in time order. Clouds are decoded only at history stamps.
    pub fn samples(&self, cfg: &SampleConfig) -> Result<Vec<Result<Sample>>> {
        let steps = self.step_stamps(cfg);
        let step_ns = (cfg.step_secs * 1e9).round() as i64;
        Ok(steps
            .iter()
            .map(|&t| {
                let mut history = Vec::with_capacity(self.agents.len());
                for a in 0..self.agents.len() {
                    let mut frames = Vec::with_capacity(cfg.history_frames);
                    for k in (0..cfg.history_frames as i64).rev() {
                        let stamp = t as i64 - k * step_ns;
                        frames.push(if stamp < 0 {
                            None
                        } else {
                            self.sweep(a, stamp as u64)?
                        });
                    }
                    history.push(frames);
                }
                Ok(Sample {
                    stamp_ns: t,
                    history,
                    objects: self.objects_at(t, cfg),
                })
            })
            .collect())
    }

    /// The sweep of `agent` within 5 ms of `stamp_ns`, if any.
    pub fn sweep(&self, agent: usize, stamp_ns: u64) -> Result<Option<Sweep>> {
        let topic = lidar_topic(&self.agents[agent].name);
        let Some(raw) = read::nearest(&self.reader, &topic, stamp_ns, 5_000_000)? else {
            return Ok(None);
        };
        let (_, points) = read::cloud(&self.path, &raw)?;
        let Some(map_from_base) = self.map_from_base(agent, raw.log_time_ns) else {
            return Ok(None);
        };
        let map_from_lidar = map_from_base * self.base_from_lidar[agent];
        let n = points.xyz_m.len();
        Ok(Some(Sweep {
            stamp_ns: raw.log_time_ns,
            map_from_lidar,
            map_from_base,
            intensity: points.intensity.unwrap_or_else(|| vec![0.0; n]),
            xyz_m: points.xyz_m,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use v2xpnp_msgs::builtin_interfaces::Time;
    use v2xpnp_msgs::geometry_msgs::{Pose, Quaternion, Transform, TransformStamped, Vector3};
    use v2xpnp_msgs::nav_msgs::Odometry;
    use v2xpnp_msgs::pointcloud::write_points;
    use v2xpnp_msgs::sensor_msgs::PointCloud2;
    use v2xpnp_msgs::std_msgs::Header;
    use v2xpnp_msgs::tf2_msgs::TFMessage;
    use v2xpnp_msgs::v2xpnp_msgs::GroundTruthObject;
    use v2xpnp_ros::Qos;
    use v2xpnp_rosbag::{BagWriter, WriterOptions};

    const T0: u64 = 1_700_000_000_000_000_000;
    const DT: u64 = 100_000_000;

    fn stamp(ns: u64) -> Time {
        Time::from_nanos(ns as i64)
    }

    fn cloud(t: u64, frame: &str, xyz: [f32; 3]) -> PointCloud2 {
        write_points(&Points::from_xyz(vec![xyz]), Header::new(stamp(t), frame)).unwrap()
    }

    fn map(t: u64, id: &str) -> VectorMap {
        VectorMap {
            header: Header::new(stamp(t), "map"),
            map_id: id.into(),
            polylines: Vec::new(),
        }
    }

    /// cav1 at (10, 0) with its lidar 1 m ahead; rsu1 without odometry, a cloud in
    /// `map` at T0 and one in a frame without `/tf_static` at T0 + DT; two maps
    /// (T0, T0 + 2 DT); ground truth at T0, T0 + DT, T0 + 2 DT with object id = frame.
    fn write_instant_bag(path: &Path) {
        let mut bag = BagWriter::create_file(path, WriterOptions::default()).unwrap();
        bag.add_topic::<TFMessage>(topics::TF_STATIC, &Qos::transient_local())
            .unwrap();
        bag.add_topic::<VectorMap>(topics::MAP, &Qos::transient_local())
            .unwrap();
        bag.add_topic::<GroundTruth>(topics::GROUND_TRUTH, &Qos::reliable(10))
            .unwrap();
        bag.add_topic::<Odometry>(&odometry_topic("cav1"), &Qos::default())
            .unwrap();
        for a in ["cav1", "rsu1"] {
            bag.add_topic::<PointCloud2>(&lidar_topic(a), &Qos::sensor_data())
                .unwrap();
        }
        let tf = TransformStamped {
            header: Header::new(stamp(T0), "cav1/base_link"),
            child_frame_id: "cav1/lidar".into(),
            transform: Transform {
                translation: Vector3 {
                    x: 1.0,
                    y: 0.0,
                    z: 0.0,
                },
                rotation: Quaternion::default(),
            },
        };
        bag.write(
            topics::TF_STATIC,
            T0,
            &TFMessage {
                transforms: vec![tf],
            },
        )
        .unwrap();
        bag.write(topics::MAP, T0, &map(T0, "first")).unwrap();
        bag.write(topics::MAP, T0 + 2 * DT, &map(T0 + 2 * DT, "second"))
            .unwrap();
        for f in 0..3 {
            let t = T0 + f * DT;
            let gt = GroundTruth {
                header: Header::new(stamp(t), "map"),
                objects: vec![GroundTruthObject {
                    id: f as u32,
                    ..GroundTruthObject::default()
                }],
            };
            bag.write(topics::GROUND_TRUTH, t, &gt).unwrap();
            let mut odom = Odometry {
                header: Header::new(stamp(t), "map"),
                ..Odometry::default()
            };
            odom.pose.pose = Pose::from_xyz_yaw(10.0, 0.0, 0.0, 0.0);
            bag.write(&odometry_topic("cav1"), t, &odom).unwrap();
            bag.write(
                &lidar_topic("cav1"),
                t,
                &cloud(t, "cav1/lidar", [1.0, 0.0, 0.0]),
            )
            .unwrap();
        }
        bag.write(&lidar_topic("rsu1"), T0, &cloud(T0, "map", [3.0, 4.0, 0.0]))
            .unwrap();
        bag.write(
            &lidar_topic("rsu1"),
            T0 + DT,
            &cloud(T0 + DT, "rsu1/other", [0.0, 0.0, 0.0]),
        )
        .unwrap();
        bag.write_metadata(
            simbag::METADATA_NAME,
            [
                ("ego".to_string(), "cav1".to_string()),
                ("agents".to_string(), "cav1:1:cav,rsu1:-1:rsu".to_string()),
                ("preset".to_string(), "test".to_string()),
            ]
            .into(),
        )
        .unwrap();
        bag.finish().unwrap();
    }

    #[test]
    fn one_instant_reads_clouds_ground_truth_and_maps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("instant.mcap");
        write_instant_bag(&path);

        // Samples need every agent's odometry; looking at one instant does not.
        let err = ScenarioBag::open(&path).unwrap_err().to_string();
        assert!(err.contains("no /rsu1/localization/odometry"), "{err}");
        let bag = ScenarioBag::open_tolerant(&path).unwrap();
        let names: Vec<&str> = bag.agents.iter().map(|a| a.name.as_str()).collect();
        assert_eq!(names, ["cav1", "rsu1"]);
        assert_eq!(bag.agents[bag.ego].name, "cav1");
        assert_eq!(
            bag.metadata().get("preset").map(String::as_str),
            Some("test")
        );
        assert_eq!(bag.time_bounds(), Some((T0, T0 + 2 * DT)));
        assert_eq!(bag.sweep_bounds().unwrap(), Some((T0, T0 + 2 * DT)));
        assert!(bag.map_from_base(1, T0).is_none());

        // cav1's point 1 m ahead of its lidar, 1 m ahead of base_link at (10, 0).
        let c = bag
            .cloud_near(0, T0 + DT + 30_000_000, 1_000_000_000)
            .unwrap()
            .unwrap();
        assert_eq!((c.log_time_ns, c.stamp_ns), (T0 + DT, (T0 + DT) as i64));
        assert!(c.frame_known);
        let p = c.map_from_cloud.unwrap() * nalgebra::Point3::new(1.0, 0.0, 0.0);
        assert!(
            (p - nalgebra::Point3::new(12.0, 0.0, 0.0)).norm() < 1e-9,
            "{p}"
        );
        // In `map`: no odometry needed. In an unknown frame: placed as base_link,
        // which rsu1 has no pose for.
        let c = bag.cloud_near(1, T0, 10_000_000).unwrap().unwrap();
        assert!(c.frame_known && c.map_from_cloud == Some(Isometry3::identity()));
        let c = bag.cloud_near(1, T0 + DT, 10_000_000).unwrap().unwrap();
        assert_eq!(c.frame_id, "rsu1/other");
        assert!(!c.frame_known && c.map_from_cloud.is_none());
        assert!(bag
            .cloud_near(1, T0 + 2 * DT, 10_000_000)
            .unwrap()
            .is_none());

        // Ground truth: the nearest within the window, the earlier of two as near.
        let id = |t: u64, w: u64| {
            bag.ground_truth_near(t, w)
                .unwrap()
                .map(|g| g.objects[0].id)
        };
        assert_eq!(id(T0 + DT + 40_000_000, 1_000_000_000), Some(1));
        assert_eq!(id(T0 + DT / 2, 1_000_000_000), Some(0));
        assert_eq!(id(T0 + 40 * DT, 1_000_000_000), None);
        assert_eq!(id(T0 + 2 * DT + 150_000_000, 100_000_000), None);
        assert!(bag.has_ground_truth());

        // Maps: the last logged at or before the instant, else the first.
        let map_id = |t: u64| bag.map_at(t).unwrap().map(|m| m.map_id);
        assert_eq!(bag.map.as_ref().map(|m| m.map_id.as_str()), Some("first"));
        assert_eq!(map_id(T0 - 1).as_deref(), Some("first"));
        assert_eq!(map_id(T0 + DT).as_deref(), Some("first"));
        assert_eq!(map_id(T0 + 2 * DT).as_deref(), Some("second"));
    }

    #[test]
    fn agents_without_metadata_come_from_the_cloud_topics() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bare.mcap");
        let mut bag = BagWriter::create_file(&path, WriterOptions::default()).unwrap();
        for a in ["infra_1", "cav2"] {
            bag.add_topic::<PointCloud2>(&lidar_topic(a), &Qos::sensor_data())
                .unwrap();
            bag.write(&lidar_topic(a), T0, &cloud(T0, "map", [0.0; 3]))
                .unwrap();
        }
        bag.finish().unwrap();
        let bag = ScenarioBag::open_tolerant(&path).unwrap();
        let agents: Vec<(&str, i32, AgentType)> = bag
            .agents
            .iter()
            .map(|a| (a.name.as_str(), a.index, a.kind))
            .collect();
        // In topic order; the kind from the vocabulary's guess (V2X-Real's infra).
        assert_eq!(
            agents,
            [("cav2", 0, AgentType::Cav), ("infra_1", -2, AgentType::Rsu)]
        );
        assert!(bag.metadata().is_empty());
        let err = ScenarioBag::open(&path).unwrap_err().to_string();
        assert!(err.contains("no /cav2/localization/odometry"), "{err}");
    }

    #[test]
    fn samples_of_a_simulated_bag_have_history_poses_and_futures() {
        let dir = tempfile::tempdir().unwrap();
        let bag = dir.path().join("vc.mcap");
        // What `v2xpnp simulate --preset vc --seed 2 --duration-secs 3 --beams 16
        // --azimuth-resolution-deg 1.0` writes.
        let mut cfg = v2xpnp_sim::ScenarioConfig::preset(v2xpnp_sim::Preset::Vc);
        cfg.seed = 2;
        cfg.duration_secs = 3.0;
        for lidar in [&mut cfg.cav_lidar, &mut cfg.rsu_lidar] {
            lidar.beams = 16;
            lidar.azimuth_resolution_deg = 1.0;
        }
        let scenario = v2xpnp_sim::Scenario::new(cfg).unwrap();
        let mut writer =
            v2xpnp_rosbag::BagWriter::create_file(&bag, v2xpnp_rosbag::WriterOptions::default())
                .unwrap();
        simbag::write_scenario(&scenario, "vc", &mut writer, &mut |_| {}).unwrap();
        writer.finish().unwrap();
        let scenario = ScenarioBag::open(&bag).unwrap();
        assert_eq!(scenario.agents.len(), 4);
        assert_eq!(scenario.agents[scenario.ego].name, "cav1");
        assert!(scenario
            .agents
            .iter()
            .any(|a| a.kind == AgentType::Rsu && a.index < 0));
        assert!(scenario
            .map
            .as_ref()
            .is_some_and(|m| !m.polylines.is_empty()));
        let cfg = SampleConfig::default();
        // 3 s of sweeps at 2 Hz with 2 s of history: steps at 2.0 and 2.5 s.
        let steps = scenario.step_stamps(&cfg);
        assert_eq!(steps.len(), 2, "{steps:?}");
        let samples: Vec<Sample> = scenario
            .samples(&cfg)
            .unwrap()
            .into_iter()
            .map(|s| s.unwrap())
            .collect();
        let s = &samples[0];
        assert_eq!(s.history.len(), 4);
        for agent in &s.history {
            assert_eq!(agent.len(), 5);
            let stamps: Vec<u64> = agent.iter().map(|f| f.as_ref().unwrap().stamp_ns).collect();
            assert!(
                stamps.windows(2).all(|w| w[1] - w[0] == 500_000_000),
                "{stamps:?}"
            );
            assert_eq!(*stamps.last().unwrap(), s.stamp_ns);
            assert!(agent.iter().all(|f| !f.as_ref().unwrap().xyz_m.is_empty()));
        }
        // Futures: ground truth runs 3 s past the last sweep, so all 6 steps are known
        // for objects that stay in the scene.
        let moving = s.objects.iter().filter(|o| !o.is_static).count();
        assert!(moving > 0);
        let full = s
            .objects
            .iter()
            .filter(|o| o.future_valid.iter().all(|&v| v))
            .count();
        assert!(
            full * 10 >= s.objects.len() * 8,
            "{full} of {}",
            s.objects.len()
        );
        // A moving object's future moves.
        let o = s
            .objects
            .iter()
            .find(|o| {
                !o.is_static
                    && o.future_valid.iter().all(|&v| v)
                    && o.velocity_mps[0].hypot(o.velocity_mps[1]) > 2.0
            })
            .unwrap();
        let last = o.future_xy_m[5];
        assert!((last[0] - o.center_m[0]).hypot(last[1] - o.center_m[1]) > 3.0);
    }
}
