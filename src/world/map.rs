//! Map configuration: the `[world]` table of scenario and commander
//! configs, standalone map TOML files, GeoJSON footprints and ROS grids.
//!
//! ```toml
//! [world]
//! clearance_m = 5.0
//! geojson = "urban.geojson"          # relative to this config file's folder
//! geojson_units = "lonlat"           # or "metres": [east, north] = GeoJSON [x, y]
//! geojson_default_height_m = 20.0    # for features without `height`
//! grid = "maze.yaml"                 # ROS map_server yaml + pgm/png
//!
//! [[world.obstacles]]
//! kind = "circle"
//! center = [40.0, 25.0]              # [north, east], metres
//! radius_m = 6.0
//!
//! [[world.obstacles]]
//! kind = "polygon"
//! points = [[10.0, 10.0], [20.0, 10.0], [15.0, 20.0]]
//! height_m = 30.0                     # omit: blocks at every altitude
//!
//! [[world.obstacles]]
//! kind = "box"
//! min = [50.0, 50.0]
//! max = [60.0, 70.0]
//! ```

use super::error::MapError;
use super::geometry::Polygon;
use super::grid::DistanceGrid;
use super::shape::Obstacle;
use crate::frame::{Geodetic, NedFrame, Vec2};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// How GeoJSON coordinates are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum GeoJsonUnits {
    /// WGS84 `[lon, lat]` degrees (the GeoJSON standard), converted to the
    /// mission frame about the mission origin.
    #[default]
    Lonlat,
    /// Plain metres in the mission frame, GeoJSON axis order `[x, y]` =
    /// `[east, north]` (so a GIS tool's projected east/north drops in as is).
    Metres,
}

/// What the ROS grid's grey (unknown) pixels mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum UnknownCells {
    /// Unknown is flyable (the usual reading of an unexplored border).
    #[default]
    Free,
    /// Unknown blocks.
    Occupied,
}

/// Which shape an inline obstacle is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ObstacleKind {
    /// `center` + `radius_m`.
    Circle,
    /// `points`.
    Polygon,
    /// `min` + `max`.
    Box,
}

/// One inline obstacle (`[[obstacles]]` / `[[world.obstacles]]`). Points are
/// `[north, east]` metres. A flat table rather than a tagged enum so that a
/// misspelt key is reported at its own line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleConfig {
    /// `"circle"`, `"polygon"` or `"box"`.
    pub kind: ObstacleKind,
    /// Circle centre `[north, east]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center: Option<[f64; 2]>,
    /// Circle radius, metres (> 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius_m: Option<f64>,
    /// Polygon vertices `[[north, east], ...]`, either orientation, open or
    /// closed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub points: Option<Vec<[f64; 2]>>,
    /// Box south-west corner `[north, east]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<[f64; 2]>,
    /// Box north-east corner `[north, east]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<[f64; 2]>,
    /// Height, metres; omitted = blocks at every altitude.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_m: Option<f64>,
    /// Label for plots and logs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
}

impl ObstacleConfig {
    /// A circle.
    pub fn circle(center: [f64; 2], radius_m: f64, height_m: Option<f64>) -> Self {
        Self { center: Some(center), radius_m: Some(radius_m), height_m, ..Self::empty(ObstacleKind::Circle) }
    }

    /// A polygon.
    pub fn polygon(points: Vec<[f64; 2]>, height_m: Option<f64>) -> Self {
        Self { points: Some(points), height_m, ..Self::empty(ObstacleKind::Polygon) }
    }

    /// A box.
    pub fn rect(min: [f64; 2], max: [f64; 2], height_m: Option<f64>) -> Self {
        Self { min: Some(min), max: Some(max), height_m, ..Self::empty(ObstacleKind::Box) }
    }

    fn empty(kind: ObstacleKind) -> Self {
        Self {
            kind,
            center: None,
            radius_m: None,
            points: None,
            min: None,
            max: None,
            height_m: None,
            name: None,
        }
    }
}

/// The `[world]` table: where a mission's obstacles come from. Every source
/// is optional and they add up. Paths are relative to the folder of the
/// config file that holds the table.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapConfig {
    /// Vertical clearance, metres: an obstacle blocks at cruise altitude
    /// `alt_m` when its height exceeds `alt_m - clearance_m` (default 5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clearance_m: Option<f64>,
    /// Another map TOML file (a file with this same table at its top level,
    /// or under `[world]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub include: Option<PathBuf>,
    /// GeoJSON FeatureCollection of Polygon / MultiPolygon footprints.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geojson: Option<PathBuf>,
    /// Coordinate units of `geojson` (default `lonlat`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geojson_units: Option<GeoJsonUnits>,
    /// The feature property holding the height in metres (default `height`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geojson_height_property: Option<String>,
    /// Height for features that have none; without it such a feature is an
    /// error (a footprint of unknown height is usually a data mistake).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geojson_default_height_m: Option<f64>,
    /// Origin for `lonlat` GeoJSON when the caller gives no mission origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geojson_origin: Option<Geodetic>,
    /// A ROS map_server `.yaml` (with its `.pgm`/`.png`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<PathBuf>,
    /// Height of the grid's occupied cells, metres (omitted: every altitude).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_height_m: Option<f64>,
    /// What the grid's unknown pixels are (default free).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid_unknown: Option<UnknownCells>,
    /// Spatial index cell edge, metres (default 25).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index_cell_m: Option<f64>,
    /// Inline obstacles.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub obstacles: Vec<ObstacleConfig>,
}

