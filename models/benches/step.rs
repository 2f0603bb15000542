//! Per-step inference cost (issue 4 item 8): one agent's `AgentEncoder` step (voxelize
//! and encode the newest sweep, warp and fuse 5 history frames, compress) plus the
//! ego's `EgoFusion` over 4 agents, with random weights (speed does not depend on them).
//!
//! Run: `cargo bench -p v2xpnp-models --bench step -- [lite|paper] [points] [iterations]
//! [--device=cpu|cuda|cuda:N]` (default cpu; a CUDA device without a GPU or in a
//! CPU-only build fails with the reason, as everywhere: `device::parse_device`).

use std::time::Instant;

use tch::{nn, Kind, Tensor};
use v2xpnp_models::device::parse_device;
use v2xpnp_models::map::{MapBatch, MapInput, MapPolyline};
use v2xpnp_models::network::{mask_tensor, FusionInput, FusionMode, V2xpnp};
use v2xpnp_models::ModelConfig;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let device = parse_device(device_arg().as_deref().unwrap_or("cpu"))?;
    let cfg = match args.first().map(String::as_str).unwrap_or("lite") {
        "paper" => ModelConfig::paper(),
        _ => ModelConfig::lite(),
    };
    let points: usize = args.get(1).map_or(Ok(220_000), |s| s.parse())?;
    let iterations: usize = args.get(2).map_or(Ok(10), |s| s.parse())?;
    let _guard = tch::no_grad_guard();
    tch::manual_seed(0);
    let vs = nn::VarStore::new(device);
    let net = V2xpnp::new(&vs, &cfg, FusionMode::Attention)?;
    let params: i64 = vs
        .trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum();

    let (xyz, intensity) = v2xpnp_models::synthetic::lidar_like_cloud(points);
    let t = cfg.temporal.history_frames;
    let history: Vec<Tensor> = (0..t)
        .map(|_| net.agent.encode_sweep(&xyz, &intensity, false))
        .collect::<Result<_, _>>()?;
    let (poses, ages) = v2xpnp_models::synthetic::history_poses_and_ages(t);
    let ages = Tensor::from_slice(&ages)
        .view([1, t as i64])
        .to_device(device);
    let frame_mask = mask_tensor(&[vec![true; t]], device)?;

    let polylines: Vec<MapPolyline> = v2xpnp_models::synthetic::crossroads_map();
    let mut times = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..iterations {
        let t0 = Instant::now();
        let newest = net.agent.encode_sweep(&xyz, &intensity, false)?;
        let t1 = Instant::now();
        let mut frames: Vec<Tensor> = history[1..].iter().map(|h| h.squeeze_dim(0)).collect();
        frames.push(newest.squeeze_dim(0));
        let aligned = net
            .agent
            .align_history(&Tensor::stack(&frames, 0), &poses)?
            .unsqueeze(0);
        let fused = net
            .agent
            .fuse_history(&aligned, &ages, &frame_mask, false)?;
        let sent = net.agent.compress(&fused)?;
        let t2 = Instant::now();
        let map_input = MapInput::build(&polylines, (0.0, 0.0, 0.0), &cfg.grid, &cfg.map)?;
        let map = MapBatch::from_inputs(&[&map_input])?.to_device(device)?;
        let n = 4;
        let copies: Vec<Tensor> = (0..n).map(|_| sent.shallow_clone()).collect();
        let features = Tensor::stack(&copies, 1);
        let input = FusionInput {
            features,
            ego_from_agent: vec![(0..n)
                .map(|i| {
                    if i == 0 {
                        (0.0, 0.0, 0.0)
                    } else {
                        (10.0 * i as f64, -5.0, 0.3 * i as f64)
                    }
                })
                .collect()],
            agent_types: Tensor::from_slice(&[0i64, 0, 1, 1])
                .view([1, 4])
                .to_device(device),
            agent_mask: mask_tensor(&[vec![true; n]], device)?,
            map: Some(&map),
        };
        let out = net.ego.forward_t(&input, false)?;
        let _ = out.cls.sum(Kind::Float).double_value(&[]);
        let t3 = Instant::now();
        times[0].push((t1 - t0).as_secs_f64() * 1e3);
        times[1].push((t2 - t1).as_secs_f64() * 1e3);
        times[2].push((t3 - t2).as_secs_f64() * 1e3);
        times[3].push((t3 - t0).as_secs_f64() * 1e3);
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    println!(
        "{} config on {device:?}, {} parameters, {} points, grid {} x {} features, {} threads, {} iterations (medians):",
        cfg.name,
        params,
        points,
        cfg.grid.feature_rows(),
        cfg.grid.feature_cols(),
        tch::get_num_threads(),
        iterations
    );
    let [a, b, c, d] = &mut times;
    println!("  agent: encode newest sweep     {:8.1} ms", median(a));
    println!("  agent: fuse {t} frames + compress {:8.1} ms", median(b));
    println!(
        "  ego: map input, fuse 4 agents, map attention, heads {:8.1} ms",
        median(c)
    );
    println!("  step total                     {:8.1} ms", median(d));
    Ok(())
}

/// `--device=NAME` (cargo bench passes `--bench` too, so flags are `--name=value`).
fn device_arg() -> Option<String> {
    std::env::args().find_map(|a| a.strip_prefix("--device=").map(str::to_owned))
}
