//! The mission file of `swarmcore run` (TOML): vehicles and their endpoints,
//! groups with targets and cruise altitudes, the world map, controller
//! parameters, safety limits, the API and the mission's end action.
//!
//! Every table denies unknown keys, and every error names the file, the key
//! and the line, because an operator at a field edits this file under time
//! pressure and must be told exactly what to fix.
//!
//! Before arming, every vehicle passes a pre-flight check (see
//! `commander::mission`): its position in the mission frame inside
//! `[safety] geofence` (the polygon itself; `geofence_margin_m` applies to
//! setpoints), and its EKF origin within `[safety] max_origin_distance_m`
//! (metres, great-circle, default 5000) of `[mission] origin`, or of the
//! first vehicle's EKF origin when no origin is configured. A vehicle that
//! fails is not armed; the mission then follows `[mission] quorum`.

use super::safety::SafetyConfig;
use crate::files::line_col;
use crate::frame::{Geodetic, Vec2};
use crate::sim::quad::QuadParams;
use crate::swarm::ControllerParams;
use crate::world::MapConfig;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use toml::Spanned;

/// Added to `[safety] min_separation_m` to give the controller's braking
/// distance (`[controller] min_separation_m`, if that is not larger).
pub const SEPARATION_MARGIN_M: f64 = 1.0;

/// The response lag the controller's brake allows for in live flight, s:
/// the larger of the fitted ArduCopter-like and PX4-like vehicles'
/// [`QuadParams::braking_lag_s`] for the controller's deceleration and
/// speed (a fleet may mix both, and a vehicle's autopilot is known only once
/// it is heard). The fits are to real SITL responses, `tests/response_fit.rs`.
pub fn live_response_lag_s(a_brake_mps2: f64, v_max_mps: f64) -> f64 {
    QuadParams::ARDUCOPTER
        .braking_lag_s(a_brake_mps2, v_max_mps)
        .max(QuadParams::PX4.braking_lag_s(a_brake_mps2, v_max_mps))
}

/// Errors of loading and validating a mission file (the crate's one
/// user-file error): each names the file, the key and the line where one is
/// known.
pub type ConfigError = crate::files::FileError;

/// Where a vehicle (or a radio in front of several) is reached: the link's
/// endpoint, parsed and checked there.
pub type Endpoint = crate::link::EndpointSpec;

/// How the mission starts once the vehicles are connected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StartMode {
    /// Arm and take off as soon as the vehicles (or a quorum) are ready.
    #[default]
    Auto,
    /// Wait for a `start` command (API or `swarmcore ctl start`).
    Manual,
}

/// What the vehicles do when their group has arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EndAction {
    /// Hold at the target (brake, still in GUIDED / OFFBOARD).
    #[default]
    Hold,
    /// Land where they are.
    Land,
    /// Return to launch (staggered).
    Rtl,
}

/// The `[mission]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MissionSection {
    /// A name for logs and the run folder.
    pub name: String,
    /// Control loop rate, Hz (1 to 50).
    pub rate_hz: f64,
    /// Mission frame origin, `[lat_deg, lon_deg, alt_m]` or a table; when
    /// absent, the first vehicle's EKF origin.
    pub origin: Option<OriginValue>,
    /// Auto start, or wait for `start`.
    pub start: StartMode,
    /// Fly with this many vehicles if not all have connected by
    /// `connect_timeout_s` (default: all of them).
    pub quorum: Option<usize>,
    /// How long to wait for the expected vehicles, seconds.
    pub connect_timeout_s: f64,
    /// How long to wait for arming and takeoff of each vehicle, seconds.
    pub takeoff_timeout_s: f64,
    /// Delay between takeoffs of vehicles that share a base, seconds.
    pub takeoff_stagger_s: f64,
    /// Vehicles whose launch points are closer than this share a base, metres.
    pub shared_base_m: f64,
    /// What to do once every group has arrived (`hold`, `land`, `rtl`).
    #[serde(alias = "end_action")]
    pub on_arrival: EndAction,
    /// Stop the service once the end action is done (the demo and tests);
    /// otherwise it keeps holding and serving the API until a signal.
    pub exit_when_done: bool,
    /// Extra RTL altitude per vehicle, so returning vehicles do not converge, metres.
    pub rtl_stagger_m: f64,
    /// Our MAVLink system id (ArduPilot only heeds its `MAV_GCS_SYSID`).
    pub gcs_sysid: u8,
    /// Give up on the mission after this long (0 = never), seconds.
    pub max_duration_s: f64,
}

