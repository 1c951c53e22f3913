//! Real autopilot SITL builds for tests: find them through the environment
//! (`ARDUPILOT_HOME`, `PX4_HOME_DIR`), start one instance per call in its own
//! temporary folder with the autopilot's own pid, SIGKILL and reap it on drop,
//! and read each vehicle's truth channel (a MAVLink port the commander does
//! not use: ArduCopter's SERIAL1 TCP server, PX4's GCS link).
//!
//! Every instance is started as `setpriv --pdeathsig KILL <binary> ...`
//! (setpriv execs, so the child's pid IS the autopilot): if the test process
//! dies without running its destructors, the kernel kills the autopilots too.
//! The death signal follows the thread that spawned the child, so start and
//! drop instances on the test's own thread.

use mavlink::dialects::ardupilotmega::*;
use mavlink::MessageData;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use swarmcore::link::codec::{Decoder, Encoder, SignatureStatus, SigningConfig, SigningKey};

/// Mean Earth radius used by the tests' own flat-earth conversion, metres.
/// (Deliberately not the library's frame code: the truth must not share the
/// commander's arithmetic. Over 100 m the flat-earth error is millimetres.)
const EARTH_R_M: f64 = 6_371_000.0;

/// A geodetic point, degrees and metres AMSL.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Home {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Altitude AMSL, metres.
    pub alt: f64,
}

impl Home {
    /// The point `north_m`, `east_m` from this one.
    pub fn offset(&self, north_m: f64, east_m: f64) -> Home {
        let dlat = (north_m / EARTH_R_M).to_degrees();
        let dlon = (east_m / (EARTH_R_M * self.lat.to_radians().cos())).to_degrees();
        Home { lat: self.lat + dlat, lon: self.lon + dlon, alt: self.alt }
    }

    /// `(north_m, east_m)` of `(lat, lon)` from this point.
    pub fn ne_of(&self, lat: f64, lon: f64) -> (f64, f64) {
        let n = (lat - self.lat).to_radians() * EARTH_R_M;
        let e = (lon - self.lon).to_radians() * EARTH_R_M * self.lat.to_radians().cos();
        (n, e)
    }
}

/// An ArduCopter SITL build found through `ARDUPILOT_HOME`.
#[derive(Debug, Clone)]
pub struct ArduPilotBuild {
    /// `$ARDUPILOT_HOME/build/sitl/bin/arducopter`.
    pub bin: PathBuf,
    /// `$ARDUPILOT_HOME/Tools/autotest/default_params/copter.parm`.
    pub copter_parm: PathBuf,
}

impl ArduPilotBuild {
    /// The build, or why there is none (for the skip notice).
    pub fn from_env() -> Result<Self, String> {
        let home = std::env::var_os("ARDUPILOT_HOME").filter(|v| !v.is_empty()).ok_or_else(|| {
            "no ArduCopter SITL (set ARDUPILOT_HOME to an ArduPilot tree with build/sitl/bin/arducopter)"
                .to_string()
        })?;
        let home = PathBuf::from(home);
        let bin = home.join("build/sitl/bin/arducopter");
        let copter_parm = home.join("Tools/autotest/default_params/copter.parm");
        if !is_executable(&bin) {
            return Err(format!(
                "no ArduCopter SITL: ARDUPILOT_HOME={} has no executable {}",
                home.display(),
                bin.display()
            ));
        }
        if !copter_parm.is_file() {
            return Err(format!("no ArduCopter SITL defaults: {} is missing", copter_parm.display()));
        }
        need_setpriv()?;
        Ok(Self { bin, copter_parm })
    }
}

/// How a PX4 build's `SIH_LOC_LAT0` / `SIH_LOC_LON0` are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HomeUnit {
    /// Int32, degrees x 1e7 (v1.13-v1.15).
    DegE7,
    /// Float, degrees.
    Deg,
}

/// A PX4 SITL build (SIH) found through `PX4_HOME_DIR`.
#[derive(Debug, Clone)]
pub struct Px4Build {
    /// `$PX4_HOME_DIR/build/px4_sitl_default/bin/px4`.
    pub bin: PathBuf,
    /// The ROMFS, `.../etc`.
    pub etc: PathBuf,
    /// The module command names of `bin/` (`px4-param`, ...): rcS runs them
    /// from PATH, so each instance gets its own links to `bin` (a copied
    /// build may hold them as plain files the shell cannot run).
    pub modules: Vec<String>,
    /// The unit of the SIH home parameters.
    pub home_unit: HomeUnit,
    /// The version the build names itself.
    pub version: String,
}

