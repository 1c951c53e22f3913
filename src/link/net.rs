//! Thin tokio glue over the sans-I/O sessions: our own UDP sockets, a
//! sysid -> peer address table per endpoint, a poll timer, the tlog, and the
//! [`Fleet`] handle the commander uses.
//!
//! Shared state is one plain struct behind a `std::sync::Mutex`; nothing
//! awaits while holding it (sends use the non-blocking `try_send_to`), so the
//! handle's methods are synchronous and cheap to call from the control loop.

use std::collections::{HashMap, HashSet};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::str::FromStr;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use mavlink::dialects::ardupilotmega::MavCmd;
use tokio::net::UdpSocket;
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::codec::{DecodeCounters, Decoder, Frame, MavMessage};
use super::session::{
    gcs_heartbeat, CommandId, Session, SessionConfig, SessionEvent, SetpointError, Target, VehicleState,
};
use super::tlog::{TlogError, TlogWriter};
use crate::frame::{Geodetic, NedFrame};

/// Errors of the link's socket half.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// An endpoint string is not `udpin:ADDR:PORT` or `udpout:ADDR:PORT`.
    #[error("bad endpoint {0:?}: expected udpin:ADDR:PORT or udpout:ADDR:PORT")]
    BadEndpoint(String),
    /// The socket could not be bound.
    #[error("endpoint {endpoint}: {source}")]
    Bind {
        /// The endpoint string.
        endpoint: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// One sysid listed as expected on two endpoints of one network.
    #[error("sysid {sysid} expected on two endpoints: {first} and {second}")]
    DuplicateExpectedSysid {
        /// The sysid.
        sysid: u8,
        /// One endpoint.
        first: String,
        /// The other.
        second: String,
    },
    /// No vehicle with that sysid.
    #[error("no vehicle with sysid {0}")]
    UnknownVehicle(u8),
    /// The setpoint was not sent.
    #[error("vehicle {sysid}: {source}")]
    Setpoint {
        /// The vehicle.
        sysid: u8,
        /// Why.
        source: SetpointError,
    },
    /// An operation could not start.
    #[error("vehicle {sysid}: {reason}")]
    Operation {
        /// The vehicle.
        sysid: u8,
        /// Why.
        reason: String,
    },
    /// The tlog could not be created.
    #[error(transparent)]
    Tlog(#[from] TlogError),
}

/// Where and how to reach vehicles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EndpointSpec {
    /// We listen on ADDR:PORT; vehicles send first; we reply to their address.
    UdpIn(SocketAddr),
    /// We send to ADDR:PORT first (from an ephemeral local port).
    UdpOut(SocketAddr),
}

impl FromStr for EndpointSpec {
    type Err = LinkError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || LinkError::BadEndpoint(s.to_string());
        let (kind, addr) = s.split_once(':').ok_or_else(bad)?;
        let addr: SocketAddr = addr.parse().map_err(|_| bad())?;
        match kind {
            "udpin" => Ok(Self::UdpIn(addr)),
            "udpout" => Ok(Self::UdpOut(addr)),
            _ => Err(bad()),
        }
    }
}

impl std::fmt::Display for EndpointSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
        }
    }
}

/// One endpoint and the sysids expected behind it.
#[derive(Debug, Clone)]
pub struct EndpointConfig {
    /// The socket.
    pub spec: EndpointSpec,
    /// Sysids expected on it; empty accepts any sysid (discovered on its
    /// first autopilot heartbeat).
    pub expected_sysids: Vec<u8>,
}

impl EndpointConfig {
    /// An endpoint from its config string and expected sysids.
    pub fn parse(spec: &str, expected_sysids: &[u8]) -> Result<Self, LinkError> {
        Ok(Self { spec: spec.parse()?, expected_sysids: expected_sysids.to_vec() })
    }
}

