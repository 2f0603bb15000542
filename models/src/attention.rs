//! Pieces shared by the attention stages (`temporal.rs`, `window.rs`, `fusion.rs`,
//! `map.rs`): the masked attention core, multi-head attention, the feed-forward layer, a
//! pre-norm transformer layer, and sinusoidal encodings of scalars (time) and 2D
//! positions.
//!
//! Everything works on channel-last token tensors `[..., L, C]` with any number of
//! leading batch dimensions, so a stage reshapes its map once (`[B, C, H, W]` to
//! `[B, H, W, C]`, or windows, or cells x agents) and the attention is one batched
//! matmul over all cells, windows or agents, never a loop over them.
//!
//! Masks follow `models/DESIGN.md`: `Kind::Bool`, `true` = valid. Masked keys get a
//! `-1e30` bias before the softmax, which gives them exactly zero weight as `-inf`
//! would; a query whose keys are all masked outputs zeros (never NaN, and with finite
//! gradients).

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::error::ModelError;

/// An [`ModelError::InvalidInput`] naming the input.
pub(crate) fn invalid(what: impl Into<String>, reason: impl Into<String>) -> ModelError {
    ModelError::InvalidInput {
        what: what.into(),
        reason: reason.into(),
    }
}

/// Checks a tensor's shape against `expected` (`None` = any size) and returns its sizes.
pub(crate) fn check_shape(
    t: &Tensor,
    what: &str,
    expected: &[Option<i64>],
) -> Result<Vec<i64>, ModelError> {
    let size = t.size();
    let ok = size.len() == expected.len()
        && size
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| e == *s));
    if ok {
        Ok(size)
    } else {
        let want: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("_".to_string(), |e| e.to_string()))
            .collect();
        Err(invalid(
            what,
            format!("expected shape [{}], found {:?}", want.join(", "), size),
        ))
    }
}

/// Checks a tensor's kind.
pub(crate) fn check_kind(t: &Tensor, what: &str, kind: Kind) -> Result<(), ModelError> {
    if t.kind() == kind {
        Ok(())
    } else {
        Err(invalid(
            what,
            format!("expected kind {kind:?}, found {:?}", t.kind()),
        ))
    }
}

/// The dotted name of a variable-store path (`fusion.blocks.0`), for errors.
pub(crate) fn path_name(p: &nn::Path) -> String {
    p.components().collect::<Vec<_>>().join(".")
}

/// A layer norm over the last (channel) dimension, weight key `weight` and `bias`.
pub fn layer_norm(p: nn::Path, dim: i64) -> nn::LayerNorm {
    nn::layer_norm(p, vec![dim], Default::default())
}

/// Fallible `Linear` forward (tch's `Module::forward` panics on a shape mismatch).
pub(crate) fn linear(l: &nn::Linear, x: &Tensor) -> Result<Tensor, ModelError> {
    Ok(x.f_linear(&l.ws, l.bs.as_ref())?)
}

/// Scaled dot-product attention with optional key mask and additive bias.
///
/// `softmax(q k^T / sqrt(d) + bias)` over keys masked by `key_mask`, times `v`. Keys
/// with a `false` mask get a bias of `-1e30`, which, like `-inf`, gives them exactly
/// zero weight; a query row with no valid key outputs exactly zero with a finite
/// gradient (it attends uniformly to every key internally and is then zeroed, rather
/// than computing `0 / 0`).
///
/// # Shapes
/// - `q`: `[..., L, d]`, `k`: `[..., S, d]`, `v`: `[..., S, dv]` (same leading dims,
///   or broadcastable as for `matmul`)
/// - `key_mask`: `Kind::Bool`, broadcastable to `[..., L, S]` (typically `[..., 1, S]`)
/// - `bias`: float, broadcastable to `[..., L, S]` (e.g. a relative position bias
///   `[heads, L, S]`)
/// - returns `[..., L, dv]`
pub fn attend(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    key_mask: Option<&Tensor>,
    bias: Option<&Tensor>,
) -> Result<Tensor, ModelError> {
    let d = q.size().last().copied().unwrap_or(1).max(1);
    let mut scores = q
        .f_matmul(&k.f_transpose(-2, -1)?)? // [..., L, S]
        .f_mul_scalar(1.0 / (d as f64).sqrt())?;
    // One additive term: the bias plus the mask's, combined while they are small.
    let (mask_bias, none) = match key_mask {
        Some(m) => {
            let (b, none) = mask_to_bias(m, -1)?;
            (Some(b), Some(none))
        }
        None => (None, None),
    };
    let add = match (bias, mask_bias) {
        (Some(b), Some(m)) => Some(b.f_add(&m)?),
        (Some(b), None) => Some(b.shallow_clone()),
        (None, m) => m,
    };
    if let Some(a) = add {
        scores = scores.f_add(&a)?;
    }
    let out = softmax_dim(&scores, -1)?.f_matmul(v)?; // [..., L, dv]
    zero_rows(out, none.as_ref())
}