impl Px4Build {
    /// The build, or why there is none or why it cannot be used.
    pub fn from_env() -> Result<Self, String> {
        let home = std::env::var_os("PX4_HOME_DIR").filter(|v| !v.is_empty()).ok_or_else(|| {
            "no PX4 SITL (set PX4_HOME_DIR to a PX4-Autopilot tree with build/px4_sitl_default/bin/px4)"
                .to_string()
        })?;
        let build = PathBuf::from(home).join("build/px4_sitl_default");
        let bin = build.join("bin/px4");
        let etc = build.join("etc");
        if !is_executable(&bin) || !etc.join("init.d-posix/rcS").is_file() {
            return Err(format!(
                "no PX4 SITL: PX4_HOME_DIR has no executable {} with {}",
                bin.display(),
                etc.join("init.d-posix/rcS").display()
            ));
        }
        need_setpriv()?;
        let mut modules: Vec<String> = std::fs::read_dir(build.join("bin"))
            .map_err(|e| format!("cannot list {}: {e}", build.join("bin").display()))?
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with("px4-"))
            .collect();
        modules.sort();
        let version = px4_version(&etc, &bin);
        let home_unit = px4_home_unit(&etc, &version)?;
        Ok(Self { bin, etc, modules, home_unit, version })
    }
}

fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt;
    std::fs::metadata(p).map(|m| m.is_file() && m.permissions().mode() & 0o111 != 0).unwrap_or(false)
}

fn need_setpriv() -> Result<(), String> {
    let ok = Command::new("setpriv")
        .arg("--help")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).contains("pdeathsig"))
        .unwrap_or(false);
    if ok {
        Ok(())
    } else {
        Err("no `setpriv --pdeathsig` (util-linux), which the tests need so no autopilot outlives them"
            .into())
    }
}

