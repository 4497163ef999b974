//! The temporal U-Net on libtorch's own kernels, through [`torch_op`] (speed).
//!
//! (Design notes: docs/design.md, "Module notes", `nn/diffusion/unet/native.rs`.)

use super::{Conv1dBlock, EmbedMlp, ResidualTemporalBlock, TemporalUnet};
use crate::nn::kernels::torch_op::Input;
use burn::module::Param;
use burn::nn::conv::{Conv1d, ConvTranspose1d};
use burn::nn::{Linear, PaddingConfig1d};
use burn::prelude::*;

/// A module with a libtorch-kernel forward pass.
pub(super) trait Native {
    /// Appends this module's parameters (as [`torch_op`] inputs), in the order its native forward
    /// reads them; `None` where that forward does not apply.
    fn push_params(&self, out: &mut Vec<Option<Input>>);
}

/// Reads the libtorch tensors of [`Native::push_params`] back in order.
pub(super) struct Cursor<'a>(std::slice::Iter<'a, tch::Tensor>);

impl<'a> Cursor<'a> {
    pub(super) fn new(tensors: &'a [tch::Tensor]) -> Cursor<'a> {
        Cursor(tensors.iter())
    }

    fn next(&mut self) -> &'a tch::Tensor {
        self.0.next().expect("one tensor per pushed parameter")
    }

    fn skip(&mut self, n: usize) {
        for _ in 0..n {
            self.next();
        }
    }
}

fn param<const D: usize>(p: &Param<Tensor<D>>) -> Option<Input> {
    Input::new(p.val())
}

fn bias(b: &Option<Param<Tensor<1>>>) -> Option<Input> {
    b.as_ref().and_then(param)
}

impl Native for Linear {
    fn push_params(&self, out: &mut Vec<Option<Input>>) {
        out.extend([param(&self.weight), bias(&self.bias)]);
    }
}

/// y = x·W + b (Burn stores W as (in, out)).
fn linear(x: &tch::Tensor, p: &mut Cursor) -> tch::Tensor {
    let w = p.next();
    x.matmul(w) + p.next()
}

/// The symmetric padding of a Conv1d, if it has one.
fn symmetric_padding(conv: &Conv1d) -> Option<i64> {
    match conv.padding {
        PaddingConfig1d::Valid => Some(0),
        PaddingConfig1d::Explicit(l, r) if l == r => Some(l as i64),
        _ => None,
    }
}

impl Native for Conv1d {
    fn push_params(&self, out: &mut Vec<Option<Input>>) {
        let ok = symmetric_padding(self).is_some();
        out.extend([param(&self.weight).filter(|_| ok), bias(&self.bias)]);
    }
}

/// The weight count from which [`conv1d`] runs as a GEMM (128 × 128 × 4; measured crossover
/// between 64 and 128 channels at kernel 5).
const GEMM_CONV_MIN_WEIGHTS: i64 = 65_536;

/// Conv1d (x (N, C_in, T) → (N, C_out, T')) as one matrix product over the unfolded input
/// (im2col): rows (n, t'), columns (c_in, tap), times the weight as a (C_out, C_in · k) matrix.
/// At the U-Net's shapes libtorch's CPU conv1d is slower than this GEMM, forward and backward,
/// most at the deep levels (T = 2 – 4, 512 – 2048 channels) where a paper-size U-Net holds most of
/// its weights (measurements: docs/performance.md, "GEMM-form convolutions").
/// Below [`GEMM_CONV_MIN_WEIGHTS`] weights (the small levels: 32 – 64 channels at T = 16) the
/// extra pad / unfold / copy kernels cost more than they save, and dilated or grouped
/// convolutions keep libtorch's conv1d too.
fn conv1d(m: &Conv1d, x: &tch::Tensor, p: &mut Cursor) -> tch::Tensor {
    let pad = symmetric_padding(m).expect("checked by push_params");
    let (w, b) = (p.next(), p.next());
    let stride = m.stride as i64;
    let (c_out, c_in, k) = (w.size()[0], w.size()[1], w.size()[2]);
    if m.dilation != 1 || m.groups != 1 || c_out * c_in * k < GEMM_CONV_MIN_WEIGHTS {
        return x.conv1d(w, Some(b), [stride], [pad], [m.dilation as i64], m.groups as i64);
    }
    let n = x.size()[0];
    let w = w.reshape([c_out, c_in * k]).tr();
    let y = if k == 1 && stride == 1 && pad == 0 {
        x.transpose(1, 2).matmul(&w)
    } else {
        // (N, C_in, T', k) windows → (N · T', C_in · k) rows.
        let u = x.constant_pad_nd([pad, pad]).unfold(2, k, stride);
        let t_out = u.size()[2];
        u.permute([0, 2, 1, 3]).reshape([n * t_out, c_in * k]).matmul(&w).reshape([n, t_out, c_out])
    };
    (y + b).transpose(1, 2)
}

impl Native for ConvTranspose1d {
    fn push_params(&self, out: &mut Vec<Option<Input>>) {
        out.extend([param(&self.weight), bias(&self.bias)]);
    }
}