impl MapConfig {
    /// Reads a map TOML file (the `[world]` table's keys at top level, or
    /// under `[world]`). Errors name the file, line and column.
    pub fn from_toml_file(path: &Path) -> Result<Self, MapError> {
        let text = MapError::read(path)?;
        Self::from_toml_str(path, &text)
    }

    /// Parses map TOML text; `path` is only used in errors.
    pub fn from_toml_str(path: &Path, text: &str) -> Result<Self, MapError> {
        // Decide the shape first so that errors come from the typed parse
        // (an untagged enum would hide the line of the bad key).
        let value: toml::Table = toml::from_str(text).map_err(|e| MapError::from_toml(path, text, &e))?;
        if value.contains_key("world") {
            #[derive(Deserialize)]
            struct Wrapped {
                world: MapConfig,
            }
            let w: Wrapped = toml::from_str(text).map_err(|e| MapError::from_toml(path, text, &e))?;
            Ok(w.world)
        } else {
            toml::from_str(text).map_err(|e| MapError::from_toml(path, text, &e))
        }
    }

    /// The vertical clearance in use, metres.
    pub fn clearance_m(&self) -> f64 {
        self.clearance_m.unwrap_or(super::DEFAULT_CLEARANCE_M)
    }
}

fn finite2(v: [f64; 2]) -> bool {
    v[0].is_finite() && v[1].is_finite()
}

fn check_height(path: &Path, what: &str, h: Option<f64>) -> Result<(), MapError> {
    match h {
        Some(h) if !h.is_finite() || h < 0.0 => {
            Err(MapError::invalid(path, what, format!("height_m must be a finite number >= 0, got {h}")))
        }
        _ => Ok(()),
    }
}

/// Turns one inline obstacle into an [`Obstacle`]; `path` and `index` name it
/// in errors.
pub fn build_obstacle(path: &Path, index: usize, cfg: &ObstacleConfig) -> Result<Obstacle, MapError> {
    let kind = match cfg.kind {
        ObstacleKind::Circle => "circle",
        ObstacleKind::Polygon => "polygon",
        ObstacleKind::Box => "box",
    };
    let what = format!("obstacles[{index}] ({kind})");
    let allowed: &[&str] = match cfg.kind {
        ObstacleKind::Circle => &["center", "radius_m"],
        ObstacleKind::Polygon => &["points"],
        ObstacleKind::Box => &["min", "max"],
    };
    let present = [
        ("center", cfg.center.is_some()),
        ("radius_m", cfg.radius_m.is_some()),
        ("points", cfg.points.is_some()),
        ("min", cfg.min.is_some()),
        ("max", cfg.max.is_some()),
    ];
    for (key, is) in present {
        if is && !allowed.contains(&key) {
            return Err(MapError::invalid(
                path,
                what,
                format!("`{key}` does not apply to a {kind} (it takes {})", allowed.join(", ")),
            ));
        }
    }
    let need = |key: &str| MapError::invalid(path, what.clone(), format!("missing `{key}`"));
    check_height(path, &what, cfg.height_m)?;
    let o = match cfg.kind {
        ObstacleKind::Circle => {
            let center = cfg.center.ok_or_else(|| need("center"))?;
            let radius_m = cfg.radius_m.ok_or_else(|| need("radius_m"))?;
            if !finite2(center) {
                return Err(MapError::invalid(path, what, "center must be finite"));
            }
            if !(radius_m.is_finite() && radius_m > 0.0) {
                return Err(MapError::invalid(path, what, format!("radius_m must be > 0, got {radius_m}")));
            }
            Obstacle::circle(Vec2::new(center[0], center[1]), radius_m, cfg.height_m)
        }
        ObstacleKind::Polygon => {
            let points = cfg.points.as_ref().ok_or_else(|| need("points"))?;
            let poly = Polygon::new(points.iter().map(|p| Vec2::new(p[0], p[1])).collect())
                .map_err(|e| MapError::invalid(path, what.clone(), e.to_string()))?;
            Obstacle::polygon(poly, cfg.height_m)
        }
        ObstacleKind::Box => {
            let min = cfg.min.ok_or_else(|| need("min"))?;
            let max = cfg.max.ok_or_else(|| need("max"))?;
            if !finite2(min) || !finite2(max) {
                return Err(MapError::invalid(path, what, "min and max must be finite"));
            }
            if !(max[0] > min[0] && max[1] > min[1]) {
                return Err(MapError::invalid(
                    path,
                    what,
                    format!("max {max:?} must exceed min {min:?} on both axes"),
                ));
            }
            Obstacle::rect(Vec2::new(min[0], min[1]), Vec2::new(max[0], max[1]), cfg.height_m)
        }
    };
    Ok(match &cfg.name {
        Some(n) => o.named(n),
        None => o,
    })
}