fn xz_text(path: &Path) -> Option<String> {
    let out = Command::new("xz").arg("-dc").arg(path).stderr(Stdio::null()).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The firmware version from the component metadata, else the binary's tag.
fn px4_version(etc: &Path, bin: &Path) -> String {
    if let Some(text) = xz_text(&etc.join("extras/component_general.json.xz")) {
        if let Some(i) = text.find("Firmware/v") {
            let rest = &text[i + "Firmware/".len()..];
            if let Some(end) = rest.find('/') {
                return rest[..end].to_string();
            }
        }
    }
    if let Ok(bytes) = std::fs::read(bin) {
        for tag in ["-dirty", "-base"] {
            if let Some(i) = find_bytes(&bytes, tag.as_bytes()) {
                let start = bytes[..i].iter().rposition(|&b| b == b'v').unwrap_or(i);
                if i - start < 12 {
                    return String::from_utf8_lossy(&bytes[start..i + tag.len()]).into_owned();
                }
            }
        }
    }
    "unknown version".into()
}

fn find_bytes(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// The SIH home's unit from the build's parameter metadata (else from the
/// version); a build we cannot handle is refused, named.
fn px4_home_unit(etc: &Path, version: &str) -> Result<HomeUnit, String> {
    let meta = etc.join("extras/parameters.json.xz");
    if let Some(text) = xz_text(&meta) {
        let doc: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| format!("PX4 {version}: {} is not JSON: {e}", meta.display()))?;
        let param = doc["parameters"]
            .as_array()
            .and_then(|ps| ps.iter().find(|p| p["name"] == "SIH_LOC_LAT0"))
            .ok_or_else(|| format!("PX4 {version} has no parameter SIH_LOC_LAT0: cannot set its SIH home"))?;
        return match (param["type"].as_str(), param["units"].as_str()) {
            (Some("Int32"), Some("deg*1e7")) => Ok(HomeUnit::DegE7),
            (Some("Float"), Some("deg")) => Ok(HomeUnit::Deg),
            (t, u) => {
                Err(format!("PX4 {version}: SIH_LOC_LAT0 is {t:?} in {u:?}, which the tests cannot handle"))
            }
        };
    }
    if ["v1.13.", "v1.14.", "v1.15."].iter().any(|v| version.starts_with(v)) {
        Ok(HomeUnit::DegE7)
    } else {
        Err(format!(
            "PX4 {version} without readable {}: cannot tell the unit of SIH_LOC_LAT0",
            meta.display()
        ))
    }
}

/// One running autopilot process in its own temporary folder.
pub struct Instance {
    /// e.g. `arducopter -I 2` (for messages).
    pub name: String,
    /// The autopilot's own pid.
    pub pid: u32,
    /// When it was SIGKILLed, if it was.
    pub killed_at: Option<Instant>,
    child: Child,
    log: PathBuf,
    // Last field: removed after the process is dead.
    dir: tempfile::TempDir,
}

impl Instance {
    /// SIGKILL the autopilot and reap it; returns the instant the signal
    /// was sent (taken just before, so a delay measured from it is an upper
    /// bound).
    pub fn kill(&mut self) -> Instant {
        if let Some(t) = self.killed_at {
            return t;
        }
        let t = Instant::now();
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.killed_at = Some(t);
        t
    }

    /// True while the process runs.
    pub fn alive(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// The last `lines` lines of its console log.
    pub fn log_tail(&self, lines: usize) -> String {
        let s = std::fs::read_to_string(&self.log).unwrap_or_default();
        let v: Vec<&str> = s.lines().collect();
        v[v.len().saturating_sub(lines)..].join("\n")
    }

    /// Its working folder.
    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        self.kill();
    }
}

fn instance_dir(tag: &str) -> Result<tempfile::TempDir, String> {
    tempfile::Builder::new()
        .prefix(&format!("realsitl-{tag}-"))
        .tempdir_in("/tmp")
        .map_err(|e| format!("temp dir: {e}"))
}

fn spawn(
    name: String,
    dir: tempfile::TempDir,
    program: &Path,
    args: &[String],
    env: &[(&str, String)],
) -> Result<Instance, String> {
    let log = dir.path().join("console.log");
    let out = std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?;
    let err = out.try_clone().map_err(|e| format!("{}: {e}", log.display()))?;
    let mut cmd = Command::new("setpriv");
    cmd.arg("--pdeathsig").arg("KILL").arg(program).args(args).current_dir(dir.path());
    for (k, v) in env {
        cmd.env(k, v);
    }
    // PX4's px4-rc.simulator would copy these as they are into
    // SIH_LOC_LAT0/LON0 (deg x 1e7 in v1.15): the home comes from
    // px4-rc.params only.
    for k in ["PX4_HOME_LAT", "PX4_HOME_LON", "PX4_HOME_ALT"] {
        cmd.env_remove(k);
    }
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::from(out))
        .stderr(Stdio::from(err))
        .spawn()
        .map_err(|e| format!("cannot start {name}: {e}"))?;
    let pid = child.id();
    Ok(Instance { name, pid, killed_at: None, child, log, dir })
}

/// Starts ArduCopter SITL instance `-I instance` with `sysid`, at `home`,
/// SERIAL0 a UDP client to `127.0.0.1:gcs_port` (the commander's udpin).
/// Its SERIAL1 is TCP `5762 + 10 * instance` ([`Truth::ardupilot_serial1`]).
pub fn start_arducopter(
    b: &ArduPilotBuild,
    instance: u8,
    sysid: u8,
    home: Home,
    gcs_port: u16,
) -> Result<Instance, String> {
    start_arducopter_with(b, instance, sysid, home, gcs_port, &[])
}

/// [`start_arducopter`] with more parameters in its defaults file (e.g.
/// the simulator's wind, `SIM_WIND_SPD`, or a failsafe, `FS_GCS_ENABLE`).
pub fn start_arducopter_with(
    b: &ArduPilotBuild,
    instance: u8,
    sysid: u8,
    home: Home,
    gcs_port: u16,
    params: &[(&str, f64)],
) -> Result<Instance, String> {
    let dir = instance_dir(&format!("ap{instance}"))?;
    let extra = dir.path().join("extra.parm");
    // 4.7 calls the sysid MAV_SYSID, earlier versions SYSID_THISMAV; the
    // unknown one is ignored.
    let mut text = format!("SYSID_THISMAV {sysid}\nMAV_SYSID {sysid}\n");
    for (name, value) in params {
        text.push_str(&format!("{name} {value}\n"));
    }
    std::fs::write(&extra, text).map_err(|e| format!("{}: {e}", extra.display()))?;
    let args = vec![
        "--model".into(),
        "+".into(),
        "--speedup".into(),
        "1".into(),
        "-I".into(),
        instance.to_string(),
        "--defaults".into(),
        format!("{},{}", b.copter_parm.display(), extra.display()),
        "--home".into(),
        format!("{:.8},{:.8},{:.2},0", home.lat, home.lon, home.alt),
        "--serial0".into(),
        format!("udpclient:127.0.0.1:{gcs_port}"),
    ];
    spawn(format!("arducopter -I {instance}"), dir, &b.bin, &args, &[])
}