/// The fleet's link settings.
#[derive(Debug, Clone)]
pub struct FleetConfig {
    /// Sockets; all of them form one sysid namespace (network).
    pub endpoints: Vec<EndpointConfig>,
    /// Per-vehicle defaults (the sysid is set per vehicle).
    pub session: SessionConfig,
    /// Per-vehicle overrides (signing keys, origin offsets), by sysid.
    pub per_vehicle: HashMap<u8, SessionConfig>,
    /// The mission origin; `None`: the first vehicle's EKF origin.
    pub mission_origin: Option<Geodetic>,
    /// Write every frame in and out here.
    pub tlog_path: Option<PathBuf>,
    /// Internal timer for the sessions' `poll` (>= 2 Hz).
    pub poll_hz: f64,
    /// Event channel capacity.
    pub event_capacity: usize,
}

impl FleetConfig {
    /// A config with these endpoints and default sessions.
    pub fn new(endpoints: Vec<EndpointConfig>) -> Self {
        Self {
            endpoints,
            session: SessionConfig::new(0),
            per_vehicle: HashMap::new(),
            mission_origin: None,
            tlog_path: None,
            poll_hz: 20.0,
            event_capacity: 4096,
        }
    }
}

/// What the fleet reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum FleetEvent {
    /// A vehicle's session event.
    Vehicle {
        /// The vehicle.
        sysid: u8,
        /// What happened.
        event: SessionEvent,
    },
    /// A sysid was heard on a second endpoint (or from a second address
    /// while the first still talks): a configuration error, never merged.
    DuplicateSysid {
        /// The sysid.
        sysid: u8,
        /// Where it was first heard.
        first: String,
        /// Where it was heard again.
        second: String,
    },
    /// A sysid not in the endpoint's expected list: ignored.
    UnexpectedSysid {
        /// The sysid.
        sysid: u8,
        /// The endpoint.
        endpoint: String,
    },
    /// The mission origin was set (from config or the first vehicle).
    MissionOrigin {
        /// The origin.
        origin: Geodetic,
    },
}

/// Counters of the socket half.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct FleetCounters {
    /// Datagrams received.
    pub datagrams_in: u64,
    /// Frames accepted by the decoders.
    pub frames_in: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Bad CRC.
    pub bad_crc: u64,
    /// Unparseable bytes or frames (including unknown message ids).
    pub unparseable: u64,
    /// Valid frames from an unknown address or sysid, ignored.
    pub unknown_sender: u64,
    /// Frames not sent (socket full, no peer address yet).
    pub dropped: u64,
}

struct Endpoint {
    name: String,
    spec: EndpointSpec,
    socket: Arc<UdpSocket>,
    expected: HashSet<u8>,
    decoder: Decoder,
    /// sysid -> (address, last heard).
    peers: HashMap<u8, (SocketAddr, f64)>,
}

struct State {
    endpoints: Vec<Endpoint>,
    sessions: HashMap<u8, Session>,
    /// sysid -> endpoint index that owns it.
    owner: HashMap<u8, usize>,
    reported: HashSet<(u8, u8)>,
    mission: Option<NedFrame>,
    counters: FleetCounters,
    tlog: Option<TlogWriter>,
    cfg: FleetConfig,
}

/// The commander's handle on the fleet's link. Cheap to clone.
#[derive(Clone)]
pub struct Fleet {
    state: Arc<Mutex<State>>,
    events: broadcast::Sender<FleetEvent>,
    start: Instant,
    tracker: TaskTracker,
    token: CancellationToken,
}

fn unix_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0)
}

