//! The scenario: world, traffic, agents, and frames with LiDAR sweeps.

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use v2xpnp_vocab::AgentType;

use crate::config::{AgentPlacement, LidarConfig, ScenarioConfig, FRAME_PERIOD_NS, FRAME_RATE_HZ};
use crate::lidar::{cast_all, Beams, LidarCloud, SensorScene, Target, NO_OBJECT};
use crate::map::VectorMap;
use crate::objects::ObjectState;
use crate::rng::{key, tag, Rng};
use crate::terrain::Terrain;
use crate::traffic::{simulate, TrafficOutput};
use crate::world::{Building, World};
use crate::SimError;

/// Static description of an agent.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentSpec {
    /// Name (`cav1`, `rsu2`, ...); frames are `<name>/base_link` and `<name>/lidar`.
    pub name: String,
    /// V2X-Real id: >= 0 CAV, < 0 RSU.
    pub id: i32,
    /// CAV or RSU.
    pub kind: AgentType,
    /// For a CAV, the ground-truth object id of its own body.
    pub object_id: Option<u32>,
    /// `base_from_lidar`: the LiDAR mount. The base frame sits on the ground under the
    /// vehicle's box centre (x forward) or at the foot of the RSU pole (x towards the
    /// junction centre).
    pub base_from_lidar: Isometry3<f64>,
    /// The LiDAR model.
    pub lidar: LidarConfig,
}

/// Velocity of an agent's base frame, expressed in that frame (as in nav_msgs/Odometry).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Twist {
    /// Linear velocity (m/s).
    pub linear_mps: Vector3<f64>,
    /// Angular velocity (rad/s).
    pub angular_radps: Vector3<f64>,
}

/// Pose of an agent at a frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgentPose {
    /// True `map_from_base`.
    pub true_pose: Isometry3<f64>,
    /// Estimated (noisy) `map_from_base`, what its localization reports.
    pub est_pose: Isometry3<f64>,
    /// True twist in the base frame.
    pub twist: Twist,
}

/// One agent's data at one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct AgentFrame {
    /// Index into [`Scenario::agents`].
    pub agent: usize,
    /// True and estimated poses and twist.
    pub pose: AgentPose,
    /// True `map_from_lidar` (where the sweep was cast from).
    pub true_lidar_pose: Isometry3<f64>,
    /// Estimated `map_from_lidar` (`est_pose * base_from_lidar`).
    pub est_lidar_pose: Isometry3<f64>,
    /// The sweep in `<agent>/lidar`.
    pub cloud: LidarCloud,
    /// Points of this sweep on each object, parallel to [`Frame::objects`].
    pub points_on_object: Vec<u32>,
    /// `points_on_object[i] >= min_points_seen`, parallel to [`Frame::objects`].
    pub sees: Vec<bool>,
}

/// Everything at one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Frame number, 0-based, 10 Hz.
    pub index: usize,
    /// Stamp of the frame (ns since the Unix epoch); sweeps start at this stamp.
    pub stamp_ns: u64,
    /// Ground truth of every object in the world (not only those in range), sorted by
    /// id; includes the CAV bodies (see [`ObjectState::agent`]).
    pub objects: Vec<ObjectState>,
    /// One entry per agent, in [`Scenario::agents`] order.
    pub agents: Vec<AgentFrame>,
}

impl Frame {
    /// Indices of the agents that see object `object_index`.
    pub fn seen_by(&self, object_index: usize) -> impl Iterator<Item = usize> + '_ {
        self.agents
            .iter()
            .filter(move |a| a.sees.get(object_index).copied().unwrap_or(false))
            .map(|a| a.agent)
    }
}

/// A simulated scenario. Construction runs the whole traffic simulation (cheap);
/// sweeps are cast when a frame is asked for, so frames can be produced one at a
/// time, in any order, with identical results.
#[derive(Debug)]
pub struct Scenario {
    cfg: ScenarioConfig,
    terrain: Terrain,
    world: World,
    map: VectorMap,
    agents: Vec<AgentSpec>,
    ego: usize,
    traffic: TrafficOutput,
    poses: Vec<Vec<AgentPose>>,
    building_targets: Vec<Target>,
    cav_beams: Beams,
    rsu_beams: Beams,
    threads: usize,
}

fn rows(r: &Rotation3<f64>) -> [[f64; 3]; 3] {
    let m = r.matrix();
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

fn mount(height_m: f64, tilt_down_deg: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, height_m),
        UnitQuaternion::from_euler_angles(0.0, tilt_down_deg.to_radians(), 0.0),
    )
}

