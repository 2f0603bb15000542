//! Training sweeps streamed from the simulator instead of read from bags.
//!
//! A bag on disk holds every 10 Hz sweep of every agent; a 20 s vc scene at 128 beams
//! is about 3 GB, and a detector trained on a few bags sees the same few thousand
//! sweeps again and again. [`SimStream`] builds fresh scenarios (preset, seed and
//! LiDAR density drawn per scenario), casts one frame at a time and hands out every
//! agent's sweep of it with the frame's ground truth, exactly as
//! [`v2xpnp_data::ScenarioBag`] would give them back from a bag the simulator wrote
//! (same model frame, same classes, same visibility rule, same futures).
//!
//! Seeds come from [`TRAIN_STREAM_SEEDS`], disjoint from the validation and test seeds
//! of [`crate::protocol`], so a streamed run never sees an evaluation scene.

use std::collections::VecDeque;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use v2xpnp_data::{AgentMeta, GtObject, Sweep};
use v2xpnp_models::map::MapPolyline;
use v2xpnp_sim::{Preset, Scenario, ScenarioConfig, FRAME_RATE_HZ};

use crate::protocol::TRAIN_STREAM_SEEDS;
use crate::scene::{ModelSweep, Rng};

/// One LiDAR density: beams and horizontal resolution, for CAVs and RSUs alike.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Density {
    /// Beams (rings).
    pub beams: u16,
    /// Degrees between columns.
    pub azimuth_resolution_deg: f64,
}

impl Density {
    /// Parses `BEAMS` (the simulator's default 0.2 degrees) or `BEAMS@DEG`.
    pub fn parse(s: &str) -> Result<Self> {
        let (b, a) = match s.split_once('@') {
            Some((b, a)) => (b, Some(a)),
            None => (s, None),
        };
        let beams: u16 = b
            .trim()
            .parse()
            .with_context(|| format!("density `{s}`: beams `{b}` is not a number"))?;
        let azimuth_resolution_deg = match a {
            Some(a) => a
                .trim()
                .parse()
                .with_context(|| format!("density `{s}`: resolution `{a}` is not a number"))?,
            None => v2xpnp_sim::LidarConfig::cav_default().azimuth_resolution_deg,
        };
        if beams == 0 || !(azimuth_resolution_deg > 0.0 && azimuth_resolution_deg <= 10.0) {
            bail!("density `{s}`: need beams >= 1 and a resolution in (0, 10] degrees");
        }
        Ok(Self {
            beams,
            azimuth_resolution_deg,
        })
    }
}

/// What to stream.
#[derive(Debug, Clone)]
pub struct StreamConfig {
    /// Presets drawn per scenario.
    pub presets: Vec<Preset>,
    /// Densities drawn per scenario (the same for every agent of it).
    pub densities: Vec<Density>,
    /// Seconds simulated per scenario.
    pub duration_secs: f64,
    /// Frames cast per scenario before the next one (each gives every agent's sweep).
    pub frames_per_scenario: usize,
    /// Ground-truth future steps and their period (the model's head).
    pub future_steps: usize,
    /// Seconds between future steps.
    pub future_period_secs: f64,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            presets: vec![
                Preset::Vc,
                Preset::Ic,
                Preset::V2v,
                Preset::TJunction,
                Preset::Roundabout,
            ],
            densities: ["16@1.2", "32", "64", "128"]
                .iter()
                .filter_map(|d| Density::parse(d).ok())
                .collect(),
            duration_secs: 20.0,
            frames_per_scenario: 24,
            future_steps: 6,
            future_period_secs: 0.5,
        }
    }
}

/// One streamed sweep with its ground truth.
#[derive(Debug, Clone)]
pub struct StreamedSweep {
    /// The sweep in its agent's model frame.
    pub sweep: ModelSweep,
    /// The agent's name.
    pub agent: String,
    /// Every object of the frame, as [`v2xpnp_data::ScenarioBag::objects_at`] gives it.
    pub objects: Arc<Vec<GtObject>>,
    /// The scenario's map polylines (a bag may have none).
    pub map: Option<Arc<Vec<MapPolyline>>>,
}

/// An endless, deterministic stream of training sweeps (see the module docs).
#[derive(Debug)]
pub struct SimStream {
    cfg: StreamConfig,
    rng: Rng,
    scenario: Option<(Scenario, Arc<Vec<MapPolyline>>)>,
    frames_left: usize,
    queue: VecDeque<StreamedSweep>,
    /// Scenarios built so far.
    pub scenarios: usize,
}