impl Fleet {
    /// Binds every endpoint and spawns the socket and poll tasks; they stop
    /// when `token` is cancelled (the tlog is flushed then).
    pub async fn spawn(cfg: FleetConfig, token: CancellationToken) -> Result<Self, LinkError> {
        let mut endpoints = Vec::new();
        let mut expected_at: HashMap<u8, String> = HashMap::new();
        for ep in &cfg.endpoints {
            let name = ep.spec.to_string();
            for &s in &ep.expected_sysids {
                if let Some(first) = expected_at.insert(s, name.clone()) {
                    return Err(LinkError::DuplicateExpectedSysid { sysid: s, first, second: name });
                }
            }
            let bind: SocketAddr = match ep.spec {
                EndpointSpec::UdpIn(a) => a,
                EndpointSpec::UdpOut(a) if a.is_ipv4() => "0.0.0.0:0".parse().unwrap_or(a),
                EndpointSpec::UdpOut(a) => "[::]:0".parse().unwrap_or(a),
            };
            let socket = UdpSocket::bind(bind)
                .await
                .map_err(|source| LinkError::Bind { endpoint: name.clone(), source })?;
            endpoints.push(Endpoint {
                name,
                spec: ep.spec,
                socket: Arc::new(socket),
                expected: ep.expected_sysids.iter().copied().collect(),
                decoder: Decoder::new(),
                peers: HashMap::new(),
            });
        }
        let tlog = match &cfg.tlog_path {
            Some(p) => Some(TlogWriter::create(p)?),
            None => None,
        };
        let start = Instant::now();
        let unix_at_start = unix_us();
        let mut cfg = cfg;
        cfg.session.unix_us_at_start = unix_at_start;
        for v in cfg.per_vehicle.values_mut() {
            v.unix_us_at_start = unix_at_start;
        }
        let (events, _) = broadcast::channel(cfg.event_capacity.max(16));
        let mission = cfg.mission_origin.map(NedFrame::new);
        let mut state = State {
            endpoints,
            sessions: HashMap::new(),
            owner: HashMap::new(),
            reported: HashSet::new(),
            mission,
            counters: FleetCounters::default(),
            tlog,
            cfg,
        };
        for (i, ep) in state.endpoints.iter().enumerate() {
            for &s in &ep.expected {
                state.owner.insert(s, i);
            }
        }
        let expected: Vec<u8> = state.owner.keys().copied().collect();
        for s in expected {
            state.ensure_session(s, 0.0);
        }
        if let Some(m) = state.mission {
            let _ = events.send(FleetEvent::MissionOrigin { origin: m.origin() });
        }
        let fleet =
            Self { state: Arc::new(Mutex::new(state)), events, start, tracker: TaskTracker::new(), token };
        let sockets: Vec<Arc<UdpSocket>> = fleet.lock().endpoints.iter().map(|e| e.socket.clone()).collect();
        for (i, socket) in sockets.into_iter().enumerate() {
            let f = fleet.clone();
            fleet.tracker.spawn(async move { f.recv_loop(i, socket).await });
        }
        let f = fleet.clone();
        fleet.tracker.spawn(async move { f.poll_loop().await });
        fleet.tracker.close();
        Ok(fleet)
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock is a bug; keep serving rather than cascade.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Seconds since the fleet started (the sessions' clock).
    pub fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    async fn recv_loop(self, idx: usize, socket: Arc<UdpSocket>) {
        let mut buf = vec![0u8; 65_536];
        loop {
            let r = tokio::select! {
                _ = self.token.cancelled() => break,
                r = socket.recv_from(&mut buf) => r,
            };
            match r {
                Ok((n, addr)) => {
                    let now = self.now_s();
                    let mut st = self.lock();
                    let evs = st.on_datagram(idx, &buf[..n], addr, now);
                    drop(st);
                    for e in evs {
                        let _ = self.events.send(e);
                    }
                }
                Err(e) => {
                    // ICMP port unreachable on a udpout peer that is not up yet, etc.
                    tracing::debug!(error = %e, "udp recv error");
                    tokio::time::sleep(Duration::from_millis(10)).await;
                }
            }
        }
    }

    async fn poll_loop(self) {
        let period = Duration::from_secs_f64(1.0 / self.lock().cfg.poll_hz.max(2.0));
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut last_flush = 0.0;
        loop {
            tokio::select! {
                _ = self.token.cancelled() => break,
                _ = tick.tick() => {}
            }
            let now = self.now_s();
            let mut st = self.lock();
            let sysids: Vec<u8> = st.sessions.keys().copied().collect();
            for s in sysids {
                if let Some(sess) = st.sessions.get_mut(&s) {
                    sess.poll(now);
                }
                st.flush_session(s);
            }
            let evs = st.collect_events();
            if now - last_flush >= 1.0 {
                last_flush = now;
                if let Some(t) = &mut st.tlog {
                    if let Err(e) = t.flush() {
                        tracing::warn!(error = %e, "tlog flush failed");
                    }
                }
            }
            drop(st);
            for e in evs {
                let _ = self.events.send(e);
            }
        }
        if let Some(t) = &mut self.lock().tlog {
            if let Err(e) = t.flush() {
                tracing::warn!(error = %e, "tlog flush failed");
            }
        }
    }

    /// Waits until every task stopped (after the token was cancelled).
    pub async fn wait(&self) {
        self.tracker.wait().await;
    }

    /// Flushes the tlog now.
    pub fn flush_tlog(&self) -> std::io::Result<()> {
        match &mut self.lock().tlog {
            Some(t) => t.flush(),
            None => Ok(()),
        }
    }

    /// Receives every event from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<FleetEvent> {
        self.events.subscribe()
    }

    /// Local addresses of the endpoints, in config order (for tests binding port 0).
    pub fn local_addrs(&self) -> Vec<SocketAddr> {
        self.lock().endpoints.iter().filter_map(|e| e.socket.local_addr().ok()).collect()
    }

    /// Snapshots of every vehicle, by sysid.
    pub fn vehicles(&self) -> Vec<VehicleState> {
        let now = self.now_s();
        let st = self.lock();
        let mut v: Vec<VehicleState> = st.sessions.values().map(|s| s.state(now)).collect();
        v.sort_by_key(|s| s.sysid);
        v
    }

    /// One vehicle's snapshot.
    pub fn vehicle(&self, sysid: u8) -> Option<VehicleState> {
        let now = self.now_s();
        self.lock().sessions.get(&sysid).map(|s| s.state(now))
    }

    /// The mission frame, once known.
    pub fn mission_frame(&self) -> Option<NedFrame> {
        self.lock().mission
    }

    /// Socket-level counters (each vehicle's own are in its snapshot).
    pub fn counters(&self) -> FleetCounters {
        let st = self.lock();
        let mut c = st.counters;
        let mut d = DecodeCounters::default();
        for e in &st.endpoints {
            d.datagrams += e.decoder.counters.datagrams;
            d.frames += e.decoder.counters.frames;
            d.bad_crc += e.decoder.counters.bad_crc;
            d.unparseable += e.decoder.counters.unparseable + e.decoder.counters.unknown_message;
        }
        c.datagrams_in = d.datagrams;
        c.frames_in = d.frames;
        c.bad_crc = d.bad_crc;
        c.unparseable = d.unparseable;
        c
    }

    fn with_session<T>(
        &self,
        sysid: u8,
        f: impl FnOnce(&mut Session, f64) -> Result<T, LinkError>,
    ) -> Result<T, LinkError> {
        let now = self.now_s();
        let mut st = self.lock();
        let sess = st.sessions.get_mut(&sysid).ok_or(LinkError::UnknownVehicle(sysid))?;
        let r = f(sess, now);
        st.flush_session(sysid);
        let evs = st.collect_events();
        drop(st);
        for e in evs {
            let _ = self.events.send(e);
        }
        r
    }

    /// Streams a mission-frame setpoint to one vehicle.
    pub fn send_setpoint(&self, sysid: u8, target: Target) -> Result<(), LinkError> {
        self.with_session(sysid, |s, now| {
            s.send_setpoint(now, target).map_err(|source| LinkError::Setpoint { sysid, source })
        })
    }

    /// Sends our GCS HEARTBEAT once to every vehicle (the control loop calls
    /// this at 1 Hz). Also reaches udpout peers no vehicle was heard from yet.
    pub fn send_gcs_heartbeat(&self) {
        let now = self.now_s();
        let mut st = self.lock();
        let sysids: Vec<u8> = st.sessions.keys().copied().collect();
        let mut reached: HashSet<SocketAddr> = HashSet::new();
        for s in sysids {
            let Some(addr) = st.peer_of(s) else { continue };
            if !reached.insert(addr) {
                continue; // one heartbeat per address is enough
            }
            if let Some(sess) = st.sessions.get_mut(&s) {
                sess.send_gcs_heartbeat(now);
            }
            st.flush_session(s);
        }
        // udpout endpoints: we send first, even before any vehicle answered.
        let bytes =
            super::codec::encode_v2(st.cfg.session.gcs_sysid, st.cfg.session.gcs_compid, 0, &gcs_heartbeat());
        let targets: Vec<(usize, SocketAddr)> = st
            .endpoints
            .iter()
            .enumerate()
            .filter_map(|(i, e)| match e.spec {
                EndpointSpec::UdpOut(a) if !reached.contains(&a) => Some((i, a)),
                _ => None,
            })
            .collect();
        for (i, a) in targets {
            st.send_to(i, a, &bytes);
        }
    }

    /// Takes off to `alt_m` above home (GUIDED + arm + NAV_TAKEOFF, or PX4
    /// stream + OFFBOARD + arm + climb). Completion arrives as an event.
    pub fn launch(&self, sysid: u8, alt_m: f64) -> Result<(), LinkError> {
        self.with_session(sysid, |s, now| {
            s.launch(now, alt_m).map_err(|reason| LinkError::Operation { sysid, reason })
        })
    }

    /// Holds position (ArduPilot LOITER/BRAKE, PX4 AUTO.LOITER).
    pub fn hold(&self, sysid: u8) -> Result<(), LinkError> {
        self.with_session(sysid, |s, now| {
            s.hold(now).map_err(|reason| LinkError::Operation { sysid, reason })
        })
    }

    /// Lands (ArduPilot LAND, PX4 AUTO.LAND).
    pub fn land(&self, sysid: u8) -> Result<(), LinkError> {
        self.with_session(sysid, |s, now| {
            s.land(now).map_err(|reason| LinkError::Operation { sysid, reason })
        })
    }

    /// Returns to launch (ArduPilot RTL, PX4 AUTO.RTL).
    pub fn rtl(&self, sysid: u8) -> Result<(), LinkError> {
        self.with_session(sysid, |s, now| s.rtl(now).map_err(|reason| LinkError::Operation { sysid, reason }))
    }

    /// Disarms; `force` kills the motors in flight.
    pub fn disarm(&self, sysid: u8, force: bool) -> Result<(), LinkError> {
        self.with_session(sysid, |s, now| {
            s.disarm(now, force).map_err(|reason| LinkError::Operation { sysid, reason })
        })
    }

    /// Lets a recovered or preempted vehicle take part again.
    pub fn rejoin(&self, sysid: u8) -> Result<(), LinkError> {
        self.with_session(sysid, |s, _| {
            s.rejoin();
            Ok(())
        })
    }

    /// Sends a COMMAND_LONG; the result arrives as a `CommandFinished` event with this id.
    pub fn command_long(&self, sysid: u8, cmd: MavCmd, params: [f32; 7]) -> Result<CommandId, LinkError> {
        self.with_session(sysid, |s, now| Ok(s.command_long(now, cmd, params)))
    }

    /// Sends any message to one vehicle (for tools; setpoints and commands
    /// have their own methods).
    pub fn send_message(&self, sysid: u8, msg: &MavMessage) -> Result<(), LinkError> {
        let mut st = self.lock();
        let addr = st.peer_of(sysid).ok_or(LinkError::UnknownVehicle(sysid))?;
        let idx = *st.owner.get(&sysid).ok_or(LinkError::UnknownVehicle(sysid))?;
        let (gs, gc) = (st.cfg.session.gcs_sysid, st.cfg.session.gcs_compid);
        let bytes = super::codec::encode_v2(gs, gc, 0, msg);
        st.send_to(idx, addr, &bytes);
        Ok(())
    }
}

impl State {
    fn ensure_session(&mut self, sysid: u8, now: f64) {
        if self.sessions.contains_key(&sysid) {
            return;
        }
        let mut cfg = self.cfg.per_vehicle.get(&sysid).cloned().unwrap_or_else(|| self.cfg.session.clone());
        cfg.sysid = sysid;
        if cfg.mission_origin.is_none() {
            cfg.mission_origin = self.mission.map(|m| m.origin());
        }
        self.sessions.insert(sysid, Session::new(cfg, now));
    }

