//! The mission file of `swarmcore run` (TOML): vehicles and their endpoints,
//! groups with targets and cruise altitudes, the world map, controller
//! parameters, safety limits, the API and the mission's end action.
//!
//! Every table denies unknown keys, and every error names the file, the key
//! and the line, because an operator at a field edits this file under time
//! pressure and must be told exactly what to fix.
//!
//! Table names are spelled as in scenario files: `[[uav]]` (sysid,
//! endpoint, ...) and `[[group]]` (id, target, `cruise_alt_m`, uavs);
//! `[[vehicles]]`, `[[groups]]` and `alt_m` are accepted as aliases (see
//! docs/CONFIG.md).
//!
//! Before arming, every vehicle passes a pre-flight check (see
//! `commander::mission`): its position in the mission frame inside
//! `[safety] geofence` (the polygon itself; `geofence_margin_m` applies to
//! setpoints), and its EKF origin within `[safety] max_origin_distance_m`
//! (metres, great-circle, default 5000) of `[mission] origin`, or of the
//! first vehicle's EKF origin when no origin is configured. A vehicle that
//! fails is not armed; the mission then follows `[mission] quorum`.

use super::safety::SafetyConfig;
use crate::autopilot::Autopilot;
use crate::files::line_col;
use crate::frame::{Geodetic, Vec2};
use crate::quad::QuadParams;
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
/// it is heard). The fits are to real SITL responses, `tests/offline/response_fit.rs`.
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
    /// Drop unsigned frames from the vehicles (the issue's
    /// "require_signing"; see docs/CONFIG.md).
    #[serde(default)]
    pub require_signed: bool,
    /// Set the key on each vehicle (SETUP_SIGNING at its first heartbeat,
    /// until its frames come signed with it). Off by default: the message
    /// carries the key in clear, so only over a link nobody else hears.
    #[serde(default)]
    pub setup_on_vehicle: bool,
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

/// One `[[uav]]` entry (also spelled `[[vehicles]]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSection {
    /// The MAVLink sysid we expect on this endpoint.
    pub sysid: Spanned<u8>,
    /// `udpin:ADDR:PORT` or `udpout:ADDR:PORT`.
    pub endpoint: Spanned<String>,
    /// Which group it flies in (by `[[group]]` `id`; or list it in the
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

/// One `[[group]]` entry (also spelled `[[groups]]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GroupSection {
    /// The group's number, referred to by vehicles and the API.
    pub id: u32,
    /// Target, `[north, east]` mission-frame metres.
    pub target: Spanned<[f64; 2]>,
    /// Its members' sysids (alternative to `group` in `[[uav]]`).
    #[serde(default)]
    pub uavs: Vec<u8>,
    /// Altitude the group flies at, metres up (`alt_m` is accepted too).
    #[serde(default = "default_cruise_alt", alias = "alt_m")]
    pub cruise_alt_m: f64,
}

fn default_cruise_alt() -> f64 {
    10.0
}

/// One `[[forward]]` entry: a ground station beside swarmcore (QGC,
/// MAVProxy) that sees every vehicle's frames and may command them.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForwardSection {
    /// `udpout:HOST:PORT` (we send to a GCS listening there) or
    /// `udpin:ADDR:PORT` (we listen; the GCS's first datagram names it).
    pub endpoint: Spanned<String>,
}

/// How a site joins the others (`[cluster] mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClusterMode {
    /// Peer to peer with the sites it connects to or that connect to it.
    #[default]
    Peer,
    /// A client of a `zenohd` router (`connect` names it): the deployment
    /// across networks, a router per network.
    Client,
}

impl ClusterMode {
    /// Zenoh's name for the mode.
    pub fn as_str(self) -> &'static str {
        match self {
            ClusterMode::Peer => "peer",
            ClusterMode::Client => "client",
        }
    }
}

