//! Self-spatial attention (paper section 3.3): multi-scale window attention with a
//! relative position bias per window size, the scales merged by split attention
//! (V2X-ViT's pyramid window attention, ResNeSt's split attention).
//!
//! For each configured window size `P` (e.g. 2, 4, 8), a branch partitions the map into
//! non-overlapping `P x P` windows and runs multi-head self-attention among the `P^2`
//! cells of every window, adding a learned bias per head indexed by the cells' relative
//! offset (a table of `(2P - 1)^2` rows by `heads`, as in Swin). The branches are merged
//! by split attention: the mean over the map of their sum goes through
//! `Linear -> LayerNorm -> ReLU -> Linear` to one weight vector per branch, softmax over
//! the branches (a sigmoid when there is only one), and the branches are summed with
//! those channel-wise weights. The block is pre-norm: `x + SplitAttn(branches(LN(x)))`,
//! then `x + FFN(LN(x))`.
//!
//! Padding: each branch pads the map with zeros on the bottom and right to a multiple
//! of its own window size, masks the padded cells out as keys and crops its output back.
//! Windows start at the top-left corner, so this gives the same windows over the real
//! cells as padding to a multiple of the largest window would, and every window holds
//! at least one real cell. Nothing in the padding reaches a real cell.
//!
//! Cost: the windows are a batch dimension (one reshape and one batched matmul per
//! branch), the split attention is folded into the output projections (one matmul for
//! all branches, see [`WindowAttention`]), and 2 x 2 windows with few channels per head
//! are grouped so that libtorch uses BLAS. `train` is accepted for uniformity; the block
//! has no dropout or batch norm.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::attention::{
    attend, check_shape, invalid, layer_norm, linear, path_name, FeedForward, MASKED,
};
use crate::config::SpatialConfig;
use crate::error::ModelError;

/// Which head counts of [`SpatialConfig`] a block uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpatialHeads {
    /// `heads_after_temporal`: the blocks of the agent encoder.
    AfterTemporal,
    /// `heads_after_fusion`: the blocks of the ego fusion.
    AfterFusion,
}

/// libtorch multiplies batched matrices whose `rows * cols * inner` is below this with a
/// scalar loop, about ten times slower per multiply-add than its BLAS path.
const BLAS_MIN_PRODUCT: i64 = 400;
/// Largest number of windows per side grouped into one attention matrix.
const MAX_GROUP: i64 = 4;

/// Window attention at one window size. Weight keys: `qkv` (`C -> 3 * heads *
/// dim_head`, no bias), `out` (`heads * dim_head -> C`), `relative_position_bias`
/// (`[(2P - 1)^2, heads]`).
///
/// Small windows (2 x 2 with few channels per head) make matrices too small for BLAS;
/// such a branch groups `g x g` neighbouring windows into one attention matrix of
/// `(g P)^2` tokens whose pairs across windows get a `-1e30` bias (exactly the same result,
/// `g^2` times the multiply-adds, several times faster).
#[derive(Debug)]
struct WindowBranch {
    qkv: nn::Linear,
    out: nn::Linear,
    relative_position_bias: Tensor,
    /// `[G^2 * G^2]` row of the bias table (or the masked row past its end) for each
    /// (query, key) pair of a group of `G = g P` cells per side.
    relative_index: Tensor,
    window: i64,
    /// Side of a group in cells, `g * window`.
    side: i64,
    heads: i64,
    dim_head: i64,
}

