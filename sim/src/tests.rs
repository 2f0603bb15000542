//! Scenario-level tests. The occlusion test needs full 128-beam sweeps over many
//! frames and only runs in release builds: `cargo test -p v2xpnp-sim --release`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test

use std::collections::BTreeSet;

use crate::geom::Obb2;
use crate::*;
use v2xpnp_vocab::AgentType;

fn small(preset: Preset, seed: u64, secs: f64, beams: u16) -> ScenarioConfig {
    let mut cfg = ScenarioConfig::preset(preset);
    cfg.seed = seed;
    cfg.duration_secs = secs;
    cfg.cav_lidar.beams = beams;
    cfg.rsu_lidar.beams = beams;
    cfg
}

fn bev(o: &ObjectState, shrink: f64) -> Obb2 {
    Obb2 {
        center: [o.center_m.x, o.center_m.y],
        half: [
            (o.size_m.x / 2.0 - shrink).max(0.05),
            (o.size_m.y / 2.0 - shrink).max(0.05),
        ],
        yaw: o.yaw_rad,
    }
}

#[test]
fn presets_construct_and_run_a_few_frames() {
    for p in Preset::ALL {
        let sc = Scenario::new(small(p, 3, 0.3, 16)).unwrap_or_else(|e| panic!("{p}: {e}"));
        assert_eq!(sc.frame_count(), 3);
        assert_eq!(sc.trajectory_len(), 3 + 30, "{p}: 3 s of futures");
        assert_eq!(sc.agents()[sc.ego()].name, sc.config().ego);
        let frames: Vec<Frame> = sc.frames().collect();
        assert_eq!(frames.len(), 3);
        for (k, f) in frames.iter().enumerate() {
            assert_eq!(f.index, k);
            assert_eq!(f.stamp_ns, DEFAULT_START_STAMP_NS + k as u64 * 100_000_000);
            assert!(f.objects.len() > 40, "{p}: {} objects", f.objects.len());
            assert_eq!(f.agents.len(), sc.agents().len());
            for a in &f.agents {
                assert!(
                    a.cloud.len() > 1000,
                    "{p}: agent {} has {} points",
                    a.agent,
                    a.cloud.len()
                );
                assert_eq!(a.points_on_object.len(), f.objects.len());
                assert!(
                    a.sees.iter().any(|&s| s),
                    "{p}: agent {} sees nothing",
                    a.agent
                );
            }
        }
        let kinds: Vec<AgentType> = sc.agents().iter().map(|a| a.kind).collect();
        for (a, kind) in sc.agents().iter().zip(kinds) {
            assert_eq!(a.id >= 0, kind == AgentType::Cav, "V2X-Real id convention");
            assert_eq!(a.object_id.is_some(), kind == AgentType::Cav);
        }
    }
    assert!(Scenario::new(small(Preset::Vc, 0, 0.1, 8))
        .unwrap()
        .frame(1)
        .is_err());
}

#[test]
fn map_is_connected_and_has_the_lane_types() {
    for p in Preset::ALL {
        let sc = Scenario::new(small(p, 0, 0.1, 8)).unwrap();
        let map = sc.map();
        for (i, pl) in map.polylines.iter().enumerate() {
            assert_eq!(pl.id as usize, i);
            assert!(pl.points_m.len() >= 2);
            for w in pl.points_m.windows(2) {
                let d = (w[1] - w[0]).xy().norm();
                assert!(d <= MAP_POINT_SPACING_M + 1e-9, "{p}: spacing {d}");
            }
            for pt in &pl.points_m {
                assert!(
                    (pt.z - sc.terrain().height_m(pt.x, pt.y)).abs() < 1e-9,
                    "on the terrain"
                );
            }
            for &s in &pl.successors {
                let next = &map.polylines[s as usize];
                assert_eq!(next.lane_type, LaneType::Driving);
                let gap = (next.points_m[0] - pl.points_m[pl.points_m.len() - 1]).norm();
                assert!(gap < 1e-6, "{p}: {i} -> {s} gap {gap}");
            }
        }
        // every driving lane leads somewhere or leaves the map at an arm's end
        for pl in map.of_type(LaneType::Driving) {
            let end = pl.points_m[pl.points_m.len() - 1];
            let at_edge = end.xy().coords.norm() > sc.config().world.arm_length_m - 1.0;
            assert!(
                !pl.successors.is_empty() || at_edge,
                "{p}: dead end {}",
                pl.id
            );
        }
        let types: BTreeSet<LaneType> = map.polylines.iter().map(|p| p.lane_type).collect();
        for t in [
            LaneType::Driving,
            LaneType::Boundary,
            LaneType::Sidewalk,
            LaneType::Crosswalk,
        ] {
            assert!(types.contains(&t), "{p}: no {t:?}");
        }
        let edge = match sc.config().world.layout {
            Layout::Crossroads | Layout::TJunction => LaneType::ParkingLane,
            Layout::Corridor | Layout::Roundabout => LaneType::Shoulder,
        };
        assert!(types.contains(&edge), "{p}: no {edge:?}");
        for c in map.of_type(LaneType::Crosswalk) {
            assert_eq!(
                c.points_m[0],
                c.points_m[c.points_m.len() - 1],
                "closed outline"
            );
        }
        assert!(!sc.buildings().is_empty());
    }
}

