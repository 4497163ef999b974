//! Scripted teleoperation ("play"): a symbolic view of the scene, a skill per CALVIN task that
//! drives the arm only through `Env::step` with the same 7-d relative actions a learner outputs, and
//! the measurement of each skill's success.

pub mod collect;
pub mod measure;
pub mod motion;
pub mod skills;
pub mod symbolic;
