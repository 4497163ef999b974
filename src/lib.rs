//! dtamp: DTAMP (Diffused Task-Agnostic Milestone Planner) on a CALVIN-like MuJoCo tabletop.
//!
//! Data flow: `sim` (MuJoCo scene, controller, cameras) → `play` (scripted teleoperator) → `data`
//! (HDF5 store) → `train` → `agent` → `eval`. See README.md.

pub mod agent;
pub mod bench;
pub mod cli;
pub mod config;
pub mod data;
pub mod eval;
pub mod nn;
pub mod play;
pub mod sim;
pub mod train;
pub mod viz;
