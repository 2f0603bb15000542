//! A scenario of the dataset layout read into a bag with the simulator's topics
//! (`v2xpnp convert opencood DIR --out FILE.mcap`).
//!
//! # What is read
//!
//! `DIR` is a scenario directory (its subdirectories are agents named by integer
//! id) or a directory of scenarios (a split); with several scenarios, one is chosen
//! by name. In an agent directory, `<digits>.yaml` files are frames and
//! `<digits>.pcd` / `<digits>.bin` their clouds; other files (camera images,
//! `*_additional.yaml`, ...) are ignored, and so are subdirectories of the scenario
//! that hold no yaml files (a map folder, ...). Every problem is an error naming the
//! file: see [`OpencoodError`].
//!
//! # What is written
//!
//! | topic | from |
//! |---|---|
//! | `/clock` | every frame |
//! | `/tf_static` | once: `<agent>/base_link` -> `<agent>/lidar`, identity (the dataset gives only the LiDAR pose, so `base_link` is the LiDAR) |
//! | `/tf` | every frame: `map` -> `<agent>/base_link` = `lidar_pose` |
//! | `/<agent>/localization/odometry` | `lidar_pose`; twist: `ego_speed` forward (or the finite difference of positions without it), yaw rate by finite difference |
//! | `/<agent>/lidar/points` | the cloud, frame `<agent>/lidar`, fields x, y, z (+ intensity) |
//! | `/ground_truth/objects` | every frame: the merged objects ([`super::merge`]) |
//!
//! Frame `k` of the scenario (the `k`-th timestamp of all agents' yaml files by
//! integer value) is stamped `start_stamp_ns + k * frame_period_ns`. Ground truth:
//! one object per connected component and frame, `seen_by` the agents that annotated
//! it, `seen_points` the points of that agent's cloud inside its own box, and
//! `agent_id` a CAV's name when the object's box holds that CAV's LiDAR (its body).
//! The metadata record [`super::METADATA_NAME`] holds the agent mapping
//! (`name:id:kind`), the ego (the first agent in bag order: the CAV with the lowest
//! id, else the RSU with the lowest |id|; OpenCOOD's `vc` mode also puts CAVs first),
//! the options and the counts.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use v2xpnp_msgs::geometry_msgs::{
    PoseWithCovariance, TransformStamped, Twist, TwistWithCovariance, Vector3 as RosVector3,
};
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{write_points, Points};
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{GroundTruth, GroundTruthObject};
use v2xpnp_rosbag::BagWriter;

use super::label::{read_label, FrameLabel};
use super::merge::{merge, Annotation, MergeOptions, Merged};
use super::pcd::{decode_bin, decode_pcd, Cloud};
use super::{agent_names, io, is_cav_id, parse_obj_type, pose_to_isometry, OpencoodError};
use v2xpnp_ros::topics;
use v2xpnp_vocab::geometry::{pose_of_iso, transform_of_iso};

use crate::simbag::{
    add_topics_for, base_frame, class_code, lidar_frame, stamp, vector3, MAP_FRAME,
};
use crate::{lidar_topic, odometry_topic};

/// Which cloud file of a frame to read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum CloudChoice {
    /// `.pcd` when present, else `.bin`.
    #[default]
    Auto,
    /// `.pcd` only.
    Pcd,
    /// `.bin` only.
    Bin,
}

/// Parameters of the conversion.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvertOptions {
    /// Stamp of the first frame, ns since the epoch.
    pub start_stamp_ns: u64,
    /// Time between frames, ns (10 Hz: 100 ms).
    pub frame_period_ns: u64,
    /// Cloud files to read.
    pub cloud: CloudChoice,
    /// Id merging (its `frame_period_secs` is set from `frame_period_ns`).
    pub merge: MergeOptions,
}

impl Default for ConvertOptions {
    fn default() -> Self {
        Self {
            start_stamp_ns: v2xpnp_sim::DEFAULT_START_STAMP_NS,
            frame_period_ns: v2xpnp_sim::FRAME_PERIOD_NS,
            cloud: CloudChoice::Auto,
            merge: MergeOptions::default(),
        }
    }
}

/// The files of one frame of one agent.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FrameFiles {
    /// `<stem>.yaml`.
    pub yaml: Option<PathBuf>,
    /// `<stem>.pcd`.
    pub pcd: Option<PathBuf>,
    /// `<stem>.bin`.
    pub bin: Option<PathBuf>,
}

