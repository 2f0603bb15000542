//! Pillar voxelizer (PointPillars) in plain Rust: a point cloud in an agent's `lidar`
//! frame to padded pillars, ready for [`crate::pillar::PillarEncoder`].
//!
//! # Grid
//!
//! A point `(x, y, z)` falls in column `c = floor((x - x_min) * (1 / voxel_m))` and
//! row `r = floor((y - y_min) * (1 / voxel_m))` (computed in `f32`, as the points
//! are), and is kept when `0 <= c < W0`, `0 <= r < H0` and `z_min <= z < z_max`. Its
//! cell index is `r * W0 + c` (row-major, row index growing with y; DESIGN.md
//! "Conventions").
//! Points with a non-finite coordinate or intensity are skipped.
//!
//! # Features
//!
//! Each kept point gets [`PILLAR_FEATURES`] = 10 values (OpenCOOD's PillarVFE with
//! `use_absolute_xyz`, i.e. PointPillars' 9 plus the z offset to the pillar centre):
//!
//! | index | value |
//! |---|---|
//! | 0..3 | `x, y, z` |
//! | 3 | intensity |
//! | 4..7 | `x, y, z` minus the mean of the pillar's kept points |
//! | 7, 8 | `x, y` minus the pillar centre `(x_min + (c + 0.5) voxel, y_min + (r + 0.5) voxel)` |
//! | 9 | `z` minus the grid's z centre `(z_min + z_max) / 2` |
//!
//! Slots past a pillar's `num_points` are zero.
//!
//! # Order and caps (deterministic)
//!
//! Pillars come out sorted by cell index (row-major), so the output does not depend
//! on the order of the points except for which points a full pillar keeps: within a
//! pillar, points keep their input order and only the first `max_points_per_pillar`
//! are kept (`pillars.sampling: first`, the default) or that many evenly spaced over
//! the pillar's input order (`even`: a dense scan's pillar then keeps its whole
//! extent instead of its first azimuth columns). When more than `max_pillars` cells are occupied, the pillars kept are
//! those with the most kept points (ties: the lower cell index), which loses the
//! fewest points; the kept ones are still listed in cell order.
//!
//! # Speed
//!
//! No hashing: one dense `u32` table over the `H0 x W0` grid (points per cell, then
//! cell -> pillar), a branch-free cell computation, two passes over the points (the
//! second reuses the first one's cells) and one over the pillars. A 220k-point
//! cloud takes a few milliseconds (`cargo bench -p v2xpnp-models --bench components --
//! voxelize`); [`Voxelizer::voxelize_into`] reuses the output's buffers between frames.

use tch::{Device, Kind, Tensor};

use crate::config::{GridConfig, PillarConfig, PointSampling};
use crate::error::ModelError;

/// Features per point in a pillar (see the module documentation for the layout).
pub const PILLAR_FEATURES: usize = 10;

/// Turns point clouds into pillars on one agent's BEV grid.
#[derive(Debug, Clone)]
pub struct Voxelizer {
    x_min: f32,
    y_min: f32,
    z_min: f32,
    z_max: f32,
    z_center: f32,
    voxel: f32,
    inv_voxel: f32,
    rows: usize,
    cols: usize,
    max_points: usize,
    max_pillars: usize,
    /// [`PointSampling::Even`]: full pillars keep evenly spaced points.
    even: bool,
}

/// Pillars of one cloud, in plain Rust memory.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Pillars {
    /// `[P, N, 10]` row-major: `N = max_points_per_pillar`, zero-padded.
    pub features: Vec<f32>,
    /// `[P]` `(row, col)` of each pillar on the `H0 x W0` grid, in increasing
    /// `row * W0 + col`.
    pub coords: Vec<[i32; 2]>,
    /// `[P]` kept points of each pillar, in `1..=N`.
    pub num_points: Vec<i32>,
    /// `N`, the padded points per pillar.
    pub max_points_per_pillar: usize,
}

