//! The simulator: MuJoCo scene, robot control, cameras and state snapshots. Knows nothing of ML.

pub mod config;
pub mod env;
pub mod math;
pub mod noise;
pub mod pool;
pub mod render;
pub mod robot;
pub mod scene;
pub mod state;
pub mod tasks;

pub use config::{RenderConfig, SimConfig};
pub use env::{Env, Images, SimError};
pub use render::Camera;
pub use scene::{Block, Part, Scene, TableLink};
pub use state::SimState;
