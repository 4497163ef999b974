//! dtamp: DTAMP (Diffused Task-Agnostic Milestone Planner) on a CALVIN-like MuJoCo tabletop.
//!
//! Data flow: `sim` (MuJoCo scene, controller, cameras) → `play` (scripted teleoperator) → `data`
//! (HDF5 store) → `train` → `agent` → `eval`; `nn` holds the networks, `util` the file and progress
//! helpers every layer reports through. The command line lives in the binary (`src/cmd/`), which the
//! library never imports. See docs/design.md.

pub mod agent;
pub mod bench;
pub mod config;
pub mod data;
pub mod eval;
pub mod nn;
pub mod play;
pub mod run;
pub mod sim;
pub mod train;
pub mod util;
pub mod viz;
