//! Does fusion use the peers? Recall of ground-truth vehicles split by who sees
//! them (the VC ego itself, or only its peers), for no fusion, V2XPnP (one-step)
//! and late fusion: a detection of score >= 0.2 whose centre is within 2 m (debugging
//! aid; `v2xpnp eval` has the real metrics):
//! `cargo run --release -p v2xpnp-pipeline --example peer_recall -- WEIGHTS BAG...`.
use std::collections::hash_map::Entry;
use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::Context as _;
use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::{AgentFeature, Detection, FrameFeature, Runtime};
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::scene::{
    agent_type, map_polylines, participants, ModelSweep, VEHICLE_CLASSES,
};
use v2xpnp_vocab::CollaborationMode;

fn hit(dets: &[Detection], c: [f64; 3]) -> bool {
    dets.iter()
        .any(|d| (d.center_m[0] - c[0]).hypot(d.center_m[1] - c[1]) <= 2.0)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let weights = PathBuf::from(args.first().context("WEIGHTS BAG...")?);
    let cfg = ModelConfig::lite();
    let rt = Runtime::load(
        &cfg,
        Some(&weights),
        tch::Device::Cpu,
        FusionMode::Attention,
    )?;
    let period = (cfg.temporal.frame_period_secs * 1e9).round() as u64;
    let t_frames = cfg.temporal.history_frames as u64;
    let sample_cfg = SampleConfig {
        history_frames: cfg.temporal.history_frames,
        ..SampleConfig::default()
    };
    // [ego-seen, peer-only] x [no fusion, v2xpnp, late]: (hits, total)
    let mut counts = [[(0usize, 0usize); 3]; 2];
    for path in &args[1..] {
        let bag = ScenarioBag::open(&PathBuf::from(path))?;
        let map = bag.map.as_ref().map(map_polylines);
        let (ego, all) = participants(CollaborationMode::Vc, &bag).context("no VC ego")?;
        let mut frames: HashMap<(usize, u64), Option<FrameFeature>> = HashMap::new();
        for t in bag.step_stamps(&sample_cfg) {
            let mut feats = Vec::new();
            for &a in &all {
                let stamps: Vec<u64> = (0..t_frames).rev().map(|k| t - k * period).collect();
                for &s in &stamps {
                    if let Entry::Vacant(slot) = frames.entry((a, s)) {
                        let f = match bag.sweep(a, s)? {
                            Some(sw) => {
                                let m = ModelSweep::from_sweep(&sw);
                                Some(rt.encode_frame(m.stamp_ns, m.pose, &m.xyz_m, &m.intensity)?)
                            }
                            None => None,
                        };
                        slot.insert(f);
                    }
                }
                let slots: Vec<Option<&FrameFeature>> =
                    stamps.iter().map(|s| frames[&(a, *s)].as_ref()).collect();
                let Some(Some(current)) = slots.last() else {
                    continue;
                };
                feats.push(AgentFeature {
                    agent_type: agent_type(&bag.agents[a]),
                    pose: current.pose,
                    feature: rt.agent_feature(&slots)?,
                });
            }
            if feats.is_empty() {
                continue;
            }
            let ego_pose = feats[0].pose;
            feats.retain(|f| f.pose.distance(&ego_pose) <= cfg.fusion.comm_range_m);
            let names: Vec<&str> = all.iter().map(|&a| bag.agents[a].name.as_str()).collect();
            let ego_name = bag.agents[ego].name.as_str();
            let nf = rt.fuse(&feats[..1], map.as_deref())?;
            let v2x = rt.fuse(&feats, map.as_deref())?;
            let mut late = Vec::new();
            for f in &feats {
                late.extend(rt.fuse(std::slice::from_ref(f), map.as_deref())?);
            }
            for o in bag.objects_at(t, &sample_cfg) {
                if !VEHICLE_CLASSES.contains(&o.class) || o.agent_id == ego_name {
                    continue;
                }
                if !o.seen_by.iter().any(|s| names.contains(&s.as_str())) {
                    continue;
                }
                let [lx, ly] = ego_pose.to_local([o.center_m[0], o.center_m[1]]);
                if lx.abs() > 70.0 || ly.abs() > 40.0 {
                    continue;
                }
                let group = usize::from(!o.seen_by.iter().any(|s| s == ego_name));
                for (m, dets) in [&nf, &v2x, &late].into_iter().enumerate() {
                    counts[group][m].1 += 1;
                    if hit(dets, o.center_m) {
                        counts[group][m].0 += 1;
                    }
                }
            }
        }
    }
    for (g, label) in ["seen by the ego", "seen only by peers"].iter().enumerate() {
        let r = |m: usize| 100.0 * counts[g][m].0 as f64 / counts[g][m].1.max(1) as f64;
        println!(
            "{label:>20}: {} objects; recall (2 m) no fusion {:.1} %, V2XPnP {:.1} %, late {:.1} %",
            counts[g][0].1,
            r(0),
            r(1),
            r(2)
        );
    }
    Ok(())
}
