//! Multi-agent spatial attention (paper section 3.3, equation 3): heterogeneous
//! attention across the agents at each BEV cell of the ego's grid, and F-Cooper's max
//! fusion for the baseline.
//!
//! Every agent `i` of type `m` (0 CAV, 1 RSU) gets its own query, key and value
//! projections `Q_i = W_Q^m x_i`, `K_j = W_K^n x_j`, `V_j = W_V^n x_j`; the score of
//! `i` attending to `j` in head `h` is `Q_i^h W_att^(e, h) K_j^h / sqrt(d)` with one
//! learnable `d x d` relation matrix per edge type `e = e(i <- j) = 2 m + n` (V-V 0,
//! V-I 1, I-V 2, I-I 3) and head (initialised to the identity); the output projection,
//! the layer norms and the feed-forward layer are per type too. The block is pre-norm:
//! `x + Out^m(Attn(LN^m(x)))`, then `x + FFN^m(LN^m(x))`.
//!
//! Per-type weights are stacked (`[types, out, in]`) and gathered per agent, so every
//! projection is one batched matmul over the agents (the typed layer norms' affines are
//! folded into the projections that follow them). The attention over the `N` agents of
//! a cell is a broadcast product over all cells at once (`N` is a handful, far too small
//! for matmuls), one pass per query agent: no loop over cells, windows or types. The
//! last block only needs the ego's output: [`MultiAgentAttention::forward_ego_t`]
//! computes only that query.
//!
//! `train` is accepted for uniformity; the block has no dropout or batch norm.
//!
//! Masks: an absent agent (`agent_mask` false) and the cells outside an agent's warped
//! grid (`cell_mask` false) are zeroed, masked out as keys, and output zero. Agent
//! types of absent agents are ignored.

use tch::nn;
use tch::{Kind, Tensor};

use crate::attention::{check_kind, check_shape, invalid, masked_softmax_dim, path_name};
use crate::config::FusionConfig;
use crate::error::ModelError;

/// Agent types: 0 CAV, 1 RSU.
pub const AGENT_TYPES: i64 = 2;
/// Edge types `2 * type_i + type_j`: V-V, V-I, I-V, I-I.
pub const EDGE_TYPES: i64 = AGENT_TYPES * AGENT_TYPES;

/// A linear layer with one weight per agent type. Weight keys `weight` (`[types, out,
/// in]`) and `bias` (`[types, out]`); initialised like `nn::Linear` per type.
#[derive(Debug)]
pub struct TypedLinear {
    weight: Tensor,
    bias: Tensor,
}

impl TypedLinear {
    /// `types` linear layers `dim_in -> dim_out`.
    pub fn new(p: nn::Path, types: i64, dim_in: i64, dim_out: i64) -> Self {
        let bound = 1.0 / (dim_in.max(1) as f64).sqrt();
        let init = nn::Init::Uniform {
            lo: -bound,
            up: bound,
        };
        Self {
            weight: p.var("weight", &[types, dim_out, dim_in], init),
            bias: p.var("bias", &[types, dim_out], init),
        }
    }

    /// # Shapes
    /// - `x`: `[B, N, L, in]` (`N` agents, `L` tokens each)
    /// - `types`: `[B * N]` i64, valid type indices
    /// - returns `[B, N, L, out]`
    pub fn forward(&self, x: &Tensor, types: &Tensor) -> Result<Tensor, ModelError> {
        let w = self.weight.f_index_select(0, types)?; // [BN, out, in]
        let bias = self.bias.f_index_select(0, types)?; // [BN, out]
        apply(x, &w, &bias)
    }

    /// `self(norm(x))` for a typed layer norm, given `x_hat`, the normalised `x` without
    /// the norm's affine: the affine is folded into this layer's weights (`W diag(g)`,
    /// `b + W beta`), which saves two passes over the tokens.
    ///
    /// # Shapes
    /// as [`Self::forward`], `norm` over `in` channels.
    pub fn forward_normed(
        &self,
        x_hat: &Tensor,
        types: &Tensor,
        norm: &TypedLayerNorm,
    ) -> Result<Tensor, ModelError> {
        let w = self.weight.f_index_select(0, types)?; // [BN, out, in]
        let gamma = norm.weight.f_index_select(0, types)?; // [BN, in]
        let beta = norm.bias.f_index_select(0, types)?;
        let bias = self
            .bias
            .f_index_select(0, types)?
            .f_add(&w.f_matmul(&beta.f_unsqueeze(-1)?)?.f_squeeze_dim(-1)?)?; // [BN, out]
        apply(x_hat, &w.f_mul(&gamma.f_unsqueeze(1)?)?, &bias)
    }
}

