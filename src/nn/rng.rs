//! Host-side randomness. Every random draw of a loss or a sampler comes from a caller's `Rng`
//! (not the backend's global generator), so a seed fixes the result on any device.

use burn::prelude::*;
use rand::Rng;

/// `len` independent N(0, 1) draws (Box–Muller).
pub fn gaussian_vec(len: usize, rng: &mut impl Rng) -> Vec<f32> {
    let mut out = Vec::with_capacity(len + 1);
    while out.len() < len {
        let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
        let u2: f64 = rng.random::<f64>();
        let r = (-2.0 * u1.ln()).sqrt();
        let th = std::f64::consts::TAU * u2;
        out.push((r * th.cos()) as f32);
        out.push((r * th.sin()) as f32);
    }
    out.truncate(len);
    out
}

/// A tensor of N(0, 1) draws.
pub fn gaussian_like<const D: usize>(shape: [usize; D], device: &Device, rng: &mut impl Rng) -> Tensor<D> {
    let n = shape.iter().product();
    Tensor::from_data(TensorData::new(gaussian_vec(n, rng), shape), device)
}

/// A (B, 1) tensor of Bernoulli(p) draws as 0/1 floats.
pub fn bernoulli_column(b: usize, p: f64, device: &Device, rng: &mut impl Rng) -> Tensor<2> {
    let v: Vec<f32> = (0..b).map(|_| if rng.random::<f64>() < p { 1.0 } else { 0.0 }).collect();
    Tensor::from_data(TensorData::new(v, [b, 1]), device)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn gaussian_draws_have_unit_moments() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let v = gaussian_vec(20_001, &mut rng);
        assert_eq!(v.len(), 20_001);
        let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / v.len() as f64;
        assert!(mean.abs() < 0.03 && (var - 1.0).abs() < 0.05, "mean {mean} var {var}");
    }
}
