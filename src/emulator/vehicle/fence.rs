//! The built-in autopilots' geofence: what a GCS uploads over the MAVLink
//! mission protocol (`MAV_MISSION_TYPE_FENCE`) and reads back, the fence
//! parameters it sets by PARAM_SET (ArduPilot `FENCE_ENABLE` / `FENCE_TYPE`
//! / `FENCE_ACTION` / `FENCE_ALT_MAX`, PX4 `GF_ACTION` / `GF_MAX_VER_DIST`),
//! and the breach test the vehicle runs every physics step.
//!
//! Sans-I/O like the vehicle: a message in, the replies out; the vehicle
//! sends them and, on a breach, switches its own mode (as its GCS
//! failsafe does). Kept apart from `mod.rs` so the protocol's state
//! (an upload in progress, what is stored) is one small thing to read.

use crate::autopilot::Autopilot;
use crate::frame::Geodetic;
use mavlink::dialects::ardupilotmega::*;

const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
const REAL32: MavParamType = MavParamType::MAV_PARAM_TYPE_REAL32;

/// An upload waiting this long for an item has its request sent again
/// (ArduPilot's MissionItemProtocol: `wp_recv_timeout_ms`, 1 s), so one
/// lost request does not stall it until the GCS gives up.
const REREQUEST_S: f64 = 1.0;
/// An upload that hears nothing this long is cancelled with
/// MAV_MISSION_OPERATION_CANCELLED (ArduPilot's `upload_timeout_ms`, 8 s).
const UPLOAD_TIMEOUT_S: f64 = 8.0;
/// The most fence items it stores: a bound on what one GCS can make it
/// hold (a real autopilot's fence storage is bounded too).
const MAX_ITEMS: u16 = 255;

/// The fence parameters each firmware models, with its own type: the
/// order is the PARAM_VALUE index (after the GCS failsafe parameter, 0).
const ARDUPILOT_PARAMS: [(&str, MavParamType); 4] = [
    ("FENCE_ENABLE", MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_TYPE", MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_ACTION", MavParamType::MAV_PARAM_TYPE_INT8),
    ("FENCE_ALT_MAX", REAL32),
];
const PX4_PARAMS: [(&str, MavParamType); 2] =
    [("GF_ACTION", MavParamType::MAV_PARAM_TYPE_INT32), ("GF_MAX_VER_DIST", REAL32)];

/// What a vehicle does on its own when it breaches its fence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum BreachAction {
    /// Only says so (ArduPilot FENCE_ACTION 0, PX4 GF_ACTION 1).
    Report,
    /// Holds where it is (PX4 GF_ACTION 2).
    Hold,
    /// Returns to launch.
    Rtl,
    /// Lands where it is.
    Land,
}

/// An upload in progress: from whom, how many items, those received.
#[derive(Debug, Clone)]
struct Upload {
    peer: (u8, u8),
    count: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    last_rx_s: f64,
    last_request_s: f64,
}

/// One vehicle's fence: the stored items, the parameters, the protocol
/// state and whether it is in breach now.
#[derive(Debug)]
pub(super) struct Fence {
    autopilot: Autopilot,
    /// The items as received (sent back as they are).
    items: Vec<MISSION_ITEM_INT_DATA>,
    upload: Option<Upload>,
    /// Who sent the stored fence and its size: that GCS repeating the last
    /// item (its ACK was lost) is acked again, not ignored.
    last_upload: Option<((u8, u8), u16)>,
    /// The parameter values, as numbers, in the firmware's table order.
    values: Vec<f64>,
    /// Outside since the last breach: no second breach until back inside.
    breached: bool,
}

impl Fence {
    /// No fence stored and the firmware's default (disabled) parameters:
    /// ArduPilot FENCE_ENABLE 0, FENCE_TYPE 7, FENCE_ACTION 1 (RTL),
    /// FENCE_ALT_MAX 100 m; PX4 GF_ACTION 2 (hold), GF_MAX_VER_DIST 0.
    pub(super) fn new(autopilot: Autopilot) -> Self {
        let values = match autopilot {
            Autopilot::ArduPilot => vec![0.0, 7.0, 1.0, 100.0],
            Autopilot::Px4 => vec![2.0, 0.0],
        };
        Self { autopilot, items: Vec::new(), upload: None, last_upload: None, values, breached: false }
    }