/// One agent directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AgentDir {
    /// V2X-Real id (the directory's name).
    pub id: i32,
    /// Bag name (`cav1`, `rsu2`, ...).
    pub name: String,
    /// The directory.
    pub dir: PathBuf,
    /// Its frame files by timestamp value.
    pub frames: BTreeMap<u64, FrameFiles>,
}

/// A scenario directory, listed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScenarioFiles {
    /// The scenario directory.
    pub dir: PathBuf,
    /// Its name.
    pub name: String,
    /// Agents: CAVs by increasing id, then RSUs by increasing |id|.
    pub agents: Vec<AgentDir>,
    /// Timestamps of the scenario's frames (union over agents' yaml files), increasing.
    pub timestamps: Vec<u64>,
}

/// Named entries of a directory.
type Entries = Vec<(String, PathBuf)>;

/// Subdirectories and files of `dir`, each sorted by name.
fn list(dir: &Path) -> Result<(Entries, Entries), OpencoodError> {
    let mut dirs = Vec::new();
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir, "list the directory"))? {
        let entry = entry.map_err(io(dir, "list the directory"))?;
        let path = entry.path();
        let name = entry.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            dirs.push((name, path));
        } else {
            files.push((name, path));
        }
    }
    dirs.sort();
    files.sort();
    Ok((dirs, files))
}

fn holds_yaml(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries
            .flatten()
            .any(|e| e.path().extension().is_some_and(|x| x == "yaml"))
    })
}

fn looks_like_scenario(dir: &Path) -> bool {
    list(dir).is_ok_and(|(dirs, _)| {
        dirs.iter()
            .any(|(name, path)| name.parse::<i32>().is_ok() || holds_yaml(path))
    })
}

/// Finds the scenario directory of `dir` (itself, or the one scenario under it, or
/// `scenario` under it) and lists its agents and frames.
pub fn scan(dir: &Path, scenario: Option<&str>) -> Result<ScenarioFiles, OpencoodError> {
    if !dir.is_dir() {
        return Err(OpencoodError::NotADataset {
            path: dir.to_path_buf(),
            reason: "not a directory".into(),
        });
    }
    let scenario_dir = match scenario {
        Some(name) => {
            let d = dir.join(name);
            if !d.is_dir() {
                return Err(OpencoodError::NotADataset {
                    path: dir.to_path_buf(),
                    reason: format!("has no scenario directory `{name}`"),
                });
            }
            d
        }
        None if looks_like_scenario(dir) => dir.to_path_buf(),
        None => {
            let (dirs, _) = list(dir)?;
            let scenarios: Vec<&(String, PathBuf)> = dirs
                .iter()
                .filter(|(_, p)| looks_like_scenario(p))
                .collect();
            match scenarios.as_slice() {
                [] => {
                    return Err(OpencoodError::NotADataset {
                        path: dir.to_path_buf(),
                        reason: "no agent directories (named by integer V2X-Real ids) and no \
                                 scenario directories holding them: nothing to convert"
                            .into(),
                    })
                }
                [(_, one)] => one.clone(),
                many => {
                    let names: Vec<&str> = many.iter().map(|(n, _)| n.as_str()).collect();
                    return Err(OpencoodError::NotADataset {
                        path: dir.to_path_buf(),
                        reason: format!(
                            "holds {} scenarios ({}): choose one with --scenario",
                            names.len(),
                            names.join(", ")
                        ),
                    });
                }
            }
        }
    };
    let scenario_name = scenario_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "scenario".into());

    let (dirs, _) = list(&scenario_dir)?;
    let mut agents: Vec<AgentDir> = Vec::new();
    for (name, path) in dirs {
        let Ok(id) = name.parse::<i32>() else {
            if holds_yaml(&path) {
                return Err(OpencoodError::AgentDirName { path, name });
            }
            tracing::debug!("{}: not an agent directory, ignored", path.display());
            continue;
        };
        if let Some(other) = agents.iter().find(|a| a.id == id) {
            return Err(OpencoodError::DuplicateAgent {
                path: scenario_dir.clone(),
                first: other
                    .dir
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                second: name,
            });
        }
        agents.push(AgentDir {
            id,
            name: String::new(),
            frames: scan_agent(&path)?,
            dir: path,
        });
    }
    if agents.is_empty() {
        return Err(OpencoodError::NotADataset {
            path: scenario_dir,
            reason: "no agent directories (named by integer V2X-Real ids)".into(),
        });
    }
    let ids: Vec<i32> = agents.iter().map(|a| a.id).collect();
    for (a, name) in agents.iter_mut().zip(agent_names(&ids)) {
        a.name = name;
    }
    agents.sort_by_key(|a| (!is_cav_id(a.id), a.id.unsigned_abs()));

    let mut timestamps: Vec<u64> = agents
        .iter()
        .flat_map(|a| {
            a.frames
                .iter()
                .filter(|(_, f)| f.yaml.is_some())
                .map(|(t, _)| *t)
        })
        .collect();
    timestamps.sort_unstable();
    timestamps.dedup();
    for a in &agents {
        if !a.frames.values().any(|f| f.yaml.is_some()) {
            return Err(OpencoodError::NotADataset {
                path: a.dir.clone(),
                reason: "agent directory without <timestamp>.yaml files".into(),
            });
        }
    }
    Ok(ScenarioFiles {
        dir: scenario_dir,
        name: scenario_name,
        agents,
        timestamps,
    })
}

