//! Warping BEV maps between agents' grids by a planar relative pose, with
//! `grid_sample` (bilinear, zero padding, `align_corners = false`).
//!
//! Every agent's map covers the same grid (`GridConfig`) in its own model frame:
//! column `c` spans `x_min + c * res .. + res`, row `r` spans `y_min + r * res .. + res`.
//! `grid_sample`'s normalised coordinates are `u = -1` at the left edge of column 0 and
//! `+1` at the right edge of the last column (likewise `v` for rows, growing with `y`),
//! so with `S = diag(hx, hy)` (half extents) and `o` the grid centre, a point is
//! `p = S [u, v] + o`. For an output cell of the ego at `p_e`, the agent's map is
//! sampled at `p_a = R^T (p_e - t)` where `ego_from_agent = (t = (dx, dy), yaw)`, i.e.
//!
//! `[u_a, v_a] = S^-1 R^T S [u_e, v_e] + S^-1 (R^T (o - t) - o)` = `theta [u_e, v_e, 1]`.
//!
//! The same map is the ego's view of everything the agent sees, so the agent's content
//! at `p_a` lands at `p_e = R p_a + t`. The same function warps an agent's past frames
//! into its current frame (`current_from_past`).
//!
//! Cell masks: an output cell is valid when its sample point lies inside the agent's
//! grid (`|u_a| <= 1` and `|v_a| <= 1`), computed from the same sampling grid. That is
//! where warping a map of ones gives more than one half away from the corners, without
//! the extra sampling pass.

use tch::{Device, Kind, Tensor};

use crate::attention::{check_shape, invalid};
use crate::config::GridConfig;
use crate::error::ModelError;

/// `grid_sample` interpolation mode: bilinear.
const BILINEAR: i64 = 0;
/// `grid_sample` padding mode: zeros.
const ZEROS: i64 = 0;

/// Affine matrices for [`warp`]: the sampling transform from the ego's normalised grid
/// to each agent's.
///
/// `ego_from_agent[i]` is agent `i`'s pose in the ego's frame as `(dx, dy, dyaw)`
/// (metres, radians).
///
/// # Shapes
/// returns `[N, 2, 3]` f32 on `device`, `N = ego_from_agent.len()`.
pub fn affine_theta(
    ego_from_agent: &[(f64, f64, f64)],
    grid: &GridConfig,
    device: Device,
) -> Result<Tensor, ModelError> {
    let res = grid.feature_res_m();
    let (w, h) = (grid.feature_cols(), grid.feature_rows());
    if res.is_nan() || res <= 0.0 || w <= 0 || h <= 0 {
        return Err(invalid(
            "warp grid",
            format!("empty grid {h} x {w} of {res} m cells"),
        ));
    }
    let (hx, hy) = (0.5 * w as f64 * res, 0.5 * h as f64 * res);
    let (ox, oy) = (grid.x_min_m + hx, grid.y_min_m + hy);
    let mut data = Vec::with_capacity(ego_from_agent.len() * 6);
    for &(dx, dy, yaw) in ego_from_agent {
        if !(dx.is_finite() && dy.is_finite() && yaw.is_finite()) {
            return Err(invalid(
                "ego_from_agent",
                format!("non-finite pose ({dx}, {dy}, {yaw})"),
            ));
        }
        let (s, c) = yaw.sin_cos();
        // R^T = [[c, s], [-s, c]]; A = S^-1 R^T S; b = S^-1 (R^T (o - t) - o).
        let (ex, ey) = (ox - dx, oy - dy);
        let bx = (c * ex + s * ey - ox) / hx;
        let by = (-s * ex + c * ey - oy) / hy;
        data.extend([c, s * hy / hx, bx, -s * hx / hy, c, by].map(|v| v as f32));
    }
    let n = ego_from_agent.len() as i64;
    Ok(Tensor::f_from_slice(&data)?
        .f_view([n, 2, 3])?
        .f_to_device(device)?)
}

/// The sampling grid of `theta` over an `h x w` output.
///
/// # Shapes
/// `theta`: `[N, 2, 3]` -> `[N, H, W, 2]` (normalised `(u, v)`).
fn sampling_grid(theta: &Tensor, c: i64, h: i64, w: i64) -> Result<Tensor, ModelError> {
    let n = check_shape(theta, "warp theta", &[None, Some(2), Some(3)])?[0];
    Ok(Tensor::f_affine_grid_generator(
        &theta.f_to_kind(Kind::Float)?,
        [n, c, h, w],
        false,
    )?)
}