    fn table(&self) -> &'static [(&'static str, MavParamType)] {
        match self.autopilot {
            Autopilot::ArduPilot => &ARDUPILOT_PARAMS,
            Autopilot::Px4 => &PX4_PARAMS,
        }
    }

    fn value(&self, name: &str) -> f64 {
        self.table().iter().position(|(n, _)| *n == name).map_or(0.0, |i| self.values[i])
    }

    // ----- parameters -----

    /// PARAM_VALUE for a fence parameter `name`, `None` for any other.
    pub(super) fn param_value(&self, name: &str) -> Option<MavMessage> {
        let table = self.table();
        let i = table.iter().position(|(n, _)| *n == name)?;
        let (_, ty) = table[i];
        let v = self.values[i];
        // PX4 puts an INT32's bytes in the float; ArduPilot casts to float.
        let param_value = match (self.autopilot, ty) {
            (Autopilot::Px4, MavParamType::MAV_PARAM_TYPE_INT32) => f32::from_bits(v as i32 as u32),
            _ => v as f32,
        };
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value,
            param_count: table.len() as u16 + 1,
            param_index: i as u16 + 1,
            param_id: name.into(),
            param_type: ty,
        }))
    }

    /// A PARAM_SET: the replies (the PARAM_VALUE echo with the value it
    /// now has). An unknown name or a non-finite value goes unanswered, as
    /// on both firmwares; PX4 also refuses a PARAM_SET whose type is not
    /// the parameter's, saying so, and answers nothing.
    pub(super) fn param_set(&mut self, s: &PARAM_SET_DATA) -> Vec<MavMessage> {
        let name = s.param_id.to_str().unwrap_or_default().trim_end_matches('\0').to_string();
        let Some(i) = self.table().iter().position(|(n, _)| *n == name) else { return Vec::new() };
        let (_, ty) = self.table()[i];
        let v = match self.autopilot {
            // ArduPilot takes the float whatever the type says, rounding
            // an integer parameter (AP_Param::set_float).
            Autopilot::ArduPilot if ty == REAL32 => s.param_value as f64,
            Autopilot::ArduPilot => (s.param_value as f64).round().clamp(i8::MIN as f64, i8::MAX as f64),
            Autopilot::Px4 if s.param_type != ty => {
                return vec![text(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    &format!("[pm] param types mismatch param: {name}"),
                )];
            }
            Autopilot::Px4 if ty == REAL32 => s.param_value as f64,
            Autopilot::Px4 => s.param_value.to_bits() as i32 as f64,
        };
        if !v.is_finite() {
            return Vec::new();
        }
        self.values[i] = v;
        self.param_value(&name).into_iter().collect()
    }

    // ----- the mission protocol -----

    /// The target of a mission-protocol message the vehicle answers, so the
    /// vehicle can drop one for another system; `None`: not one of those.
    #[allow(deprecated)] // MISSION_REQUEST: older GCSs still send it.
    pub(super) fn mission_target(msg: &MavMessage) -> Option<(u8, u8)> {
        match msg {
            MavMessage::MISSION_COUNT(m) => Some((m.target_system, m.target_component)),
            MavMessage::MISSION_ITEM_INT(m) => Some((m.target_system, m.target_component)),
            MavMessage::MISSION_REQUEST_LIST(m) => Some((m.target_system, m.target_component)),
            MavMessage::MISSION_REQUEST_INT(m) => Some((m.target_system, m.target_component)),
            MavMessage::MISSION_REQUEST(m) => Some((m.target_system, m.target_component)),
            MavMessage::MISSION_CLEAR_ALL(m) => Some((m.target_system, m.target_component)),
            MavMessage::MISSION_ACK(m) => Some((m.target_system, m.target_component)),
            _ => None,
        }
    }

    /// A mission-protocol message from `peer` (sysid, compid) at `now_s`:
    /// the replies. Other mission types than the fence are not modelled:
    /// MISSION_COUNT, MISSION_REQUEST_LIST and MISSION_CLEAR_ALL for them
    /// are answered MAV_MISSION_UNSUPPORTED.
    #[allow(deprecated)] // MISSION_REQUEST: older GCSs still send it.
    pub(super) fn on_mission(&mut self, now_s: f64, peer: (u8, u8), msg: &MavMessage) -> Vec<MavMessage> {
        match msg {
            MavMessage::MISSION_COUNT(c) if c.mission_type == FENCE => {
                self.begin_upload(now_s, peer, c.count)
            }
            MavMessage::MISSION_ITEM_INT(i) if i.mission_type == FENCE => self.receive_item(now_s, peer, i),
            MavMessage::MISSION_REQUEST_LIST(r) if r.mission_type == FENCE => {
                vec![MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: self.items.len() as u16,
                    target_system: peer.0,
                    target_component: peer.1,
                    mission_type: FENCE,
                    opaque_id: 0,
                })]
            }
            MavMessage::MISSION_REQUEST_INT(r) if r.mission_type == FENCE => self.send_item(peer, r.seq),
            // The older request is answered with MISSION_ITEM_INT too, as its
            // deprecation note asks: the stored integers, not a float copy
            // that would lose a metre.
            MavMessage::MISSION_REQUEST(r) if r.mission_type == FENCE => self.send_item(peer, r.seq),
            MavMessage::MISSION_CLEAR_ALL(c)
                if c.mission_type == FENCE || c.mission_type == MavMissionType::MAV_MISSION_TYPE_ALL =>
            {
                self.items.clear();
                self.upload = None;
                self.last_upload = None;
                vec![ack(peer, MavMissionResult::MAV_MISSION_ACCEPTED, c.mission_type)]
            }
            MavMessage::MISSION_COUNT(MISSION_COUNT_DATA { mission_type, .. })
            | MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA { mission_type, .. })
            | MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA { mission_type, .. }) => {
                vec![ack(peer, MavMissionResult::MAV_MISSION_UNSUPPORTED, *mission_type)]
            }
            // The GCS's MISSION_ACK ends its download: nothing to do.
            _ => Vec::new(),
        }
    }

    /// MISSION_COUNT: starts (or restarts) an upload; 0 clears the fence.
    fn begin_upload(&mut self, now_s: f64, peer: (u8, u8), count: u16) -> Vec<MavMessage> {
        if count > MAX_ITEMS {
            self.upload = None;
            return vec![ack(peer, MavMissionResult::MAV_MISSION_NO_SPACE, FENCE)];
        }
        if count == 0 {
            self.upload = None;
            self.items.clear();
            self.last_upload = Some((peer, 0));
            return vec![ack(peer, MavMissionResult::MAV_MISSION_ACCEPTED, FENCE)];
        }
        self.upload =
            Some(Upload { peer, count, items: Vec::new(), last_rx_s: now_s, last_request_s: now_s });
        vec![request(peer, 0)]
    }

    /// MISSION_ITEM_INT during an upload: the next request, or the ack once
    /// all are in. One out of sequence has the expected one requested again.
    fn receive_item(&mut self, now_s: f64, peer: (u8, u8), item: &MISSION_ITEM_INT_DATA) -> Vec<MavMessage> {
        let Some(up) = self.upload.as_mut().filter(|u| u.peer == peer) else {
            // The last item again after the upload ended: our ACK was lost.
            return match self.last_upload {
                Some((p, n)) if p == peer && n > 0 && item.seq == n - 1 && self.upload.is_none() => {
                    vec![ack(peer, MavMissionResult::MAV_MISSION_ACCEPTED, FENCE)]
                }
                _ => Vec::new(),
            };
        };
        up.last_rx_s = now_s;
        if usize::from(item.seq) != up.items.len() {
            up.last_request_s = now_s;
            return vec![request(peer, up.items.len() as u16)];
        }
        up.items.push(item.clone());
        if up.items.len() < usize::from(up.count) {
            up.last_request_s = now_s;
            return vec![request(peer, up.items.len() as u16)];
        }
        let Some(up) = self.upload.take() else { return Vec::new() };
        let result = validate(&up.items);
        if result == MavMissionResult::MAV_MISSION_ACCEPTED {
            self.items = up.items;
            self.last_upload = Some((peer, up.count));
        }
        vec![ack(peer, result, FENCE)]
    }

    /// A download's MISSION_REQUEST(_INT): the stored item `seq`, or
    /// MAV_MISSION_INVALID_SEQUENCE past the end.
    fn send_item(&self, peer: (u8, u8), seq: u16) -> Vec<MavMessage> {
        match self.items.get(usize::from(seq)) {
            Some(i) => vec![MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
                target_system: peer.0,
                target_component: peer.1,
                ..i.clone()
            })],
            None => vec![ack(peer, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE, FENCE)],
        }
    }

    /// The upload's timers at `now_s`: a request sent again after
    /// [`REREQUEST_S`] of silence, the upload cancelled after
    /// [`UPLOAD_TIMEOUT_S`].
    pub(super) fn poll(&mut self, now_s: f64) -> Vec<MavMessage> {
        let Some(up) = self.upload.as_mut() else { return Vec::new() };
        let peer = up.peer;
        if now_s - up.last_rx_s > UPLOAD_TIMEOUT_S {
            self.upload = None;
            return vec![ack(peer, MavMissionResult::MAV_MISSION_OPERATION_CANCELLED, FENCE)];
        }
        if now_s - up.last_request_s > REREQUEST_S {
            up.last_request_s = now_s;
            return vec![request(peer, up.items.len() as u16)];
        }
        Vec::new()
    }

    // ----- enforcement -----

    /// The action on a breach and whether the polygon and the altitude
    /// limit (m above home, if any) are checked, per the parameters.
    fn rules(&self) -> (Option<BreachAction>, bool, Option<f64>) {
        match self.autopilot {
            Autopilot::ArduPilot => {
                let kind = self.value("FENCE_TYPE") as i64;
                let action = match self.value("FENCE_ACTION") as i64 {
                    0 => BreachAction::Report,
                    2 => BreachAction::Land,
                    // 1 (RTL or land) and the SmartRTL / brake choices: RTL.
                    _ => BreachAction::Rtl,
                };
                let on = self.value("FENCE_ENABLE") != 0.0;
                let alt = (kind & 1 != 0).then(|| self.value("FENCE_ALT_MAX"));
                (on.then_some(action), kind & 4 != 0, alt)
            }
            Autopilot::Px4 => {
                let action = match self.value("GF_ACTION") as i64 {
                    0 => None,
                    1 => Some(BreachAction::Report),
                    2 => Some(BreachAction::Hold),
                    3 => Some(BreachAction::Rtl),
                    // 5 Land; 4 (flight termination) is not modelled: it lands.
                    _ => Some(BreachAction::Land),
                };
                let max = self.value("GF_MAX_VER_DIST");
                (action, true, (max > 0.0).then_some(max))
            }
        }
    }

    /// Whether a vehicle at `at`, `alt_m` above home, is outside the fence
    /// as enforced now, and what it does then (`None`: no fence active).
    fn outside(&self, at: Geodetic, alt_m: f64) -> Option<(bool, BreachAction)> {
        let (action, polygon_on, alt_max) = self.rules();
        let action = action?;
        let polygons = inclusion_polygons(&self.items);
        let poly_on = polygon_on && !polygons.is_empty();
        if !poly_on && alt_max.is_none() {
            return None;
        }
        // Inside every inclusion polygon (ArduPilot's rule for several).
        let out_poly = poly_on && polygons.iter().any(|p| !contains(p, at.lat_deg, at.lon_deg));
        let too_high = alt_max.is_some_and(|m| alt_m > m);
        Some((out_poly || too_high, action))
    }

    /// The breach test for a vehicle at `at`, `alt_m` above home, flying or
    /// not: the action to take now on a new breach. A breach triggers
    /// once, and again only after the vehicle has been back inside.
    pub(super) fn check(&mut self, at: Geodetic, alt_m: f64, flying: bool) -> Option<BreachAction> {
        let Some((out, action)) = self.outside(at, alt_m) else {
            self.breached = false;
            return None;
        };
        if !out {
            self.breached = false;
            return None;
        }
        if !flying || self.breached {
            return None;
        }
        self.breached = true;
        Some(action)
    }

    /// What the firmware says on a breach.
    pub(super) fn breach_text(&self) -> &'static str {
        match self.autopilot {
            Autopilot::ArduPilot => "Fence Breached",
            Autopilot::Px4 => "Geofence exceeded",
        }
    }
}