/// Additive bias of a mask: masked keys get this, which gives them exactly zero
/// weight after the softmax (`exp` underflows) like `-inf`, while a row whose keys are
/// all masked stays finite (uniform), to be zeroed after.
pub(crate) const MASKED: f64 = -1e30;

/// The additive bias of `key_mask` and the rows without any valid key along `dim`.
///
/// # Shapes
/// `key_mask`: bool `[...]` -> (f32 bias `[...]`, bool `[...]` with `dim` of size 1).
fn mask_to_bias(key_mask: &Tensor, dim: i64) -> Result<(Tensor, Tensor), ModelError> {
    check_kind(key_mask, "key_mask", Kind::Bool)?;
    let bias = Tensor::f_zeros_like(&key_mask.f_to_kind(Kind::Float)?)?
        .f_masked_fill(&key_mask.f_logical_not()?, MASKED)?;
    let none = key_mask.f_any_dim(dim, true)?.f_logical_not()?;
    Ok((bias, none))
}

/// Zeroes `x` where `none` is true (skipped when no row is empty).
fn zero_rows(x: Tensor, none: Option<&Tensor>) -> Result<Tensor, ModelError> {
    match none {
        Some(n) if bool::try_from(n.f_any()?)? => Ok(x.f_masked_fill(n, 0.0)?),
        _ => Ok(x),
    }
}

/// Keys up to this many use the explicit `exp / sum` softmax: libtorch's CPU softmax
/// over a short last axis is several times slower (it vectorises along that axis).
const SHORT_SOFTMAX: i64 = 32;

/// Softmax over the last axis with keys masked by `key_mask`.
///
/// Masked keys get exactly zero weight (a `-1e30` bias); rows without a valid key are
/// all zero (uniform over their keys for the softmax, zeroed after it, so neither the
/// value nor the gradient is NaN).
///
/// # Shapes
/// `scores`: `[..., S]`, `key_mask`: bool broadcastable to it -> `[..., S]`.
pub fn masked_softmax(scores: &Tensor, key_mask: Option<&Tensor>) -> Result<Tensor, ModelError> {
    masked_softmax_dim(scores, key_mask, -1)
}

/// [`masked_softmax`] over axis `dim`.
///
/// # Shapes
/// `scores`: any, `key_mask`: bool broadcastable to it; the softmax runs along `dim`.
pub fn masked_softmax_dim(
    scores: &Tensor,
    key_mask: Option<&Tensor>,
    dim: i64,
) -> Result<Tensor, ModelError> {
    let Some(mask) = key_mask else {
        return softmax_dim(scores, dim);
    };
    let (bias, none) = mask_to_bias(mask, dim)?;
    let attn = softmax_dim(&scores.f_add(&bias)?, dim)?;
    zero_rows(attn, Some(&none))
}

/// Softmax along `dim`; every row must hold a finite value.
fn softmax_dim(x: &Tensor, dim: i64) -> Result<Tensor, ModelError> {
    let nd = x.dim() as i64;
    let d = if dim < 0 { dim + nd } else { dim };
    let s = usize::try_from(d)
        .ok()
        .and_then(|d| x.size().get(d).copied())
        .unwrap_or(0);
    if s == 0 || (d == nd - 1 && s > SHORT_SOFTMAX) {
        return Ok(x.f_softmax(dim, Kind::Float)?);
    }
    // Softmax is shift invariant: the detached max changes neither value nor gradient.
    let max = x.f_amax([dim].as_slice(), true)?.f_detach()?;
    let e = x.f_sub(&max)?.f_exp()?;
    let sum = e.f_sum_dim_intlist([dim].as_slice(), true, Kind::Float)?;
    Ok(e.f_div(&sum)?)
}

