//! Timings of the network's parts on the CPU, for the lite and paper configurations,
//! with random inputs and weights (the cost does not depend on their values). These
//! were ignored tests before (issue 12); the measurements are the same.
//!
//! Run: `cargo bench -p v2xpnp-models --bench components -- [COMPONENT...]
//! [--config=lite|paper] [--reps=N]`, COMPONENT one of `voxelize`, `multi_agent`,
//! `temporal`, `window`, `warp`, `map` (default: all, in that order); `--config`
//! keeps one configuration (default both); `--reps` replaces every component's number
//! of timed runs. `TIMING_THREADS=N` sets libtorch's threads (default: libtorch's).
//!
//! - `voxelize`: a 220,160-point cloud (64 rings x 3,440 azimuths, in scan order,
//!   and the same count uniform over the grid in random order) into pillars: the mean
//!   of 20 runs with a fresh output (`voxelize`) and 20 reusing its buffers
//!   (`voxelize_into`), after one untimed run, plus one `to_tensors`.
//! - the others: `timing LABEL: X ms (best of N)`, the best of N runs (3 or 5) after
//!   one warm-up run, under `no_grad`; shapes in the labels.

use std::time::Instant;

use tch::{nn, Device, Kind, Tensor};
use v2xpnp_models::fusion::{max_fusion, MultiAgentAttention};
use v2xpnp_models::map::{MapBatch, MapBevAttention, MapEncoder, MapInput, MapPolyline};
use v2xpnp_models::temporal::TemporalAttention;
use v2xpnp_models::voxel::{Pillars, Voxelizer};
use v2xpnp_models::warp::warp_to_ego;
use v2xpnp_models::window::{SpatialHeads, WindowAttention};
use v2xpnp_models::ModelConfig;

type Result<T = ()> = std::result::Result<T, Box<dyn std::error::Error>>;

const COMPONENTS: [&str; 6] = [
    "voxelize",
    "multi_agent",
    "temporal",
    "window",
    "warp",
    "map",
];

const CPU: (Kind, Device) = (Kind::Float, Device::Cpu);

/// The parsed command line.
#[derive(Debug)]
struct Args {
    components: Vec<String>,
    configs: Vec<ModelConfig>,
    reps: Option<usize>,
}

impl Args {
    /// `reps` unless `--reps` replaced it.
    fn reps(&self, default: usize) -> usize {
        self.reps.unwrap_or(default)
    }
}

fn parse_args() -> Result<Args> {
    let mut components = Vec::new();
    let mut config = None;
    let mut reps = None;
    for a in std::env::args().skip(1) {
        if let Some(v) = a.strip_prefix("--config=") {
            config = Some(v.to_string());
        } else if let Some(v) = a.strip_prefix("--reps=") {
            reps = Some(v.parse()?);
        } else if a.starts_with("--") {
            // `cargo bench` passes `--bench`.
        } else if COMPONENTS.contains(&a.as_str()) {
            components.push(a);
        } else {
            return Err(format!("unknown component {a:?}, expected one of {COMPONENTS:?}").into());
        }
    }
    if components.is_empty() {
        components = COMPONENTS.iter().map(|c| c.to_string()).collect();
    }
    let configs = match config.as_deref() {
        None => vec![ModelConfig::lite(), ModelConfig::paper()],
        Some("lite") => vec![ModelConfig::lite()],
        Some("paper") => vec![ModelConfig::paper()],
        Some(other) => return Err(format!("--config={other}: expected lite or paper").into()),
    };
    Ok(Args {
        components,
        configs,
        reps,
    })
}

fn main() -> Result {
    let args = parse_args()?;
    for c in &args.components {
        match c.as_str() {
            "voxelize" => voxelize(&args)?,
            "multi_agent" => multi_agent(&args)?,
            "temporal" => temporal(&args)?,
            "window" => window(&args)?,
            "warp" => warp(&args)?,
            "map" => map(&args)?,
            _ => unreachable!("checked by parse_args"),
        }
    }
    Ok(())
}

/// Prints the best of `reps` runs of `f` (after one warm-up run), under `no_grad`,
/// with `TIMING_THREADS` libtorch threads when set.
fn time_it(label: &str, reps: usize, mut f: impl FnMut() -> Result) -> Result {
    let _guard = tch::no_grad_guard();
    if let Some(n) = std::env::var("TIMING_THREADS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        tch::set_num_threads(n);
    }
    f()?;
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        f()?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!("timing {label}: {:.1} ms (best of {reps})", best * 1e3);
    Ok(())
}

