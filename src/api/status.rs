//! What the commander tells the outside world: the status snapshot the API
//! serves and the terminal status line prints, the operator commands the API
//! sends in, and the events it streams out.

use serde::{Deserialize, Serialize};
use tokio::sync::oneshot;

/// The whole state of a running mission, published once per tick.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct Status {
    /// The mission as a whole.
    pub mission: MissionStatus,
    /// Every configured vehicle, in sysid order.
    pub vehicles: Vec<VehicleStatus>,
    /// Every live group.
    pub groups: Vec<GroupStatus>,
    /// Virtual obstacles (backtracking fills), `[north, east, radius_m]`.
    pub virtual_obstacles: Vec<[f64; 3]>,
    /// The sockets' counters: datagrams in, bad CRC, unparseable, unknown
    /// sender, dropped (what a garbage flood or a misrouted vehicle shows as).
    #[serde(default)]
    pub link: crate::link::udp::TransportCounters,
    /// Each `[[forward]]` endpoint's counters (a GCS beside swarmcore), in
    /// file order; empty without any.
    #[serde(default)]
    pub forwards: Vec<crate::link::forward::ForwardStatus>,
}

/// The mission's phase and the loop's health.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct MissionStatus {
    /// Mission name from the config.
    pub name: String,
    /// `connecting`, `waiting_start`, `taking_off`, `flying`, `ending`,
    /// `done`, `shutdown`.
    pub phase: String,
    /// Mission time, seconds since the commander started.
    pub t_s: f64,
    /// Control ticks run.
    pub ticks: u64,
    /// Ticks that ran longer than their period (skipped ones follow).
    pub overruns: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Separation breaches so far.
    pub separation_breaches: usize,
    /// Smallest distance between two flying vehicles so far, metres.
    pub min_separation_m: Option<f64>,
    /// Setpoints the safety envelope corrected.
    pub envelope_corrections: u64,
}

/// One vehicle as the operator sees it.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct VehicleStatus {
    /// The site that owns it (`[cluster] site`; absent without a
    /// `[cluster]` table). A vehicle is named by (site, sysid).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site: Option<String>,
    /// MAVLink system id (its UAV id in the swarm until it rejoins after a
    /// failure; status and logs always name the sysid).
    pub sysid: u8,
    /// How many times it rejoined the swarm after a failure (each rejoin
    /// flies under a fresh controller id).
    #[serde(default)]
    pub generation: u32,
    /// `ardupilot`, `px4` or `unknown`.
    pub autopilot: String,
    /// Lifecycle state: `waiting`, `discovered`, `configured`, `ready`,
    /// `armed`, `airborne`, `in_swarm`, `holding`, `landing`, `landed`,
    /// `lost`, `recovered`, `preempted`, `released`, `refused` (failed the
    /// pre-flight check: never armed; `preflight` says why), `uncontrolled`
    /// (found armed before we launched it: never armed, launched or
    /// switched by us), `estimate_lost`, `killed` (the operator's kill).
    pub state: String,
    /// Why the pre-flight check refused it (absent when it passed or was
    /// not checked yet).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preflight: Option<String>,
    /// Flight mode from its last heartbeat (`GUIDED`, `AUTO.LOITER`, ...).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    /// Armed flag from its last heartbeat (absent before one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub armed: Option<bool>,
    /// Mission-frame position, NED metres (absent before the first fix).
    pub pos: Option<[f64; 3]>,
    /// Mission-frame velocity, NED m/s.
    pub vel: Option<[f64; 3]>,
    /// The group it flies in, if any.
    pub group: Option<u32>,
    /// Distance to its group's target, metres.
    pub distance_to_target_m: Option<f64>,
    /// Its battery from its last SYS_STATUS (absent before one, or from
    /// another site).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub battery: Option<BatteryStatus>,
    /// Its GPS receiver (GPS_RAW_INT), when it reports one.
    #[serde(default)]
    pub gps: Option<GpsStatus>,
    /// The mission's fence on the vehicle itself: `carried`, `uploading:
    /// <step>` or `refused: <why>` (absent: not put on it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fence: Option<String>,
    /// Link health.
    pub link: LinkHealth,
}

