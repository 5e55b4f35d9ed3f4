//! Errors of the library. Each says where the problem is and, when it can, what to do.

use std::fmt;

/// Where in an input file a problem is: 1-based line, and the column if known.
#[derive(Debug, Clone, PartialEq)]
pub struct Location {
    pub path: String,
    pub line: u64,
    /// 1-based field index and its header name.
    pub column: Option<(usize, String)>,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.path, self.line)?;
        match &self.column {
            // A column without a name: an unnamed one, or the header's own.
            Some((i, name)) if name.is_empty() => write!(f, ":{i}")?,
            Some((i, name)) => write!(f, ":{i} (column `{name}`)")?,
            None => {}
        }
        Ok(())
    }
}

#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// A data file that cannot be read as tamcal data.
    #[error("{location}: {message}")]
    Input { location: Location, message: String },
    /// A model file that cannot be used.
    #[error("{path}: {message}")]
    Model { path: String, message: String },
    /// Options that do not make sense together or are out of range (exit code 2).
    #[error("{0}")]
    Usage(String),
    /// Data that cannot support the requested fit, with what to do about it.
    #[error("{0}")]
    Unsupported(String),
    #[error("Gaussian process: {0}")]
    Gp(#[from] gp::GpError),
}

impl Error {
    pub fn input(
        path: &str,
        line: u64,
        column: Option<(usize, &str)>,
        message: impl Into<String>,
    ) -> Self {
        Error::Input {
            location: Location {
                path: path.to_string(),
                line,
                column: column.map(|(i, n)| (i, n.to_string())),
            },
            message: message.into(),
        }
    }

    pub fn io(path: &str, source: std::io::Error) -> Self {
        Error::Io {
            path: path.to_string(),
            source,
        }
    }

    /// Whether this is a write to a pipe whose reader has gone (`tamcal … | head`): the
    /// reader wanted no more, so the CLI stops quietly, as ripgrep and coreutils do.
    pub fn is_broken_pipe(&self) -> bool {
        matches!(self, Error::Io { source, .. } if source.kind() == std::io::ErrorKind::BrokenPipe)
    }

    /// 2 for bad usage, 1 for everything else (bad data, unusable models, I/O).
    pub fn exit_code(&self) -> i32 {
        match self {
            Error::Usage(_) => 2,
            _ => 1,
        }
    }
}

pub type Result<T, E = Error> = std::result::Result<T, E>;