/// Pillars of one or more clouds as tensors, the input of
/// [`crate::pillar::PillarEncoder::forward_t`].
///
/// # Shapes
///
/// - `features`: `[P, N, 10]` `f32`
/// - `coords`: `[P, 2]` `i64`, `(row, col)`
/// - `num_points`: `[P]` `i64`
/// - `batch_index`: `[P]` `i64`, the cloud (batch element) each pillar belongs to
#[derive(Debug)]
pub struct PillarTensors {
    /// `[P, N, 10]` point features.
    pub features: Tensor,
    /// `[P, 2]` `(row, col)` of each pillar.
    pub coords: Tensor,
    /// `[P]` valid points per pillar.
    pub num_points: Tensor,
    /// `[P]` batch element of each pillar.
    pub batch_index: Tensor,
    /// `B`, the number of clouds (some may have no pillar).
    pub batch_size: i64,
}

impl Voxelizer {
    /// A voxelizer for the pillar grid of `grid` and the caps of `pillars`.
    pub fn new(grid: &GridConfig, pillars: &PillarConfig) -> Self {
        Self {
            x_min: grid.x_min_m as f32,
            y_min: grid.y_min_m as f32,
            z_min: grid.z_min_m as f32,
            z_max: grid.z_max_m as f32,
            z_center: (0.5 * (grid.z_min_m + grid.z_max_m)) as f32,
            voxel: grid.voxel_m as f32,
            inv_voxel: (1.0 / grid.voxel_m) as f32,
            rows: usize::try_from(grid.pillar_rows()).unwrap_or(0),
            cols: usize::try_from(grid.pillar_cols()).unwrap_or(0),
            max_points: pillars.max_points_per_pillar,
            max_pillars: pillars.max_pillars,
            even: pillars.sampling == PointSampling::Even,
        }
    }

    /// `(H0, W0)`: pillar grid rows and columns.
    pub fn grid_size(&self) -> (usize, usize) {
        (self.rows, self.cols)
    }

    /// The cell index `row * W0 + col` of a point, or `H0 * W0` (one past the grid)
    /// when it is dropped. Branch-free: the points of a scan alternate between kept
    /// and dropped too irregularly for a branch predictor.
    #[inline]
    fn cell_of(&self, p: &[f32; 3], intensity: f32) -> usize {
        let [x, y, z] = *p;
        let fc = (x - self.x_min) * self.inv_voxel;
        let fr = (y - self.y_min) * self.inv_voxel;
        // NaN fails every comparison; infinities fail the range checks. Truncation
        // is floor for the non-negative values kept.
        let keep = intensity.is_finite()
            & (z >= self.z_min)
            & (z < self.z_max)
            & (fc >= 0.0)
            & (fr >= 0.0)
            & (fc < self.cols as f32)
            & (fr < self.rows as f32);
        // Saturating casts, clamped so that even a dropped point indexes the grid.
        let c = (fc as i32).clamp(0, self.cols as i32 - 1) as usize;
        let r = (fr as i32).clamp(0, self.rows as i32 - 1) as usize;
        let cell = r * self.cols + c;
        if keep {
            cell
        } else {
            self.rows * self.cols
        }
    }

    /// Voxelizes one cloud: `points` `[n]` xyz in the agent's model frame and their
    /// `intensity` `[n]`.
    ///
    /// # Shapes
    ///
    /// `points [n, 3]`, `intensity [n]` -> `Pillars { features [P, N, 10], coords [P],
    /// num_points [P] }` with `P <= max_pillars`, `N = max_points_per_pillar`.
    ///
    /// # Errors
    ///
    /// [`ModelError::InvalidInput`] when `intensity` and `points` differ in length.
    pub fn voxelize(&self, points: &[[f32; 3]], intensity: &[f32]) -> Result<Pillars, ModelError> {
        let mut out = Pillars::default();
        self.voxelize_into(points, intensity, &mut out)?;
        Ok(out)
    }

