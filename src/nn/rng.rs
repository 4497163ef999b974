//! Host-side randomness. Every random draw of a loss or a sampler comes from a caller's `Rng`
//! (not the backend's global generator), so a seed fixes the result on any device.

use burn::prelude::*;
use rand::{Rng, RngCore};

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

/// Where a sampler's random draws come from: one generator for the whole batch (training, probes,
/// benchmarks), or one per batch row (an evaluation: each rollout draws from its own generator, so
/// its draws do not depend on which rollouts share its batch, and an interrupted evaluation resumes
/// with the draws an uninterrupted one makes).
pub enum Noise<'a> {
    Shared(&'a mut dyn RngCore),
    PerRow(Vec<&'a mut rand_chacha::ChaCha8Rng>),
}

impl Noise<'_> {
    /// `rows × per_row` values in row-major order; `draw(n, rng)` makes n of them from one generator.
    fn values(&mut self, rows: usize, per_row: usize, draw: impl Fn(usize, &mut dyn RngCore) -> Vec<f32>) -> Vec<f32> {
        match self {
            Noise::Shared(rng) => draw(rows * per_row, &mut **rng),
            Noise::PerRow(rngs) => {
                assert_eq!(rngs.len(), rows, "one generator per batch row");
                rngs.iter_mut().flat_map(|r| draw(per_row, &mut **r)).collect()
            }
        }
    }

    /// A tensor of N(0, 1) draws (rows along the first dimension).
    pub fn gaussian<const D: usize>(&mut self, shape: [usize; D], device: &Device) -> Tensor<D> {
        let v = self.values(shape[0], shape[1..].iter().product(), |n, mut rng| gaussian_vec(n, &mut rng));
        Tensor::from_data(TensorData::new(v, shape), device)
    }

    /// A tensor of U(lo, hi) draws (rows along the first dimension).
    pub fn uniform<const D: usize>(&mut self, shape: [usize; D], lo: f32, hi: f32, device: &Device) -> Tensor<D> {
        let v = self
            .values(shape[0], shape[1..].iter().product(), |n, rng| (0..n).map(|_| rng.random_range(lo..hi)).collect());
        Tensor::from_data(TensorData::new(v, shape), device)
    }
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

    #[test]
    fn per_row_noise_depends_only_on_each_rows_generator() {
        let dev = Device::default();
        let gens = |seeds: &[u64]| -> Vec<rand_chacha::ChaCha8Rng> {
            seeds.iter().map(|&s| rand_chacha::ChaCha8Rng::seed_from_u64(s)).collect()
        };
        let rows = |t: Tensor<3>| -> Vec<Vec<f32>> {
            t.into_data().try_to_vec::<f32>().unwrap().chunks(6).map(<[f32]>::to_vec).collect()
        };
        // Row 1 of a batch equals the same generator's row alone, whatever shares its batch.
        let both = rows(Noise::PerRow(gens(&[4, 9]).iter_mut().collect()).gaussian([2, 2, 3], &dev));
        let alone = rows(Noise::PerRow(gens(&[9]).iter_mut().collect()).gaussian([1, 2, 3], &dev));
        assert_eq!(both[1], alone[0]);
        assert_ne!(both[0], both[1]);
        let u = Noise::PerRow(gens(&[4, 9]).iter_mut().collect())
            .uniform([2, 5], 0.25, 0.5, &dev)
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(u.iter().all(|&x| (0.25..0.5).contains(&x)), "{u:?}");
        // A shared generator draws the whole batch in order, as gaussian_like does.
        let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let shared = Noise::Shared(&mut a).gaussian([2, 2, 3], &dev).into_data().try_to_vec::<f32>().unwrap();
        assert_eq!(shared, gaussian_like([2, 2, 3], &dev, &mut b).into_data().try_to_vec::<f32>().unwrap());
    }
}