impl Default for MissionSection {
    fn default() -> Self {
        Self {
            name: "mission".into(),
            rate_hz: 10.0,
            origin: None,
            start: StartMode::Auto,
            quorum: None,
            connect_timeout_s: 60.0,
            takeoff_timeout_s: 60.0,
            takeoff_stagger_s: 2.0,
            shared_base_m: 6.0,
            on_arrival: EndAction::Hold,
            exit_when_done: false,
            rtl_stagger_m: 3.0,
            gcs_sysid: 255,
            max_duration_s: 0.0,
        }
    }
}

/// A geodetic origin written as `[lat_deg, lon_deg, alt_m]` or as a table.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum OriginValue {
    /// `[lat_deg, lon_deg, alt_m]`.
    Array([f64; 3]),
    /// `{ lat_deg = .., lon_deg = .., alt_m = .. }`.
    Table(Geodetic),
}

impl OriginValue {
    /// The origin as a geodetic point.
    pub fn geodetic(&self) -> Geodetic {
        match *self {
            Self::Array([lat, lon, alt]) => Geodetic::new(lat, lon, alt),
            Self::Table(g) => g,
        }
    }
}

/// The `[signing]` table: MAVLink 2 signing for every vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SigningSection {
    /// Passphrase; the key is its SHA-256 (as MAVProxy and pymavlink).
    #[serde(default)]
    pub passphrase: Option<String>,
    /// A file with 32 raw bytes or 64 hex digits (relative to the config).
    #[serde(default)]
    pub key_file: Option<PathBuf>,
    /// Drop unsigned frames from the vehicles.
    #[serde(default)]
    pub require_signed: bool,
}

/// The `[api]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApiSection {
    /// Serve the API at all.
    pub enabled: bool,
    /// Address to bind; a non-loopback one needs a token.
    pub bind: SocketAddr,
    /// Bearer token mutating calls must carry (absent: none needed on loopback).
    pub token: Option<String>,
}

impl Default for ApiSection {
    fn default() -> Self {
        Self { enabled: true, bind: SocketAddr::from(([127, 0, 0, 1], 8710)), token: None }
    }
}

/// One `[[vehicles]]` entry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSection {
    /// The MAVLink sysid we expect on this endpoint.
    pub sysid: Spanned<u8>,
    /// `udpin:ADDR:PORT` or `udpout:ADDR:PORT`.
    pub endpoint: Spanned<String>,
    /// Which group it flies in (by `[[groups]]` `id`; or list it in the
    /// group's `uavs`; default: the first group).
    #[serde(default)]
    pub group: Option<u32>,
    /// The flight stack we expect (`ardupilot`, `px4`); checked against its
    /// heartbeat, a mismatch is logged.
    #[serde(default)]
    pub autopilot: Option<String>,
    /// True for a vehicle that joins later (not part of the start quorum).
    #[serde(default)]
    pub late: bool,
}

/// One `[[groups]]` entry.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupSection {
    /// The group's number, referred to by vehicles and the API.
    pub id: u32,
    /// Target, `[north, east]` mission-frame metres.
    pub target: Spanned<[f64; 2]>,
    /// Its members' sysids (alternative to `group` in `[[vehicles]]`).
    #[serde(default)]
    pub uavs: Vec<u8>,
    /// Altitude the group flies at, metres up.
    #[serde(default = "default_cruise_alt")]
    pub cruise_alt_m: f64,
}

fn default_cruise_alt() -> f64 {
    10.0
}