    /// [`voxelize`](Self::voxelize) into `out`, reusing its allocations (a node that
    /// voxelizes every frame keeps one `Pillars` and skips the page faults of a fresh
    /// multi-megabyte feature buffer).
    ///
    /// # Errors
    ///
    /// As [`voxelize`](Self::voxelize); `out` is then empty.
    pub fn voxelize_into(
        &self,
        points: &[[f32; 3]],
        intensity: &[f32],
        out: &mut Pillars,
    ) -> Result<(), ModelError> {
        out.features.clear();
        out.coords.clear();
        out.num_points.clear();
        out.max_points_per_pillar = self.max_points;
        if points.len() != intensity.len() {
            return Err(ModelError::InvalidInput {
                what: "intensity".into(),
                reason: format!("{} values for {} points", intensity.len(), points.len()),
            });
        }
        let n_max = self.max_points;
        let n_cells = self.rows * self.cols;
        if n_max == 0 || self.max_pillars == 0 || n_cells == 0 {
            return Ok(());
        }

        // Pass 1: points per cell; entry `n_cells` counts the dropped points.
        let mut counts = vec![0u32; n_cells + 1];
        let mut point_cell = Vec::with_capacity(points.len());
        for (p, &i) in points.iter().zip(intensity) {
            let cell = self.cell_of(p, i);
            counts[cell] += 1;
            // Grids are far smaller than u32::MAX cells.
            point_cell.push(cell as u32);
        }

        // Occupied cells in cell order, capped at max_pillars by kept points.
        let mut occupied: Vec<u32> = (0..n_cells as u32)
            .filter(|&c| counts[c as usize] > 0)
            .collect();
        if occupied.len() > self.max_pillars {
            let cap = n_max as u32;
            // Most kept points first, then the lower cell index.
            let key = |c: &u32| (std::cmp::Reverse(counts[*c as usize].min(cap)), *c);
            occupied.select_nth_unstable_by_key(self.max_pillars - 1, key);
            occupied.truncate(self.max_pillars);
            occupied.sort_unstable();
        }
        let n_pillars = occupied.len();
        // The count table becomes the cell -> pillar + 1 table (0: no pillar, and
        // always for the dropped-point entry).
        let totals: Vec<u32> = if self.even {
            occupied.iter().map(|&c| counts[c as usize]).collect()
        } else {
            Vec::new()
        };
        counts.fill(0);
        for (k, &c) in occupied.iter().enumerate() {
            counts[c as usize] = k as u32 + 1;
        }
        let cell_to_pillar = counts;

        // Pass 2: raw features of the first N points of each pillar, and their sums.
        let stride = n_max * PILLAR_FEATURES;
        let features = &mut out.features;
        features.resize(n_pillars * stride, 0.0);
        let mut filled = vec![0u32; n_pillars];
        let mut seen = vec![0u32; if self.even { n_pillars } else { 0 }];
        let mut sums = vec![[0f32; 3]; n_pillars];
        for ((p, &i), &cell) in points.iter().zip(intensity).zip(&point_cell) {
            let k = cell_to_pillar[cell as usize];
            if k == 0 {
                continue;
            }
            let k = (k - 1) as usize;
            if self.even {
                // Point j of a pillar's t is kept when floor((j + 1) N / t) steps
                // past floor(j N / t): exactly N evenly spaced points.
                let (j, t, n) = (u64::from(seen[k]), u64::from(totals[k]), n_max as u64);
                seen[k] += 1;
                if t > n && (j + 1) * n / t == j * n / t {
                    continue;
                }
            }
            let slot = filled[k] as usize;
            if slot >= n_max {
                continue;
            }
            filled[k] += 1;
            let base = k * stride + slot * PILLAR_FEATURES;
            features[base..base + 4].copy_from_slice(&[p[0], p[1], p[2], i]);
            let s = &mut sums[k];
            s[0] += p[0];
            s[1] += p[1];
            s[2] += p[2];
        }

        // Pass 3: offsets to the points' mean and to the pillar centre.
        out.coords.reserve(n_pillars);
        out.num_points.reserve(n_pillars);
        for (k, &cell) in occupied.iter().enumerate() {
            let (r, c) = (cell as usize / self.cols, cell as usize % self.cols);
            let n = filled[k] as usize;
            let inv = 1.0 / n as f32;
            let mean = [sums[k][0] * inv, sums[k][1] * inv, sums[k][2] * inv];
            let xc = self.x_min + (c as f32 + 0.5) * self.voxel;
            let yc = self.y_min + (r as f32 + 0.5) * self.voxel;
            for f in features[k * stride..][..n * PILLAR_FEATURES].chunks_exact_mut(PILLAR_FEATURES)
            {
                let (x, y, z) = (f[0], f[1], f[2]);
                f[4] = x - mean[0];
                f[5] = y - mean[1];
                f[6] = z - mean[2];
                f[7] = x - xc;
                f[8] = y - yc;
                f[9] = z - self.z_center;
            }
            out.coords.push([r as i32, c as i32]);
            out.num_points.push(n as i32);
        }
        Ok(())
    }
}

