//! Benchmarks printed as tables: the simulator and collection (`sim`), the neural modules beside
//! plain PyTorch at equal configuration (`nn`).

pub mod nn;
pub mod sim;
