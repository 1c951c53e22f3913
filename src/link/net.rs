//! Thin tokio glue over the sans-I/O sessions: our own UDP sockets, a
//! sysid -> peer address table per endpoint, a poll timer, the tlog, and the
//! [`Fleet`] handle the commander uses.
//!
//! Shared state is one plain struct behind a `std::sync::Mutex`; nothing
//! awaits while holding it (sends use the non-blocking `try_send_to`), so the
//! handle's methods are synchronous and cheap to call from the control loop.
//!
//! Cost per datagram does not grow with the fleet: a receive thread (not a
//! task: see [`super::batch`]) drains each socket (every datagram waiting,
//! up to [`RECV_DRAIN_MAX`], by `recvmmsg`, after letting them gather for
//! [`RECV_GATHER`]) into one reused buffer, takes the lock once per batch,
//! and then sends (one `sendmmsg` per socket) and collects events for only
//! the sessions the batch touched; a
//! setpoint touches only its own session, and [`Fleet::send_setpoints`]
//! sends a tick's setpoints as one batch per socket. Only the poll timer
//! visits every session.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use mavlink::dialects::ardupilotmega::MavCmd;
use tokio::sync::broadcast;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::batch::{Datagrams, ReceivePump};
use super::codec::MavMessage;
use super::session::{gcs_heartbeat, CommandId, Session, SessionConfig, SessionEvent, Target, VehicleState};
use super::tlog::TlogWriter;
pub use super::udp::{EndpointConfig, EndpointSpec, LinkError};
use super::udp::{
    Transport, TransportConfig, TransportCounters, TransportEvent, RECV_DRAIN_MAX, RECV_GATHER,
};
use crate::frame::{Geodetic, NedFrame};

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
    /// The socket layer's news: a duplicate or an unexpected sysid.
    Transport(TransportEvent),
    /// The mission origin was set (from config or the first vehicle).
    MissionOrigin {
        /// The origin.
        origin: Geodetic,
    },
}

/// Counters of the socket half (the shared [`Transport`]'s).
pub type FleetCounters = TransportCounters;

struct State {
    transport: Transport,
    sessions: BTreeMap<u8, Session>,
    mission: Option<NedFrame>,
    cfg: FleetConfig,
}

/// The shortest wait of the poll loop for a session deadline.
const MIN_WAKE: Duration = Duration::from_millis(2);

/// Sleeps until `at`, or forever when there is no deadline.
async fn sleep_until_or_never(at: Option<Instant>) {
    match at {
        Some(at) => tokio::time::sleep_until(at.into()).await,
        None => std::future::pending().await,
    }
}

/// Locks the fleet's state. A panic while holding the lock is a bug; keep
/// serving rather than cascade.
fn lock(state: &Mutex<State>) -> MutexGuard<'_, State> {
    state.lock().unwrap_or_else(|e| e.into_inner())
}

/// The commander's handle on the fleet's link: the shared UDP [`Transport`]
/// and the sessions, driven by its own receive thread and poll timer on the
/// wall clock. Cheap to clone.
#[derive(Clone)]
pub struct Fleet {
    state: Arc<Mutex<State>>,
    events: broadcast::Sender<FleetEvent>,
    start: Instant,
    tracker: TaskTracker,
    token: CancellationToken,
}

