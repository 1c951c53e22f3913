//! Errors from loading maps: each names the file and what in it is wrong.

/// A map (TOML, GeoJSON, ROS grid) that cannot be loaded or is invalid:
/// the crate's one user-file error, so a map inside a scenario or a
/// mission file reports the same way as the file around it.
pub type MapError = crate::files::FileError;