/// A vehicle's battery as its autopilot reports it (SYS_STATUS).
#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize, PartialEq)]
pub struct BatteryStatus {
    /// Volts.
    pub voltage_v: f64,
    /// Amperes, when the autopilot measures the current.
    pub current_a: Option<f64>,
    /// Remaining charge, percent, when the autopilot estimates it.
    pub remaining_pct: Option<u8>,
    /// Charge used since boot, mAh, when its BATTERY_STATUS says.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub consumed_mah: Option<f64>,
    /// Seconds since the report.
    pub age_s: f64,
    /// At or below `[safety] battery_low_pct`.
    #[serde(default)]
    pub low: bool,
}

/// A vehicle's GPS receiver as its autopilot reports it (GPS_RAW_INT).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct GpsStatus {
    /// GPS_FIX_TYPE (3: a 3-D fix).
    pub fix_type: u8,
    /// The fix type's name ("3-D fix", "no fix", "RTK fixed", ...).
    pub fix: String,
    /// Satellites used, when reported.
    pub satellites: Option<u8>,
    /// Seconds since the report.
    pub age_s: f64,
}

/// Link health and counters of one vehicle.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct LinkHealth {
    /// Seconds since its last heartbeat.
    pub heartbeat_age_s: Option<f64>,
    /// Seconds since its last position telemetry.
    pub telemetry_age_s: Option<f64>,
    /// True while the link is lost.
    pub lost: bool,
    /// True while its telemetry is stale (it holds, out of the core).
    pub stale: bool,
    /// Frames received from it.
    pub frames_in: u64,
    /// Frames sent to it.
    pub frames_out: u64,
}

/// One group as the operator sees it.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct GroupStatus {
    /// Its id.
    pub id: u32,
    /// Member sysids.
    pub members: Vec<u32>,
    /// Other sites' members, `site/sysid` (`[cluster]`; absent without).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub remote_members: Vec<String>,
    /// How many members, ours and other sites', the core is the centroid
    /// of (`[cluster]` only: a shared group's core counts every site's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub in_core: Option<usize>,
    /// Virtual core, `[north, east]`.
    pub core: Option<[f64; 2]>,
    /// Target, `[north, east]`.
    pub target: [f64; 2],
    /// Cruise altitude, metres up.
    pub cruise_alt_m: f64,
    /// Disturbance weight mu_t (eq. 29).
    pub mu_t: f64,
    /// Controller phase of the group (e.g. `flying`, `arrived`, `backtracking`).
    pub phase: String,
    /// How far beyond its target its formation settles, metres: its
    /// members have arrived within the arrival radius beyond it (absent,
    /// 0, for groups of up to four).
    #[serde(default, skip_serializing_if = "crate::api::status::is_zero")]
    pub arrival_spread_m: f64,
}

pub(crate) fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

/// The mission's fixed picture, for the live view: obstacles rasterized at
/// the cruise altitude (so a building map and drawn shapes look the same),
/// the geofence and the mission's distances. Served once by `GET /v1/map`;
/// what moves comes with the status.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct MapView {
    /// Mission name.
    pub name: String,
    /// `[north_min, east_min, north_max, east_max]`, metres.
    pub bounds: [f64; 4],
    /// Cell edge of `blocked`, metres.
    pub cell_m: f64,
    /// Cells along north.
    pub rows: usize,
    /// Cells along east.
    pub cols: usize,
    /// South-west corner of cell (0, 0), `[north, east]`.
    pub raster_origin: [f64; 2],
    /// Row-major run lengths of the raster, starting with a free run
    /// (free, blocked, free, ...): a 400 x 400 map in a few hundred numbers.
    pub blocked_runs: Vec<u32>,
    /// The geofence polygon, `[north, east]` (empty: none).
    pub geofence: Vec<[f64; 2]>,
    /// `[safety] min_separation_m`.
    pub min_separation_m: f64,
    /// The controller's arrival radius, metres.
    pub arrival_radius_m: f64,
}

