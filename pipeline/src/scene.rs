//! Scenario samples as the model sees them: clouds in each agent's model frame,
//! ground truth in the ego's grid, the vector map as polylines, collaboration modes.

use v2xpnp_data::{AgentMeta, GtObject, ScenarioBag, Sweep};
use v2xpnp_models::config::GridConfig;
use v2xpnp_models::map::MapPolyline;
use v2xpnp_msgs::v2xpnp_msgs::VectorMap;
use v2xpnp_sim::rng::{unit_f64, SplitMix64, GOLDEN_GAMMA};
use v2xpnp_vocab::{points_to_model, wrap_angle, AgentType, CollaborationMode, Pose2};

/// Simulator classes merged into the one `vehicle` class the shipped models detect:
/// car, truck, van, concrete truck, bus.
pub const VEHICLE_CLASSES: [u8; 5] = [0, 5, 6, 7, 8];

/// Whether a ground-truth class is a vehicle.
pub fn is_vehicle(class: u8) -> bool {
    VEHICLE_CLASSES.contains(&class)
}

/// An agent's type code.
pub fn agent_type(a: &AgentMeta) -> u8 {
    a.kind.code()
}

/// One sweep in its agent's model frame.
#[derive(Debug, Clone)]
pub struct ModelSweep {
    /// Stamp (ns).
    pub stamp_ns: i64,
    /// The agent's model frame in map.
    pub pose: Pose2,
    /// Points in the model frame.
    pub xyz_m: Vec<[f32; 3]>,
    /// Intensities.
    pub intensity: Vec<f32>,
}

impl ModelSweep {
    /// Moves a bag sweep into its agent's model frame.
    pub fn from_sweep(s: &Sweep) -> Self {
        let pose = Pose2::model_frame(&s.map_from_base);
        let (mut xyz_m, mut intensity) = (Vec::new(), Vec::new());
        points_to_model(
            &s.map_from_lidar,
            &pose,
            &s.xyz_m,
            &s.intensity,
            &mut xyz_m,
            &mut intensity,
        );
        Self {
            stamp_ns: s.stamp_ns as i64,
            pose,
            xyz_m,
            intensity,
        }
    }

    /// The same points seen from another frame `to` (early fusion).
    pub fn moved_to(&self, to: &Pose2, out_xyz: &mut Vec<[f32; 3]>, out_i: &mut Vec<f32>) {
        points_to_model(
            &self.pose.isometry(),
            to,
            &self.xyz_m,
            &self.intensity,
            out_xyz,
            out_i,
        );
    }
}

/// The vector map's polylines (map frame).
pub fn map_polylines(map: &VectorMap) -> Vec<MapPolyline> {
    map.polylines
        .iter()
        .map(|p| (p.lane_type, p.points.iter().map(|q| [q.x, q.y]).collect()))
        .collect()
}

/// Polylines moved into a frame (for `MapInput::build` with an identity pose), with
/// `mirror` flipping y.
pub fn polylines_in(polylines: &[MapPolyline], frame: &Pose2, mirror: bool) -> Vec<MapPolyline> {
    polylines
        .iter()
        .map(|(t, pts)| {
            (
                *t,
                pts.iter()
                    .map(|p| {
                        let [x, y] = frame.to_local(*p);
                        [x, if mirror { -y } else { y }]
                    })
                    .collect(),
            )
        })
        .collect()
}

/// Ground truth in one frame's grid, as the target assignment takes it.
#[derive(Debug, Clone, Default)]
pub struct GridTruth {
    /// `[x, y, z, l, w, h, yaw]` per object.
    pub boxes: Vec<[f32; 7]>,
    /// Absolute future centres per object (grid frame), `T_f` each.
    pub futures: Vec<Vec<[f32; 2]>>,
    /// Which future steps are known.
    pub valid: Vec<Vec<bool>>,
}

/// Which ground-truth objects are targets: vehicles inside the grid, not the ego's
/// own body, seen by at least one of `seen_by_any` (empty: no visibility rule).
pub fn grid_truth(
    objects: &[GtObject],
    frame: &Pose2,
    grid: &GridConfig,
    ego_name: &str,
    seen_by_any: &[&str],
    mirror: bool,
) -> GridTruth {
    let mut out = GridTruth::default();
    let sy = if mirror { -1.0 } else { 1.0 };
    for o in objects {
        if !is_vehicle(o.class) || o.agent_id == ego_name {
            continue;
        }
        if !seen_by_any.is_empty() && !o.seen_by.iter().any(|s| seen_by_any.contains(&s.as_str())) {
            continue;
        }
        let [x, y] = frame.to_local([o.center_m[0], o.center_m[1]]);
        if !(grid.x_min_m..grid.x_max_m).contains(&x) || !(grid.y_min_m..grid.y_max_m).contains(&y)
        {
            continue;
        }
        let yaw = wrap_angle(o.yaw_rad - frame.yaw);
        out.boxes.push([
            x as f32,
            (sy * y) as f32,
            (o.center_m[2] - frame.z) as f32,
            o.size_m[0] as f32,
            o.size_m[1] as f32,
            o.size_m[2] as f32,
            (sy * yaw) as f32,
        ]);
        let mut fut = Vec::with_capacity(o.future_xy_m.len());
        let mut val = Vec::with_capacity(o.future_xy_m.len());
        for (p, v) in o.future_xy_m.iter().zip(&o.future_valid) {
            if *v && p[0].is_finite() && p[1].is_finite() {
                let [fx, fy] = frame.to_local(*p);
                fut.push([fx as f32, (sy * fy) as f32]);
                val.push(true);
            } else {
                fut.push([0.0, 0.0]);
                val.push(false);
            }
        }
        out.futures.push(fut);
        out.valid.push(val);
    }
    out
}