/// The whole mission file as written.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawConfig {
    #[serde(default)]
    mission: MissionSection,
    #[serde(default)]
    api: ApiSection,
    #[serde(default)]
    safety: SafetyConfig,
    #[serde(default)]
    signing: Option<SigningSection>,
    #[serde(default)]
    world: Option<MapConfig>,
    #[serde(default)]
    controller: Option<ControllerParams>,
    #[serde(default)]
    vehicles: Vec<VehicleSection>,
    #[serde(default)]
    groups: Vec<GroupSection>,
}

/// One vehicle of a validated mission.
#[derive(Debug, Clone, PartialEq)]
pub struct VehicleConfig {
    /// Its sysid.
    pub sysid: u8,
    /// Where it is reached.
    pub endpoint: Endpoint,
    /// Its group.
    pub group: u32,
    /// Joins later; not needed for the start.
    pub late: bool,
    /// The flight stack expected, if configured.
    pub autopilot: Option<String>,
}

/// One group of a validated mission.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GroupConfig {
    /// Its number.
    pub id: u32,
    /// Its target, mission frame.
    pub target: Vec2,
    /// Its cruise altitude, metres up.
    pub cruise_alt_m: f64,
}

/// A validated mission file.
#[derive(Debug, Clone)]
pub struct MissionConfig {
    /// Where it was read from (for messages).
    pub path: PathBuf,
    /// `[mission]`.
    pub mission: MissionSection,
    /// `[api]`.
    pub api: ApiSection,
    /// `[safety]`.
    pub safety: SafetyConfig,
    /// `[signing]`, when present.
    pub signing: Option<SigningSection>,
    /// `[world]` (relative paths are relative to the config file's folder).
    pub world: MapConfig,
    /// `[controller]`: the controller's gains and limits.
    pub controller: ControllerParams,
    /// `[[vehicles]]`.
    pub vehicles: Vec<VehicleConfig>,
    /// `[[groups]]`.
    pub groups: Vec<GroupConfig>,
}