impl MapView {
    /// Run-length encodes a row-major raster (`true` = blocked).
    pub fn encode_runs(cells: &[bool]) -> Vec<u32> {
        let mut runs = Vec::new();
        let (mut current, mut n) = (false, 0u32);
        for &c in cells {
            if c != current {
                runs.push(n);
                current = c;
                n = 0;
            }
            n += 1;
        }
        runs.push(n);
        runs
    }
}

/// Which vehicles a command applies to.
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Selection {
    /// Sysids; absent or empty means every vehicle under control.
    #[serde(default)]
    pub uavs: Vec<u32>,
    /// The site that owns them (`[cluster]`): another site's name forwards
    /// the command to that site; absent or this site's own name, here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub site: Option<String>,
}

/// An operator command (from the API, `swarmcore ctl`, or a test).
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    /// Start a mission waiting with `--start manual`.
    Start,
    /// Send `uavs` to `target`, as a new group.
    Dispatch {
        /// Vehicles to send.
        uavs: Vec<u32>,
        /// Target, `[north, east]`.
        target: [f64; 2],
        /// The site that owns them (`[cluster]`): another site's name
        /// forwards the dispatch to it, which makes the group.
        site: Option<String>,
    },
    /// Give a group a new target.
    SetTarget {
        /// The group.
        group: u32,
        /// Target, `[north, east]`.
        target: [f64; 2],
    },
    /// Bring vehicles (late, recovered, released) into a group.
    Join {
        /// Vehicles.
        uavs: Vec<u32>,
        /// Group (nearest when absent).
        group: Option<u32>,
        /// The site that owns them (`[cluster]`): another site's name
        /// forwards the join to it (a group id of the mission file is the
        /// same on every site).
        site: Option<String>,
    },
    /// Take vehicles out of the swarm; they hold where they are.
    Release(Selection),
    /// Brake in place (still in GUIDED / OFFBOARD) until `resume`.
    Hold(Selection),
    /// Fly on after `hold`.
    Resume(Selection),
    /// Land (staggered).
    Land(Selection),
    /// Return to launch (staggered altitudes).
    Rtl(Selection),
    /// Emergency stop: force-disarm `uavs` in the air (they fall). Refused,
    /// with nothing sent, unless `confirm` repeats exactly those sysids
    /// (`"3"`, `"3,4"`: the same ones, in the same order).
    Kill {
        /// Vehicles to kill, by sysid.
        uavs: Vec<u32>,
        /// The sysids again, comma-separated: the operator's second word.
        confirm: String,
        /// The site that owns them (`[cluster]`): another site's name
        /// forwards the kill to it, confirmation and all.
        site: Option<String>,
    },
}

impl Command {
    /// Checks a kill's confirmation against its sysids: they must be
    /// named, and `confirm` must list exactly them, in order.
    pub fn check_kill(uavs: &[u32], confirm: &str) -> Result<(), CommandError> {
        if uavs.is_empty() {
            return Err(CommandError::bad("kill names no UAV: give the sysids (there is no \"kill all\")"));
        }
        let want = uavs.iter().map(u32::to_string).collect::<Vec<_>>().join(",");
        let got = confirm.split(',').map(str::trim).collect::<Vec<_>>().join(",");
        if got != want {
            return Err(CommandError::bad(format!(
                "kill not confirmed: `confirm` must repeat the sysids exactly (\"{want}\"), not \"{confirm}\""
            )));
        }
        Ok(())
    }
}

/// Why a command was refused, in the mission's terms, with a message
/// naming the fault. The API answers each kind with its HTTP status
/// (`api::http_status`); the mission knows nothing of HTTP.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize, Deserialize)]
#[serde(tag = "kind", content = "message", rename_all = "snake_case")]
pub enum CommandError {
    /// The request is malformed or a value is unusable.
    #[error("{0}")]
    Invalid(String),
    /// It names something that does not exist (a UAV, a group, a site).
    #[error("{0}")]
    Unknown(String),
    /// Valid, but not now or not for this vehicle (lost, wrong phase, a
    /// role it does not apply to).
    #[error("{0}")]
    Conflict(String),
    /// The site that owns the vehicles is silent, or the control loop that
    /// would apply it is not running.
    #[error("{0}")]
    Unavailable(String),
    /// Forwarded to another site, it could not be delivered or its answer
    /// could not be read.
    #[error("{0}")]
    Forwarding(String),
    /// Forwarded, or handed to the control loop, no answer came in time.
    #[error("{0}")]
    NoAnswer(String),
}