/// Attention of one query per batch element over `S` keys, channel-last with the heads
/// interleaved in the channels (`c = head * d + i`), by broadcasting instead of tiny
/// matmuls (several times faster for `S` of a few keys).
///
/// # Shapes
/// - `q`: `[..., C]`, `k`, `v`: `[..., S, C]`, `C = heads * d`
/// - `key_mask`: bool broadcastable to `[..., S]`
/// - returns `[..., C]`; zero where no key is valid
pub fn attend_one(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: i64,
    key_mask: Option<&Tensor>,
) -> Result<Tensor, ModelError> {
    let mut ks = k.size();
    let c = ks.pop().unwrap_or(0);
    let d = c / heads.max(1);
    let mut split = ks.clone();
    split.extend([heads, d]); // [..., S, h, d]
    let scores = q
        .f_unsqueeze(-2)?
        .f_mul(k)?
        .f_reshape(split.as_slice())?
        .f_sum_dim_intlist([-1].as_slice(), false, Kind::Float)?
        .f_mul_scalar(1.0 / (d.max(1) as f64).sqrt())?; // [..., S, h]
    let mask = key_mask.map(|m| m.f_unsqueeze(-1)).transpose()?; // [..., S, 1]
    let attn = masked_softmax_dim(&scores, mask.as_ref(), -2)?; // [..., S, h]
    let mut out = ks;
    out.pop();
    out.push(c);
    Ok(attn
        .f_unsqueeze(-1)?
        .f_mul(&v.f_reshape(split.as_slice())?)?
        .f_sum_dim_intlist([-3].as_slice(), false, Kind::Float)? // [..., h, d]
        .f_reshape(out.as_slice())?)
}

/// Splits the channels of tokens into heads.
///
/// # Shapes
/// `[..., L, heads * d]` -> `[..., heads, L, d]` (a view).
pub(crate) fn split_heads(x: &Tensor, heads: i64) -> Result<Tensor, ModelError> {
    let mut size = x.size();
    let c = size.pop().unwrap_or(0);
    let l = size.pop().unwrap_or(0);
    let mut shape = size.clone();
    shape.extend([l, heads, c / heads.max(1)]);
    let n = shape.len() as i64;
    Ok(x.f_view(shape.as_slice())?.f_transpose(n - 3, n - 2)?)
}

/// Merges heads back into channels.
///
/// # Shapes
/// `[..., heads, L, d]` -> `[..., L, heads * d]`.
pub(crate) fn merge_heads(x: &Tensor) -> Result<Tensor, ModelError> {
    let mut size = x.size();
    let d = size.pop().unwrap_or(0);
    let l = size.pop().unwrap_or(0);
    let h = size.pop().unwrap_or(0);
    let n = x.dim() as i64;
    size.extend([l, h * d]);
    Ok(x.f_transpose(n - 3, n - 2)?.f_reshape(size.as_slice())?)
}

/// Multi-head attention with separate query, key, value and output projections.
///
/// Weight keys: `q`, `k`, `v` (`dim -> heads * dim_head`, with bias), `out`
/// (`heads * dim_head -> dim`).
#[derive(Debug)]
pub struct MultiHeadAttention {
    pub(crate) q: nn::Linear,
    pub(crate) k: nn::Linear,
    pub(crate) v: nn::Linear,
    pub(crate) out: nn::Linear,
    pub(crate) heads: i64,
}

impl MultiHeadAttention {
    /// Attention from `dim` channels with `heads` heads of `dim_head` channels.
    pub fn new(p: nn::Path, dim: i64, heads: i64, dim_head: i64) -> Result<Self, ModelError> {
        if dim <= 0 || heads <= 0 || dim_head <= 0 {
            return Err(invalid(
                path_name(&p),
                format!("need dim, heads, dim_head > 0, found {dim}, {heads}, {dim_head}"),
            ));
        }
        let inner = heads * dim_head;
        let c = Default::default();
        Ok(Self {
            q: nn::linear(&p / "q", dim, inner, c),
            k: nn::linear(&p / "k", dim, inner, c),
            v: nn::linear(&p / "v", dim, inner, c),
            out: nn::linear(&p / "out", inner, dim, c),
            heads,
        })
    }