impl Pillars {
    /// Number of pillars `P`.
    pub fn len(&self) -> usize {
        self.coords.len()
    }

    /// Whether there is no pillar.
    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// The features of pillar `k`, point `slot`.
    pub fn point_features(&self, k: usize, slot: usize) -> &[f32] {
        let base = (k * self.max_points_per_pillar + slot) * PILLAR_FEATURES;
        &self.features[base..base + PILLAR_FEATURES]
    }

    /// This cloud as tensors on `device`, batch element 0 of a batch of 1.
    ///
    /// # Shapes
    ///
    /// `features [P, N, 10]`, `coords [P, 2]`, `num_points [P]`, `batch_index [P]`.
    ///
    /// # Errors
    ///
    /// [`ModelError::InvalidInput`] when the vectors disagree in length.
    pub fn to_tensors(&self, device: Device) -> Result<PillarTensors, ModelError> {
        self.check(0)?;
        let p = self.len() as i64;
        let coords: Vec<i64> = self
            .coords
            .iter()
            .flat_map(|rc| [i64::from(rc[0]), i64::from(rc[1])])
            .collect();
        let num_points: Vec<i64> = self.num_points.iter().map(|&v| i64::from(v)).collect();
        Ok(PillarTensors {
            features: Tensor::f_from_slice(&self.features)?
                .f_reshape([p, self.max_points_per_pillar as i64, PILLAR_FEATURES as i64])?
                .f_to_device(device)?,
            coords: Tensor::f_from_slice(&coords)?
                .f_reshape([p, 2])?
                .f_to_device(device)?,
            num_points: Tensor::f_from_slice(&num_points)?.f_to_device(device)?,
            batch_index: Tensor::f_zeros([p], (Kind::Int64, device))?,
            batch_size: 1,
        })
    }

    /// Checks that the vectors agree; `b` names the batch element in the error.
    fn check(&self, b: usize) -> Result<(), ModelError> {
        let n = self.max_points_per_pillar;
        if self.num_points.len() != self.coords.len()
            || self.features.len() != self.coords.len() * n * PILLAR_FEATURES
        {
            return Err(ModelError::InvalidInput {
                what: format!("pillars of batch element {b}"),
                reason: format!(
                    "{} coords, {} counts, {} feature values for N = {n}",
                    self.coords.len(),
                    self.num_points.len(),
                    self.features.len()
                ),
            });
        }
        Ok(())
    }
}

