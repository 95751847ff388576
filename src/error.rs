//! Exit codes and the error type the command line maps them from.
//!
//! Every seam (drive files, scenarios, recordings, …) has its own `thiserror`
//! enum carrying the context a user needs (file, key, line, allowed range). The
//! command line only needs to know which *kind* of failure it was, to pick the
//! exit code of docs/reference.md §2.

use std::fmt;

/// Process exit codes (BSD `sysexits.h` where one fits).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExitCode {
    /// Success.
    Ok = 0,
    /// A runtime failure (I/O error, network, …).
    Runtime = 1,
    /// `status` got replies that are not a live daemon's, or that conflict (issue 13.3).
    Conflict = 3,
    /// `watch` missed alarms it could not get back (issue 13.5).
    Missed = 4,
    /// Bad command-line usage or configuration (EX_USAGE).
    Usage = 64,
    /// Bad input data (EX_DATAERR).
    DataErr = 65,
}

/// Implemented by every seam error so the CLI can choose the exit code.
pub trait Classify {
    /// The exit code this error should end the process with.
    fn exit_code(&self) -> ExitCode;
}

/// An error on its way out of a subcommand: a message and an exit code.
#[derive(Debug)]
pub struct CliError {
    pub code: ExitCode,
    pub message: String,
}

impl CliError {
    pub fn usage(message: impl Into<String>) -> Self {
        Self {
            code: ExitCode::Usage,
            message: message.into(),
        }
    }
    pub fn data(message: impl Into<String>) -> Self {
        Self {
            code: ExitCode::DataErr,
            message: message.into(),
        }
    }
    pub fn runtime(message: impl Into<String>) -> Self {
        Self {
            code: ExitCode::Runtime,
            message: message.into(),
        }
    }
}

impl fmt::Display for CliError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for CliError {}

impl<E: Classify + std::error::Error> From<E> for CliError {
    fn from(e: E) -> Self {
        Self {
            code: e.exit_code(),
            message: e.to_string(),
        }
    }
}