    /// Attention of queries `x_q` over keys `x_k` with values `x_v` (the inputs of the
    /// projections: pass `x + pos` for `x_q` and `x_k` and `x` for `x_v` to add a
    /// position embedding to queries and keys only).
    ///
    /// # Shapes
    /// - `x_q`: `[..., L, dim]`; `x_k`, `x_v`: `[..., S, dim]`
    /// - `key_mask`: bool, broadcastable to `[..., heads, L, S]` (e.g. `[..., 1, 1, S]`)
    /// - `bias`: broadcastable to `[..., heads, L, S]`
    /// - returns `[..., L, dim]`
    pub fn forward_qkv(
        &self,
        x_q: &Tensor,
        x_k: &Tensor,
        x_v: &Tensor,
        key_mask: Option<&Tensor>,
        bias: Option<&Tensor>,
    ) -> Result<Tensor, ModelError> {
        let q = split_heads(&linear(&self.q, x_q)?, self.heads)?; // [..., h, L, d]
        let k = split_heads(&linear(&self.k, x_k)?, self.heads)?; // [..., h, S, d]
        let v = split_heads(&linear(&self.v, x_v)?, self.heads)?; // [..., h, S, d]
        let o = merge_heads(&attend(&q, &k, &v, key_mask, bias)?)?; // [..., L, h * d]
        linear(&self.out, &o) // [..., L, dim]
    }

    /// Attention of one query token over `S` tokens ([`attend_one`]).
    ///
    /// # Shapes
    /// - `x_q`: `[..., dim]`; `x_k`, `x_v`: `[..., S, dim]`
    /// - `key_mask`: bool broadcastable to `[..., S]`
    /// - returns `[..., dim]`
    pub fn forward_one(
        &self,
        x_q: &Tensor,
        x_k: &Tensor,
        x_v: &Tensor,
        key_mask: Option<&Tensor>,
    ) -> Result<Tensor, ModelError> {
        let q = linear(&self.q, x_q)?;
        let k = linear(&self.k, x_k)?;
        let v = linear(&self.v, x_v)?;
        linear(&self.out, &attend_one(&q, &k, &v, self.heads, key_mask)?)
    }

    /// Self-attention over the tokens of `x`.
    ///
    /// # Shapes
    /// `x`: `[..., L, dim]`, `key_mask` broadcastable to `[..., heads, L, L]`; returns
    /// `[..., L, dim]`.
    pub fn forward_self(
        &self,
        x: &Tensor,
        key_mask: Option<&Tensor>,
    ) -> Result<Tensor, ModelError> {
        self.forward_qkv(x, x, x, key_mask, None)
    }
}

/// The transformer feed-forward layer: `Linear(dim, hidden)`, GELU, `Linear(hidden,
/// dim)`. Weight keys `fc1`, `fc2`.
#[derive(Debug)]
pub struct FeedForward {
    fc1: nn::Linear,
    fc2: nn::Linear,
}

impl FeedForward {
    /// A feed-forward layer `dim -> hidden -> dim`.
    pub fn new(p: nn::Path, dim: i64, hidden: i64) -> Self {
        let c = Default::default();
        Self {
            fc1: nn::linear(&p / "fc1", dim, hidden, c),
            fc2: nn::linear(&p / "fc2", hidden, dim, c),
        }
    }

    /// # Shapes
    /// `[..., dim]` -> `[..., dim]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor, ModelError> {
        let h = linear(&self.fc1, x)?.f_gelu("none")?; // [..., hidden]
        linear(&self.fc2, &h)
    }
}

/// A pre-norm transformer layer over tokens:
/// `x + MHSA(LN(x))`, then `x + FFN(LN(x))`. Weight keys `norm1`, `attn`, `norm2`,
/// `ffn`.
#[derive(Debug)]
pub struct TransformerLayer {
    norm1: nn::LayerNorm,
    attn: MultiHeadAttention,
    norm2: nn::LayerNorm,
    ffn: FeedForward,
}