impl Fleet {
    /// Binds every endpoint and spawns the socket and poll tasks; they stop
    /// when `token` is cancelled (the tlog is flushed then).
    pub async fn spawn(cfg: FleetConfig, token: CancellationToken) -> Result<Self, LinkError> {
        let tlog = match &cfg.tlog_path {
            Some(p) => Some(TlogWriter::create(p)?),
            None => None,
        };
        let transport = Transport::open(TransportConfig {
            endpoints: cfg.endpoints.clone(),
            gcs_sysid: cfg.session.gcs_sysid,
            tlog,
            probe_udpout: false,
        })
        .await?;
        let start = Instant::now();
        let unix_at_start = transport.unix_us_at_start();
        let mut cfg = cfg;
        cfg.session.unix_us_at_start = unix_at_start;
        for v in cfg.per_vehicle.values_mut() {
            v.unix_us_at_start = unix_at_start;
        }
        let (events, _) = broadcast::channel(cfg.event_capacity.max(16));
        let mission = cfg.mission_origin.map(NedFrame::new);
        let mut sessions = BTreeMap::new();
        for s in transport.expected_sysids() {
            sessions.insert(s, new_session(&cfg, mission, s, 0.0));
        }
        let state = State { transport, sessions, mission, cfg };
        if let Some(m) = state.mission {
            let _ = events.send(FleetEvent::MissionOrigin { origin: m.origin() });
        }
        let fleet =
            Self { state: Arc::new(Mutex::new(state)), events, start, tracker: TaskTracker::new(), token };
        let sockets = fleet.lock().transport.sockets();
        ReceivePump::new(sockets, RECV_GATHER, RECV_DRAIN_MAX)
            .and_then(|pump| fleet.spawn_receiver(pump))
            .map_err(LinkError::Receiver)?;
        let f = fleet.clone();
        fleet.tracker.spawn(async move { f.poll_loop().await });
        fleet.tracker.close();
        Ok(fleet)
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        lock(&self.state)
    }

    /// Seconds since the fleet started (the sessions' clock).
    pub fn now_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn emit(&self, evs: Vec<FleetEvent>) {
        for e in evs {
            let _ = self.events.send(e);
        }
    }

    /// Starts the receive thread. It holds the state weakly, so it also
    /// stops once every handle and task is gone (a runtime shut down
    /// without cancelling), not only on the token.
    fn spawn_receiver(&self, pump: ReceivePump) -> std::io::Result<()> {
        let state = Arc::downgrade(&self.state);
        let alive = state.clone();
        let token = self.token.clone();
        let events = self.events.clone();
        let start = self.start;
        let mut touched = Vec::new();
        pump.spawn(
            &self.tracker,
            move || !token.is_cancelled() && alive.strong_count() > 0,
            move |idx, batch: &Datagrams| {
                let Some(state) = state.upgrade() else { return };
                let now = start.elapsed().as_secs_f64();
                let evs = lock(&state).on_datagrams(idx, batch, now, &mut touched);
                for e in evs {
                    let _ = events.send(e);
                }
            },
        )
    }

    async fn poll_loop(self) {
        let period = Duration::from_secs_f64(1.0 / self.lock().cfg.poll_hz.max(2.0));
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut last_flush = 0.0;
        // The sessions' earliest deadline (a command retry, the link monitor,
        // a launch stage) wakes the loop between ticks, so timers fire on
        // time rather than up to a tick late; the tick stays, for what
        // frames arriving between passes start (they may set an earlier
        // deadline) and the tlog flush.
        let mut wake: Option<f64> = None;
        loop {
            let deadline = wake.map(|t| {
                let at = self.start + Duration::from_secs_f64(t.max(0.0));
                // Never a busy loop on a deadline already due.
                at.max(Instant::now() + MIN_WAKE)
            });
            tokio::select! {
                _ = self.token.cancelled() => break,
                _ = tick.tick() => {}
                _ = sleep_until_or_never(deadline) => {}
            }
            let now = self.now_s();
            let mut st = self.lock();
            let State { transport, sessions, .. } = &mut *st;
            wake = None;
            for (s, sess) in sessions.iter_mut() {
                sess.poll(now);
                transport.flush_session(*s, sess);
                wake = [wake, sess.poll_timeout()].into_iter().flatten().reduce(f64::min);
            }
            transport.flush_sends();
            let evs = st.collect_events();
            if now - last_flush >= 1.0 {
                last_flush = now;
                if let Err(e) = st.transport.flush_tlog() {
                    tracing::warn!(error = %e, "tlog flush failed");
                }
            }
            drop(st);
            self.emit(evs);
        }
        if let Err(e) = self.lock().transport.flush_tlog() {
            tracing::warn!(error = %e, "tlog flush failed");
        }
    }

    /// Waits until every task stopped (after the token was cancelled).
    pub async fn wait(&self) {
        self.tracker.wait().await;
    }

    /// Flushes the tlog now.
    pub fn flush_tlog(&self) -> std::io::Result<()> {
        self.lock().transport.flush_tlog()
    }

