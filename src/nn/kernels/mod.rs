//! Speed: libtorch computations as single Burn ops (`torch_op`), whole GRU stacks natively
//! (`torch_gru`) or with a hand-written backward through time (`gru_bptt`, sharing the weight
//! layout of `gru_layout`), GEMM-form convolutions (`native_conv`) and the fused Adam (`adam`).
//! Each is checked against Burn's own ops in its unit tests and kept only while it is faster.

pub mod adam;
pub mod gru_bptt;
pub mod gru_layout;
pub mod native_conv;
pub mod torch_gru;
pub mod torch_op;
