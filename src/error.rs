//! The one error type of the crate.
//!
//! Every fallible call returns [`Result`]. The C ABI maps [`Error::code`] to a status code and the
//! Python bindings map the same variants to one exception tree; neither adds its own errors.

use std::fmt;

/// Everything that can go wrong in fluctlb.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A parameter outside its valid range. `name` is the user-facing key (e.g. `viscosity`),
    /// `value` what was given and `valid` the range or set that is accepted.
    #[error("invalid parameter {name} = {value}: {valid}")]
    InvalidParameter {
        name: String,
        value: String,
        valid: String,
    },
    /// The simulation went unstable (non-finite or negative density, supersonic flow).
    #[error("simulation unstable at {reason}")]
    Unstable { step: u64, reason: String },
    /// A configuration file could not be read or parsed.
    #[error("configuration error: {0}")]
    Config(String),
    /// File output failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    /// A bug in fluctlb caught at a language boundary (a panic); the message says where.
    #[error("internal error (please report): {0}")]
    Internal(String),
}

/// A float that `Display` spelled out in hundreds of digits (1e308, 1e-300) in exponent form;
/// every other text (integers up to u64, names) unchanged.
fn short_number(text: String) -> String {
    match text.parse::<f64>() {
        Ok(v) if text.len() > 24 => format!("{v:e}"),
        _ => text,
    }
}

/// Shorthand for `std::result::Result<T, fluctlb::Error>`.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Build an [`Error::InvalidParameter`] from anything printable.
    pub fn param(
        name: impl Into<String>,
        value: impl fmt::Display,
        valid: impl Into<String>,
    ) -> Self {
        Error::InvalidParameter {
            name: name.into(),
            value: short_number(value.to_string()),
            valid: valid.into(),
        }
    }

    /// Stable numeric code of the variant (0 is reserved for success), for the C ABI.
    pub fn code(&self) -> i32 {
        match self {
            Error::InvalidParameter { .. } => 1,
            Error::Unstable { .. } => 2,
            Error::Config(_) => 3,
            Error::Io { .. } => 4,
            Error::Internal(_) => 5,
        }
    }

    /// Prefix the parameter name with a section (e.g. `fluid.` in a config file).
    pub fn in_section(self, section: &str) -> Self {
        match self {
            Error::InvalidParameter { name, value, valid } => Error::InvalidParameter {
                name: format!("{section}.{name}"),
                value,
                valid,
            },
            other => other,
        }
    }
}
