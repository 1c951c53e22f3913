//! Real autopilots flown by the commander binary: ArduCopter SITL and PX4
//! SIH processes (found through `ARDUPILOT_HOME` and `PX4_HOME_DIR`), one
//! mission with obstacles each, a copter SIGKILLed in flight in the
//! single-stack fleets; and real faults: a pilot's second ground station
//! taking one vehicle over mid-flight (ArduCopter LOITER, PX4 AUTO.LOITER,
//! sent on the truth channel), the ArduCopter mission flown in a 6 m/s
//! gusting wind (`SIM_WIND_*`), and the commander SIGKILLed mid-flight
//! (each vehicle's own failsafe takes it; a restarted commander leaves the
//! vehicles in the air alone and names them uncontrolled until the
//! operator's `join` takes them where they are), and one ArduCopter's GPS
//! switched off in flight (its EKF failsafe lands it; the commander takes
//! it out from its EKF_STATUS_REPORT), the operator's guarded kill of one
//! ArduCopter in flight (refused unconfirmed, then force-disarmed: it
//! falls), and the mission flown with MAVLink 2
//! signing: the commander sets its key on two fresh ArduCopters (SETUP_SIGNING
//! on SERIAL0) and flies them signed; a pymavlink probe on each copter's
//! SERIAL2 (a channel that enforces signing: ArduPilot takes anything on
//! channel 0) finds the vehicle's frames signed with the key, its unsigned
//! and wrongly signed PARAM_SET / COMMAND_LONG ignored, the keyed ones
//! obeyed; the key is in each instance's eeprom.bin.
//!
//! Why: the built-in autopilots share our assumptions; these are the real
//! flight stacks' arming, mode, frame and failsafe behaviour. Each flight is
//! judged twice: by the commander's run folder and exit status, and by a
//! channel the commander does not use (ArduCopter's SERIAL1 TCP port, PX4's
//! GCS link): final positions within the arrival radius + 1 m of the target,
//! no pair closer than `min_separation_m` while both are flying (2 m up or
//! more; sampled at 10 Hz, each report run forward by its own velocity to
//! the common instant), every survivor armed
//! in its hold mode (LOITER / AUTO.LOITER) after the commander exits, the
//! kill declared lost within `link_timeout_s` + 0.5 s.
//!
//! The loss delay: the kill instant is taken just before SIGKILL; the loss
//! instant is when the commander's `lost` log line (JSON on stderr, read
//! line by line by a thread) reached this process. Both are this process's
//! monotonic clock, so no clock is related to another; the pipe adds
//! microseconds, and the measured delay is an upper bound.
//!
//! The takeover: the preempted vehicle must stay in the pilot's mode on its
//! own channel to the end (never switched back), the commander must log it
//! preempted within one heartbeat period (1 s) + 0.5 s of the mode command
//! being sent (an upper bound: the vehicle switches when the command
//! arrives), and it stays in the separation check with the others (it is
//! still in the air: the commander must keep its neighbours clear of it).
//! An ArduCopter in LOITER without RC descends and lands (see below): it is
//! an obstacle until it is down.
//!
//! Reported, not asserted: each survivor's height over 3 s in its hold mode.
//! ArduCopter's LOITER in SITL (no RC, throttle channel low) descends at the
//! pilot's full rate and lands; PX4's AUTO.LOITER holds.
//!
//! Without the builds each test prints `SKIPPED: <test>: <why>` on stderr
//! (uncaptured, so it shows in a passing run) and passes. Each flight
//! prints one result line with its figures.
//!
//! This binary has its own `main` (libtest-mimic, libtest's arguments and
//! output): every flight gets a thread and waits for a place in the air
//! (`flight_slot`: two at once, one PX4 fleet at a time, PX4 first), so the
//! serialized PX4 flights start early instead of waiting at the end.

mod common;
#[path = "realsitl/sites.rs"]
mod sites;

use common::autopilots::*;
use sites::arducopter_two_sites_two_each_cross_and_all_arrive;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use swarmcore::frame::{Geodetic, NedFrame};
use swarmcore::link::codec::SigningKey;

/// The mission frame origin and instance 0's home (ArduPilot's CMAC).
const ORIGIN: Home = Home { lat: -35.363261, lon: 149.165230, alt: 584.0 };
/// Homes are this far apart, east (more than the minimum separation).
const HOME_SPACING_M: f64 = 8.0;
/// The group's target, `[north, east]` metres (about 60 m from the homes).
const TARGET: (f64, f64) = (50.0, 45.0);
const ARRIVAL_RADIUS_M: f64 = 6.0;
const MIN_SEPARATION_M: f64 = 3.0;
const LINK_TIMEOUT_S: f64 = 3.0;
/// The kill comes this long after the group formed (the group is under way).
const KILL_AFTER_FORMED: Duration = Duration::from_secs(8);
/// So does the pilot's takeover.
const TAKEOVER_AFTER_FORMED: Duration = Duration::from_secs(8);
/// The commander must see a takeover within one heartbeat period (1 s)
/// and this margin (its control tick, the scheduler) after the command.
const PREEMPT_LIMIT_S: f64 = 1.0 + 0.5;
/// The wind: 6 m/s from the west-north-west, gusting +-2 m/s, the same
/// at every height (SIM_WIND_T 1: no square-law reduction below
/// SIM_WIND_T_ALT, which would leave about 2.4 m/s at 10 m).
const WIND: &[(&str, f64)] =
    &[("SIM_WIND_SPD", 6.0), ("SIM_WIND_DIR", 290.0), ("SIM_WIND_TURB", 2.0), ("SIM_WIND_T", 1.0)];
/// Wall-time bound of one flight (the commander stops itself at
/// `max_duration_s` = 300 s of mission time before this).
const FLIGHT_LIMIT: Duration = Duration::from_secs(360);
/// Height above home from which a vehicle counts as flying for the
/// separation check.
const AIRBORNE_M: f64 = 2.0;

/// A truth report older than this is not used for separation.
const FRESH: Duration = Duration::from_millis(600);

/// ArduCopter's LOITER custom mode.
const AP_LOITER: u32 = 5;
/// ArduCopter's GUIDED and RTL custom modes.
const AP_GUIDED: u32 = 4;
const AP_RTL: u32 = 6;
/// PX4's OFFBOARD (main mode 6) and AUTO.RTL (main 4, sub 5).
const PX4_OFFBOARD: u32 = 6 << 16;
const PX4_AUTO_RTL: u32 = (5 << 24) | (4 << 16);
/// The failsafes sitl/ardupilot.sh and sitl/px4.sh set for a commander
/// crash: ArduCopter RTL 5 s after the last GCS heartbeat; PX4 Hold 1 s
/// (COM_OF_LOSS_T) after the last setpoint, Return 10 s (COM_DL_LOSS_T)
/// after the last GCS heartbeat.
const AP_FAILSAFE: &[(&str, f64)] = &[("FS_GCS_ENABLE", 1.0), ("FS_GCS_TIMEOUT", 5.0)];
const PX4_FAILSAFE: &[(&str, f64)] = &[("COM_OBL_RC_ACT", 5.0), ("NAV_DLL_ACT", 2.0)];
/// The commander dies this long after the group formed.
const COMMANDER_KILL_AFTER_FORMED: Duration = Duration::from_secs(8);
/// The restarted commander starts this long after the kill and runs this long.
const RESTART_AFTER_KILL: Duration = Duration::from_secs(15);
const RESTART_RUNS: Duration = Duration::from_secs(25);
/// The operator's `join` of every vehicle still flying comes this long
/// after the restart (before their RTL / Return lands them).
const JOIN_AFTER_RESTART: Duration = Duration::from_secs(5);
/// A vehicle counts as flying for the join at this height above home (truth).
const JOIN_MIN_HEIGHT_M: f64 = 3.0;
/// The GPS loss comes this long after the group formed.
const GPS_LOSS_AFTER_FORMED: Duration = Duration::from_secs(8);
/// The low battery comes this long after the group formed: its pack is
/// shrunk (BATT_CAPACITY) to read this fraction remaining of what it used.
const BATTERY_LOW_AFTER_FORMED: Duration = Duration::from_secs(8);
const BATTERY_LOW_READS: f32 = 0.24;
const AP_LAND: u32 = 9;
/// The simulator's GPS switch: 4.7 calls it SIM_GPS1_ENABLE (0 = off),
/// earlier versions SIM_GPS_DISABLE (1 = off); the unknown one is ignored.
const GPS_OFF: &[(&str, f32)] = &[("SIM_GPS1_ENABLE", 0.0), ("SIM_GPS_DISABLE", 1.0)];
/// The commander must take the vehicle out within this long of the GPS
/// going off (the EKF dead reckons for some seconds first).
const ESTIMATE_LOST_LIMIT_S: f64 = 30.0;
/// PX4's AUTO.LOITER: main mode AUTO (4) in bits 16-23, sub mode LOITER (3)
/// in bits 24-31.
const PX4_AUTO_LOITER: u32 = (3 << 24) | (4 << 16);
/// The signed flight's passphrase (the key is its SHA-256) and the
/// intruder's.
const SIGNING_PASSPHRASE: &str = "swarmcore realsitl field key";
const WRONG_PASSPHRASE: &str = "not the field key";
/// The signing probe starts this long after the group formed (in flight).
const PROBE_AFTER_FORMED: Duration = Duration::from_secs(2);
/// Wall-time bound of one probe run.
const PROBE_LIMIT: Duration = Duration::from_secs(60);

fn say(line: &str) {
    // The raw stderr handle, which libtest does not capture.
    let _ = writeln!(std::io::stderr(), "{line}");
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Stack {
    ArduCopter,
    Px4,
}

/// One vehicle of a flight: its stack and instance number (sysid = instance + 1).
#[derive(Debug, Clone, Copy)]
struct Spec {
    stack: Stack,
    instance: u8,
}

/// The faults of one flight.
#[derive(Debug, Clone, Copy, Default)]
struct Plan {
    /// SIGKILL this vehicle (index into the specs) after the group formed.
    kill: Option<usize>,
    /// A pilot switches this vehicle to its LOITER after the group formed.
    takeover: Option<usize>,
    /// More ArduCopter parameters (the simulator's wind), checked back on
    /// each copter's truth channel.
    ap_params: &'static [(&'static str, f64)],
    /// This ArduCopter's GPS is switched off (PARAM_SET on its truth
    /// channel) after the group formed.
    gps_loss: Option<usize>,
    /// Fly signed (`[signing]` with `setup_on_vehicle`, `require_signed`),
    /// and probe each ArduCopter's SERIAL2 in flight (ArduCopter only).
    signing: bool,
    /// The operator kills this vehicle (`POST /v1/kill`, first without the
    /// confirmation, which must be refused with nothing sent) after the
    /// group formed.
    operator_kill: Option<usize>,
    /// This ArduCopter's battery reads 24 % after the group formed: its
    /// BATT_CAPACITY set from its charge used so far (PARAM_SET on its
    /// truth channel); it then drains on (about 28 A) to the critical 15 %.
    battery_low: Option<usize>,
}

struct Vehicle {
    spec: Spec,
    sysid: u8,
    port: u16,
    home: Home,
    // Dropped before the instance: the reader stops, then the process dies.
    truth: Truth,
    proc: Instance,
}

fn mission_toml(name: &str, vehicles: &[Vehicle]) -> String {
    let mut s = format!(
        r#"# Written by tests/realsitl.rs.
[mission]
name = "{name}"
rate_hz = 10.0
origin = [{lat}, {lon}, {alt}]
start = "auto"
connect_timeout_s = 120.0
takeoff_timeout_s = 120.0
takeoff_stagger_s = 2.0
on_arrival = "hold"
exit_when_done = true
max_duration_s = 300.0

[api]
bind = "127.0.0.1:0"

[safety]
geofence = [[-20.0, -20.0], [-20.0, 80.0], [80.0, 80.0], [80.0, -20.0]]
geofence_margin_m = 3.0
alt_floor_m = 3.0
alt_ceiling_m = 40.0
speed_cap_mps = 5.0
min_separation_m = {MIN_SEPARATION_M}
link_timeout_s = {LINK_TIMEOUT_S}
stale_telemetry_s = 1.5
rejoin = "operator"

[world]
# Two obstacles across the way from the homes to the target.
[[world.obstacles]]
kind = "circle"
center = [20.0, 21.0]
radius_m = 4.0

[[world.obstacles]]
kind = "box"
min = [32.0, 36.0]
max = [38.0, 42.0]

[controller]
v_max_mps = 3.0
a_max_mps2 = 2.5
arrival_radius_m = {ARRIVAL_RADIUS_M}

[[groups]]
id = 0
target = [{tn}, {te}]
cruise_alt_m = 10.0
"#,
        lat = ORIGIN.lat,
        lon = ORIGIN.lon,
        alt = ORIGIN.alt,
        tn = TARGET.0,
        te = TARGET.1,
    );
    for v in vehicles {
        let ap = match v.spec.stack {
            Stack::ArduCopter => "ardupilot",
            Stack::Px4 => "px4",
        };
        s.push_str(&format!(
            "\n[[vehicles]]\nsysid = {}\nendpoint = \"udpin:127.0.0.1:{}\"\nautopilot = \"{ap}\"\n",
            v.sysid, v.port
        ));
    }
    s
}

