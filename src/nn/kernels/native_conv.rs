//! 2-D convolution layers (+ their activation) as one [`torch_op`] node each (speed).
//!
//! Burn's autodiff differentiates a convolution with its backend-generic formulas: the weight
//! gradient is a second convolution of the batch-swapped input with the batch-swapped output
//! gradient (a kernel as large as the output map, the stride turned into a dilation), after two
//! full-tensor transposes. On libtorch that is several times slower than libtorch's own
//! `convolution_backward`, and the perception CNN and the image decoder are most of an update.
//! Here the forward pass is libtorch's `conv2d` / `conv_transpose2d` and the activation, and the
//! backward pass libtorch's autograd through them. Off libtorch (or for a layer without bias or
//! with asymmetric padding) the caller's Burn ops run instead.

use crate::nn::kernels::torch_op::{self, Input};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::prelude::*;
use burn::tensor::activation::{relu, tanh};

/// The activation after a convolution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    Relu,
    Tanh,
}

impl Activation {
    fn native(self, x: tch::Tensor) -> tch::Tensor {
        match self {
            Activation::Relu => x.relu(),
            Activation::Tanh => x.tanh(),
        }
    }

    fn burn(self, x: Tensor<4>) -> Tensor<4> {
        match self {
            Activation::Relu => relu(x),
            Activation::Tanh => tanh(x),
        }
    }
}

fn symmetric_padding(p: &PaddingConfig2d) -> Option<[i64; 2]> {
    match *p {
        PaddingConfig2d::Valid => Some([0, 0]),
        PaddingConfig2d::Explicit(top, left, bottom, right) if top == bottom && left == right => {
            Some([top as i64, left as i64])
        }
        _ => None,
    }
}

fn i64s(v: [usize; 2]) -> [i64; 2] {
    v.map(|x| x as i64)
}

/// act(conv(x)), x (N, C, H, W).
pub fn conv2d(conv: &Conv2d, x: Tensor<4>, act: Activation) -> Tensor<4> {
    conv2d_native(conv, x.clone(), act).unwrap_or_else(|| act.burn(conv.forward(x)))
}

/// act(conv_transpose(x)), x (N, C, H, W).
pub fn conv_transpose2d(deconv: &ConvTranspose2d, x: Tensor<4>, act: Activation) -> Tensor<4> {
    conv_transpose2d_native(deconv, x.clone(), act).unwrap_or_else(|| act.burn(deconv.forward(x)))
}

fn conv2d_native(conv: &Conv2d, x: Tensor<4>, act: Activation) -> Option<Tensor<4>> {
    let pad = symmetric_padding(&conv.padding)?;
    let bias = conv.bias.as_ref()?;
    let (stride, dilation, groups) = (i64s(conv.stride), i64s(conv.dilation), conv.groups as i64);
    torch_op::call([Input::new(x), Input::new(conv.weight.val()), Input::new(bias.val())], |t, _| {
        act.native(t[0].conv2d(&t[1], Some(&t[2]), stride, pad, dilation, groups))
    })
}

