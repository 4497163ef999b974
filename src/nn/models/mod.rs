//! The networks: DTAMP's perception, goal encoders, actor, critics and image decoder, and the
//! Play-LMP skill model (recognition and proposal networks, skill decoder, GRUs, the discretised
//! logistic mixture).

pub mod actor;
pub mod critic;
pub mod decoder;
pub mod dml;
pub mod encoder;
pub mod gru;
pub mod lmp;
pub mod mlp;
pub mod perception;