impl PillarTensors {
    /// Several clouds (one per batch element, in order) as one set of tensors.
    ///
    /// # Shapes
    ///
    /// `B` clouds of `P_b` pillars -> `P = sum P_b` rows, `batch_size = B`.
    ///
    /// # Errors
    ///
    /// [`ModelError::InvalidInput`] when the clouds differ in `N` or their vectors
    /// disagree in length.
    pub fn from_batch(clouds: &[Pillars], device: Device) -> Result<Self, ModelError> {
        let n = clouds.first().map_or(0, |c| c.max_points_per_pillar);
        let mut total = 0usize;
        for (b, c) in clouds.iter().enumerate() {
            c.check(b)?;
            if c.max_points_per_pillar != n {
                return Err(ModelError::InvalidInput {
                    what: format!("pillars of batch element {b}"),
                    reason: format!(
                        "N = {}, batch element 0 has N = {n}",
                        c.max_points_per_pillar
                    ),
                });
            }
            total += c.len();
        }
        let mut features = Vec::with_capacity(total * n * PILLAR_FEATURES);
        let mut coords = Vec::with_capacity(total * 2);
        let mut num_points = Vec::with_capacity(total);
        let mut batch_index = Vec::with_capacity(total);
        for (b, c) in clouds.iter().enumerate() {
            features.extend_from_slice(&c.features);
            coords.extend(
                c.coords
                    .iter()
                    .flat_map(|rc| [i64::from(rc[0]), i64::from(rc[1])]),
            );
            num_points.extend(c.num_points.iter().map(|&v| i64::from(v)));
            batch_index.extend(std::iter::repeat_n(b as i64, c.len()));
        }
        let p = total as i64;
        Ok(Self {
            features: Tensor::f_from_slice(&features)?
                .f_reshape([p, n as i64, PILLAR_FEATURES as i64])?
                .f_to_device(device)?,
            coords: Tensor::f_from_slice(&coords)?
                .f_reshape([p, 2])?
                .f_to_device(device)?,
            num_points: Tensor::f_from_slice(&num_points)?.f_to_device(device)?,
            batch_index: Tensor::f_from_slice(&batch_index)?.f_to_device(device)?,
            batch_size: clouds.len() as i64,
        })
    }

    /// Number of pillars `P` over the batch.
    pub fn len(&self) -> i64 {
        self.coords.size().first().copied().unwrap_or(0)
    }