/// A line of the commander's stderr and when it arrived.
struct Line {
    at: Instant,
    text: String,
}

impl AsRef<str> for Line {
    fn as_ref(&self) -> &str {
        &self.text
    }
}

fn spawn_commander(
    config: &Path,
    out: &Path,
) -> Result<(Child, mpsc::Receiver<Line>, std::thread::JoinHandle<String>), String> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_swarmcore"))
        .args(["--log-format", "json", "run", "--no-status", "--api", "127.0.0.1:0", "--config"])
        .arg(config)
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "info")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start the commander: {e}"))?;
    let (tx, rx) = mpsc::channel();
    let stderr = child.stderr.take().ok_or("no commander stderr")?;
    std::thread::spawn(move || {
        for text in BufReader::new(stderr).lines().map_while(Result::ok) {
            if tx.send(Line { at: Instant::now(), text }).is_err() {
                break;
            }
        }
    });
    let mut stdout = child.stdout.take().ok_or("no commander stdout")?;
    let out_thread = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    Ok((child, rx, out_thread))
}

/// Fails the flight with what is needed to see why: the failures, the
/// commander's stdout and last 40 stderr lines, each autopilot's log tail,
/// and the run folder kept on disk.
fn post_mortem(
    test: &str,
    failures: &[String],
    stdout: &str,
    log: &[impl AsRef<str>],
    vehicles: &[Vehicle],
    work: tempfile::TempDir,
) -> ! {
    let tail: Vec<&str> = log[log.len().saturating_sub(40)..].iter().map(AsRef::as_ref).collect();
    let tail = tail.join("\n");
    let mut why = format!(
        "{test} failed: {}\n--- commander stdout\n{stdout}\n--- commander stderr (last 40)\n{tail}",
        failures.join("\n"),
    );
    for v in vehicles {
        why.push_str(&format!(
            "\n--- {} (home {:.7},{:.7}) log tail\n{}",
            v.proc.name,
            v.home.lat,
            v.home.lon,
            v.proc.log_tail(15)
        ));
    }
    let kept = work.keep();
    panic!("{why}\nrun folder kept: {}", kept.display());
}

/// What one flight measured.
#[derive(Default)]
struct Measured {
    failures: Vec<String>,
    notes: Vec<String>,
}

impl Measured {
    fn check(&mut self, ok: bool, what: String) {
        if ok {
            self.notes.push(what);
        } else {
            self.failures.push(what);
        }
    }
}

