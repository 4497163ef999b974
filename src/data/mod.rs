//! Play data: the HDF5 store, the evaluation pair indexes, dataset statistics and image resampling.

pub mod augment;
pub mod batch;
pub mod features;
pub mod index;
pub mod normalize;
pub mod resize;
pub mod sampler;
pub mod stats;
pub mod store;