/// Per-agent `x W^T + b`.
///
/// # Shapes
/// `x`: `[B, N, L, in]`, `w`: `[B * N, out, in]`, `bias`: `[B * N, out]` ->
/// `[B, N, L, out]`.
fn apply(x: &Tensor, w: &Tensor, bias: &Tensor) -> Result<Tensor, ModelError> {
    let s = x.size();
    let (b, n, l) = (s[0], s[1], s[2]);
    let y = bias.f_unsqueeze(1)?.f_baddbmm(
        &x.f_reshape([b * n, l, s[3]])?,
        &w.f_transpose(1, 2)?,
        1.0,
        1.0,
    )?; // [BN, L, out]
    let out = y.size()[2];
    Ok(y.f_view([b, n, l, out])?)
}

/// A layer norm over channels with one affine per agent type. Weight keys `weight`
/// and `bias` (`[types, C]`).
#[derive(Debug)]
pub struct TypedLayerNorm {
    weight: Tensor,
    bias: Tensor,
    channels: i64,
}

impl TypedLayerNorm {
    /// `types` affine layer norms over `channels`.
    pub fn new(p: nn::Path, types: i64, channels: i64) -> Self {
        Self {
            weight: p.var("weight", &[types, channels], nn::Init::Const(1.0)),
            bias: p.var("bias", &[types, channels], nn::Init::Const(0.0)),
            channels,
        }
    }

    /// # Shapes
    /// `x`: `[B, N, L, C]`, `types`: `[B * N]` -> `[B, N, L, C]`.
    pub fn forward(&self, x: &Tensor, types: &Tensor) -> Result<Tensor, ModelError> {
        let s = x.size();
        let shape = [s[0], s[1], 1, self.channels];
        let w = self.weight.f_index_select(0, types)?.f_view(shape)?;
        let b = self.bias.f_index_select(0, types)?.f_view(shape)?;
        Ok(self.normalize(x)?.f_mul(&w)?.f_add(&b)?)
    }

    /// The normalisation without the affine (see [`TypedLinear::forward_normed`]).
    ///
    /// # Shapes
    /// `[..., C]` -> `[..., C]`.
    pub fn normalize(&self, x: &Tensor) -> Result<Tensor, ModelError> {
        Ok(x.f_layer_norm(
            [self.channels].as_slice(),
            None::<Tensor>,
            None::<Tensor>,
            1e-5,
            true,
        )?)
    }
}

/// One heterogeneous multi-agent attention block. Weight keys: `norm1`, `q`, `k`, `v`
/// (typed `C -> heads * dim_head`), `relation_att` (`[4 edges, heads, dim_head,
/// dim_head]`), `out` (typed `heads * dim_head -> C`), `norm2`, `ffn.fc1`, `ffn.fc2`
/// (typed, GELU between).
#[derive(Debug)]
pub struct MultiAgentAttention {
    norm1: TypedLayerNorm,
    q: TypedLinear,
    k: TypedLinear,
    v: TypedLinear,
    relation_att: Tensor,
    out: TypedLinear,
    norm2: TypedLayerNorm,
    fc1: TypedLinear,
    fc2: TypedLinear,
    channels: i64,
    heads: i64,
    dim_head: i64,
}