/// Warps maps by `theta` (from [`affine_theta`]): bilinear, zeros outside.
///
/// # Shapes
/// `x`: `[N, C, H, W]`, `theta`: `[N, 2, 3]` -> `[N, C, H, W]`.
pub fn warp(x: &Tensor, theta: &Tensor) -> Result<Tensor, ModelError> {
    Ok(warp_with_mask(x, theta)?.0)
}

/// The cells of an `h x w` output whose sample point lies in the source grid.
///
/// # Shapes
/// `theta`: `[N, 2, 3]` -> `[N, 1, H, W]` bool.
pub fn cell_mask(theta: &Tensor, h: i64, w: i64) -> Result<Tensor, ModelError> {
    mask_of(&sampling_grid(theta, 1, h, w)?)
}

/// `[N, H, W, 2]` grid -> `[N, 1, H, W]` inside mask.
fn mask_of(grid: &Tensor) -> Result<Tensor, ModelError> {
    Ok(grid
        .f_abs()?
        .f_le(1.0)?
        .f_all_dim(-1, false)?
        .f_unsqueeze(1)?)
}

/// [`warp`] and [`cell_mask`] from one sampling grid.
///
/// # Shapes
/// `x`: `[N, C, H, W]`, `theta`: `[N, 2, 3]` -> (`[N, C, H, W]`, `[N, 1, H, W]` bool).
pub fn warp_with_mask(x: &Tensor, theta: &Tensor) -> Result<(Tensor, Tensor), ModelError> {
    let s = check_shape(x, "warp x", &[None, None, None, None])?;
    check_shape(theta, "warp theta", &[Some(s[0]), Some(2), Some(3)])?;
    let grid = sampling_grid(&theta.f_to_device(x.device())?, s[1], s[2], s[3])?;
    let y = x.f_grid_sampler(&grid, BILINEAR, ZEROS, false)?;
    Ok((y, mask_of(&grid)?))
}

/// Warped maps and their cell masks.
#[derive(Debug)]
pub struct Warped {
    /// `[N, C, H, W]` maps on the target grid.
    pub features: Tensor,
    /// `[N, 1, H, W]` bool, cells inside each source grid.
    pub cell_mask: Tensor,
}

