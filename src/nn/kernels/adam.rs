//! Adam as one pass over memory per parameter (speed): Burn's `Adam` spends ≈ 14 tensor ops, each
//! a full read and write of the parameter's size, on every parameter; on a CPU these are memory
//! bound (`dtamp bench nn` measures the share of an update). Here the first
//! and second moments m, v are updated in place and the new parameter written in one loop over the
//! four arrays (θ, g, m, v). (One thread: the loop runs at memory speed, and the rayon pool is busy
//! augmenting the next batch while an update runs.)
//!
//! (Design notes: docs/design.md, "Module notes", `nn/kernels/adam.rs`.)

#![allow(deprecated)] // burn-tch is marked deprecated upstream; it is our backend (see nn::device).

use burn::optim::{Adam, AdamConfig, AdamState, AdaptiveMomentumState, LearningRate, Optimizer};
use burn::prelude::*;
use burn_tch::{LibTorch, TchTensor};

#[derive(Clone)]
pub struct FusedAdam {
    beta_1: f32,
    beta_2: f32,
    epsilon: f32,
    /// Burn's Adam with the same constants, for tensors the fused loop cannot take.
    fallback: Adam,
}

impl FusedAdam {
    /// PyTorch's β = (0.9, 0.999) and the given ε.
    pub fn new(epsilon: f32) -> Self {
        let (beta_1, beta_2) = (0.9, 0.999);
        let fallback = AdamConfig::new().with_beta_1(beta_1).with_beta_2(beta_2).with_epsilon(epsilon).build();
        FusedAdam { beta_1, beta_2, epsilon, fallback }
    }

    /// The fused update on libtorch CPU tensors; `None` (nothing touched) when they are not all
    /// contiguous f32 CPU tensors of one size.
    fn step_torch<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: &Tensor<D>,
        grad: &Tensor<D>,
        state: Option<&AdamState<D>>,
    ) -> Option<(Tensor<D>, AdamState<D>)> {
        let p = tensor.clone().try_into_primitive::<LibTorch>().ok()?;
        let g = grad.clone().try_into_primitive::<LibTorch>().ok()?;
        let fits = |t: &tch::Tensor| cpu_f32(t) && t.numel() == p.tensor.numel();
        if !fits(&p.tensor) || !fits(&g.tensor) {
            return None;
        }
        let (time, m, v) = match state {
            Some(s) => {
                let m = s.momentum.moment_1.clone().try_into_primitive::<LibTorch>().ok()?;
                let v = s.momentum.moment_2.clone().try_into_primitive::<LibTorch>().ok()?;
                if !fits(&m.tensor) || !fits(&v.tensor) || s.momentum.max_moment_2.is_some() {
                    return None;
                }
                (s.momentum.time + 1, m, v)
            }
            None => (1, TchTensor::new(p.tensor.zeros_like()), TchTensor::new(p.tensor.zeros_like())),
        };
        let out = p.tensor.empty_like();
        let n = p.tensor.numel();
        // SAFETY: all five are contiguous f32 CPU tensors of `n` elements (checked above); `out` was
        // just allocated; m and v belong to this parameter's optimiser state, which the caller
        // handed over (Burn's ModuleOptimizer removes it from its map for the step), so nothing
        // else reads them while they are written.
        let (theta, grad, m_s, v_s, out_s) = unsafe {
            (
                std::slice::from_raw_parts(p.tensor.data_ptr() as *const f32, n),
                std::slice::from_raw_parts(g.tensor.data_ptr() as *const f32, n),
                std::slice::from_raw_parts_mut(m.tensor.data_ptr() as *mut f32, n),
                std::slice::from_raw_parts_mut(v.tensor.data_ptr() as *mut f32, n),
                std::slice::from_raw_parts_mut(out.data_ptr() as *mut f32, n),
            )
        };
        self.constants(lr, time).apply(theta, grad, m_s, v_s, out_s);
        let state = AdamState::new(AdaptiveMomentumState::new(
            time,
            Tensor::from_primitive::<LibTorch>(m),
            Tensor::from_primitive::<LibTorch>(v),
        ));
        Some((Tensor::from_primitive::<LibTorch>(TchTensor::new(out)), state))
    }

    /// The scalars of step `time` (1-based), computed as Burn's Adam does (f32).
    fn constants(&self, lr: LearningRate, time: usize) -> Constants {
        let t = time as i32;
        let b2_sqrt = (1.0 - self.beta_2.powi(t)).sqrt();
        Constants {
            beta_1: self.beta_1,
            beta_2: self.beta_2,
            correction: b2_sqrt / (1.0 - self.beta_1.powi(t)),
            eps: self.epsilon * b2_sqrt,
            lr: lr as f32,
        }
    }
}

/// One step's scalars: `correction` = √b₂ / b₁, `eps` = ε √b₂.
#[derive(Clone, Copy)]
struct Constants {
    beta_1: f32,
    beta_2: f32,
    correction: f32,
    eps: f32,
    lr: f32,
}

impl Constants {
    /// The update: m, v in place, the new θ into `out` (Burn's order of f32 operations).
    fn apply(&self, theta: &[f32], grad: &[f32], m: &mut [f32], v: &mut [f32], out: &mut [f32]) {
        let (b1, b2) = (self.beta_1, self.beta_2);
        let (c1, c2) = (1.0 - b1, 1.0 - b2);
        let n = out.len();
        let (theta, grad, m, v) = (&theta[..n], &grad[..n], &mut m[..n], &mut v[..n]);
        for i in 0..n {
            let g = grad[i];
            let mi = m[i] * b1 + g * c1;
            let vi = v[i] * b2 + (g * g) * c2;
            m[i] = mi;
            v[i] = vi;
            out[i] = theta[i] - ((mi * self.correction) / (vi.sqrt() + self.eps)) * self.lr;
        }
    }
}