impl CommandError {
    /// Invalid: the request is malformed or a value is unusable.
    pub fn bad(message: impl Into<String>) -> Self {
        Self::Invalid(message.into())
    }
    /// Unknown: it names something that does not exist.
    pub fn unknown(message: impl Into<String>) -> Self {
        Self::Unknown(message.into())
    }
    /// Conflict: valid, but not now (UAV lost, mission not started, ...).
    pub fn conflict(message: impl Into<String>) -> Self {
        Self::Conflict(message.into())
    }
    /// What is wrong, for the operator.
    pub fn message(&self) -> &str {
        match self {
            Self::Invalid(m)
            | Self::Unknown(m)
            | Self::Conflict(m)
            | Self::Unavailable(m)
            | Self::Forwarding(m)
            | Self::NoAnswer(m) => m,
        }
    }
    /// The same refusal, its message prefixed (`site B: ...`).
    pub fn prefixed(self, prefix: &str) -> Self {
        let with = |m: String| format!("{prefix}{m}");
        match self {
            Self::Invalid(m) => Self::Invalid(with(m)),
            Self::Unknown(m) => Self::Unknown(with(m)),
            Self::Conflict(m) => Self::Conflict(with(m)),
            Self::Unavailable(m) => Self::Unavailable(with(m)),
            Self::Forwarding(m) => Self::Forwarding(with(m)),
            Self::NoAnswer(m) => Self::NoAnswer(with(m)),
        }
    }
}

/// A command with the channel its answer goes back on.
#[derive(Debug)]
pub struct CommandRequest {
    /// The command.
    pub command: Command,
    /// Where the control loop answers (a JSON result or the refusal).
    pub reply: oneshot::Sender<Result<serde_json::Value, CommandError>>,
}

/// What a [`MissionEvent`] is about. Serialized in snake_case (`lost`,
/// `hold_confirmed`, ...): the strings of `GET /v1/events` and the run report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MissionEventKind {
    /// The mission's phase changed (`detail` says to what).
    Phase,
    /// A vehicle's first heartbeat (`detail`: its autopilot).
    Discovered,
    /// Still waiting for vehicles, halfway through the connect timeout.
    Waiting,
    /// Starting with a quorum; `detail` names the missing vehicles.
    Quorum,
    /// The mission origin was taken from the first vehicle's EKF origin.
    Origin,
    /// The mission cannot go on (quorum not met at connect, pre-flight or takeoff).
    Aborted,
    /// A vehicle failed its pre-flight check: never armed.
    PreflightRefused,
    /// A vehicle carries the mission's fence itself (uploaded, read back,
    /// enabled).
    Fence,
    /// Armed despite a pre-flight concern (`detail` says which): no GCS-loss
    /// failsafe on the vehicle.
    PreflightWarning,
    /// Arming and takeoff requested.
    Launch,
    /// A launch could not start, failed, or did not climb in time.
    LaunchFailed,
    /// The link called a launch done below its altitude: waiting for the height.
    Climbing,
    /// The vehicle's own height is near the altitude asked for.
    Airborne,
    /// A group was formed.
    Group,
    /// A group could not be formed.
    GroupFailed,
    /// A vehicle joined a group in flight.
    Join,
    /// A join was refused by the controller.
    JoinFailed,
    /// A recovered vehicle rejoins under a new controller generation.
    Rejoin,
    /// The link was lost (a failure for the swarm).
    Lost,
    /// A lost vehicle's heartbeat came back.
    Recovered,
    /// Someone else changed the vehicle's mode: it left the swarm.
    Preempted,
    /// Found armed before we launched it: not ours, never commanded.
    Uncontrolled,
    /// The operator's kill: force-disarmed in the air, out of the swarm, an
    /// obstacle until it reports itself on the ground.
    Killed,
    /// Its own estimator reported its horizontal position bad (a GPS
    /// loss): out of the swarm, never steered again, an obstacle at its
    /// last good position.
    EstimateLost,
    /// Its battery at or below `[safety] battery_low_pct`: out of the
    /// swarm, returning home or landing (`battery_low_action`).
    BatteryLow,
    /// Its battery at or below `[safety] battery_critical_pct`: landing
    /// where it is.
    BatteryCritical,
    /// Telemetry too old: the vehicle holds, out of the core.
    Stale,
    /// Telemetry fresh again.
    Fresh,
    /// Two vehicles closer than the minimum separation.
    Breach,
    /// Every group has arrived.
    Arrived,
    /// An operator command was applied.
    Command,
    /// An operator command was refused (`detail` says why).
    CommandRefused,
    /// The shutdown hold mode was confirmed by heartbeat.
    HoldConfirmed,
    /// The shutdown hold mode could not be requested or was not confirmed.
    HoldFailed,
    /// Landing requested.
    Land,
    /// Return to launch requested.
    Rtl,
    /// A land or RTL request failed.
    DescendFailed,
    /// Landed and disarmed.
    Landed,
    /// A STATUSTEXT of severity warning or worse from the vehicle.
    Statustext,
    /// Our signing key sent to a vehicle, or its frames now signed with it.
    Signing,
    /// A vehicle never signed with our key after every SETUP_SIGNING.
    SigningFailed,
    /// Another site of the mission was heard (`[cluster]`).
    SiteJoined,
    /// Another site fell silent: its vehicles are obstacles, out of every core.
    SiteSilent,
    /// Another site flies a different mission (`detail` names the sections):
    /// its states are ignored.
    SiteRefused,
    /// A group's new target, given at another site, taken here (`facts.group`).
    GroupTarget,
}