impl WindowBranch {
    /// A branch; `group` forces the number of windows per group side (else chosen from
    /// [`BLAS_MIN_PRODUCT`]).
    fn new(
        p: nn::Path,
        channels: i64,
        window: i64,
        heads: i64,
        dim_head: i64,
        group: Option<i64>,
    ) -> Self {
        let inner = heads * dim_head;
        let qkv = nn::linear(
            &p / "qkv",
            channels,
            3 * inner,
            nn::LinearConfig {
                bias: false,
                ..Default::default()
            },
        );
        let out = nn::linear(&p / "out", inner, channels, Default::default());
        let span = 2 * window - 1;
        let relative_position_bias = p.var(
            "relative_position_bias",
            &[span * span, heads],
            nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        );
        let group = group.unwrap_or_else(|| {
            let mut g = 1;
            while g < MAX_GROUP && (g * window).pow(4) * dim_head < BLAS_MIN_PRODUCT {
                g += 1;
            }
            g
        });
        let side = group * window;
        // Cell i = (r, c) of a group at i = r * G + c. Same window: offset (r_i - r_j,
        // c_i - c_j) shifted by P - 1 into [0, 2P - 2] on both axes; else the masked row.
        let l = side * side;
        let index: Vec<i64> = (0..l)
            .flat_map(|i| {
                (0..l).map(move |j| {
                    let (ri, ci) = (i / side, i % side);
                    let (rj, cj) = (j / side, j % side);
                    if ri / window != rj / window || ci / window != cj / window {
                        span * span
                    } else {
                        let (ri, ci, rj, cj) = (ri % window, ci % window, rj % window, cj % window);
                        (ri - rj + window - 1) * span + (ci - cj + window - 1)
                    }
                })
            })
            .collect();
        let relative_index = Tensor::from_slice(&index).to_device(p.device());
        Self {
            qkv,
            out,
            relative_position_bias,
            relative_index,
            window,
            side,
            heads,
            dim_head,
        }
    }

    fn inner(&self) -> i64 {
        self.heads * self.dim_head
    }

    /// The bias of every (query, key) pair of a group: the relative position bias
    /// within a window, `-1e30` across windows.
    ///
    /// # Shapes
    /// returns `[heads, G^2, G^2]`.
    fn bias(&self) -> Result<Tensor, ModelError> {
        let l = self.side * self.side;
        let m = self.heads;
        let table = if self.side == self.window {
            self.relative_position_bias.shallow_clone()
        } else {
            let blocked = Tensor::f_full(
                [1, m],
                MASKED,
                (Kind::Float, self.relative_position_bias.device()),
            )?;
            Tensor::f_cat(&[&self.relative_position_bias, &blocked], 0)?
        };
        Ok(table
            .f_index_select(0, &self.relative_index)? // [L * L, heads]
            .f_view([l, l, m])?
            .f_permute([2, 0, 1])?) // [heads, L, L]
    }

    /// Height and width padded to whole groups.
    fn padded(&self, h: i64, w: i64) -> (i64, i64) {
        let g = self.side;
        ((h + g - 1) / g * g, (w + g - 1) / g * g)
    }

    /// Attention inside the windows, before the output projection, written into `dst`.
    ///
    /// # Shapes
    /// - `x`: `[B, H, W, C]` (normalised)
    /// - `dst`: `[B, Hq, Wq, heads * dim_head]` with `Hq, Wq` at least the padded size;
    ///   rows and columns past `H, W` get the padding's output
    fn attend_into(&self, x: &Tensor, dst: &Tensor) -> Result<(), ModelError> {
        let size = x.size();
        let (b, h, w) = (size[0], size[1], size[2]);
        let g = self.side;
        let (hp, wp) = self.padded(h, w);
        let (nh, nw) = (hp / g, wp / g);
        let (m, d) = (self.heads, self.dim_head);
        let is_padded = hp != h || wp != w;
        let padded = if is_padded {
            x.f_constant_pad_nd([0, 0, 0, wp - w, 0, hp - h])? // [B, Hp, Wp, C]
        } else {
            x.shallow_clone()
        };
        let qkv = linear(&self.qkv, &padded)? // [B, Hp, Wp, 3 * m * d]
            .f_view([b, nh, g, nw, g, 3, m, d].as_slice())?
            .f_permute([5, 0, 1, 3, 6, 2, 4, 7])? // [3, B, nh, nw, m, G, G, d]
            .f_reshape([3, b, nh * nw, m, g * g, d])?;
        let (q, k, v) = (qkv.get(0), qkv.get(1), qkv.get(2)); // [B, nW, m, L, d]
        let pair_mask = if is_padded {
            // [nW, 1, L, L]: a real cell sees real cells only, a padding cell anything
            // (so that no row is empty; padding rows are cropped).
            let rows = Tensor::f_arange(hp, (Kind::Int64, x.device()))?.f_lt(h)?;
            let cols = Tensor::f_arange(wp, (Kind::Int64, x.device()))?.f_lt(w)?;
            let real = rows
                .f_view([hp, 1])?
                .f_logical_and(&cols.f_view([1, wp])?)? // [Hp, Wp]
                .f_view([nh, g, nw, g])?
                .f_permute([0, 2, 1, 3])?
                .f_reshape([nh * nw, 1, g * g])?; // [nW, 1, L]
            let key_real = real.f_unsqueeze(1)?; // [nW, 1, 1, L]
            let query_pad = real.f_logical_not()?.f_unsqueeze(-1)?; // [nW, 1, L, 1]
            Some(key_real.f_logical_or(&query_pad)?)
        } else {
            None
        };
        let bias = self.bias()?;
        let o = attend(&q, &k, &v, pair_mask.as_ref(), Some(&bias))?; // [B, nW, m, L, d]
        let o = o
            .f_view([b, nh, nw, m, g, g, d].as_slice())?
            .f_permute([0, 1, 4, 2, 5, 3, 6])?; // [B, nh, G, nw, G, m, d]
        let mut slot = dst
            .f_narrow(1, 0, hp)?
            .f_narrow(2, 0, wp)?
            .f_view([b, nh, g, nw, g, m, d].as_slice())?;
        slot.f_copy_(&o)?;
        Ok(())
    }
}

