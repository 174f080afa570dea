//! The command line's error type: every command returns a [`CliResult`], and `main` turns a
//! [`CliError`] into the exit code DESIGN §5 promises (2 for bad input, 1 for a run that
//! failed). It lives apart from the commands so that each of them, and nothing outside
//! `app/`, needs only this.

use crate::flight::PrepareError;
use crate::mission::MissionError;
use std::process::ExitCode;

/// An error with the exit code it maps to: 2 for bad input, 1 for a failed run.
#[derive(Debug)]
pub enum CliError {
    BadInput(anyhow::Error),
    Failed(anyhow::Error),
}

/// What a command returns: its exit code, or the error that sets it.
pub type CliResult = Result<ExitCode, CliError>;

impl CliError {
    /// Bad input with this message (exit 2).
    pub fn bad(msg: impl std::fmt::Display) -> Self {
        CliError::BadInput(anyhow::anyhow!("{msg}"))
    }

    /// A failed run with this message (exit 1).
    pub fn failed(msg: impl std::fmt::Display) -> Self {
        CliError::Failed(anyhow::anyhow!("{msg}"))
    }

    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::BadInput(_) => 2,
            CliError::Failed(_) => 1,
        }
    }
}

impl std::fmt::Display for CliError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CliError::BadInput(e) | CliError::Failed(e) => {
                if f.alternate() {
                    write!(f, "{e:#}")
                } else {
                    write!(f, "{e}")
                }
            }
        }
    }
}

impl From<MissionError> for CliError {
    fn from(e: MissionError) -> Self {
        CliError::BadInput(e.into())
    }
}

impl From<PrepareError> for CliError {
    fn from(e: PrepareError) -> Self {
        CliError::BadInput(e.into())
    }
}
