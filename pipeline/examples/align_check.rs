//! Alignment check (debugging aid): per agent, its points inside the ground-truth
//! boxes, counted from its own frame and after moving them into the VC ego's frame
//! (the early-fusion path; the two counts must agree), and z percentiles:
//! `cargo run --release -p v2xpnp-pipeline --example align_check -- BAG [STEP]`.
use std::path::PathBuf;

use anyhow::Context as _;

use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_pipeline::scene::{participants, ModelSweep};
use v2xpnp_vocab::{AgentType, CollaborationMode};

fn inside(p: [f64; 3], o: &v2xpnp_data::GtObject) -> bool {
    let (s, c) = o.yaw_rad.sin_cos();
    let (dx, dy) = (p[0] - o.center_m[0], p[1] - o.center_m[1]);
    let (lx, ly) = (c * dx + s * dy, -s * dx + c * dy);
    lx.abs() <= o.size_m[0] / 2.0 + 0.1
        && ly.abs() <= o.size_m[1] / 2.0 + 0.1
        && (p[2] - o.center_m[2]).abs() <= o.size_m[2] / 2.0 + 0.1
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let bag = ScenarioBag::open(&PathBuf::from(&args[1]))?;
    let k: usize = args.get(2).map_or(Ok(5), |s| s.parse())?;
    let cfg = SampleConfig::default();
    let t = bag.step_stamps(&cfg)[k];
    let objects = bag.objects_at(t, &cfg);
    let (ego, _) = participants(CollaborationMode::Vc, &bag).context("no VC ego")?;
    let ego_s = ModelSweep::from_sweep(&bag.sweep(ego, t)?.context("no ego sweep")?);
    for a in 0..bag.agents.len() {
        let Some(raw) = bag.sweep(a, t)? else {
            continue;
        };
        let s = ModelSweep::from_sweep(&raw);
        let mut z: Vec<f32> = s.xyz_m.iter().map(|p| p[2]).collect();
        z.sort_by(|a, b| a.total_cmp(b));
        let pct = |q: f64| z[((z.len() - 1) as f64 * q) as usize];
        // own points in map
        let iso = s.pose.isometry();
        let in_map: Vec<[f64; 3]> = s
            .xyz_m
            .iter()
            .map(|p| {
                let q = iso * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [q.x, q.y, q.z]
            })
            .collect();
        // moved into ego frame then back to map through the ego pose
        let (mut mv, mut mi) = (Vec::new(), Vec::new());
        s.moved_to(&ego_s.pose, &mut mv, &mut mi);
        let eiso = ego_s.pose.isometry();
        let via_ego: Vec<[f64; 3]> = mv
            .iter()
            .map(|p| {
                let q = eiso * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [q.x, q.y, q.z]
            })
            .collect();
        let name = &bag.agents[a].name;
        let mut total = 0;
        let mut total_ego = 0;
        let mut seen = 0;
        let mut seen_with_pts = 0;
        for o in &objects {
            let n = in_map.iter().filter(|p| inside(**p, o)).count();
            let m = via_ego.iter().filter(|p| inside(**p, o)).count();
            total += n;
            total_ego += m;
            if o.seen_by.iter().any(|x| x == name) {
                seen += 1;
                if n > 0 {
                    seen_with_pts += 1;
                }
            }
        }
        println!(
            "{name} rsu={} pose ({:.1},{:.1},{:.2},{:.2}) pts {} z p1 {:.2} p50 {:.2} p99 {:.2}; in boxes {total} (via ego {total_ego}); seen {seen} with points {seen_with_pts}",
            bag.agents[a].kind == AgentType::Rsu, s.pose.x, s.pose.y, s.pose.z, s.pose.yaw, s.xyz_m.len(), pct(0.01), pct(0.5), pct(0.99)
        );
    }
    println!("{} objects", objects.len());
    Ok(())
}
