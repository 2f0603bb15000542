//! A simulated scenario written in the dataset layout (`v2xpnp simulate --format
//! opencood`): `DIR/<scenario>/<agent id>/<timestamp>.yaml` and `.pcd` (or `.bin`)
//! for every frame and agent. See the [module docs](super) for the keys.
//!
//! - `lidar_pose` is the agent's *estimated* `map_from_lidar` (its localization, with
//!   the simulator's noise), the pose a bag's odometry and `/tf_static` give; the
//!   cloud is the sweep in `<agent>/lidar`, cast from the true pose.
//! - `true_ego_pos` is the true `map_from_base_link`; `ego_speed` its speed.
//! - `vehicles` holds the objects the agent sees (at least the simulator's point
//!   threshold on them), never its own body, in `map`: `location` is the box centre,
//!   `center` is 0, `extent` half sizes.
//! - Annotation ids are the simulator's track ids ([`IdMode::Global`], what
//!   OpenCOOD's loaders expect when they deduplicate boxes across agents by id), or
//!   per-agent numbers ([`IdMode::PerAgent`]: each agent numbers the objects it sees
//!   0, 1, 2, ... in order of first sight, as independent annotators would), which
//!   leaves the converter's id merging all the work.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use v2xpnp_sim::{frame_visibility, Frame, OcclusionStats, Scenario};

use super::label::{FrameLabelOut, VehicleOut};
use super::pcd::{encode_bin, encode_pcd_binary};
use super::{angles_of_rotation, isometry_to_pose, obj_type_name, timestamp_stem, CloudFormat};
use super::{io, OpencoodError};
use crate::simbag::SimSummary;

/// Annotation ids in the written yaml files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum IdMode {
    /// The simulator's track ids, the same for every agent.
    Global,
    /// Each agent's own numbering, in order of first sight.
    PerAgent,
}

/// How [`write_dataset`] writes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriteOptions {
    /// Name of the scenario directory.
    pub scenario_name: String,
    /// Cloud files.
    pub cloud: CloudFormat,
    /// Annotation ids.
    pub ids: IdMode,
}

/// The scenario directory [`write_dataset`] writes under `root`.
pub fn scenario_dir(root: &Path, opts: &WriteOptions) -> PathBuf {
    root.join(&opts.scenario_name)
}

/// Simulates every frame of `scenario` and writes it under `root` (the scenario
/// directory must not exist), calling `progress` after each frame. Frames are cast
/// on a second thread while the previous one is written.
pub fn write_dataset(
    scenario: &Scenario,
    root: &Path,
    opts: &WriteOptions,
    progress: &mut dyn FnMut(usize),
) -> Result<SimSummary, OpencoodError> {
    let agents = scenario.agents();
    let dir = scenario_dir(root, opts);
    if dir.exists() {
        return Err(OpencoodError::Io {
            path: dir,
            action: "create the scenario directory",
            source: std::io::ErrorKind::AlreadyExists.into(),
        });
    }
    let agent_dirs: Vec<PathBuf> = agents.iter().map(|a| dir.join(a.id.to_string())).collect();
    for d in &agent_dirs {
        std::fs::create_dir_all(d).map_err(io(d, "create the agent directory"))?;
    }

    let ego = scenario.ego();
    let mut occlusion = OcclusionStats::default();
    let mut objects_total = 0usize;
    let mut points_total = vec![0usize; agents.len()];
    let mut local_ids: Vec<HashMap<u32, u32>> = vec![HashMap::new(); agents.len()];
    let frame_count = scenario.frame_count();

    std::thread::scope(|s| -> Result<(), OpencoodError> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Frame, v2xpnp_sim::SimError>>(1);
        s.spawn(move || {
            for i in 0..frame_count {
                if tx.send(scenario.frame(i)).is_err() {
                    break;
                }
            }
        });
        for received in rx {
            let frame = received?;
            occlusion.add(&frame_visibility(&frame, ego));
            objects_total += frame.objects.len();
            let stem = timestamp_stem(frame.index);
            for af in &frame.agents {
                let a = af.agent;
                points_total[a] += af.cloud.len();
                let label = agent_label(&frame, a, opts.ids, &mut local_ids[a]);
                let yaml_path = agent_dirs[a].join(format!("{stem}.yaml"));
                let text = serde_norway::to_string(&label).map_err(|e| OpencoodError::Yaml {
                    path: yaml_path.clone(),
                    message: e.to_string(),
                })?;
                std::fs::write(&yaml_path, text).map_err(io(&yaml_path, "write"))?;
                let cloud_path = agent_dirs[a].join(format!("{stem}.{}", opts.cloud.extension()));
                let bytes = match opts.cloud {
                    CloudFormat::Pcd => encode_pcd_binary(&af.cloud.xyz_m, &af.cloud.intensity),
                    CloudFormat::Bin => encode_bin(&af.cloud.xyz_m, &af.cloud.intensity),
                };
                std::fs::write(&cloud_path, bytes).map_err(io(&cloud_path, "write"))?;
            }
            progress(frame.index);
        }
        Ok(())
    })?;

    let frames = occlusion.frames;
    Ok(SimSummary {
        frames,
        mean_objects: objects_total as f64 / frames.max(1) as f64,
        mean_points: points_total
            .iter()
            .map(|&p| p as f64 / frames.max(1) as f64)
            .collect(),
        occlusion,
    })
}

/// The yaml of agent `agent` (an index) at `frame`.
pub fn agent_label(
    frame: &Frame,
    agent: usize,
    ids: IdMode,
    local_ids: &mut HashMap<u32, u32>,
) -> FrameLabelOut {
    let af = &frame.agents[agent];
    let mut vehicles = std::collections::BTreeMap::new();
    for (i, o) in frame.objects.iter().enumerate() {
        if !af.sees.get(i).copied().unwrap_or(false) || o.agent == Some(af.agent) {
            continue;
        }
        let id = match ids {
            IdMode::Global => o.id,
            IdMode::PerAgent => {
                let next = local_ids.len() as u32;
                *local_ids.entry(o.id).or_insert(next)
            }
        };
        let c = o.center_m;
        let h = o.size_m / 2.0;
        vehicles.insert(
            id,
            VehicleOut {
                location: [c.x, c.y, c.z],
                center: [0.0; 3],
                extent: [h.x, h.y, h.z],
                angle: angles_of_rotation(&o.rotation()),
                obj_type: obj_type_name(o.class),
                speed: o.speed_mps() * 3.6,
            },
        );
    }
    FrameLabelOut {
        lidar_pose: isometry_to_pose(&af.est_lidar_pose),
        ego_speed: af.pose.twist.linear_mps.norm() * 3.6,
        true_ego_pos: isometry_to_pose(&af.pose.true_pose),
        vehicles,
    }
}