/// Options for reading GeoJSON footprints.
#[derive(Debug, Clone)]
pub struct GeoJsonOptions {
    /// Coordinate units.
    pub units: GeoJsonUnits,
    /// Mission origin, required for `lonlat`.
    pub origin: Option<Geodetic>,
    /// Property holding the height, metres.
    pub height_property: String,
    /// Height for features without one (else an error).
    pub default_height_m: Option<f64>,
}

impl Default for GeoJsonOptions {
    fn default() -> Self {
        Self {
            units: GeoJsonUnits::Lonlat,
            origin: None,
            height_property: "height".into(),
            default_height_m: None,
        }
    }
}

/// Reads a GeoJSON file of building footprints (see [`parse_geojson`]).
pub fn load_geojson(path: &Path, opts: &GeoJsonOptions) -> Result<Vec<Obstacle>, MapError> {
    let text = MapError::read(path)?;
    parse_geojson(path, &text, opts)
}

fn height_of(
    path: &Path,
    index: usize,
    props: Option<&geojson::JsonObject>,
    opts: &GeoJsonOptions,
) -> Result<f64, MapError> {
    let what = || format!("feature {index}");
    let value = props.and_then(|p| p.get(&opts.height_property)).filter(|v| !v.is_null());
    let h = match value {
        None => {
            return opts.default_height_m.ok_or_else(|| {
                MapError::invalid(
                    path,
                    what(),
                    format!(
                        "no `{}` property (metres); add one or set geojson_default_height_m",
                        opts.height_property
                    ),
                )
            })
        }
        Some(serde_json::Value::Number(n)) => n.as_f64(),
        Some(serde_json::Value::String(s)) => s.trim().trim_end_matches('m').trim().parse::<f64>().ok(),
        Some(_) => None,
    };
    match h {
        Some(h) if h.is_finite() && h >= 0.0 => Ok(h),
        _ => Err(MapError::invalid(
            path,
            what(),
            format!(
                "`{}` must be a number of metres >= 0, got {}",
                opts.height_property,
                value.map_or(String::new(), |v| v.to_string())
            ),
        )),
    }
}

/// The frame of lon/lat coordinates (the mission origin's), or none for
/// coordinates already in metres.
fn geojson_frame(path: &Path, opts: &GeoJsonOptions) -> Result<Option<NedFrame>, MapError> {
    match opts.units {
        GeoJsonUnits::Lonlat => {
            let origin = opts.origin.ok_or_else(|| {
                MapError::invalid(path, "geojson_units", "lonlat coordinates need a mission origin (give one, or set geojson_origin or geojson_units = \"metres\")")
            })?;
            if !origin.is_valid() {
                return Err(MapError::invalid(path, "origin", format!("invalid origin {origin:?}")));
            }
            Ok(Some(NedFrame::new(origin)))
        }
        GeoJsonUnits::Metres => Ok(None),
    }
}

/// A GeoJSON position (`[x, y]`: east, north) of feature `index` in the
/// mission frame.
fn geojson_point(path: &Path, frame: Option<&NedFrame>, index: usize, pos: &[f64]) -> Result<Vec2, MapError> {
    if pos.len() < 2 || !pos[0].is_finite() || !pos[1].is_finite() {
        return Err(MapError::invalid(path, format!("feature {index}"), format!("bad position {pos:?}")));
    }
    Ok(match frame {
        Some(f) => {
            if pos[1].abs() > 90.0 || pos[0].abs() > 180.0 {
                return Err(MapError::invalid(
                    path,
                    format!("feature {index}"),
                    format!("position {pos:?} is not [lon, lat] degrees (geojson_units = \"lonlat\")"),
                ));
            }
            let ned = f.to_ned(Geodetic::new(pos[1], pos[0], f.origin().alt_m));
            Vec2::new(ned.x, ned.y)
        }
        None => Vec2::new(pos[1], pos[0]),
    })
}