impl MissionEventKind {
    /// Every kind, in declaration order.
    pub const ALL: [MissionEventKind; 45] = [
        MissionEventKind::Phase,
        MissionEventKind::Discovered,
        MissionEventKind::Waiting,
        MissionEventKind::Quorum,
        MissionEventKind::Origin,
        MissionEventKind::Aborted,
        MissionEventKind::PreflightRefused,
        MissionEventKind::PreflightWarning,
        MissionEventKind::Fence,
        MissionEventKind::Launch,
        MissionEventKind::LaunchFailed,
        MissionEventKind::Climbing,
        MissionEventKind::Airborne,
        MissionEventKind::Group,
        MissionEventKind::GroupFailed,
        MissionEventKind::Join,
        MissionEventKind::JoinFailed,
        MissionEventKind::Rejoin,
        MissionEventKind::Lost,
        MissionEventKind::Recovered,
        MissionEventKind::Preempted,
        MissionEventKind::Uncontrolled,
        MissionEventKind::Killed,
        MissionEventKind::EstimateLost,
        MissionEventKind::BatteryLow,
        MissionEventKind::BatteryCritical,
        MissionEventKind::Stale,
        MissionEventKind::Fresh,
        MissionEventKind::Breach,
        MissionEventKind::Arrived,
        MissionEventKind::Command,
        MissionEventKind::CommandRefused,
        MissionEventKind::HoldConfirmed,
        MissionEventKind::HoldFailed,
        MissionEventKind::Land,
        MissionEventKind::Rtl,
        MissionEventKind::DescendFailed,
        MissionEventKind::Landed,
        MissionEventKind::Statustext,
        MissionEventKind::Signing,
        MissionEventKind::SigningFailed,
        MissionEventKind::SiteJoined,
        MissionEventKind::SiteSilent,
        MissionEventKind::SiteRefused,
        MissionEventKind::GroupTarget,
    ];

