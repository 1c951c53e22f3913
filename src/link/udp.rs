//! The link's one UDP socket layer: our own non-blocking UDP socket per
//! endpoint (served by a receive thread, see [`super::batch`]), a sysid ->
//! peer-address table, the routing policy (duplicate and unexpected sysids
//! are reported, never merged), counters, and the tlog of every frame in
//! and out.
//!
//! It keeps no vehicle state and reads no clock: the caller owns the
//! sans-I/O [`Session`]s and passes its own `now_s` (the commander's mission
//! clock, or [`super::Fleet`]'s wall clock), so one layer serves both the
//! self-driving [`super::Fleet`] and the commander's fixed-rate loop.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use std::net::UdpSocket;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

use super::batch::{bind_nonblocking, ReceivePump, SendQueue};
use super::codec::{DecodeCounters, Decoder, Frame, MavMessage};
pub use super::endpoint::EndpointSpec;
pub use super::error::LinkError;
use super::forward::{ForwardStatus, Forwarder, GcsTarget};
use super::session::Session;
use super::tlog::TlogWriter;

/// Number of MAVLink system ids (the size of the per-sysid tables).
const SYSIDS: usize = 256;

/// Most datagrams one receive wake-up takes from one socket (a flooded
/// socket cannot starve the others; the rest wait for the next pass).
pub const RECV_DRAIN_MAX: usize = 256;

/// How long the receive thread lets datagrams gather after the first one
/// came: then one wake-up and a few `recvmmsg` calls take all that came,
/// instead of one wake-up and one call per datagram. Far below a 10 Hz
/// stream's period, and below the tick of any loop that reads them.
pub const RECV_GATHER: Duration = Duration::from_millis(2);

/// Component id of a ground station (MAV_COMP_ID_MISSIONPLANNER): its frames
/// never move a vehicle's reply address.
const GCS_COMPID: u8 = 190;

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

/// How to open the sockets.
#[derive(Default)]
pub struct TransportConfig {
    /// Sockets; all of them form one sysid namespace (network).
    pub endpoints: Vec<EndpointConfig>,
    /// Our own sysid: frames carrying it are another GCS or our echo.
    pub gcs_sysid: u8,
    /// Write every frame in and out here.
    pub tlog: Option<TlogWriter>,
    /// Refuse a udpout address that answers with ICMP port unreachable
    /// (a config error worth reporting before anything flies).
    pub probe_udpout: bool,
}

/// What the socket layer reports besides frames.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum TransportEvent {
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
}

/// Counters of the socket half.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TransportCounters {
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

/// One received datagram: (endpoint index, sender, bytes).
pub type Datagram = (usize, SocketAddr, Vec<u8>);

struct Endpoint {
    name: String,
    spec: EndpointSpec,
    socket: Arc<UdpSocket>,
    expected: HashSet<u8>,
    decoder: Decoder,
    /// sysid -> (address, last heard).
    /// Indexed by sysid (a table, not a hash map: it is read per frame).
    peers: Vec<Option<(SocketAddr, f64)>>,
    /// Frames waiting for [`Transport::flush_sends`] (one `sendmmsg`).
    queue: SendQueue,
}

/// The open endpoints, the reply table and the tlog.
pub struct Transport {
    endpoints: Vec<Endpoint>,
    /// sysid -> endpoint index that owns it.
    /// Indexed by sysid (read per frame and per send).
    owner: Vec<Option<usize>>,
    reported: HashSet<(u8, u8)>,
    gcs_sysid: u8,
    counters: TransportCounters,
    tlog: Option<TlogWriter>,
    inbox: Option<mpsc::Receiver<Datagram>>,
    scratch: Vec<Frame>,
    /// Sysids whose sessions took a frame since the last
    /// [`Transport::take_touched`] (or full [`Transport::transmit`]): only
    /// those can have new frames to send or events, so a caller need not
    /// visit every session per datagram.
    touched: Vec<u8>,
    /// Membership bitmap of `touched` (one bit per sysid).
    touched_mask: [u64; 4],
    unix_us_at_start: u64,
    /// GCS endpoints beside us (`[[forward]]`): every accepted vehicle
    /// frame goes there, and their frames go to the vehicles.
    forward: Option<Forwarder>,
}