/// The `[cluster]` table: this site of a mission flown from several sites
/// over Zenoh. Each site's file lists only the vehicles it owns; groups,
/// targets, world, safety, controller and origin must agree on every site
/// (checked by a hash per section, [`MissionConfig::mission_hash`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClusterSection {
    /// This site's name (letters, digits, `-`, `_`): vehicles are named
    /// `site/sysid`.
    pub site: String,
    /// `peer` (default) or `client` (of a `zenohd` router).
    #[serde(default)]
    pub mode: ClusterMode,
    /// Zenoh endpoints to listen on (`tcp/ADDR:PORT`).
    #[serde(default)]
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (other sites, or a router).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Abort before takeoff when another site flies a different mission
    /// (default true); once flying, such a site is only refused.
    #[serde(default = "default_true")]
    pub strict: bool,
    /// How long a forwarded command waits for the owner's reply, seconds.
    #[serde(default = "default_command_timeout")]
    pub command_timeout_s: f64,
    /// Multicast scouting on the local network (default off: only the
    /// configured endpoints are used).
    #[serde(default)]
    pub scouting: bool,
}

fn default_true() -> bool {
    true
}

fn default_command_timeout() -> f64 {
    3.0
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
    /// `[[uav]]` (`[[vehicles]]` is accepted too).
    #[serde(default, rename = "uav", alias = "vehicles")]
    vehicles: Vec<VehicleSection>,
    /// `[[group]]` (`[[groups]]` is accepted too).
    #[serde(default, rename = "group", alias = "groups")]
    groups: Vec<GroupSection>,
    /// `[[forward]]`.
    #[serde(default, rename = "forward")]
    forwards: Vec<ForwardSection>,
    /// `[cluster]`.
    #[serde(default)]
    cluster: Option<ClusterSection>,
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
    pub autopilot: Option<Autopilot>,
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
    /// `[[uav]]`.
    pub vehicles: Vec<VehicleConfig>,
    /// `[[group]]`.
    pub groups: Vec<GroupConfig>,
    /// `[[forward]]`: ground stations beside swarmcore, in file order.
    pub forwards: Vec<Endpoint>,
    /// `[cluster]`: this site of a mission flown from several sites.
    pub cluster: Option<ClusterSection>,
}

/// The hash of each section every site of a mission must agree on (16 hex
/// digits of the SHA-256 of its canonical JSON), in a fixed order.
pub type MissionHash = Vec<(String, String)>;

impl MissionConfig {
    /// Reads and validates a mission file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = ConfigError::read(path)?;
        Self::parse(&text, path)
    }

    /// Parses and validates mission-file text; `path` names it in errors.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let raw: RawConfig = toml::from_str(text).map_err(|e| ConfigError::from_toml(path, text, &e))?;
        let at = Locator { path, text };
        check_mission(&raw.mission, &at)?;
        check_safety(&raw.safety, &at)?;
        if raw.vehicles.is_empty() {
            return Err(at.invalid(None, "uav", "no [[uav]] in the mission"));
        }
        let groups = parse_groups(&raw, &at)?;
        let vehicles = parse_vehicles(&raw, &groups, &at)?;
        check_quorum_and_api(&raw, &vehicles, &at)?;
        let forwards = parse_forwards(&raw, &vehicles, &at)?;
        if let Some(c) = &raw.cluster {
            check_cluster(c, &at)?;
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
            forwards,
            cluster: raw.cluster,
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

    /// The sections every site of the mission must agree on, each hashed:
    /// `groups` (ids, targets, cruise altitudes: not which vehicles, which
    /// are each site's own), `world` (the map table as written), `safety`,
    /// `controller` (the resolved gains and limits) and `frame` (the mission
    /// origin). A site whose hash differs is refused, named by section.
    pub fn mission_hash(&self) -> MissionHash {
        use sha2::{Digest, Sha256};
        let h = |v: serde_json::Value| {
            let d = Sha256::digest(v.to_string().as_bytes());
            d.iter().take(8).map(|b| format!("{b:02x}")).collect::<String>()
        };
        let to = |v: Result<serde_json::Value, serde_json::Error>| v.unwrap_or(serde_json::Value::Null);
        vec![
            ("groups".into(), h(to(serde_json::to_value(&self.groups)))),
            ("world".into(), h(to(serde_json::to_value(&self.world)))),
            ("safety".into(), h(to(serde_json::to_value(&self.safety)))),
            ("controller".into(), h(to(serde_json::to_value(&self.controller)))),
            ("frame".into(), h(to(serde_json::to_value(self.mission.origin.map(|o| o.geodetic()))))),
        ]
    }

    /// This site's name (`[cluster] site`), if the mission has sites.
    pub fn site(&self) -> Option<&str> {
        self.cluster.as_ref().map(|c| c.site.as_str())
    }

    /// The vehicles needed before the mission may start.
    pub fn quorum(&self) -> usize {
        self.mission.quorum.unwrap_or_else(|| self.vehicles.iter().filter(|v| !v.late).count())
    }
}