/// Pairs of road-user boxes (at least one moving) that overlap in the ground plane,
/// each shrunk by 10 cm, over the whole trajectory table.
fn vehicle_overlaps(sc: &Scenario) -> (usize, usize) {
    let mut overlaps = 0;
    let mut pairs = 0;
    for k in 0..sc.trajectory_len() {
        let veh: Vec<&ObjectState> = sc
            .objects(k)
            .unwrap_or_default()
            .iter()
            .filter(|o| o.class.is_road_user())
            .collect();
        for i in 0..veh.len() {
            for j in i + 1..veh.len() {
                if veh[i].is_static && veh[j].is_static {
                    continue;
                }
                pairs += 1;
                if bev(veh[i], 0.1).overlaps(&bev(veh[j], 0.1)) {
                    overlaps += 1;
                }
            }
        }
    }
    (overlaps, pairs)
}

#[test]
fn moving_vehicles_do_not_collide() {
    let seeds = if cfg!(debug_assertions) { 0..2 } else { 0..8 };
    for p in Preset::ALL {
        for seed in seeds.clone() {
            let sc = Scenario::new(small(p, seed, 20.0, 8)).unwrap();
            let (overlaps, pairs) = vehicle_overlaps(&sc);
            assert_eq!(
                overlaps, 0,
                "{p} seed {seed}: {overlaps} overlapping pair-frames of {pairs}"
            );
        }
    }
}

#[test]
fn traffic_flows_through_the_junctions() {
    for p in Preset::ALL {
        let sc = Scenario::new(small(p, 0, 20.0, 8)).unwrap();
        let n = sc.trajectory_len();
        let moving: f64 = (0..n)
            .map(|k| {
                sc.objects(k)
                    .unwrap_or_default()
                    .iter()
                    .filter(|o| o.speed_mps() > 1.0)
                    .count() as f64
            })
            .sum::<f64>()
            / n as f64;
        assert!(moving > 20.0, "{p}: {moving:.1} moving objects per frame");
        // some vehicles pass through the junction (around the ring of a roundabout)
        let radius = if p == Preset::Roundabout { 21.0 } else { 8.0 };
        let mut through = BTreeSet::new();
        for k in 0..n {
            for o in sc.objects(k).unwrap_or_default() {
                if o.class.is_road_user() && !o.is_static && o.center_m.xy().coords.norm() < radius
                {
                    through.insert(o.id);
                }
            }
        }
        let need = if p == Preset::V2v { 10 } else { 8 };
        assert!(
            through.len() >= need,
            "{p}: only {} vehicles crossed",
            through.len()
        );
        let classes: BTreeSet<ObjectClass> = (0..n)
            .flat_map(|k| sc.objects(k).unwrap_or_default().iter().map(|o| o.class))
            .collect();
        if matches!(p, Preset::Vc | Preset::I2i) {
            assert_eq!(classes.len(), 10, "{p}: classes {classes:?}");
        }
        // ids are unique per frame and objects keep their class and size
        let mut seen = std::collections::BTreeMap::new();
        for k in 0..n {
            let objs = sc.objects(k).unwrap_or_default();
            assert!(objs.windows(2).all(|w| w[0].id < w[1].id), "sorted by id");
            for o in objs {
                let e = seen.entry(o.id).or_insert((o.class, o.size_m));
                assert_eq!(*e, (o.class, o.size_m));
            }
        }
    }
    // the V2V pair drives down the corridor
    let sc = Scenario::new(small(Preset::V2v, 0, 20.0, 8)).unwrap();
    for a in 0..2 {
        let p0 = sc.agent_pose(a, 0).unwrap().true_pose.translation.vector;
        let p1 = sc
            .agent_pose(a, sc.frame_count() - 1)
            .unwrap()
            .true_pose
            .translation
            .vector;
        assert!(
            (p1 - p0).norm() > 100.0,
            "cav{} moved {:.1} m",
            a + 1,
            (p1 - p0).norm()
        );
    }
}