/// Checks a complete upload: polygon vertices come in runs of at least 3,
/// each vertex's param1 the run's length (as ArduPilot's fence loader
/// requires); fence item commands only.
fn validate(items: &[MISSION_ITEM_INT_DATA]) -> MavMissionResult {
    let mut i = 0;
    while i < items.len() {
        let cmd = items[i].command;
        match cmd {
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => {
                let n = items[i].param1;
                let run = n as usize;
                if n.fract() != 0.0 || run < 3 || i + run > items.len() {
                    return MavMissionResult::MAV_MISSION_INVALID_PARAM1;
                }
                if items[i..i + run].iter().any(|v| v.command != cmd || v.param1 != n) {
                    return MavMissionResult::MAV_MISSION_INVALID_PARAM1;
                }
                i += run;
            }
            // Stored and read back, not enforced: a return point, circles.
            MavCmd::MAV_CMD_NAV_FENCE_RETURN_POINT
            | MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION
            | MavCmd::MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION => i += 1,
            _ => return MavMissionResult::MAV_MISSION_UNSUPPORTED,
        }
    }
    MavMissionResult::MAV_MISSION_ACCEPTED
}

/// The inclusion polygons of validated items, as (lat, lon) degrees.
fn inclusion_polygons(items: &[MISSION_ITEM_INT_DATA]) -> Vec<Vec<(f64, f64)>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < items.len() {
        let run = match items[i].command {
            MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
            | MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION => (items[i].param1 as usize).max(1),
            _ => 1,
        };
        let end = (i + run).min(items.len());
        if items[i].command == MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION {
            out.push(items[i..end].iter().map(|v| (v.x as f64 * 1e-7, v.y as f64 * 1e-7)).collect());
        }
        i = end;
    }
    out
}

