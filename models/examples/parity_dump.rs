//! The tch side of the PyTorch peer's parity check and bench (issue 15 item 4,
//! `peer/torch/README.md`).
//!
//! Runs one agent step and one 4-agent ego fusion of the shipped network on fixed
//! synthetic inputs (`v2xpnp_models::synthetic`: the LiDAR-like cloud, moved per history
//! frame, the history poses and ages, the crossroads map) and writes the inputs, the
//! intermediate maps and the outputs (head maps and decoded detections) to one
//! safetensors file that `peer/torch/parity_check.py` reads. With `--bench N` it also
//! times N steps after a warm-up, stage by stage, and prints one JSON line.
//!
//! ```text
//! cargo run --release -p v2xpnp-models --example parity_dump -- \
//!     --config models/configs/lite.yaml --weights models/weights/lite.safetensors \
//!     --out /tmp/parity.safetensors [--points 30000] [--threads 2] [--bench 10]
//! ```
//!
//! `--weights seeded --save-weights W.safetensors` runs the seeded initial weights
//! (`Runtime::load` without a file: `tch::manual_seed(0)`) and writes them for the peer:
//! the shipped weights have the multi-agent attention's query and key projections decayed
//! to zero (uniform attention over the agents), so only untrained weights exercise its
//! relation matrices.

use std::path::PathBuf;
use std::time::Instant;

use tch::{nn, Device, Tensor};
use v2xpnp_models::anchors::Anchors;
use v2xpnp_models::decode::{decode, DetectedObject};
use v2xpnp_models::map::{MapBatch, MapInput};
use v2xpnp_models::network::{mask_tensor, FusionInput, FusionMode, V2xpnp};
use v2xpnp_models::synthetic::{crossroads_map, history_poses_and_ages, lidar_like_cloud};
use v2xpnp_models::{ModelConfig, ModelError};

/// How many agents the ego fuses: itself, a CAV and two RSUs (as `synthetic`).
const AGENTS: usize = 4;

/// What to run (the command line's flags; `models/tests/torch_peer.rs` builds one).
#[derive(Debug, Clone)]
pub struct Args {
    /// The model config.
    pub config: PathBuf,
    /// The weights file, or `seeded` for the seeded initial weights.
    pub weights: PathBuf,
    /// Where to write the weights that ran (for `seeded`).
    pub save_weights: Option<PathBuf>,
    /// Where to write the dump.
    pub out: Option<PathBuf>,
    /// Points of the synthetic cloud.
    pub points: usize,
    /// libtorch's intra-op threads (its default when `None`).
    pub threads: Option<i32>,
    /// Timed steps (0: none).
    pub bench: usize,
}

impl Default for Args {
    fn default() -> Self {
        Self {
            config: "models/configs/lite.yaml".into(),
            weights: "models/weights/lite.safetensors".into(),
            save_weights: None,
            out: None,
            points: 30_000,
            threads: None,
            bench: 0,
        }
    }
}