    /// Receives every event from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<FleetEvent> {
        self.events.subscribe()
    }

    /// Local addresses of the endpoints, in config order (for tests binding port 0).
    pub fn local_addrs(&self) -> Vec<SocketAddr> {
        self.lock().transport.local_addrs()
    }

    /// Snapshots of every vehicle, by sysid.
    pub fn vehicles(&self) -> Vec<VehicleState> {
        let now = self.now_s();
        self.lock().sessions.values().map(|s| s.state(now)).collect()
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
        self.lock().transport.counters()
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
        // Only this session was touched: settle it alone.
        let evs = st.settle_sessions(&[sysid]);
        st.transport.flush_sends();
        drop(st);
        self.emit(evs);
        r
    }

    /// Streams a mission-frame setpoint to one vehicle.
    pub fn send_setpoint(&self, sysid: u8, target: Target) -> Result<(), LinkError> {
        self.with_session(sysid, |s, now| {
            s.send_setpoint(now, target).map_err(|source| LinkError::Setpoint { sysid, source })
        })
    }

    /// Streams one tick's mission-frame setpoints, one per vehicle, under one
    /// lock: they leave as one batch per socket (`sendmmsg`). One result per
    /// entry, in order, as [`Fleet::send_setpoint`] would give it.
    pub fn send_setpoints(&self, targets: &[(u8, Target)]) -> Vec<Result<(), LinkError>> {
        let now = self.now_s();
        let mut st = self.lock();
        let State { transport, sessions, mission, .. } = &mut *st;
        let mission_unset = mission.is_none();
        let mut results = Vec::with_capacity(targets.len());
        let (mut learned, mut out) = (None, Vec::new());
        for &(sysid, target) in targets {
            let Some(sess) = sessions.get_mut(&sysid) else {
                results.push(Err(LinkError::UnknownVehicle(sysid)));
                continue;
            };
            let r = sess.send_setpoint(now, target).map_err(|source| LinkError::Setpoint { sysid, source });
            settle_session(transport, sysid, sess, mission_unset, &mut learned, &mut out);
            results.push(r);
        }
        transport.flush_sends();
        let evs = st.finish_events(learned, out);
        drop(st);
        self.emit(evs);
        results
    }

    /// Sends our GCS HEARTBEAT once to every vehicle (the control loop calls
    /// this at 1 Hz). Also reaches udpout peers no vehicle was heard from yet.
    pub fn send_gcs_heartbeat(&self) {
        let now = self.now_s();
        let mut st = self.lock();
        let State { transport, sessions, cfg, .. } = &mut *st;
        let mut reached: HashSet<SocketAddr> = HashSet::new();
        for (s, sess) in sessions.iter_mut() {
            let Some((_, addr)) = transport.route(*s) else { continue };
            if !reached.insert(addr) {
                continue; // one heartbeat per address is enough
            }
            sess.send_gcs_heartbeat(now);
            transport.flush_session(*s, sess);
        }
        transport.flush_sends();
        // udpout endpoints: we send first, even before any vehicle answered.
        let bytes =
            super::codec::encode_v2(cfg.session.gcs_sysid, cfg.session.gcs_compid, 0, &gcs_heartbeat());
        for (i, a) in transport.udpout_peers() {
            if !reached.contains(&a) {
                transport.send_to(i, a, &bytes);
            }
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
        let (idx, addr) = st.transport.route(sysid).ok_or(LinkError::UnknownVehicle(sysid))?;
        let (gs, gc) = (st.cfg.session.gcs_sysid, st.cfg.session.gcs_compid);
        let bytes = super::codec::encode_v2(gs, gc, 0, msg);
        st.transport.send_to(idx, addr, &bytes);
        Ok(())
    }
}

/// A session for `sysid` from the fleet's defaults and per-vehicle overrides.
fn new_session(cfg: &FleetConfig, mission: Option<NedFrame>, sysid: u8, now: f64) -> Session {
    let mut sc = cfg.per_vehicle.get(&sysid).cloned().unwrap_or_else(|| cfg.session.clone());
    sc.sysid = sysid;
    if sc.mission_origin.is_none() {
        sc.mission_origin = mission.map(|m| m.origin());
    }
    Session::new(sc, now)
}