/// Parses a GeoJSON FeatureCollection (or a single Feature) of Polygon and
/// MultiPolygon footprints into obstacles, one per polygon, named
/// `feature N`. Holes (inner rings) are filled: a courtyard is not a
/// flyable corridor at cruise altitude. Any other geometry is an error that
/// names the feature index and its type.
pub fn parse_geojson(path: &Path, text: &str, opts: &GeoJsonOptions) -> Result<Vec<Obstacle>, MapError> {
    let gj: geojson::GeoJson =
        text.parse().map_err(|e: geojson::Error| MapError::invalid(path, "GeoJSON", e.to_string()))?;
    let features = match gj {
        geojson::GeoJson::FeatureCollection(fc) => fc.features,
        geojson::GeoJson::Feature(f) => vec![f],
        geojson::GeoJson::Geometry(g) => {
            return Err(MapError::invalid(
                path,
                "GeoJSON",
                format!(
                    "expected a FeatureCollection of polygons, got a bare {} geometry",
                    g.value.type_name()
                ),
            ))
        }
    };
    let frame = geojson_frame(path, opts)?;
    let to_mission = |index: usize, pos: &[f64]| geojson_point(path, frame.as_ref(), index, pos);
    let mut out = Vec::new();
    for (index, feat) in features.iter().enumerate() {
        let Some(geom) = &feat.geometry else {
            return Err(MapError::invalid(
                path,
                format!("feature {index}"),
                "has no geometry (expected Polygon or MultiPolygon)",
            ));
        };
        let polygons: Vec<&geojson::PolygonType> = match &geom.value {
            geojson::Value::Polygon(p) => vec![p],
            geojson::Value::MultiPolygon(ps) => ps.iter().collect(),
            other => {
                return Err(MapError::invalid(
                    path,
                    format!("feature {index} ({})", other.type_name()),
                    format!(
                        "is a {}; only Polygon and MultiPolygon footprints are obstacles",
                        other.type_name()
                    ),
                ))
            }
        };
        let height = height_of(path, index, feat.properties.as_ref(), opts)?;
        for (k, rings) in polygons.iter().enumerate() {
            let Some(outer) = rings.first() else {
                return Err(MapError::invalid(path, format!("feature {index}"), "polygon with no ring"));
            };
            if rings.len() > 1 {
                tracing::debug!(path = %path.display(), feature = index, holes = rings.len() - 1, "filling polygon holes");
            }
            let pts: Result<Vec<Vec2>, MapError> = outer.iter().map(|p| to_mission(index, p)).collect();
            let what = if polygons.len() > 1 {
                format!("feature {index} polygon {k}")
            } else {
                format!("feature {index}")
            };
            let poly =
                Polygon::new(pts?).map_err(|e| MapError::invalid(path, what.clone(), e.to_string()))?;
            out.push(Obstacle::polygon(poly, Some(height)).named(what));
        }
    }
    Ok(out)
}

/// Resolves a path from a config against the config file's folder.
pub fn resolve(base_dir: &Path, p: &Path) -> PathBuf {
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base_dir.join(p)
    }
}

/// Every obstacle a [`MapConfig`] describes, in order: included file,
/// GeoJSON, grid, inline. `config_path` names the file holding the table
/// (for errors and to resolve relative paths).
pub fn build_obstacles(
    cfg: &MapConfig,
    config_path: &Path,
    base_dir: &Path,
    origin: Option<Geodetic>,
    depth: usize,
) -> Result<Vec<Obstacle>, MapError> {
    let mut out = Vec::new();
    if let Some(inc) = &cfg.include {
        let p = resolve(base_dir, inc);
        if depth > 8 {
            return Err(MapError::invalid(config_path, "include", "includes nest deeper than 8 (a cycle?)"));
        }
        let sub = MapConfig::from_toml_file(&p)?;
        let sub_base = p.parent().map(Path::to_path_buf).unwrap_or_default();
        out.extend(build_obstacles(&sub, &p, &sub_base, origin, depth + 1)?);
    }
    if let Some(g) = &cfg.geojson {
        let p = resolve(base_dir, g);
        let opts = GeoJsonOptions {
            units: cfg.geojson_units.unwrap_or_default(),
            origin: origin.or(cfg.geojson_origin),
            height_property: cfg.geojson_height_property.clone().unwrap_or_else(|| "height".into()),
            default_height_m: cfg.geojson_default_height_m,
        };
        out.extend(load_geojson(&p, &opts)?);
    }
    if let Some(g) = &cfg.grid {
        let p = resolve(base_dir, g);
        check_height(config_path, "grid_height_m", cfg.grid_height_m)?;
        let raster = super::ros::load_ros_map(&p, cfg.grid_unknown == Some(UnknownCells::Occupied))?;
        out.push(Obstacle::grid(DistanceGrid::new(raster), cfg.grid_height_m).named(p.display().to_string()));
    }
    for (i, o) in cfg.obstacles.iter().enumerate() {
        out.push(build_obstacle(config_path, i, o)?);
    }
    Ok(out)
}
