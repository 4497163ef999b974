//! Play data: the HDF5 store, the evaluation pair index and image resampling.

pub mod index;
pub mod resize;
pub mod store;
