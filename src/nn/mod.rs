//! Neural modules of DTAMP and Play-LMP in Burn 0.22 (libtorch backend, device chosen at run time).
//! Nothing here knows about MuJoCo: inputs are tensors (see [`models::perception::Obs`]). Notation
//! follows the paper: s a state, g_k = [g^a_k ; g^c_k] a milestone (D = 2d, each half unit-norm), Δ
//! the interval between milestones, δ the reach threshold, τ_lim the per-milestone timeout, ε_θ the
//! U-Net, n a diffusion step, ᾱ_n the cumulative noise schedule.
//!
//! [`config`] (TOML), [`models`] (the networks), [`diffusion`] (schedule, samplers, U-Net, planner),
//! [`dtamp`] (the unified loss and the encode / plan / act API), [`kernels`] (libtorch fast paths,
//! fused Adam), [`trainer`], [`grads`], [`rng`], [`device`]. The API, the paper ↔ code switches and
//! the deviations from the reference are in docs/design.md ("The `nn` API and its switches").

pub mod config;
pub mod device;
pub mod diffusion;
pub mod dtamp;
pub mod ema;
pub mod grads;
pub mod kernels;
pub mod models;
pub mod rng;
pub mod trainer;

pub use config::NnConfig;
pub use dtamp::{Dtamp, DtampBatch};
pub use models::lmp::{Lmp, LmpBatch};
pub use models::perception::Obs;