/// Starts PX4 SIH instance `-i instance` (sysid instance+1) at `home`, its
/// offboard link sending to `127.0.0.1:offboard_port` (the commander's
/// udpin) and its GCS link to `127.0.0.1:gcs_port` (the truth channel), with
/// no .ulg logging. The home and the links are set by `px4-rc.params` and
/// `px4-rc.mavlink` in the instance folder, first on PATH, which rcS sources.
pub fn start_px4(
    b: &Px4Build,
    instance: u8,
    home: Home,
    offboard_port: u16,
    gcs_port: u16,
) -> Result<Instance, String> {
    start_px4_with(b, instance, home, offboard_port, gcs_port, &[])
}

/// [`start_px4`] with more parameters set in its `px4-rc.params` (e.g. the
/// failsafes `NAV_DLL_ACT`, `COM_OBL_RC_ACT`); whole numbers are written
/// as integers (PX4's int32 parameters refuse `2.0`).
pub fn start_px4_with(
    b: &Px4Build,
    instance: u8,
    home: Home,
    offboard_port: u16,
    gcs_port: u16,
    params: &[(&str, f64)],
) -> Result<Instance, String> {
    let dir = instance_dir(&format!("px4-{instance}"))?;
    let io = |p: &Path, e: std::io::Error| format!("{}: {e}", p.display());
    let modbin = dir.path().join("bin");
    std::fs::create_dir(&modbin).map_err(|e| io(&modbin, e))?;
    for m in &b.modules {
        let target = if m.ends_with(".sh") { b.bin.with_file_name(m) } else { b.bin.clone() };
        std::os::unix::fs::symlink(&target, modbin.join(m)).map_err(|e| io(&modbin.join(m), e))?;
    }
    let (lat, lon) = match b.home_unit {
        HomeUnit::DegE7 => {
            (format!("{}", (home.lat * 1e7).round() as i64), format!("{}", (home.lon * 1e7).round() as i64))
        }
        HomeUnit::Deg => (format!("{:.8}", home.lat), format!("{:.8}", home.lon)),
    };
    let mut text = format!(
        "param set SIH_LOC_LAT0 {lat}\nparam set SIH_LOC_LON0 {lon}\nparam set SIH_LOC_H0 {:.2}\nparam set SDLOG_MODE -1\n",
        home.alt
    );
    for (name, value) in params {
        if value.fract() == 0.0 {
            text.push_str(&format!("param set {name} {}\n", *value as i64));
        } else {
            text.push_str(&format!("param set {name} {value}\n"));
        }
    }
    let params = dir.path().join("px4-rc.params");
    std::fs::write(&params, text).map_err(|e| io(&params, e))?;
    let gcs_local = 18570 + u32::from(instance);
    let mav = dir.path().join("px4-rc.mavlink");
    std::fs::write(
        &mav,
        format!(
            "mavlink start -x -u {gcs_local} -r 4000000 -f -o {gcs_port}\n\
             mavlink stream -r 10 -s GLOBAL_POSITION_INT -u {gcs_local}\n\
             mavlink start -x -u {} -r 4000000 -f -m onboard -o {offboard_port}\n",
            14580 + u32::from(instance)
        ),
    )
    .map_err(|e| io(&mav, e))?;
    let path = format!(
        "{}:{}:{}",
        dir.path().display(),
        modbin.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let args = vec!["-i".into(), instance.to_string(), "-d".into(), b.etc.display().to_string()];
    let env =
        [("PATH", path), ("PX4_SYS_AUTOSTART", "10040".to_string()), ("PX4_SIMULATOR", "sihsim".to_string())];
    spawn(format!("px4 -i {instance}"), dir, &b.bin, &args, &env)
}

/// A free loopback UDP port (bound and released: the commander binds it
/// next, within the same second).
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").and_then(|s| s.local_addr()).map(|a| a.port()).unwrap_or(0)
}