    /// How much it matters to the operator watching the flight: the one
    /// rule behind the log level, the quiet terminal, the run report and
    /// the live view's event log.
    pub fn importance(self) -> Importance {
        use MissionEventKind as K;
        match self {
            K::Command | K::Statustext => Importance::Routine,
            K::Phase
            | K::Discovered
            | K::Waiting
            | K::Quorum
            | K::Origin
            | K::Launch
            | K::Climbing
            | K::Airborne
            | K::Group
            | K::Join
            | K::Rejoin
            | K::Fresh
            | K::Land
            | K::Rtl
            | K::Landed
            | K::Signing
            | K::Fence => Importance::Progress,
            K::Recovered | K::Arrived | K::HoldConfirmed | K::SiteJoined | K::GroupTarget => {
                Importance::Notable
            }
            K::Aborted
            | K::PreflightRefused
            | K::PreflightWarning
            | K::LaunchFailed
            | K::GroupFailed
            | K::JoinFailed
            | K::Lost
            | K::Preempted
            | K::Uncontrolled
            | K::Killed
            | K::EstimateLost
            | K::BatteryLow
            | K::BatteryCritical
            | K::Stale
            | K::Breach
            | K::CommandRefused
            | K::HoldFailed
            | K::DescendFailed
            | K::SigningFailed
            | K::SiteSilent
            | K::SiteRefused => Importance::Alarm,
        }
    }

    /// Its name, as serialized (the SSE event name of `GET /v1/events`).
    pub fn as_str(self) -> &'static str {
        match self {
            MissionEventKind::Phase => "phase",
            MissionEventKind::Discovered => "discovered",
            MissionEventKind::Waiting => "waiting",
            MissionEventKind::Quorum => "quorum",
            MissionEventKind::Origin => "origin",
            MissionEventKind::Aborted => "aborted",
            MissionEventKind::PreflightRefused => "preflight_refused",
            MissionEventKind::PreflightWarning => "preflight_warning",
            MissionEventKind::Fence => "fence",
            MissionEventKind::Launch => "launch",
            MissionEventKind::LaunchFailed => "launch_failed",
            MissionEventKind::Climbing => "climbing",
            MissionEventKind::Airborne => "airborne",
            MissionEventKind::Group => "group",
            MissionEventKind::GroupFailed => "group_failed",
            MissionEventKind::Join => "join",
            MissionEventKind::JoinFailed => "join_failed",
            MissionEventKind::Rejoin => "rejoin",
            MissionEventKind::Lost => "lost",
            MissionEventKind::Recovered => "recovered",
            MissionEventKind::Preempted => "preempted",
            MissionEventKind::Uncontrolled => "uncontrolled",
            MissionEventKind::Killed => "killed",
            MissionEventKind::EstimateLost => "estimate_lost",
            MissionEventKind::BatteryLow => "battery_low",
            MissionEventKind::BatteryCritical => "battery_critical",
            MissionEventKind::Stale => "stale",
            MissionEventKind::Fresh => "fresh",
            MissionEventKind::Breach => "breach",
            MissionEventKind::Arrived => "arrived",
            MissionEventKind::Command => "command",
            MissionEventKind::CommandRefused => "command_refused",
            MissionEventKind::HoldConfirmed => "hold_confirmed",
            MissionEventKind::HoldFailed => "hold_failed",
            MissionEventKind::Land => "land",
            MissionEventKind::Rtl => "rtl",
            MissionEventKind::DescendFailed => "descend_failed",
            MissionEventKind::Landed => "landed",
            MissionEventKind::Statustext => "statustext",
            MissionEventKind::Signing => "signing",
            MissionEventKind::SigningFailed => "signing_failed",
            MissionEventKind::SiteJoined => "site_joined",
            MissionEventKind::SiteSilent => "site_silent",
            MissionEventKind::SiteRefused => "site_refused",
            MissionEventKind::GroupTarget => "group_target",
        }
    }
}

/// How much a mission event matters to the operator (see
/// [`MissionEventKind::importance`]), least first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Importance {
    /// Operator commands echoed and vehicle status texts: debug level.
    Routine,
    /// A lifecycle step (phase, launch, airborne, group, ...): info level,
    /// in the run folder's log but not on a quiet terminal.
    Progress,
    /// Good news an operator waits for (arrived, recovered, safe in hold):
    /// shown on a quiet terminal and in the run report.
    Notable,
    /// Something went wrong or needs the operator (lost, breach, refused,
    /// failed, preempted, ...): warn level, always shown.
    Alarm,
}

impl Importance {
    /// True when an operator should see it without asking: on the quiet
    /// terminal, in the run report, highlighted in the live view.
    pub fn shown(self) -> bool {
        self >= Importance::Notable
    }

