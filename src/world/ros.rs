//! ROS `map_server` occupancy maps: a `.yaml` description plus a `.pgm` or
//! `.png` image.
//!
//! Frame convention: a ROS map frame has image columns along +x and image
//! rows, bottom to top, along +y. We read ROS x as **east** and ROS y as
//! **north** (the ROS REP 103 ENU convention), so a map cell at ROS
//! (x, y) is at mission (north, east) = (y, x). `origin: [x, y, yaw]` is the
//! ROS pose of the lower-left pixel's corner; `yaw` must be 0 (a rotated map
//! is rejected rather than silently misplaced).
//!
//! Occupancy follows map_server's `trinary` mode: with `p = (255 - v) / 255`
//! (or `v / 255` when `negate: 1`), a pixel is occupied when
//! `p > occupied_thresh`, free when `p < free_thresh`, unknown otherwise;
//! unknown counts as free unless the caller asks otherwise.

use super::error::MapError;
use super::grid::OccupancyRaster;
use crate::frame::Vec2;
use std::path::{Path, PathBuf};

/// The fields of a map_server `.yaml` that we use.
#[derive(Debug, Clone, PartialEq)]
pub struct RosMapYaml {
    /// The image, resolved against the yaml's folder.
    pub image: PathBuf,
    /// Metres per pixel.
    pub resolution_m: f64,
    /// ROS (x, y, yaw) of the lower-left pixel corner.
    pub origin: [f64; 3],
    /// Inverts the image's meaning (white = occupied).
    pub negate: bool,
    /// Occupied above this probability.
    pub occupied_thresh: f64,
    /// Free below this probability.
    pub free_thresh: f64,
    /// Optional expected size (a non-standard key some tools write): checked
    /// against the image.
    pub width: Option<u32>,
    /// Optional expected height in pixels.
    pub height: Option<u32>,
}

fn parse_scalar(path: &Path, key: &str, line: usize, v: &str) -> Result<f64, MapError> {
    v.parse::<f64>()
        .ok()
        .filter(|x| x.is_finite())
        .ok_or_else(|| MapError::invalid_at(path, line, key, format!("expected a number, got `{v}`")))
}

/// `origin: [x, y, yaw]`.
fn parse_origin(path: &Path, line: usize, value: &str) -> Result<[f64; 3], MapError> {
    let inner = value.strip_prefix('[').and_then(|v| v.strip_suffix(']')).ok_or_else(|| {
        MapError::invalid_at(path, line, "origin", format!("expected [x, y, yaw], got `{value}`"))
    })?;
    let nums = inner
        .split(',')
        .map(|s| parse_scalar(path, "origin", line, s.trim()))
        .collect::<Result<Vec<f64>, _>>()?;
    match nums[..] {
        [x, y, yaw] => Ok([x, y, yaw]),
        _ => Err(MapError::invalid_at(
            path,
            line,
            "origin",
            format!("expected 3 numbers [x, y, yaw], got {}", nums.len()),
        )),
    }
}

/// A yaml flag: 0/1 or true/false.
fn parse_bool(path: &Path, line: usize, key: &str, value: &str) -> Result<bool, MapError> {
    match value {
        "0" | "false" | "False" => Ok(false),
        "1" | "true" | "True" => Ok(true),
        _ => Err(MapError::invalid_at(path, line, key, format!("expected 0 or 1, got `{value}`"))),
    }
}

/// Parses a map_server yaml. It is a flat `key: value` file; we read it by
/// hand (numbers, strings and one flow list) rather than pull in a YAML
/// library.
pub fn parse_yaml(path: &Path, text: &str) -> Result<RosMapYaml, MapError> {
    let mut image = None;
    let mut resolution = None;
    let mut origin = None;
    let (mut negate, mut occ, mut free) = (false, 0.65, 0.196);
    let (mut width, mut height) = (None, None);
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let l = raw.split('#').next().unwrap_or("").trim();
        if l.is_empty() || l == "---" {
            continue;
        }
        let Some((key, value)) = l.split_once(':') else {
            return Err(MapError::invalid_at(
                path,
                line,
                "yaml",
                format!("expected `key: value`, got `{l}`"),
            ));
        };
        let (key, value) = (key.trim(), value.trim().trim_matches(|c| c == '"' || c == '\''));
        match key {
            "image" => image = Some(value.to_string()),
            "resolution" => resolution = Some(parse_scalar(path, key, line, value)?),
            "origin" => origin = Some(parse_origin(path, line, value)?),
            "negate" => negate = parse_bool(path, line, "negate", value)?,
            "occupied_thresh" => occ = parse_scalar(path, key, line, value)?,
            "free_thresh" => free = parse_scalar(path, key, line, value)?,
            "width" => width = Some(parse_scalar(path, key, line, value)? as u32),
            "height" => height = Some(parse_scalar(path, key, line, value)? as u32),
            "mode" => {
                if value != "trinary" && value != "scale" {
                    tracing::warn!(path = %path.display(), mode = value, "map mode read as trinary");
                }
            }
            _ => tracing::debug!(path = %path.display(), key, "ignoring map yaml key"),
        }
    }
    let image = image.ok_or_else(|| MapError::invalid(path, "image", "missing (the map image file)"))?;
    let resolution_m =
        resolution.ok_or_else(|| MapError::invalid(path, "resolution", "missing (metres per pixel)"))?;
    let origin = check_yaml(path, resolution_m, origin, occ, free)?;
    let base = path.parent().unwrap_or(Path::new(""));
    Ok(RosMapYaml {
        image: base.join(image),
        resolution_m,
        origin,
        negate,
        occupied_thresh: occ,
        free_thresh: free,
        width,
        height,
    })
}

