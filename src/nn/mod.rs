//! Neural modules of DTAMP and Play-LMP in Burn 0.22 (libtorch backend, device chosen at run time).
//!
//! Notation follows the paper: s a state (image or state vector), g_k = [g^a_k ; g^c_k] a milestone
//! (D = 2d, each half unit-norm), Δ the interval between milestones, δ the reach threshold, τ_lim the
//! per-milestone timeout, ε_θ the U-Net, n a diffusion step, ᾱ_n the cumulative noise schedule.
//! Nothing here knows about MuJoCo: inputs are tensors (see [`perception::Obs`]).
//!
//! - [`config`]: TOML configs (`configs/nn/{paper,cpu,tiny}.toml`).
//! - [`perception`], [`mlp`], [`encoder`], [`actor`], [`critic`], [`decoder`]: DTAMP's networks.
//! - [`unet`], [`diffusion`], [`planner`]: the latent diffusion milestone planner.
//! - [`dtamp`]: the unified DTAMP loss and the encode / plan / act API.
//! - [`gru`], [`dml`], [`lmp`]: the Play-LMP skill model.
//! - [`torch_op`]: a libtorch computation as one Burn (autodiff) op; [`torch_gru`] (the native GRU)
//!   and the U-Net's blocks ([`unet`]) use it, as do [`native_conv`]'s conv layers (speed).
//! - [`adam`]: Adam in one pass over memory per parameter (speed; equals Burn's Adam).
//! - [`trainer`], [`grads`], [`rng`], [`device`], [`bench`]: plumbing.
//!
//! # Set-up
//! `bash tools/setup_torch.sh` installs libtorch (the PyPI `torch==2.9.0` wheel) into
//! `.native/venv`; `.cargo/config.toml` points torch-sys at it and `build.rs` adds its `lib/` to the
//! rpath, so `cargo build` needs no environment variable. The same build runs on CUDA
//! (`DeviceSpec::Cuda`, `--device cuda:N`) where a GPU exists.
//!
//! # Using the API
//! - Training: `dtamp_trainer(Dtamp::new(&cfg, &DeviceSpec::Cpu.autodiff()))`, then
//!   `trainer.step(&DtampBatch, &mut rng)` per update (the first `dtamp.warmup_updates` are BC-only);
//!   `lmp_trainer(Lmp::new(..), eps)` likewise with [`LmpBatch`]. Save with `Module::save_file`
//!   and `Trainer::save_optimizer`; load with `Module::load_file` and `Trainer::load_optimizer`.
//! - Inference: take `model.valid()` (no autodiff), then `encode` (s → g), `plan(g_0, g_goal)` →
//!   milestones g_1..g_{H−1} (DDPM, DDIM-k or eq. 10; optional Δ guidance), `control` (g(s) and
//!   the skill z = π(s, g^a) in one pass), `Lmp::skill_mean` (skill labelling) and
//!   `SkillDecoder::step` (one action per control step, carrying the GRU state).
//! - All randomness (noise, dropout of the Δ condition, negatives) comes from the caller's `Rng`.
//!   Weight initialisation uses libtorch's generator (`Device::seed`).
//!
//! # Paper ↔ code switches (reference §7); the code's behaviour is the default
//! | difference | key | default (code) | alternative |
//! |---|---|---|---|
//! | critic negatives | `dtamp.negatives` | `nearest` in-batch code | `shuffled` (D4RL code; ≈ paper's uniform s⁻) |
//! | reverse process | `planner.sampler` | `ddpm` | `paper_eq10`; `ddim` (ours) |
//! | sampling temperature | `planner.noise_scale` | 0.5 | 1.0 (textbook) |
//! | Δ guidance (eq. 13) | `unet.delta_condition`, `planner.guidance` | off | on, β = 0.5, Δ_target = 0.5 Δ_max |
//! | critic heads | `critic.n_critics` | 4 | 5 (paper) |
//! | DML bins | `lmp.num_classes` | 10 | 256 (TACO-RL) |
//! | N, lr, λ̃, grad clip | `diffusion.steps`, `dtamp.lr`, `dtamp.rl_coeff`, `dtamp.grad_clip` | per config | |
//!
//! `cpu.toml` departs from the code defaults where it helps short CPU runs, and says so: Δ
//! conditioning on (so guidance can be switched on at planning time) and `planner.clip_x0 = 1`.
//!
//! # Deviations from the reference
//! - The encoders' unused stochastic variant (`kl_coeff > 0`) is not ported.
//! - GRU sequences run through libtorch's native `at::gru` as one custom Burn autodiff node
//!   ([`torch_gru`]; its backward is libtorch's autograd), single steps through our own loop
//!   ([`gru::gru_sequence`]) on the parameters of Burn's `Gru`; unit tests check the loop against
//!   `Gru::forward` and the native path against the loop, gradients included.
//! - GRU weights start U(±1/√h) as in PyTorch; linear and conv layers use Burn's default
//!   Kaiming-uniform with bound 1/√fan_in, PyTorch's default distribution (not its draws).
//! - Perceptions are evaluated once per frame and shared by the losses (the code runs them twice on
//!   the same frames; identical values since there is no dropout or batch norm).
//!
//! # Performance notes (2-core CPU)
//! - libtorch's OpenMP threads must not spin on a shared machine: `.cargo/config.toml` sets
//!   `OMP_WAIT_POLICY=PASSIVE` for `cargo run`/`cargo test` (set it yourself for a bare binary);
//!   with spinning, 2 threads ran up to 20× slower whenever another process was busy. The tests use
//!   one libtorch thread ([`device::set_cpu_threads`]).
//! - Sampling without x̂_0 clipping is fragile for an under-trained ε_θ: the cosine schedule's
//!   β_{N−1} = 0.999 multiplies ε̂ errors by 1/√α_{N−1} ≈ 32 in the first reverse step.

pub mod actor;
pub mod adam;
pub mod bench;
pub mod config;
pub mod critic;
pub mod decoder;
pub mod device;
pub mod diffusion;
pub mod dml;
pub mod dtamp;
pub mod encoder;
pub mod grads;
pub mod gru;
pub mod gru_bptt;
pub mod lmp;
pub mod mlp;
pub mod native_conv;
pub mod perception;
pub mod planner;
pub mod rng;
pub mod torch_gru;
pub mod torch_op;
pub mod trainer;
pub mod unet;

pub use config::NnConfig;
pub use dtamp::{Dtamp, DtampBatch};
pub use lmp::{Lmp, LmpBatch};
pub use perception::Obs;