/// A position report from the truth channel.
#[derive(Debug, Clone, Copy)]
pub struct Fix {
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// Height above home, metres.
    pub rel_alt_m: f64,
    /// Velocity north, east, m/s.
    pub vn: f64,
    /// East, m/s.
    pub ve: f64,
    /// When it arrived.
    pub at: Instant,
}

/// A heartbeat from the truth channel.
#[derive(Debug, Clone, Copy)]
pub struct Beat {
    /// The autopilot's custom mode.
    pub custom_mode: u32,
    /// Armed flag of base_mode.
    pub armed: bool,
    /// When it arrived.
    pub at: Instant,
}

/// What a truth channel has seen.
#[derive(Debug, Clone, Default)]
pub struct Seen {
    /// Latest GLOBAL_POSITION_INT.
    pub fix: Option<Fix>,
    /// Latest HEARTBEAT of the autopilot component.
    pub beat: Option<Beat>,
    /// Every heartbeat whose mode or armed flag differs from the one
    /// before (the first one included): the vehicle's own mode history.
    pub changes: Vec<Beat>,
    /// PARAM_VALUEs received, by name.
    pub params: Vec<(String, f32)>,
    /// Tilt from the vertical (ATTITUDE roll and pitch), degrees, with
    /// when it came: how hard the vehicle leans (into a wind, say).
    pub tilt: Vec<(Instant, f64)>,
    /// The battery's charge used since boot (BATTERY_STATUS
    /// `current_consumed`), mAh, once reported.
    pub battery_consumed_mah: Option<i32>,
    /// Frames from the vehicle so far.
    pub frames: u64,
    /// Of those, frames carrying a MAVLink 2 signature (not checked here:
    /// the signing probe checks them with pymavlink).
    pub signed: u64,
    /// Unsigned frames before the first signed one (a fresh instance has
    /// no key yet) and after it (once keyed, ArduPilot signs everything).
    pub unsigned_before_signed: u64,
    /// See `unsigned_before_signed`.
    pub unsigned_after_signed: u64,
}

impl Seen {
    /// The last PARAM_VALUE of `name`, if one came.
    pub fn param(&self, name: &str) -> Option<f32> {
        self.params.iter().rev().find(|(n, _)| n == name).map(|(_, v)| *v)
    }
}

/// A reader thread on one vehicle's truth channel.
pub struct Truth {
    seen: Arc<Mutex<Seen>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    /// The way back to the vehicle, once the channel is up.
    writer: Arc<Mutex<Option<Writer>>>,
    /// Frames of the truth channel's own identity (signed when it has a key).
    encoder: Arc<Mutex<Encoder>>,
    sysid: u8,
}

fn unix_us() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

/// The sending half of a truth channel.
enum Writer {
    Tcp(TcpStream),
    Udp(UdpSocket, SocketAddr),
}

/// The truth channel's own MAVLink identity: a second ground station, not
/// the commander (255), so ArduPilot's GCS failsafe does not count it.
const TRUTH_SYSID: u8 = 253;
const TRUTH_COMPID: u8 = 190;

/// How long a truth reader may live at most (every loop bounded).
const TRUTH_MAX: Duration = Duration::from_secs(900);

enum Chan {
    Tcp(u16, Option<TcpStream>),
    Udp(UdpSocket),
}

impl Truth {
    /// ArduCopter's SERIAL1 (TCP `5762 + 10 * instance`): connects (retrying
    /// while SITL boots) and asks for GLOBAL_POSITION_INT at 10 Hz on that
    /// port only (ArduPilot's stream rates are per port), again every 3 s
    /// until it comes.
    pub fn ardupilot_serial1(instance: u8, sysid: u8) -> Truth {
        Self::spawn(Chan::Tcp(5762 + 10 * u16::from(instance), None), sysid, None)
    }

    /// [`Truth::ardupilot_serial1`] signing what it sends with `key`: once
    /// the vehicle stores a key, SERIAL1 (channel 1) refuses unsigned
    /// frames, our stream requests included.
    pub fn ardupilot_serial1_signed(instance: u8, sysid: u8, key: SigningKey) -> Truth {
        Self::spawn(Chan::Tcp(5762 + 10 * u16::from(instance), None), sysid, Some(key))
    }