/// Point in polygon by ray casting on latitude and longitude (a fence is
/// small enough that the plate carrée distortion does not move its edges).
fn contains(poly: &[(f64, f64)], lat: f64, lon: f64) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for (i, &(yi, xi)) in poly.iter().enumerate() {
        let (yj, xj) = poly[j];
        if (yi > lat) != (yj > lat) && lon < (xj - xi) * (lat - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

fn request(peer: (u8, u8), seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: peer.0,
        target_component: peer.1,
        mission_type: FENCE,
    })
}

fn ack(peer: (u8, u8), result: MavMissionResult, mission_type: MavMissionType) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: peer.0,
        target_component: peer.1,
        mavtype: result,
        mission_type,
        opaque_id: 0,
    })
}

fn text(severity: MavSeverity, text: &str) -> MavMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: text.into(), id: 0, chunk_seq: 0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> Vec<(f64, f64)> {
        vec![(47.0, 8.0), (47.0, 8.01), (47.01, 8.01), (47.01, 8.0)]
    }

    #[test]
    fn ray_casting_finds_inside_and_outside() {
        let p = square();
        assert!(contains(&p, 47.005, 8.005));
        assert!(!contains(&p, 47.02, 8.005));
        assert!(!contains(&p, 47.005, 7.99));
    }

    #[test]
    fn vertex_runs_must_carry_their_count() {
        let v = |n: f32| MISSION_ITEM_INT_DATA {
            param1: n,
            command: MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            mission_type: FENCE,
            ..Default::default()
        };
        assert_eq!(validate(&[v(3.0), v(3.0), v(3.0)]), MavMissionResult::MAV_MISSION_ACCEPTED);
        assert_eq!(validate(&[v(4.0), v(4.0), v(4.0)]), MavMissionResult::MAV_MISSION_INVALID_PARAM1);
        assert_eq!(validate(&[v(2.0), v(2.0)]), MavMissionResult::MAV_MISSION_INVALID_PARAM1);
        let wp = MISSION_ITEM_INT_DATA { command: MavCmd::MAV_CMD_NAV_WAYPOINT, ..v(3.0) };
        assert_eq!(validate(&[wp]), MavMissionResult::MAV_MISSION_UNSUPPORTED);
    }
}
