//! Training: stages, checkpoints, metrics.

pub mod borrow;
pub mod checkpoint;
pub mod codes;
pub mod metrics;
pub mod pipeline;
pub mod probe;
pub mod record;
pub mod skill_file;
pub mod timing;