/// Split attention over branches: `Linear(C, C) -> LayerNorm -> ReLU -> Linear(C, K C)`,
/// softmax over the `K` branches (sigmoid for one). Weight keys `fc1` (no bias),
/// `norm`, `fc2` (no bias).
#[derive(Debug)]
struct SplitAttention {
    fc1: nn::Linear,
    norm: nn::LayerNorm,
    fc2: nn::Linear,
    branches: i64,
    channels: i64,
}

impl SplitAttention {
    fn new(p: nn::Path, channels: i64, branches: i64) -> Self {
        let no_bias = nn::LinearConfig {
            bias: false,
            ..Default::default()
        };
        Self {
            fc1: nn::linear(&p / "fc1", channels, channels, no_bias),
            norm: layer_norm(&p / "norm", channels),
            fc2: nn::linear(&p / "fc2", channels, branches * channels, no_bias),
            branches,
            channels,
        }
    }

    /// The branch weights from the map mean of the branches' sum.
    ///
    /// # Shapes
    /// `gap`: `[B, C]` -> `[B, K, C]`.
    fn weights(&self, gap: &Tensor) -> Result<Tensor, ModelError> {
        let b = gap.size()[0];
        let a = self.norm.forward(&linear(&self.fc1, gap)?).f_relu()?;
        let logits = linear(&self.fc2, &a)?.f_view([b, self.branches, self.channels])?;
        Ok(if self.branches > 1 {
            logits.f_softmax(1, Kind::Float)?
        } else {
            logits.f_sigmoid()?
        })
    }
}

/// One self-spatial attention block. Weight keys: `norm1`, `branches.{i}` (one per
/// window size, see [`SpatialConfig::windows`]), `split`, `norm2`, `ffn`.
///
/// The split attention is folded into the branches' output projections: the branch
/// outputs `y_k = o_k W_k^T + b_k` are never formed; their map means are `mean(o_k)
/// W_k^T + b_k`, and the merged `sum_k a_k * y_k` is one matmul of the concatenated
/// `o_k` by the `a_k`-scaled `W_k` (the same result in one pass over the map).
#[derive(Debug)]
pub struct WindowAttention {
    norm1: nn::LayerNorm,
    branches: Vec<WindowBranch>,
    split: SplitAttention,
    norm2: nn::LayerNorm,
    ffn: FeedForward,
    channels: i64,
}

