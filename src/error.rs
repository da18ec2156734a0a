//! The crate's error type: every failure a user can cause or meet is a value, never a panic.

use std::fmt;
use std::path::PathBuf;

#[derive(Debug)]
pub enum Error {
    /// No GPU adapter could be found or opened.
    NoAdapter(String),
    /// The GPU reported a validation, out-of-memory or internal error.
    Gpu(String),
    /// A file could not be read or written.
    Io { path: PathBuf, source: std::io::Error },
    /// Input that does not make sense (bad flag, bad shape, bad file content).
    Invalid(String),
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub fn invalid(msg: impl Into<String>) -> Self {
        Error::Invalid(msg.into())
    }
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io { path: path.into(), source }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NoAdapter(msg) => write!(f, "no GPU adapter: {msg}"),
            Error::Gpu(msg) => write!(f, "GPU error: {msg}"),
            Error::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Error::Invalid(msg) => f.write_str(msg),
        }
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Error::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}