/// UNIX time now, microseconds (tlog timestamps).
pub fn unix_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_micros() as u64).unwrap_or(0)
}

impl Transport {
    /// Binds every endpoint in order (and probes udpout ones if asked).
    pub async fn open(cfg: TransportConfig) -> Result<Self, LinkError> {
        let mut endpoints = Vec::new();
        let mut expected_at: HashMap<u8, String> = HashMap::new();
        for (index, ep) in cfg.endpoints.iter().enumerate() {
            let name = ep.spec.to_string();
            for &s in &ep.expected_sysids {
                if let Some(first) = expected_at.insert(s, name.clone()) {
                    return Err(LinkError::DuplicateExpectedSysid { sysid: s, first, second: name });
                }
            }
            let bind: SocketAddr = match ep.spec {
                EndpointSpec::UdpIn(a) => a,
                EndpointSpec::UdpOut(a) => any_local(a),
            };
            let socket = bind_nonblocking(bind).map_err(|source| LinkError::Bind {
                index,
                endpoint: name.clone(),
                addr: bind,
                source,
            })?;
            if let (EndpointSpec::UdpOut(addr), true) = (ep.spec, cfg.probe_udpout) {
                probe(addr).await.map_err(|message| LinkError::Unreachable {
                    index,
                    endpoint: name.clone(),
                    addr,
                    message,
                })?;
            }
            endpoints.push(Endpoint {
                name,
                spec: ep.spec,
                socket: Arc::new(socket),
                expected: ep.expected_sysids.iter().copied().collect(),
                decoder: Decoder::new(),
                peers: vec![None; SYSIDS],
                queue: SendQueue::default(),
            });
        }
        let mut owner = vec![None; SYSIDS];
        for (i, ep) in endpoints.iter().enumerate() {
            for &s in &ep.expected {
                owner[usize::from(s)] = Some(i);
            }
        }
        Ok(Self {
            endpoints,
            owner,
            reported: HashSet::new(),
            gcs_sysid: cfg.gcs_sysid,
            counters: TransportCounters::default(),
            tlog: cfg.tlog,
            inbox: None,
            scratch: Vec::new(),
            touched: Vec::new(),
            touched_mask: [0; 4],
            unix_us_at_start: unix_us(),
            forward: None,
        })
    }

    /// UNIX time in microseconds when the sockets opened (signing and tlog base).
    pub fn unix_us_at_start(&self) -> u64 {
        self.unix_us_at_start
    }

    /// The sysids expected on some endpoint.
    pub fn expected_sysids(&self) -> Vec<u8> {
        (0..=u8::MAX).filter(|&s| self.owner[usize::from(s)].is_some()).collect()
    }

    /// The sockets, in config order (for callers that run their own receive thread).
    pub fn sockets(&self) -> Vec<Arc<UdpSocket>> {
        self.endpoints.iter().map(|e| e.socket.clone()).collect()
    }

    /// Local addresses of the endpoints, in config order (for tests binding port 0).
    pub fn local_addrs(&self) -> Vec<SocketAddr> {
        self.endpoints.iter().filter_map(|e| e.socket.local_addr().ok()).collect()
    }

    /// Starts the receive thread (stopped by `cancel`, or when this
    /// transport is dropped) feeding an inbox that [`Transport::receive`]
    /// drains: for a caller that polls at its own rate.
    pub fn spawn_receivers(&mut self, tracker: &TaskTracker, cancel: CancellationToken) {
        let (tx, rx) = mpsc::channel(4096);
        let open = tx.clone();
        let stop = cancel.clone();
        let keep_going = move || !stop.is_cancelled() && !open.is_closed();
        let started = ReceivePump::new(self.sockets(), RECV_GATHER, RECV_DRAIN_MAX).and_then(|pump| {
            pump.spawn(tracker, keep_going, move |idx, batch| {
                for (d, from) in batch.iter() {
                    // A full inbox drops (counted by the session as missing telemetry).
                    let _ = tx.try_send((idx, from, d.to_vec()));
                }
            })
        });
        if let Err(e) = started {
            tracing::error!(error = %e, "cannot start the udp receiver");
        }
        self.inbox = Some(rx);
        if let Some(fw) = &mut self.forward {
            fw.spawn(tracker, cancel);
        }
    }