fn conv_transpose2d_native(deconv: &ConvTranspose2d, x: Tensor<4>, act: Activation) -> Option<Tensor<4>> {
    let bias = deconv.bias.as_ref()?;
    let [stride, pad, pad_out, dilation] =
        [deconv.stride, deconv.padding, deconv.padding_out, deconv.dilation].map(i64s);
    let groups = deconv.groups as i64;
    let [n, c_in, h, w] = x.dims();
    // On a 1×1 map (the decoder's first layer, right after its reshape) an unpadded transposed conv
    // is one matrix product: out[n, o, i, j] = Σ_c x[n, c] · W[c, o, i, j] + b[o]. libtorch's
    // conv_transpose2d runs it about 7× slower than the GEMM (forward and backward, measured at the
    // paper decoder's 1024 → 128 × 5 × 5 on 512 frames).
    let one_by_one = [h, w] == [1, 1] && pad == [0, 0] && pad_out == [0, 0] && dilation == [1, 1] && groups == 1;
    torch_op::call([Input::new(x), Input::new(deconv.weight.val()), Input::new(bias.val())], move |t, _| {
        if one_by_one {
            let [c_out, kh, kw] = [1, 2, 3].map(|d| t[1].size()[d]);
            // `reshape` (not `view`): a strided input or weight is copied rather than rejected.
            let y = t[0].reshape([n as i64, c_in as i64]).matmul(&t[1].reshape([c_in as i64, c_out * kh * kw]));
            act.native(y.view([n as i64, c_out, kh, kw]) + t[2].reshape([1, c_out, 1, 1]))
        } else {
            act.native(t[0].conv_transpose2d(&t[1], Some(&t[2]), stride, pad, pad_out, groups, dilation))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::device::DeviceSpec;
    use burn::nn::conv::{Conv2dConfig, ConvTranspose2dConfig};
    use burn::tensor::Distribution;

    fn close(a: Tensor<4>, b: Tensor<4>, what: &str) {
        let scale = b.clone().abs().max().into_scalar::<f32>().max(1e-3);
        let diff = (a - b).abs().max().into_scalar::<f32>();
        assert!(diff <= 1e-4 * scale, "{what}: max |Δ| = {diff} (scale {scale})");
    }

    /// Output, input gradient and parameter gradients of the native layers equal Burn's ops,
    /// for the strided shapes of the perception CNN and the decoder.
    #[test]
    fn native_conv_layers_equal_burns_ops_with_gradients() {
        let device = DeviceSpec::Cpu.autodiff();
        crate::nn::device::manual_seed(11);
        let normal = Distribution::Normal(0.0, 1.0);
        let conv = Conv2dConfig::new([3, 8], [8, 8]).with_stride([4, 4]).init(&device);
        let deconv = ConvTranspose2dConfig::new([8, 3], [5, 5]).with_stride([2, 2]).init(&device);
        let x = Tensor::<4>::random([2, 3, 32, 32], normal, &device);
        let z = Tensor::<4>::random([2, 8, 4, 4], normal, &device);
        let (shift1, shift2) =
            (Tensor::<4>::full([2, 8, 7, 7], 0.5, &device), Tensor::<4>::full([2, 3, 11, 11], 0.5, &device));
        let run = |native: bool| {
            let (x, z) = (x.clone().require_grad(), z.clone().require_grad());
            let (y1, y2) = if native {
                (
                    conv2d_native(&conv, x.clone(), Activation::Relu).expect("native on libtorch"),
                    conv_transpose2d_native(&deconv, z.clone(), Activation::Tanh).expect("native on libtorch"),
                )
            } else {
                (relu(conv.forward(x.clone())), tanh(deconv.forward(z.clone())))
            };
            // Copies (a detached clone would share, and so protect, the buffers).
            let outputs = [y1.clone().detach().mul_scalar(1.0), y2.clone().detach().mul_scalar(1.0)];
            // y1 and y2 are consumed here, so Burn may write in place into their buffers, which
            // libtorch's tape (relu and tanh save their outputs) must not see.
            let loss = (y1 - shift1.clone()).powi_scalar(2).sum() + (y2 - shift2.clone()).powi_scalar(2).sum();
            let g = loss.backward();
            let [y1, y2] = outputs;
            let p4 = |t: Tensor<4>| t.grad(&g).expect("gradient");
            let p1 = |t: Tensor<1>| t.grad(&g).expect("gradient").reshape([1, 1, 1, -1]);
            vec![
                y1,
                y2,
                p4(x),
                p4(z),
                p4(conv.weight.val()),
                p1(conv.bias.as_ref().unwrap().val()),
                p4(deconv.weight.val()),
                p1(deconv.bias.as_ref().unwrap().val()),
            ]
        };
        for (i, (a, b)) in run(true).into_iter().zip(run(false)).enumerate() {
            close(a, b, &format!("tensor {i}"));
        }
    }

    /// The decoder's first layer, on a 1×1 map (a matrix product natively), with its gradients.
    #[test]
    fn a_native_transposed_conv_on_a_one_by_one_map_equals_burns_op() {
        let device = DeviceSpec::Cpu.autodiff();
        crate::nn::device::manual_seed(12);
        let deconv = ConvTranspose2dConfig::new([16, 6], [5, 5]).with_stride([2, 2]).init(&device);
        let z = Tensor::<4>::random([3, 16, 1, 1], Distribution::Normal(0.0, 1.0), &device);
        let shift = Tensor::<4>::full([3, 6, 5, 5], 0.25, &device);
        let run = |native: bool| {
            let z = z.clone().require_grad();
            let y = if native {
                conv_transpose2d_native(&deconv, z.clone(), Activation::Relu).expect("native on libtorch")
            } else {
                relu(deconv.forward(z.clone()))
            };
            assert_eq!(y.dims(), [3, 6, 5, 5]);
            let out = y.clone().detach().mul_scalar(1.0);
            let g = (y - shift.clone()).powi_scalar(2).sum().backward();
            let bias = deconv.bias.as_ref().unwrap().val().grad(&g).expect("gradient").reshape([1, 1, 1, -1]);
            [out, z.grad(&g).expect("gradient"), deconv.weight.val().grad(&g).expect("gradient"), bias]
        };
        for (i, (a, b)) in run(true).into_iter().zip(run(false)).enumerate() {
            close(a, b, &format!("tensor {i}"));
        }
    }
}
