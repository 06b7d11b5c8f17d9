//! Files: the TOML run configuration of the CLI, numpy-readable field output, and run states
//! (checkpoints).

pub mod config;
pub mod npy;
pub mod state;