/// Where a mission file's errors point: the file, and its text to turn a
/// key's byte span into a line.
struct Locator<'a> {
    path: &'a Path,
    text: &'a str,
}

impl Locator<'_> {
    /// The error for `key` at `span` (the file's start when unknown).
    fn invalid(
        &self,
        span: Option<std::ops::Range<usize>>,
        key: impl Into<String>,
        reason: impl Into<String>,
    ) -> ConfigError {
        ConfigError::invalid_at(self.path, span.map_or(0, |s| line_col(self.text, s.start).0), key, reason)
    }
}

/// `[mission]`: the control rate and the origin.
fn check_mission(m: &MissionSection, at: &Locator) -> Result<(), ConfigError> {
    if !(1.0..=50.0).contains(&m.rate_hz) {
        return Err(at.invalid(None, "mission.rate_hz", format!("{} Hz is outside 1-50 Hz", m.rate_hz)));
    }
    if let Some(o) = &m.origin {
        if !o.geodetic().is_valid() {
            return Err(at.invalid(None, "mission.origin", "not a valid latitude/longitude"));
        }
    }
    Ok(())
}

/// `[safety]`: altitudes, positive limits, the geofence polygon.
fn check_safety(s: &SafetyConfig, at: &Locator) -> Result<(), ConfigError> {
    if s.alt_floor_m >= s.alt_ceiling_m {
        return Err(at.invalid(
            None,
            "safety.alt_floor_m",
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
            return Err(at.invalid(None, k, format!("{v} must be a positive number")));
        }
    }
    for (k, v) in [
        ("safety.min_battery_takeoff_pct", s.min_battery_takeoff_pct),
        ("safety.battery_low_pct", s.battery_low_pct),
        ("safety.battery_critical_pct", s.battery_critical_pct),
    ] {
        if !(0.0..=100.0).contains(&v) {
            return Err(at.invalid(None, k, format!("{v} is outside 0-100 %")));
        }
    }
    if s.min_gps_fix_type > 8 {
        return Err(at.invalid(
            None,
            "safety.min_gps_fix_type",
            format!("{} is not a GPS_FIX_TYPE (0-8; 3 is a 3-D fix)", s.min_gps_fix_type),
        ));
    }
    if s.battery_critical_pct > s.battery_low_pct {
        return Err(at.invalid(
            None,
            "safety.battery_critical_pct",
            format!("{} % is above battery_low_pct {} %", s.battery_critical_pct, s.battery_low_pct),
        ));
    }
    if s.min_battery_takeoff_pct > 0.0 && s.min_battery_takeoff_pct <= s.battery_low_pct {
        return Err(at.invalid(
            None,
            "safety.min_battery_takeoff_pct",
            format!(
                "{} % is not above battery_low_pct {} %: a vehicle would be sent home as it took off",
                s.min_battery_takeoff_pct, s.battery_low_pct
            ),
        ));
    }
    if !s.geofence.is_empty() && s.geofence.len() < 3 {
        return Err(at.invalid(None, "safety.geofence", "a polygon needs at least 3 points"));
    }
    Ok(())
}

/// Group ids from here up are minted in flight (`dispatch`, each site
/// from a block of its own); the mission file's are below.
pub const MINTED_BASE: u32 = 1000;

/// `[[group]]`: unique ids, targets inside the geofence, cruise altitudes
/// between the floor and the ceiling; at least one group.
fn parse_groups(raw: &RawConfig, at: &Locator) -> Result<Vec<GroupConfig>, ConfigError> {
    let s = &raw.safety;
    let envelope = super::safety::SafetyEnvelope::new(s.clone());
    let mut groups: Vec<GroupConfig> = Vec::new();
    for (i, g) in raw.groups.iter().enumerate() {
        let span = Some(g.target.span());
        if groups.iter().any(|x| x.id == g.id) {
            return Err(at.invalid(span, format!("group[{i}].id"), format!("group {} twice", g.id)));
        }
        if g.id >= MINTED_BASE {
            return Err(at.invalid(
                span,
                format!("group[{i}].id"),
                format!("group {}: ids from {} up are for groups made in flight", g.id, MINTED_BASE),
            ));
        }
        let t = Vec2::new(g.target.get_ref()[0], g.target.get_ref()[1]);
        if !envelope.contains(t) {
            return Err(at.invalid(
                span,
                format!("group[{i}].target"),
                format!("target [{}, {}] is outside the geofence (less its margin)", t.x, t.y),
            ));
        }
        if !(g.cruise_alt_m >= s.alt_floor_m && g.cruise_alt_m <= s.alt_ceiling_m) {
            return Err(at.invalid(
                span,
                format!("group[{i}].cruise_alt_m"),
                format!(
                    "{} m is outside the altitude floor/ceiling {}-{} m",
                    g.cruise_alt_m, s.alt_floor_m, s.alt_ceiling_m
                ),
            ));
        }
        groups.push(GroupConfig { id: g.id, target: t, cruise_alt_m: g.cruise_alt_m });
    }
    if groups.is_empty() {
        return Err(at.invalid(None, "group", "no [[group]] in the mission"));
    }
    Ok(groups)
}

/// `[[uav]]`: each vehicle checked ([`parse_vehicle`]), then every sysid a
/// group lists must be one of them.
fn parse_vehicles(
    raw: &RawConfig,
    groups: &[GroupConfig],
    at: &Locator,
) -> Result<Vec<VehicleConfig>, ConfigError> {
    let mut vehicles: Vec<VehicleConfig> = Vec::new();
    for (i, v) in raw.vehicles.iter().enumerate() {
        let parsed = parse_vehicle(i, v, raw, groups, &vehicles, at)?;
        vehicles.push(parsed);
    }
    for (i, g) in raw.groups.iter().enumerate() {
        if let Some(u) = g.uavs.iter().find(|u| !vehicles.iter().any(|v| v.sysid == **u)) {
            return Err(at.invalid(
                Some(g.target.span()),
                format!("group[{i}].uavs"),
                format!("sysid {u} is not in [[uav]]"),
            ));
        }
    }
    Ok(vehicles)
}

/// One `[[uav]]` (the `i`th; `before` are the ones already read): a free
/// sysid, a valid endpoint, one group (its own `group` or a group's `uavs`,
/// default the first group), a known autopilot.
fn parse_vehicle(
    i: usize,
    v: &VehicleSection,
    raw: &RawConfig,
    groups: &[GroupConfig],
    before: &[VehicleConfig],
    at: &Locator,
) -> Result<VehicleConfig, ConfigError> {
    let sysid = *v.sysid.get_ref();
    let span = Some(v.sysid.span());
    let gcs = raw.mission.gcs_sysid;
    if sysid == 0 || sysid == gcs {
        return Err(at.invalid(
            span,
            format!("uav[{i}].sysid"),
            format!("sysid {sysid} is reserved (0, or our own GCS sysid {gcs})"),
        ));
    }
    if let Some(j) = before.iter().position(|x| x.sysid == sysid) {
        return Err(at.invalid(
            span,
            format!("uav[{i}].sysid"),
            format!("duplicate sysid {sysid}: uav[{j}] has it too (one network, one sysid per vehicle)"),
        ));
    }
    let endpoint: Endpoint = v.endpoint.get_ref().parse().map_err(|e: crate::link::LinkError| {
        at.invalid(Some(v.endpoint.span()), format!("uav[{i}].endpoint"), e.to_string())
    })?;
    let listed = raw.groups.iter().find(|g| g.uavs.contains(&sysid)).map(|g| g.id);
    let group = match (v.group, listed) {
        (Some(a), Some(b)) if a != b => {
            return Err(at.invalid(
                span,
                format!("uav[{i}].group"),
                format!("sysid {sysid} is in group {a} here but listed in group {b}'s uavs"),
            ))
        }
        (Some(a), _) => a,
        (None, Some(b)) => b,
        (None, None) => groups[0].id,
    };
    if !groups.iter().any(|g| g.id == group) {
        return Err(at.invalid(span, format!("uav[{i}].group"), format!("no group {group} in [[group]]")));
    }
    let autopilot = match v.autopilot.as_deref() {
        None => None,
        Some("ardupilot") => Some(Autopilot::ArduPilot),
        Some("px4") => Some(Autopilot::Px4),
        Some(a) => {
            return Err(at.invalid(
                span,
                format!("uav[{i}].autopilot"),
                format!("`{a}`: expected ardupilot or px4"),
            ))
        }
    };
    Ok(VehicleConfig { sysid, endpoint, group, late: v.late, autopilot })
}

/// `[[forward]]`: each a valid endpoint, none twice, none a vehicle's own
/// endpoint (a GCS there would get the vehicles' traffic and the vehicle
/// ours, or one address bound twice).
fn parse_forwards(
    raw: &RawConfig,
    vehicles: &[VehicleConfig],
    at: &Locator,
) -> Result<Vec<Endpoint>, ConfigError> {
    let mut out: Vec<Endpoint> = Vec::new();
    for (i, f) in raw.forwards.iter().enumerate() {
        let span = Some(f.endpoint.span());
        let key = format!("forward[{i}].endpoint");
        let ep: Endpoint = f
            .endpoint
            .get_ref()
            .parse()
            .map_err(|e: crate::link::LinkError| at.invalid(span.clone(), key.clone(), e.to_string()))?;
        if let Some(j) = out.iter().position(|o| o.addr() == ep.addr()) {
            return Err(at.invalid(span, key, format!("duplicate: forward[{j}] has {} too", ep.addr())));
        }
        if let Some(j) = vehicles.iter().position(|v| v.endpoint.addr() == ep.addr()) {
            return Err(at.invalid(span, key, format!("{} is uav[{j}]'s endpoint", ep.addr())));
        }
        out.push(ep);
    }
    Ok(out)
}

/// `[cluster]`: a usable site name, endpoints Zenoh can read
/// (`tcp/ADDR:PORT`), a client connecting somewhere, a positive timeout.
fn check_cluster(c: &ClusterSection, at: &Locator) -> Result<(), ConfigError> {
    let ok_name = !c.site.is_empty()
        && c.site.len() <= 32
        && c.site.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_');
    if !ok_name {
        return Err(at.invalid(
            None,
            "cluster.site",
            format!("`{}`: 1-32 letters, digits, `-` or `_` (it is a key expression chunk)", c.site),
        ));
    }
    for (k, list) in [("cluster.listen", &c.listen), ("cluster.connect", &c.connect)] {
        for e in list.iter() {
            check_zenoh_endpoint(e).map_err(|why| at.invalid(None, k, why))?;
        }
    }
    if c.mode == ClusterMode::Client && c.connect.is_empty() {
        return Err(at.invalid(None, "cluster.connect", "a client needs a router to connect to"));
    }
    if !(c.command_timeout_s > 0.0 && c.command_timeout_s.is_finite()) {
        return Err(at.invalid(None, "cluster.command_timeout_s", "must be a positive number"));
    }
    Ok(())
}

/// A Zenoh endpoint swarmcore can use: `tcp/ADDR:PORT` with an IP address
/// (the `[cluster]` endpoints, `swarmcore relay --listen`).
pub fn check_zenoh_endpoint(e: &str) -> Result<(), String> {
    let Some((proto, addr)) = e.split_once('/') else {
        return Err(format!("`{e}`: expected PROTO/ADDR:PORT, e.g. tcp/127.0.0.1:7447"));
    };
    if proto != "tcp" {
        return Err(format!("`{e}`: only tcp is built in"));
    }
    if addr.parse::<SocketAddr>().is_err() {
        return Err(format!("`{e}`: `{addr}` is not an ADDR:PORT (write the IP)"));
    }
    Ok(())
}

/// `[mission] quorum` within the vehicles not marked late, and a token for
/// an API bound beyond loopback.
fn check_quorum_and_api(
    raw: &RawConfig,
    vehicles: &[VehicleConfig],
    at: &Locator,
) -> Result<(), ConfigError> {
    let on_time = vehicles.iter().filter(|v| !v.late).count();
    if let Some(q) = raw.mission.quorum {
        if q == 0 || q > on_time {
            return Err(at.invalid(
                None,
                "mission.quorum",
                format!("quorum {q} must be 1..={on_time} (the vehicles not marked late)"),
            ));
        }
    }
    if !raw.api.bind.ip().is_loopback() && raw.api.token.as_deref().is_none_or(str::is_empty) {
        return Err(at.invalid(
            None,
            "api.token",
            format!("the API binds to non-loopback {} and needs a token", raw.api.bind),
        ));
    }
    Ok(())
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
            e.contains("m.toml:11") && e.contains("uav[1].sysid") && e.contains("duplicate sysid 1"),
            "{e}"
        );
    }

    #[test]
    fn uav_and_group_tables_read_as_their_aliases() {
        let chosen = BASE.replace("[[groups]]", "[[group]]").replace("[[vehicles]]", "[[uav]]");
        let chosen = chosen.replace("target = [95.0, 97.0]", "target = [95.0, 97.0]\ncruise_alt_m = 12.0");
        let alias = BASE.replace("target = [95.0, 97.0]", "target = [95.0, 97.0]\nalt_m = 12.0");
        let a = MissionConfig::parse(&chosen, Path::new("m.toml")).unwrap();
        let b = MissionConfig::parse(&alias, Path::new("m.toml")).unwrap();
        assert_eq!((a.vehicles.clone(), a.groups.clone()), (b.vehicles, b.groups));
        assert_eq!(a.groups[0].cruise_alt_m, 12.0);
        let both = format!("{chosen}[[vehicles]]\nsysid = 3\nendpoint = \"udpin:127.0.0.1:14552\"\n");
        assert!(
            MissionConfig::parse(&both, Path::new("m.toml")).is_err(),
            "[[uav]] and [[vehicles]] in one file"
        );
    }

    #[test]
    fn forward_entries_parse_and_bad_ones_name_the_entry() {
        let ok = format!(
            "{BASE}[[forward]]\nendpoint = \"udpout:127.0.0.1:14570\"\n[[forward]]\nendpoint = \"udpin:127.0.0.1:14571\"\n"
        );
        let c = MissionConfig::parse(&ok, Path::new("m.toml")).unwrap();
        assert_eq!(
            c.forwards.iter().map(|e| e.to_string()).collect::<Vec<_>>(),
            ["udpout:127.0.0.1:14570", "udpin:127.0.0.1:14571"]
        );
        assert!(MissionConfig::parse(BASE, Path::new("m.toml")).unwrap().forwards.is_empty());
        for (bad, want) in [
            ("tcp:127.0.0.1:5760", "unknown endpoint kind `tcp`"),
            ("udpout:localhost", "is not an ADDR:PORT"),
            ("udpout:0.0.0.0:14570", "cannot send to"),
            ("udpout:127.0.0.1:14570", "duplicate: forward[0]"),
            ("udpin:127.0.0.1:14551", "uav[1]'s endpoint"),
        ] {
            let text = format!(
                "{BASE}[[forward]]\nendpoint = \"udpout:127.0.0.1:14570\"\n[[forward]]\nendpoint = \"{bad}\"\n"
            );
            let e = MissionConfig::parse(&text, Path::new("m.toml")).unwrap_err().to_string();
            assert!(
                e.contains("m.toml:16") && e.contains("forward[1].endpoint") && e.contains(want),
                "{bad}: {e}"
            );
        }
        let typo = format!("{BASE}[[forward]]\nendpont = \"udpout:127.0.0.1:14570\"\n");
        assert!(MissionConfig::parse(&typo, Path::new("m.toml")).is_err(), "an unknown key in [[forward]]");
    }

    #[test]
    fn cluster_table_parses_and_the_hash_ignores_which_vehicles_a_site_owns() {
        let a = format!("{BASE}[cluster]\nsite = \"A\"\nlisten = [\"tcp/127.0.0.1:7447\"]\n");
        let c = MissionConfig::parse(&a, Path::new("m.toml")).unwrap();
        assert_eq!(c.site(), Some("A"));
        assert_eq!(c.cluster.as_ref().map(|c| c.mode), Some(ClusterMode::Peer));
        // Site B owns other vehicles (sysid 2 only) and connects: same hash.
        let b = BASE.replace("[[vehicles]]\nsysid = 1\nendpoint = \"udpin:127.0.0.1:14550\"\n", "");
        let b = format!("{b}[cluster]\nsite = \"B\"\nconnect = [\"tcp/127.0.0.1:7447\"]\n");
        let cb = MissionConfig::parse(&b, Path::new("b.toml")).unwrap();
        assert_eq!(cb.vehicles.len(), 1);
        assert_eq!(c.mission_hash(), cb.mission_hash());
        // Another target: the groups section differs, and only it.
        let moved = b.replace("target = [95.0, 97.0]", "target = [90.0, 97.0]");
        let cm = MissionConfig::parse(&moved, Path::new("b.toml")).unwrap();
        let differ: Vec<_> = c
            .mission_hash()
            .iter()
            .zip(cm.mission_hash())
            .filter(|(x, y)| x.1 != y.1)
            .map(|(x, _)| x.0.clone())
            .collect();
        assert_eq!(differ, ["groups"]);
        for (bad, key) in [
            ("site = \"a/b\"", "cluster.site"),
            ("site = \"A\"\nlisten = [\"udp/127.0.0.1:1\"]", "cluster.listen"),
            ("site = \"A\"\nconnect = [\"tcp/localhost:1\"]", "cluster.connect"),
            ("site = \"A\"\nmode = \"client\"", "cluster.connect"),
        ] {
            let text = format!("{BASE}[cluster]\n{bad}\n");
            let e = MissionConfig::parse(&text, Path::new("m.toml")).unwrap_err().to_string();
            assert!(e.contains(key), "{bad}: {e}");
        }
    }

    #[test]
    fn unknown_key_is_refused_with_its_line() {
        let text = BASE.replace("name = \"t\"", "name = \"t\"\nrate = 5");
        let e = MissionConfig::parse(&text, Path::new("m.toml")).unwrap_err().to_string();
        assert!(e.contains("m.toml:4") && e.contains("rate"), "{e}");
    }
}
