//! Prints one step's detections and ground truth (debugging aid):
//! `cargo run --release -p v2xpnp-pipeline --example dump_step -- BAG WEIGHTS [STEP]`.
use std::path::PathBuf;

use anyhow::Context as _;

use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::scene::{agent_type, map_polylines, participants, ModelSweep};
use v2xpnp_pipeline::scoring::ground_truth_boxes;
use v2xpnp_vocab::CollaborationMode;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let bag = ScenarioBag::open(&PathBuf::from(&args[1]))?;
    let rt = Runtime::load(
        &ModelConfig::lite(),
        Some(&PathBuf::from(&args[2])),
        tch::Device::Cpu,
        FusionMode::Attention,
    )?;
    let k: usize = args.get(3).map_or(Ok(5), |s| s.parse())?;
    let cfg = SampleConfig::default();
    let t = bag.step_stamps(&cfg)[k];
    let (ego, parts) = participants(CollaborationMode::Vc, &bag).context("no VC ego")?;
    let s = ModelSweep::from_sweep(&bag.sweep(ego, t)?.context("no ego sweep")?);
    println!(
        "ego pose {:?}, {} points, z range {:?}",
        s.pose,
        s.xyz_m.len(),
        s.xyz_m
            .iter()
            .fold((f32::MAX, f32::MIN), |a, p| (a.0.min(p[2]), a.1.max(p[2])))
    );
    let f = rt.encode_frame(s.stamp_ns, s.pose, &s.xyz_m, &s.intensity)?;
    let feat = rt.agent_feature(&[Some(&f)])?;
    let map = bag.map.as_ref().map(map_polylines);
    let dets = rt.fuse(
        &[v2xpnp_models::runtime::AgentFeature {
            agent_type: agent_type(&bag.agents[ego]),
            pose: s.pose,
            feature: feat,
        }],
        map.as_deref(),
    )?;
    // Multi-step with the ego alone: its T frames.
    let period = (rt.cfg().temporal.frame_period_secs * 1e9).round() as u64;
    let tt = rt.cfg().temporal.history_frames as u64;
    let mut frames = Vec::new();
    for k in (0..tt).rev() {
        let st = t - k * period;
        let sw = ModelSweep::from_sweep(&bag.sweep(ego, st)?.context("no ego sweep")?);
        let ff = rt.encode_frame(sw.stamp_ns, sw.pose, &sw.xyz_m, &sw.intensity)?;
        frames.push(Some(v2xpnp_models::runtime::SentFrame {
            stamp_ns: ff.stamp_ns,
            pose: ff.pose,
            feature: rt.frame_message(&ff)?,
        }));
    }
    let ms = rt.fuse_multi_step(
        &[v2xpnp_models::runtime::AgentFrames {
            agent_type: agent_type(&bag.agents[ego]),
            frames,
        }],
        map.as_deref(),
    )?;
    println!(
        "multi-step (ego alone): {} detections, best score {:.2}",
        ms.len(),
        ms.iter().map(|d| d.score).fold(0.0f32, f32::max)
    );
    let names: Vec<&str> = parts.iter().map(|&i| bag.agents[i].name.as_str()).collect();
    let gts = ground_truth_boxes(&bag.objects_at(t, &cfg), &bag.agents[ego].name, &names);
    println!("{} detections", dets.len());
    for d in dets.iter().take(15) {
        println!(
            "det {:?} score {:.2} local {:?}",
            d.center_m,
            d.score,
            d.box7_in(&s.pose)
        );
    }
    for g in gts.iter().take(15) {
        println!(
            "gt {:?} l {:.1} w {:.1} yaw {:.2}",
            g.bbox.center_xy, g.bbox.length, g.bbox.width, g.bbox.yaw
        );
    }
    Ok(())
}