    /// Serves these forward endpoints from now on (before
    /// [`Transport::spawn_receivers`], which starts their tasks).
    pub fn attach_forwarder(&mut self, forwarder: Forwarder) {
        self.forward = (!forwarder.is_empty()).then_some(forwarder);
    }

    /// The forward endpoints' counters, in config order (empty without any).
    pub fn forward_status(&self) -> Vec<ForwardStatus> {
        self.forward.as_ref().map(Forwarder::status).unwrap_or_default()
    }

    /// Sends what the forward endpoints' GCSs sent, unchanged, to the
    /// vehicle each frame's `target_system` names, or to every vehicle we
    /// have a route to (one copy per address). Runs in the control loop,
    /// so a stalled loop stops the GCS's heartbeats too, as it stops ours.
    fn route_from_gcs(&mut self) {
        let Some(mut fw) = self.forward.take() else { return };
        let owner = self.owner.clone();
        let is_vehicle = |s: u8| owner[usize::from(s)].is_some();
        fw.drain_from_gcs(&is_vehicle, &mut |target, raw| match target {
            GcsTarget::Vehicle(s) => match self.route(s) {
                Some((idx, addr)) => {
                    self.send_to(idx, addr, raw);
                    1
                }
                None => 0,
            },
            GcsTarget::All => {
                let mut reached: Vec<(usize, SocketAddr)> = Vec::new();
                for s in 0..=u8::MAX {
                    if let Some(r) = self.route(s) {
                        if !reached.contains(&r) {
                            reached.push(r);
                            self.send_to(r.0, r.1, raw);
                        }
                    }
                }
                reached.len()
            }
        });
        self.forward = Some(fw);
    }

    /// Hands every datagram queued by [`Transport::spawn_receivers`] to its
    /// vehicle's session (no discovery: unknown sysids are reported).
    pub fn receive(&mut self, sessions: &mut BTreeMap<u8, Session>, now_s: f64) -> Vec<TransportEvent> {
        let mut events = Vec::new();
        let Some(mut inbox) = self.inbox.take() else { return events };
        while let Ok((idx, from, bytes)) = inbox.try_recv() {
            self.on_datagram(idx, &bytes, from, now_s, sessions, &mut |_, _| None, &mut events);
        }
        self.inbox = Some(inbox);
        self.route_from_gcs();
        events
    }

    /// Decodes one datagram from endpoint `idx`, logs every frame, applies
    /// the routing policy and hands accepted frames to their sessions.
    /// `discover` makes the session of a sysid first heard on an endpoint
    /// with no expected list (`None` refuses it).
    #[allow(clippy::too_many_arguments)]
    pub fn on_datagram(
        &mut self,
        idx: usize,
        data: &[u8],
        addr: SocketAddr,
        now_s: f64,
        sessions: &mut BTreeMap<u8, Session>,
        discover: &mut dyn FnMut(u8, f64) -> Option<Session>,
        events: &mut Vec<TransportEvent>,
    ) {
        let Some(ep) = self.endpoints.get_mut(idx) else { return };
        // Empty: every call clears it at its end.
        let mut frames = std::mem::take(&mut self.scratch);
        ep.decoder.decode_into(data, &mut frames);
        // By reference: a frame is 320 bytes, and only a signed one is replaced.
        for f in frames.iter() {
            if let Some(t) = &mut self.tlog {
                if let Err(e) = t.write_frame(unix_us(), &f.raw) {
                    tracing::warn!(error = %e, "tlog write failed");
                }
            }
            if f.sysid == self.gcs_sysid {
                self.counters.unknown_sender += 1; // another GCS, or our own echo
                continue;
            }
            // A vehicle with signing: verify before the frame may touch the
            // peer table (an unsigned frame must not redirect our replies).
            let checked;
            let mut f = f;
            if let Some(sess) = sessions.get_mut(&f.sysid) {
                if sess.config().signing.is_some() {
                    match sess.verify_datagram(&f.raw).pop() {
                        Some(c) => {
                            checked = c;
                            f = &checked;
                        }
                        None => continue,
                    }
                }
            }
            if !self.accept(idx, f, addr, now_s, sessions, discover, events) {
                self.counters.unknown_sender += 1;
                continue;
            }
            let Some(sess) = sessions.get_mut(&f.sysid) else {
                self.counters.unknown_sender += 1;
                continue;
            };
            if let Some(fw) = &self.forward {
                // The frame as the vehicle sent it, signature and all.
                fw.offer(&f.raw);
            }
            sess.handle_frame(now_s, f);
            self.mark_touched(f.sysid);
        }
        frames.clear();
        self.scratch = frames;
    }