impl Scenario {
    /// Validates the config, builds the world and runs the traffic.
    pub fn new(cfg: ScenarioConfig) -> Result<Scenario, SimError> {
        cfg.validate()?;
        let terrain = Terrain::new(cfg.world.terrain.clone());
        let world = World::build(&cfg.world, &cfg.traffic.signal, &terrain, cfg.seed);
        let map = VectorMap::from_world(&world, &terrain);
        let traffic = simulate(&world, &terrain, &cfg)?;
        let mut agents = Vec::new();
        for (i, a) in cfg.agents.iter().enumerate() {
            let (lidar, base_from_lidar) = match a.placement {
                AgentPlacement::Cav { .. } => (
                    cfg.cav_lidar.clone(),
                    mount(cfg.cav_lidar.mount_height_m, cfg.cav_lidar.tilt_down_deg),
                ),
                AgentPlacement::Rsu { pole_height_m, .. } => (
                    cfg.rsu_lidar.clone(),
                    mount(pole_height_m, cfg.rsu_lidar.tilt_down_deg),
                ),
            };
            agents.push(AgentSpec {
                name: a.name.clone(),
                id: a.id,
                kind: a.kind(),
                object_id: traffic.agent_objects[i],
                base_from_lidar,
                lidar,
            });
        }
        let ego = cfg
            .agents
            .iter()
            .position(|a| a.name == cfg.ego)
            .unwrap_or(0);
        let building_targets = world
            .buildings
            .iter()
            .map(|b| Target {
                center: [b.center_m.x, b.center_m.y, b.center_m.z],
                rot: rows(&Rotation3::from_euler_angles(0.0, 0.0, b.yaw_rad)),
                half: [b.size_m.x / 2.0, b.size_m.y / 2.0, b.size_m.z / 2.0],
                reflectivity: 0.3,
                object: NO_OBJECT,
            })
            .collect();
        let mut sc = Scenario {
            cav_beams: Beams::new(&cfg.cav_lidar),
            rsu_beams: Beams::new(&cfg.rsu_lidar),
            terrain,
            world,
            map,
            agents,
            ego,
            traffic,
            poses: Vec::new(),
            building_targets,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cfg,
        };
        sc.poses = sc.compute_poses();
        Ok(sc)
    }

    fn compute_poses(&self) -> Vec<Vec<AgentPose>> {
        let n = self.traffic.frames.len();
        let loc = &self.cfg.localization;
        let dt = 1.0 / FRAME_RATE_HZ;
        let phi = (-dt / loc.bias_time_constant_secs).exp();
        let mut out = Vec::new();
        for (ai, cfg_a) in self.cfg.agents.iter().enumerate() {
            // true poses as (translation, roll, pitch, yaw, velocity in map)
            let mut truth: Vec<(Vector3<f64>, [f64; 3], Vector3<f64>)> = Vec::with_capacity(n);
            match cfg_a.placement {
                AgentPlacement::Cav { .. } => {
                    let id = self.agents[ai].object_id;
                    let mut last = None;
                    for k in 0..n {
                        let obj = self.traffic.frames[k].iter().find(|o| Some(o.id) == id);
                        let entry = match obj {
                            Some(o) => {
                                let r = o.rotation();
                                let base = o.center_m.coords
                                    - r * Vector3::new(0.0, 0.0, o.size_m.z / 2.0);
                                (base, [o.roll_rad, o.pitch_rad, o.yaw_rad], o.velocity_mps)
                            }
                            None => last.unwrap_or((Vector3::zeros(), [0.0; 3], Vector3::zeros())),
                        };
                        last = Some(entry);
                        truth.push(entry);
                    }
                }
                AgentPlacement::Rsu { corner, .. } => {
                    let c = self.world.corners[corner];
                    let z = self.terrain.height_m(c[0], c[1]);
                    let yaw = (-c[1]).atan2(-c[0]);
                    truth = vec![
                        (
                            Vector3::new(c[0], c[1], z),
                            [0.0, 0.0, yaw],
                            Vector3::zeros()
                        );
                        n
                    ];
                }
            }
            let noisy = cfg_a.kind() == AgentType::Cav || loc.noisy_rsus;
            let sig = [
                loc.position_sigma_m,
                loc.position_sigma_m,
                loc.height_sigma_m,
                loc.tilt_sigma_deg.to_radians(),
                loc.tilt_sigma_deg.to_radians(),
                loc.yaw_sigma_deg.to_radians(),
            ];
            let mut rng = Rng::new(&[self.cfg.seed, tag::LOCALIZATION, ai as u64]);
            let sb = loc.bias_fraction.sqrt();
            let sw = (1.0 - loc.bias_fraction).sqrt();
            let mut bias: [f64; 6] = std::array::from_fn(|_| rng.normal());
            let mut poses = Vec::with_capacity(n);
            for k in 0..n {
                let mut e = [0.0; 6];
                for j in 0..6 {
                    if k > 0 {
                        bias[j] = phi * bias[j] + (1.0 - phi * phi).sqrt() * rng.normal();
                    }
                    let white = rng.normal();
                    e[j] = if noisy {
                        sig[j] * (sb * bias[j] + sw * white)
                    } else {
                        0.0
                    };
                }
                let (t, [roll, pitch, yaw], vel) = truth[k];
                let rot = UnitQuaternion::from_euler_angles(roll, pitch, yaw);
                let true_pose = Isometry3::from_parts(Translation3::from(t), rot);
                let est_pose = Isometry3::from_parts(
                    Translation3::new(t.x + e[0], t.y + e[1], t.z + e[2]),
                    UnitQuaternion::from_euler_angles(roll + e[3], pitch + e[4], yaw + e[5]),
                );
                let yaw_at = |j: usize| truth[j].1[2];
                let (a, b) = (k.saturating_sub(1), (k + 1).min(n - 1));
                let yaw_rate = if b > a {
                    crate::geom::wrap_angle(yaw_at(b) - yaw_at(a)) / ((b - a) as f64 * dt)
                } else {
                    0.0
                };
                let twist = Twist {
                    linear_mps: rot.inverse() * vel,
                    angular_radps: Vector3::new(0.0, 0.0, yaw_rate),
                };
                poses.push(AgentPose {
                    true_pose,
                    est_pose,
                    twist,
                });
            }
            out.push(poses);
        }
        out
    }