    fn peer_of(&self, sysid: u8) -> Option<SocketAddr> {
        let idx = *self.owner.get(&sysid)?;
        let ep = &self.endpoints[idx];
        match ep.spec {
            EndpointSpec::UdpOut(a) => Some(a),
            EndpointSpec::UdpIn(_) => ep.peers.get(&sysid).map(|(a, _)| *a),
        }
    }

    fn send_to(&mut self, idx: usize, addr: SocketAddr, bytes: &[u8]) {
        match self.endpoints[idx].socket.try_send_to(bytes, addr) {
            Ok(_) => {
                self.counters.frames_out += 1;
                if let Some(t) = &mut self.tlog {
                    if let Err(e) = t.write_frame(unix_us(), bytes) {
                        tracing::warn!(error = %e, "tlog write failed");
                    }
                }
            }
            Err(e) => {
                self.counters.dropped += 1;
                tracing::debug!(error = %e, %addr, "udp send failed");
            }
        }
    }

    fn flush_session(&mut self, sysid: u8) {
        let Some(sess) = self.sessions.get_mut(&sysid) else { return };
        let frames = sess.drain_transmit();
        if frames.is_empty() {
            return;
        }
        match (self.peer_of(sysid), self.owner.get(&sysid).copied()) {
            (Some(addr), Some(idx)) => {
                for f in frames {
                    self.send_to(idx, addr, &f);
                }
            }
            _ => self.counters.dropped += frames.len() as u64,
        }
    }

