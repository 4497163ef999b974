//! Scripted teleoperation: motion primitives that drive the arm only through `Env::step` with the
//! same 7-d relative actions a learner outputs.

pub mod motion;