fn position(fix: &Fix, now: Instant) -> [f64; 3] {
    let (n, e) = ORIGIN.ne_of(fix.lat, fix.lon);
    let dt = now.saturating_duration_since(fix.at).as_secs_f64();
    [n + fix.vn * dt, e + fix.ve * dt, fix.rel_alt_m]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn hold_mode(stack: Stack) -> u32 {
    match stack {
        Stack::ArduCopter => AP_LOITER,
        Stack::Px4 => PX4_AUTO_LOITER,
    }
}

/// Flights in the air at once. Why two: a flight of 2-10 real copters takes
/// 0.3-0.5 of a core here, so two share the 2-core machine with their
/// commanders.
const FLIGHTS_AT_ONCE: usize = 2;
/// The longest a flight waits for its place: every other flight's limit.
const SLOT_WAIT_LIMIT: Duration = Duration::from_secs(20 * 360);

/// The flights in the air and those waiting for a PX4 place.
struct Slots {
    flying: usize,
    px4_flying: bool,
    px4_waiting: usize,
}
static SLOTS: std::sync::Mutex<Slots> =
    std::sync::Mutex::new(Slots { flying: 0, px4_flying: false, px4_waiting: 0 });
static SLOT_FREED: std::sync::Condvar = std::sync::Condvar::new();
/// When the flights' threads started (set by `main`).
static STARTED: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
/// How long after the start an ArduCopter flight first asks for a place.
const PX4_FIRST_GRACE: Duration = Duration::from_secs(1);

/// A flight's place in the air (see `flight_slot`), given back on drop.
struct FlightSlot {
    px4: bool,
}

impl Drop for FlightSlot {
    fn drop(&mut self) {
        let mut s = SLOTS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        s.flying -= 1;
        if self.px4 {
            s.px4_flying = false;
        }
        SLOT_FREED.notify_all();
    }
}

/// Waits for this flight's place: `FLIGHTS_AT_ONCE` flights at a time, at
/// most one of them with a PX4 fleet, and a waiting PX4 flight before an
/// ArduCopter one. Why one PX4 fleet: SIH is its own real-time physics, and
/// two PX4 fleets beside the other flight on two cores starve it (the EKF2
/// accelerometer error in the climb that CI met, `ESTIMATOR_STATUS` 0x8c1,
/// came back with one fleet at a time: it followed arming 2-3.5 s after GPS
/// fusion, which the session's PX4 estimate settle now prevents). Why PX4
/// first: those flights go one at a time, so they start as early as they
/// can while the ArduCopter ones fill the other place. A flight that failed
/// in its place poisons nothing: the place is given back as it unwinds.
fn flight_slot(test: &str, specs: &[Spec]) -> FlightSlot {
    let px4 = specs.iter().any(|s| s.stack == Stack::Px4);
    let asked = Instant::now();
    if !px4 {
        // Every flight's thread starts at once; the PX4 ones are seen
        // waiting before an ArduCopter one takes the first places.
        let started = *STARTED.get_or_init(Instant::now);
        std::thread::sleep(PX4_FIRST_GRACE.saturating_sub(started.elapsed()));
    }
    let mut s = SLOTS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if px4 {
        s.px4_waiting += 1;
    }
    loop {
        let free = s.flying < FLIGHTS_AT_ONCE;
        let mine = if px4 { free && !s.px4_flying } else { free && (s.px4_waiting == 0 || s.px4_flying) };
        if mine {
            break;
        }
        let waited = asked.elapsed();
        assert!(waited < SLOT_WAIT_LIMIT, "{test}: no place to fly in {waited:?}");
        s = SLOT_FREED
            .wait_timeout(s, Duration::from_secs(1))
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .0;
    }
    s.flying += 1;
    if px4 {
        s.px4_waiting -= 1;
        s.px4_flying = true;
    }
    drop(s);
    say(&format!("realsitl {test}: flying (waited {:.0} s for a place)", asked.elapsed().as_secs_f64()));
    FlightSlot { px4 }
}

/// Starts the fleet of `specs` (ArduCopter with `ap_params`, PX4 with
/// `px4_params` more), each with its truth channel, once this flight has
/// its place (`flight_slot`; keep it until the vehicles are dropped); `None`
/// (after the skip notice) when a build it needs is missing.
fn start_fleet(
    test: &str,
    specs: &[Spec],
    ap_params: &[(&str, f64)],
    px4_params: &[(&str, f64)],
    truth_key: Option<&SigningKey>,
) -> Option<(tempfile::TempDir, Vec<Vehicle>, FlightSlot)> {
    // The builds this flight needs, or the skip notice.
    let need_ap = specs.iter().any(|s| s.stack == Stack::ArduCopter);
    let need_px4 = specs.iter().any(|s| s.stack == Stack::Px4);
    let ap = if need_ap {
        match ArduPilotBuild::from_env() {
            Ok(b) => Some(b),
            Err(why) => {
                say(&format!("SKIPPED: {test}: {why}"));
                return None;
            }
        }
    } else {
        None
    };
    let px4 = if need_px4 {
        match Px4Build::from_env() {
            Ok(b) => Some(b),
            Err(why) => {
                say(&format!("SKIPPED: {test}: {why}"));
                return None;
            }
        }
    } else {
        None
    };

    let slot = flight_slot(test, specs);
    let work =
        tempfile::Builder::new().prefix(&format!("realsitl-{test}-")).tempdir_in("/tmp").expect("temp dir");
    let mut vehicles: Vec<Vehicle> = Vec::new();
    for (k, spec) in specs.iter().enumerate() {
        let sysid = spec.instance + 1;
        let home = ORIGIN.offset(0.0, HOME_SPACING_M * k as f64);
        let port = free_udp_port();
        let (proc, truth) = match (spec.stack, &ap, &px4) {
            (Stack::ArduCopter, Some(b), _) => {
                let p = start_arducopter_with(b, spec.instance, sysid, home, port, ap_params)
                    .expect("start arducopter");
                let truth = match truth_key {
                    Some(k) => Truth::ardupilot_serial1_signed(spec.instance, sysid, k.clone()),
                    None => Truth::ardupilot_serial1(spec.instance, sysid),
                };
                (p, truth)
            }
            (Stack::Px4, _, Some(b)) => {
                let sock = truth_socket().expect("truth socket");
                let gcs = sock.local_addr().expect("truth addr").port();
                let p = start_px4_with(b, spec.instance, home, port, gcs, px4_params).expect("start px4");
                (p, Truth::udp(sock, sysid))
            }
            _ => unreachable!("builds resolved above"),
        };
        vehicles.push(Vehicle { spec: *spec, sysid, port, home, truth, proc });
    }
    Some((work, vehicles, slot))
}

fn fly(test: &str, specs: &[Spec], plan: Plan) {
    let kill = plan.kill;
    let key = plan.signing.then(|| SigningKey::from_passphrase(SIGNING_PASSPHRASE));
    let Some((work, mut vehicles, _slot)) = start_fleet(test, specs, plan.ap_params, &[], key.as_ref())
    else {
        return;
    };
    let wall = Instant::now();
    // The probe's Python, made (or found) while the copters boot.
    let probe_python = if plan.signing {
        match common::python::bootstrap_venv(
            &common::python::manifest_dir().join("sitl/harness/requirements.txt"),
        ) {
            Ok(p) => Some(p),
            Err(e) => panic!("{test}: the pymavlink venv for the signing probe: {e}"),
        }
    } else {
        None
    };
    let config = work.path().join("mission.toml");
    let mut toml = mission_toml(test, &vehicles);
    if plan.signing {
        toml.push_str(&format!(
            "\n[signing]\npassphrase = \"{SIGNING_PASSPHRASE}\"\nrequire_signed = true\nsetup_on_vehicle = true\n"
        ));
    }
    std::fs::write(&config, toml).expect("write mission");
    let run_dir = work.path().join("run");
    let (mut commander, lines, out_thread) = spawn_commander(&config, &run_dir).expect("commander");

    let mut m = Measured::default();
    let mut log: Vec<Line> = Vec::new();
    let mut formed_at: Option<Instant> = None;
    let mut killed: Option<(usize, Instant)> = None;
    // The takeover: the vehicle, when its mode command was first sent, and
    // the last send (repeated every 0.5 s until its channel shows the mode).
    let mut took: Option<(usize, Instant, Instant)> = None;
    let mut preempted: Vec<(u8, Instant)> = Vec::new();
    let mut arrived_at: Option<Instant> = None;
    let mut last_param_ask: Option<Instant> = None;
    let mut lost: Vec<(u8, Instant)> = Vec::new();
    // The GPS loss: the vehicle, when its PARAM_SET was first and last sent.
    let mut gps_off: Option<(usize, Instant, Instant)> = None;
    let mut estimate_lost: Vec<(u8, Instant, String)> = Vec::new();
    // The low battery: the vehicle, when BATT_CAPACITY was first and last
    // sent, and the capacity; the commander's battery events (sysid, when,
    // kind, text).
    let mut batt_set: Option<(usize, Instant, Instant, f32)> = None;
    let mut battery_events: Vec<(u8, Instant, String, String)> = Vec::new();
    let mut closest: Option<(f64, u8, u8, f64)> = None;
    // Both truth fixes at the closest approach, to tell a real approach
    // from an estimate's jump in the report.
    let mut closest_fixes: Option<(Fix, Fix, Instant)> = None;
    let mut samples = 0u64;
    let mut exit = None;
    // The commander's API (from its log) and the operator's kill: the
    // vehicle and when the confirmed kill was answered.
    let mut api: Option<String> = None;
    let mut op_killed: Option<(usize, Instant)> = None;
    // The signing probes, one thread each (bounded by PROBE_LIMIT).
    let mut probes: Vec<(u8, std::thread::JoinHandle<Result<String, String>>)> = Vec::new();
    // Bounded: FLIGHT_LIMIT of wall time, 10 Hz.
    while wall.elapsed() < FLIGHT_LIMIT {
        while let Ok(l) = lines.try_recv() {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&l.text) {
                let f = &v["fields"];
                let msg = f["message"].as_str().unwrap_or_default();
                if f["kind"] == "lost" {
                    lost.push((f["uav"].as_u64().unwrap_or(0) as u8, l.at));
                }
                if f["kind"] == "preempted" {
                    preempted.push((f["uav"].as_u64().unwrap_or(0) as u8, l.at));
                }
                if f["kind"] == "estimate_lost" {
                    estimate_lost.push((f["uav"].as_u64().unwrap_or(0) as u8, l.at, msg.to_string()));
                }
                if let Some(kind) = f["kind"].as_str().filter(|k| k.starts_with("battery_")) {
                    let uav = f["uav"].as_u64().unwrap_or(0) as u8;
                    battery_events.push((uav, l.at, kind.to_string(), msg.to_string()));
                }
                if f["kind"] == "arrived" && arrived_at.is_none() {
                    arrived_at = Some(l.at);
                }
                if msg.contains("formed with") && formed_at.is_none() {
                    formed_at = Some(l.at);
                }
                if msg == "API listening" {
                    api = f["local"].as_str().map(|a| format!("http://{a}"));
                }
            }
            log.push(l);
        }
        let now = Instant::now();
        // Separation over the vehicles still flying (the killed one until
        // its kill; the one without GPS until then: its reports are its
        // drifting estimate, not where it is).
        let fixes: Vec<(u8, Option<Fix>)> = vehicles
            .iter()
            .enumerate()
            .filter(|(k, _)| killed.is_none_or(|(kk, _)| kk != *k))
            .filter(|(k, _)| op_killed.is_none_or(|(kk, _)| kk != *k))
            .filter(|(k, _)| gps_off.is_none_or(|(kk, ..)| kk != *k))
            .map(|(_, v)| (v.sysid, v.truth.seen().fix.filter(|f| now.duration_since(f.at) < FRESH)))
            .collect();
        for (a, (ia, fa)) in fixes.iter().enumerate() {
            for (ib, fb) in &fixes[a + 1..] {
                // In flight only: on the ground before take-off a PX4 SIH's
                // position estimate wanders by metres (seen 3.87 m apart at
                // 0.0 / 0.5 m up for homes 8 m apart) while the vehicle stands.
                let flying = |f: &Fix| f.rel_alt_m >= AIRBORNE_M;
                if let (Some(fa), Some(fb)) = (fa.filter(flying), fb.filter(flying)) {
                    samples += 1;
                    let d = dist(position(&fa, now), position(&fb, now));
                    if closest.is_none_or(|c| d < c.0) {
                        closest = Some((d, *ia, *ib, wall.elapsed().as_secs_f64()));
                        closest_fixes = Some((fa, fb, now));
                    }
                }
            }
        }
        if let (Some(py), Some(t), true) = (&probe_python, formed_at, probes.is_empty()) {
            if now.duration_since(t) >= PROBE_AFTER_FORMED {
                for v in vehicles.iter().filter(|v| v.spec.stack == Stack::ArduCopter) {
                    probes.push((v.sysid, spawn_probe(py, v.spec.instance, v.sysid)));
                }
            }
        }
        if let (Some(k), Some(t), None) = (kill, formed_at, killed) {
            if now.duration_since(t) >= KILL_AFTER_FORMED {
                killed = Some((k, vehicles[k].proc.kill()));
            }
        }
        if let (Some(k), Some(t), None, Some(base)) = (plan.operator_kill, formed_at, op_killed, &api) {
            if now.duration_since(t) >= KILL_AFTER_FORMED {
                op_killed = Some((k, operator_kill(&mut m, base, &vehicles[k])));
            }
        }
        // The pilot's ground station on the truth channel: DO_SET_MODE to
        // LOITER, again every 0.5 s (for 5 s at most) until the vehicle's
        // own heartbeat shows it.
        if let (Some(k), Some(t)) = (plan.takeover, formed_at) {
            let v = &vehicles[k];
            let want = hold_mode(v.spec.stack);
            let shown = took.is_some_and(|(_, t0, _)| {
                v.truth.seen().changes.iter().any(|b| b.at >= t0 && b.custom_mode == want)
            });
            let due = match took {
                None => now.duration_since(t) >= TAKEOVER_AFTER_FORMED,
                Some((_, t0, last)) => {
                    !shown
                        && now.duration_since(last) >= Duration::from_millis(500)
                        && now.duration_since(t0) < Duration::from_secs(5)
                }
            };
            if due {
                let sent = Instant::now();
                if let Err(e) = v.truth.set_mode(v.spec.stack == Stack::Px4, want) {
                    m.notes.push(format!("takeover send: {e}"));
                }
                took = Some(took.map_or((k, sent, sent), |(k, t0, _)| (k, t0, sent)));
            }
        }
        // The GPS switched off on its own channel: PARAM_SET, again every
        // 1 s (for 5 s at most) until the copter's PARAM_VALUE shows it.
        if let (Some(k), Some(t)) = (plan.gps_loss, formed_at) {
            let v = &vehicles[k];
            let shown = gps_off.is_some_and(|(_, t0, _)| {
                v.truth.seen().params.iter().any(|(n, val)| n == GPS_OFF[0].0 && *val == GPS_OFF[0].1)
                    && t0.elapsed() > Duration::ZERO
            });
            let due = match gps_off {
                None => now.duration_since(t) >= GPS_LOSS_AFTER_FORMED,
                Some((_, t0, last)) => {
                    !shown
                        && now.duration_since(last) >= Duration::from_secs(1)
                        && now.duration_since(t0) < Duration::from_secs(5)
                }
            };
            if due {
                let sent = Instant::now();
                for (name, value) in GPS_OFF {
                    if let Err(e) = v.truth.set_param(name, *value) {
                        m.notes.push(format!("gps off send: {e}"));
                    }
                }
                gps_off = Some(gps_off.map_or((k, sent, sent), |(k, t0, _)| (k, t0, sent)));
            }
        }
        // The low battery on its own channel: PARAM_SET, again every 1 s
        // (for 5 s at most) until the copter's PARAM_VALUE shows it.
        if let (Some(k), Some(t)) = (plan.battery_low, formed_at) {
            let v = &vehicles[k];
            let seen = v.truth.seen();
            let shown = batt_set
                .is_some_and(|(.., cap)| seen.param("BATT_CAPACITY").is_some_and(|c| (c - cap).abs() < 1.0));
            let due = match batt_set {
                None => {
                    now.duration_since(t) >= BATTERY_LOW_AFTER_FORMED && seen.battery_consumed_mah.is_some()
                }
                Some((_, t0, last, _)) => {
                    !shown
                        && now.duration_since(last) >= Duration::from_secs(1)
                        && now.duration_since(t0) < Duration::from_secs(5)
                }
            };
            if due {
                let used = seen.battery_consumed_mah.unwrap_or(0) as f32;
                let cap = batt_set.map_or((used / (1.0 - BATTERY_LOW_READS)).round(), |(.., c)| c);
                if let Err(e) = v.truth.set_param("BATT_CAPACITY", cap) {
                    m.notes.push(format!("battery send: {e}"));
                }
                let sent = Instant::now();
                if batt_set.is_none() {
                    m.notes
                        .push(format!("#{}: {used:.0} mAh used, BATT_CAPACITY set to {cap:.0} mAh", v.sysid));
                }
                batt_set = Some(batt_set.map_or((k, sent, sent, cap), |(k, t0, _, c)| (k, t0, sent, c)));
            }
        }
        // The wind parameters, read back from each copter (every 2 s until
        // every one has answered).
        if !plan.ap_params.is_empty()
            && last_param_ask.is_none_or(|t| now.duration_since(t) > Duration::from_secs(2))
        {
            last_param_ask = Some(now);
            for v in vehicles.iter().filter(|v| v.spec.stack == Stack::ArduCopter) {
                let seen = v.truth.seen();
                for (name, _) in plan.ap_params {
                    if seen.param(name).is_none() {
                        let _ = v.truth.request_param(name);
                    }
                }
            }
        }
        match commander.try_wait() {
            Ok(Some(status)) => {
                exit = Some(status);
                break;
            }
            Ok(None) => {}
            Err(e) => {
                m.failures.push(format!("waiting for the commander: {e}"));
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if exit.is_none() {
        m.failures.push(format!("the commander did not finish within {FLIGHT_LIMIT:?}; killed"));
        let _ = commander.kill();
        let _ = commander.wait();
    }
    let stdout = out_thread.join().unwrap_or_default();
    while let Ok(l) = lines.recv_timeout(Duration::from_millis(500)) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&l.text) {
            if v["fields"]["kind"] == "lost" {
                lost.push((v["fields"]["uav"].as_u64().unwrap_or(0) as u8, l.at));
            }
            if v["fields"]["kind"] == "preempted" {
                preempted.push((v["fields"]["uav"].as_u64().unwrap_or(0) as u8, l.at));
            }
            if v["fields"]["kind"] == "estimate_lost" {
                let msg = v["fields"]["message"].as_str().unwrap_or_default().to_string();
                estimate_lost.push((v["fields"]["uav"].as_u64().unwrap_or(0) as u8, l.at, msg));
            }
        }
        log.push(l);
    }
    let flight_s = wall.elapsed().as_secs_f64();
    // The hold mode is held by the autopilots now: give their heartbeats and
    // position reports a moment to show it.
    std::thread::sleep(Duration::from_millis(1500));

    if let Some(s) = exit {
        m.check(s.success(), format!("commander exit {s}"));
    }
    m.check(
        formed_at.is_some(),
        format!(
            "group formed at {:.0} s",
            formed_at.map(|t| t.duration_since(wall).as_secs_f64()).unwrap_or(f64::NAN)
        ),
    );
    if let (Some(f), Some(a)) = (formed_at, arrived_at) {
        m.notes.push(format!("arrived {:.1} s after the group formed", a.duration_since(f).as_secs_f64()));
        // How hard the copters leaned on the way (the wind's mark, beside
        // the calm run's): mean tilt from the group's forming to arrival.
        for v in vehicles.iter().filter(|v| v.spec.stack == Stack::ArduCopter) {
            let t: Vec<f64> =
                v.truth.seen().tilt.iter().filter(|(at, _)| *at >= f && *at <= a).map(|(_, d)| *d).collect();
            if !t.is_empty() {
                let mean = t.iter().sum::<f64>() / t.len() as f64;
                m.notes.push(format!("#{} mean tilt {mean:.1} deg ({} samples)", v.sysid, t.len()));
            }
        }
    }

    // The kill and its loss.
    let killed_sysid = killed.map(|(k, _)| vehicles[k].sysid);
    match (kill, killed) {
        (Some(_), None) => m.failures.push("the planned kill never came (no group formed?)".into()),
        (_, Some((k, t_kill))) => {
            let sysid = vehicles[k].sysid;
            match lost.iter().find(|(u, t)| *u == sysid && *t >= t_kill) {
                Some((_, t_lost)) => {
                    let d = t_lost.duration_since(t_kill).as_secs_f64();
                    m.check(
                        d <= LINK_TIMEOUT_S + 0.5,
                        format!(
                            "#{sysid} SIGKILLed at {:.0} s, declared lost {d:.2} s later (limit {:.1})",
                            t_kill.duration_since(wall).as_secs_f64(),
                            LINK_TIMEOUT_S + 0.5
                        ),
                    );
                }
                None => m.failures.push(format!("#{sysid} was killed but never declared lost")),
            }
        }
        (None, None) => {}
    }
    let false_losses: Vec<u8> = lost.iter().map(|(u, _)| *u).filter(|u| Some(*u) != killed_sysid).collect();
    m.check(false_losses.is_empty(), format!("false losses: {false_losses:?}"));

    // The operator's kill, by the vehicle's own channel.
    match (plan.operator_kill, op_killed) {
        (Some(_), None) => m.failures.push("the planned operator kill never came (no group formed?)".into()),
        (_, Some((k, t_kill))) => {
            let v = &vehicles[k];
            let seen = v.truth.seen();
            let disarmed = seen.changes.iter().find(|b| b.at >= t_kill && !b.armed);
            match disarmed {
                Some(b) => {
                    let d = b.at.duration_since(t_kill).as_secs_f64();
                    m.check(
                        d <= 3.0,
                        format!("#{} truth: disarmed {d:.2} s after the kill (limit 3)", v.sysid),
                    );
                }
                None => m
                    .failures
                    .push(format!("#{}: its channel never showed it disarmed after the kill", v.sysid)),
            }
            match seen.fix {
                Some(f) => m.check(
                    f.rel_alt_m < 1.0,
                    format!("#{} truth: {:.1} m above home at the end (it fell)", v.sysid, f.rel_alt_m),
                ),
                None => m.failures.push(format!("#{}: no position on its channel", v.sysid)),
            }
        }
        (None, None) => {}
    }

    // The takeover, by the vehicle's own channel and the commander's log.
    let took_sysid = took.map(|(k, ..)| vehicles[k].sysid);
    match (plan.takeover, took) {
        (Some(_), None) => m.failures.push("the planned takeover never came (no group formed?)".into()),
        (_, Some((k, t_sent, _))) => {
            let v = &vehicles[k];
            let want = hold_mode(v.spec.stack);
            let seen = v.truth.seen();
            let after: Vec<&Beat> = seen.changes.iter().filter(|b| b.at >= t_sent).collect();
            match after.iter().position(|b| b.custom_mode == want) {
                Some(i) => {
                    let t_mode = after[i].at.duration_since(t_sent).as_secs_f64();
                    let later: Vec<String> = after[i + 1..]
                        .iter()
                        .filter(|b| b.custom_mode != want)
                        .map(|b| {
                            format!(
                                "{:#x} at {:.0} s",
                                b.custom_mode,
                                b.at.duration_since(wall).as_secs_f64()
                            )
                        })
                        .collect();
                    m.check(
                        later.is_empty(),
                        format!(
                            "#{} truth: in {want:#x} {t_mode:.2} s after the pilot's command at {:.0} s, never switched back (later modes {later:?})",
                            v.sysid,
                            t_sent.duration_since(wall).as_secs_f64()
                        ),
                    );
                }
                None => m.failures.push(format!(
                    "#{}: its channel never showed the pilot's mode {want:#x} (mode changes {:?})",
                    v.sysid,
                    after.iter().map(|b| b.custom_mode).collect::<Vec<_>>()
                )),
            }
            match preempted.iter().find(|(u, t)| *u == v.sysid && *t >= t_sent) {
                Some((_, t_p)) => {
                    let d = t_p.duration_since(t_sent).as_secs_f64();
                    m.check(
                        d <= PREEMPT_LIMIT_S,
                        format!("#{} preempted in the commander's log {d:.2} s after the command (limit {PREEMPT_LIMIT_S:.1})", v.sysid),
                    );
                }
                None => m
                    .failures
                    .push(format!("#{} was taken over but the commander never logged it preempted", v.sysid)),
            }
            let others: Vec<u8> = preempted.iter().map(|(u, _)| *u).filter(|u| *u != v.sysid).collect();
            m.check(others.is_empty(), format!("other preemptions: {others:?}"));
        }
        (None, None) => {
            // The copter without GPS may switch itself (its EKF failsafe)
            // before the commander's own check takes it: a preemption.
            let gps_sysid = gps_off.map(|(k, ..)| vehicles[k].sysid);
            let others: Vec<u8> =
                preempted.iter().map(|(u, _)| *u).filter(|u| Some(*u) != gps_sysid).collect();
            m.check(others.is_empty(), format!("preemptions: {others:?}"));
        }
    }
    check_battery_low(&mut m, &vehicles, plan.battery_low, batt_set, &battery_events);
    // The GPS loss, by the vehicle's own channel and the commander's log.
    let gps_sysid = gps_off.map(|(k, ..)| vehicles[k].sysid);
    match (plan.gps_loss, gps_off) {
        (Some(_), None) => m.failures.push("the planned GPS loss never came (no group formed?)".into()),
        (_, Some((k, t_sent, _))) => {
            let v = &vehicles[k];
            let seen = v.truth.seen();
            m.check(
                seen.param(GPS_OFF[0].0) == Some(GPS_OFF[0].1),
                format!("#{} truth: {} = {:?}", v.sysid, GPS_OFF[0].0, seen.param(GPS_OFF[0].0)),
            );
            let after: Vec<&Beat> = seen.changes.iter().filter(|b| b.at >= t_sent).collect();
            let history: Vec<String> = after
                .iter()
                .map(|b| {
                    format!(
                        "{}{} at +{:.1} s",
                        b.custom_mode,
                        if b.armed { "" } else { " disarmed" },
                        b.at.duration_since(t_sent).as_secs_f64()
                    )
                })
                .collect();
            let left = after.iter().position(|b| b.custom_mode != AP_GUIDED);
            match left {
                Some(i) => {
                    let back = after[i..].iter().any(|b| b.custom_mode == AP_GUIDED);
                    m.check(
                        !back,
                        format!(
                            "#{} truth: GPS off at {:.0} s; left GUIDED for mode {} {:.1} s later, never back; modes {history:?}",
                            v.sysid,
                            t_sent.duration_since(wall).as_secs_f64(),
                            after[i].custom_mode,
                            after[i].at.duration_since(t_sent).as_secs_f64()
                        ),
                    );
                }
                None => m.failures.push(format!(
                    "#{}: its channel never showed it leave GUIDED after the GPS went off (modes {history:?})",
                    v.sysid
                )),
            }
            match estimate_lost.iter().find(|(u, t, _)| *u == v.sysid && *t >= t_sent) {
                Some((_, t, why)) => {
                    let d = t.duration_since(t_sent).as_secs_f64();
                    m.check(
                        d <= ESTIMATE_LOST_LIMIT_S,
                        format!(
                            "#{} estimate_lost in the commander's log {d:.1} s after the GPS went off: {why}",
                            v.sysid
                        ),
                    );
                }
                None => m
                    .failures
                    .push(format!("#{} lost its GPS but the commander never logged estimate_lost", v.sysid)),
            }
            let others: Vec<u8> = estimate_lost.iter().map(|(u, ..)| *u).filter(|u| *u != v.sysid).collect();
            m.check(others.is_empty(), format!("other estimate losses: {others:?}"));
            if let Some((_, t_p)) = preempted.iter().find(|(u, _)| *u == v.sysid) {
                m.notes.push(format!(
                    "#{} preempted (its own mode change) {:.1} s after the GPS went off",
                    v.sysid,
                    t_p.duration_since(t_sent).as_secs_f64()
                ));
            }
        }
        (None, None) => m.check(
            estimate_lost.is_empty(),
            format!("estimate losses: {:?}", estimate_lost.iter().map(|(u, ..)| *u).collect::<Vec<_>>()),
        ),
    }
    // The wind, as the copters report their own parameters.
    for v in vehicles.iter().filter(|v| v.spec.stack == Stack::ArduCopter && !plan.ap_params.is_empty()) {
        let seen = v.truth.seen();
        let got: Vec<String> =
            plan.ap_params.iter().map(|(n, _)| format!("{n} {:?}", seen.param(n))).collect();
        let ok = plan
            .ap_params
            .iter()
            .all(|(n, want)| seen.param(n).is_some_and(|g| (f64::from(g) - want).abs() < 1e-3));
        m.check(ok, format!("#{} truth params: {}", v.sysid, got.join(", ")));
    }

    // The commander's own account: the run folder.
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap_or_default();
    if plan.signing {
        if probes.is_empty() {
            m.failures.push("the signing probes never ran (no group formed?)".into());
        }
        let results: Vec<(u8, Result<String, String>)> = probes
            .into_iter()
            .map(|(sysid, h)| (sysid, h.join().unwrap_or_else(|_| Err("probe thread panicked".into()))))
            .collect();
        check_signing(&mut m, &vehicles, &results, &events, key.as_ref());
        // The run folder tells the story without giving the key away.
        let tlog = std::fs::read(run_dir.join("mission.tlog")).unwrap_or_default();
        let leaked = key.as_ref().is_some_and(|k| tlog.windows(32).any(|w| w == k.0));
        m.check(!tlog.is_empty() && !leaked, format!("mission.tlog ({} bytes) without the key", tlog.len()));
    }
    let lost_in_log: Vec<u64> = events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "link_lost")
        .filter_map(|v| v["uav"].as_u64())
        .collect();
    let want: Vec<u64> = killed_sysid.map(u64::from).into_iter().collect();
    m.check(lost_in_log == want, format!("events.jsonl link_lost {lost_in_log:?} (want {want:?})"));
    let preempted_in_log: Vec<u64> = events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "preempted")
        .filter_map(|v| v["uav"].as_u64())
        .collect();
    let want_preempted: Vec<u64> = took_sysid.map(u64::from).into_iter().collect();
    let preempted_in_log: Vec<u64> =
        preempted_in_log.into_iter().filter(|u| Some(*u) != gps_sysid.map(u64::from)).collect();
    m.check(
        preempted_in_log == want_preempted,
        format!("events.jsonl preempted {preempted_in_log:?} (want {want_preempted:?})"),
    );
    match std::fs::read_to_string(run_dir.join("summary.json"))
        .ok()
        .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
    {
        Some(sum) => {
            let uavs = sum["uavs"].as_array().cloned().unwrap_or_default();
            let live: Vec<&serde_json::Value> = uavs.iter().filter(|u| u["live"] == true).collect();
            let arrived = live.iter().filter(|u| u["arrived"] == true).count();
            m.check(
                arrived == live.len()
                    && live.len()
                        + want.len()
                        + want_preempted.len()
                        + usize::from(gps_sysid.is_some())
                        + usize::from(op_killed.is_some())
                        + usize::from(batt_set.is_some())
                        == vehicles.len(),
                format!(
                    "run folder: {arrived}/{} live arrived, time to arrive {}",
                    live.len(),
                    sum["time_to_arrive_s"].as_f64().map(|t| format!("{t:.0} s")).unwrap_or("-".into())
                ),
            );
            if let Some(ms) = sum["min_separation"]["distance_m"].as_f64() {
                m.notes.push(format!("commander's own closest pair {ms:.2} m"));
            }
        }
        None => m.failures.push("no readable summary.json in the run folder".into()),
    }

    // The truth channel, at the end: every survivor armed in its hold mode,
    // within the arrival radius + 1 m of the target, beyond the group's
    // arrival spread for a group of more than four (the commander's own, as
    // its last state.jsonl record says), and the preempted one was checked
    // above: it is the pilot's, wherever the pilot left it.
    let spread = arrival_spread_m(&run_dir);
    let limit_m = ARRIVAL_RADIUS_M + spread + 1.0;
    let now = Instant::now();
    for (k, v) in vehicles.iter().enumerate() {
        if killed.is_some_and(|(kk, _)| kk == k)
            || op_killed.is_some_and(|(kk, _)| kk == k)
            || took.is_some_and(|(kk, ..)| kk == k)
            || gps_off.is_some_and(|(kk, ..)| kk == k)
            || batt_set.is_some_and(|(kk, ..)| kk == k)
        {
            continue;
        }
        let seen = v.truth.seen();
        let hold = hold_mode(v.spec.stack);
        match seen.beat.filter(|b| now.duration_since(b.at) < Duration::from_secs(3)) {
            Some(b) => m.check(
                b.custom_mode == hold && b.armed,
                format!("#{} truth: mode {:#x} (hold {hold:#x}), armed {}", v.sysid, b.custom_mode, b.armed),
            ),
            None => m.failures.push(format!(
                "#{}: no fresh heartbeat on its truth channel ({} frames)",
                v.sysid, seen.frames
            )),
        }
        match seen.fix.filter(|f| now.duration_since(f.at) < Duration::from_secs(3)) {
            Some(f) => {
                let p = position(&f, f.at);
                let d = ((p[0] - TARGET.0).powi(2) + (p[1] - TARGET.1).powi(2)).sqrt();
                m.check(
                    d <= limit_m,
                    format!(
                        "#{} truth: final ({:.1}, {:.1}, {:.1}) m, {d:.1} m from the target (limit {limit_m:.1})",
                        v.sysid, p[0], p[1], p[2],
                    ),
                );
            }
            None => m.failures.push(format!("#{}: no fresh position on its truth channel", v.sysid)),
        }
    }
    // Not asserted: how each survivor holds its altitude in the hold mode
    // the commander left it in (no RC sticks in SITL).
    let before: Vec<Option<f64>> = vehicles.iter().map(|v| v.truth.seen().fix.map(|f| f.rel_alt_m)).collect();
    std::thread::sleep(Duration::from_secs(3));
    for ((k, v), b) in vehicles.iter().enumerate().zip(before) {
        if killed.is_some_and(|(kk, _)| kk == k) {
            continue;
        }
        let seen = v.truth.seen();
        if let (Some(b), Some(a)) = (b, seen.fix.map(|f| f.rel_alt_m)) {
            let mode =
                seen.beat.map(|h| format!("mode {:#x} armed {}", h.custom_mode, h.armed)).unwrap_or_default();
            m.notes
                .push(format!("#{} in hold: {b:.1} -> {a:.1} m above home over 3 s, then {mode}", v.sysid));
        }
    }
    let at_closest = |f: &Fix, now: Instant| {
        let p = position(f, now);
        format!(
            "({:.1}, {:.1}, {:.1}) m, v ({:.1}, {:.1}) m/s, {:.2} s old",
            p[0],
            p[1],
            p[2],
            f.vn,
            f.ve,
            now.saturating_duration_since(f.at).as_secs_f64()
        )
    };
    match closest {
        Some((d, a, b, t)) => m.check(
            d >= MIN_SEPARATION_M,
            format!(
                "truth: closest pair #{a}-#{b} {d:.2} m at {t:.0} s (min {MIN_SEPARATION_M}; {samples} pair samples){}",
                closest_fixes.map_or(String::new(), |(fa, fb, now)| format!(
                    ": #{a} {}, #{b} {}",
                    at_closest(&fa, now),
                    at_closest(&fb, now)
                ))
            ),
        ),
        None => m.failures.push("truth: no position pair sampled".into()),
    }
    m.check(samples > 100, format!("{samples} separation samples"));

    let stacks: Vec<String> =
        vehicles.iter().map(|v| format!("#{} {} (pid {})", v.sysid, v.proc.name, v.proc.pid)).collect();
    say(&format!(
        "realsitl {test}: {}; flight {flight_s:.0} s wall; {}{}",
        stacks.join(", "),
        m.notes.join("; "),
        if m.failures.is_empty() { String::new() } else { format!("; FAILED: {}", m.failures.join("; ")) }
    ));
    if !m.failures.is_empty() {
        post_mortem(test, &m.failures, &stdout, &log, &vehicles, work);
    }
    if std::env::var_os("REALSITL_KEEP").is_some() {
        say(&format!("{test}: run folder kept (REALSITL_KEEP): {}", work.keep().display()));
    }
    drop(vehicles);
}

