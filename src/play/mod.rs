//! Scripted teleoperation ("play"): a symbolic view of the scene, the operator's hand (`teleop`:
//! smooth, noisy, proportional motions), a skill per CALVIN task that drives the arm only through
//! `Env::step` with the same 7-d relative actions a learner outputs, the measurement of each skill's
//! success, collection, and which skill windows start evaluation pairs.

pub mod chooser;
pub mod collect;
pub mod manifest;
pub mod measure;
pub mod motion;
pub mod pair_starts;
pub mod skills;
pub mod symbolic;
pub mod teleop;