    /// Its name, as serialized.
    pub fn as_str(self) -> &'static str {
        match self {
            Importance::Routine => "routine",
            Importance::Progress => "progress",
            Importance::Notable => "notable",
            Importance::Alarm => "alarm",
        }
    }
}

impl std::fmt::Display for MissionEventKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.as_str())
    }
}

/// One mission event, said once: the log line, `GET /v1/events`, the live
/// view and the run's `events.jsonl` all derive from it.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MissionEvent {
    /// Mission time, seconds.
    pub t_s: f64,
    /// What it is about.
    pub kind: MissionEventKind,
    /// The vehicle concerned, if one.
    pub uav: Option<u32>,
    /// Human-readable detail.
    pub detail: String,
    /// What it carries beyond the words, typed (serialized beside them).
    #[serde(flatten)]
    pub facts: EventFacts,
}

impl MissionEvent {
    /// An event with no facts beyond its words.
    pub fn new(t_s: f64, kind: MissionEventKind, uav: Option<u8>, detail: impl Into<String>) -> Self {
        MissionEvent {
            t_s,
            kind,
            uav: uav.map(u32::from),
            detail: detail.into(),
            facts: EventFacts::default(),
        }
    }

    /// The same event with `facts`.
    pub fn with(mut self, facts: EventFacts) -> Self {
        self.facts = facts;
        self
    }
}

/// The typed facts of a [`MissionEvent`]: each kind sets those it has,
/// the others stay absent (and are not serialized).
#[derive(Debug, Clone, Default, Serialize, Deserialize, PartialEq)]
pub struct EventFacts {
    /// A breach's pair, by name (`3`, or `site/3` with `[cluster]`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pair: Option<[String; 2]>,
    /// The group joined (`join`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub group: Option<u32>,
    /// The flight mode, as the autopilot names it (`preempted`,
    /// `uncontrolled`, `estimate_lost`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    /// The vehicle's own height, metres (`uncontrolled`, taken over).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub height_m: Option<f64>,
    /// A breach's distance, metres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
    /// The battery's charge, percent (`battery_low`, `battery_critical`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub remaining_pct: Option<f64>,
    /// The `[safety]` limit it is at or below, percent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub limit_pct: Option<f64>,
    /// How old its telemetry is, seconds (`stale`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub telemetry_age_s: Option<f64>,
    /// How long its estimate has been bad, seconds (`estimate_lost`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bad_for_s: Option<f64>,
    /// Its controller generation (`rejoin`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generation: Option<u32>,
    /// The signing handshake's step (`sent`, `confirmed`, `failed`) and the
    /// SETUP_SIGNING messages sent so far.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signing: Option<SigningStep>,
    /// It left its group as a failure (`lost`, `killed`): the controller
    /// reconfigured around it.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub failed: bool,
    /// What an applied command did (`command`): its reply.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub applied: Option<CommandReply>,
}

/// A step of the signing handshake with one vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SigningStep {
    /// What happened.
    pub state: SigningState,
    /// SETUP_SIGNING messages sent so far.
    pub attempts: u32,
}

/// Where the signing handshake with one vehicle stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SigningState {
    /// Our key sent (SETUP_SIGNING).
    Sent,
    /// Its frames are signed with our key.
    Confirmed,
    /// It never signed with our key.
    Failed,
}

