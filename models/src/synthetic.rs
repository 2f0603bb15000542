//! The synthetic inputs of the per-step measurements (`benches/step.rs` and `v2xpnp
//! bench`), one definition so both measure the same thing: a LiDAR-like cloud, the
//! history's poses and ages, a crossroads-like map.

use crate::map::MapPolyline;

/// `points` points on rings around the sensor within the grid (a fixed linear
/// congruential sequence: the same cloud every run) and their intensities.
pub fn lidar_like_cloud(points: usize) -> (Vec<[f32; 3]>, Vec<f32>) {
    let mut s: u64 = 1;
    let mut rnd = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 40) as f32 / (1u64 << 24) as f32
    };
    let xyz: Vec<[f32; 3]> = (0..points)
        .map(|_| {
            let r = 2.0 + 70.0 * rnd() * rnd();
            let a = rnd() * std::f32::consts::TAU;
            [r * a.cos(), r * a.sin(), -1.8 + 2.0 * rnd() * rnd()]
        })
        .collect();
    let intensity: Vec<f32> = (0..points).map(|_| rnd()).collect();
    (xyz, intensity)
}

/// Poses (x, y, yaw) of `t` history frames, oldest first, the newest at the origin
/// and the older ones 4 m apart behind it, and their ages at 2 Hz (s).
pub fn history_poses_and_ages(t: usize) -> (Vec<(f64, f64, f64)>, Vec<f32>) {
    let poses = (0..t)
        .map(|k| {
            if k + 1 == t {
                (0.0, 0.0, 0.0)
            } else {
                (-((t - 1 - k) as f64) * 4.0, 0.0, 0.01)
            }
        })
        .collect();
    let ages = (0..t).map(|k| (t - 1 - k) as f32 * 0.5).collect();
    (poses, ages)
}

/// A crossroads-like map: 8 lanes each way in x and y, 1 m spacing, driving lanes and
/// boundaries (about what the simulator's vc map holds in range).
pub fn crossroads_map() -> Vec<MapPolyline> {
    let mut polylines: Vec<MapPolyline> = Vec::new();
    for k in -4..4 {
        let off = k as f64 * 3.5 + 1.75;
        let lane = if k == -4 || k == 3 { 5 } else { 1 };
        polylines.push((lane, (0..160).map(|i| [-80.0 + i as f64, off]).collect()));
        polylines.push((lane, (0..160).map(|i| [off, -80.0 + i as f64]).collect()));
    }
    polylines
}
