//! Temporal U-Net ε_θ(g^n_{0:H−1}, n, Δ) (reference §2.6; decision-diffuser's TemporalUnet).
//!
//! - Input/output (B, H, C) with C = D, convolved channels-first over the horizon.
//! - Time embedding: sinusoidal(dim) of the raw step n → Linear dim→4dim → Mish → Linear 4dim→dim.
//! - Optional Δ embedding (`unet.delta_condition`): Δ/Δ_max → Linear 1→dim → Mish → dim→4dim → Mish
//!   → 4dim→dim, multiplied by a per-sample keep mask (0 = the unconditional ∅ of classifier-free
//!   guidance) and concatenated to the time embedding.
//! - Channels [C, dim·m_0, dim·m_1, …]; every down level has 2 residual blocks, pushes its skip,
//!   then downsamples (Conv1d k3 s2 p1) except the last; mid has 2 blocks; the up levels (one fewer)
//!   concat a popped skip, run 2 blocks, and all upsample (ConvTranspose1d k4 s2 p1). The first
//!   level's skip is pushed but never popped (the inherited Diffuser quirk, kept for parity).
//! - Final: Conv1dBlock(dim, dim) → Conv1d(dim, C, 1).

use crate::nn::config::UnetConfig;
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::prelude::*;

/// Mish(x) = x · tanh(softplus(x)), in 5 tensor ops (Burn's takes 9; the U-Net is op-overhead
/// bound at batch 1). softplus is evaluated on min(x, 20), where tanh has saturated to 1 in f32.
pub fn mish<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    x.clone() * x.clamp_max(20.0).exp().log1p().tanh()
}

/// Conv1d(k, same padding) → GroupNorm → Mish.
#[derive(Module, Debug)]
pub struct Conv1dBlock {
    conv: Conv1d,
    norm: GroupNorm,
}

impl Conv1dBlock {
    fn new(c_in: usize, c_out: usize, kernel: usize, groups: usize, device: &Device) -> Self {
        let pad = kernel / 2;
        Conv1dBlock {
            conv: Conv1dConfig::new(c_in, c_out, kernel).with_padding(PaddingConfig1d::Explicit(pad, pad)).init(device),
            norm: GroupNormConfig::new(groups, c_out).init(device),
        }
    }

    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        mish(self.norm.forward(self.conv.forward(x)))
    }
}

/// Conv1dBlock(i, o) + [Mish → Linear(embed → o)](t) broadcast over H → Conv1dBlock(o, o) + residual.
#[derive(Module, Debug)]
pub struct ResidualTemporalBlock {
    block1: Conv1dBlock,
    block2: Conv1dBlock,
    time: Linear,
    /// 1×1 conv when the channel count changes, else the identity.
    residual: Option<Conv1d>,
}

impl ResidualTemporalBlock {
    fn new(c_in: usize, c_out: usize, embed: usize, cfg: &UnetConfig, device: &Device) -> Self {
        ResidualTemporalBlock {
            block1: Conv1dBlock::new(c_in, c_out, cfg.kernel, cfg.groups, device),
            block2: Conv1dBlock::new(c_out, c_out, cfg.kernel, cfg.groups, device),
            time: LinearConfig::new(embed, c_out).init(device),
            residual: (c_in != c_out).then(|| Conv1dConfig::new(c_in, c_out, 1).init(device)),
        }
    }

    /// `mish_t` = Mish(t), computed once per U-Net pass (identical for every block).
    fn forward(&self, x: Tensor<3>, mish_t: Tensor<2>) -> Tensor<3> {
        let h = self.block1.forward(x.clone()) + self.time.forward(mish_t).unsqueeze_dim(2);
        let h = self.block2.forward(h);
        let r = match &self.residual {
            Some(conv) => conv.forward(x),
            None => x,
        };
        h + r
    }
}

/// Linear → Mish → Linear → … (the time and Δ embedding MLPs).
#[derive(Module, Debug)]
pub struct EmbedMlp {
    layers: Vec<Linear>,
}

impl EmbedMlp {
    fn new(widths: &[usize], device: &Device) -> Self {
        EmbedMlp { layers: widths.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect() }
    }

    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        self.layers.iter().enumerate().fold(x, |x, (i, l)| if i < last { mish(l.forward(x)) } else { l.forward(x) })
    }
}

#[derive(Module, Debug)]
pub struct DownLevel {
    res1: ResidualTemporalBlock,
    res2: ResidualTemporalBlock,
    down: Option<Conv1d>,
}

#[derive(Module, Debug)]
pub struct UpLevel {
    res1: ResidualTemporalBlock,
    res2: ResidualTemporalBlock,
    up: ConvTranspose1d,
}

/// The Δ condition of one batch: Δ/Δ_max (B, 1) and a keep mask (B, 1) of 0/1 (0 = ∅).
#[derive(Debug, Clone)]
pub struct DeltaCondition {
    pub value: Tensor<2>,
    pub keep: Tensor<2>,
}