    fn collect_events(&mut self) -> Vec<FleetEvent> {
        let mut out = Vec::new();
        let mut learned: Option<Geodetic> = None;
        let mut ids: Vec<u8> = self.sessions.keys().copied().collect();
        ids.sort_unstable();
        for s in ids {
            let Some(sess) = self.sessions.get_mut(&s) else { continue };
            for e in sess.drain_events() {
                if let SessionEvent::OriginLearned { origin: Some(o), .. } = &e {
                    if self.mission.is_none() && learned.is_none() {
                        learned = Some(*o);
                    }
                }
                out.push(FleetEvent::Vehicle { sysid: s, event: e });
            }
        }
        if let Some(o) = learned {
            // The first vehicle's EKF origin becomes the mission origin.
            let m = NedFrame::new(o);
            self.mission = Some(m);
            for sess in self.sessions.values_mut() {
                sess.set_mission_frame(m);
            }
            tracing::info!(
                lat = o.lat_deg,
                lon = o.lon_deg,
                "mission origin set from the first vehicle's EKF origin"
            );
            out.push(FleetEvent::MissionOrigin { origin: o });
        }
        out
    }

    fn on_datagram(&mut self, idx: usize, data: &[u8], addr: SocketAddr, now: f64) -> Vec<FleetEvent> {
        let frames = self.endpoints[idx].decoder.decode(data);
        let gcs_sysid = self.cfg.session.gcs_sysid;
        let mut events = Vec::new();
        let mut touched: Vec<u8> = Vec::new();
        for f in frames {
            if let Some(t) = &mut self.tlog {
                if let Err(e) = t.write_frame(unix_us(), &f.raw) {
                    tracing::warn!(error = %e, "tlog write failed");
                }
            }
            if f.sysid == gcs_sysid {
                self.counters.unknown_sender += 1; // another GCS, or our own echo
                continue;
            }
            // A vehicle with signing: verify before the frame may touch the
            // peer table (an unsigned frame must not redirect our replies).
            let mut f = f;
            if let Some(sess) = self.sessions.get_mut(&f.sysid) {
                if sess.config().signing.is_some() {
                    match sess.verify_datagram(&f.raw).pop() {
                        Some(checked) => f = checked,
                        None => continue,
                    }
                }
            }
            if !self.accept(idx, &f, addr, now, &mut events) {
                self.counters.unknown_sender += 1;
                continue;
            }
            let Some(sess) = self.sessions.get_mut(&f.sysid) else {
                self.counters.unknown_sender += 1;
                continue;
            };
            sess.handle_frame(now, &f);
            if !touched.contains(&f.sysid) {
                touched.push(f.sysid);
            }
        }
        for s in touched {
            self.flush_session(s);
        }
        events.extend(self.collect_events());
        events
    }

