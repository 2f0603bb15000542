//! The real per-step cost on a scenario bag, through the runtime the nodes run: one
//! agent's step (cloud into the model frame, encode, fuse its `T` history frames,
//! compress) and the ego's fusion of every agent in range with the map, decoding and
//! NMS included, with trained weights. Also multi-step communication: the sender
//! compresses only its new frame, the ego fuses every agent's `T` frames over time and
//! then over agents.
//!
//! Run: `cargo bench -p v2xpnp-pipeline --bench bag_step -- BAG WEIGHTS [steps]
//! [--device=cpu|cuda|cuda:N]` (default: bags/sample_vc.mcap,
//! models/weights/lite.safetensors, cpu; a CUDA device without a GPU or in a CPU-only
//! build fails with the reason: `v2xpnp_models::device::parse_device`).

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::{AgentFeature, AgentFrames, History, Runtime, SentFrame};
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::scene::{agent_type, map_polylines, ModelSweep};

fn main() -> anyhow::Result<()> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let bag_path = args
        .first()
        .map_or(root.join("bags/sample_vc.mcap"), PathBuf::from);
    let weights = args
        .get(1)
        .map_or(root.join("models/weights/lite.safetensors"), PathBuf::from);
    let max_steps: usize = args.get(2).map_or(Ok(usize::MAX), |s| s.parse())?;
    // `--device=NAME` (cargo bench passes `--bench` too, so flags are `--name=value`).
    let device = std::env::args()
        .find_map(|a| a.strip_prefix("--device=").map(str::to_owned))
        .unwrap_or_else(|| "cpu".to_owned());
    let device = v2xpnp_models::device::parse_device(&device)?;
    let cfg = ModelConfig::lite();
    let rt = Runtime::load(&cfg, Some(&weights), device, FusionMode::Attention)?;
    let bag = ScenarioBag::open(&bag_path)?;
    let map = bag.map.as_ref().map(map_polylines);
    let sample_cfg = SampleConfig {
        require_full_history: false,
        ..SampleConfig::default()
    };
    let period_ns = (cfg.temporal.frame_period_secs * 1e9).round() as i64;
    let t = cfg.temporal.history_frames;
    let mut histories: Vec<History> = bag.agents.iter().map(|_| History::new()).collect();
    let mut times: [Vec<f64>; 4] = Default::default();
    // Multi-step: the sender's compression of its new frame, the ego's fusion.
    let mut ms_times: [Vec<f64>; 2] = Default::default();
    let mut sent: Vec<HashMap<i64, tch::Tensor>> =
        bag.agents.iter().map(|_| HashMap::new()).collect();
    let mut frames_of = Vec::new();
    let mut points = VecDeque::new();
    for stamp in bag.step_stamps(&sample_cfg).into_iter().take(max_steps) {
        let mut feats = Vec::new();
        for (a, history) in histories.iter_mut().enumerate() {
            let sweep = bag.sweep(a, stamp)?.context("a sweep")?;
            let t0 = Instant::now();
            let s = ModelSweep::from_sweep(&sweep);
            let frame = rt.encode_frame(s.stamp_ns, s.pose, &s.xyz_m, &s.intensity)?;
            let t1 = Instant::now();
            history.push(frame, period_ns * t as i64)?;
            let slots = history.slots(t, period_ns, period_ns / 4);
            let pose = history.slots(1, period_ns, 0)[0]
                .map(|f| f.pose)
                .context("pose")?;
            let feature = rt.agent_feature(&slots)?;
            let t2 = Instant::now();
            let newest = slots.last().copied().flatten().context("the new frame")?;
            let message = rt.frame_message(newest)?;
            if a == bag.ego {
                ms_times[0].push(t2.elapsed().as_secs_f64() * 1e3);
            }
            sent[a].insert(newest.stamp_ns, message);
            sent[a].retain(|k, _| *k >= newest.stamp_ns - period_ns * t as i64);
            frames_of.push(AgentFrames {
                agent_type: agent_type(&bag.agents[a]),
                frames: slots
                    .iter()
                    .map(|f| {
                        f.map(|f| SentFrame {
                            stamp_ns: f.stamp_ns,
                            pose: f.pose,
                            feature: sent[a][&f.stamp_ns].shallow_clone(),
                        })
                    })
                    .collect(),
            });
            if a == bag.ego {
                times[0].push((t1 - t0).as_secs_f64() * 1e3);
                times[1].push((t2 - t1).as_secs_f64() * 1e3);
                points.push_back(sweep.xyz_m.len());
            }
            feats.push(AgentFeature {
                agent_type: agent_type(&bag.agents[a]),
                pose,
                feature,
            });
        }
        feats.swap(0, bag.ego);
        let n = feats.len();
        let t2 = Instant::now();
        let dets = rt.fuse(&feats, map.as_deref())?;
        let t3 = Instant::now();
        times[2].push((t3 - t2).as_secs_f64() * 1e3);
        times[3].push(
            times[0].last().copied().unwrap_or(0.0)
                + times[1].last().copied().unwrap_or(0.0)
                + (t3 - t2).as_secs_f64() * 1e3,
        );
        let _ = (n, dets.len());
        frames_of.swap(0, bag.ego);
        let t4 = Instant::now();
        let _ = rt.fuse_multi_step(&frames_of, map.as_deref())?;
        ms_times[1].push(t4.elapsed().as_secs_f64() * 1e3);
        frames_of.clear();
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
    };
    println!(
        "{} on {} ({} steps, {} agents, ~{} points per ego sweep, {} torch threads), medians:",
        cfg.name,
        bag_path.display(),
        times[0].len(),
        bag.agents.len(),
        points.iter().sum::<usize>() / points.len().max(1),
        tch::get_num_threads()
    );
    let [a, b, c, d] = &mut times;
    println!(
        "  agent: cloud to model frame + encode    {:8.1} ms",
        median(a)
    );
    println!(
        "  agent: fuse {t} frames + compress        {:8.1} ms",
        median(b)
    );
    println!(
        "  ego: fuse all agents + map + decode/NMS {:8.1} ms",
        median(c)
    );
    println!(
        "  one agent step + ego fusion             {:8.1} ms",
        median(d)
    );
    let [e, f] = &mut ms_times;
    println!(
        "  multi-step agent: compress the new frame {:7.1} ms",
        median(e)
    );
    println!(
        "  multi-step ego: {t} frames x all agents   {:8.1} ms",
        median(f)
    );
    Ok(())
}