fn scan_agent(dir: &Path) -> Result<BTreeMap<u64, FrameFiles>, OpencoodError> {
    let (_, files) = list(dir)?;
    let mut frames: BTreeMap<u64, FrameFiles> = BTreeMap::new();
    let mut names: HashMap<(u64, String), String> = HashMap::new();
    for (name, path) in files {
        let Some((stem, ext)) = name.rsplit_once('.') else {
            continue;
        };
        if !matches!(ext, "yaml" | "pcd" | "bin") {
            continue;
        }
        if stem.is_empty() || !stem.bytes().all(|b| b.is_ascii_digit()) {
            tracing::debug!("{}: not a <timestamp>.{ext} file, ignored", path.display());
            continue;
        }
        let Ok(t) = stem.parse::<u64>() else { continue };
        if let Some(first) = names.insert((t, ext.to_string()), name.clone()) {
            return Err(OpencoodError::DuplicateTimestamp {
                path: dir.to_path_buf(),
                first,
                second: name,
            });
        }
        let entry = frames.entry(t).or_default();
        match ext {
            "yaml" => entry.yaml = Some(path),
            "pcd" => entry.pcd = Some(path),
            _ => entry.bin = Some(path),
        }
    }
    Ok(frames)
}

/// One agent at one frame, ready to write.
#[derive(Debug, Clone)]
pub struct AgentFrameInput {
    /// The yaml file.
    pub yaml: PathBuf,
    /// The cloud file chosen.
    pub cloud: PathBuf,
    /// Its contents.
    pub label: FrameLabel,
    /// `map_from_lidar`.
    pub map_from_lidar: Isometry3<f64>,
    /// Indices into [`Loaded::annotations`] of its boxes.
    pub annotations: Vec<usize>,
}

/// A scenario with every yaml read and ids merged; clouds are read when written.
#[derive(Debug, Clone)]
pub struct Loaded {
    /// The files.
    pub files: ScenarioFiles,
    /// `[agent][frame]`, where the agent has that frame.
    pub frames: Vec<Vec<Option<AgentFrameInput>>>,
    /// Every box of every agent and frame.
    pub annotations: Vec<Annotation>,
    /// The merged objects.
    pub merged: Merged,
    /// Boxes skipped because their `obj_type` is none of the ten classes, by name.
    pub skipped_types: BTreeMap<String, usize>,
    /// Cloud files without a yaml file (ignored).
    pub clouds_without_yaml: usize,
}