/// The largest arrival spread of the groups in the run folder's last
/// state.jsonl record, metres (0 when absent: groups of up to four).
fn arrival_spread_m(run_dir: &Path) -> f64 {
    let text = std::fs::read_to_string(run_dir.join("state.jsonl")).unwrap_or_default();
    let last = text.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok());
    last.and_then(|v| v["groups"].as_array().cloned())
        .unwrap_or_default()
        .iter()
        .filter_map(|g| g["arrival_spread_m"].as_f64())
        .fold(0.0, f64::max)
}

/// The operator's kill of `v` over the commander's API: first without the
/// confirmation (must be 400, and a second later the vehicle, on its own
/// channel, still armed), then confirmed (must be 200). When the confirmed
/// kill was answered.
fn operator_kill(m: &mut Measured, base: &str, v: &Vehicle) -> Instant {
    let client = swarmcore::api::cli::Client::new(base, None);
    let sysid = v.sysid;
    // Each vehicle's battery, from its own SYS_STATUS, in the status.
    match client.get("/v1/status") {
        Ok((200, st)) => {
            let batteries: Vec<String> = st["vehicles"]
                .as_array()
                .map(|vs| vs.iter().map(|v| format!("#{} {}", v["sysid"], v["battery"])).collect())
                .unwrap_or_default();
            let all = st["vehicles"].as_array().is_some_and(|vs| {
                !vs.is_empty()
                    && vs.iter().all(|v| v["battery"]["voltage_v"].as_f64().is_some_and(|x| x > 1.0))
            });
            m.check(all, format!("status batteries: {}", batteries.join(", ")));
        }
        Ok((code, body)) => m.failures.push(format!("GET /v1/status: {code} {body}")),
        Err(e) => m.failures.push(format!("GET /v1/status: {e}")),
    }
    match client.post("/v1/kill", &serde_json::json!({ "uavs": [sysid] })) {
        Ok((code, body)) => m.check(code == 400, format!("kill #{sysid} unconfirmed: {code} {body}")),
        Err(e) => m.failures.push(format!("kill #{sysid} unconfirmed: {e}")),
    }
    std::thread::sleep(Duration::from_secs(1));
    let armed = v.truth.seen().beat.is_some_and(|b| b.armed && b.at.elapsed() < Duration::from_secs(2));
    m.check(armed, format!("#{sysid} truth: armed 1 s after the unconfirmed kill (nothing sent)"));
    let confirm = sysid.to_string();
    let r = client.post("/v1/kill", &serde_json::json!({ "uavs": [sysid], "confirm": confirm }));
    let t = Instant::now();
    match r {
        Ok((code, body)) => m.check(code == 200, format!("kill #{sysid} confirmed: {code} {body}")),
        Err(e) => m.failures.push(format!("kill #{sysid} confirmed: {e}")),
    }
    t
}