fn parse() -> Result<Args, String> {
    let mut a = Args::default();
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or(format!("{flag} needs a value"));
        match flag.as_str() {
            "--config" => a.config = value()?.into(),
            "--weights" => a.weights = value()?.into(),
            "--out" => a.out = Some(value()?.into()),
            "--save-weights" => a.save_weights = Some(value()?.into()),
            "--points" => a.points = value()?.parse().map_err(|e| format!("--points: {e}"))?,
            "--threads" => {
                a.threads = Some(value()?.parse().map_err(|e| format!("--threads: {e}"))?)
            }
            "--bench" => a.bench = value()?.parse().map_err(|e| format!("--bench: {e}"))?,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    Ok(a)
}

/// The history clouds, oldest first: frame `k` is the synthetic cloud seen from a
/// sensor 4 m further back per frame of age (so the static scene moves by +4 m in x),
/// without its first `2 k` % of points (`k = 0` the oldest), so the frames differ in
/// content too.
fn history_clouds(points: usize, t: usize) -> Vec<(Vec<[f32; 3]>, Vec<f32>)> {
    let (xyz, intensity) = lidar_like_cloud(points);
    (0..t)
        .map(|k| {
            let back = (t - 1 - k) as f32 * 4.0;
            let skip = k * points / (10 * t.max(1));
            let pts = xyz[skip..]
                .iter()
                .map(|p| [p[0] + back, p[1], p[2]])
                .collect();
            (pts, intensity[skip..].to_vec())
        })
        .collect()
}

/// The ego's fused agents: agent `i` (0 the ego) at `(10 i, -5, 0.3 i)` in the ego's frame.
fn agent_poses() -> Vec<(f64, f64, f64)> {
    (0..AGENTS)
        .map(|i| {
            if i == 0 {
                (0.0, 0.0, 0.0)
            } else {
                (10.0 * i as f64, -5.0, 0.3 * i as f64)
            }
        })
        .collect()
}

/// The received features: the ego's own sent map and three others made from it (moved
/// by whole cells, flipped, scaled) so that every agent carries a different map.
fn received(sent: &Tensor) -> Result<Tensor, ModelError> {
    let a = sent.f_roll([3, -5].as_slice(), [2, 3].as_slice())?;
    let b = sent.f_flip([2].as_slice())?;
    let c = sent.f_mul_scalar(0.7)?.f_add_scalar(0.05)?;
    Ok(Tensor::f_stack(&[sent.shallow_clone(), a, b, c], 1)?) // [1, N, C / r, H, W]
}

#[derive(Debug)]
struct Step {
    tensors: Vec<(String, Tensor)>,
    times_ms: [f64; 4],
}

fn ms(a: Instant, b: Instant) -> f64 {
    (b - a).as_secs_f64() * 1e3
}

/// One agent step and one ego fusion; `keep` records the intermediate tensors.
fn step(
    net: &V2xpnp,
    cfg: &ModelConfig,
    anchors: &Anchors,
    clouds: &[(Vec<[f32; 3]>, Vec<f32>)],
    history: &[Tensor],
    keep: bool,
) -> Result<(Step, Vec<DetectedObject>), ModelError> {
    let t = cfg.temporal.history_frames;
    let (poses, ages) = history_poses_and_ages(t);
    let mut tensors = Vec::new();
    let mut rec = |name: &str, x: &Tensor| {
        if keep {
            tensors.push((name.to_string(), x.shallow_clone()));
        }
    };
    // Agent step: voxelize and encode the newest sweep, warp and fuse the history
    // (the older frames' features as cached), compress.
    let t0 = Instant::now();
    let (xyz, intensity) = &clouds[t - 1];
    let pillars = net.agent.voxelizer().voxelize(xyz, intensity)?;
    let pt = pillars.to_tensors(Device::Cpu)?;
    let newest = net.agent.encode_pillars(&pt, false)?; // [1, C, H, W]
    let mut frames: Vec<Tensor> = history[..t - 1]
        .iter()
        .map(|h| h.f_squeeze_dim(0))
        .collect::<Result<_, _>>()?;
    frames.push(newest.f_squeeze_dim(0)?);
    let frames = Tensor::f_stack(&frames, 0)?; // [T, C, H, W]
    let aligned = net.agent.align_history(&frames, &poses)?.f_unsqueeze(0)?;
    let ages_t = Tensor::f_from_slice(&ages)?.f_view([1, t as i64])?;
    let frame_mask = mask_tensor(&[vec![true; t]], Device::Cpu)?;
    let fused = net
        .agent
        .fuse_history(&aligned, &ages_t, &frame_mask, false)?;
    let sent = net.agent.compress(&fused)?; // [1, C / r, H, W]
    let t1 = Instant::now();
    rec("agent.pillars.features", &pt.features);
    rec("agent.pillars.coords", &pt.coords);
    rec("agent.pillars.num_points", &pt.num_points);
    rec("agent.frames", &frames);
    rec("agent.aligned", &aligned);
    rec("agent.fused", &fused);
    rec("agent.sent", &sent);

    // Ego fusion: map input, decompress + warp + fusion + map attention + heads, decode.
    let map_input = MapInput::build(&crossroads_map(), (0.0, 0.0, 0.0), &cfg.grid, &cfg.map)?;
    let map = MapBatch::from_inputs(&[&map_input])?;
    let t2 = Instant::now();
    let input = FusionInput {
        features: received(&sent)?,
        ego_from_agent: vec![agent_poses()],
        agent_types: Tensor::f_from_slice(&[0i64, 0, 1, 1])?.f_view([1, AGENTS as i64])?,
        agent_mask: mask_tensor(&[vec![true; AGENTS]], Device::Cpu)?,
        map: Some(&map),
    };
    let ego = net.ego.fuse(&input, false)?; // [1, C, H, W]
    let out = net.ego.heads().forward(&ego)?;
    let t3 = Instant::now();
    let objects = decode(&out, anchors, &cfg.post)?
        .into_iter()
        .next()
        .unwrap_or_default();
    let t4 = Instant::now();
    rec("ego.features", &input.features);
    rec("ego.agent_types", &input.agent_types);
    rec("ego.map.pieces", &map.pieces);
    rec("ego.map.piece_mask", &map.piece_mask);
    rec("ego.map.centres", &map.centres);
    rec("ego.map.nearest", &map.nearest);
    rec("ego.map.nearest_mask", &map.nearest_mask);
    rec("ego.fused", &ego);
    rec("ego.cls", &out.cls);
    rec("ego.reg", &out.reg);
    rec("ego.traj", &out.traj);
    Ok((
        Step {
            tensors,
            times_ms: [ms(t0, t1), ms(t1, t2), ms(t2, t3), ms(t3, t4)],
        },
        objects,
    ))
}

/// Runs the dump and the bench of `args`; returns the bench's JSON line, if any.
pub fn run(args: &Args) -> Result<Option<String>, Box<dyn std::error::Error>> {
    if let Some(n) = args.threads {
        tch::set_num_threads(n);
    }
    let _guard = tch::no_grad_guard();
    let cfg = ModelConfig::load(&args.config)?;
    tch::manual_seed(0);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = V2xpnp::new(&vs, &cfg, FusionMode::Attention)?;
    if args.weights.as_os_str() != "seeded" {
        v2xpnp_models::weights::load(&mut vs, &args.weights)?;
    }
    if let Some(path) = &args.save_weights {
        v2xpnp_models::weights::save(&vs, path)?;
    }
    let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
    let t = cfg.temporal.history_frames;
    let clouds = history_clouds(args.points, t);
    // The older frames' features, as the agent caches them from its earlier steps.
    let history: Vec<Tensor> = clouds
        .iter()
        .map(|(xyz, i)| net.agent.encode_sweep(xyz, i, false))
        .collect::<Result<_, _>>()?;
    let (first, objects) = step(&net, &cfg, &anchors, &clouds, &history, true)?;

    if let Some(out) = &args.out {
        let mut tensors = first.tensors;
        for (k, (xyz, intensity)) in clouds.iter().enumerate() {
            let n = xyz.len() as i64;
            tensors.push((
                format!("input.cloud.{k}.xyz"),
                Tensor::f_from_slice(xyz.as_flattened())?.f_view([n, 3])?,
            ));
            tensors.push((
                format!("input.cloud.{k}.intensity"),
                Tensor::f_from_slice(intensity)?,
            ));
        }
        let (poses, ages) = history_poses_and_ages(t);
        let flat = |p: &[(f64, f64, f64)]| -> Vec<f64> {
            p.iter().flat_map(|&(x, y, yaw)| [x, y, yaw]).collect()
        };
        let n_hist = poses.len() as i64;
        tensors.push((
            "input.history_poses".into(),
            Tensor::f_from_slice(&flat(&poses))?.f_view([n_hist, 3])?,
        ));
        tensors.push(("input.history_ages".into(), Tensor::f_from_slice(&ages)?));
        tensors.push((
            "input.agent_poses".into(),
            Tensor::f_from_slice(&flat(&agent_poses()))?.f_view([AGENTS as i64, 3])?,
        ));
        let d = objects.len() as i64;
        let steps = cfg.head.future_steps as i64;
        let boxes: Vec<f32> = objects.iter().flat_map(|o| o.box7).collect();
        let scores: Vec<f32> = objects.iter().map(|o| o.score).collect();
        let traj: Vec<f32> = objects
            .iter()
            .flat_map(|o| o.trajectory.iter().flatten().copied())
            .collect();
        tensors.push((
            "det.boxes".into(),
            Tensor::f_from_slice(&boxes)?.f_view([d, 7])?,
        ));
        tensors.push(("det.scores".into(), Tensor::f_from_slice(&scores)?));
        tensors.push((
            "det.trajectories".into(),
            Tensor::f_from_slice(&traj)?.f_view([d, steps, 2])?,
        ));
        let contiguous: Vec<(String, Tensor)> = tensors
            .into_iter()
            .map(|(n, x)| Ok((n, x.f_contiguous()?)))
            .collect::<Result<_, tch::TchError>>()?;
        Tensor::write_safetensors(&contiguous, out)?;
        eprintln!(
            "parity_dump: {} tensors, {} detections -> {}",
            contiguous.len(),
            d,
            out.display()
        );
    }

    if args.bench == 0 {
        return Ok(None);
    }
    {
        let warmup = 2;
        let mut times = Vec::with_capacity(args.bench);
        for it in 0..warmup + args.bench {
            let (s, _) = step(&net, &cfg, &anchors, &clouds, &history, false)?;
            if !s.times_ms.iter().all(|v| v.is_finite()) {
                return Err("non-finite time".into());
            }
            if it >= warmup {
                times.push(s.times_ms);
            }
        }
        let median = |k: usize| {
            let mut v: Vec<f64> = times.iter().map(|t| t[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let total = {
            let mut v: Vec<f64> = times.iter().map(|t| t.iter().sum()).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        Ok(Some(format!(
            "{{\"impl\": \"rust-tch\", \"threads\": {}, \"points\": {}, \"iterations\": {}, \
             \"agent_step_ms\": {:.2}, \"map_input_ms\": {:.2}, \"fusion_heads_ms\": {:.2}, \
             \"decode_nms_ms\": {:.2}, \"step_ms\": {:.2}}}",
            tch::get_num_threads(),
            args.points,
            args.bench,
            median(0),
            median(1),
            median(2),
            median(3),
            total
        )))
    }
}

fn main() {
    let args = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("parity_dump: {e}");
            std::process::exit(2);
        }
    };
    match run(&args) {
        Ok(Some(line)) => println!("{line}"),
        Ok(None) => {}
        Err(e) => {
            eprintln!("parity_dump: {e}");
            std::process::exit(1);
        }
    }
}
