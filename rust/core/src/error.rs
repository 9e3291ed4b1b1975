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

/// `n` zeros, or an error naming `arg` when `n` values do not fit in memory: an infallible
/// allocation of an impossible size aborts the whole process (Python included). The probe
/// reservation is released before the zeroed (lazily mapped) allocation is made.
pub fn zeroed<T: Clone + Default>(n: Option<usize>, arg: &'static str) -> Result<Vec<T>> {
    let too_big = || Error::invalid(arg, "the requested output does not fit in memory");
    let n = n.ok_or_else(too_big)?;
    let mut probe: Vec<T> = Vec::new();
    probe.try_reserve_exact(n).map_err(|_| too_big())?;
    drop(probe);
    Ok(vec![T::default(); n])
}