#[test]
fn futures_follow_the_trajectory_table() {
    let sc = Scenario::new(small(Preset::Vc, 2, 2.0, 8)).unwrap();
    let last = sc.frame_count() - 1;
    let mover = sc
        .objects(last)
        .unwrap_or_default()
        .iter()
        .find(|o| !o.is_static && o.speed_mps() > 3.0 && o.center_m.xy().coords.norm() < 100.0)
        .cloned()
        .unwrap();
    let fut = sc.future(mover.id, last, 3.0, 2.0).unwrap();
    assert_eq!(fut.len(), 6, "full 3 s horizon after the last frame");
    for (k, st) in fut.iter().enumerate() {
        let table = sc.objects(last + 5 * (k + 1)).unwrap_or_default();
        let expect = table.iter().find(|o| o.id == mover.id).unwrap();
        assert_eq!(st, expect);
    }
    let travelled = (fut[5].center_m - mover.center_m).norm();
    assert!(travelled > 3.0, "moved {travelled}");
    assert!(
        sc.future(mover.id, 0, 3.0, 3.0).is_err(),
        "3 Hz does not divide 10 Hz"
    );
    assert!(sc.future(u32::MAX, 0, 3.0, 2.0).unwrap().is_empty());
    // statics never move
    for o in sc
        .objects(0)
        .unwrap_or_default()
        .iter()
        .filter(|o| o.is_static)
    {
        let f = sc.future(o.id, 0, 3.0, 2.0).unwrap();
        assert!(f
            .iter()
            .all(|s| s.center_m == o.center_m && s.speed_mps() == 0.0));
    }
}

#[test]
fn same_seed_same_output_other_seed_differs() {
    let cfg = small(Preset::Vc, 11, 0.4, 32);
    let mut a = Scenario::new(cfg.clone()).unwrap();
    let b = Scenario::new(cfg.clone()).unwrap();
    a.set_threads(1);
    let late = b.frame(3).unwrap(); // out of order first
    let fa: Vec<Frame> = a.frames().collect();
    let fb: Vec<Frame> = b.frames().collect();
    assert_eq!(fa.len(), 4);
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.objects, y.objects);
        for (ax, ay) in x.agents.iter().zip(&y.agents) {
            assert_eq!(ax.cloud.len(), ay.cloud.len());
            assert!(ax
                .cloud
                .xyz_m
                .iter()
                .zip(&ay.cloud.xyz_m)
                .all(|(p, q)| p.map(f32::to_bits) == q.map(f32::to_bits)));
            assert_eq!(ax, ay);
        }
    }
    assert_eq!(late, fb[3]);
    assert_eq!(a.map(), b.map());
    assert_eq!(a.buildings(), b.buildings());
    let c = Scenario::new(small(Preset::Vc, 12, 0.4, 32)).unwrap();
    let fc = c.frame(0).unwrap();
    assert_ne!(fc.objects, fa[0].objects);
    assert_ne!(fc.agents[0].cloud, fa[0].agents[0].cloud);
}