impl SimStream {
    /// A stream drawing its scenarios with `seed`.
    pub fn new(cfg: StreamConfig, seed: u64) -> Result<Self> {
        if cfg.presets.is_empty() || cfg.densities.is_empty() {
            bail!("streaming needs at least one preset and one density");
        }
        if cfg.frames_per_scenario == 0 || cfg.duration_secs.is_nan() || cfg.duration_secs < 1.0 {
            bail!("streaming needs frames_per_scenario >= 1 and duration_secs >= 1");
        }
        Ok(Self {
            cfg,
            rng: Rng::new(seed ^ 0x5eed_57ea),
            scenario: None,
            frames_left: 0,
            queue: VecDeque::new(),
            scenarios: 0,
        })
    }

    fn new_scenario(&mut self) -> Result<()> {
        let preset = self.cfg.presets[self.rng.below(self.cfg.presets.len())];
        let density = self.cfg.densities[self.rng.below(self.cfg.densities.len())];
        let span = TRAIN_STREAM_SEEDS.end - TRAIN_STREAM_SEEDS.start;
        let seed = TRAIN_STREAM_SEEDS.start + self.rng.next_u64() % span;
        let mut sc = ScenarioConfig::preset(preset);
        sc.seed = seed;
        sc.duration_secs = self.cfg.duration_secs;
        for l in [&mut sc.cav_lidar, &mut sc.rsu_lidar] {
            l.beams = density.beams;
            l.azimuth_resolution_deg = density.azimuth_resolution_deg;
        }
        let mut scenario = Scenario::new(sc)
            .with_context(|| format!("streamed scenario {} seed {seed}", preset.name()))?;
        scenario.set_threads(1);
        let map = scenario
            .map()
            .polylines
            .iter()
            .map(|p| {
                (
                    p.lane_type.code(),
                    p.points_m.iter().map(|q| [q.x, q.y]).collect(),
                )
            })
            .collect();
        self.scenario = Some((scenario, Arc::new(map)));
        self.frames_left = self.cfg.frames_per_scenario;
        self.scenarios += 1;
        Ok(())
    }

    fn cast_frame(&mut self) -> Result<()> {
        if self.frames_left == 0 || self.scenario.is_none() {
            self.new_scenario()?;
        }
        let Some((scenario, map)) = &self.scenario else {
            bail!("no scenario");
        };
        self.frames_left -= 1;
        let index = self.rng.below(scenario.frame_count());
        let (objects, sweeps) = frame_data(scenario, index, &self.cfg)?;
        let objects = Arc::new(objects);
        for (agent, sweep) in sweeps {
            self.queue.push_back(StreamedSweep {
                sweep,
                agent,
                objects: objects.clone(),
                map: Some(map.clone()),
            });
        }
        Ok(())
    }

    /// A fresh scenario for step-rate training (stage 3): its agents, map and the
    /// frame indices every `step_secs` from the first frame on. Cast them with
    /// [`StepScenario::cast`].
    pub fn step_scenario(&mut self, step_secs: f64) -> Result<StepScenario> {
        self.new_scenario()?;
        let Some((scenario, map)) = self.scenario.take() else {
            bail!("no scenario");
        };
        let every = (step_secs * FRAME_RATE_HZ).round().max(1.0) as usize;
        let agents = scenario
            .agents()
            .iter()
            .map(|a| AgentMeta {
                name: a.name.clone(),
                index: a.id,
                kind: a.kind,
            })
            .collect();
        Ok(StepScenario {
            frames: (0..scenario.frame_count()).step_by(every).collect(),
            agents,
            map,
            cfg: self.cfg.clone(),
            scenario,
        })
    }
    /// The next sweep (every agent of a frame in turn, then a new frame).
    pub fn next_sweep(&mut self) -> Result<StreamedSweep> {
        while self.queue.is_empty() {
            self.cast_frame()?;
        }
        self.queue.pop_front().context("empty stream queue")
    }
}

/// One cast frame: every object with its future, and every agent's sweep with its
/// name.
pub type FrameData = (Vec<GtObject>, Vec<(String, ModelSweep)>);

/// A simulated scenario cast at the step rate (see [`SimStream::step_scenario`]).
#[derive(Debug)]
pub struct StepScenario {
    scenario: Scenario,
    cfg: StreamConfig,
    /// Frame indices at the step rate.
    pub frames: Vec<usize>,
    /// The agents, in the scenario's order.
    pub agents: Vec<AgentMeta>,
    /// The map polylines.
    pub map: Arc<Vec<MapPolyline>>,
}

impl StepScenario {
    /// Stamp of frame `index`.
    pub fn stamp_ns(&self, index: usize) -> u64 {
        self.scenario.stamp_ns(index)
    }

    /// Frame `index`: every object with its future, and every agent's sweep.
    pub fn cast(&self, index: usize) -> Result<FrameData> {
        frame_data(&self.scenario, index, &self.cfg)
    }
}

