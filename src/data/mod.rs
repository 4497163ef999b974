//! Play data: the HDF5 store, the evaluation pair indexes, dataset statistics and image resampling.

pub mod augment;
pub mod index;
pub mod resize;
pub mod sampler;
pub mod stats;
pub mod store;