/// Scans `dir`, reads every yaml file and merges the ids. Reads no cloud, but checks
/// that every yaml file has one.
pub fn load(
    dir: &Path,
    scenario: Option<&str>,
    opts: &ConvertOptions,
) -> Result<Loaded, OpencoodError> {
    let files = scan(dir, scenario)?;
    let frame_of: HashMap<u64, usize> = files
        .timestamps
        .iter()
        .enumerate()
        .map(|(k, t)| (*t, k))
        .collect();
    let frame_count = files.timestamps.len();
    let mut frames: Vec<Vec<Option<AgentFrameInput>>> = Vec::with_capacity(files.agents.len());
    let mut annotations = Vec::new();
    let mut skipped_types: BTreeMap<String, usize> = BTreeMap::new();
    let mut clouds_without_yaml = 0;
    for (ai, agent) in files.agents.iter().enumerate() {
        let mut row: Vec<Option<AgentFrameInput>> = vec![None; frame_count];
        for (t, f) in &agent.frames {
            let Some(yaml) = &f.yaml else {
                clouds_without_yaml += 1;
                tracing::warn!(
                    "{}: timestamp {t} has a cloud but no yaml file; skipped",
                    agent.dir.display()
                );
                continue;
            };
            let cloud = match opts.cloud {
                CloudChoice::Auto => f.pcd.clone().or_else(|| f.bin.clone()),
                CloudChoice::Pcd => f.pcd.clone(),
                CloudChoice::Bin => f.bin.clone(),
            };
            let Some(cloud) = cloud else {
                let stem = yaml
                    .file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_default();
                let looked_for = match opts.cloud {
                    CloudChoice::Auto => vec![format!("{stem}.pcd"), format!("{stem}.bin")],
                    CloudChoice::Pcd => vec![format!("{stem}.pcd")],
                    CloudChoice::Bin => vec![format!("{stem}.bin")],
                };
                return Err(OpencoodError::MissingCloud {
                    yaml: yaml.clone(),
                    looked_for,
                });
            };
            let label = read_label(yaml)?;
            let k = frame_of[t];
            let mut mine = Vec::with_capacity(label.objects.len());
            for o in &label.objects {
                let Some(class) = parse_obj_type(&o.obj_type) else {
                    *skipped_types.entry(o.obj_type.clone()).or_default() += 1;
                    continue;
                };
                let (roll, pitch, yaw) = o.rotation().euler_angles();
                mine.push(annotations.len());
                annotations.push(Annotation {
                    agent: ai,
                    frame: k,
                    label_id: o.id.clone(),
                    center_m: o.box_center_m(),
                    size_m: o.size_m(),
                    rpy_rad: [roll, pitch, yaw],
                    class,
                });
            }
            row[k] = Some(AgentFrameInput {
                yaml: yaml.clone(),
                cloud,
                map_from_lidar: pose_to_isometry(&label.lidar_pose),
                label,
                annotations: mine,
            });
        }
        frames.push(row);
    }
    for (name, count) in &skipped_types {
        tracing::warn!("{count} boxes of obj_type `{name}` (none of the ten classes) skipped");
    }
    let mut merge_opts = opts.merge.clone();
    merge_opts.frame_period_secs = opts.frame_period_ns as f64 * 1e-9;
    let merged = merge(&annotations, frame_count, &merge_opts);
    Ok(Loaded {
        files,
        frames,
        annotations,
        merged,
        skipped_types,
        clouds_without_yaml,
    })
}

/// Reads a cloud file by its extension.
pub fn read_cloud(path: &Path) -> Result<Cloud, OpencoodError> {
    let bytes = std::fs::read(path).map_err(io(path, "read"))?;
    let decoded = if path.extension().is_some_and(|e| e == "bin") {
        decode_bin(&bytes)
    } else {
        decode_pcd(&bytes)
    };
    decoded.map_err(|problem| OpencoodError::Cloud {
        path: path.to_path_buf(),
        problem,
    })
}

/// What [`write_bag`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvertSummary {
    /// Scenario name.
    pub scenario: String,
    /// `(name, id)` of each agent, in bag order.
    pub agents: Vec<(String, i32)>,
    /// Frames.
    pub frames: usize,
    /// Clouds written.
    pub clouds: usize,
    /// Points written.
    pub points: usize,
    /// Boxes read (of the ten classes).
    pub annotations: usize,
    /// Objects with ids (connected components).
    pub objects: usize,
    /// Ground-truth objects written, summed over frames.
    pub ground_truth_boxes: usize,
    /// Of those, seen by two agents or more.
    pub shared_boxes: usize,
    /// Boxes skipped for their class.
    pub skipped_boxes: usize,
}