    /// A UDP socket PX4's GCS link sends to (see [`start_px4`]).
    pub fn udp(socket: UdpSocket, sysid: u8) -> Truth {
        Self::spawn(Chan::Udp(socket), sysid, None)
    }

    fn spawn(mut chan: Chan, sysid: u8, key: Option<SigningKey>) -> Truth {
        let seen = Arc::new(Mutex::new(Seen::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let writer: Arc<Mutex<Option<Writer>>> = Arc::new(Mutex::new(None));
        let mut enc = Encoder::new(TRUTH_SYSID, TRUTH_COMPID);
        // Link id 1: a stream of its own beside the commander's (link 0).
        enc.set_signing(key.map(|k| SigningConfig { link_id: 1, ..SigningConfig::new(k) }));
        let encoder = Arc::new(Mutex::new(enc));
        let (s2, st2, w2, e2) = (seen.clone(), stop.clone(), writer.clone(), encoder.clone());
        let thread = std::thread::spawn(move || {
            let start = Instant::now();
            let mut dec = Decoder::new();
            let mut buf = vec![0u8; 65536];
            let mut last_ask: Option<Instant> = None;
            while !st2.load(Ordering::Relaxed) && start.elapsed() < TRUTH_MAX {
                let n = match &mut chan {
                    Chan::Udp(s) => match s.recv_from(&mut buf) {
                        Ok((n, from)) => {
                            if let Ok(mut w) = w2.lock() {
                                if w.is_none() {
                                    *w = s.try_clone().ok().map(|c| Writer::Udp(c, from));
                                }
                            }
                            n
                        }
                        Err(_) => continue, // read timeout: check the stop flag
                    },
                    Chan::Tcp(port, stream) => {
                        if stream.is_none() {
                            let addr = SocketAddr::from(([127, 0, 0, 1], *port));
                            match TcpStream::connect_timeout(&addr, Duration::from_millis(300)) {
                                Ok(s) => {
                                    let _ = s.set_read_timeout(Some(Duration::from_millis(200)));
                                    if let Ok(mut w) = w2.lock() {
                                        *w = s.try_clone().ok().map(Writer::Tcp);
                                    }
                                    *stream = Some(s);
                                }
                                Err(_) => {
                                    std::thread::sleep(Duration::from_millis(300));
                                    continue;
                                }
                            }
                        }
                        let Some(s) = stream.as_mut() else { continue };
                        let has_fix = s2.lock().map(|g| g.fix.is_some()).unwrap_or(false);
                        if !has_fix && last_ask.is_none_or(|t| t.elapsed() > Duration::from_secs(3)) {
                            last_ask = Some(Instant::now());
                            // Positions at 10 Hz, attitude at 4 Hz, the battery at 2 Hz.
                            for (id, us) in [
                                (GLOBAL_POSITION_INT_DATA::ID, 100_000.0),
                                (ATTITUDE_DATA::ID, 250_000.0),
                                (BATTERY_STATUS_DATA::ID, 500_000.0),
                            ] {
                                let ask = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                                    param1: id as f32,
                                    param2: us,
                                    command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                                    target_system: sysid,
                                    target_component: 1,
                                    ..Default::default()
                                });
                                // A sysid of its own (not the commander's 255).
                                let frame = e2.lock().map(|mut e| e.encode(&ask, unix_us()));
                                if let Ok(frame) = frame {
                                    let _ = s.write_all(&frame);
                                }
                            }
                        }
                        match s.read(&mut buf) {
                            Ok(0) => {
                                // Closed: the vehicle is gone (or rebooting).
                                *stream = None;
                                std::thread::sleep(Duration::from_millis(300));
                                continue;
                            }
                            Ok(n) => n,
                            Err(e)
                                if matches!(
                                    e.kind(),
                                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                                ) =>
                            {
                                continue
                            }
                            Err(_) => {
                                *stream = None;
                                continue;
                            }
                        }
                    }
                };
                let now = Instant::now();
                let frames = dec.decode(&buf[..n]);
                let Ok(mut g) = s2.lock() else { break };
                for f in frames {
                    if f.sysid != sysid || f.compid != 1 {
                        continue;
                    }
                    g.frames += 1;
                    if f.signature == SignatureStatus::Unsigned {
                        if g.signed == 0 {
                            g.unsigned_before_signed += 1;
                        } else {
                            g.unsigned_after_signed += 1;
                        }
                    } else {
                        g.signed += 1;
                    }
                    match f.message {
                        MavMessage::HEARTBEAT(h) => {
                            let b = Beat {
                                custom_mode: h.custom_mode,
                                armed: h.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                                at: now,
                            };
                            if g.changes
                                .last()
                                .is_none_or(|l| (l.custom_mode, l.armed) != (b.custom_mode, b.armed))
                            {
                                g.changes.push(b);
                            }
                            g.beat = Some(b);
                        }
                        MavMessage::ATTITUDE(a) => {
                            let tilt = (a.roll.cos() * a.pitch.cos()).clamp(-1.0, 1.0).acos().to_degrees();
                            g.tilt.push((now, f64::from(tilt)));
                        }
                        MavMessage::BATTERY_STATUS(b) if b.current_consumed >= 0 => {
                            g.battery_consumed_mah = Some(b.current_consumed);
                        }
                        MavMessage::PARAM_VALUE(p) => {
                            let name = p.param_id.to_str().unwrap_or_default().to_string();
                            g.params.push((name, p.param_value));
                        }
                        MavMessage::GLOBAL_POSITION_INT(p) if p.lat != 0 || p.lon != 0 => {
                            g.fix = Some(Fix {
                                lat: f64::from(p.lat) * 1e-7,
                                lon: f64::from(p.lon) * 1e-7,
                                rel_alt_m: f64::from(p.relative_alt) * 1e-3,
                                vn: f64::from(p.vx) * 1e-2,
                                ve: f64::from(p.vy) * 1e-2,
                                at: now,
                            })
                        }
                        _ => {}
                    }
                }
            }
        });
        Truth { seen, stop, thread: Some(thread), writer, encoder, sysid }
    }