/// What an applied operator command did: the API's answer, in the same
/// shape a field script reads (`{"holding": [1, 2]}`, `{"group": 3, ...}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged, deny_unknown_fields)]
pub enum CommandReply {
    /// `start`: the phase it was asked in.
    Started {
        /// Always true.
        ok: bool,
        /// The mission's phase.
        phase: String,
    },
    /// `dispatch`: the new group, its members and target.
    Dispatched {
        /// The new group.
        group: u32,
        /// Its members.
        uavs: Vec<u8>,
        /// Its target, `[north, east]`.
        target: [f64; 2],
    },
    /// `target`: the group and its new target.
    Retargeted {
        /// The group.
        group: u32,
        /// The new target, `[north, east]`.
        target: [f64; 2],
    },
    /// `join`: the vehicles and the group (nearest when absent).
    Joining {
        /// The vehicles.
        uavs: Vec<u8>,
        /// The group.
        group: Option<u32>,
    },
    /// `release`: the vehicles out of the swarm.
    Released {
        /// The vehicles.
        released: Vec<u8>,
    },
    /// `hold`: the vehicles braking in place.
    Holding {
        /// The vehicles.
        holding: Vec<u8>,
    },
    /// `resume`: the vehicles flying on.
    Resumed {
        /// The vehicles.
        resumed: Vec<u8>,
    },
    /// `land`: the vehicles sent down.
    Landing {
        /// The vehicles.
        landing: Vec<u8>,
    },
    /// `rtl`: the vehicles sent home.
    Rtl {
        /// The vehicles.
        rtl: Vec<u8>,
    },
    /// `kill`: the vehicles force-disarmed.
    Killed {
        /// The vehicles.
        killed: Vec<u8>,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_event_kind_serializes_as_its_name() {
        for k in MissionEventKind::ALL {
            assert_eq!(serde_json::to_value(k).ok(), Some(serde_json::json!(k.as_str())), "{k:?}");
            let back: MissionEventKind =
                serde_json::from_value(serde_json::json!(k.as_str())).expect("parses");
            assert_eq!(back, k);
        }
        let mut names: Vec<&str> = MissionEventKind::ALL.iter().map(|k| k.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), MissionEventKind::ALL.len());
        assert_eq!(format!("[{:<8}]", MissionEventKind::Lost), "[lost    ]");
    }

    #[test]
    fn a_command_reply_keeps_the_shape_field_scripts_read_and_parses_back() {
        let cases = [
            (
                CommandReply::Started { ok: true, phase: "connecting".into() },
                r#"{"ok":true,"phase":"connecting"}"#,
            ),
            (
                CommandReply::Dispatched { group: 4, uavs: vec![2, 3], target: [10.0, -5.0] },
                r#"{"group":4,"uavs":[2,3],"target":[10.0,-5.0]}"#,
            ),
            (CommandReply::Retargeted { group: 0, target: [1.0, 2.0] }, r#"{"group":0,"target":[1.0,2.0]}"#),
            (CommandReply::Joining { uavs: vec![5], group: None }, r#"{"uavs":[5],"group":null}"#),
            (CommandReply::Joining { uavs: vec![5], group: Some(1) }, r#"{"uavs":[5],"group":1}"#),
            (CommandReply::Released { released: vec![1] }, r#"{"released":[1]}"#),
            (CommandReply::Holding { holding: vec![1, 2] }, r#"{"holding":[1,2]}"#),
            (CommandReply::Resumed { resumed: vec![] }, r#"{"resumed":[]}"#),
            (CommandReply::Landing { landing: vec![3] }, r#"{"landing":[3]}"#),
            (CommandReply::Rtl { rtl: vec![3] }, r#"{"rtl":[3]}"#),
            (CommandReply::Killed { killed: vec![7] }, r#"{"killed":[7]}"#),
        ];
        for (reply, json) in cases {
            assert_eq!(serde_json::to_string(&reply).expect("serializes"), json);
            let back: CommandReply = serde_json::from_str(json).expect(json);
            assert_eq!(back, reply, "{json}");
        }
    }

    #[test]
    fn an_event_carries_its_facts_beside_its_words_and_only_those_it_has() {
        let e = MissionEvent::new(12.5, MissionEventKind::BatteryLow, Some(3), "battery 20 %")
            .with(EventFacts { remaining_pct: Some(20.0), limit_pct: Some(25.0), ..Default::default() });
        let v = serde_json::to_value(&e).expect("serializes");
        assert_eq!(
            v,
            serde_json::json!({"t_s": 12.5, "kind": "battery_low", "uav": 3, "detail": "battery 20 %",
                "remaining_pct": 20.0, "limit_pct": 25.0})
        );
        let back: MissionEvent = serde_json::from_value(v).expect("parses");
        assert_eq!(back, e);
        let plain = MissionEvent::new(1.0, MissionEventKind::Phase, None, "flying");
        let keys = serde_json::to_value(&plain).expect("serializes").as_object().map(|m| m.len());
        assert_eq!(keys, Some(4), "an event without facts is its four fields");
    }
}