    /// Sets the number of threads used to cast sweeps (default: all cores). Results
    /// do not depend on it.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// Number of threads used to cast sweeps.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The configuration.
    pub fn config(&self) -> &ScenarioConfig {
        &self.cfg
    }

    /// The vector map.
    pub fn map(&self) -> &VectorMap {
        &self.map
    }

    /// The terrain height field.
    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }

    /// Buildings (static occluders).
    pub fn buildings(&self) -> &[Building] {
        &self.world.buildings
    }

    /// The agents, in config order.
    pub fn agents(&self) -> &[AgentSpec] {
        &self.agents
    }

    /// Index of the ego agent.
    pub fn ego(&self) -> usize {
        self.ego
    }

    /// Number of recorded frames (duration x 10 Hz).
    pub fn frame_count(&self) -> usize {
        self.cfg.frame_count()
    }

    /// Frames in the trajectory table: the recorded ones plus the future horizon.
    pub fn trajectory_len(&self) -> usize {
        self.traffic.frames.len()
    }

    /// Stamp of frame `index` (ns since the Unix epoch).
    pub fn stamp_ns(&self, index: usize) -> u64 {
        self.cfg.start_stamp_ns + index as u64 * FRAME_PERIOD_NS
    }

    /// Ground truth at frame `index` of the trajectory table (< [`Self::trajectory_len`]),
    /// sorted by id; no ray casting.
    pub fn objects(&self, index: usize) -> Option<&[ObjectState]> {
        self.traffic.frames.get(index).map(|v| v.as_slice())
    }

    /// Pose of agent `agent` at frame `index` (< [`Self::trajectory_len`]).
    pub fn agent_pose(&self, agent: usize, index: usize) -> Option<&AgentPose> {
        self.poses.get(agent).and_then(|p| p.get(index))
    }

    /// Future states of object `object_id` after frame `from_frame`: element k is the
    /// state at `from_frame` + (k + 1) / `rate_hz` seconds, up to `horizon_secs`. The
    /// list is shorter when the object leaves the map. `rate_hz` must divide 10 Hz.
    pub fn future(
        &self,
        object_id: u32,
        from_frame: usize,
        horizon_secs: f64,
        rate_hz: f64,
    ) -> Result<Vec<ObjectState>, SimError> {
        let step = FRAME_RATE_HZ / rate_hz;
        if rate_hz.is_nan()
            || rate_hz <= 0.0
            || (step - step.round()).abs() > 1e-9
            || step.round() < 1.0
        {
            return Err(SimError::BadRate { rate_hz });
        }
        let step = step.round() as usize;
        let count = (horizon_secs * rate_hz + 1e-9).floor() as usize;
        let mut out = Vec::with_capacity(count);
        for k in 1..=count {
            let Some(objs) = self.traffic.frames.get(from_frame + k * step) else {
                break;
            };
            match objs.binary_search_by_key(&object_id, |o| o.id) {
                Ok(i) => out.push(objs[i].clone()),
                Err(_) => break,
            }
        }
        Ok(out)
    }

    /// Casts every agent's sweep at frame `index` (< [`Self::frame_count`]).
    pub fn frame(&self, index: usize) -> Result<Frame, SimError> {
        if index >= self.frame_count() || index >= self.traffic.frames.len() {
            return Err(SimError::FrameOutOfRange {
                index,
                count: self.frame_count(),
            });
        }
        let objects = self.traffic.frames[index].clone();
        let mut targets: Vec<Target> = objects
            .iter()
            .enumerate()
            .map(|(i, o)| Target {
                center: [o.center_m.x, o.center_m.y, o.center_m.z],
                rot: rows(&Rotation3::from_euler_angles(
                    o.roll_rad,
                    o.pitch_rad,
                    o.yaw_rad,
                )),
                half: [o.size_m.x / 2.0, o.size_m.y / 2.0, o.size_m.z / 2.0],
                reflectivity: o.class.reflectivity(),
                object: i as u32,
            })
            .collect();
        targets.extend(self.building_targets.iter().cloned());
        let mut scenes = Vec::with_capacity(self.agents.len());
        let mut lidar_poses = Vec::with_capacity(self.agents.len());
        for (ai, spec) in self.agents.iter().enumerate() {
            let pose = &self.poses[ai][index];
            let lidar_pose = pose.true_pose * spec.base_from_lidar;
            let exclude = spec
                .object_id
                .and_then(|id| objects.binary_search_by_key(&id, |o| o.id).ok())
                .map(|i| i as u32);
            let beams = match spec.kind {
                AgentType::Cav => &self.cav_beams,
                AgentType::Rsu => &self.rsu_beams,
            };
            let noise_key = key(&[self.cfg.seed, tag::LIDAR, ai as u64, index as u64]);
            scenes.push(SensorScene::new(
                &spec.lidar,
                beams,
                &self.terrain,
                &lidar_pose,
                &targets,
                exclude,
                objects.len(),
                noise_key,
            ));
            lidar_poses.push(lidar_pose);
        }
        let results = cast_all(&scenes, self.threads);
        let k = self.cfg.min_points_seen;
        let agents = results
            .into_iter()
            .enumerate()
            .map(|(ai, (cloud, counts))| {
                let pose = self.poses[ai][index];
                AgentFrame {
                    agent: ai,
                    true_lidar_pose: lidar_poses[ai],
                    est_lidar_pose: pose.est_pose * self.agents[ai].base_from_lidar,
                    pose,
                    cloud,
                    sees: counts.iter().map(|&c| c >= k).collect(),
                    points_on_object: counts,
                }
            })
            .collect();
        Ok(Frame {
            index,
            stamp_ns: self.stamp_ns(index),
            objects,
            agents,
        })
    }

    /// All recorded frames in order.
    pub fn frames(&self) -> Frames<'_> {
        Frames {
            scenario: self,
            next: 0,
        }
    }

    /// Where an agent's LiDAR is at frame `index` (true `map_from_lidar`).
    pub fn lidar_pose(&self, agent: usize, index: usize) -> Option<Isometry3<f64>> {
        let p = self.agent_pose(agent, index)?;
        Some(p.true_pose * self.agents.get(agent)?.base_from_lidar)
    }

    /// Ground height under a point of `map`.
    pub fn ground_height_m(&self, p: Point3<f64>) -> f64 {
        self.terrain.height_m(p.x, p.y)
    }
}

/// Iterator over a scenario's frames (see [`Scenario::frames`]).
#[derive(Debug)]
pub struct Frames<'a> {
    scenario: &'a Scenario,
    next: usize,
}

impl Iterator for Frames<'_> {
    type Item = Frame;
    fn next(&mut self) -> Option<Frame> {
        let f = self.scenario.frame(self.next).ok()?;
        self.next += 1;
        Some(f)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.scenario.frame_count().saturating_sub(self.next);
        (left, Some(left))
    }
}

impl ExactSizeIterator for Frames<'_> {}
