//! A unidirectional GRU stack with a hand-written backward pass through time (BPTT), as one Burn
//! op ([`torch_op::call_manual`]) on libtorch tensors.
//!
//! (Design notes: docs/design.md, "Module notes", `nn/kernels/gru_bptt.rs`.)

use crate::nn::kernels::gru_layout::{Layout, flatten, theta_sizes};
use crate::nn::kernels::torch_op::{self, Input, ManualBackward};
use burn::nn::Gru;
use burn::prelude::*;
use tch::Tensor as T;

/// What one layer's forward pass keeps for its backward pass (time-major tensors).
struct Saved {
    /// The layer's input (T, B, d).
    input: T,
    /// h_0 … h_T (T + 1, B, H).
    hs: T,
    z: T,
    r: T,
    n: T,
    /// h U_n + c_n (T, B, H).
    hn: T,
    /// [W_z W_r W_n] (d, 3H) and [U_z U_r U_n] (H, 3H).
    wi: T,
    wh: T,
}

/// The stack's weights of one layer as the concatenated matrices and bias vectors.
fn layer_weights(p: &[T], d: i64, h: i64) -> (T, T, T, T) {
    let wi = T::cat(&[p[0].view([d, h]), p[1].view([d, h]), p[2].view([d, h])], 1);
    let wh = T::cat(&[p[3].view([h, h]), p[4].view([h, h]), p[5].view([h, h])], 1);
    (wi, wh, T::cat(&p[6..9], 0), T::cat(&p[9..12], 0))
}

/// Forward over x (B, T, d_in) from h_0 (L, B, H): [outputs (B, T, H) ; h_n (L, B, H)] flattened
/// into one vector, and what the backward pass needs.
fn forward(x: &T, h0: &T, theta: &T, l: Layout) -> (T, Vec<Saved>) {
    let (b, t, h) = (x.size()[0], x.size()[1], l.hidden as i64);
    let pieces = theta.split_with_sizes(theta_sizes(l), 0);
    let mut input = x.transpose(0, 1).contiguous();
    let mut saved = Vec::with_capacity(l.layers);
    let mut finals = Vec::with_capacity(l.layers);
    for layer in 0..l.layers {
        let d = l.input(layer) as i64;
        let (wi, wh, bi, bh) = layer_weights(&pieces[12 * layer..12 * (layer + 1)], d, h);
        let gi = bi.addmm(&input.view([t * b, d]), &wi).view([t, b, 3 * h]);
        let hs = T::empty([t + 1, b, h], (x.kind(), x.device()));
        let [z, r, n, hn] = [0; 4].map(|_| T::empty([t, b, h], (x.kind(), x.device())));
        let mut prev = h0.get(layer as i64);
        hs.get(0).copy_(&prev);
        for s in 0..t {
            let gh = bh.addmm(&prev, &wh);
            let (gi, gh) = (gi.get(s).chunk(3, 1), gh.chunk(3, 1));
            let zs = (&gi[0] + &gh[0]).sigmoid();
            let rs = (&gi[1] + &gh[1]).sigmoid();
            let ns = (&gi[2] + &rs * &gh[2]).tanh();
            let next = &ns + &zs * (&prev - &ns);
            for (buf, v) in [(&z, &zs), (&r, &rs), (&n, &ns), (&hn, &gh[2])] {
                buf.get(s).copy_(v);
            }
            hs.get(s + 1).copy_(&next);
            prev = next;
        }
        finals.push(prev);
        let output = hs.narrow(0, 1, t);
        saved.push(Saved { input, hs, z, r, n, hn, wi, wh });
        input = output;
    }
    let out = input.transpose(0, 1).reshape([-1]);
    (T::cat(&[out, T::stack(&finals, 0).reshape([-1])], 0), saved)
}