/// What the map's figures must be: a positive resolution, an origin with
/// no yaw, and `0 <= free_thresh <= occupied_thresh <= 1`; the origin.
fn check_yaml(
    path: &Path,
    resolution_m: f64,
    origin: Option<[f64; 3]>,
    occ: f64,
    free: f64,
) -> Result<[f64; 3], MapError> {
    if resolution_m <= 0.0 {
        return Err(MapError::invalid(
            path,
            "resolution",
            format!("must be > 0 metres per pixel, got {resolution_m}"),
        ));
    }
    let origin = origin.ok_or_else(|| MapError::invalid(path, "origin", "missing ([x, y, yaw])"))?;
    if origin[2] != 0.0 {
        return Err(MapError::invalid(
            path,
            "origin",
            format!("yaw {} rad is not supported: rotate the image so that yaw is 0", origin[2]),
        ));
    }
    if !(0.0..=1.0).contains(&occ) || !(0.0..=1.0).contains(&free) || free > occ {
        return Err(MapError::invalid(
            path,
            "occupied_thresh/free_thresh",
            format!("need 0 <= free_thresh <= occupied_thresh <= 1, got free {free}, occupied {occ}"),
        ));
    }
    Ok(origin)
}

/// Loads a ROS map (yaml + image) as an occupancy raster in the mission
/// frame (see the module doc for the axes). `unknown_occupied` decides
/// what the grey "unknown" pixels are.
pub fn load_ros_map(yaml_path: &Path, unknown_occupied: bool) -> Result<OccupancyRaster, MapError> {
    let text = MapError::read(yaml_path)?;
    let y = parse_yaml(yaml_path, &text)?;
    if !y.image.exists() {
        return Err(MapError::invalid(yaml_path, "image", format!("{} does not exist", y.image.display())));
    }
    let img = image::ImageReader::open(&y.image)
        .and_then(|r| r.with_guessed_format())
        .map_err(|e| MapError::invalid(yaml_path, "image", format!("{}: {e}", y.image.display())))?
        .decode()
        .map_err(|e| {
            MapError::invalid(
                yaml_path,
                "image",
                format!("{} is not a readable PGM/PNG image: {e}", y.image.display()),
            )
        })?
        .to_luma8();
    let (w, h) = img.dimensions();
    if w == 0 || h == 0 {
        return Err(MapError::invalid(
            yaml_path,
            "image",
            format!("{} is empty ({w}x{h} pixels)", y.image.display()),
        ));
    }
    if y.width.is_some_and(|ew| ew != w) || y.height.is_some_and(|eh| eh != h) {
        return Err(MapError::invalid(
            yaml_path,
            "image",
            format!(
                "{} is {w}x{h} pixels but the yaml says width {}, height {}",
                y.image.display(),
                y.width.map_or("-".into(), |v| v.to_string()),
                y.height.map_or("-".into(), |v| v.to_string())
            ),
        ));
    }
    // Mission frame: rows north (image bottom row first), cols east.
    let origin = Vec2::new(y.origin[1], y.origin[0]);
    let (rows, cols) = (h as usize, w as usize);
    let mut raster = OccupancyRaster::new(origin, y.resolution_m, rows, cols);
    for (x, py, px) in img.enumerate_pixels() {
        let v = f64::from(px.0[0]);
        let p = if y.negate { v / 255.0 } else { (255.0 - v) / 255.0 };
        let occupied = if p > y.occupied_thresh {
            true
        } else if p < y.free_thresh {
            false
        } else {
            unknown_occupied
        };
        let i = rows - 1 - py as usize;
        raster.set(i, x as usize, occupied);
    }
    Ok(raster)
}
