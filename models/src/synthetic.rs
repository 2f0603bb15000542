//! The per-step measurement of `benches/step.rs` and `v2xpnp bench`, one definition so
//! both measure the same thing: its synthetic inputs (a LiDAR-like cloud, the history's
//! poses and ages, a crossroads-like map) and its timing loop ([`measure_step`]).

use std::time::Instant;

use tch::{Device, Kind, Tensor};

use crate::error::ModelError;
use crate::map::{MapBatch, MapInput, MapPolyline};
use crate::network::{mask_tensor, FusionInput, V2xpnp};
use crate::ModelConfig;

/// How many agents the measured ego fusion fuses (itself, a CAV and two RSUs).
pub const FUSED_AGENTS: usize = 4;

/// The wall times of one measured step (ms).
#[derive(Debug, Clone, Copy)]
pub struct StepTimes {
    /// The agent: voxelize and encode the newest sweep.
    pub encode_sweep: f64,
    /// The agent: warp and fuse the history frames, compress.
    pub fuse_history_compress: f64,
    /// The ego: map input, fusion of [`FUSED_AGENTS`] agents, map attention, heads.
    pub fusion: f64,
}

impl StepTimes {
    /// One agent's step: encode plus history fusion and compression.
    pub fn agent_step(&self) -> f64 {
        self.encode_sweep + self.fuse_history_compress
    }

    /// The agent's step and the ego's fusion.
    pub fn total(&self) -> f64 {
        self.agent_step() + self.fusion
    }
}

/// Waits for the GPU's queued work, so that a stage's time is its own.
fn sync(device: Device) {
    if let Device::Cuda(i) = device {
        tch::Cuda::synchronize(i as i64);
    }
}

/// Runs `warmup + iterations` steps of `net` (weights as they are) on the synthetic
/// inputs with `points` points and returns the times of the last `iterations`: one
/// agent's step (encode the newest sweep, warp and fuse `T` history frames, compress)
/// and the ego's fusion of [`FUSED_AGENTS`] copies of the sent map at fixed poses. On
/// CUDA each stage ends with a synchronisation. Fails if the scores are not finite.
pub fn measure_step(
    net: &V2xpnp,
    cfg: &ModelConfig,
    device: Device,
    points: usize,
    warmup: usize,
    iterations: usize,
) -> Result<Vec<StepTimes>, ModelError> {
    let _guard = tch::no_grad_guard();
    let (xyz, intensity) = lidar_like_cloud(points);
    let t = cfg.temporal.history_frames;
    let history: Vec<Tensor> = (0..t)
        .map(|_| net.agent.encode_sweep(&xyz, &intensity, false))
        .collect::<Result<_, _>>()?;
    let (poses, ages) = history_poses_and_ages(t);
    let ages = Tensor::f_from_slice(&ages)?
        .f_view([1, t as i64])?
        .f_to_device(device)?;
    let frame_mask = mask_tensor(&[vec![true; t]], device)?;
    let polylines = crossroads_map();
    let n = FUSED_AGENTS;
    let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
    let mut times = Vec::with_capacity(iterations);
    for it in 0..warmup + iterations {
        sync(device);
        let t0 = Instant::now();
        let newest = net.agent.encode_sweep(&xyz, &intensity, false)?;
        sync(device);
        let t1 = Instant::now();
        let mut frames: Vec<Tensor> = history[1..]
            .iter()
            .map(|h| h.f_squeeze_dim(0))
            .collect::<Result<_, _>>()?;
        frames.push(newest.f_squeeze_dim(0)?);
        let aligned = net
            .agent
            .align_history(&Tensor::f_stack(&frames, 0)?, &poses)?
            .f_unsqueeze(0)?;
        let fused = net
            .agent
            .fuse_history(&aligned, &ages, &frame_mask, false)?;
        let sent = net.agent.compress(&fused)?;
        sync(device);
        let t2 = Instant::now();
        let map_input = MapInput::build(&polylines, (0.0, 0.0, 0.0), &cfg.grid, &cfg.map)?;
        let map = MapBatch::from_inputs(&[&map_input])?.to_device(device)?;
        let copies: Vec<Tensor> = (0..n).map(|_| sent.shallow_clone()).collect();
        let input = FusionInput {
            features: Tensor::f_stack(&copies, 1)?,
            ego_from_agent: vec![(0..n)
                .map(|i| {
                    if i == 0 {
                        (0.0, 0.0, 0.0)
                    } else {
                        (10.0 * i as f64, -5.0, 0.3 * i as f64)
                    }
                })
                .collect()],
            agent_types: Tensor::f_from_slice(&[0i64, 0, 1, 1])?
                .f_view([1, n as i64])?
                .f_to_device(device)?,
            agent_mask: mask_tensor(&[vec![true; n]], device)?,
            map: Some(&map),
        };
        let out = net.ego.forward_t(&input, false)?;
        let check = out.cls.f_sum(Kind::Float)?.f_double_value(&[])?;
        let t3 = Instant::now();
        if !check.is_finite() {
            return Err(ModelError::InvalidInput {
                what: "measured step".into(),
                reason: format!("the classification scores are not finite ({check})"),
            });
        }
        if it >= warmup {
            times.push(StepTimes {
                encode_sweep: ms(t0, t1),
                fuse_history_compress: ms(t1, t2),
                fusion: ms(t2, t3),
            });
        }
    }
    Ok(times)
}

/// `points` points on rings around the sensor within the grid (a fixed linear
/// congruential sequence: the same cloud every run) and their intensities.
pub fn lidar_like_cloud(points: usize) -> (Vec<[f32; 3]>, Vec<f32>) {
    let mut s: u64 = 1;
    let mut rnd = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let xyz: Vec<[f32; 3]> = (0..points)
        .map(|_| {
            let r = 2.0 + 70.0 * rnd() * rnd();
            let a = rnd() * std::f32::consts::TAU;
            [r * a.cos(), r * a.sin(), -1.8 + 2.0 * rnd() * rnd()]
        })
        .collect();
    let intensity: Vec<f32> = (0..points).map(|_| rnd()).collect();
    (xyz, intensity)
}

/// Poses (x, y, yaw) of `t` history frames, oldest first, the newest at the origin
/// and the older ones 4 m apart behind it, and their ages at 2 Hz (s).
pub fn history_poses_and_ages(t: usize) -> (Vec<(f64, f64, f64)>, Vec<f32>) {
    let poses = (0..t)
        .map(|k| {
            if k + 1 == t {
                (0.0, 0.0, 0.0)
            } else {
                (-((t - 1 - k) as f64) * 4.0, 0.0, 0.01)
            }
        })
        .collect();
    let ages = (0..t).map(|k| (t - 1 - k) as f32 * 0.5).collect();
    (poses, ages)
}

/// A crossroads-like map: 8 lanes each way in x and y, 1 m spacing, driving lanes and
/// boundaries (about what the simulator's vc map holds in range).
pub fn crossroads_map() -> Vec<MapPolyline> {
    let mut polylines: Vec<MapPolyline> = Vec::new();
    for k in -4..4 {
        let off = k as f64 * 3.5 + 1.75;
        let lane = if k == -4 || k == 3 { 5 } else { 1 };
        polylines.push((lane, (0..160).map(|i| [-80.0 + i as f64, off]).collect()));
        polylines.push((lane, (0..160).map(|i| [off, -80.0 + i as f64]).collect()));
    }
    polylines
}