#[test]
fn agents_see_their_surroundings() {
    let sc = Scenario::new(small(Preset::Vc, 0, 6.0, 64)).unwrap();
    let f = sc.frame(50).unwrap();
    let vis = frame_visibility(&f, sc.ego());
    assert!(vis.in_range >= 30, "{vis:?}");
    assert!(vis.seen_by_ego >= 15, "{vis:?}");
    assert!(vis.only_by_others >= 5, "{vis:?}");
    for a in &f.agents {
        let seen = a.sees.iter().filter(|&&s| s).count();
        assert!(seen >= 15, "agent {} sees {seen}", a.agent);
        for (i, (&n, &s)) in a.points_on_object.iter().zip(&a.sees).enumerate() {
            assert_eq!(s, n >= sc.config().min_points_seen, "object {i}");
        }
        // the CAV's own body is never hit
        if let Some(id) = sc.agents()[a.agent].object_id {
            let i = f.objects.iter().position(|o| o.id == id).unwrap();
            assert_eq!(a.points_on_object[i], 0);
        }
        let c = &a.cloud;
        assert!(c.ring.iter().all(|&r| r < 64));
        assert!(c.time_offset_secs.iter().all(|&t| (0.0..0.1).contains(&t)));
        assert!(c.intensity.iter().all(|&i| (0.0..=1.0).contains(&i)));
        assert!(
            c.time_offset_secs.windows(2).all(|w| w[0] <= w[1]),
            "column order"
        );
    }
    // points hit the scene where it is: terrain points lie on the terrain in `map`
    let ego = &f.agents[sc.ego()];
    let mut on_ground = 0;
    for p in &ego.cloud.xyz_m {
        let q = ego.true_lidar_pose * nalgebra::Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
        let dz = q.z - sc.terrain().height_m(q.x, q.y);
        assert!(dz > -0.12, "point {dz:.3} m under the ground");
        if dz.abs() < 0.1 {
            on_ground += 1;
        }
    }
    assert!(on_ground > ego.cloud.len() / 3);
}

#[test]
fn localization_noise_has_the_configured_size() {
    let mut cfg = small(Preset::Vc, 5, 20.0, 8);
    cfg.localization.position_sigma_m = 0.5;
    cfg.localization.yaw_sigma_deg = 1.0;
    let sc = Scenario::new(cfg).unwrap();
    let mut sq = 0.0;
    let mut yaw_sq = 0.0;
    let mut n = 0.0;
    for (ai, a) in sc.agents().iter().enumerate() {
        for k in 0..sc.frame_count() {
            let p = sc.agent_pose(ai, k).unwrap();
            let d = p.est_pose.translation.vector - p.true_pose.translation.vector;
            let dyaw = (p.true_pose.rotation.inverse() * p.est_pose.rotation)
                .euler_angles()
                .2;
            match a.kind {
                AgentType::Cav => {
                    sq += d.x * d.x + d.y * d.y;
                    yaw_sq += dyaw * dyaw;
                    n += 1.0;
                }
                AgentType::Rsu => assert_eq!(p.est_pose, p.true_pose, "surveyed RSUs"),
            }
        }
    }
    let sigma = (sq / (2.0 * n)).sqrt();
    let yaw_sigma = (yaw_sq / n).sqrt().to_degrees();
    assert!((0.2..0.9).contains(&sigma), "position sigma {sigma}");
    assert!((0.4..1.8).contains(&yaw_sigma), "yaw sigma {yaw_sigma}");
    // the CAV twist matches its speed
    let p = sc.agent_pose(0, 20).unwrap();
    let obj = sc
        .objects(20)
        .unwrap_or_default()
        .iter()
        .find(|o| Some(o.id) == sc.agents()[0].object_id)
        .unwrap();
    assert!((p.twist.linear_mps.norm() - obj.speed_mps()).abs() < 1e-9);
}

/// Issue 3 item 6: in `vc`, at least 25 % of the objects in the ego's evaluation range
/// are unseen by the ego but seen by another agent, averaged over frames.
#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "full sweeps over many frames: run with --release"
)]
fn vc_occlusion_is_at_least_a_quarter() {
    for seed in [0, 1] {
        let mut cfg = ScenarioConfig::preset(Preset::Vc);
        cfg.seed = seed;
        let sc = Scenario::new(cfg).unwrap();
        let mut st = OcclusionStats::default();
        for k in (0..sc.frame_count()).step_by(5) {
            st.add(&frame_visibility(&sc.frame(k).unwrap(), sc.ego()));
        }
        let f = st.mean_occluded_fraction();
        assert!(f >= 0.25, "vc seed {seed}: {:.1} % ({st:?})", 100.0 * f);
        assert!(st.mean_in_range() > 30.0);
    }
}
