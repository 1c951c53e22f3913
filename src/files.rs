//! The error of a file a user writes (a map, a scenario, a mission file):
//! one type, so every loader names the file, the line and the key the same
//! way, and a user reads one shape of message whatever they got wrong.

use std::path::{Path, PathBuf};

/// A user's file that cannot be used, naming the file and, where known, the
/// line and the key at fault.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file cannot be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A TOML syntax error, an unknown key or a value of the wrong type.
    #[error("{}:{line}:{column}: {message}", path.display())]
    Toml {
        /// The file.
        path: PathBuf,
        /// 1-based line (0 when the parser gave no place).
        line: usize,
        /// 1-based column (0 when unknown).
        column: usize,
        /// The parser's message (it names the key).
        message: String,
    },
    /// A well-formed value that is unusable: a duplicate sysid, a negative
    /// step, a self-intersecting polygon, a GeoJSON Point, a grid image of
    /// the wrong size...
    #[error("{}: {key}: {reason}", at(path, *line))]
    Invalid {
        /// The file (or the file holding an inline table).
        path: PathBuf,
        /// 1-based line of the key (0 when unknown).
        line: usize,
        /// What is at fault: a key (`vehicles[2].sysid`), an obstacle
        /// (`obstacles[3] (polygon)`), a feature (`feature 5 (Point)`).
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl FileError {
    /// Reads a whole file as text.
    pub fn read(path: &Path) -> Result<String, FileError> {
        std::fs::read_to_string(path).map_err(|source| FileError::Io { path: path.to_path_buf(), source })
    }

    /// An [`FileError::Invalid`] at no particular line.
    pub fn invalid(path: &Path, key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::invalid_at(path, 0, key, reason)
    }

    /// An [`FileError::Invalid`] at 1-based `line` (0 when unknown).
    pub fn invalid_at(path: &Path, line: usize, key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { path: path.to_path_buf(), line, key: key.into(), reason: reason.into() }
    }

    /// Wraps a `toml` error with the file's path and the line and column of
    /// the span it reports (computed from `text`, the file's content).
    pub fn from_toml(path: &Path, text: &str, err: &toml::de::Error) -> Self {
        let (line, column) = err.span().map_or((0, 0), |span| line_col(text, span.start));
        Self::Toml { path: path.to_path_buf(), line, column, message: err.message().trim().to_string() }
    }
}

/// `path:line`, or just `path` when the line is unknown (0).
fn at(path: &Path, line: usize) -> String {
    if line > 0 {
        format!("{}:{line}", path.display())
    } else {
        path.display().to_string()
    }
}

/// 1-based line and column of byte `offset` in `text`.
pub fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// Parses a name as the files spell it (`ardupilot`, `px4`, `manual`, ...):
/// the command line takes the same words as the files, through the types'
/// own serde names, so a domain type needs no command-line derive.
pub fn parse_name<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, String> {
    use serde::de::IntoDeserializer;
    T::deserialize(s.into_deserializer()).map_err(|e: serde::de::value::Error| e.to_string())
}
