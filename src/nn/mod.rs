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
//! - [`trainer`], [`grads`], [`rng`], [`device`], [`bench`]: plumbing.

pub mod actor;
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
pub mod lmp;
pub mod mlp;
pub mod perception;
pub mod planner;
pub mod rng;
pub mod trainer;
pub mod unet;

pub use config::NnConfig;
pub use dtamp::{Dtamp, DtampBatch};
pub use lmp::{Lmp, LmpBatch};
pub use perception::Obs;