impl MultiAgentAttention {
    /// A block over `channels` (`C`) channels.
    pub fn new(p: nn::Path, cfg: &FusionConfig, channels: i64) -> Result<Self, ModelError> {
        if cfg.heads <= 0 || cfg.dim_head <= 0 || channels <= 0 {
            return Err(invalid(
                format!("{}: fusion", path_name(&p)),
                format!(
                    "heads {} and dim_head {} must be positive",
                    cfg.heads, cfg.dim_head
                ),
            ));
        }
        let (m, d) = (cfg.heads, cfg.dim_head);
        let inner = m * d;
        let hidden = cfg.ffn_ratio.max(1) * channels;
        let eye = Tensor::f_eye(d, (Kind::Float, p.device()))?
            .f_expand([EDGE_TYPES, m, d, d], false)?
            .f_contiguous()?;
        let ffn = &p / "ffn";
        Ok(Self {
            norm1: TypedLayerNorm::new(&p / "norm1", AGENT_TYPES, channels),
            q: TypedLinear::new(&p / "q", AGENT_TYPES, channels, inner),
            k: TypedLinear::new(&p / "k", AGENT_TYPES, channels, inner),
            v: TypedLinear::new(&p / "v", AGENT_TYPES, channels, inner),
            relation_att: p.f_var_copy("relation_att", &eye)?,
            out: TypedLinear::new(&p / "out", AGENT_TYPES, inner, channels),
            norm2: TypedLayerNorm::new(&p / "norm2", AGENT_TYPES, channels),
            fc1: TypedLinear::new(&ffn / "fc1", AGENT_TYPES, channels, hidden),
            fc2: TypedLinear::new(&ffn / "fc2", AGENT_TYPES, hidden, channels),
            channels,
            heads: m,
            dim_head: d,
        })
    }

    /// Fuses the agents' maps, all on the ego's grid (agent 0 is the ego by convention,
    /// but the block treats every agent alike).
    ///
    /// # Shapes
    /// - `x`: `[B, N, C, H, W]` float (warped to the ego's grid)
    /// - `agent_types`: `[B, N]` i64, 0 CAV or 1 RSU (ignored where `agent_mask` is false)
    /// - `agent_mask`: `[B, N]` bool
    /// - `cell_mask`: `[B, N, 1, H, W]` bool, cells inside the agent's warped grid
    /// - returns `[B, N, C, H, W]`, zero for absent agents and outside `cell_mask`
    pub fn forward_t(
        &self,
        x: &Tensor,
        agent_types: &Tensor,
        agent_mask: &Tensor,
        cell_mask: &Tensor,
        _train: bool,
    ) -> Result<Tensor, ModelError> {
        let n = x.size().get(1).copied().unwrap_or(0);
        self.forward_queries(x, agent_types, agent_mask, cell_mask, n)
    }

    /// The output of agent 0 (the ego) only, typically after the last block: the same
    /// as `forward_t(..).select(1, 0)`, with the other agents as keys and values only.
    ///
    /// # Shapes
    /// as [`Self::forward_t`], but returns `[B, C, H, W]`.
    pub fn forward_ego_t(
        &self,
        x: &Tensor,
        agent_types: &Tensor,
        agent_mask: &Tensor,
        cell_mask: &Tensor,
        _train: bool,
    ) -> Result<Tensor, ModelError> {
        Ok(self
            .forward_queries(x, agent_types, agent_mask, cell_mask, 1)?
            .f_squeeze_dim(1)?)
    }

