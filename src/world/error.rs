//! Errors from loading maps: each names the file and what in it is wrong.

use std::path::{Path, PathBuf};

/// A map (TOML, GeoJSON, ROS grid) that cannot be loaded or is invalid.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The file cannot be read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A TOML syntax error or a bad key or value.
    #[error("{}:{line}:{column}: {message}", path.display())]
    Toml {
        /// The file.
        path: PathBuf,
        /// 1-based line of the offending key or value.
        line: usize,
        /// 1-based column.
        column: usize,
        /// What is wrong (the TOML parser's message).
        message: String,
    },
    /// A well-formed file whose content is unusable (a self-intersecting
    /// polygon, a negative radius, a GeoJSON Point, a grid image of the
    /// wrong size...). `what` names the place: `obstacles[3] (polygon)`,
    /// `feature 5 (Point)`, `image`.
    #[error("{}: {what}: {reason}", path.display())]
    Invalid {
        /// The file (or the config file holding an inline map).
        path: PathBuf,
        /// Which key, obstacle or feature.
        what: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl MapError {
    /// An [`MapError::Invalid`] for `path`.
    pub fn invalid(path: &Path, what: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { path: path.to_path_buf(), what: what.into(), reason: reason.into() }
    }

    /// Wraps a `toml` error with the file's path and the line and column of
    /// the span it reports (computed from `source`, the file's text).
    pub fn from_toml(path: &Path, source: &str, err: &toml::de::Error) -> Self {
        let (line, column) = match err.span() {
            Some(span) => line_col(source, span.start),
            None => (0, 0),
        };
        Self::Toml { path: path.to_path_buf(), line, column, message: err.message().trim().to_string() }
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