    /// Routing policy: is this valid frame from a sender we serve?
    fn accept(
        &mut self,
        idx: usize,
        f: &Frame,
        addr: SocketAddr,
        now: f64,
        events: &mut Vec<FleetEvent>,
    ) -> bool {
        let sysid = f.sysid;
        let ep_name = self.endpoints[idx].name.clone();
        if let EndpointSpec::UdpOut(peer) = self.endpoints[idx].spec {
            if addr != peer {
                return false; // a frame from an address we never talked to
            }
        }
        match self.owner.get(&sysid).copied() {
            Some(o) if o != idx => {
                if self.reported.insert((sysid, idx as u8)) {
                    let first = self.endpoints[o].name.clone();
                    tracing::error!(sysid, %first, second = %ep_name, "sysid heard on two endpoints: configuration error");
                    events.push(FleetEvent::DuplicateSysid { sysid, first, second: ep_name });
                }
                return false;
            }
            Some(_) => {}
            None => {
                let ep = &self.endpoints[idx];
                if !ep.expected.is_empty() || self.expects_elsewhere() {
                    if self.reported.insert((sysid, 255)) {
                        tracing::warn!(sysid, endpoint = %ep_name, "unexpected sysid ignored");
                        events.push(FleetEvent::UnexpectedSysid { sysid, endpoint: ep_name });
                    }
                    return false;
                }
                // Discover only on an autopilot heartbeat.
                let is_autopilot_hb = matches!(&f.message, MavMessage::HEARTBEAT(hb)
                    if hb.autopilot != mavlink::dialects::ardupilotmega::MavAutopilot::MAV_AUTOPILOT_INVALID);
                if !is_autopilot_hb {
                    return false;
                }
                self.owner.insert(sysid, idx);
                self.ensure_session(sysid, now);
            }
        }
        let ep = &mut self.endpoints[idx];
        if let EndpointSpec::UdpIn(_) = ep.spec {
            match ep.peers.get(&sysid).copied() {
                Some((old, last)) if old != addr && now - last < 1.0 => {
                    // Two senders with one sysid at once: report, keep the first.
                    if self.reported.insert((sysid, 254)) {
                        let first = format!("{} from {old}", ep.name);
                        let second = format!("{} from {addr}", ep.name);
                        tracing::error!(sysid, %first, %second, "one sysid from two addresses: configuration error");
                        events.push(FleetEvent::DuplicateSysid { sysid, first, second });
                    }
                    return false;
                }
                _ => {
                    ep.peers.insert(sysid, (addr, now));
                }
            }
        }
        true
    }

    fn expects_elsewhere(&self) -> bool {
        // When any endpoint lists expected sysids, the fleet is fully
        // configured: sysids not listed anywhere are unexpected.
        self.endpoints.iter().any(|e| !e.expected.is_empty())
    }
}