/// Frame `index` of `scenario` as a bag gives it back: the objects (classes, boxes,
/// visibility by agent name, futures at the head's rate) and each agent's sweep in
/// its model frame (the agent's own noisy localization).
fn frame_data(scenario: &Scenario, index: usize, cfg: &StreamConfig) -> Result<FrameData> {
    let frame = scenario.frame(index)?;
    let agents = scenario.agents();
    let rate_hz = 1.0 / cfg.future_period_secs;
    let horizon = cfg.future_steps as f64 * cfg.future_period_secs;
    let steps = cfg.future_steps;
    let mut objects = Vec::with_capacity(frame.objects.len());
    for (i, o) in frame.objects.iter().enumerate() {
        let mut future_xy_m = vec![[f64::NAN, f64::NAN]; steps];
        let mut future_valid = vec![false; steps];
        if crate::scene::is_vehicle(v2xpnp_data::simbag::class_code(o.class)) {
            for (k, f) in scenario
                .future(o.id, index, horizon, rate_hz)?
                .iter()
                .enumerate()
                .take(steps)
            {
                future_xy_m[k] = [f.center_m.x, f.center_m.y];
                future_valid[k] = true;
            }
        }
        objects.push(GtObject {
            id: o.id,
            class: v2xpnp_data::simbag::class_code(o.class),
            center_m: [o.center_m.x, o.center_m.y, o.center_m.z],
            size_m: [o.size_m.x, o.size_m.y, o.size_m.z],
            yaw_rad: o.yaw_rad,
            velocity_mps: [o.velocity_mps.x, o.velocity_mps.y, o.velocity_mps.z],
            is_static: o.is_static,
            seen_by: frame
                .agents
                .iter()
                .filter(|a| a.sees.get(i).copied().unwrap_or(false))
                .map(|a| agents[a.agent].name.clone())
                .collect(),
            agent_id: o.agent.map(|a| agents[a].name.clone()).unwrap_or_default(),
            future_xy_m,
            future_valid,
        });
    }
    let sweeps = frame
        .agents
        .into_iter()
        .map(|a| {
            let sweep = Sweep {
                stamp_ns: frame.stamp_ns,
                map_from_lidar: a.est_lidar_pose,
                map_from_base: a.pose.est_pose,
                xyz_m: a.cloud.xyz_m,
                intensity: a.cloud.intensity,
            };
            (agents[a.agent].name.clone(), ModelSweep::from_sweep(&sweep))
        })
        .collect();
    Ok((objects, sweeps))
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;

    fn small() -> StreamConfig {
        StreamConfig {
            presets: vec![Preset::Vc],
            densities: vec![Density::parse("8@2").unwrap()],
            duration_secs: 2.0,
            frames_per_scenario: 2,
            ..StreamConfig::default()
        }
    }

    #[test]
    fn densities_parse_and_bad_ones_say_why() {
        assert_eq!(
            Density::parse("16@1.2").unwrap(),
            Density {
                beams: 16,
                azimuth_resolution_deg: 1.2
            }
        );
        assert_eq!(Density::parse("128").unwrap().azimuth_resolution_deg, 0.2);
        for bad in ["", "x", "0", "16@0", "16@abc", "16@20"] {
            let e = Density::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad), "{bad}: {e}");
        }
    }

    #[test]
    fn the_stream_is_deterministic_and_gives_every_agent_with_ground_truth() {
        let mut a = SimStream::new(small(), 3).unwrap();
        let mut b = SimStream::new(small(), 3).unwrap();
        let mut names = Vec::new();
        for _ in 0..8 {
            let (x, y) = (a.next_sweep().unwrap(), b.next_sweep().unwrap());
            assert_eq!(x.sweep.xyz_m, y.sweep.xyz_m);
            assert_eq!(x.agent, y.agent);
            assert!(!x.sweep.xyz_m.is_empty());
            assert!(x.objects.iter().any(|o| crate::scene::is_vehicle(o.class)));
            // Visibility as the bag writer records it: the agent sees some object.
            names.push(x.agent.clone());
        }
        // Two frames of four agents from one scenario, then a new scenario.
        assert_eq!(&names[..4], &["cav1", "cav2", "rsu1", "rsu2"]);
        assert_eq!(a.scenarios, 1);
        assert!(a
            .next_sweep()
            .unwrap()
            .objects
            .iter()
            .any(|o| !o.seen_by.is_empty()));
        assert_eq!(a.scenarios, 2);
        // Another seed, another stream.
        let mut c = SimStream::new(small(), 4).unwrap();
        let first = SimStream::new(small(), 3).unwrap().next_sweep().unwrap();
        assert_ne!(c.next_sweep().unwrap().sweep.xyz_m, first.sweep.xyz_m);
    }
}