impl State {
    /// Events of every session (after the poll timer visited them all).
    fn collect_events(&mut self) -> Vec<FleetEvent> {
        let mut out = Vec::new();
        let mut learned: Option<Geodetic> = None;
        for (s, sess) in self.sessions.iter_mut() {
            drain_session_events(*s, sess, self.mission.is_none(), &mut learned, &mut out);
        }
        self.finish_events(learned, out)
    }

    /// Queues the frames and collects the events of these sessions only:
    /// the ones a datagram or a call touched (no other session can have
    /// new ones), so a datagram costs the same whether the network holds 3
    /// vehicles or 250. The caller sends the queue.
    fn settle_sessions(&mut self, sysids: &[u8]) -> Vec<FleetEvent> {
        let State { transport, sessions, mission, .. } = self;
        let (mut learned, mut out) = (None, Vec::new());
        for s in sysids {
            if let Some(sess) = sessions.get_mut(s) {
                settle_session(transport, *s, sess, mission.is_none(), &mut learned, &mut out);
            }
        }
        self.finish_events(learned, out)
    }

    /// Sets the mission origin from the first learned EKF origin.
    fn finish_events(&mut self, learned: Option<Geodetic>, mut out: Vec<FleetEvent>) -> Vec<FleetEvent> {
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

    /// Hands a batch of datagrams from endpoint `idx` to the sessions, then
    /// sends what the touched sessions queued and collects their events.
    /// `touched` is scratch space kept by the caller.
    fn on_datagrams(
        &mut self,
        idx: usize,
        batch: &Datagrams,
        now: f64,
        touched: &mut Vec<u8>,
    ) -> Vec<FleetEvent> {
        let mut events = Vec::new();
        for (data, addr) in batch.iter() {
            self.on_datagram(idx, data, addr, now, &mut events);
            if self.mission.is_none() {
                // Until the mission origin is known, settle after every
                // datagram: the first learned EKF origin must become every
                // session's mission frame before the next vehicle's arrives.
                self.settle(touched, &mut events);
            }
        }
        self.settle(touched, &mut events);
        // What the batch made the sessions answer leaves in one go.
        self.transport.flush_sends();
        events
    }

    /// Decodes one datagram and hands its frames to their sessions
    /// (discovering new vehicles); routing events go to `events`.
    fn on_datagram(
        &mut self,
        idx: usize,
        data: &[u8],
        addr: SocketAddr,
        now: f64,
        events: &mut Vec<FleetEvent>,
    ) {
        let mut transport_events = Vec::new();
        let State { transport, sessions, mission, cfg } = self;
        let mission = *mission;
        let mut discover = |sysid: u8, now: f64| Some(new_session(cfg, mission, sysid, now));
        transport.on_datagram(idx, data, addr, now, sessions, &mut discover, &mut transport_events);
        events.extend(transport_events.into_iter().map(FleetEvent::Transport));
    }

    /// Sends what the sessions touched since the last settle queued, and
    /// collects their events.
    fn settle(&mut self, touched: &mut Vec<u8>, events: &mut Vec<FleetEvent>) {
        touched.clear();
        self.transport.take_touched(touched);
        if touched.is_empty() {
            return;
        }
        events.extend(self.settle_sessions(touched));
    }
}

/// Queues what one session has to send and moves its events into `out`
/// (one lookup of the session for both).
fn settle_session(
    transport: &mut Transport,
    sysid: u8,
    sess: &mut Session,
    mission_unset: bool,
    learned: &mut Option<Geodetic>,
    out: &mut Vec<FleetEvent>,
) {
    transport.flush_session(sysid, sess);
    drain_session_events(sysid, sess, mission_unset, learned, out);
}

/// Moves one session's events into `out`; notes the first learned EKF
/// origin while the mission frame is still unset.
fn drain_session_events(
    sysid: u8,
    sess: &mut Session,
    mission_unset: bool,
    learned: &mut Option<Geodetic>,
    out: &mut Vec<FleetEvent>,
) {
    while let Some(e) = sess.poll_event() {
        if let SessionEvent::OriginLearned { origin: Some(o), .. } = &e {
            if mission_unset && learned.is_none() {
                *learned = Some(*o);
            }
        }
        out.push(FleetEvent::Vehicle { sysid, event: e });
    }
}