    fn mark_touched(&mut self, sysid: u8) {
        let (word, bit) = (usize::from(sysid) / 64, 1u64 << (sysid % 64));
        if self.touched_mask[word] & bit == 0 {
            self.touched_mask[word] |= bit;
            self.touched.push(sysid);
        }
    }

    /// Moves the sysids whose sessions took a frame since the last call into
    /// `out` (appended, each once, in the order first heard): the sessions
    /// that may have frames to send or events after [`Transport::on_datagram`].
    pub fn take_touched(&mut self, out: &mut Vec<u8>) {
        out.append(&mut self.touched);
        self.touched_mask = [0; 4];
    }

    /// Routing policy: is this valid frame from a sender we serve?
    #[allow(clippy::too_many_arguments)]
    fn accept(
        &mut self,
        idx: usize,
        f: &Frame,
        addr: SocketAddr,
        now: f64,
        sessions: &mut BTreeMap<u8, Session>,
        discover: &mut dyn FnMut(u8, f64) -> Option<Session>,
        events: &mut Vec<TransportEvent>,
    ) -> bool {
        let sysid = f.sysid;
        if let EndpointSpec::UdpOut(peer) = self.endpoints[idx].spec {
            if addr != peer {
                return false; // a frame from an address we never talked to
            }
        }
        match self.owner[usize::from(sysid)] {
            Some(o) if o != idx => {
                if self.reported.insert((sysid, idx as u8)) {
                    let ep_name = self.endpoints[idx].name.clone();
                    let first = self.endpoints[o].name.clone();
                    tracing::error!(sysid, %first, second = %ep_name, "sysid heard on two endpoints: configuration error");
                    events.push(TransportEvent::DuplicateSysid { sysid, first, second: ep_name });
                }
                return false;
            }
            Some(_) => {}
            None => {
                let ep = &self.endpoints[idx];
                if !ep.expected.is_empty() || self.expects_elsewhere() {
                    if self.reported.insert((sysid, 255)) {
                        let ep_name = ep.name.clone();
                        tracing::warn!(sysid, endpoint = %ep_name, "unexpected sysid ignored");
                        events.push(TransportEvent::UnexpectedSysid { sysid, endpoint: ep_name });
                    }
                    return false;
                }
                // Discover only on an autopilot heartbeat.
                let is_autopilot_hb = matches!(&f.message, MavMessage::HEARTBEAT(hb)
                    if hb.autopilot != mavlink::dialects::ardupilotmega::MavAutopilot::MAV_AUTOPILOT_INVALID);
                if !is_autopilot_hb {
                    return false;
                }
                if let std::collections::btree_map::Entry::Vacant(slot) = sessions.entry(sysid) {
                    match discover(sysid, now) {
                        Some(s) => {
                            slot.insert(s);
                        }
                        None => return false,
                    }
                }
                self.owner[usize::from(sysid)] = Some(idx);
            }
        }
        let ep = &mut self.endpoints[idx];
        if let (EndpointSpec::UdpIn(_), false) = (ep.spec, f.compid == GCS_COMPID) {
            let peer = &mut ep.peers[usize::from(sysid)];
            match *peer {
                Some((old, last)) if old != addr && now - last < 1.0 => {
                    // Two senders with one sysid at once: report, keep the first.
                    if self.reported.insert((sysid, 254)) {
                        let first = format!("{} from {old}", ep.name);
                        let second = format!("{} from {addr}", ep.name);
                        tracing::error!(sysid, %first, %second, "one sysid from two addresses: configuration error");
                        events.push(TransportEvent::DuplicateSysid { sysid, first, second });
                    }
                    return false;
                }
                _ => {
                    *peer = Some((addr, now));
                }
            }
        }
        true
    }