/// Counts the points of `cloud` (in the lidar frame) inside each box (in `map`).
fn points_in_boxes(
    cloud: &Cloud,
    map_from_lidar: &Isometry3<f64>,
    boxes: &[&Annotation],
) -> Vec<u32> {
    let mut counts = vec![0u32; boxes.len()];
    if boxes.is_empty() || cloud.xyz_m.is_empty() {
        return counts;
    }
    // each box in the lidar frame, with the square around its circumcircle
    struct Probe {
        box_from_lidar: Isometry3<f64>,
        half: Vector3<f64>,
        lo: [f64; 2],
        hi: [f64; 2],
    }
    let probes: Vec<Probe> = boxes
        .iter()
        .map(|ann| {
            let map_from_box =
                Isometry3::from_parts(ann.center_m.coords.into(), rotation_of_rpy(&ann.rpy_rad));
            let c = map_from_lidar.inverse_transform_point(&ann.center_m);
            let half = ann.size_m / 2.0;
            let r = half.norm();
            Probe {
                box_from_lidar: map_from_box.inverse() * map_from_lidar,
                half,
                lo: [c.x - r, c.y - r],
                hi: [c.x + r, c.y + r],
            }
        })
        .collect();
    // a dense grid over the boxes' extent; points outside it are in no box
    let lo = probes.iter().fold([f64::INFINITY; 2], |a, p| {
        [a[0].min(p.lo[0]), a[1].min(p.lo[1])]
    });
    let hi = probes.iter().fold([f64::NEG_INFINITY; 2], |a, p| {
        [a[0].max(p.hi[0]), a[1].max(p.hi[1])]
    });
    if !(lo[0].is_finite() && lo[1].is_finite() && hi[0].is_finite() && hi[1].is_finite()) {
        return counts;
    }
    let mut cell_m = 2.0_f64;
    while ((hi[0] - lo[0]) / cell_m) * ((hi[1] - lo[1]) / cell_m) > 1e6 {
        cell_m *= 2.0;
    }
    let nx = ((hi[0] - lo[0]) / cell_m).floor() as usize + 1;
    let ny = ((hi[1] - lo[1]) / cell_m).floor() as usize + 1;
    let cell_of = |x: f64, y: f64| -> Option<usize> {
        let (u, v) = ((x - lo[0]) / cell_m, (y - lo[1]) / cell_m);
        (u >= 0.0 && v >= 0.0 && (u as usize) < nx && (v as usize) < ny)
            .then(|| u as usize * ny + v as usize)
    };
    // counting sort of the point indices by cell
    let mut start = vec![0u32; nx * ny + 1];
    let cells: Vec<u32> = cloud
        .xyz_m
        .iter()
        .map(|p| {
            cell_of(f64::from(p[0]), f64::from(p[1])).map_or(u32::MAX, |c| {
                start[c + 1] += 1;
                c as u32
            })
        })
        .collect();
    for c in 0..nx * ny {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut sorted = vec![0u32; start[nx * ny] as usize];
    for (i, &c) in cells.iter().enumerate() {
        if c != u32::MAX {
            sorted[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
    }
    for (b, probe) in probes.iter().enumerate() {
        let u0 = (((probe.lo[0] - lo[0]) / cell_m).floor().max(0.0) as usize).min(nx - 1);
        let u1 = (((probe.hi[0] - lo[0]) / cell_m).floor().max(0.0) as usize).min(nx - 1);
        let v0 = (((probe.lo[1] - lo[1]) / cell_m).floor().max(0.0) as usize).min(ny - 1);
        let v1 = (((probe.hi[1] - lo[1]) / cell_m).floor().max(0.0) as usize).min(ny - 1);
        for u in u0..=u1 {
            let (a, z) = (start[u * ny + v0] as usize, start[u * ny + v1 + 1] as usize);
            for &i in &sorted[a..z] {
                let p = cloud.xyz_m[i as usize];
                let q = probe.box_from_lidar
                    * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                let h = &probe.half;
                if q.x.abs() <= h.x && q.y.abs() <= h.y && q.z.abs() <= h.z {
                    counts[b] += 1;
                }
            }
        }
    }
    counts
}

fn rotation_of_rpy(rpy: &[f64; 3]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2])
}

/// Twist of agent `ai` at frame `k` in its own frame: forward speed from
/// `ego_speed` (or the finite difference of positions), yaw rate by finite
/// difference of the neighbouring frames it has.
fn twist_of(loaded: &Loaded, ai: usize, k: usize, dt: f64) -> Twist {
    let row = &loaded.frames[ai];
    let Some(here) = &row[k] else {
        return Twist::default();
    };
    let prev = (0..k).rev().find_map(|j| row[j].as_ref().map(|f| (j, f)));
    let next = (k + 1..row.len()).find_map(|j| row[j].as_ref().map(|f| (j, f)));
    let (a, b) = match (prev, next) {
        (Some(p), Some(n)) => (p, n),
        (Some(p), None) => (p, (k, here)),
        (None, Some(n)) => ((k, here), n),
        (None, None) => return Twist::default(),
    };
    let span = (b.0 - a.0) as f64 * dt;
    let (mut linear, mut yaw_rate) = (Vector3::zeros(), 0.0);
    if span > 0.0 {
        let v_map =
            (b.1.map_from_lidar.translation.vector - a.1.map_from_lidar.translation.vector) / span;
        linear = here.map_from_lidar.rotation.inverse() * v_map;
        let (_, _, ya) = a.1.map_from_lidar.rotation.euler_angles();
        let (_, _, yb) = b.1.map_from_lidar.rotation.euler_angles();
        let d = (yb - ya + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        yaw_rate = d / span;
    }
    if let Some(kmh) = here.label.ego_speed_kmh {
        linear = Vector3::new(kmh / 3.6, 0.0, 0.0);
    }
    Twist {
        linear: vector3(&linear),
        angular: RosVector3 {
            x: 0.0,
            y: 0.0,
            z: yaw_rate,
        },
    }
}

/// Writes `loaded` to `writer` (topics declared here), reading the clouds frame by
/// frame; `progress(frame, frames)` after each frame.
pub fn write_bag(
    loaded: &Loaded,
    opts: &ConvertOptions,
    writer: &mut BagWriter,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<ConvertSummary, OpencoodError> {
    let agents = &loaded.files.agents;
    let names: Vec<&str> = agents.iter().map(|a| a.name.as_str()).collect();
    add_topics_for(writer, &names, false)?;
    let frame_count = loaded.files.timestamps.len();
    let stamp_of = |k: usize| opts.start_stamp_ns + k as u64 * opts.frame_period_ns;
    let dt = opts.frame_period_ns as f64 * 1e-9;

    let t0 = stamp_of(0);
    let tf_static = TFMessage {
        transforms: agents
            .iter()
            .map(|a| TransformStamped {
                header: Header::new(stamp(t0), base_frame(&a.name)),
                child_frame_id: lidar_frame(&a.name),
                transform: transform_of_iso(&Isometry3::identity()),
            })
            .collect(),
    };
    writer.write(topics::TF_STATIC, t0, &tf_static)?;

    let mut summary = ConvertSummary {
        scenario: loaded.files.name.clone(),
        agents: agents.iter().map(|a| (a.name.clone(), a.id)).collect(),
        frames: frame_count,
        clouds: 0,
        points: 0,
        annotations: loaded.annotations.len(),
        objects: loaded.merged.stats.components,
        ground_truth_boxes: 0,
        shared_boxes: 0,
        skipped_boxes: loaded.skipped_types.values().sum(),
    };

    // Clouds are read, counted and encoded on a second thread while the previous
    // frame is written.
    std::thread::scope(|s| -> Result<(), OpencoodError> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<FrameClouds, OpencoodError>>(1);
        s.spawn(move || {
            for k in 0..frame_count {
                let prepared = prepare_frame(loaded, k, stamp_of(k));
                let failed = prepared.is_err();
                if tx.send(prepared).is_err() || failed {
                    break;
                }
            }
        });
        for (k, received) in rx.into_iter().enumerate() {
            let FrameClouds { mut clouds, inside } = received?;
            write_frame(
                loaded,
                k,
                stamp_of(k),
                dt,
                &mut clouds,
                &inside,
                writer,
                &mut summary,
            )?;
            progress(k, frame_count);
        }
        Ok(())
    })?;
    writer.write_metadata(super::METADATA_NAME, metadata(loaded, opts, &summary))?;
    Ok(summary)
}

/// One frame's clouds, encoded, and the points each annotation's box holds.
struct FrameClouds {
    /// Per agent: the cloud message and its point count.
    clouds: Vec<Option<(PointCloud2, usize)>>,
    /// Points of the annotating agent's cloud in each annotation's box.
    inside: HashMap<usize, u32>,
}

fn prepare_frame(loaded: &Loaded, k: usize, t: u64) -> Result<FrameClouds, OpencoodError> {
    let mut clouds = Vec::with_capacity(loaded.files.agents.len());
    let mut inside: HashMap<usize, u32> = HashMap::new();
    for (row, agent) in loaded.frames.iter().zip(&loaded.files.agents) {
        let Some(f) = &row[k] else {
            clouds.push(None);
            continue;
        };
        let cloud = read_cloud(&f.cloud)?;
        let boxes: Vec<&Annotation> = f
            .annotations
            .iter()
            .map(|&i| &loaded.annotations[i])
            .collect();
        let counts = points_in_boxes(&cloud, &f.map_from_lidar, &boxes);
        for (i, n) in f.annotations.iter().zip(counts) {
            inside.insert(*i, n);
        }
        let n = cloud.xyz_m.len();
        let points = Points {
            xyz_m: cloud.xyz_m,
            intensity: cloud.intensity,
            ring: None,
            time_offset_secs: None,
        };
        let pc = write_points(&points, Header::new(stamp(t), lidar_frame(&agent.name))).map_err(
            |source| OpencoodError::Points {
                path: f.cloud.clone(),
                source,
            },
        )?;
        clouds.push(Some((pc, n)));
    }
    Ok(FrameClouds { clouds, inside })
}

/// Writes the messages of frame `k` at `t`.
#[allow(clippy::too_many_arguments)] // reason: the loop body of write_bag, split out
fn write_frame(
    loaded: &Loaded,
    k: usize,
    t: u64,
    dt: f64,
    clouds: &mut [Option<(PointCloud2, usize)>],
    inside: &HashMap<usize, u32>,
    writer: &mut BagWriter,
    summary: &mut ConvertSummary,
) -> Result<(), OpencoodError> {
    let agents = &loaded.files.agents;
    writer.write(topics::CLOCK, t, &Clock { clock: stamp(t) })?;

    let objects: Vec<GroundTruthObject> = loaded.merged.frames[k]
        .iter()
        .map(|o| {
            let seen_points = o
                .seen_by
                .iter()
                .map(|&a| {
                    o.members
                        .iter()
                        .filter(|&&m| loaded.annotations[m].agent == a)
                        .map(|m| inside.get(m).copied().unwrap_or(0))
                        .sum()
                })
                .collect();
            let body = agents.iter().enumerate().find(|(ai, a)| {
                is_cav_id(a.id)
                    && loaded.frames[*ai][k].as_ref().is_some_and(|f| {
                        let p = f.map_from_lidar.translation.vector;
                        o.bev().contains([p.x, p.y])
                    })
            });
            GroundTruthObject {
                id: o.id,
                object_class: class_code(o.class),
                pose: pose_of_iso(&Isometry3::from_parts(
                    o.center_m.coords.into(),
                    rotation_of_rpy(&o.rpy_rad),
                )),
                dimensions: vector3(&o.size_m),
                velocity: vector3(&o.velocity_mps),
                is_static: o.is_static,
                seen_by: o.seen_by.iter().map(|&a| agents[a].name.clone()).collect(),
                seen_points,
                agent_id: body.map(|(_, a)| a.name.clone()).unwrap_or_default(),
            }
        })
        .collect();
    summary.ground_truth_boxes += objects.len();
    summary.shared_boxes += objects.iter().filter(|o| o.seen_by.len() >= 2).count();
    writer.write(
        topics::GROUND_TRUTH,
        t,
        &GroundTruth {
            header: Header::new(stamp(t), MAP_FRAME),
            objects,
        },
    )?;

    let mut tf = TFMessage::default();
    for (ai, a) in agents.iter().enumerate() {
        if let Some(f) = &loaded.frames[ai][k] {
            tf.transforms.push(TransformStamped {
                header: Header::new(stamp(t), MAP_FRAME),
                child_frame_id: base_frame(&a.name),
                transform: transform_of_iso(&f.map_from_lidar),
            });
        }
    }
    writer.write(topics::TF, t, &tf)?;

    for (ai, a) in agents.iter().enumerate() {
        let (Some(f), Some((pc, n))) = (&loaded.frames[ai][k], clouds[ai].take()) else {
            continue;
        };
        let odom = Odometry {
            header: Header::new(stamp(t), MAP_FRAME),
            child_frame_id: base_frame(&a.name),
            pose: PoseWithCovariance {
                pose: pose_of_iso(&f.map_from_lidar),
                covariance: [0.0; 36],
            },
            twist: TwistWithCovariance {
                twist: twist_of(loaded, ai, k, dt),
                covariance: [0.0; 36],
            },
        };
        writer.write(&odometry_topic(&a.name), t, &odom)?;
        summary.clouds += 1;
        summary.points += n;
        writer.write(&lidar_topic(&a.name), t, &pc)?;
    }
    Ok(())
}

fn metadata(
    loaded: &Loaded,
    opts: &ConvertOptions,
    s: &ConvertSummary,
) -> BTreeMap<String, String> {
    let agents = &loaded.files.agents;
    let mapping = agents
        .iter()
        .map(|a| {
            format!(
                "{}:{}:{}",
                a.name,
                a.id,
                if is_cav_id(a.id) { "cav" } else { "rsu" }
            )
        })
        .collect::<Vec<_>>()
        .join(",");
    let ego = agents.first().map(|a| a.name.clone()).unwrap_or_default();
    let stats = &loaded.merged.stats;
    let mut m = BTreeMap::new();
    m.insert("source".into(), loaded.files.dir.display().to_string());
    m.insert("scenario".into(), loaded.files.name.clone());
    m.insert("agents".into(), mapping);
    m.insert(
        "agent_naming".into(),
        "id >= 0: cav1, cav2, ... by increasing id; id < 0: rsu1, rsu2, ... by increasing |id|"
            .into(),
    );
    m.insert("ego".into(), ego);
    m.insert("frames".into(), s.frames.to_string());
    m.insert(
        "timestamps".into(),
        match (
            loaded.files.timestamps.first(),
            loaded.files.timestamps.last(),
        ) {
            (Some(a), Some(b)) => format!("{a}..{b}"),
            _ => String::new(),
        },
    );
    m.insert("start_stamp_ns".into(), opts.start_stamp_ns.to_string());
    m.insert("frame_period_ns".into(), opts.frame_period_ns.to_string());
    m.insert(
        "iou_threshold".into(),
        format!("{}", opts.merge.iou_threshold),
    );
    m.insert(
        "max_gap_frames".into(),
        opts.merge
            .max_gap_frames
            .map_or_else(|| "any".into(), |g| g.to_string()),
    );
    m.insert("annotations".into(), stats.annotations.to_string());
    m.insert("objects".into(), stats.components.to_string());
    m.insert("time_links".into(), stats.time_links.to_string());
    m.insert("agent_links".into(), stats.agent_links.to_string());
    m.insert(
        "same_agent_conflicts".into(),
        stats.same_agent_conflicts.to_string(),
    );
    m.insert(
        "skipped_obj_types".into(),
        loaded
            .skipped_types
            .iter()
            .map(|(k, v)| format!("{k}:{v}"))
            .collect::<Vec<_>>()
            .join(","),
    );
    m.insert(
        "clouds_without_yaml".into(),
        loaded.clouds_without_yaml.to_string(),
    );
    m.insert(
        "generator".into(),
        format!("v2xpnp-cli {}", env!("CARGO_PKG_VERSION")),
    );
    m
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use nalgebra::Translation3;
    use v2xpnp_sim::ObjectClass;

    use super::*;

    #[test]
    fn points_in_boxes_agrees_with_brute_force() {
        let map_from_lidar = Isometry3::from_parts(
            Translation3::new(5.0, -3.0, 1.9),
            UnitQuaternion::from_euler_angles(0.02, -0.01, 0.7),
        );
        let boxes: Vec<Annotation> = [(8.0, 2.0, 0.3), (-20.0, 15.0, 2.0), (40.0, -1.0, -1.2)]
            .iter()
            .enumerate()
            .map(|(i, &(x, y, yaw))| Annotation {
                agent: 0,
                frame: 0,
                label_id: i.to_string(),
                center_m: Point3::new(x, y, 0.8),
                size_m: Vector3::new(4.5, 1.9, 1.6),
                rpy_rad: [0.01, 0.02, yaw],
                class: ObjectClass::Car,
            })
            .collect();
        // a grid of points in the lidar frame
        let mut xyz_m = Vec::new();
        for i in -120..120 {
            for j in -60..60 {
                for k in -4..2 {
                    xyz_m.push([i as f32 * 0.37, j as f32 * 0.41, k as f32 * 0.45]);
                }
            }
        }
        let cloud = Cloud {
            xyz_m,
            intensity: None,
            skipped_non_finite: 0,
        };
        let refs: Vec<&Annotation> = boxes.iter().collect();
        let fast = points_in_boxes(&cloud, &map_from_lidar, &refs);
        let slow: Vec<u32> = boxes
            .iter()
            .map(|b| {
                let map_from_box =
                    Isometry3::from_parts(b.center_m.coords.into(), rotation_of_rpy(&b.rpy_rad));
                let h = b.size_m / 2.0;
                cloud
                    .xyz_m
                    .iter()
                    .filter(|p| {
                        let q = map_from_box.inverse()
                            * (map_from_lidar
                                * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])));
                        q.x.abs() <= h.x && q.y.abs() <= h.y && q.z.abs() <= h.z
                    })
                    .count() as u32
            })
            .collect();
        assert_eq!(fast, slow);
        assert!(slow[0] > 50 && slow[2] > 50, "{slow:?}");
        assert_eq!(slow[1], 0, "the second box lies outside the points");
    }
}