/// Gradients of (x, h_0, θ) from the gradient of the flat output.
fn backward(grad: &T, saved: &[Saved], l: Layout, b: i64, t: i64) -> [Option<T>; 3] {
    let h = l.hidden as i64;
    let n_out = b * t * h;
    let mut dy = grad.narrow(0, 0, n_out).view([b, t, h]).transpose(0, 1).contiguous();
    let dhn = grad.narrow(0, n_out, l.layers as i64 * b * h).view([l.layers as i64, b, h]);
    let mut dh0 = Vec::with_capacity(l.layers);
    let mut dtheta: Vec<Vec<T>> = Vec::with_capacity(l.layers);
    for (layer, sv) in saved.iter().enumerate().rev() {
        let d = l.input(layer) as i64;
        let [dgi, dgh] = [0; 2].map(|_| T::empty([t, b, 3 * h], (grad.kind(), grad.device())));
        let wh_t = sv.wh.tr();
        let mut dh = dhn.get(layer as i64).copy();
        for s in (0..t).rev() {
            dh += dy.get(s);
            let (z, r, n, hn, prev) = (sv.z.get(s), sv.r.get(s), sv.n.get(s), sv.hn.get(s), sv.hs.get(s));
            let one_minus_z = 1.0 - &z;
            let dn = &dh * &one_minus_z * (1.0 - &n * &n);
            let dz = &dh * (&prev - &n) * &z * one_minus_z;
            let dr = &dn * &hn * &r * (1.0 - &r);
            let (gi, gh) = (dgi.get(s), dgh.get(s));
            for (j, v) in [&dz, &dr, &dn].into_iter().enumerate() {
                gi.narrow(1, j as i64 * h, h).copy_(v);
            }
            gh.narrow(1, 0, 2 * h).copy_(&gi.narrow(1, 0, 2 * h));
            gh.narrow(1, 2 * h, h).copy_(&(&dn * &r));
            dh = &dh * &z + gh.matmul(&wh_t);
        }
        dh0.push(dh);
        let (gi, gh) = (dgi.view([t * b, 3 * h]), dgh.view([t * b, 3 * h]));
        let dwi = sv.input.view([t * b, d]).tr().matmul(&gi);
        let dwh = sv.hs.narrow(0, 0, t).reshape([t * b, h]).tr().matmul(&gh);
        let mut parts = Vec::with_capacity(12);
        for w in [&dwi, &dwh] {
            parts.extend(w.chunk(3, 1).into_iter().map(|c| c.contiguous().view([-1])));
        }
        for g in [&gi, &gh] {
            parts.extend(g.sum_dim_intlist([0i64].as_slice(), false, g.kind()).chunk(3, 0));
        }
        dtheta.push(parts);
        dy = gi.matmul(&sv.wi.tr()).view([t, b, d]);
    }
    dh0.reverse();
    dtheta.reverse();
    let dtheta: Vec<T> = dtheta.into_iter().flatten().collect();
    [Some(dy.transpose(0, 1).contiguous()), Some(T::stack(&dh0, 0)), Some(T::cat(&dtheta, 0))]
}

/// The unidirectional stack `grus` (layer order) over x (B, T, d_in) from h_0 (L, B, H):
/// (outputs of the last layer (B, T, H), h_n (L, B, H)), with the hand-written backward pass.
/// `None` when the tensors do not live on libtorch.
pub fn stacked_gru_bptt(grus: &[&Gru], x: Tensor<3>, h0: Tensor<3>) -> Option<(Tensor<3>, Tensor<3>)> {
    let [b, t, d_in] = x.dims();
    let hidden = grus.first()?.d_hidden;
    let l = Layout { d_in, hidden, layers: grus.len(), bidirectional: false };
    let theta = flatten(grus);
    let flat: Tensor<1> = torch_op::call_manual([Input::new(x), Input::new(h0), Input::new(theta)], |v, train| {
        let (out, saved) = forward(&v[0], &v[1], &v[2], l);
        let back: Option<ManualBackward<3>> = train.then(|| {
            let (b, t) = (b as i64, t as i64);
            Box::new(move |g: &T| backward(g, &saved, l, b, t)) as ManualBackward<3>
        });
        (out, back)
    })?;
    let n_out = b * t * hidden;
    let out = flat.clone().narrow(0, 0, n_out).reshape([b, t, hidden]);
    let hn = flat.narrow(0, n_out, l.layers * b * hidden).reshape([l.layers, b, hidden]);
    Some((out, hn))
}
