//! Errors of the command line, each with its exit status.

use std::fmt::Display;
use std::path::Path;
use volstream_format::FormatError;

/// A failed command: a one-line message and an exit status (1 or 2).
#[derive(Debug)]
pub struct Failure {
    code: u8,
    message: String,
    broken_pipe: bool,
}

impl Failure {
    /// Bad usage or a bad input file (exit 2).
    pub fn usage(message: impl Display) -> Self {
        Self {
            code: 2,
            message: message.to_string(),
            broken_pipe: false,
        }
    }
    /// An I/O or runtime failure (exit 1).
    pub fn runtime(message: impl Display) -> Self {
        Self {
            code: 1,
            message: message.to_string(),
            broken_pipe: false,
        }
    }
    /// A format error about `path`, with the status its category implies.
    pub fn format(path: &Path, err: FormatError) -> Self {
        let broken_pipe =
            matches!(&err, FormatError::Io(e) if e.kind() == std::io::ErrorKind::BrokenPipe);
        let code = if err.is_bad_input() { 2 } else { 1 };
        Self {
            code,
            message: format!("{}: {}", path.display(), one_line(&err.to_string())),
            broken_pipe,
        }
    }
    /// Writing to standard output failed (a closed pipe is not reported).
    pub fn stdout(err: std::io::Error) -> Self {
        Self {
            code: 1,
            message: format!("cannot write to standard output: {err}"),
            broken_pipe: err.kind() == std::io::ErrorKind::BrokenPipe,
        }
    }
    /// Exit status.
    pub fn code(&self) -> u8 {
        self.code
    }
    /// The message.
    pub fn message(&self) -> &str {
        &self.message
    }
    /// Writing to a closed pipe (`volstream info x | head`) is not a failure.
    pub fn is_broken_pipe(&self) -> bool {
        self.broken_pipe
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Attaches a path to format errors.
pub trait WithPath<T> {
    /// Maps the error into a [`Failure`] naming `path`.
    fn at(self, path: &Path) -> Result<T, Failure>;
}

impl<T> WithPath<T> for Result<T, FormatError> {
    fn at(self, path: &Path) -> Result<T, Failure> {
        self.map_err(|e| Failure::format(path, e))
    }
}
