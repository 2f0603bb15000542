//! Where single-agent boxes go wrong (debugging aid; `v2xpnp eval` has the real
//! metrics): for every ground-truth vehicle the VC ego sees, the best-IoU detection
//! of no fusion within 4 m, and its errors in the object's own frame (along, across,
//! heading modulo pi, length, width), split by how many points hit the object:
//! `cargo run --release -p v2xpnp-pipeline --example box_errors -- CONFIG WEIGHTS BAG...`.
use std::path::PathBuf;

use anyhow::Context as _;
use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_eval::iou::{iou, Box2};
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::{AgentFeature, FrameFeature, Runtime};
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::scene::{agent_type, is_vehicle, map_polylines, participants, ModelSweep};
use v2xpnp_vocab::wrap_angle;
use v2xpnp_vocab::CollaborationMode;

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let cfg = ModelConfig::load(&PathBuf::from(
        args.first().context("CONFIG WEIGHTS BAG...")?,
    ))?;
    let rt = Runtime::load(
        &cfg,
        Some(&PathBuf::from(args.get(1).context("WEIGHTS")?)),
        tch::Device::Cpu,
        FusionMode::Attention,
    )?;
    let detector_only = std::env::var("DETECTOR_ONLY").is_ok();
    let period = (cfg.temporal.frame_period_secs * 1e9).round() as u64;
    let tf = cfg.temporal.history_frames as u64;
    let sample_cfg = SampleConfig {
        history_frames: cfg.temporal.history_frames,
        ..SampleConfig::default()
    };
    // rows: along, across, |dyaw|, dl, dw, iou, score
    let mut rows: Vec<[f64; 11]> = Vec::new();
    let (mut n_gt, mut n_missed, mut n_det, mut n_fp) = (0usize, 0usize, 0usize, 0usize);
    let mut fp_scores = Vec::new();
    for path in &args[2..] {
        let bag = ScenarioBag::open(&PathBuf::from(path))?;
        let map = bag.map.as_ref().map(map_polylines);
        let (ego, _) = participants(CollaborationMode::Vc, &bag).context("no VC ego")?;
        let ego_name = bag.agents[ego].name.clone();
        for t in bag.step_stamps(&sample_cfg) {
            let objects = bag.objects_at(t, &sample_cfg);
            let mut frames: Vec<Option<FrameFeature>> = Vec::new();
            for k in (0..tf).rev() {
                let f = match t.checked_sub(k * period) {
                    Some(st) => match bag.sweep(ego, st)? {
                        Some(sw) => {
                            let s = ModelSweep::from_sweep(&sw);
                            Some(rt.encode_frame(s.stamp_ns, s.pose, &s.xyz_m, &s.intensity)?)
                        }
                        None => None,
                    },
                    None => None,
                };
                frames.push(f);
            }
            let Some(Some(cur)) = frames.last() else {
                continue;
            };
            let pose = cur.pose;
            let slots: Vec<Option<&FrameFeature>> = frames.iter().map(|f| f.as_ref()).collect();
            let dets = if detector_only {
                let out = tch::no_grad(|| rt.net.ego.heads().forward(&cur.bev))?;
                v2xpnp_models::decode::decode(&out, &rt.anchors, &rt.cfg().post)?
                    .into_iter()
                    .next()
                    .unwrap_or_default()
                    .iter()
                    .map(|d| v2xpnp_models::runtime::Detection::from_local(d, &pose))
                    .collect()
            } else {
                let feature = rt.agent_feature(&slots)?;
                rt.fuse(
                    &[AgentFeature {
                        agent_type: agent_type(&bag.agents[ego]),
                        pose,
                        feature,
                    }],
                    map.as_deref(),
                )?
            };
            let gts: Vec<_> = objects
                .iter()
                .filter(|o| is_vehicle(o.class) && o.agent_id != ego_name)
                .filter(|o| o.seen_by.contains(&ego_name))
                .filter(|o| {
                    let l = pose.to_local([o.center_m[0], o.center_m[1]]);
                    l[0].abs() <= 70.0 && l[1].abs() <= 40.0
                })
                .collect();
            let dboxes: Vec<Box2> = dets
                .iter()
                .map(|d| {
                    Box2::new(
                        [d.center_m[0], d.center_m[1]],
                        d.size_m[0],
                        d.size_m[1],
                        d.yaw_rad,
                    )
                })
                .collect();
            let mut used = vec![false; dets.len()];
            for g in &gts {
                n_gt += 1;
                let gb = Box2::new(
                    [g.center_m[0], g.center_m[1]],
                    g.size_m[0],
                    g.size_m[1],
                    g.yaw_rad,
                );
                let best = dets
                    .iter()
                    .enumerate()
                    .filter(|(_, d)| {
                        (d.center_m[0] - g.center_m[0]).hypot(d.center_m[1] - g.center_m[1]) < 4.0
                    })
                    .map(|(i, _)| (i, iou(&dboxes[i], &gb)))
                    .max_by(|a, b| {
                        dets[a.0]
                            .score
                            .total_cmp(&dets[b.0].score)
                            .then(a.1.total_cmp(&b.1))
                    });
                let Some((i, io)) = best else {
                    n_missed += 1;
                    continue;
                };
                used[i] = true;
                let d = &dets[i];
                let (dx, dy) = (d.center_m[0] - g.center_m[0], d.center_m[1] - g.center_m[1]);
                let (c, s) = (g.yaw_rad.cos(), g.yaw_rad.sin());
                let along = dx * c + dy * s;
                let across = -dx * s + dy * c;
                let dyaw = wrap_angle(2.0 * (d.yaw_rad - g.yaw_rad)).abs() / 2.0;
                let l = pose.to_local([g.center_m[0], g.center_m[1]]);
                let range = l[0].hypot(l[1]);
                rows.push([
                    along,
                    across,
                    dyaw.to_degrees(),
                    d.size_m[0] - g.size_m[0],
                    d.size_m[1] - g.size_m[1],
                    io,
                    f64::from(d.score),
                    range,
                    {
                        let (c, s) = (pose.yaw.cos(), pose.yaw.sin());
                        dx * c + dy * s
                    },
                    {
                        let (c, s) = (pose.yaw.cos(), pose.yaw.sin());
                        -dx * s + dy * c
                    },
                    g.velocity_mps[0].hypot(g.velocity_mps[1]),
                ]);
            }
            n_det += dets.len();
            for (i, u) in used.iter().enumerate() {
                if !u {
                    n_fp += 1;
                    fp_scores.push(f64::from(dets[i].score));
                }
            }
        }
    }
    println!("gt {n_gt}, missed (no detection within 4 m) {n_missed}, detections {n_det}, unmatched detections {n_fp}");
    let names = [
        "along m",
        "across m",
        "|dyaw| deg",
        "dl m",
        "dw m",
        "iou",
        "score",
        "range m",
        "ego dx",
        "ego dy",
        "speed",
    ];
    for (k, name) in names.iter().enumerate() {
        let mut v: Vec<f64> = rows.iter().map(|r| r[k]).collect();
        let mut a: Vec<f64> = v.iter().map(|x| x.abs()).collect();
        println!(
            "{name:>10}: p10 {:+.2} p50 {:+.2} p90 {:+.2} | |.| p50 {:.2} p90 {:.2}",
            pct(&mut v, 0.1),
            pct(&mut v, 0.5),
            pct(&mut v, 0.9),
            pct(&mut a, 0.5),
            pct(&mut a, 0.9)
        );
    }
    let good = rows.iter().filter(|r| r[5] >= 0.5).count();
    let yaw_bad = rows.iter().filter(|r| r[2] > 20.0).count();
    println!(
        "matched {} with iou>=0.5 {good}, heading off by >20 deg {yaw_bad}",
        rows.len()
    );
    for lo in [0.0, 20.0, 40.0] {
        let sel: Vec<&[f64; 11]> = rows
            .iter()
            .filter(|r| r[7] >= lo && r[7] < lo + 20.0)
            .collect();
        let g = sel.iter().filter(|r| r[5] >= 0.5).count();
        let mut ctr: Vec<f64> = sel.iter().map(|r| r[0].hypot(r[1])).collect();
        println!(
            "range {lo}-{}: matched {} iou>=0.5 {g} centre err p50 {:.2}",
            lo + 20.0,
            sel.len(),
            pct(&mut ctr, 0.5)
        );
    }
    for (lo, hi) in [(0.0, 0.5), (0.5, 100.0)] {
        let sel: Vec<&[f64; 11]> = rows.iter().filter(|r| r[10] >= lo && r[10] < hi).collect();
        let g = sel.iter().filter(|r| r[5] >= 0.5).count();
        let mut al: Vec<f64> = sel.iter().map(|r| r[0]).collect();
        let mut ac: Vec<f64> = sel.iter().map(|r| r[1]).collect();
        println!(
            "speed {lo}-{hi}: matched {} iou>=0.5 {g} along p50 {:+.2} across p50 {:+.2}",
            sel.len(),
            pct(&mut al, 0.5),
            pct(&mut ac, 0.5)
        );
    }
    println!(
        "unmatched detection score p50 {:.2} p90 {:.2}",
        pct(&mut fp_scores, 0.5),
        pct(&mut fp_scores, 0.9)
    );
    Ok(())
}