impl WindowAttention {
    /// A block over `channels` (`C`) channels with the head counts `heads` picks.
    pub fn new(
        p: nn::Path,
        cfg: &SpatialConfig,
        heads: SpatialHeads,
        channels: i64,
    ) -> Result<Self, ModelError> {
        let head_counts = match heads {
            SpatialHeads::AfterTemporal => &cfg.heads_after_temporal,
            SpatialHeads::AfterFusion => &cfg.heads_after_fusion,
        };
        if cfg.windows.is_empty() || cfg.windows.len() != head_counts.len() {
            return Err(invalid(
                format!("{}: spatial.windows", path_name(&p)),
                format!(
                    "need one head count per window, found {} windows and {} head counts",
                    cfg.windows.len(),
                    head_counts.len()
                ),
            ));
        }
        if cfg.windows.iter().chain(head_counts).any(|&v| v <= 0) || cfg.dim_head <= 0 {
            return Err(invalid(
                format!("{}: spatial", path_name(&p)),
                "windows, heads and dim_head must be positive",
            ));
        }
        let bp = &p / "branches";
        let branches = cfg
            .windows
            .iter()
            .zip(head_counts)
            .enumerate()
            .map(|(i, (&win, &m))| WindowBranch::new(&bp / i, channels, win, m, cfg.dim_head, None))
            .collect::<Vec<_>>();
        Ok(Self {
            norm1: layer_norm(&p / "norm1", channels),
            split: SplitAttention::new(&p / "split", channels, branches.len() as i64),
            branches,
            norm2: layer_norm(&p / "norm2", channels),
            ffn: FeedForward::new(&p / "ffn", channels, cfg.ffn_ratio.max(1) * channels),
            channels,
        })
    }

    /// The merged multi-scale attention (before the residual).
    ///
    /// # Shapes
    /// `xn`: `[B, H, W, C]` normalised -> `[B, H, W, C]` (a view of a padded tensor).
    fn attention(&self, xn: &Tensor) -> Result<Tensor, ModelError> {
        let size = xn.size();
        let (b, h, w) = (size[0], size[1], size[2]);
        let (mut hq, mut wq) = (h, w);
        for br in &self.branches {
            let (hp, wp) = br.padded(h, w);
            hq = hq.max(hp);
            wq = wq.max(wp);
        }
        let total: i64 = self.branches.iter().map(WindowBranch::inner).sum();
        let all = Tensor::f_zeros([b, hq, wq, total], (Kind::Float, xn.device()))?; // [B, Hq, Wq, sum inner]
        let mut offset = 0;
        let mut gap: Option<Tensor> = None;
        let mut parts = Vec::with_capacity(self.branches.len());
        for br in &self.branches {
            let slot = all.f_narrow(3, offset, br.inner())?;
            br.attend_into(xn, &slot)?;
            // Map mean of this branch's output y_k = o_k W_k^T + b_k.
            let mean = slot.f_narrow(1, 0, h)?.f_narrow(2, 0, w)?.f_mean_dim(
                [1, 2].as_slice(),
                false,
                Kind::Float,
            )?; // [B, inner]
            let g = linear(&br.out, &mean)?; // [B, C]
            gap = Some(match gap {
                Some(acc) => acc.f_add(&g)?,
                None => g,
            });
            parts.push((offset, br));
            offset += br.inner();
        }
        let Some(gap) = gap else {
            return Err(invalid("window attention", "no branch"));
        };
        let weights = self.split.weights(&gap)?; // [B, K, C]
        let mut w_parts = Vec::with_capacity(parts.len());
        let mut bias: Option<Tensor> = None;
        for (k, (_, br)) in parts.iter().enumerate() {
            let a = weights.f_select(1, k as i64)?; // [B, C]
                                                    // (W_k^T scaled per output channel): [B, inner, C].
            w_parts.push(
                br.out
                    .ws
                    .f_transpose(0, 1)?
                    .f_unsqueeze(0)?
                    .f_mul(&a.f_unsqueeze(1)?)?,
            );
            if let Some(bk) = &br.out.bs {
                let t = a.f_mul(bk)?;
                bias = Some(match bias {
                    Some(acc) => acc.f_add(&t)?,
                    None => t,
                });
            }
        }
        let w_all = Tensor::f_cat(&w_parts, 1)?; // [B, sum inner, C]
        let mut merged = all.f_view([b, hq * wq, total])?.f_bmm(&w_all)?; // [B, HqWq, C]
        if let Some(bias) = bias {
            merged = merged.f_add(&bias.f_unsqueeze(1)?)?;
        }
        Ok(merged
            .f_view([b, hq, wq, self.channels])?
            .f_narrow(1, 0, h)?
            .f_narrow(2, 0, w)?)
    }

