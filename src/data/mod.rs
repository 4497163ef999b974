//! Play data: the HDF5 store, the evaluation pair index and image resampling.

pub mod augment;
pub mod index;
pub mod resize;
pub mod sampler;
pub mod store;