    fn expects_elsewhere(&self) -> bool {
        // When any endpoint lists expected sysids, the network is fully
        // configured: sysids not listed anywhere are unexpected.
        self.endpoints.iter().any(|e| !e.expected.is_empty())
    }

    /// The endpoint index and reply address of a vehicle, once known.
    pub fn route(&self, sysid: u8) -> Option<(usize, SocketAddr)> {
        let idx = self.owner[usize::from(sysid)]?;
        let ep = &self.endpoints[idx];
        match ep.spec {
            EndpointSpec::UdpOut(a) => Some((idx, a)),
            EndpointSpec::UdpIn(_) => ep.peers[usize::from(sysid)].map(|(a, _)| (idx, a)),
        }
    }

    /// Udpout endpoints: (index, peer), which we may send to before any
    /// vehicle answered.
    pub fn udpout_peers(&self) -> Vec<(usize, SocketAddr)> {
        self.endpoints
            .iter()
            .enumerate()
            .filter_map(|(i, e)| match e.spec {
                EndpointSpec::UdpOut(a) => Some((i, a)),
                EndpointSpec::UdpIn(_) => None,
            })
            .collect()
    }

    /// Sends one frame from endpoint `idx` to `addr` now (non-blocking),
    /// logging it, after whatever that endpoint already had queued.
    pub fn send_to(&mut self, idx: usize, addr: SocketAddr, bytes: &[u8]) {
        self.queue_to(idx, addr, bytes);
        self.flush_sends();
    }

    /// Queues one frame from endpoint `idx` to `addr` for the next
    /// [`Transport::flush_sends`].
    pub fn queue_to(&mut self, idx: usize, addr: SocketAddr, bytes: &[u8]) {
        match self.endpoints.get_mut(idx) {
            Some(ep) => ep.queue.push(bytes, addr),
            None => self.counters.dropped += 1,
        }
    }

    /// Sends every queued frame, endpoint by endpoint, each endpoint's in
    /// one batch (`sendmmsg`), in queue order; counts and logs each frame as
    /// a single send would (a frame that fails is dropped, the next tried).
    pub fn flush_sends(&mut self) {
        let Self { endpoints, counters, tlog, .. } = self;
        for ep in endpoints.iter_mut().filter(|e| !e.queue.is_empty()) {
            ep.queue.flush(&ep.socket, &mut |bytes, addr, r| match r {
                Ok(()) => {
                    counters.frames_out += 1;
                    if let Some(t) = tlog.as_mut() {
                        if let Err(e) = t.write_frame(unix_us(), bytes) {
                            tracing::warn!(error = %e, "tlog write failed");
                        }
                    }
                }
                Err(e) => {
                    counters.dropped += 1;
                    tracing::debug!(error = %e, %addr, "udp send failed");
                }
            });
        }
    }

    /// Queues every frame one session has for its vehicle; they leave with
    /// the next [`Transport::flush_sends`] (so one tick's frames to many
    /// vehicles leave in one batch).
    pub fn flush_session(&mut self, sysid: u8, session: &mut Session) {
        // Frame by frame: no list allocated per flush (this runs per setpoint).
        let Some(first) = session.poll_transmit() else { return };
        match self.route(sysid) {
            Some((idx, addr)) => {
                self.queue_to(idx, addr, &first);
                while let Some(f) = session.poll_transmit() {
                    self.queue_to(idx, addr, &f);
                }
            }
            None => {
                self.counters.dropped += 1;
                while session.poll_transmit().is_some() {
                    self.counters.dropped += 1;
                }
            }
        }
    }

    /// Sends every frame the sessions have queued, one batch per endpoint
    /// (and forgets which sessions were touched: every one has been visited).
    pub fn transmit(&mut self, sessions: &mut BTreeMap<u8, Session>) {
        for (sysid, s) in sessions.iter_mut() {
            self.flush_session(*sysid, s);
        }
        self.flush_sends();
        self.touched.clear();
        self.touched_mask = [0; 4];
    }