impl TransformerLayer {
    /// A layer of `dim` channels, `heads` heads of `dim / heads` channels and a
    /// feed-forward layer of `ffn_ratio * dim` hidden channels.
    pub fn new(p: nn::Path, dim: i64, heads: i64, ffn_ratio: i64) -> Result<Self, ModelError> {
        if heads <= 0 || dim % heads != 0 {
            return Err(invalid(
                path_name(&p),
                format!("channels {dim} must divide by heads {heads}"),
            ));
        }
        Ok(Self {
            norm1: layer_norm(&p / "norm1", dim),
            attn: MultiHeadAttention::new(&p / "attn", dim, heads, dim / heads)?,
            norm2: layer_norm(&p / "norm2", dim),
            ffn: FeedForward::new(&p / "ffn", dim, ffn_ratio.max(1) * dim),
        })
    }

    /// # Shapes
    /// `x`: `[..., L, dim]`, `key_mask`: bool broadcastable to `[..., heads, L, L]`
    /// (e.g. `[..., 1, 1, L]`); returns `[..., L, dim]`.
    pub fn forward(&self, x: &Tensor, key_mask: Option<&Tensor>) -> Result<Tensor, ModelError> {
        let x = x.f_add(&self.attn.forward_self(&self.norm1.forward(x), key_mask)?)?;
        Ok(x.f_add(&self.ffn.forward(&self.norm2.forward(&x))?)?)
    }

    /// The layer's output for one token `index` of the `L` tokens only (the others are
    /// keys and values): the same as `forward(x, ..).select(-2, index)`, at the cost of
    /// one query instead of `L`.
    ///
    /// # Shapes
    /// `x`: `[..., L, dim]`, `key_mask`: bool broadcastable to `[..., L]`; returns
    /// `[..., dim]`.
    pub fn forward_one(
        &self,
        x: &Tensor,
        index: i64,
        key_mask: Option<&Tensor>,
    ) -> Result<Tensor, ModelError> {
        let xn = self.norm1.forward(x);
        let x_q = x.f_select(-2, index)?;
        let a = self
            .attn
            .forward_one(&xn.f_select(-2, index)?, &xn, &xn, key_mask)?;
        let y = x_q.f_add(&a)?;
        Ok(y.f_add(&self.ffn.forward(&self.norm2.forward(&y))?)?)
    }
}

/// Sinusoidal encoding of scalars with geometrically spaced periods.
///
/// For `n = dim / 2` frequencies with periods `T_i = min_period * (max_period /
/// min_period)^(i / (n - 1))`, the encoding of `v` is `[sin(2 pi v / T_0), ...,
/// sin(2 pi v / T_{n-1}), cos(2 pi v / T_0), ..., cos(2 pi v / T_{n-1})]` (sines first,
/// then cosines). `v`, `min_period` and `max_period` share one unit (seconds, metres).
///
/// # Shapes
/// `values`: `[...]` float -> `[..., dim]`. `dim` must be even and positive.
pub fn sinusoidal(
    values: &Tensor,
    dim: i64,
    min_period: f64,
    max_period: f64,
) -> Result<Tensor, ModelError> {
    if dim <= 0 || dim % 2 != 0 {
        return Err(invalid(
            "sinusoidal dim",
            format!("must be even and positive, found {dim}"),
        ));
    }
    if !(min_period > 0.0 && max_period >= min_period) {
        return Err(invalid(
            "sinusoidal periods",
            format!("need 0 < min <= max, found {min_period}, {max_period}"),
        ));
    }
    let n = dim / 2;
    let ratio = max_period / min_period;
    let freqs: Vec<f32> = (0..n)
        .map(|i| {
            let t = if n > 1 {
                i as f64 / (n - 1) as f64
            } else {
                0.0
            };
            (std::f64::consts::TAU / (min_period * ratio.powf(t))) as f32
        })
        .collect();
    let freqs = Tensor::f_from_slice(&freqs)?.f_to_device(values.device())?; // [n]
    let angles = values
        .f_to_kind(Kind::Float)?
        .f_unsqueeze(-1)?
        .f_mul(&freqs)?; // [..., n]
    Ok(Tensor::f_cat(&[angles.f_sin()?, angles.f_cos()?], -1)?) // [..., dim]
}