    /// What the channel has seen so far.
    pub fn seen(&self) -> Seen {
        self.seen.lock().map(|g| g.clone()).unwrap_or_default()
    }

    /// Sends `msg` to the vehicle on this channel, as a second ground
    /// station (sysid 253); an error until the channel is up.
    pub fn send(&self, msg: &MavMessage) -> Result<(), String> {
        let frame =
            self.encoder.lock().map_err(|_| "truth encoder poisoned".to_string())?.encode(msg, unix_us());
        let mut w = self.writer.lock().map_err(|_| "truth writer poisoned".to_string())?;
        match w.as_mut() {
            Some(Writer::Tcp(s)) => s.write_all(&frame).map_err(|e| format!("truth tcp: {e}")),
            Some(Writer::Udp(s, to)) => {
                s.send_to(&frame, *to).map(|_| ()).map_err(|e| format!("truth udp: {e}"))
            }
            None => Err(format!("#{}: the truth channel is not up yet", self.sysid)),
        }
    }

    /// Asks the vehicle to switch to `custom_mode` (MAV_CMD_DO_SET_MODE,
    /// custom mode enabled; PX4's main and sub mode are bits 16-23 and
    /// 24-31 of `custom_mode`, sent as param2 and param3), as a pilot's
    /// ground station would.
    pub fn set_mode(&self, autopilot_is_px4: bool, custom_mode: u32) -> Result<(), String> {
        let (p2, p3) = if autopilot_is_px4 {
            (f32::from(((custom_mode >> 16) & 0xff) as u8), f32::from(((custom_mode >> 24) & 0xff) as u8))
        } else {
            (custom_mode as f32, 0.0)
        };
        self.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            param1: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            param2: p2,
            param3: p3,
            target_system: self.sysid,
            target_component: 1,
            ..Default::default()
        }))
    }

    /// Sets one parameter (PARAM_SET, as a float; the vehicle answers with
    /// PARAM_VALUE into [`Seen::params`]).
    pub fn set_param(&self, name: &str, value: f32) -> Result<(), String> {
        self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: self.sysid,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }))
    }

    /// Asks for one parameter's value (it comes back into [`Seen::params`]).
    pub fn request_param(&self, name: &str) -> Result<(), String> {
        self.send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: self.sysid,
            target_component: 1,
            param_id: name.into(),
        }))
    }
}

impl Drop for Truth {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// A UDP socket on a free loopback port for a PX4 GCS link, with a read
/// timeout so its reader can stop.
pub fn truth_socket() -> std::io::Result<UdpSocket> {
    let s = UdpSocket::bind("127.0.0.1:0")?;
    s.set_read_timeout(Some(Duration::from_millis(200)))?;
    Ok(s)
}
