use burn::prelude::*;
use dtamp::nn::config::UnetConfig;
use dtamp::nn::device::DeviceSpec;
use dtamp::nn::unet::TemporalUnet;
use dtamp::nn::rng::gaussian_like;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
fn main() {
    let unet = UnetConfig { dim: 32, dim_mults: vec![1, 2], kernel: 5, groups: 8, delta_condition: true, condition_dropout: 0.2 };
    let device = DeviceSpec::Cpu.device();
    let u = TemporalUnet::new(&unet, 2, &device);
    let mut r = ChaCha8Rng::seed_from_u64(1);
    for b in [4usize, 16, 64, 128] {
        let x = gaussian_like([b, 8, 2], &device, &mut ChaCha8Rng::seed_from_u64(3));
        let y = u.forward(x.clone(), Tensor::full([b], 10.0, &device), None);
        let y4 = u.forward(x.narrow(0, 0, 4), Tensor::full([4], 10.0, &device), None);
        let d = (y.narrow(0, 0, 4) - y4).abs().max().into_scalar::<f32>();
        println!("b {b}: max diff {d}");
    }
    let _ = gaussian_like([1], &device, &mut r);
}
