//! Errors of the core: every one names the argument at fault.
use std::fmt;

/// An error raised by the core.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// An argument has the wrong shape or content; `arg` names it.
    InvalidArgument { arg: &'static str, msg: String },
    /// The caller's interrupt check asked the computation to stop.
    Interrupted,
}

impl Error {
    pub fn invalid(arg: &'static str, msg: impl Into<String>) -> Self {
        Error::InvalidArgument {
            arg,
            msg: msg.into(),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::InvalidArgument { arg, msg } => write!(f, "{arg}: {msg}"),
            Error::Interrupted => write!(f, "interrupted"),
        }
    }
}

impl std::error::Error for Error {}

pub type Result<T> = std::result::Result<T, Error>;