    /// Attention with agents `0..nq` as queries and all agents as keys.
    ///
    /// # Shapes
    /// inputs as [`Self::forward_t`]; returns `[B, nq, C, H, W]`.
    fn forward_queries(
        &self,
        x: &Tensor,
        agent_types: &Tensor,
        agent_mask: &Tensor,
        cell_mask: &Tensor,
        nq: i64,
    ) -> Result<Tensor, ModelError> {
        let s = check_shape(
            x,
            "fusion x",
            &[None, None, Some(self.channels), None, None],
        )?;
        let (b, n, c, h, w) = (s[0], s[1], s[2], s[3], s[4]);
        let l = h * w;
        let (m, d) = (self.heads, self.dim_head);
        check_shape(agent_types, "fusion agent_types", &[Some(b), Some(n)])?;
        check_kind(agent_types, "fusion agent_types", Kind::Int64)?;
        check_shape(agent_mask, "fusion agent_mask", &[Some(b), Some(n)])?;
        check_kind(agent_mask, "fusion agent_mask", Kind::Bool)?;
        check_shape(
            cell_mask,
            "fusion cell_mask",
            &[Some(b), Some(n), Some(1), Some(h), Some(w)],
        )?;
        check_kind(cell_mask, "fusion cell_mask", Kind::Bool)?;
        if n == 0 || !(1..=n).contains(&nq) {
            return Err(invalid(
                "fusion x",
                format!("need at least one agent, found {n}"),
            ));
        }

        let types = agent_types.f_masked_fill(&agent_mask.f_logical_not()?, 0)?; // [B, N]
        let (lo, hi) = (
            types.f_min()?.int64_value(&[]),
            types.f_max()?.int64_value(&[]),
        );
        if lo < 0 || hi >= AGENT_TYPES {
            return Err(invalid(
                "fusion agent_types",
                format!("present agents must be 0 (CAV) or 1 (RSU), found values in [{lo}, {hi}]"),
            ));
        }
        let flat_types = types.f_reshape([b * n])?;
        let q_types = types.f_narrow(1, 0, nq)?.f_reshape([b * nq])?;
        // Valid (agent, cell) pairs.
        let valid = cell_mask
            .f_view([b, n, l])?
            .f_logical_and(&agent_mask.f_view([b, n, 1])?)?; // [B, N, L]
        let invalid_tokens = valid.f_logical_not()?.f_unsqueeze(-1)?; // [B, N, L, 1]

        let all_valid = bool::try_from(valid.f_all()?)?;
        let xl = x.f_view([b, n, c, l])?.f_transpose(2, 3)?.f_contiguous()?; // [B, N, L, C]
        let xl = if all_valid {
            xl
        } else {
            xl.f_masked_fill(&invalid_tokens, 0.0)?
        };

        // Keys and values of every agent, queries of agents 0..nq.
        let xh = self.norm1.normalize(&xl)?; // norm1's affine is folded into q, k, v
        let k = self
            .k
            .forward_normed(&xh, &flat_types, &self.norm1)?
            .f_view([b, n, l, m, d].as_slice())?;
        let v = self
            .v
            .forward_normed(&xh, &flat_types, &self.norm1)?
            .f_view([b, n, l, m, d].as_slice())?;
        let xq = xh.f_narrow(1, 0, nq)?;
        let q = self
            .q
            .forward_normed(&xq, &q_types, &self.norm1)?
            .f_view([b, nq, l, m, d].as_slice())?;
        // q_t[b, i, t] = q[b, i] W_att[2 * type_i + t] per head, for key types t = 0, 1.
        let edge = q_types
            .f_mul_scalar(AGENT_TYPES)?
            .f_unsqueeze(1)?
            .f_add(&Tensor::f_arange(AGENT_TYPES, (Kind::Int64, x.device()))?.f_unsqueeze(0)?)?
            .f_reshape([b * nq * AGENT_TYPES])?;
        let w_att = self
            .relation_att
            .f_index_select(0, &edge)?
            .f_view([b, nq, AGENT_TYPES, m, d, d].as_slice())?;
        let q_rel = Tensor::f_einsum("bilmd,bitmde->bitlme", &[&q, &w_att], None::<&[i64]>)?; // [B, nq, 2, L, m, d]
        let key_type = types
            .f_view([b, n, 1, 1, 1])?
            .f_expand([b, n, l, m, d].as_slice(), false)?;
        let key_mask = valid.f_unsqueeze(-1)?; // [B, N, L, 1] over [B, N, L, m]
        let scale = 1.0 / (d as f64).sqrt();
        let mut outs = Vec::with_capacity(nq as usize);
        for i in 0..nq {
            // The query as seen by each key j: q_t with t = type_j (one type: broadcast).
            let q_i = q_rel.f_select(1, i)?; // [B, 2, L, m, d]
            let q_sel = if lo == hi {
                q_i.f_narrow(1, lo, 1)? // [B, 1, L, m, d]
            } else {
                q_i.f_gather(1, &key_type, false)? // [B, N, L, m, d]
            };
            let scores = q_sel
                .f_mul(&k)?
                .f_sum_dim_intlist([-1].as_slice(), false, Kind::Float)?
                .f_mul_scalar(scale)?; // [B, N, L, m]
            let attn = masked_softmax_dim(&scores, Some(&key_mask), 1)?; // over the agents
            outs.push(
                attn.f_unsqueeze(-1)?
                    .f_mul(&v)?
                    .f_sum_dim_intlist([1].as_slice(), false, Kind::Float)? // [B, L, m, d]
                    .f_reshape([b, l, m * d])?,
            );
        }
        let o = Tensor::f_stack(&outs, 1)?; // [B, nq, L, m * d]
        let x_q = xl.f_narrow(1, 0, nq)?;
        let y = x_q.f_add(&self.out.forward(&o, &q_types)?)?; // [B, nq, L, C]

        // Feed-forward.
        let f = self
            .fc1
            .forward_normed(&self.norm2.normalize(&y)?, &q_types, &self.norm2)?
            .f_gelu("none")?;
        let y = y.f_add(&self.fc2.forward(&f, &q_types)?)?;
        let y = if all_valid {
            y
        } else {
            y.f_masked_fill(&invalid_tokens.f_narrow(1, 0, nq)?, 0.0)? // [B, nq, L, C]
        };
        Ok(y.f_transpose(2, 3)?
            .f_contiguous()?
            .f_view([b, nq, c, h, w])?)
    }
}

