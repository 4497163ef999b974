//! Temporal U-Net ε_θ(g^n_{0:H−1}, n, Δ) (reference §2.6; decision-diffuser's TemporalUnet).
//!
//! (Design notes: docs/design.md, "Module notes", `nn/diffusion/unet.rs`.)

use crate::nn::config::UnetConfig;
use crate::nn::kernels::torch_op::{self, Input};
use burn::nn::conv::{Conv1d, Conv1dConfig, ConvTranspose1d, ConvTranspose1dConfig};
use burn::nn::{GroupNorm, GroupNormConfig, Linear, LinearConfig, PaddingConfig1d};
use burn::prelude::*;
use native::{Cursor, Native};

mod native;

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

    /// On libtorch one [`torch_op`] node ([`Conv1dBlock::forward_native`]), else Burn's ops.
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        self.forward_native(x.clone()).unwrap_or_else(|| self.forward_burn(x))
    }

    /// Native conv1d, group_norm and mish as one node. `None` off libtorch.
    fn forward_native(&self, x: Tensor<3>) -> Option<Tensor<3>> {
        let mut inputs = vec![Input::new(x)];
        self.push_params(&mut inputs);
        let inputs: [Option<Input>; 5] = inputs.try_into().ok()?;
        torch_op::call(inputs, |t, _| self.native(&t[0], &mut Cursor::new(&t[1..])))
    }

    /// The same block in Burn's ops (other backends; the reference the native path is tested against).
    fn forward_burn(&self, x: Tensor<3>) -> Tensor<3> {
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

    /// `mish_t` = Mish(t), computed once per U-Net pass (identical for every block). On libtorch
    /// the whole block is one [`torch_op`] node ([`ResidualTemporalBlock::forward_native`]).
    fn forward(&self, x: Tensor<3>, mish_t: Tensor<2>) -> Tensor<3> {
        self.forward_native(x.clone(), mish_t.clone()).unwrap_or_else(|| self.forward_burn(x, mish_t))
    }

    /// The block in ~8 libtorch kernels (two native Conv1dBlocks, the time projection, the 1×1
    /// residual conv, two adds) as one node, instead of ~50 Burn ops. `None` off libtorch.
    fn forward_native(&self, x: Tensor<3>, mish_t: Tensor<2>) -> Option<Tensor<3>> {
        let mut inputs = vec![Input::new(x), Input::new(mish_t)];
        self.push_params(&mut inputs);
        let f = |t: &[tch::Tensor], _| self.native(&t[0], &t[1], &mut Cursor::new(&t[2..]));
        match self.residual {
            None => torch_op::call::<12, 3>(inputs.try_into().ok()?, |t, train| f(t, train)),
            Some(_) => torch_op::call::<14, 3>(inputs.try_into().ok()?, |t, train| f(t, train)),
        }
    }

    /// The same block in Burn's ops (other backends; the reference the native path is tested against).
    fn forward_burn(&self, x: Tensor<3>, mish_t: Tensor<2>) -> Tensor<3> {
        let h = self.block1.forward_burn(x.clone()) + self.time.forward(mish_t).unsqueeze_dim(2);
        let h = self.block2.forward_burn(h);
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
        TemporalUnet::with_context(cfg, transition_dim, 0, device)
    }

    /// ε_θ whose input rows carry `context_dim` more channels (a condition concatenated to every
    /// row); it still outputs `transition_dim` channels.
    pub fn with_context(cfg: &UnetConfig, transition_dim: usize, context_dim: usize, device: &Device) -> TemporalUnet {
        let dim = cfg.dim;
        let embed = if cfg.delta_condition { 2 * dim } else { dim };
        let dims: Vec<usize> =
            std::iter::once(transition_dim + context_dim).chain(cfg.dim_mults.iter().map(|m| dim * m)).collect();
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
    ///
    /// Without autodiff on libtorch (planning) the whole pass is one untracked [`torch_op`] call
    /// ([`TemporalUnet::forward_untracked`]); otherwise module by module, each residual block one
    /// node on libtorch ([`TemporalUnet::forward_modules`]).
    pub fn forward(&self, x: Tensor<3>, n: Tensor<1>, delta: Option<&DeltaCondition>) -> Tensor<3> {
        match self.forward_untracked(x.clone(), n.clone(), delta) {
            Some(eps) => eps,
            None => self.forward_modules(x, n, delta),
        }
    }

    /// ε_θ in libtorch kernels only (no Burn op per layer). `None` under autodiff or off libtorch.
    fn forward_untracked(&self, x: Tensor<3>, n: Tensor<1>, delta: Option<&DeltaCondition>) -> Option<Tensor<3>> {
        if x.is_autodiff() {
            return None;
        }
        let mut inputs = vec![Input::new(x), Input::new(n)];
        if let Some(c) = delta {
            inputs.extend([Input::new(c.value.clone()), Input::new(c.keep.clone())]);
        }
        let first_param = inputs.len();
        self.push_params(&mut inputs);
        let freqs = sinusoidal_freqs(self.dim);
        torch_op::call_untracked(inputs, |t| {
            let arg = t[1].unsqueeze(1) * tch::Tensor::from_slice(&freqs).to_device(t[1].device()).unsqueeze(0);
            let time = tch::Tensor::cat(&[arg.sin(), arg.cos()], 1);
            self.native(&t[0], &time, delta.map(|_| (&t[2], &t[3])), &mut Cursor::new(&t[first_param..]))
        })
    }

    /// ε_θ module by module.
    fn forward_modules(&self, x: Tensor<3>, n: Tensor<1>, delta: Option<&DeltaCondition>) -> Tensor<3> {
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

/// f_i = exp(−i·ln(10000)/(half−1)), i < half = dim/2 (computed in f64).
fn sinusoidal_freqs(dim: usize) -> Vec<f32> {
    let half = dim / 2;
    let scale = (10000f64).ln() / (half.max(2) - 1) as f64;
    (0..half).map(|i| (-(i as f64) * scale).exp() as f32).collect()
}

/// [sin(n·f_i), cos(n·f_i)] with f_i = exp(−i·ln(10000)/(half−1)), i < half = dim/2.
pub fn sinusoidal_embedding(n: Tensor<1>, dim: usize) -> Tensor<2> {
    let freqs = sinusoidal_freqs(dim);
    let half = freqs.len();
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

    /// y, then the gradients of Σ y ⊙ w with respect to x and to each of `params`, flattened.
    fn outputs_and_grads(
        x: &Tensor<3>,
        w: &Tensor<3>,
        forward: impl Fn(Tensor<3>) -> Tensor<3>,
        params: &[Param],
    ) -> Vec<Tensor<1>> {
        let x = x.clone().require_grad();
        let y = forward(x.clone());
        let grads = (y.clone() * w.clone()).sum().backward();
        let mut got = vec![y.reshape([-1]), x.grad(&grads).expect("input gradient").reshape([-1])];
        got.extend(params.iter().map(|p| match p {
            Param::R1(t) => t.grad(&grads).expect("parameter gradient"),
            Param::R2(t) => t.grad(&grads).expect("parameter gradient").reshape([-1]),
            Param::R3(t) => t.grad(&grads).expect("parameter gradient").reshape([-1]),
        }));
        got
    }

    /// A tracked tensor whose gradient the tests compare.
    enum Param {
        R1(Tensor<1>),
        R2(Tensor<2>),
        R3(Tensor<3>),
    }

    fn assert_all_close(a: Vec<Tensor<1>>, b: Vec<Tensor<1>>, what: &str) {
        assert_eq!(a.len(), b.len());
        for (i, (a, b)) in a.into_iter().zip(b).enumerate() {
            let scale = b.clone().abs().max().into_scalar::<f32>().max(1e-3);
            let diff = (a - b).abs().max().into_scalar::<f32>();
            assert!(diff <= 1e-4 * scale, "{what}, tensor {i}: max |Δ| = {diff} (scale {scale})");
        }
    }

    fn block_params(b: &Conv1dBlock) -> Vec<Param> {
        let v = |p: &Option<burn::module::Param<Tensor<1>>>| Param::R1(p.as_ref().unwrap().val());
        vec![Param::R3(b.conv.weight.val()), v(&b.conv.bias), v(&b.norm.gamma), v(&b.norm.beta)]
    }

    /// The native Conv1d → GroupNorm → Mish node and the native residual block (with and without
    /// the 1×1 residual conv) equal Burn's ops: output, input gradient and every parameter
    /// gradient (autodiff), and the outputs without autodiff.
    #[test]
    fn native_blocks_equal_burns_ops_with_gradients() {
        let device = DeviceSpec::Cpu.autodiff();
        crate::nn::device::manual_seed(3);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        let x = Tensor::<3>::random([3, 6, 12], normal, &device);
        let w = Tensor::<3>::random([3, 16, 12], normal, &device);

        let block = Conv1dBlock::new(6, 16, 5, 8, &device);
        let params = block_params(&block);
        let native = outputs_and_grads(&x, &w, |x| block.forward_native(x).expect("native path on libtorch"), &params);
        assert_all_close(native, outputs_and_grads(&x, &w, |x| block.forward_burn(x), &params), "Conv1dBlock");
        // A block large enough for the GEMM form of its conv (128 × 128 × 5 weights), at T = 4.
        let (xg, wg) =
            (Tensor::<3>::random([3, 128, 4], normal, &device), Tensor::<3>::random([3, 128, 4], normal, &device));
        let big = Conv1dBlock::new(128, 128, 5, 8, &device);
        let params = block_params(&big);
        let native = outputs_and_grads(&xg, &wg, |x| big.forward_native(x).expect("native path on libtorch"), &params);
        assert_all_close(native, outputs_and_grads(&xg, &wg, |x| big.forward_burn(x), &params), "Conv1dBlock as GEMM");
        let (plain, xv) = (block.valid(), x.clone().inner());
        let diff = (plain.forward_native(xv.clone()).expect("native without autodiff") - plain.forward_burn(xv))
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 1e-4, "Conv1dBlock inference: max |Δ| = {diff}");

        let cfg = UnetConfig {
            dim: 16,
            dim_mults: vec![1],
            kernel: 5,
            groups: 8,
            delta_condition: false,
            condition_dropout: 0.0,
        };
        let t = Tensor::<2>::random([3, 10], normal, &device).require_grad();
        for c_in in [6, 16] {
            let x = Tensor::<3>::random([3, c_in, 12], normal, &device);
            let res = ResidualTemporalBlock::new(c_in, 16, 10, &cfg, &device);
            let mut params = block_params(&res.block1);
            params.extend(block_params(&res.block2));
            params.push(Param::R2(res.time.weight.val()));
            params.push(Param::R1(res.time.bias.as_ref().unwrap().val()));
            if let Some(conv) = &res.residual {
                params.push(Param::R3(conv.weight.val()));
                params.push(Param::R1(conv.bias.as_ref().unwrap().val()));
            }
            params.push(Param::R2(t.clone()));
            let native = outputs_and_grads(
                &x,
                &w,
                |x| res.forward_native(x, t.clone()).expect("native path on libtorch"),
                &params,
            );
            let burn = outputs_and_grads(&x, &w, |x| res.forward_burn(x, t.clone()), &params);
            assert_eq!(native.len(), if c_in == 16 { 13 } else { 15 });
            assert_all_close(native, burn, &format!("residual block {c_in} → 16"));
            let (plain, xv, tv) = (res.valid(), x.clone().inner(), t.clone().inner());
            let diff = (plain.forward_native(xv.clone(), tv.clone()).expect("native without autodiff")
                - plain.forward_burn(xv, tv))
            .abs()
            .max()
            .into_scalar::<f32>();
            assert!(diff < 1e-4, "residual block inference: max |Δ| = {diff}");
        }
    }

    /// The whole-pass native ε_θ (inference) equals the module-by-module pass, with and without
    /// the Δ condition, for a U-Net with a residual conv on every channel change.
    #[test]
    fn untracked_native_unet_equals_the_module_pass() {
        let device = DeviceSpec::Cpu.device();
        crate::nn::device::manual_seed(5);
        let normal = burn::tensor::Distribution::Normal(0.0, 1.0);
        // dim 152: the convs of 152 channels and more (the stride-2 downsampling's 152 × 152 × 3
        // weights included) run as GEMMs.
        for (dim, dim_mults, delta_condition) in
            [(16, vec![1, 2, 4], false), (16, vec![1, 2, 4], true), (152, vec![1, 2], false)]
        {
            let cfg = UnetConfig { dim, dim_mults, kernel: 5, groups: 8, delta_condition, condition_dropout: 0.1 };
            let unet = TemporalUnet::new(&cfg, 6, &device);
            let x = Tensor::<3>::random([2, 8, 6], normal, &device);
            let n = Tensor::<1>::from_floats([3.0, 250.0], &device);
            let cond = DeltaCondition {
                value: Tensor::from_floats([[0.25], [0.75]], &device),
                keep: Tensor::from_floats([[1.0], [0.0]], &device),
            };
            let deltas: Vec<Option<&DeltaCondition>> =
                if delta_condition { vec![None, Some(&cond)] } else { vec![None] };
            for delta in deltas {
                let fast = unet.forward_untracked(x.clone(), n.clone(), delta).expect("native on plain libtorch");
                let want = unet.forward_modules(x.clone(), n.clone(), delta);
                assert_eq!(fast.dims(), [2, 8, 6]);
                let scale = want.clone().abs().max().into_scalar::<f32>();
                let diff = (fast - want).abs().max().into_scalar::<f32>();
                assert!(diff <= 1e-4 * scale.max(1.0), "Δ {delta_condition} {:?}: max |Δ| = {diff}", delta.is_some());
            }
        }
        let tracked = TemporalUnet::new(
            &UnetConfig {
                dim: 16,
                dim_mults: vec![1, 2],
                kernel: 5,
                groups: 8,
                delta_condition: false,
                condition_dropout: 0.0,
            },
            6,
            &DeviceSpec::Cpu.autodiff(),
        );
        let x = Tensor::<3>::zeros([1, 8, 6], &DeviceSpec::Cpu.autodiff());
        assert!(tracked.forward_untracked(x, Tensor::from_floats([1.0], &DeviceSpec::Cpu.autodiff()), None).is_none());
    }
}