    /// # Shapes
    /// `x`: `[B', C, H, W]` (`B'` = any batch of maps: scenes x frames or agents) ->
    /// `[B', C, H, W]`.
    pub fn forward_t(&self, x: &Tensor, _train: bool) -> Result<Tensor, ModelError> {
        check_shape(
            x,
            "window attention x",
            &[None, Some(self.channels), None, None],
        )?;
        let xl = x.f_permute([0, 2, 3, 1])?.f_contiguous()?; // [B', H, W, C]
        let xn = self.norm1.forward(&xl);
        let y = xl.f_add(&self.attention(&xn)?)?;
        let y = y.f_add(&self.ffn.forward(&self.norm2.forward(&y))?)?; // [B', H, W, C]
        Ok(y.f_permute([0, 3, 1, 2])?.f_contiguous()?) // [B', C, H, W]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;
    use tch::Device;

    fn cfg_small(windows: Vec<i64>) -> SpatialConfig {
        let n = windows.len();
        SpatialConfig {
            windows,
            heads_after_temporal: vec![2; n],
            heads_after_fusion: vec![4; n],
            dim_head: 4,
            ffn_ratio: 2,
        }
    }

    /// A branch's own output `o W^T + b` on `[B, H, W, C]`.
    fn branch_forward(br: &WindowBranch, x: &Tensor) -> Tensor {
        let s = x.size();
        let (hp, wp) = br.padded(s[1], s[2]);
        let dst = Tensor::zeros([s[0], hp, wp, br.inner()], (Kind::Float, Device::Cpu));
        br.attend_into(x, &dst).unwrap();
        linear(&br.out, &dst.narrow(1, 0, s[1]).narrow(2, 0, s[2])).unwrap()
    }

    /// V2X-ViT's pyramid window attention with split attention, unfused.
    fn reference(m: &WindowAttention, x: &Tensor) -> Tensor {
        let xl = x.permute([0, 2, 3, 1]);
        let xn = m.norm1.forward(&xl);
        let ys: Vec<Tensor> = m
            .branches
            .iter()
            .map(|br| branch_forward(br, &xn))
            .collect();
        let stacked = Tensor::stack(&ys, 1); // [B, K, H, W, C]
        let gap = stacked
            .sum_dim_intlist([1].as_slice(), false, Kind::Float)
            .mean_dim([1, 2].as_slice(), false, Kind::Float);
        let w = m.split.weights(&gap).unwrap(); // [B, K, C]
        let s = w.size();
        let merged = (stacked * w.view([s[0], s[1], 1, 1, s[2]])).sum_dim_intlist(
            [1].as_slice(),
            false,
            Kind::Float,
        );
        let y = xl + merged;
        let y = &y + m.ffn.forward(&m.norm2.forward(&y)).unwrap();
        y.permute([0, 3, 1, 2])
    }

    #[test]
    fn output_has_the_input_shape_for_both_configs_and_odd_sizes() {
        for cfg in [ModelConfig::lite(), ModelConfig::paper()] {
            for heads in [SpatialHeads::AfterTemporal, SpatialHeads::AfterFusion] {
                let vs = nn::VarStore::new(Device::Cpu);
                let m =
                    WindowAttention::new(vs.root() / "spatial", &cfg.spatial, heads, 16).unwrap();
                for (h, w) in [(8, 8), (5, 11)] {
                    let x = Tensor::randn([2, 16, h, w], (Kind::Float, Device::Cpu));
                    let y = m.forward_t(&x, false).unwrap();
                    assert_eq!(y.size(), vec![2, 16, h, w]);
                    assert_eq!(y.isnan().sum(Kind::Int64).int64_value(&[]), 0);
                }
            }
        }
    }

    #[test]
    fn the_folded_split_attention_equals_the_reference() {
        tch::manual_seed(8);
        for windows in [vec![2, 4], vec![2, 4, 8], vec![3]] {
            let vs = nn::VarStore::new(Device::Cpu);
            let cfg = cfg_small(windows);
            let m =
                WindowAttention::new(vs.root() / "s", &cfg, SpatialHeads::AfterFusion, 8).unwrap();
            let x = Tensor::randn([2, 8, 9, 13], (Kind::Float, Device::Cpu));
            let got = m.forward_t(&x, false).unwrap();
            let want = reference(&m, &x);
            assert!((got - want).abs().max().double_value(&[]) < 1e-4);
        }
    }

    #[test]
    fn relative_bias_table_has_the_swin_shape_and_index() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = cfg_small(vec![2, 4]);
        let _m = WindowAttention::new(vs.root() / "s", &cfg, SpatialHeads::AfterFusion, 8).unwrap();
        let vars = vs.variables();
        assert_eq!(
            vars["s.branches.0.relative_position_bias"].size(),
            vec![9, 4]
        );
        assert_eq!(
            vars["s.branches.1.relative_position_bias"].size(),
            vec![49, 4]
        );
        assert_eq!(vars["s.branches.1.qkv.weight"].size(), vec![48, 8]);
        assert!(vars.contains_key("s.split.fc2.weight"));
        let b = WindowBranch::new(vs.root() / "t", 8, 2, 1, 4, Some(1));
        // Zero offset is the centre row (1, 1) = 4 of the 3 x 3 table.
        let idx: Vec<i64> = Vec::try_from(&b.relative_index).unwrap();
        assert_eq!(idx, vec![4, 3, 1, 0, 5, 4, 2, 1, 7, 6, 4, 3, 8, 7, 5, 4]);
        // Grouped 2 x 2 windows of 2: cells 0 (0, 0) and 2 (0, 2) are in different
        // windows (the masked row 9), cells 0 and 5 (1, 1) in the same (offset (-1, -1)).
        let g = WindowBranch::new(vs.root() / "u", 8, 2, 1, 4, Some(2));
        assert_eq!(g.side, 4);
        let idx: Vec<i64> = Vec::try_from(&g.relative_index).unwrap();
        assert_eq!((idx[2], idx[5], idx[5 * 16]), (9, 0, 8));
    }