/// Warps agents' maps into the ego's grid. Agents at the identity pose (the ego itself)
/// are copied exactly rather than resampled.
///
/// # Shapes
/// `x`: `[N, C, H, W]` (the grid of `grid`), `ego_from_agent.len() == N` ->
/// [`Warped`].
pub fn warp_to_ego(
    x: &Tensor,
    ego_from_agent: &[(f64, f64, f64)],
    grid: &GridConfig,
) -> Result<Warped, ModelError> {
    let s = check_shape(
        x,
        "warp x",
        &[Some(ego_from_agent.len() as i64), None, None, None],
    )?;
    let theta = affine_theta(ego_from_agent, grid, x.device())?;
    let (features, mask) = warp_with_mask(x, &theta)?;
    let identity: Vec<i64> = ego_from_agent
        .iter()
        .enumerate()
        .filter(|(_, p)| **p == (0.0, 0.0, 0.0))
        .map(|(i, _)| i as i64)
        .collect();
    if !identity.is_empty() {
        let idx = Tensor::f_from_slice(&identity)?.f_to_device(x.device())?;
        let features = features.f_index_copy(0, &idx, &x.f_index_select(0, &idx)?)?;
        let ones = Tensor::f_ones(
            [identity.len() as i64, 1, s[2], s[3]],
            (Kind::Bool, x.device()),
        )?;
        let cell_mask = mask.f_index_copy(0, &idx, &ones)?;
        return Ok(Warped {
            features,
            cell_mask,
        });
    }
    Ok(Warped {
        features,
        cell_mask: mask,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;

    /// A 6 x 8 grid of 1 m cells: x in [-4, 4), y in [-3, 3).
    fn grid() -> GridConfig {
        GridConfig {
            x_min_m: -4.0,
            x_max_m: 4.0,
            y_min_m: -3.0,
            y_max_m: 3.0,
            z_min_m: -3.0,
            z_max_m: 1.0,
            voxel_m: 0.5,
            feature_stride: 2,
        }
    }

    fn hot(n: i64, r: i64, c: i64) -> Tensor {
        let x = Tensor::zeros([n, 1, 6, 8], (Kind::Float, Device::Cpu));
        let _ = x.narrow(2, r, 1).narrow(3, c, 1).fill_(1.0);
        x
    }

    #[test]
    fn the_identity_is_exact() {
        let x = Tensor::randn([2, 3, 6, 8], (Kind::Float, Device::Cpu));
        let w = warp_to_ego(&x, &[(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)], &grid()).unwrap();
        assert_eq!((&w.features - &x).abs().max().double_value(&[]), 0.0);
        assert!(bool::try_from(w.cell_mask.all()).unwrap());
        // The plain sampler at the identity is exact up to float rounding.
        let theta = affine_theta(&[(0.0, 0.0, 0.0)], &grid(), Device::Cpu).unwrap();
        let t: Vec<f32> = Vec::try_from(theta.flatten(0, -1)).unwrap();
        assert_eq!(t, vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        let y = warp(&x.narrow(0, 0, 1), &theta).unwrap();
        assert!((y - x.narrow(0, 0, 1)).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn a_translation_by_k_cells_shifts_by_k_cells() {
        let x = Tensor::randn([1, 2, 6, 8], (Kind::Float, Device::Cpu));
        // The agent is 2 m ahead (+x) and 1 m left (+y) of the ego: its content moves by
        // +2 columns and +1 row in the ego's grid.
        let w = warp_to_ego(&x, &[(2.0, 1.0, 0.0)], &grid()).unwrap();
        let got = w.features.narrow(2, 1, 5).narrow(3, 2, 6);
        let want = x.narrow(2, 0, 5).narrow(3, 0, 6);
        assert!((got - want).abs().max().double_value(&[]) < 1e-5);
        // Uncovered cells are zero and masked.
        assert!(w.features.narrow(3, 0, 2).abs().max().double_value(&[]) < 1e-6);
        let m = w.cell_mask.to_kind(Kind::Int64);
        assert_eq!(m.sum(Kind::Int64).int64_value(&[]), 5 * 6);
        assert_eq!(m.int64_value(&[0, 0, 0, 7]), 0);
        assert_eq!(m.int64_value(&[0, 0, 1, 2]), 1);
    }

    #[test]
    fn a_quarter_turn_moves_a_hot_cell_where_geometry_says() {
        // Agent cell (row 1, col 5): centre x = -4 + 5.5 = 1.5, y = -3 + 1.5 = -1.5.
        // The agent is turned +90 degrees at the ego's origin: p_e = R p_a = (1.5, 1.5)
        // -> col 5, row 4.
        let x = hot(1, 1, 5);
        let w = warp_to_ego(&x, &[(0.0, 0.0, std::f64::consts::FRAC_PI_2)], &grid()).unwrap();
        let y = w.features.get(0).get(0);
        assert!((y.double_value(&[4, 5]) - 1.0).abs() < 1e-5, "{y}");
        assert!(y.sum(Kind::Float).double_value(&[]) - 1.0 < 1e-5);
        // With a translation too: +1 m x, -2 m y -> (2.5, -0.5) -> col 6, row 2.
        let w = warp_to_ego(&x, &[(1.0, -2.0, std::f64::consts::FRAC_PI_2)], &grid()).unwrap();
        assert!((w.features.double_value(&[0, 0, 2, 6]) - 1.0).abs() < 1e-5);
        // -90 degrees: p_e = (-1.5, -1.5) -> col 2, row 1.
        let w = warp_to_ego(&x, &[(0.0, 0.0, -std::f64::consts::FRAC_PI_2)], &grid()).unwrap();
        assert!((w.features.double_value(&[0, 0, 1, 2]) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn works_on_the_shipped_grids_and_rejects_bad_input() {
        for cfg in [ModelConfig::lite(), ModelConfig::paper()] {
            let (h, w) = (cfg.grid.feature_rows(), cfg.grid.feature_cols());
            let x = Tensor::ones([2, 1, h, w], (Kind::Float, Device::Cpu));
            let out = warp_to_ego(&x, &[(0.0, 0.0, 0.0), (10.0, -5.0, 0.3)], &cfg.grid).unwrap();
            assert_eq!(out.features.size(), vec![2, 1, h, w]);
            assert_eq!(out.cell_mask.size(), vec![2, 1, h, w]);
            // A shifted map of ones is one where the mask says so (away from the border).
            let inside = out
                .features
                .get(1)
                .ge(0.999)
                .to_kind(Kind::Int64)
                .sum(Kind::Int64)
                .int64_value(&[]);
            let masked = out
                .cell_mask
                .get(1)
                .to_kind(Kind::Int64)
                .sum(Kind::Int64)
                .int64_value(&[]);
            assert!(
                (inside - masked).abs() < (h + w) * 2,
                "{inside} vs {masked}"
            );
        }
        let x = Tensor::ones([2, 1, 6, 8], (Kind::Float, Device::Cpu));
        assert!(warp_to_ego(&x, &[(0.0, 0.0, 0.0)], &grid()).is_err());
        assert!(warp_to_ego(&x, &[(0.0, 0.0, 0.0), (f64::NAN, 0.0, 0.0)], &grid()).is_err());
    }
}