    /// Whether there is no pillar in the whole batch.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The kinds the tensors have (for checks in tests and callers).
    pub fn kinds(&self) -> [Kind; 4] {
        [
            self.features.kind(),
            self.coords.kind(),
            self.num_points.kind(),
            self.batch_index.kind(),
        ]
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::config::ModelConfig;

    /// A 4 x 4 m grid of 1 m pillars: 4 rows, 4 columns, z in [-2, 2).
    fn small(max_points: usize, max_pillars: usize) -> Voxelizer {
        let mut cfg = ModelConfig::lite();
        cfg.grid.x_min_m = 0.0;
        cfg.grid.x_max_m = 4.0;
        cfg.grid.y_min_m = -2.0;
        cfg.grid.y_max_m = 2.0;
        cfg.grid.z_min_m = -2.0;
        cfg.grid.z_max_m = 2.0;
        cfg.grid.voxel_m = 1.0;
        cfg.pillars.max_points_per_pillar = max_points;
        cfg.pillars.max_pillars = max_pillars;
        // The tests of the cap keep the first points (lite.yaml ships `even`).
        cfg.pillars.sampling = PointSampling::First;
        Voxelizer::new(&cfg.grid, &cfg.pillars)
    }

    #[test]
    fn points_land_in_their_cells_in_cell_order() {
        let v = small(4, 100);
        assert_eq!(v.grid_size(), (4, 4));
        // (x, y) -> (row, col): col = floor(x), row = floor(y + 2).
        let pts = [
            [3.5, 1.5, 0.0],
            [0.5, -1.5, 0.0],
            [1.2, 0.1, 0.0],
            [0.7, -1.9, 1.0],
        ];
        let p = v.voxelize(&pts, &[0.1, 0.2, 0.3, 0.4]).unwrap();
        assert_eq!(p.coords, vec![[0, 0], [2, 1], [3, 3]]);
        assert_eq!(p.num_points, vec![2, 1, 1]);
        assert_eq!(p.features.len(), 3 * 4 * PILLAR_FEATURES);
        // Pillar 0 keeps its points in input order: (0.5, -1.5) then (0.7, -1.9).
        assert_eq!(&p.point_features(0, 0)[..4], &[0.5, -1.5, 0.0, 0.2]);
        assert_eq!(&p.point_features(0, 1)[..4], &[0.7, -1.9, 1.0, 0.4]);
    }

    #[test]
    fn features_are_exact() {
        let v = small(4, 100);
        // Two points in cell (row 2, col 1): centre (1.5, 0.5); z centre 0.
        let pts = [[1.2, 0.1, -1.0], [1.8, 0.7, 0.5]];
        let p = v.voxelize(&pts, &[0.25, 0.75]).unwrap();
        assert_eq!(p.coords, vec![[2, 1]]);
        let mean = [1.5f32, 0.4, -0.25];
        for (slot, (q, i)) in pts.iter().zip([0.25f32, 0.75]).enumerate() {
            let f = p.point_features(0, slot);
            let want = [
                q[0],
                q[1],
                q[2],
                i,
                q[0] - mean[0],
                q[1] - mean[1],
                q[2] - mean[2],
                q[0] - 1.5,
                q[1] - 0.5,
                q[2],
            ];
            for (a, b) in f.iter().zip(want) {
                assert!((a - b).abs() < 1e-6, "{f:?} vs {want:?}");
            }
        }
        // Padding slots are zero.
        assert!(p
            .point_features(0, 2)
            .iter()
            .chain(p.point_features(0, 3))
            .all(|&x| x == 0.0));
    }

    #[test]
    fn out_of_range_and_non_finite_points_are_dropped() {
        let v = small(4, 100);
        let pts = [
            [-0.01, 0.0, 0.0],    // x < x_min
            [4.0, 0.0, 0.0],      // x == x_max (half-open)
            [1.0, -2.01, 0.0],    // y < y_min
            [1.0, 2.0, 0.0],      // y == y_max
            [1.0, 0.0, -2.01],    // z < z_min
            [1.0, 0.0, 2.0],      // z == z_max
            [f32::NAN, 0.0, 0.0], // non-finite
            [1.0, f32::INFINITY, 0.0],
            [1.0, 0.0, f32::NAN],
            [1.0, 0.0, 0.0],   // kept, but NaN intensity below
            [0.0, -2.0, -2.0], // kept: lower bounds are inclusive
        ];
        let mut inten = vec![0.0; pts.len()];
        inten[9] = f32::NAN;
        let p = v.voxelize(&pts, &inten).unwrap();
        assert_eq!(p.coords, vec![[0, 0]]);
        assert_eq!(p.num_points, vec![1]);
    }

    #[test]
    fn caps_keep_first_points_and_densest_pillars() {
        let v = small(2, 2);
        // Cell (0,0): 3 points (capped to 2), cell (3,3): 1 point, cell (1,0): 2 points.
        let pts = [
            [0.1, -1.9, 0.0],
            [3.5, 1.5, 0.0],
            [0.2, -1.8, 0.0],
            [0.5, -0.5, 0.0],
            [0.3, -1.7, 0.0],
            [0.6, -0.6, 0.0],
        ];
        let p = v.voxelize(&pts, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        // Three occupied cells, two kept: the two with 2 kept points, in cell order.
        assert_eq!(p.coords, vec![[0, 0], [1, 0]]);
        assert_eq!(p.num_points, vec![2, 2]);
        // Pillar 0 kept its first two points (intensity 1 and 3), not the third.
        assert_eq!(p.point_features(0, 0)[3], 1.0);
        assert_eq!(p.point_features(0, 1)[3], 3.0);
    }

    #[test]
    fn even_sampling_keeps_evenly_spaced_points_of_full_pillars() {
        let mut cfg = ModelConfig::lite();
        cfg.grid.x_min_m = 0.0;
        cfg.grid.x_max_m = 4.0;
        cfg.grid.y_min_m = -2.0;
        cfg.grid.y_max_m = 2.0;
        cfg.grid.z_min_m = -2.0;
        cfg.grid.z_max_m = 2.0;
        cfg.grid.voxel_m = 1.0;
        cfg.pillars.max_points_per_pillar = 3;
        cfg.pillars.sampling = PointSampling::Even;
        let v = Voxelizer::new(&cfg.grid, &cfg.pillars);
        // Cell (0,0): 9 points (intensity 0..9), cell (1,0): 2 points (not full).
        let mut pts = Vec::new();
        let mut inten = Vec::new();
        for j in 0..9 {
            pts.push([0.05 + 0.1 * j as f32, -1.5, 0.0]);
            inten.push(j as f32);
            if j < 2 {
                pts.push([0.5, -0.5, 0.0]);
                inten.push(100.0 + j as f32);
            }
        }
        let p = v.voxelize(&pts, &inten).unwrap();
        assert_eq!(p.coords, vec![[0, 0], [1, 0]]);
        assert_eq!(p.num_points, vec![3, 2]);
        // Points 2, 5 and 8 of nine: one from each third of the input order.
        let kept: Vec<f32> = (0..3).map(|s| p.point_features(0, s)[3]).collect();
        assert_eq!(kept, vec![2.0, 5.0, 8.0]);
        // The mean offsets are over the kept points: x mean of points 2, 5, 8.
        let mean_x = (0.25 + 0.55 + 0.85) / 3.0;
        assert!((p.point_features(0, 0)[4] - (0.25 - mean_x)).abs() < 1e-5);
        assert_eq!(p.point_features(1, 1)[3], 101.0);
        // The default keeps the first three.
        cfg.pillars.sampling = PointSampling::First;
        let p = Voxelizer::new(&cfg.grid, &cfg.pillars)
            .voxelize(&pts, &inten)
            .unwrap();
        let kept: Vec<f32> = (0..3).map(|s| p.point_features(0, s)[3]).collect();
        assert_eq!(kept, vec![0.0, 1.0, 2.0]);
    }

    #[test]
    fn ties_at_the_pillar_cap_keep_lower_cells() {
        let v = small(4, 2);
        let pts = [[3.5, 1.5, 0.0], [2.5, 0.5, 0.0], [0.5, -1.5, 0.0]];
        let p = v.voxelize(&pts, &[0.0; 3]).unwrap();
        assert_eq!(p.coords, vec![[0, 0], [2, 2]]);
    }

    #[test]
    fn order_of_points_does_not_change_the_pillars() {
        let v = small(32, 100);
        let mut pts = Vec::new();
        for k in 0..50 {
            let t = k as f32 * 0.37;
            pts.push([(t * 1.3) % 4.0, (t * 0.7) % 4.0 - 2.0, (t % 3.0) - 1.5]);
        }
        let a = v.voxelize(&pts, &vec![0.5; pts.len()]).unwrap();
        pts.reverse();
        let b = v.voxelize(&pts, &vec![0.5; pts.len()]).unwrap();
        assert_eq!(a.coords, b.coords);
        assert_eq!(a.num_points, b.num_points);
    }

    #[test]
    fn mismatched_intensity_is_an_error() {
        let v = small(4, 4);
        let err = v.voxelize(&[[0.0; 3]], &[]).unwrap_err().to_string();
        assert!(err.contains("intensity"), "{err}");
    }

    #[test]
    fn tensors_have_the_documented_shapes() {
        let v = small(4, 100);
        let a = v
            .voxelize(&[[0.5, 0.5, 0.0], [1.5, 0.5, 0.0]], &[0.0, 0.0])
            .unwrap();
        let b = v.voxelize(&[], &[]).unwrap();
        let c = v.voxelize(&[[3.5, 1.5, 0.0]], &[0.0]).unwrap();
        let t = PillarTensors::from_batch(&[a, b, c], Device::Cpu).unwrap();
        assert_eq!(t.features.size(), vec![3, 4, PILLAR_FEATURES as i64]);
        assert_eq!(t.coords.size(), vec![3, 2]);
        assert_eq!(
            t.kinds(),
            [Kind::Float, Kind::Int64, Kind::Int64, Kind::Int64]
        );
        assert_eq!(Vec::<i64>::try_from(&t.batch_index).unwrap(), vec![0, 0, 2]);
        assert_eq!(
            Vec::<i64>::try_from(&t.coords.flatten(0, -1)).unwrap(),
            vec![2, 0, 2, 1, 3, 3]
        );
        assert_eq!(t.batch_size, 3);
        let empty = Pillars {
            max_points_per_pillar: 4,
            ..Pillars::default()
        }
        .to_tensors(Device::Cpu)
        .unwrap();
        assert!(empty.is_empty());
        assert_eq!(empty.features.size(), vec![0, 4, PILLAR_FEATURES as i64]);
    }
}