    #[test]
    fn grouped_windows_give_the_same_result() {
        tch::manual_seed(9);
        let vs = nn::VarStore::new(Device::Cpu);
        let one = WindowBranch::new(vs.root() / "a", 8, 2, 2, 4, Some(1));
        let two = WindowBranch::new(vs.root() / "b", 8, 2, 2, 4, Some(2));
        let three = WindowBranch::new(vs.root() / "c", 8, 2, 2, 4, Some(3));
        tch::no_grad(|| {
            for other in [&two, &three] {
                other.qkv.ws.shallow_clone().copy_(&one.qkv.ws);
                other.out.ws.shallow_clone().copy_(&one.out.ws);
                other
                    .out
                    .bs
                    .as_ref()
                    .unwrap()
                    .shallow_clone()
                    .copy_(one.out.bs.as_ref().unwrap());
                other
                    .relative_position_bias
                    .shallow_clone()
                    .copy_(&one.relative_position_bias);
            }
        });
        for (h, w) in [(8, 8), (5, 7)] {
            let x = Tensor::randn([2, h, w, 8], (Kind::Float, Device::Cpu));
            let a = branch_forward(&one, &x);
            for other in [&two, &three] {
                let b = branch_forward(other, &x);
                assert!((&a - b).abs().max().double_value(&[]) < 1e-5);
            }
        }
    }