fn arducopter_three_one_killed_the_others_arrive_in_loiter() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly(
        "arducopter_three_one_killed_the_others_arrive_in_loiter",
        &[s(0), s(1), s(2)],
        Plan { kill: Some(1), ..Plan::default() },
    );
}

fn px4_three_one_killed_the_others_arrive_in_auto_loiter() {
    let s = |i| Spec { stack: Stack::Px4, instance: i };
    fly(
        "px4_three_one_killed_the_others_arrive_in_auto_loiter",
        &[s(0), s(1), s(2)],
        Plan { kill: Some(1), ..Plan::default() },
    );
}

fn mixed_two_arducopter_two_px4_one_mission() {
    let a = |i| Spec { stack: Stack::ArduCopter, instance: i };
    let p = |i| Spec { stack: Stack::Px4, instance: i };
    fly("mixed_two_arducopter_two_px4_one_mission", &[a(3), p(5), a(4), p(6)], Plan::default());
}

// The fault tests use instances 10-29 of each stack (the tests above and
// hand-flown fleets use 0-9; the signed pair 30-33); the swarm of ten
// uses 40-49, the operator kill 50-51, the low battery 52-54, the fence 55-56,
// the two sites 57-60.

/// A swarm of real copters: ten ArduCopters (homes 8 m apart in a line) fly
/// as one group past the two obstacles, one is killed in flight, the nine
/// regroup and arrive, and no pair comes within 3 m by their own positions.
fn arducopter_ten_one_group_one_killed_the_others_arrive() {
    // Instances 40-49: SERIAL1 on TCP 6162-6252, clear of the others'.
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    let specs: Vec<Spec> = (40..50).map(s).collect();
    fly(
        "arducopter_ten_one_group_one_killed_the_others_arrive",
        &specs,
        Plan { kill: Some(4), ..Plan::default() },
    );
}

fn arducopter_pilot_takes_one_over_the_others_keep_clear_and_arrive() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly(
        "arducopter_pilot_takes_one_over_the_others_keep_clear_and_arrive",
        &[s(10), s(11), s(12)],
        Plan { takeover: Some(1), ..Plan::default() },
    );
}

fn px4_pilot_takes_one_over_the_others_keep_clear_and_arrive() {
    let s = |i| Spec { stack: Stack::Px4, instance: i };
    fly(
        "px4_pilot_takes_one_over_the_others_keep_clear_and_arrive",
        &[s(10), s(11), s(12)],
        Plan { takeover: Some(1), ..Plan::default() },
    );
}

/// The operator's guarded kill on a real ArduCopter in flight (instances
/// 50-51): refused without the confirmation and nothing sent (still armed
/// on its own channel), then force-disarmed (MAV_CMD_COMPONENT_ARM_DISARM
/// 21196): disarmed within 3 s, it falls; the other arrives.
fn arducopter_two_one_killed_by_the_operator_the_other_arrives() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly(
        "arducopter_two_one_killed_by_the_operator_the_other_arrives",
        &[s(50), s(51)],
        Plan { operator_kill: Some(0), ..Plan::default() },
    );
}

/// The ArduCopter flight above (same mission, same kill) in wind, to set
/// its figures beside the calm one's.
fn arducopter_three_in_gusting_wind_one_killed_the_others_arrive() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly(
        "arducopter_three_in_gusting_wind_one_killed_the_others_arrive",
        &[s(13), s(14), s(15)],
        Plan { kill: Some(1), ap_params: WIND, ..Plan::default() },
    );
}

/// The low battery, by the vehicle's own channel and the commander's log:
/// `battery_low` ("returning to launch") within 5 s of the new capacity,
/// then RTL on its channel, `battery_critical` and LAND, never GUIDED again;
/// and no battery event in any other flight (the suite's packs last).
fn check_battery_low(
    m: &mut Measured,
    vehicles: &[Vehicle],
    planned: Option<usize>,
    set: Option<(usize, Instant, Instant, f32)>,
    events: &[(u8, Instant, String, String)],
) {
    let Some((k, t_sent, _, cap)) = set else {
        if planned.is_some() {
            m.failures.push("the planned low battery never came (no group formed?)".into());
        }
        m.check(
            events.is_empty(),
            format!("battery events: {:?}", events.iter().map(|e| (e.0, &e.2)).collect::<Vec<_>>()),
        );
        return;
    };
    let v = &vehicles[k];
    let seen = v.truth.seen();
    let shown = seen.param("BATT_CAPACITY");
    m.check(
        shown.is_some_and(|c| (c - cap).abs() < 1.0),
        format!("#{} truth: BATT_CAPACITY {shown:?} (sent {cap:.0})", v.sysid),
    );
    let modes: Vec<u32> = seen.changes.iter().filter(|b| b.at >= t_sent).map(|b| b.custom_mode).collect();
    let rtl = modes.iter().position(|m| *m == AP_RTL);
    let land = modes.iter().position(|m| *m == AP_LAND);
    let guided_after = rtl.is_some_and(|i| modes[i..].contains(&AP_GUIDED));
    m.check(
        rtl.is_some() && land.is_some_and(|l| Some(l) > rtl) && !guided_after,
        format!("#{} truth: modes after the battery ran low {modes:?} (RTL {AP_RTL}, then LAND {AP_LAND}, never GUIDED {AP_GUIDED})", v.sysid),
    );
    let find = |kind: &str| events.iter().find(|(u, t, k, _)| *u == v.sysid && k == kind && *t >= t_sent);
    match find("battery_low") {
        Some((_, t, _, msg)) => {
            let d = t.duration_since(t_sent).as_secs_f64();
            m.check(
                d <= 5.0 && msg.contains("returning to launch"),
                format!("#{} battery_low {d:.1} s after: {msg}", v.sysid),
            );
        }
        None => m.failures.push(format!("#{}: the commander never logged battery_low", v.sysid)),
    }
    match find("battery_critical") {
        Some((_, t, _, msg)) => m.notes.push(format!(
            "#{} battery_critical {:.1} s after: {msg}",
            v.sysid,
            t.duration_since(t_sent).as_secs_f64()
        )),
        None => m.failures.push(format!("#{}: the commander never logged battery_critical", v.sysid)),
    }
    let others: Vec<u8> = events.iter().map(|e| e.0).filter(|u| *u != v.sysid).collect();
    m.check(others.is_empty(), format!("other battery events: {others:?}"));
}