/// The ego of `mode` in a bag (the bag's ego for CAV-centred modes, the first RSU
/// for the others) and the agents that may collaborate, ego first: those the mode
/// accepts ([`CollaborationMode::accepts`], the one peer rule the fusion node also
/// applies). `None` when the bag has no agent of the ego's type.
pub fn participants(mode: CollaborationMode, bag: &ScenarioBag) -> Option<(usize, Vec<usize>)> {
    let ego = match mode.ego_type() {
        AgentType::Cav if bag.agents[bag.ego].kind == AgentType::Cav => bag.ego,
        ego_type => bag.agents.iter().position(|a| a.kind == ego_type)?,
    };
    let mut list = vec![ego];
    list.extend((0..bag.agents.len()).filter(|&i| i != ego && mode.accepts(bag.agents[i].kind)));
    Some((ego, list))
}

/// A small deterministic generator (SplitMix64) for augmentation and shuffling.
// Ours (SplitMix64 from a seed, not the sim's xoshiro): the shuffles and augmentations of every committed training run are this stream.
#[derive(Debug, Clone)]
pub struct Rng(SplitMix64);

impl Rng {
    /// Seeded.
    pub fn new(seed: u64) -> Self {
        Self(SplitMix64::new(seed ^ GOLDEN_GAMMA))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `[0, 1)`.
    pub fn uniform(&mut self) -> f64 {
        unit_f64(self.next_u64())
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform index below `n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    /// Shuffles in place.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            v.swap(i, self.below(i + 1));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(x: f64, y: f64, yaw: f64, class: u8, seen: &[&str]) -> GtObject {
        GtObject {
            id: 1,
            class,
            center_m: [x, y, 0.8],
            size_m: [4.0, 1.8, 1.5],
            yaw_rad: yaw,
            velocity_mps: [0.0; 3],
            is_static: false,
            seen_by: seen.iter().map(|s| s.to_string()).collect(),
            agent_id: String::new(),
            future_xy_m: vec![[x + 1.0, y], [f64::NAN, f64::NAN]],
            future_valid: vec![true, false],
        }
    }

    #[test]
    fn ground_truth_moves_into_the_grid_and_mirrors() {
        let grid = v2xpnp_models::ModelConfig::lite().grid;
        let frame = Pose2 {
            x: 10.0,
            y: 0.0,
            z: 1.9,
            yaw: std::f64::consts::FRAC_PI_2,
        };
        let objects = [
            obj(10.0, 5.0, 0.0, 0, &["cav1"]),
            obj(10.0, 6.0, 0.0, 1, &["cav1"]),  // a pedestrian
            obj(10.0, 7.0, 0.0, 0, &["rsu1"]),  // seen by nobody we fuse
            obj(500.0, 0.0, 0.0, 0, &["cav1"]), // outside the grid
        ];
        let gt = grid_truth(&objects, &frame, &grid, "cav1", &["cav1"], false);
        assert_eq!(gt.boxes.len(), 1);
        let b = gt.boxes[0];
        assert!((b[0] - 5.0).abs() < 1e-5 && b[1].abs() < 1e-5, "{b:?}");
        assert!((b[2] + 1.1).abs() < 1e-5);
        assert!((b[6] + std::f32::consts::FRAC_PI_2).abs() < 1e-5);
        assert!((gt.futures[0][0][1] + 1.0).abs() < 1e-5);
        assert_eq!(gt.valid[0], vec![true, false]);
        let m = grid_truth(&objects, &frame, &grid, "cav1", &["cav1"], true);
        assert!((m.boxes[0][6] - std::f32::consts::FRAC_PI_2).abs() < 1e-5);
        assert!((m.futures[0][0][1] - 1.0).abs() < 1e-5);
    }

    #[test]
    fn modes_parse_and_name() {
        for m in [
            CollaborationMode::Vc,
            CollaborationMode::Ic,
            CollaborationMode::V2v,
            CollaborationMode::I2i,
        ] {
            assert_eq!(CollaborationMode::parse(m.name()), Some(m));
        }
        assert_eq!(CollaborationMode::parse("x"), None);
    }

    #[test]
    fn the_generator_is_deterministic_and_uniform_enough() {
        let mut a = Rng::new(3);
        let mut b = Rng::new(3);
        let xs: Vec<f64> = (0..1000).map(|_| a.uniform()).collect();
        let ys: Vec<f64> = (0..1000).map(|_| b.uniform()).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().sum::<f64>() / 1000.0;
        assert!((mean - 0.5).abs() < 0.05, "{mean}");
        let mut v: Vec<usize> = (0..10).collect();
        a.shuffle(&mut v);
        let mut sorted = v.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..10).collect::<Vec<_>>());
    }

    #[test]
    fn the_generator_keeps_its_stream() {
        // The values of the stream before it went through v2xpnp_sim::rng.
        let mut r = Rng::new(3);
        assert_eq!(r.next_u64(), 0xbeeb_8da1_658e_ec67);
        assert_eq!(r.next_u64(), 0xf893_a2ee_fb32_555e);
        assert_eq!(r.next_u64(), 0x71c1_8690_ee42_c90b);
    }
}