impl Optimizer for FusedAdam {
    type State<const D: usize> = AdamState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        match self.step_torch(lr, &tensor, &grad, state.as_ref()) {
            Some((tensor, state)) => (tensor, Some(state)),
            None => self.fallback.step(lr, tensor, grad, state),
        }
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        <Adam as Optimizer>::to_device(state, device)
    }
}

/// A contiguous f32 CPU tensor: what the fused loop reads as a plain slice.
fn cpu_f32(t: &tch::Tensor) -> bool {
    t.device() == tch::Device::Cpu && t.kind() == tch::Kind::Float && t.is_contiguous()
}

/// Whether the fused loop takes a tensor like `t` (a contiguous f32 libtorch CPU tensor).
pub fn fused_applies<const D: usize>(t: &Tensor<D>) -> bool {
    t.clone().try_into_primitive::<LibTorch>().is_ok_and(|p| cpu_f32(&p.tensor))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::device::DeviceSpec;
    use crate::nn::rng::gaussian_like;
    use burn::module::Module;
    use burn::nn::conv::{Conv2d, Conv2dConfig};
    use burn::nn::{Linear, LinearConfig};
    use burn::optim::{GradientsParams, ModuleOptimizer};
    use rand::SeedableRng;

    #[derive(Module, Debug)]
    struct Net {
        conv: Conv2d,
        fc: Linear,
    }

    impl Net {
        fn loss(&self, x: Tensor<4>) -> Tensor<1> {
            let h = self.conv.forward(x).flatten::<2>(1, 3);
            (self.fc.forward(h).tanh() - 0.3).powi_scalar(2).sum()
        }

        fn flat(&self) -> Vec<f32> {
            let mut out = Vec::new();
            for t in [self.conv.weight.val().reshape([-1]), self.fc.weight.val().reshape([-1])] {
                out.extend(t.into_data().to_vec::<f32>().unwrap());
            }
            for b in [&self.conv.bias, &self.fc.bias] {
                out.extend(b.as_ref().unwrap().val().into_data().to_vec::<f32>().unwrap());
            }
            out
        }
    }

    /// Largest |a − b| over two parameter lists.
    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    /// Four updates of a conv + linear net with the fused Adam and with Burn's: the parameters
    /// agree to float rounding after each (updates are ≈ 1e-2, rounding ≈ 1e-8), the fused loop
    /// really ran, and the moments it left behind are the ones Burn's Adam continues from (one more
    /// update with Burn's from the fused state agrees too).
    #[test]
    fn fused_adam_equals_burns_adam() {
        let device = DeviceSpec::Cpu.autodiff();
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let net = Net {
            conv: Conv2dConfig::new([3, 4], [3, 3]).init(&device),
            fc: LinearConfig::new(4 * 6 * 6, 5).init(&device),
        };
        assert!(fused_applies(&net.fc.weight.val().inner()), "libtorch CPU parameters take the fused loop");
        let (w, g) = (net.fc.weight.val().inner(), gaussian_like([4 * 6 * 6, 5], &DeviceSpec::Cpu.device(), &mut r));
        let opt = FusedAdam::new(1e-6);
        let (w1, s1) = opt.step_torch(1e-2, &w, &g, None).expect("the fused loop takes a first step");
        assert!(opt.step_torch(1e-2, &w1, &g, Some(&s1)).is_some(), "and continues from its own state");
        let (mut a, mut b) = (net.clone(), net);
        let mut fused = ModuleOptimizer::from(FusedAdam::new(1e-6));
        let mut burns = ModuleOptimizer::from(AdamConfig::new().with_epsilon(1e-6).build());
        let step = |m: Net, o: &mut ModuleOptimizer, x: &Tensor<4>, lr: f64| {
            let grads = GradientsParams::from_grads(m.loss(x.clone()).backward(), &m);
            o.step(lr, m, grads)
        };
        let start = a.flat();
        for k in 0..4 {
            let x = gaussian_like([2, 3, 8, 8], &device, &mut r);
            let lr = 1e-2 / (k + 1) as f64;
            a = step(a, &mut fused, &x, lr);
            b = step(b, &mut burns, &x, lr);
            let d = max_diff(&a.flat(), &b.flat());
            assert!(d < 1e-6, "update {k}: fused and Burn's Adam differ by {d}");
        }
        assert!(max_diff(&a.flat(), &start) > 1e-3, "the updates moved the parameters");
        // The fused optimiser's record (m, v, t) continues under Burn's Adam exactly as Burn's own.
        let mut handover =
            ModuleOptimizer::from(AdamConfig::new().with_epsilon(1e-6).build()).load_record(fused.to_record());
        let x = gaussian_like([2, 3, 8, 8], &device, &mut r);
        let c = step(a, &mut handover, &x, 1e-3);
        let d = step(b, &mut burns, &x, 1e-3);
        let diff = max_diff(&c.flat(), &d.flat());
        assert!(diff < 1e-6, "Burn's Adam continues the fused state as its own (differs by {diff})");
    }
}