/// One copter's battery runs low in flight (24 % of a pack shrunk to what
/// it has used, by PARAM_SET on its own SERIAL1): the commander takes it
/// out of the swarm and sends it home before any failsafe of its own, lands
/// it where it is at the critical 15 %, and the other two regroup and
/// arrive with no breach (truth).
fn arducopter_three_one_runs_low_on_battery_is_sent_home_the_others_arrive() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly(
        "arducopter_three_one_runs_low_on_battery_is_sent_home_the_others_arrive",
        &[s(52), s(53), s(54)],
        Plan { battery_low: Some(1), ..Plan::default() },
    );
}

/// One copter's GPS switched off in flight (`SIM_GPS1_ENABLE = 0` by
/// PARAM_SET on its own SERIAL1): its EKF degrades, ArduCopter's own
/// failsafe takes it out of GUIDED (never back), the commander logs it
/// `estimate_lost` from the vehicle's EKF_STATUS_REPORT and stops steering
/// it, and the other two arrive with no breach between them (truth). The
/// GPS-less copter is left out of the truth separation after the loss: its
/// reports are its own drifting estimate.
fn arducopter_three_one_loses_gps_the_others_arrive() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly(
        "arducopter_three_one_loses_gps_the_others_arrive",
        &[s(20), s(21), s(22)],
        Plan { gps_loss: Some(1), ..Plan::default() },
    );
}