    /// Socket-level counters (each vehicle's own are in its session).
    pub fn counters(&self) -> TransportCounters {
        let mut c = self.counters;
        let mut d = DecodeCounters::default();
        for e in &self.endpoints {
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

    /// Flushes the tlog now.
    pub fn flush_tlog(&mut self) -> std::io::Result<()> {
        match &mut self.tlog {
            Some(t) => t.flush(),
            None => Ok(()),
        }
    }
}

/// The wildcard local address of `peer`'s family, any port.
fn any_local(peer: SocketAddr) -> SocketAddr {
    if peer.is_ipv4() {
        ([0, 0, 0, 0], 0).into()
    } else {
        ([0u16; 8], 0).into()
    }
}

/// Sends an empty datagram to `addr` from a connected socket and waits
/// briefly for an ICMP port-unreachable (which Linux reports on connected
/// UDP sockets as ConnectionRefused).
async fn probe(addr: SocketAddr) -> Result<(), String> {
    let probe = tokio::net::UdpSocket::bind(any_local(addr)).await.map_err(|e| e.to_string())?;
    probe.connect(addr).await.map_err(|e| e.to_string())?;
    // A zero-length datagram is ignored by every MAVLink parser.
    probe.send(&[]).await.map_err(|e| e.to_string())?;
    let mut b = [0u8; 16];
    match tokio::time::timeout(Duration::from_millis(150), probe.recv(&mut b)).await {
        Ok(Err(e)) if e.kind() == std::io::ErrorKind::ConnectionRefused => {
            Err("nothing listens there (ICMP port unreachable)".into())
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::codec::encode_v2;
    use crate::link::session::SessionConfig;
    use mavlink::dialects::ardupilotmega::{MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA};

    fn autopilot_heartbeat(sysid: u8) -> Vec<u8> {
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        });
        encode_v2(sysid, 1, 0, &hb)
    }

    /// Flushing only the touched sessions sends everything a datagram made
    /// any session queue (the fleet relies on it instead of visiting all).
    #[tokio::test]
    async fn flushing_the_touched_sessions_leaves_nothing_queued_anywhere() {
        let cfg = TransportConfig {
            endpoints: vec![EndpointConfig::parse("udpin:127.0.0.1:0", &[1, 2, 3]).expect("endpoint")],
            gcs_sysid: 255,
            ..TransportConfig::default()
        };
        let mut t = Transport::open(cfg).await.expect("binds loopback");
        let mut sessions: BTreeMap<u8, Session> =
            [1u8, 2, 3].into_iter().map(|s| (s, Session::new(SessionConfig::new(s), 0.0))).collect();
        // The vehicles' replies go to this (silent) socket.
        let vehicle = std::net::UdpSocket::bind("127.0.0.1:0").expect("bind");
        let from = vehicle.local_addr().expect("addr");
        let mut events = Vec::new();
        let mut none = |_: u8, _: f64| None;
        let mut datagram = autopilot_heartbeat(3);
        datagram.extend(autopilot_heartbeat(1));
        datagram.extend(autopilot_heartbeat(9)); // unexpected: no session touched
        t.on_datagram(0, &datagram, from, 0.1, &mut sessions, &mut none, &mut events);
        t.on_datagram(0, &autopilot_heartbeat(3), from, 0.2, &mut sessions, &mut none, &mut events);
        let mut touched = Vec::new();
        t.take_touched(&mut touched);
        assert_eq!(touched, vec![3, 1], "each touched sysid once, in the order heard");
        for s in &touched {
            let sess = sessions.get_mut(s).expect("session");
            t.flush_session(*s, sess);
        }
        t.flush_sends();
        for (s, sess) in sessions.iter_mut() {
            assert_eq!(sess.poll_transmit(), None, "sysid {s} still has a frame queued");
        }
        let c = t.counters();
        assert!(c.frames_out > 0 && c.dropped == 0, "the first heartbeats' replies all went out: {c:?}");
        touched.clear();
        t.take_touched(&mut touched);
        assert!(touched.is_empty(), "taken once");
        assert_eq!(events.len(), 1, "the unexpected sysid is reported: {events:?}");
    }
}
