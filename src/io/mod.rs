//! Files: the TOML run configuration of the CLI and numpy-readable field output.

pub mod config;
pub mod npy;
