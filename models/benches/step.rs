//! Per-step inference cost (issue 4 item 8): one agent's `AgentEncoder` step (voxelize
//! and encode the newest sweep, warp and fuse 5 history frames, compress) plus the
//! ego's `EgoFusion` over 4 agents, with random weights (speed does not depend on them).
//!
//! Run: `cargo bench -p v2xpnp-models --bench step -- [lite|paper] [points] [iterations]
//! [--device=cpu|cuda|cuda:N]` (default cpu; a CUDA device without a GPU or in a
//! CPU-only build fails with the reason, as everywhere: `device::parse_device`).

use tch::nn;
use v2xpnp_models::device::parse_device;
use v2xpnp_models::network::{FusionMode, V2xpnp};
use v2xpnp_models::synthetic::measure_step;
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
    tch::manual_seed(0);
    let vs = nn::VarStore::new(device);
    let net = V2xpnp::new(&vs, &cfg, FusionMode::Attention)?;
    let params: i64 = vs
        .trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum();

    let steps = measure_step(&net, &cfg, device, points, 0, iterations)?;
    let t = cfg.temporal.history_frames;
    let mut times: [Vec<f64>; 4] = [
        steps.iter().map(|s| s.encode_sweep).collect(),
        steps.iter().map(|s| s.fuse_history_compress).collect(),
        steps.iter().map(|s| s.fusion).collect(),
        steps.iter().map(|s| s.total()).collect(),
    ];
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