#[derive(Module, Debug)]
pub struct TemporalUnet {
    time_mlp: EmbedMlp,
    delta_mlp: Option<EmbedMlp>,
    downs: Vec<DownLevel>,
    mid1: ResidualTemporalBlock,
    mid2: ResidualTemporalBlock,
    ups: Vec<UpLevel>,
    final_block: Conv1dBlock,
    final_conv: Conv1d,
    dim: usize,
}

impl TemporalUnet {
    /// ε_θ for sequences of `transition_dim`-sized latents.
    pub fn new(cfg: &UnetConfig, transition_dim: usize, device: &Device) -> TemporalUnet {
        let dim = cfg.dim;
        let embed = if cfg.delta_condition { 2 * dim } else { dim };
        let dims: Vec<usize> = std::iter::once(transition_dim).chain(cfg.dim_mults.iter().map(|m| dim * m)).collect();
        let in_out: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let levels = in_out.len();
        let rtb = |i, o| ResidualTemporalBlock::new(i, o, embed, cfg, device);
        let downs = in_out
            .iter()
            .enumerate()
            .map(|(l, &(i, o))| DownLevel {
                res1: rtb(i, o),
                res2: rtb(o, o),
                down: (l + 1 < levels).then(|| {
                    Conv1dConfig::new(o, o, 3).with_stride(2).with_padding(PaddingConfig1d::Explicit(1, 1)).init(device)
                }),
            })
            .collect();
        let mid = *dims.last().expect("at least one level");
        let ups = in_out[1..]
            .iter()
            .rev()
            .map(|&(i, o)| UpLevel {
                res1: rtb(2 * o, i),
                res2: rtb(i, i),
                up: ConvTranspose1dConfig::new([i, i], 4).with_stride(2).with_padding(1).init(device),
            })
            .collect();
        TemporalUnet {
            time_mlp: EmbedMlp::new(&[dim, 4 * dim, dim], device),
            delta_mlp: cfg.delta_condition.then(|| EmbedMlp::new(&[1, dim, 4 * dim, dim], device)),
            downs,
            mid1: rtb(mid, mid),
            mid2: rtb(mid, mid),
            ups,
            final_block: Conv1dBlock::new(dim, dim, cfg.kernel, cfg.groups, device),
            final_conv: Conv1dConfig::new(dim, transition_dim, 1).init(device),
            dim,
        }
    }

    /// Whether ε_θ sees Δ (a prerequisite of minimum-temporal-distance guidance).
    pub fn is_delta_conditioned(&self) -> bool {
        self.delta_mlp.is_some()
    }

    /// ε̂ = ε_θ(x, n, Δ): x (B, H, C), n (B) raw step indices as floats. `delta = None` is the
    /// unconditional ∅ (a zero Δ embedding); it is ignored by an unconditioned network.
    pub fn forward(&self, x: Tensor<3>, n: Tensor<1>, delta: Option<&DeltaCondition>) -> Tensor<3> {
        let mut t = self.time_mlp.forward(sinusoidal_embedding(n, self.dim));
        if let Some(mlp) = &self.delta_mlp {
            let [b, _] = t.dims();
            let e = match delta {
                Some(c) => mlp.forward(c.value.clone()) * c.keep.clone(),
                None => Tensor::zeros([b, self.dim], &t.device()),
            };
            t = Tensor::cat(vec![t, e], 1);
        }
        let t = mish(t);
        let mut h = x.swap_dims(1, 2);
        let mut skips = Vec::with_capacity(self.downs.len());
        for level in &self.downs {
            h = level.res1.forward(h, t.clone());
            h = level.res2.forward(h, t.clone());
            skips.push(h.clone());
            if let Some(down) = &level.down {
                h = down.forward(h);
            }
        }
        h = self.mid1.forward(h, t.clone());
        h = self.mid2.forward(h, t.clone());
        for level in &self.ups {
            let skip = skips.pop().expect("one skip per down level");
            h = level.res1.forward(Tensor::cat(vec![h, skip], 1), t.clone());
            h = level.res2.forward(h, t.clone());
            h = level.up.forward(h);
        }
        self.final_conv.forward(self.final_block.forward(h)).swap_dims(1, 2)
    }
}

/// [sin(n·f_i), cos(n·f_i)] with f_i = exp(−i·ln(10000)/(half−1)), i < half = dim/2.
pub fn sinusoidal_embedding(n: Tensor<1>, dim: usize) -> Tensor<2> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half.max(2) - 1) as f64;
    let freqs: Vec<f32> = (0..half).map(|i| (-(i as f64) * scale).exp() as f32).collect();
    let freqs = Tensor::<1>::from_data(TensorData::new(freqs, [half]), &n.device()).unsqueeze_dim(0);
    let arg = n.unsqueeze_dim(1) * freqs;
    Tensor::cat(vec![arg.clone().sin(), arg.cos()], 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::device::DeviceSpec;

    #[test]
    fn mish_matches_burns_definition() {
        let device = DeviceSpec::Cpu.device();
        let x = Tensor::<1>::from_floats([-100.0, -20.0, -3.0, -0.5, 0.0, 0.7, 4.0, 19.0, 25.0, 80.0], &device);
        let want = burn::tensor::activation::mish(x.clone());
        let diff = (mish(x) - want).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-5, "max |Δ| = {diff}");
    }
}