/// Sinusoidal encoding of 2D positions: the first `dim / 2` channels encode `x`, the
/// others `y`, each with [`sinusoidal`].
///
/// # Shapes
/// `xy`: `[..., 2]` float -> `[..., dim]`. `dim` must be a positive multiple of 4.
pub fn sinusoidal_2d(
    xy: &Tensor,
    dim: i64,
    min_period: f64,
    max_period: f64,
) -> Result<Tensor, ModelError> {
    if dim <= 0 || dim % 4 != 0 {
        return Err(invalid(
            "sinusoidal_2d dim",
            format!("must be a positive multiple of 4, found {dim}"),
        ));
    }
    if xy.size().last() != Some(&2) {
        return Err(invalid(
            "sinusoidal_2d positions",
            format!("expected [..., 2], found {:?}", xy.size()),
        ));
    }
    let x = sinusoidal(&xy.f_select(-1, 0)?, dim / 2, min_period, max_period)?;
    let y = sinusoidal(&xy.f_select(-1, 1)?, dim / 2, min_period, max_period)?;
    Ok(Tensor::f_cat(&[x, y], -1)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn max_abs(t: &Tensor) -> f64 {
        t.abs().max().double_value(&[])
    }

    #[test]
    fn attend_matches_the_definition_without_mask() {
        tch::manual_seed(0);
        let q = Tensor::randn([3, 2, 4, 8], (Kind::Float, Device::Cpu));
        let k = Tensor::randn([3, 2, 5, 8], (Kind::Float, Device::Cpu));
        let v = Tensor::randn([3, 2, 5, 6], (Kind::Float, Device::Cpu));
        let out = attend(&q, &k, &v, None, None).unwrap();
        let want = (q.matmul(&k.transpose(-2, -1)) / 8f64.sqrt())
            .softmax(-1, Kind::Float)
            .matmul(&v);
        assert_eq!(out.size(), vec![3, 2, 4, 6]);
        assert!(max_abs(&(out - want)) < 1e-6);
    }

    #[test]
    fn masked_keys_are_ignored_exactly() {
        tch::manual_seed(1);
        let q = Tensor::randn([2, 3, 8], (Kind::Float, Device::Cpu));
        let k = Tensor::randn([2, 5, 8], (Kind::Float, Device::Cpu));
        let v = Tensor::randn([2, 5, 4], (Kind::Float, Device::Cpu));
        let mask = Tensor::from_slice(&[
            true, true, false, true, false, true, false, true, true, false,
        ])
        .view([2, 1, 5]);
        let out = attend(&q, &k, &v, Some(&mask), None).unwrap();
        // Garbage in the masked keys and values changes nothing.
        let noise = Tensor::randn([2, 5, 8], (Kind::Float, Device::Cpu)) * 1e3;
        let keep = mask.view([2, 5, 1]);
        let k2 = k.where_self(&keep, &noise);
        let v2 = v.where_self(&keep, &noise.narrow(2, 0, 4));
        let out2 = attend(&q, &k2, &v2, Some(&mask), None).unwrap();
        assert!(max_abs(&(&out - &out2)) == 0.0);
        // Same as attending to the valid keys only (sample 0: keys 0, 1, 3).
        let idx = Tensor::from_slice(&[0i64, 1, 3]);
        let sub = attend(
            &q.get(0),
            &k.get(0).index_select(0, &idx),
            &v.get(0).index_select(0, &idx),
            None,
            None,
        )
        .unwrap();
        assert!(max_abs(&(out.get(0) - sub)) < 1e-6);
    }

    #[test]
    fn a_query_without_valid_keys_outputs_zeros_and_finite_gradients() {
        let q = Tensor::randn([2, 3, 8], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let k = Tensor::randn([2, 4, 8], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let v = Tensor::randn([2, 4, 8], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        let mask = Tensor::from_slice(&[false, false, false, false, true, false, true, false])
            .view([2, 1, 4]);
        let out = attend(&q, &k, &v, Some(&mask), None).unwrap();
        assert_eq!(out.isnan().sum(Kind::Int64).int64_value(&[]), 0);
        assert_eq!(max_abs(&out.get(0)), 0.0);
        assert!(max_abs(&out.get(1)) > 0.0);
        out.sum(Kind::Float).backward();
        for t in [&q, &k, &v] {
            assert_eq!(t.grad().isnan().sum(Kind::Int64).int64_value(&[]), 0);
        }
        assert_eq!(max_abs(&q.grad().get(0)), 0.0);
    }

    #[test]
    fn multi_head_attention_and_transformer_layer_keep_shapes() {
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = TransformerLayer::new(vs.root() / "layer", 16, 4, 2).unwrap();
        let x = Tensor::randn([2, 3, 7, 16], (Kind::Float, Device::Cpu));
        let mask = Tensor::ones([2, 3, 1, 1, 7], (Kind::Bool, Device::Cpu));
        let y = layer.forward(&x, Some(&mask)).unwrap();
        assert_eq!(y.size(), vec![2, 3, 7, 16]);
        let names: Vec<String> = vs.variables().into_keys().collect();
        for key in [
            "layer.attn.q.weight",
            "layer.attn.out.bias",
            "layer.ffn.fc1.weight",
            "layer.norm2.weight",
        ] {
            assert!(names.iter().any(|n| n == key), "{key} not in {names:?}");
        }
        assert!(TransformerLayer::new(vs.root() / "bad", 10, 4, 2).is_err());
    }

    #[test]
    fn one_query_attention_matches_the_general_one() {
        tch::manual_seed(2);
        let (n, s, h, d) = (6, 5, 4, 8);
        let q = Tensor::randn([n, h * d], (Kind::Float, Device::Cpu));
        let k = Tensor::randn([n, s, h * d], (Kind::Float, Device::Cpu));
        let v = Tensor::randn([n, s, h * d], (Kind::Float, Device::Cpu));
        let mask = Tensor::rand([n, s], (Kind::Float, Device::Cpu)).gt(0.4);
        let _ = mask.get(0).fill_(0); // a row without keys
        let got = attend_one(&q, &k, &v, h, Some(&mask)).unwrap();
        let want = merge_heads(
            &attend(
                &split_heads(&q.unsqueeze(1), h).unwrap(),
                &split_heads(&k, h).unwrap(),
                &split_heads(&v, h).unwrap(),
                Some(&mask.view([n, 1, 1, s])),
                None,
            )
            .unwrap(),
        )
        .unwrap()
        .squeeze_dim(1);
        assert!((&got - want).abs().max().double_value(&[]) < 1e-5);
        assert_eq!(got.get(0).abs().max().double_value(&[]), 0.0);
        // A transformer layer's output for one token equals the full layer's.
        let vs = nn::VarStore::new(Device::Cpu);
        let layer = TransformerLayer::new(vs.root() / "l", h * d, h, 2).unwrap();
        let x = Tensor::randn([2, 3, s, h * d], (Kind::Float, Device::Cpu));
        let m = Tensor::from_slice(&[true, false, true, true, false]);
        let full = layer.forward(&x, Some(&m.view([1, 1, 1, 1, s]))).unwrap();
        let one = layer.forward_one(&x, 2, Some(&m)).unwrap();
        assert!((full.select(2, 2) - one).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn sinusoidal_encodings_have_the_documented_layout() {
        let v = Tensor::from_slice(&[0.0f32, 0.5, 1.0]);
        let e = sinusoidal(&v, 8, 2.0, 200.0).unwrap();
        assert_eq!(e.size(), vec![3, 8]);
        // Zero encodes as sin 0 = 0, cos 0 = 1.
        assert!(max_abs(&e.get(0).narrow(0, 0, 4)) < 1e-7);
        assert!(max_abs(&(e.get(0).narrow(0, 4, 4) - 1.0)) < 1e-7);
        // Fastest period is 2: v = 0.5 is a quarter turn.
        assert!((e.double_value(&[1, 0]) - 1.0).abs() < 1e-6);
        assert!(e.double_value(&[1, 4]).abs() < 1e-6);
        let xy = Tensor::from_slice(&[1.0f32, -3.0]).view([1, 2]);
        let p = sinusoidal_2d(&xy, 16, 1.0, 100.0).unwrap();
        let px = sinusoidal(&Tensor::from_slice(&[1.0f32]), 8, 1.0, 100.0).unwrap();
        let py = sinusoidal(&Tensor::from_slice(&[-3.0f32]), 8, 1.0, 100.0).unwrap();
        assert!(max_abs(&(p - Tensor::cat(&[px, py], -1))) < 1e-7);
        assert!(sinusoidal(&v, 7, 1.0, 2.0).is_err());
        assert!(sinusoidal_2d(&xy, 6, 1.0, 2.0).is_err());
    }
}