    /// A branch's output at a cell depends on the cells of its own window only (the
    /// split-attention gate pools the whole map by design, so test the branches).
    #[test]
    fn cells_only_see_their_window() {
        tch::manual_seed(5);
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = cfg_small(vec![2, 4]);
        let m =
            WindowAttention::new(vs.root() / "s", &cfg, SpatialHeads::AfterTemporal, 8).unwrap();
        let x = Tensor::randn([1, 8, 8, 8], (Kind::Float, Device::Cpu)); // [B, H, W, C]
        let x2 = x.copy();
        let _ = x2.narrow(1, 2, 1).narrow(2, 3, 1).fill_(7.0); // cell (2, 3)
        for (br, p) in m.branches.iter().zip([2i64, 4]) {
            let d = (branch_forward(br, &x) - branch_forward(br, &x2))
                .abs()
                .sum_dim_intlist([0, 3].as_slice(), false, Kind::Float); // [H, W]
            for r in 0..8 {
                for c in 0..8 {
                    let same_window = r / p == 2 / p && c / p == 3 / p;
                    let v = d.double_value(&[r, c]);
                    assert_eq!(v > 0.0, same_window, "window {p}, cell ({r}, {c}): {v}");
                }
            }
        }
    }

    #[test]
    fn padding_never_reaches_real_cells() {
        tch::manual_seed(6);
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = cfg_small(vec![2, 4]);
        let m = WindowAttention::new(vs.root() / "s", &cfg, SpatialHeads::AfterFusion, 8).unwrap();
        // The window-4 branch on a 2 x 8 map pads rows 2 -> 4; with the padded keys
        // masked, each window's output equals attention over its 8 real cells only.
        let br = &m.branches[1];
        assert_eq!(br.side, 4);
        let x = Tensor::randn([1, 2, 8, 8], (Kind::Float, Device::Cpu)); // [B, H, W, C]
        let padded_out = branch_forward(br, &x);
        let qkv = linear(&br.qkv, &x).unwrap().view([1, 2, 8, 3, 4, 4]);
        let bias = br.bias().unwrap(); // [4, 16, 16]
        for win in 0..2 {
            // Rows 0-1 of the window are its cells 0..8 (i = r * 4 + c).
            let cells = qkv.narrow(2, 4 * win, 4).reshape([8, 3, 4, 4]);
            let q = cells.select(1, 0).transpose(0, 1); // [heads, 8, d]
            let k = cells.select(1, 1).transpose(0, 1);
            let v = cells.select(1, 2).transpose(0, 1);
            let bsub = bias.narrow(1, 0, 8).narrow(2, 0, 8);
            let o = attend(&q, &k, &v, None, Some(&bsub)).unwrap(); // [heads, 8, d]
            let o = linear(&br.out, &o.transpose(0, 1).reshape([8, 16])).unwrap();
            let got = padded_out.narrow(2, 4 * win, 4).reshape([8, 8]);
            assert!((o - got).abs().max().double_value(&[]) < 1e-5);
        }
        // Garbage in the padding region cannot exist (it is zero-padded inside), and the
        // gradient through padded windows is finite.
        let x = Tensor::randn([1, 8, 6, 7], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let y = m.forward_t(&x, true).unwrap();
        assert_eq!(y.size(), vec![1, 8, 6, 7]);
        y.sum(Kind::Float).backward();
        assert_eq!(x.grad().isnan().sum(Kind::Int64).int64_value(&[]), 0);
        for (name, v) in vs.variables() {
            let g = v.grad();
            assert!(g.defined(), "{name} has no gradient");
            assert_eq!(g.isnan().sum(Kind::Int64).int64_value(&[]), 0, "{name}");
        }
    }

    #[test]
    fn inconsistent_configs_are_errors() {
        let vs = nn::VarStore::new(Device::Cpu);
        let mut cfg = cfg_small(vec![2, 4]);
        cfg.heads_after_fusion = vec![4];
        assert!(WindowAttention::new(vs.root() / "s", &cfg, SpatialHeads::AfterFusion, 8).is_err());
        let m =
            WindowAttention::new(vs.root() / "t", &cfg, SpatialHeads::AfterTemporal, 8).unwrap();
        assert!(m
            .forward_t(
                &Tensor::zeros([1, 4, 4, 4], (Kind::Float, Device::Cpu)),
                false
            )
            .is_err());
    }
}