/// A spinning-LiDAR-like cloud: `rings x azimuths` points in scan order.
fn synthetic_cloud(rings: usize, azimuths: usize) -> (Vec<[f32; 3]>, Vec<f32>) {
    let mut pts = Vec::with_capacity(rings * azimuths);
    let mut inten = Vec::with_capacity(rings * azimuths);
    for a in 0..azimuths {
        let az = a as f32 / azimuths as f32 * std::f32::consts::TAU;
        for r in 0..rings {
            // Elevations from -25 to +3 degrees; sensor 1.8 m above the ground.
            let el = (-25.0 + 28.0 * r as f32 / rings as f32).to_radians();
            let range = if el < -0.01 {
                (1.8 / -el.tan()).min(120.0)
            } else {
                60.0 + r as f32
            };
            let z = (range * el.tan()).max(-1.8);
            pts.push([range * az.cos(), range * az.sin(), z]);
            inten.push((a % 7) as f32 / 7.0);
        }
    }
    (pts, inten)
}

/// The pillar voxelizer (plain Rust) on a 220k-point cloud, paper grid then lite.
fn voxelize(args: &Args) -> Result {
    let (scan, scan_i) = synthetic_cloud(64, 3440);
    // The same number of points spread uniformly over the grid, in random order
    // (the worst case for memory locality).
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let uniform: Vec<[f32; 3]> = (0..scan.len())
        .map(|_| {
            [
                next() * 140.0 - 70.0,
                next() * 80.0 - 40.0,
                next() * 4.0 - 3.0,
            ]
        })
        .collect();
    let clouds = [
        ("scan order", scan, scan_i.clone()),
        ("uniform random", uniform, scan_i),
    ];
    let runs = args.reps(20).max(1);
    for cfg in args.configs.iter().rev() {
        for (what, pts, inten) in &clouds {
            let v = Voxelizer::new(&cfg.grid, &cfg.pillars);
            let _ = v.voxelize(pts, inten)?;
            let t0 = Instant::now();
            let mut p = Pillars::default();
            for _ in 0..runs {
                p = v.voxelize(pts, inten)?;
            }
            let dt = t0.elapsed() / runs as u32;
            let t0 = Instant::now();
            for _ in 0..runs {
                v.voxelize_into(pts, inten, &mut p)?;
            }
            let dt_reuse = t0.elapsed() / runs as u32;
            let t1 = Instant::now();
            let t = p.to_tensors(Device::Cpu)?;
            let dt_t = t1.elapsed();
            println!(
                "{} ({what}): {} points -> {} pillars in {:?} fresh, {:?} reusing buffers (+ {:?} to tensors, {} values)",
                cfg.name,
                pts.len(),
                p.len(),
                dt,
                dt_reuse,
                dt_t,
                t.features.numel()
            );
        }
    }
    Ok(())
}

/// Multi-agent attention (whole and ego only) and max fusion over 4 and
/// `max_agents` agents.
fn multi_agent(args: &Args) -> Result {
    for cfg in &args.configs {
        let c = cfg.backbone.out_channels;
        let (h, w) = (cfg.grid.feature_rows(), cfg.grid.feature_cols());
        let vs = nn::VarStore::new(Device::Cpu);
        let m = MultiAgentAttention::new(vs.root() / "f", &cfg.fusion, c)?;
        for n in [4i64, cfg.fusion.max_agents as i64] {
            let x = Tensor::randn([1, n, c, h, w], CPU);
            let t = Tensor::from_slice(&[0i64, 0, 1, 0, 1][..n as usize]).view([1, n]);
            let a = Tensor::ones([1, n], (Kind::Bool, Device::Cpu));
            let cm = Tensor::ones([1, n, 1, h, w], (Kind::Bool, Device::Cpu));
            time_it(
                &format!("multi-agent {} [1, {n}, {c}, {h}, {w}]", cfg.name),
                args.reps(3),
                || {
                    let _ = m.forward_t(&x, &t, &a, &cm, false)?;
                    Ok(())
                },
            )?;
            time_it(
                &format!("multi-agent ego only {} [1, {n}, {c}, {h}, {w}]", cfg.name),
                args.reps(3),
                || {
                    let _ = m.forward_ego_t(&x, &t, &a, &cm, false)?;
                    Ok(())
                },
            )?;
            time_it(
                &format!("max fusion {} [1, {n}, {c}, {h}, {w}]", cfg.name),
                args.reps(3),
                || {
                    let _ = max_fusion(&x, &cm)?;
                    Ok(())
                },
            )?;
        }
    }
    Ok(())
}

/// Temporal attention over `history_frames` frames, and for one frame of them.
fn temporal(args: &Args) -> Result {
    for cfg in &args.configs {
        let c = cfg.backbone.out_channels;
        let (h, w) = (cfg.grid.feature_rows(), cfg.grid.feature_cols());
        let t = cfg.temporal.history_frames as i64;
        let vs = nn::VarStore::new(Device::Cpu);
        let m = TemporalAttention::new(vs.root() / "temporal", &cfg.temporal, c)?;
        let x = Tensor::randn([1, t, c, h, w], CPU);
        let mask = Tensor::ones([1, t], (Kind::Bool, Device::Cpu));
        // Ages 0, 0.5, 1, ... s.
        let ages = (Tensor::arange(t, CPU) * 0.5).view([1, t]);
        time_it(
            &format!("temporal {} [1, {t}, {c}, {h}, {w}]", cfg.name),
            args.reps(5),
            || {
                let _ = m.forward_t(&x, &ages, &mask, false)?;
                Ok(())
            },
        )?;
        time_it(
            &format!("temporal {} one frame of [1, {t}, {c}, {h}, {w}]", cfg.name),
            args.reps(5),
            || {
                let _ = m.forward_frame_t(&x, &ages, &mask, 0, false)?;
                Ok(())
            },
        )?;
    }
    Ok(())
}