impl MissionConfig {
    /// Reads and validates a mission file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = ConfigError::read(path)?;
        Self::parse(&text, path)
    }

    /// Parses and validates mission-file text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::from_toml(path, text, &e))?;
        let invalid = |span: Option<std::ops::Range<usize>>, key: String, reason: String| {
            ConfigError::invalid_at(path, span.map_or(0, |s| line_col(text, s.start).0), key, reason)
        };
        let m = &raw.mission;
        if !(1.0..=50.0).contains(&m.rate_hz) {
            return Err(invalid(
                None,
                "mission.rate_hz".into(),
                format!("{} Hz is outside 1-50 Hz", m.rate_hz),
            ));
        }
        if let Some(o) = &m.origin {
            if !o.geodetic().is_valid() {
                return Err(invalid(None, "mission.origin".into(), "not a valid latitude/longitude".into()));
            }
        }
        let s = &raw.safety;
        if s.alt_floor_m >= s.alt_ceiling_m {
            return Err(invalid(
                None,
                "safety.alt_floor_m".into(),
                format!("floor {} m is not below ceiling {} m", s.alt_floor_m, s.alt_ceiling_m),
            ));
        }
        for (k, v) in [
            ("safety.speed_cap_mps", s.speed_cap_mps),
            ("safety.link_timeout_s", s.link_timeout_s),
            ("safety.stale_telemetry_s", s.stale_telemetry_s),
            ("safety.climb_cap_mps", s.climb_cap_mps),
            ("safety.max_origin_distance_m", s.max_origin_distance_m),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(invalid(None, k.into(), format!("{v} must be a positive number")));
            }
        }
        if !s.geofence.is_empty() && s.geofence.len() < 3 {
            return Err(invalid(None, "safety.geofence".into(), "a polygon needs at least 3 points".into()));
        }
        let envelope = super::safety::SafetyEnvelope::new(s.clone());
        if raw.vehicles.is_empty() {
            return Err(invalid(None, "vehicles".into(), "no [[vehicles]] in the mission".into()));
        }
        let mut groups = Vec::new();
        for (i, g) in raw.groups.iter().enumerate() {
            if groups.iter().any(|x: &GroupConfig| x.id == g.id) {
                return Err(invalid(
                    Some(g.target.span()),
                    format!("groups[{i}].id"),
                    format!("group {} twice", g.id),
                ));
            }
            let t = Vec2::new(g.target.get_ref()[0], g.target.get_ref()[1]);
            if !envelope.contains(t) {
                return Err(invalid(
                    Some(g.target.span()),
                    format!("groups[{i}].target"),
                    format!("target [{}, {}] is outside the geofence (less its margin)", t.x, t.y),
                ));
            }
            if !(g.cruise_alt_m >= s.alt_floor_m && g.cruise_alt_m <= s.alt_ceiling_m) {
                return Err(invalid(
                    Some(g.target.span()),
                    format!("groups[{i}].cruise_alt_m"),
                    format!(
                        "{} m is outside the altitude floor/ceiling {}-{} m",
                        g.cruise_alt_m, s.alt_floor_m, s.alt_ceiling_m
                    ),
                ));
            }
            groups.push(GroupConfig { id: g.id, target: t, cruise_alt_m: g.cruise_alt_m });
        }
        if groups.is_empty() {
            return Err(invalid(None, "groups".into(), "no [[groups]] in the mission".into()));
        }
        let mut vehicles: Vec<VehicleConfig> = Vec::new();
        for (i, v) in raw.vehicles.iter().enumerate() {
            let sysid = *v.sysid.get_ref();
            if sysid == 0 || sysid == m.gcs_sysid {
                return Err(invalid(
                    Some(v.sysid.span()),
                    format!("vehicles[{i}].sysid"),
                    format!("sysid {sysid} is reserved (0, or our own GCS sysid {})", m.gcs_sysid),
                ));
            }
            if let Some(j) = vehicles.iter().position(|x| x.sysid == sysid) {
                return Err(invalid(
                    Some(v.sysid.span()),
                    format!("vehicles[{i}].sysid"),
                    format!("duplicate sysid {sysid}: vehicles[{j}] has it too (one network, one sysid per vehicle)"),
                ));
            }
            let endpoint: Endpoint = v.endpoint.get_ref().parse().map_err(|e: crate::link::LinkError| {
                invalid(Some(v.endpoint.span()), format!("vehicles[{i}].endpoint"), e.to_string())
            })?;
            let listed = raw.groups.iter().find(|g| g.uavs.contains(&sysid)).map(|g| g.id);
            let group = match (v.group, listed) {
                (Some(a), Some(b)) if a != b => {
                    return Err(invalid(
                        Some(v.sysid.span()),
                        format!("vehicles[{i}].group"),
                        format!("sysid {sysid} is in group {a} here but listed in group {b}'s uavs"),
                    ))
                }
                (Some(a), _) => a,
                (None, Some(b)) => b,
                (None, None) => groups[0].id,
            };
            if !groups.iter().any(|g| g.id == group) {
                return Err(invalid(
                    Some(v.sysid.span()),
                    format!("vehicles[{i}].group"),
                    format!("no group {group} in [[groups]]"),
                ));
            }
            if let Some(a) = v.autopilot.as_deref() {
                if a != "ardupilot" && a != "px4" {
                    return Err(invalid(
                        Some(v.sysid.span()),
                        format!("vehicles[{i}].autopilot"),
                        format!("`{a}`: expected ardupilot or px4"),
                    ));
                }
            }
            vehicles.push(VehicleConfig {
                sysid,
                endpoint,
                group,
                late: v.late,
                autopilot: v.autopilot.clone(),
            });
        }
        for (i, g) in raw.groups.iter().enumerate() {
            if let Some(u) = g.uavs.iter().find(|u| !vehicles.iter().any(|v| v.sysid == **u)) {
                return Err(invalid(
                    Some(g.target.span()),
                    format!("groups[{i}].uavs"),
                    format!("sysid {u} is not in [[vehicles]]"),
                ));
            }
        }
        let on_time = vehicles.iter().filter(|v| !v.late).count();
        if let Some(q) = m.quorum {
            if q == 0 || q > on_time {
                return Err(invalid(
                    None,
                    "mission.quorum".into(),
                    format!("quorum {q} must be 1..={on_time} (the vehicles not marked late)"),
                ));
            }
        }
        if !raw.api.bind.ip().is_loopback() && raw.api.token.as_deref().is_none_or(str::is_empty) {
            return Err(invalid(
                None,
                "api.token".into(),
                format!("the API binds to non-loopback {} and needs a token", raw.api.bind),
            ));
        }
        let controller = raw.controller.unwrap_or_default();
        let mut cfg = Self {
            path: path.to_path_buf(),
            mission: raw.mission,
            api: raw.api,
            safety: raw.safety,
            signing: raw.signing,
            world: raw.world.unwrap_or_default(),
            controller,
            vehicles,
            groups,
        };
        cfg.apply_safety_to_controller();
        Ok(cfg)
    }

    /// The live-flight floors of the controller's brake: its braking
    /// distance at least `[safety] min_separation_m` +
    /// [`SEPARATION_MARGIN_M`], and its response lag at least
    /// [`live_response_lag_s`]. `parse` applies them; a caller that replaces
    /// `controller` afterwards (the demo flying a paper scenario's
    /// controller) must apply them again, or the controller brakes for the
    /// scenario's 2 m while breaches are counted under 3 m.
    pub fn apply_safety_to_controller(&mut self) {
        // One minimum separation: the controller brakes for the distance the
        // safety monitor reports breaches of plus a margin for telemetry
        // latency and tracking error, never for a smaller one. With vehicles
        // that respond as the real ones (the fitted built-ins), a 20 % lossy
        // 50 +- 30 ms link dipped 0.51 m and a garbage-flooded link 0.68 m
        // under a 3.5 m braking distance: 0.5 m was not enough; with 0.75 m
        // the lossy link still dipped to 2.54 m in one seeded run of three,
        // and a real mixed ArduCopter + PX4 fleet to 2.82 m.
        self.controller.min_separation_m =
            self.controller.min_separation_m.max(self.safety.min_separation_m + SEPARATION_MARGIN_M);
        // The offline default (0.3 s, the simulator's quad) is kinder than a
        // real ArduCopter or PX4, which ramp their acceleration and keep
        // closing for longer after a slower setpoint.
        let lag = live_response_lag_s(self.controller.a_max_mps2, self.controller.v_max_mps);
        self.controller.response_lag_s = self.controller.response_lag_s.max(lag);
    }

    /// The vehicles needed before the mission may start.
    pub fn quorum(&self) -> usize {
        self.mission.quorum.unwrap_or_else(|| self.vehicles.iter().filter(|v| !v.late).count())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BASE: &str = r#"
[mission]
name = "t"
[[groups]]
id = 0
target = [95.0, 97.0]
[[vehicles]]
sysid = 1
endpoint = "udpin:127.0.0.1:14550"
[[vehicles]]
sysid = 2
endpoint = "udpin:127.0.0.1:14551"
"#;

    #[test]
    fn parses_a_minimal_mission() {
        let c = MissionConfig::parse(BASE, Path::new("m.toml")).unwrap();
        assert_eq!(c.vehicles.len(), 2);
        assert_eq!(c.quorum(), 2);
    }

    #[test]
    fn duplicate_sysid_names_file_key_and_line() {
        let text = BASE.replace("sysid = 2", "sysid = 1");
        let e = MissionConfig::parse(&text, Path::new("m.toml")).unwrap_err().to_string();
        assert!(
            e.contains("m.toml:11") && e.contains("vehicles[1].sysid") && e.contains("duplicate sysid 1"),
            "{e}"
        );
    }

    #[test]
    fn unknown_key_is_refused_with_its_line() {
        let text = BASE.replace("name = \"t\"", "name = \"t\"\nrate = 5");
        let e = MissionConfig::parse(&text, Path::new("m.toml")).unwrap_err().to_string();
        assert!(e.contains("m.toml:4") && e.contains("rate"), "{e}");
    }
}