fn conv_transpose1d(m: &ConvTranspose1d, x: &tch::Tensor, p: &mut Cursor) -> tch::Tensor {
    let w = p.next();
    let [stride, pad, pad_out, dilation] = [m.stride, m.padding, m.padding_out, m.dilation].map(|v| v as i64);
    x.conv_transpose1d(w, Some(p.next()), [stride], [pad], [pad_out], m.groups as i64, [dilation])
}

impl Native for Conv1dBlock {
    fn push_params(&self, out: &mut Vec<Option<Input>>) {
        self.conv.push_params(out);
        out.extend([bias(&self.norm.gamma), bias(&self.norm.beta)]);
    }
}

impl Conv1dBlock {
    /// mish(group_norm(conv1d(x))): 3 kernels instead of ~20 Burn ops.
    pub(super) fn native(&self, x: &tch::Tensor, p: &mut Cursor) -> tch::Tensor {
        let h = conv1d(&self.conv, x, p);
        let gamma = p.next();
        h.group_norm(self.norm.num_groups as i64, Some(gamma), Some(p.next()), self.norm.epsilon, false).mish()
    }
}

impl Native for ResidualTemporalBlock {
    fn push_params(&self, out: &mut Vec<Option<Input>>) {
        self.block1.push_params(out);
        self.time.push_params(out);
        self.block2.push_params(out);
        if let Some(conv) = &self.residual {
            conv.push_params(out);
        }
    }
}

impl ResidualTemporalBlock {
    /// block2(block1(x) + Linear(mish_t)) + residual(x), with mish_t = Mish(t) (B, embed).
    pub(super) fn native(&self, x: &tch::Tensor, mish_t: &tch::Tensor, p: &mut Cursor) -> tch::Tensor {
        let h = self.block1.native(x, p);
        let h = self.block2.native(&(h + linear(mish_t, p).unsqueeze(2)), p);
        match &self.residual {
            Some(conv) => h + conv1d(conv, x, p),
            None => h + x,
        }
    }
}

impl Native for EmbedMlp {
    fn push_params(&self, out: &mut Vec<Option<Input>>) {
        for l in &self.layers {
            l.push_params(out);
        }
    }
}

impl EmbedMlp {
    fn native(&self, x: &tch::Tensor, p: &mut Cursor) -> tch::Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for i in 0..=last {
            h = linear(&h, p);
            if i < last {
                h = h.mish();
            }
        }
        h
    }
}

impl Native for TemporalUnet {
    fn push_params(&self, out: &mut Vec<Option<Input>>) {
        self.time_mlp.push_params(out);
        if let Some(mlp) = &self.delta_mlp {
            mlp.push_params(out);
        }
        for level in &self.downs {
            level.res1.push_params(out);
            level.res2.push_params(out);
            if let Some(down) = &level.down {
                down.push_params(out);
            }
        }
        self.mid1.push_params(out);
        self.mid2.push_params(out);
        for level in &self.ups {
            level.res1.push_params(out);
            level.res2.push_params(out);
            level.up.push_params(out);
        }
        self.final_block.push_params(out);
        self.final_conv.push_params(out);
    }
}

impl TemporalUnet {
    /// ε_θ on libtorch kernels: x (B, H, C), `time` the sinusoidal embedding of n (B, dim),
    /// `delta` = (Δ/Δ_max, keep) (B, 1) each, or `None` for the unconditional ∅. The same
    /// computation as [`TemporalUnet::forward`].
    pub(super) fn native(
        &self,
        x: &tch::Tensor,
        time: &tch::Tensor,
        delta: Option<(&tch::Tensor, &tch::Tensor)>,
        p: &mut Cursor,
    ) -> tch::Tensor {
        let mut t = self.time_mlp.native(time, p);
        if let Some(mlp) = &self.delta_mlp {
            let e = match delta {
                Some((value, keep)) => mlp.native(value, p) * keep,
                None => {
                    p.skip(2 * mlp.layers.len()); // the Δ MLP's weights and biases
                    t.zeros_like()
                }
            };
            t = tch::Tensor::cat(&[t, e], 1);
        }
        let t = t.mish();
        let mut h = x.transpose(1, 2);
        let mut skips = Vec::with_capacity(self.downs.len());
        for level in &self.downs {
            h = level.res1.native(&h, &t, p);
            h = level.res2.native(&h, &t, p);
            skips.push(h.shallow_clone());
            if let Some(down) = &level.down {
                h = conv1d(down, &h, p);
            }
        }
        h = self.mid1.native(&h, &t, p);
        h = self.mid2.native(&h, &t, p);
        for level in &self.ups {
            let skip = skips.pop().expect("one skip per down level");
            h = level.res1.native(&tch::Tensor::cat(&[h, skip], 1), &t, p);
            h = level.res2.native(&h, &t, p);
            h = conv_transpose1d(&level.up, &h, p);
        }
        let h = self.final_block.native(&h, p);
        conv1d(&self.final_conv, &h, p).transpose(1, 2).contiguous()
    }
}