/// Window attention with both head sets, over the frames of a history or the
/// agents of a fusion and over one map.
fn window(args: &Args) -> Result {
    for cfg in &args.configs {
        let c = cfg.backbone.out_channels;
        let (h, w) = (cfg.grid.feature_rows(), cfg.grid.feature_cols());
        for (heads, n) in [
            (
                SpatialHeads::AfterTemporal,
                cfg.temporal.history_frames as i64,
            ),
            (SpatialHeads::AfterTemporal, 1),
            (SpatialHeads::AfterFusion, 4),
            (SpatialHeads::AfterFusion, 1),
        ] {
            let vs = nn::VarStore::new(Device::Cpu);
            let m = WindowAttention::new(vs.root() / "s", &cfg.spatial, heads, c)?;
            let x = Tensor::randn([n, c, h, w], CPU);
            time_it(
                &format!("window {} {heads:?} [{n}, {c}, {h}, {w}]", cfg.name),
                args.reps(3),
                || {
                    let _ = m.forward_t(&x, false)?;
                    Ok(())
                },
            )?;
        }
    }
    Ok(())
}

/// Warping 4 feature maps into the ego's frame.
fn warp(args: &Args) -> Result {
    for cfg in &args.configs {
        let c = cfg.backbone.out_channels;
        let (h, w) = (cfg.grid.feature_rows(), cfg.grid.feature_cols());
        let x = Tensor::randn([4, c, h, w], CPU);
        let poses = [
            (0.0, 0.0, 0.0),
            (10.0, 2.0, 0.1),
            (-20.0, 5.0, 1.0),
            (30.0, -3.0, -0.5),
        ];
        time_it(
            &format!("warp {} [4, {c}, {h}, {w}]", cfg.name),
            args.reps(5),
            || {
                let _ = warp_to_ego(&x, &poses, &cfg.grid)?;
                Ok(())
            },
        )?;
    }
    Ok(())
}

/// A street grid: roads every 40 m over 320 x 240 m, each with two driving
/// centrelines, two boundaries and two sidewalks, points 1 m apart.
fn street_grid() -> Vec<MapPolyline> {
    let mut polys = Vec::new();
    for (lane, off) in [
        (1u8, -1.75),
        (1, 1.75),
        (5, -3.5),
        (5, 3.5),
        (2, -5.0),
        (2, 5.0),
    ] {
        for k in 0..7 {
            let y = -120.0 + 40.0 * k as f64 + off;
            polys.push((lane, (0..=320).map(|i| [-160.0 + i as f64, y]).collect()));
        }
        for k in 0..9 {
            let x = -160.0 + 40.0 * k as f64 + off;
            polys.push((lane, (0..=240).map(|i| [x, -120.0 + i as f64]).collect()));
        }
    }
    polys
}

/// The map branch on a street grid: building the input, the encoder and the
/// map-BEV attention.
fn map(args: &Args) -> Result {
    let polys = street_grid();
    for cfg in &args.configs {
        let mut m = None;
        time_it(&format!("map build {}", cfg.name), args.reps(5), || {
            m = Some(MapInput::build(
                &polys,
                (3.0, -7.0, 0.2),
                &cfg.grid,
                &cfg.map,
            )?);
            Ok(())
        })?;
        let m = m.ok_or("no map input")?;
        println!("  {} pieces", m.num_pieces());
        let c = cfg.backbone.out_channels;
        let vs = nn::VarStore::new(Device::Cpu);
        let enc = MapEncoder::new(vs.root() / "e", &cfg.map, c)?;
        let att = MapBevAttention::new(vs.root() / "a", &cfg.map, &cfg.grid, c)?;
        let batch = MapBatch::from_inputs(&[&m])?;
        let (h, w) = (cfg.grid.feature_rows(), cfg.grid.feature_cols());
        let bev = Tensor::randn([1, c, h, w], CPU);
        let mut tokens = None;
        time_it(&format!("map encoder {}", cfg.name), args.reps(5), || {
            tokens = Some(enc.forward_t(&batch.pieces, &batch.piece_mask, false)?);
            Ok(())
        })?;
        let tokens = tokens.ok_or("no map tokens")?;
        time_it(
            &format!("map-BEV attention {} [1, {c}, {h}, {w}]", cfg.name),
            args.reps(5),
            || {
                let _ = att.forward_t(&bev, &tokens, &batch, false)?;
                Ok(())
            },
        )?;
    }
    Ok(())
}