/// F-Cooper's max fusion: the channel-wise maximum over the agents valid at each cell;
/// zero where no agent is valid.
///
/// `cell_mask` must already be false for absent agents (AND it with the agent mask).
///
/// # Shapes
/// `x`: `[B, N, C, H, W]`, `cell_mask`: `[B, N, 1, H, W]` bool -> `[B, C, H, W]`.
pub fn max_fusion(x: &Tensor, cell_mask: &Tensor) -> Result<Tensor, ModelError> {
    let s = check_shape(x, "max_fusion x", &[None, None, None, None, None])?;
    check_shape(
        cell_mask,
        "max_fusion cell_mask",
        &[Some(s[0]), Some(s[1]), Some(1), Some(s[3]), Some(s[4])],
    )?;
    check_kind(cell_mask, "max_fusion cell_mask", Kind::Bool)?;
    let (max, _) = x
        .f_masked_fill(&cell_mask.f_logical_not()?, f64::NEG_INFINITY)?
        .f_max_dim(1, false)?; // [B, C, H, W]
    let any = cell_mask.f_any_dim(1, false)?; // [B, 1, H, W]
    Ok(max.f_masked_fill(&any.f_logical_not()?, 0.0)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;
    use tch::Device;

    const CPU: (Kind, Device) = (Kind::Float, Device::Cpu);

    fn block(c: i64) -> (nn::VarStore, MultiAgentAttention) {
        tch::manual_seed(7);
        let vs = nn::VarStore::new(Device::Cpu);
        let mut cfg = ModelConfig::lite().fusion;
        cfg.heads = 2;
        cfg.dim_head = 4;
        let m = MultiAgentAttention::new(vs.root() / "fusion", &cfg, c).unwrap();
        // Random relation matrices, so that edges differ.
        tch::no_grad(|| {
            m.relation_att
                .shallow_clone()
                .copy_(&Tensor::randn([4, 2, 4, 4], CPU));
        });
        (vs, m)
    }

    fn inputs(b: i64, n: i64, c: i64) -> (Tensor, Tensor, Tensor, Tensor) {
        let x = Tensor::randn([b, n, c, 3, 4], CPU);
        let types =
            Tensor::from_slice(&[0i64, 1, 0, 1, 1, 0, 0, 1][..(b * n) as usize]).view([b, n]);
        let agents = Tensor::ones([b, n], (Kind::Bool, Device::Cpu));
        let cells = Tensor::ones([b, n, 1, 3, 4], (Kind::Bool, Device::Cpu));
        (x, types, agents, cells)
    }

    #[test]
    fn output_shapes_for_both_configs() {
        for cfg in [ModelConfig::lite(), ModelConfig::paper()] {
            let vs = nn::VarStore::new(Device::Cpu);
            let m = MultiAgentAttention::new(vs.root() / "f", &cfg.fusion, 16).unwrap();
            let (x, t, a, c) = inputs(2, 4, 16);
            let y = m.forward_t(&x, &t, &a, &c, false).unwrap();
            assert_eq!(y.size(), vec![2, 4, 16, 3, 4]);
            assert_eq!(y.isnan().sum(Kind::Int64).int64_value(&[]), 0);
            let vars = vs.variables();
            assert_eq!(
                vars["f.relation_att"].size(),
                vec![
                    4,
                    cfg.fusion.heads,
                    cfg.fusion.dim_head,
                    cfg.fusion.dim_head
                ]
            );
            assert_eq!(
                vars["f.q.weight"].size(),
                vec![2, cfg.fusion.heads * cfg.fusion.dim_head, 16]
            );
            assert!(vars.contains_key("f.ffn.fc2.bias"));
        }
    }

    #[test]
    fn an_absent_agent_changes_nothing() {
        let (_vs, m) = block(8);
        let (x, t, a, c) = inputs(1, 4, 8);
        let _ = a.get(0).get(2).fill_(0);
        let y = m.forward_t(&x, &t, &a, &c, false).unwrap();
        let x2 = x.copy();
        x2.get(0)
            .get(2)
            .copy_(&(Tensor::randn([8, 3, 4], CPU) * 1e4));
        let _ = x2.get(0).get(2).get(1).fill_(f64::NAN);
        let t2 = t.copy();
        let _ = t2.get(0).get(2).fill_(-5); // type of an absent agent is ignored
        let y2 = m.forward_t(&x2, &t2, &a, &c, false).unwrap();
        assert_eq!((&y - &y2).abs().max().double_value(&[]), 0.0);
        assert_eq!(y.get(0).get(2).abs().max().double_value(&[]), 0.0);
        // Same as without that agent at all.
        let keep = Tensor::from_slice(&[0i64, 1, 3]);
        let y3 = m
            .forward_t(
                &x.index_select(1, &keep),
                &t.index_select(1, &keep),
                &a.index_select(1, &keep),
                &c.index_select(1, &keep),
                false,
            )
            .unwrap();
        assert!(
            (y.index_select(1, &keep) - y3)
                .abs()
                .max()
                .double_value(&[])
                < 1e-5
        );
    }

    #[test]
    fn cells_outside_an_agents_grid_are_ignored() {
        let (_vs, m) = block(8);
        let (x, t, a, c) = inputs(1, 3, 8);
        let _ = c.get(0).get(1).narrow(1, 0, 2).fill_(0); // agent 1 lacks rows 0-1
        let y = m.forward_t(&x, &t, &a, &c, false).unwrap();
        let x2 = x.copy();
        let _ = x2.get(0).get(1).narrow(1, 0, 2).fill_(1e3);
        let y2 = m.forward_t(&x2, &t, &a, &c, false).unwrap();
        assert_eq!((&y - &y2).abs().max().double_value(&[]), 0.0);
        assert_eq!(
            y.get(0)
                .get(1)
                .narrow(1, 0, 2)
                .abs()
                .max()
                .double_value(&[]),
            0.0
        );
        // Row 2 of agent 1 is seen.
        let _ = x2.get(0).get(1).narrow(1, 2, 1).fill_(1e3);
        let y3 = m.forward_t(&x2, &t, &a, &c, false).unwrap();
        assert!(
            (y.get(0).get(0) - y3.get(0).get(0))
                .abs()
                .max()
                .double_value(&[])
                > 1e-4
        );
    }

    #[test]
    fn permuting_the_other_agents_keeps_the_egos_output() {
        let (_vs, m) = block(8);
        let (x, t, a, c) = inputs(1, 4, 8);
        let y = m.forward_t(&x, &t, &a, &c, false).unwrap();
        let perm = Tensor::from_slice(&[0i64, 3, 1, 2]);
        let p = |v: &Tensor| v.index_select(1, &perm);
        let yp = m.forward_t(&p(&x), &p(&t), &p(&a), &p(&c), false).unwrap();
        assert!(
            (y.get(0).get(0) - yp.get(0).get(0))
                .abs()
                .max()
                .double_value(&[])
                < 1e-5
        );
        assert!((p(&y) - yp).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn the_egos_output_alone_equals_the_full_output() {
        let (_vs, m) = block(8);
        let (x, t, a, c) = inputs(2, 4, 8);
        let _ = a.get(1).get(2).fill_(0);
        let _ = c.get(0).get(1).narrow(1, 1, 1).fill_(0);
        let full = m.forward_t(&x, &t, &a, &c, false).unwrap();
        let ego = m.forward_ego_t(&x, &t, &a, &c, false).unwrap();
        assert_eq!(ego.size(), vec![2, 8, 3, 4]);
        assert!((full.select(1, 0) - ego).abs().max().double_value(&[]) < 1e-6);
    }

    #[test]
    fn agent_types_select_different_weights() {
        let (_vs, m) = block(8);
        let (x, t, a, c) = inputs(1, 3, 8);
        let y = m.forward_t(&x, &t, &a, &c, false).unwrap();
        // The type of agent 1 changes its own output and, through the edge types and its
        // key and value projections, the ego's.
        let t2 = t.copy();
        let _ = t2.get(0).get(1).fill_(0);
        let y2 = m.forward_t(&x, &t2, &a, &c, false).unwrap();
        assert!(
            (y.get(0).get(1) - y2.get(0).get(1))
                .abs()
                .max()
                .double_value(&[])
                > 1e-3
        );
        assert!(
            (y.get(0).get(0) - y2.get(0).get(0))
                .abs()
                .max()
                .double_value(&[])
                > 1e-4
        );
        // Only the relation matrix: make the projections equal across types, and still
        // V-V differs from V-I.
        tch::no_grad(|| {
            for tl in [&m.q, &m.k, &m.v, &m.out, &m.fc1, &m.fc2] {
                let w0 = tl.weight.get(0).copy();
                tl.weight.get(1).copy_(&w0);
                let b0 = tl.bias.get(0).copy();
                tl.bias.get(1).copy_(&b0);
            }
        });
        let y = m.forward_t(&x, &t, &a, &c, false).unwrap();
        let y2 = m.forward_t(&x, &t2, &a, &c, false).unwrap();
        assert!(
            (y.get(0).get(0) - y2.get(0).get(0))
                .abs()
                .max()
                .double_value(&[])
                > 1e-4
        );
        // Out-of-range types of present agents are errors.
        let _ = t2.get(0).get(1).fill_(2);
        assert!(m.forward_t(&x, &t2, &a, &c, false).is_err());
    }

    #[test]
    fn every_parameter_gets_a_finite_gradient() {
        let (vs, m) = block(8);
        let (x, t, a, c) = inputs(1, 3, 8);
        let _ = c.get(0).get(2).narrow(1, 0, 1).fill_(0);
        let y = m.forward_t(&x, &t, &a, &c, true).unwrap();
        (y.sum(Kind::Float)
            + m.forward_ego_t(&x, &t, &a, &c, true)
                .unwrap()
                .sum(Kind::Float))
        .backward();
        for (name, v) in vs.variables() {
            let g = v.grad();
            assert!(g.defined(), "{name} has no gradient");
            assert_eq!(g.isnan().sum(Kind::Int64).int64_value(&[]), 0, "{name}");
            assert!(g.abs().sum(Kind::Float).double_value(&[]) > 0.0, "{name}");
        }
    }

    #[test]
    fn folding_the_norm_into_a_typed_linear_is_exact() {
        tch::manual_seed(13);
        let vs = nn::VarStore::new(Device::Cpu);
        let norm = TypedLayerNorm::new(vs.root() / "n", 2, 8);
        let lin = TypedLinear::new(vs.root() / "l", 2, 8, 6);
        tch::no_grad(|| {
            norm.weight
                .shallow_clone()
                .copy_(&Tensor::randn([2, 8], CPU));
            norm.bias.shallow_clone().copy_(&Tensor::randn([2, 8], CPU));
        });
        let x = Tensor::randn([2, 3, 5, 8], CPU);
        let t = Tensor::from_slice(&[0i64, 1, 1, 0, 0, 1]);
        let want = lin.forward(&norm.forward(&x, &t).unwrap(), &t).unwrap();
        let got = lin
            .forward_normed(&norm.normalize(&x).unwrap(), &t, &norm)
            .unwrap();
        assert_eq!(got.size(), vec![2, 3, 5, 6]);
        assert!((got - want).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn max_fusion_takes_the_max_over_valid_agents() {
        // Two agents, three cells: both valid, only agent 0, none.
        let x = Tensor::from_slice(&[1.0f32, -2.0, 4.0, 3.0, 5.0, 6.0]).view([1, 2, 1, 1, 3]);
        let mask =
            Tensor::from_slice(&[true, true, false, true, false, false]).view([1, 2, 1, 1, 3]);
        let y = max_fusion(&x, &mask).unwrap();
        assert_eq!(y.size(), vec![1, 1, 1, 3]);
        let v: Vec<f32> = Vec::try_from(y.flatten(0, -1)).unwrap();
        assert_eq!(v, vec![3.0, -2.0, 0.0]);
    }
}