/// The commander SIGKILLed mid-flight: each vehicle's own failsafe must
/// take it (ArduCopter RTL within FS_GCS_TIMEOUT + 2 s, flying home; PX4
/// out of OFFBOARD into Hold or Return within COM_OF_LOSS_T + 2 s, and
/// stopping or flying home), never back to GUIDED / OFFBOARD; then
/// `swarmcore run` restarted on the same mission (start = auto) against the
/// vehicles still in the air must not arm, launch or switch any of them,
/// and must name each armed one `uncontrolled`, until the operator's
/// `POST /v1/join` of those still flying 5 s after the restart: then each
/// is in GUIDED / OFFBOARD (taken where it is, never armed or launched)
/// and flies toward the target with the group. All judged on the
/// vehicles' own channels; the restarted commander's log and run folder
/// must name the sysids.
fn commander_dies(test: &str, specs: &[Spec]) {
    let Some((work, vehicles, _slot)) = start_fleet(test, specs, AP_FAILSAFE, PX4_FAILSAFE, None) else {
        return;
    };
    let wall = Instant::now();
    let config = work.path().join("mission.toml");
    std::fs::write(&config, mission_toml(test, &vehicles)).expect("write mission");
    let (mut commander, lines, out_thread) =
        spawn_commander(&config, &work.path().join("run")).expect("commander");
    let mut m = Measured::default();
    let mut formed_at: Option<Instant> = None;
    let mut t_kill: Option<Instant> = None;
    let mut log1: Vec<String> = Vec::new();
    // Bounded: FLIGHT_LIMIT of wall time, 10 Hz.
    while wall.elapsed() < FLIGHT_LIMIT && t_kill.is_none() {
        while let Ok(l) = lines.try_recv() {
            if l.text.contains("formed with") && formed_at.is_none() {
                formed_at = Some(l.at);
            }
            log1.push(l.text);
        }
        if let Ok(Some(status)) = commander.try_wait() {
            m.failures.push(format!("the commander exited before its kill: {status}"));
            break;
        }
        if formed_at.is_some_and(|t| t.elapsed() >= COMMANDER_KILL_AFTER_FORMED) {
            t_kill = Some(Instant::now());
            let _ = commander.kill();
            let _ = commander.wait();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if t_kill.is_none() {
        let _ = commander.kill();
        let _ = commander.wait();
    }
    let stdout = out_thread.join().unwrap_or_default();
    let Some(t_kill) = t_kill else {
        // Its last words, which may still be on their way.
        while let Ok(l) = lines.recv_timeout(Duration::from_millis(500)) {
            log1.push(l.text);
        }
        m.failures.push("the group never formed or the commander ended early".into());
        post_mortem(test, &m.failures, &stdout, &log1, &vehicles, work);
    };
    // Positions after the kill, every 0.5 s until the restart.
    let mut track: Vec<Vec<(Instant, [f64; 3])>> = vec![Vec::new(); vehicles.len()];
    let sample = |track: &mut Vec<Vec<(Instant, [f64; 3])>>| {
        for (k, v) in vehicles.iter().enumerate() {
            if let Some(f) = v.truth.seen().fix {
                if track[k].last().is_none_or(|(t, _)| *t != f.at) {
                    track[k].push((f.at, position(&f, f.at)));
                }
            }
        }
    };
    while t_kill.elapsed() < RESTART_AFTER_KILL {
        sample(&mut track);
        std::thread::sleep(Duration::from_millis(500));
    }
    let mut armed_at_restart: Vec<u8> =
        vehicles.iter().filter(|v| v.truth.seen().beat.is_some_and(|b| b.armed)).map(|v| v.sysid).collect();
    armed_at_restart.sort_unstable();
    // The restart, on the same mission.
    let run2 = work.path().join("run2");
    let t_restart = Instant::now();
    let (mut commander2, lines2, out2) = spawn_commander(&config, &run2).expect("commander restart");
    let mut uncontrolled: Vec<(u8, Instant)> = Vec::new();
    let mut log2: Vec<String> = Vec::new();
    let mut api: Option<String> = None;
    // The join: when it was sent, and which vehicles (index, truth fix then).
    let mut joined: Option<(Instant, Vec<(usize, Fix)>)> = None;
    while t_restart.elapsed() < RESTART_RUNS {
        while let Ok(l) = lines2.try_recv() {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&l.text) {
                if v["fields"]["kind"] == "uncontrolled" {
                    uncontrolled.push((v["fields"]["uav"].as_u64().unwrap_or(0) as u8, l.at));
                }
                if v["fields"]["message"] == "API listening" {
                    api = v["fields"]["local"].as_str().map(|a| format!("http://{a}"));
                }
            }
            log2.push(l.text);
        }
        sample(&mut track);
        // The operator takes every vehicle still flying (truth) with `join`.
        if let (None, Some(base)) = (&joined, &api) {
            if t_restart.elapsed() >= JOIN_AFTER_RESTART {
                let flying: Vec<(usize, Fix)> = vehicles
                    .iter()
                    .enumerate()
                    .filter_map(|(k, v)| {
                        let seen = v.truth.seen();
                        let armed = seen.beat.is_some_and(|b| b.armed);
                        seen.fix.filter(|f| armed && f.rel_alt_m >= JOIN_MIN_HEIGHT_M).map(|f| (k, f))
                    })
                    .collect();
                let uavs: Vec<u8> = flying.iter().map(|(k, _)| vehicles[*k].sysid).collect();
                let t = Instant::now();
                let client = swarmcore::api::cli::Client::new(base, None);
                match client.post("/v1/join", &serde_json::json!({ "uavs": uavs })) {
                    Ok((code, body)) => m.check(
                        code == 200 || uavs.is_empty(),
                        format!(
                            "join {uavs:?} at +{:.1} s after the restart: {code} {body}",
                            t.duration_since(t_restart).as_secs_f64()
                        ),
                    ),
                    Err(e) => m.failures.push(format!("join {uavs:?}: {e}")),
                }
                joined = Some((t, flying));
            }
        }
        if let Ok(Some(status)) = commander2.try_wait() {
            m.notes.push(format!("the restarted commander exited by itself: {status}"));
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    // A clean stop (SIGINT): it must not put anything of ours in hold either.
    let _ = Command::new("kill").args(["-INT", &commander2.id().to_string()]).status();
    let stop = Instant::now();
    while stop.elapsed() < Duration::from_secs(15) {
        if let Ok(Some(_)) = commander2.try_wait() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    if let Ok(None) = commander2.try_wait() {
        m.failures.push("the restarted commander did not stop within 15 s of SIGINT; killed".into());
        let _ = commander2.kill();
        let _ = commander2.wait();
    }
    let stdout2 = out2.join().unwrap_or_default();
    while let Ok(l) = lines2.recv_timeout(Duration::from_millis(300)) {
        if let Ok(v) = serde_json::from_str::<serde_json::Value>(&l.text) {
            if v["fields"]["kind"] == "uncontrolled" {
                uncontrolled.push((v["fields"]["uav"].as_u64().unwrap_or(0) as u8, l.at));
            }
        }
        log2.push(l.text);
    }
    std::thread::sleep(Duration::from_secs(1));

    // Each vehicle's own account.
    for (k, v) in vehicles.iter().enumerate() {
        let seen = v.truth.seen();
        let after: Vec<&Beat> = seen.changes.iter().filter(|b| b.at > t_kill).collect();
        let t = |b: &Beat| b.at.duration_since(t_kill).as_secs_f64();
        let (fs_modes, limit_s, ours) = match v.spec.stack {
            Stack::ArduCopter => (vec![AP_RTL], 5.0 + 2.0, AP_GUIDED),
            Stack::Px4 => (vec![PX4_AUTO_LOITER, PX4_AUTO_RTL], 1.0 + 2.0, PX4_OFFBOARD),
        };
        let history: Vec<String> = after
            .iter()
            .map(|b| {
                format!("{:#x}{} at {:.1} s", b.custom_mode, if b.armed { "" } else { " disarmed" }, t(b))
            })
            .collect();
        match after.iter().find(|b| fs_modes.contains(&b.custom_mode)) {
            Some(b) => {
                m.check(
                    t(b) <= limit_s,
                    format!("#{} truth: failsafe {:#x} {:.1} s after the commander's kill (limit {limit_s:.0}); then {history:?}", v.sysid, b.custom_mode, t(b)),
                );
                // Motion from its own reports: RTL flies home (3 m closer
                // within 12 s, or climbing first); Hold stops (under 1 m/s
                // 4 s after it began).
                let from = b.at;
                let pts: Vec<&(Instant, [f64; 3])> = track[k].iter().filter(|(ta, _)| *ta >= from).collect();
                let home = {
                    let (n, e) = ORIGIN.ne_of(v.home.lat, v.home.lon);
                    [n, e]
                };
                let dh = |p: &[f64; 3]| ((p[0] - home[0]).powi(2) + (p[1] - home[1]).powi(2)).sqrt();
                if b.custom_mode == PX4_AUTO_LOITER {
                    let later = pts.iter().find(|(ta, _)| ta.duration_since(from) >= Duration::from_secs(4));
                    let speed = later.and_then(|(ta, _)| {
                        let prev = pts
                            .iter()
                            .rev()
                            .find(|(tb, _)| ta.duration_since(*tb) >= Duration::from_millis(900))?;
                        let dt = ta.duration_since(prev.0).as_secs_f64();
                        let (p, q) = (later?.1, prev.1);
                        Some(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt() / dt)
                    });
                    m.check(
                        speed.is_some_and(|s| s < 1.0),
                        format!(
                            "#{} truth: holding, {:.2} m/s 4 s into Hold",
                            v.sysid,
                            speed.unwrap_or(f64::NAN)
                        ),
                    );
                } else {
                    let first = pts.first().map(|(_, p)| *p);
                    let later = pts
                        .iter()
                        .find(|(ta, _)| ta.duration_since(from) >= Duration::from_secs(12))
                        .map(|(_, p)| *p);
                    match (first, later) {
                        (Some(a), Some(c)) => m.check(
                            dh(&c) < dh(&a) - 3.0 || c[2] > a[2] + 2.0,
                            format!("#{} truth: returning, {:.1} -> {:.1} m from home, {:.1} -> {:.1} m up over 12 s", v.sysid, dh(&a), dh(&c), a[2], c[2]),
                        ),
                        _ => m.failures.push(format!("#{}: too few positions after its failsafe", v.sysid)),
                    }
                }
            }
            None => m
                .failures
                .push(format!("#{}: no failsafe mode after the commander's kill: {history:?}", v.sysid)),
        }
        // Before the operator's join: never switched (mode unchanged from
        // its failsafe), never in our mode.
        let t_join = joined.as_ref().map_or(Instant::now(), |(t, _)| *t);
        let before_join: Vec<&&Beat> = after.iter().filter(|b| b.at < t_join).collect();
        m.check(
            !before_join.iter().any(|b| b.custom_mode == ours),
            format!("#{} truth: never back in {ours:#x} after the kill until the join", v.sysid),
        );
        let restart_mode = before_join.iter().rev().find(|b| b.at <= t_restart).map(|b| b.custom_mode);
        let switched: Vec<u32> = before_join
            .iter()
            .filter(|b| b.at > t_restart && Some(b.custom_mode) != restart_mode && b.armed)
            .map(|b| b.custom_mode)
            .collect();
        // Reported, not asserted: a PX4 moves on from Hold to Return by
        // itself (COM_DL_LOSS_T) while the restarted commander watches.
        m.notes.push(format!(
            "#{} truth: its own mode changes from the restart to the join {switched:?}",
            v.sysid
        ));
        // After it: a joined one in our mode, flying toward the target.
        if let Some((_, fix0)) = joined.as_ref().and_then(|(_, j)| j.iter().find(|(kk, _)| *kk == k)) {
            let in_ours = after.iter().find(|b| b.at >= t_join && b.custom_mode == ours);
            let d_target = |f: &Fix| {
                let (n, e) = ORIGIN.ne_of(f.lat, f.lon);
                ((n - TARGET.0).powi(2) + (e - TARGET.1).powi(2)).sqrt()
            };
            let d0 = d_target(fix0);
            let d_min = track[k]
                .iter()
                .filter(|(t, _)| *t >= t_join)
                .map(|(_, p)| ((p[0] - TARGET.0).powi(2) + (p[1] - TARGET.1).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            match in_ours {
                // Closer by a metre at least: a joined vehicle flies with
                // its group, whose core may hold it near where it joined
                // (a PX4 got 2.5 m closer in one CI run, 5-23 m in others).
                Some(b) => m.check(
                    d_min < d0 - 1.0,
                    format!(
                        "#{} truth: in {ours:#x} {:.1} s after the join (at {:.1} m up), then {d0:.1} -> {d_min:.1} m from the target",
                        v.sysid,
                        b.at.duration_since(t_join).as_secs_f64(),
                        fix0.rel_alt_m
                    ),
                ),
                None => m.failures.push(format!("#{}: joined but never in {ours:#x} ({history:?})", v.sysid)),
            }
        }
        let rearmed = after.windows(2).any(|w| !w[0].armed && w[1].armed);
        m.check(!rearmed, format!("#{} truth: never armed again", v.sysid));
    }
    // The restarted commander's account: each vehicle armed at the restart
    // named uncontrolled, in its log and its run folder.
    let mut named: Vec<u8> = uncontrolled.iter().map(|(u, _)| *u).collect();
    named.sort_unstable();
    named.dedup();
    m.check(
        named == armed_at_restart,
        format!("restart: uncontrolled {named:?} (armed at the restart {armed_at_restart:?})"),
    );
    if let Some((_, t)) = uncontrolled.iter().max_by_key(|(_, t)| *t) {
        m.notes.push(format!(
            "the last named {:.1} s after the restart",
            t.duration_since(t_restart).as_secs_f64()
        ));
    }
    let events = std::fs::read_to_string(run2.join("events.jsonl")).unwrap_or_default();
    let mut in_folder: Vec<u8> = events
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "other" && v["name"] == "uncontrolled")
        .filter_map(|v| v["data"]["uav"].as_u64().map(|u| u as u8))
        .collect();
    in_folder.sort_unstable();
    m.check(in_folder == armed_at_restart, format!("restart run folder: uncontrolled {in_folder:?}"));
    let launches = log2.iter().filter(|l| l.contains("\"kind\":\"launch\"")).count();
    m.check(launches == 0, format!("restart: {launches} launches"));
    let arms = log2.iter().filter(|l| l.contains("MAV_CMD_COMPONENT_ARM_DISARM")).count();
    m.notes.push(format!("restart: {arms} log lines naming an arm command"));
    match &joined {
        Some((_, j)) => m.notes.push(format!(
            "joined {:?}",
            j.iter()
                .map(|(k, f)| format!("#{} at {:.1} m", vehicles[*k].sysid, f.rel_alt_m))
                .collect::<Vec<_>>()
        )),
        None => m.failures.push("the join was never sent (no API address in the log?)".into()),
    }

    say(&format!(
        "realsitl {test}: commander SIGKILLed at {:.0} s, restarted 15 s later; {}{}",
        t_kill.duration_since(wall).as_secs_f64(),
        m.notes.join("; "),
        if m.failures.is_empty() { String::new() } else { format!("; FAILED: {}", m.failures.join("; ")) }
    ));
    if !m.failures.is_empty() {
        post_mortem(test, &m.failures, &stdout2, &log2, &vehicles, work);
    }
    drop(vehicles);
}

fn commander_killed_each_vehicle_fails_safe_and_a_restart_leaves_them_alone() {
    let a = |i| Spec { stack: Stack::ArduCopter, instance: i };
    let p = |i| Spec { stack: Stack::Px4, instance: i };
    commander_dies(
        "commander_killed_each_vehicle_fails_safe_and_a_restart_leaves_them_alone",
        &[a(23), p(20), a(24), p(21)],
    );
}

/// Runs `sitl/harness/<script>` against ArduCopter `instance`'s SERIAL2
/// (TCP 5763 + 10 * instance) as the vehicle `sysid`'s, with `args` and
/// `--max-s limit`, on a thread: its JSON line, or why not.
fn spawn_serial2_probe(
    python: &Path,
    script: &str,
    (instance, sysid): (u8, u8),
    args: &[&str],
    limit: Duration,
) -> std::thread::JoinHandle<Result<String, String>> {
    let mut cmd = Command::new(python);
    cmd.arg(common::python::manifest_dir().join("sitl/harness").join(script))
        .arg("--connect")
        .arg(format!("tcp:127.0.0.1:{}", 5763 + 10 * u32::from(instance)))
        .args(["--sysid", &sysid.to_string()])
        .args(args)
        .args(["--max-s", &limit.as_secs().to_string()]);
    let script = script.to_string();
    std::thread::spawn(move || {
        let r = common::python::run_bounded(cmd, limit + Duration::from_secs(10))?;
        let line = r.output.lines().rev().find(|l| l.starts_with('{')).map(str::to_string);
        match (r.ok, line) {
            (true, Some(l)) => Ok(l),
            (_, l) => Err(format!(
                "{script} exit {:?} (timed out: {}): {}",
                r.code,
                r.timed_out,
                l.unwrap_or_else(|| common::python::tail(&r.output, 10))
            )),
        }
    })
}

/// The signing probe on `instance`'s SERIAL2.
fn spawn_probe(python: &Path, instance: u8, sysid: u8) -> std::thread::JoinHandle<Result<String, String>> {
    let keys = ["--passphrase", SIGNING_PASSPHRASE, "--wrong-passphrase", WRONG_PASSPHRASE];
    spawn_serial2_probe(python, "signing_probe.py", (instance, sysid), &keys, PROBE_LIMIT)
}

/// The signed flight, judged by the vehicles (the probe on SERIAL2, the
/// truth channel on SERIAL1, the key in their eeprom) and by the run folder.
fn check_signing(
    m: &mut Measured,
    vehicles: &[Vehicle],
    probes: &[(u8, Result<String, String>)],
    events: &str,
    key: Option<&SigningKey>,
) {
    let records: Vec<serde_json::Value> =
        events.lines().filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok()).collect();
    for v in vehicles.iter().filter(|v| v.spec.stack == Stack::ArduCopter) {
        let id = v.sysid;
        // SERIAL1: unsigned before the commander's setup (a fresh folder, no
        // key), signed after, never unsigned again.
        let seen = v.truth.seen();
        m.check(
            seen.unsigned_before_signed > 0 && seen.signed > 0 && seen.unsigned_after_signed == 0,
            format!(
                "#{id} truth (SERIAL1): {} unsigned frames before the first signed one, {} signed, {} unsigned after",
                seen.unsigned_before_signed, seen.signed, seen.unsigned_after_signed
            ),
        );
        // The key where ArduPilot keeps it (StorageKeys, eeprom.bin in SITL).
        let eeprom = std::fs::read(v.proc.dir().join("eeprom.bin")).unwrap_or_default();
        let stored = key.is_some_and(|k| eeprom.windows(32).any(|w| w == k.0));
        m.check(stored, format!("#{id} key stored in its eeprom.bin ({} bytes)", eeprom.len()));
        // SERIAL2: the probe.
        match probes.iter().find(|(s, _)| *s == id) {
            Some((_, Ok(line))) => check_probe(m, id, line),
            Some((_, Err(e))) => m.failures.push(format!("#{id} signing probe: {e}")),
            None => m.failures.push(format!("#{id}: no signing probe ran")),
        }
        // The run folder: the setup confirmed for this sysid, no signed
        // frame of it refused.
        let confirmed = records.iter().any(|r| {
            r["name"] == "signing"
                && r["data"]["uav"] == u64::from(id)
                && r["data"]["signing"]["state"] == "confirmed"
        });
        m.check(confirmed, format!("#{id} events.jsonl: signing confirmed"));
        match records.iter().find(|r| r["name"] == "signing_counters" && r["data"]["uav"] == u64::from(id)) {
            Some(r) => {
                let d = &r["data"];
                m.check(
                    d["signing_rejected"] == 0 && d["signed_valid"].as_u64().is_some_and(|n| n > 0),
                    format!(
                        "#{id} commander: {} frames verified with the key, {} refused by the signing policy",
                        d["signed_valid"], d["signing_rejected"]
                    ),
                );
            }
            None => m.failures.push(format!("#{id}: no signing_counters in events.jsonl")),
        }
    }
}

/// One probe's JSON (see sitl/harness/signing_probe.py).
fn check_probe(m: &mut Measured, id: u8, line: &str) {
    let Ok(p) = serde_json::from_str::<serde_json::Value>(line) else {
        m.failures.push(format!("#{id} probe: not JSON: {line}"));
        return;
    };
    let f = &p["frames"];
    m.check(
        f["good_signature"].as_u64().is_some_and(|n| n > 0) && f["bad_signature"] == 0 && f["unsigned"] == 0,
        format!(
            "#{id} SERIAL2: {} frames signed with the key, {} with another, {} unsigned",
            f["good_signature"], f["bad_signature"], f["unsigned"]
        ),
    );
    let v0 = p["v0"].as_f64();
    for who in ["unsigned", "wrong_key"] {
        let r = &p[who];
        let ignored = r["acks"].as_array().is_some_and(|a| a.is_empty())
            && r["param_value_with_new_value"] == false
            && r["autopilot_version"] == false
            && r["param_after"].as_f64() == v0
            && v0.is_some()
            && r["mode_after"] == r["mode_before"]
            && r["mode_before"] == AP_GUIDED;
        m.check(
            ignored,
            format!(
                "#{id} SERIAL2 {who}: PARAM_SET {} {:?} -> {:?} read back, REQUEST_MESSAGE and DO_SET_MODE LOITER acks {}, mode {} -> {} (ignored)",
                p["param"], v0, r["param_after"].as_f64(), r["acks"], r["mode_before"], r["mode_after"]
            ),
        );
    }
    let r = &p["right_key"];
    m.check(
        r["param_value_with_new_value"] == true
            && r["param_after"].as_f64() == p["other"].as_f64()
            && r["ack"] == 0
            && r["restored"] == true,
        format!(
            "#{id} SERIAL2 keyed (control): PARAM_SET answered {}, read back {:?}, REQUEST_MESSAGE ack {}, restored {}",
            r["param_value_with_new_value"], r["param_after"].as_f64(), r["ack"], r["restored"]
        ),
    );
}

// The signed flights use instances 30-34.

/// The mission signed: `[signing] setup_on_vehicle` sets the key on two
/// fresh ArduCopters from the commander (SETUP_SIGNING on SERIAL0 at the
/// first heartbeat), `require_signed` drops their unsigned frames once
/// they sign; in flight a pymavlink probe on each copter's SERIAL2 finds
/// its frames signed with the key, an unsigned and a wrongly signed
/// PARAM_SET, REQUEST_MESSAGE and DO_SET_MODE ignored, the keyed PARAM_SET
/// and REQUEST_MESSAGE obeyed (the control); both arrive.
fn arducopter_two_signed_the_vehicles_refuse_unsigned_and_wrong_key_frames() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly(
        "arducopter_two_signed_the_vehicles_refuse_unsigned_and_wrong_key_frames",
        &[s(30), s(31)],
        Plan { signing: true, ..Plan::default() },
    );
}

/// The same mission and fleet unsigned, for the figures beside the signed
/// one (arrival time, closest pair). Not in CI (about 100 s of wall time
/// for a comparison): `cargo test --release --test realsitl -- --ignored
/// arducopter_two_unsigned`.
fn arducopter_two_unsigned_the_same_mission() {
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    fly("arducopter_two_unsigned_the_same_mission", &[s(32), s(33)], Plan::default());
}

/// The fence flight's commander dies this long after the group formed.
const FENCE_KILL_AFTER_FORMED: Duration = Duration::from_secs(5);
/// The fence probe flies the copter north at this speed, m/s.
const FENCE_PUSH_MPS: f64 = 5.0;
/// The geofence of `mission_toml`, `[north, east]`, and its north edge.
const GEOFENCE: [(f64, f64); 4] = [(-20.0, -20.0), (-20.0, 80.0), (80.0, 80.0), (80.0, -20.0)];
const FENCE_NORTH_M: f64 = 80.0;
/// How far past its fence the copter may get before its own fence action
/// (RTL) brings it back: from 5 m/s ArduCopter brakes in some 5 m.
const FENCE_OVERSHOOT_M: f64 = 15.0;
/// Wall-time bound of the fence probe.
const FENCE_PROBE_LIMIT: Duration = Duration::from_secs(90);

/// What the probe read back: the mission's geofence, enabled with the
/// ceiling and RTL.
fn check_fence_read_back(m: &mut Measured, id: u8, p: &serde_json::Value) {
    // In the mission frame (the crate's), where the geofence is given.
    let frame = NedFrame::new(Geodetic::new(ORIGIN.lat, ORIGIN.lon, ORIGIN.alt));
    let e7 = |v: &serde_json::Value| v.as_f64().unwrap_or(0.0) * 1e-7;
    let got: Vec<(f64, f64)> = p["fence"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|v| frame.to_ned(Geodetic::new(e7(&v[0]), e7(&v[1]), ORIGIN.alt)))
                .map(|n| (n.x, n.y))
                .collect()
        })
        .unwrap_or_default();
    // A vertex is 1e-7 degrees on the wire: about a centimetre.
    let same = got.len() == GEOFENCE.len()
        && got.iter().zip(GEOFENCE).all(|(g, w)| (g.0 - w.0).abs() < 0.05 && (g.1 - w.1).abs() < 0.05);
    let shown: Vec<String> = got.iter().map(|(n, e)| format!("({n:.1}, {e:.1})")).collect();
    m.check(
        same,
        format!("#{id} SERIAL2 reads back the fence [{}] (the geofence {GEOFENCE:?})", shown.join(", ")),
    );
    let pr = &p["params"];
    let want = [("FENCE_ENABLE", 1.0), ("FENCE_TYPE", 5.0), ("FENCE_ACTION", 1.0), ("FENCE_ALT_MAX", 43.0)];
    m.check(
        want.iter().all(|(k, v)| pr[k].as_f64().is_some_and(|x| (x - v).abs() < 1e-3)),
        format!("#{id} fence parameters {pr} (want {want:?})"),
    );
}

/// Sent past the fence, by its own channel: RTL on its own, saying why,
/// within the overshoot, and back inside by the end.
fn check_turned_back(m: &mut Measured, id: u8, p: &serde_json::Value, track: &[(Instant, f64, u32)]) {
    let modes: Vec<u32> = {
        let mut v: Vec<u32> = track.iter().map(|t| t.2).collect();
        v.dedup();
        v
    };
    let texts = p["texts"].to_string();
    m.check(
        modes.contains(&AP_RTL) && texts.to_lowercase().contains("fence"),
        format!("#{id} sent past the fence: modes {modes:?} (truth), its own words {texts}"),
    );
    let max_n = track.iter().map(|t| t.1).fold(f64::NEG_INFINITY, f64::max);
    let last_n = track.last().map_or(f64::NAN, |t| t.1);
    m.check(
        max_n <= FENCE_NORTH_M + FENCE_OVERSHOOT_M && max_n > FENCE_NORTH_M,
        format!(
            "#{id} flown north at {FENCE_PUSH_MPS} m/s: farthest {max_n:.1} m, {:.1} m past the fence (at most \
             {FENCE_OVERSHOOT_M})",
            max_n - FENCE_NORTH_M,
        ),
    );
    m.check(last_n < FENCE_NORTH_M, format!("#{id} back inside by the end: north {last_n:.1} m"));
}

/// The vehicle carries the fence: the commander puts the mission's geofence
/// and ceiling on two real ArduCopters before arming (MAV_MISSION_TYPE_FENCE
/// upload, read back, FENCE_* set, `fence` logged for each before its
/// launch), flies them, and is SIGKILLed; a pymavlink probe on one copter's
/// SERIAL2 reads the same fence back and flies the copter north out of it:
/// its own fence (RTL) turns it back.
fn arducopter_two_carry_the_fence_one_sent_past_it_is_turned_back_by_its_own_fence() {
    let test = "arducopter_two_carry_the_fence_one_sent_past_it_is_turned_back_by_its_own_fence";
    let s = |i| Spec { stack: Stack::ArduCopter, instance: i };
    let Some((work, vehicles, _slot)) = start_fleet(test, &[s(55), s(56)], &[], &[], None) else {
        return;
    };
    let python =
        common::python::bootstrap_venv(&common::python::manifest_dir().join("sitl/harness/requirements.txt"))
            .unwrap_or_else(|e| panic!("{test}: the pymavlink venv for the fence probe: {e}"));
    let config = work.path().join("mission.toml");
    std::fs::write(&config, mission_toml(test, &vehicles)).expect("write mission");
    let (mut commander, lines, out_thread) =
        spawn_commander(&config, &work.path().join("run")).expect("commander");
    let wall = Instant::now();
    let mut m = Measured::default();
    let (mut log, mut formed_at, mut fenced, mut launched_unfenced) =
        (Vec::new(), None, Vec::new(), Vec::new());
    // Bounded: FLIGHT_LIMIT of wall time, 10 Hz.
    while wall.elapsed() < FLIGHT_LIMIT
        && formed_at.is_none_or(|t: Instant| t.elapsed() < FENCE_KILL_AFTER_FORMED)
    {
        while let Ok(l) = lines.try_recv() {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&l.text) {
                let uav = v["fields"]["uav"].as_u64().unwrap_or(0);
                match v["fields"]["kind"].as_str() {
                    Some("fence") => fenced.push(uav),
                    Some("launch") if !fenced.contains(&uav) => launched_unfenced.push(uav),
                    _ => {}
                }
            }
            if l.text.contains("formed with") && formed_at.is_none() {
                formed_at = Some(l.at);
            }
            log.push(l.text);
        }
        if let Ok(Some(status)) = commander.try_wait() {
            m.failures.push(format!("the commander exited early: {status}"));
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = commander.kill();
    let _ = commander.wait();
    let stdout = out_thread.join().unwrap_or_default();
    fenced.sort_unstable();
    let want: Vec<u64> = vehicles.iter().map(|v| u64::from(v.sysid)).collect();
    m.check(
        fenced == want && launched_unfenced.is_empty(),
        format!("fence logged for {fenced:?} before their launch (launched without: {launched_unfenced:?})"),
    );
    if formed_at.is_none() {
        m.failures.push("the group never formed".into());
        post_mortem(test, &m.failures, &stdout, &log, &vehicles, work);
    }
    // The probe on its SERIAL2; its track and modes on SERIAL1 (truth).
    let v = &vehicles[0];
    let speed = FENCE_PUSH_MPS.to_string();
    let probe = spawn_serial2_probe(
        &python,
        "fence_probe.py",
        (v.spec.instance, v.sysid),
        &["--speed", &speed],
        FENCE_PROBE_LIMIT,
    );
    let mut track: Vec<(Instant, f64, u32)> = Vec::new();
    let t_probe = Instant::now();
    // Bounded: the probe's own limit and 10 s, 4 Hz.
    while !probe.is_finished() && t_probe.elapsed() < FENCE_PROBE_LIMIT + Duration::from_secs(10) {
        let seen = v.truth.seen();
        if let (Some(f), Some(b)) = (seen.fix, seen.beat) {
            if track.last().is_none_or(|t| t.0 != f.at) {
                track.push((f.at, ORIGIN.ne_of(f.lat, f.lon).0, b.custom_mode));
            }
        }
        std::thread::sleep(Duration::from_millis(250));
    }
    match probe.join().unwrap_or_else(|_| Err("the probe thread panicked".into())) {
        Ok(line) => match serde_json::from_str::<serde_json::Value>(&line) {
            Ok(p) => {
                check_fence_read_back(&mut m, v.sysid, &p);
                check_turned_back(&mut m, v.sysid, &p, &track);
                if !m.failures.is_empty() {
                    m.failures.push(format!("the probe said: {line}"));
                }
            }
            Err(_) => m.failures.push(format!("#{} fence probe: not JSON: {line}", v.sysid)),
        },
        Err(e) => m.failures.push(e),
    }
    if !m.failures.is_empty() {
        post_mortem(test, &m.failures, &stdout, &log, &vehicles, work);
    }
    say(&format!("{test}: passed in {:.0} s: {}", wall.elapsed().as_secs_f64(), m.notes.join("; ")));
    if std::env::var_os("REALSITL_KEEP").is_some() {
        say(&format!("{test}: run folder kept (REALSITL_KEEP): {}", work.keep().display()));
    }
}

/// `[(name, flight)]` of the flight functions named.
macro_rules! flights {
    ($($flight:ident),* $(,)?) => {
        &[$((stringify!($flight), $flight as fn())),*]
    };
}

/// The flights, PX4 ones first and the longest first within each kind (the
/// order their threads ask for a place in; see `flight_slot`).
const FLIGHTS: &[(&str, fn())] = flights![
    mixed_two_arducopter_two_px4_one_mission,
    commander_killed_each_vehicle_fails_safe_and_a_restart_leaves_them_alone,
    px4_pilot_takes_one_over_the_others_keep_clear_and_arrive,
    px4_three_one_killed_the_others_arrive_in_auto_loiter,
    arducopter_ten_one_group_one_killed_the_others_arrive,
    arducopter_three_one_loses_gps_the_others_arrive,
    arducopter_two_sites_two_each_cross_and_all_arrive,
    arducopter_two_carry_the_fence_one_sent_past_it_is_turned_back_by_its_own_fence,
    arducopter_three_one_killed_the_others_arrive_in_loiter,
    arducopter_three_in_gusting_wind_one_killed_the_others_arrive,
    arducopter_three_one_runs_low_on_battery_is_sent_home_the_others_arrive,
    arducopter_pilot_takes_one_over_the_others_keep_clear_and_arrive,
    arducopter_two_signed_the_vehicles_refuse_unsigned_and_wrong_key_frames,
    arducopter_two_one_killed_by_the_operator_the_other_arrives,
];

/// Flights run only when asked (`--ignored`): a comparison flight for the
/// README.
const BY_HAND: &[(&str, fn())] = flights![arducopter_two_unsigned_the_same_mission];

/// libtest's arguments and output (libtest-mimic), every flight on its own
/// thread: `flight_slot`, not the test threads, decides which fly at once.
fn main() -> std::process::ExitCode {
    STARTED.get_or_init(Instant::now);
    let mut args = libtest_mimic::Arguments::from_args();
    args.test_threads.get_or_insert(FLIGHTS.len() + BY_HAND.len());
    let trial = |&(name, flight): &(&'static str, fn()), by_hand: bool| {
        libtest_mimic::Trial::test(name, move || {
            flight();
            Ok(())
        })
        .with_ignored_flag(by_hand)
    };
    let trials =
        FLIGHTS.iter().map(|f| trial(f, false)).chain(BY_HAND.iter().map(|f| trial(f, true))).collect();
    libtest_mimic::run(&args, trials).exit_code()
}
