//! Putting the mission's geofence on the vehicle itself, so that it holds
//! if the commander dies or is wrong: the polygon uploaded over the
//! MAVLink mission protocol (`MAV_MISSION_TYPE_FENCE`), read back and
//! compared, then the autopilot's fence parameters set and their echoes
//! checked (ArduPilot `FENCE_TYPE` / `FENCE_ALT_MAX` / `FENCE_ACTION` /
//! `FENCE_ENABLE`, PX4 `GF_MAX_VER_DIST` / `GF_ACTION`). Every step is
//! asked again until answered, a few times at most; then the fence is
//! refused, with the step that went unanswered.

use mavlink::dialects::ardupilotmega::{
    MavCmd, MavFrame, MavMissionResult, MavMissionType, MavParamType, MISSION_ACK_DATA, MISSION_COUNT_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA, PARAM_SET_DATA,
};

use super::super::codec::MavMessage;
use crate::autopilot::{Autopilot, FailsafeAction};
use crate::frame::Geodetic;

/// A step unanswered is asked again after this long, seconds.
const RETRY_S: f64 = 1.5;
/// At most this many asks of one step: over a radio that loses one frame
/// in five each way, an exchange fails about one time in three, and five
/// in a row failed one vehicle's upload in the 60 of a lossy chaos run;
/// ten in a row is about one in 28 000.
const ATTEMPTS: u32 = 10;
/// At most this many fresh starts of an upload the vehicle cancelled on
/// its own timeout (ArduPilot's `upload_timeout_ms`: 8 s without an item,
/// which a lossy radio can cause); a cancel past them refuses the fence.
const UPLOAD_STARTS: u32 = 3;
const FENCE: MavMissionType = MavMissionType::MAV_MISSION_TYPE_FENCE;
const VERTEX: MavCmd = MavCmd::MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION;

/// The fence a vehicle is to carry.
#[derive(Debug, Clone, PartialEq)]
pub struct FenceSpec {
    /// The inclusion polygon's vertices, in order (empty: an altitude
    /// limit only, and any polygon on the vehicle is cleared).
    pub polygon: Vec<Geodetic>,
    /// The altitude limit, metres above home.
    pub alt_max_m: f32,
    /// What the vehicle does when it breaches the fence.
    pub action: FailsafeAction,
}

/// Where putting the fence on a vehicle stands.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case", tag = "state")]
pub enum FenceState {
    /// On its way: the step in progress.
    Uploading {
        /// What is being done.
        step: &'static str,
    },
    /// Read back as sent: the vehicle carries the fence.
    Carried,
    /// The vehicle did not take it.
    Refused {
        /// Why, for the operator.
        reason: String,
    },
}

impl std::fmt::Display for FenceState {
    /// `carried`, `uploading: <step>`, `refused: <why>`: as the status shows it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Carried => write!(f, "carried"),
            Self::Uploading { step } => write!(f, "uploading: {step}"),
            Self::Refused { reason } => write!(f, "refused: {reason}"),
        }
    }
}

/// One parameter to set, as a number (integers are encoded per stack).
#[derive(Debug, Clone, Copy, PartialEq)]
struct ParamSet {
    name: &'static str,
    value: f32,
    integer: bool,
}

/// The fence parameters of `autopilot` for `spec`, in the order they are
/// set (ArduPilot's enable last, once the rest is in place).
fn fence_params(autopilot: Autopilot, spec: &FenceSpec) -> Vec<ParamSet> {
    let int = |name, value: f32| ParamSet { name, value, integer: true };
    match autopilot {
        Autopilot::ArduPilot => vec![
            // Bitmask: 1 altitude max, 4 polygon.
            int("FENCE_TYPE", if spec.polygon.is_empty() { 1.0 } else { 5.0 }),
            ParamSet { name: "FENCE_ALT_MAX", value: spec.alt_max_m, integer: false },
            // 1 RTL (or land), 2 always land.
            int("FENCE_ACTION", if spec.action == FailsafeAction::Rtl { 1.0 } else { 2.0 }),
            int("FENCE_ENABLE", 1.0),
        ],
        Autopilot::Px4 => vec![
            ParamSet { name: "GF_MAX_VER_DIST", value: spec.alt_max_m, integer: false },
            // 3 Return mode, 5 Land mode.
            int("GF_ACTION", if spec.action == FailsafeAction::Rtl { 3.0 } else { 5.0 }),
        ],
    }
}

/// A parameter value as it goes on the wire. ArduPilot casts every type
/// to a float; PX4 copies an INT32's bytes into the float field.
pub(super) fn encode_param(autopilot: Autopilot, value: f32, integer: bool) -> (f32, MavParamType) {
    match (autopilot, integer) {
        (_, false) => (value, MavParamType::MAV_PARAM_TYPE_REAL32),
        (Autopilot::ArduPilot, true) => (value, MavParamType::MAV_PARAM_TYPE_INT8),
        (Autopilot::Px4, true) => (f32::from_bits(value as i32 as u32), MavParamType::MAV_PARAM_TYPE_INT32),
    }
}

/// A PARAM_VALUE's number as the vehicle meant it (see [`encode_param`]).
pub(crate) fn decode_param(autopilot: Option<Autopilot>, value: f32, param_type: MavParamType) -> f32 {
    let bytewise = autopilot == Some(Autopilot::Px4)
        && matches!(
            param_type,
            MavParamType::MAV_PARAM_TYPE_INT32
                | MavParamType::MAV_PARAM_TYPE_UINT32
                | MavParamType::MAV_PARAM_TYPE_INT16
                | MavParamType::MAV_PARAM_TYPE_UINT16
                | MavParamType::MAV_PARAM_TYPE_INT8
                | MavParamType::MAV_PARAM_TYPE_UINT8
        );
    if bytewise {
        value.to_bits() as i32 as f32
    } else {
        value
    }
}

/// The step of the upload, each waiting for the vehicle's answer.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    /// Not started (no fence asked for, or waiting for the vehicle).
    Idle,
    /// MISSION_COUNT sent; the vehicle requests the items, then acks.
    Upload,
    /// MISSION_REQUEST_LIST sent, waiting for its MISSION_COUNT.
    ReadCount,
    /// MISSION_REQUEST_INT `seq` sent, waiting for its item.
    ReadItem(u16),
    /// PARAM_SET of parameter `idx` sent, waiting for its echo.
    Param(usize),
    /// Finished.
    Done(Result<(), String>),
}

/// Putting one fence on one vehicle.
#[derive(Debug, Clone)]
pub(super) struct FenceUpload {
    spec: Option<FenceSpec>,
    autopilot: Option<Autopilot>,
    step: Step,
    asked: u32,
    last_s: f64,
    /// Uploads begun since the fence was set or the vehicle restarted.
    starts: u32,
    /// The fence parameters for this autopilot, in the order they are set
    /// (built when the upload begins).
    params: Vec<ParamSet>,
}

impl Default for FenceUpload {
    fn default() -> Self {
        Self {
            spec: None,
            autopilot: None,
            step: Step::Idle,
            asked: 0,
            last_s: 0.0,
            starts: 0,
            params: Vec::new(),
        }
    }
}

/// The vehicle addressed by our messages: its sysid and compid.
pub(super) type Target = (u8, u8);

impl FenceUpload {
    /// The fence to put on the vehicle (again, when it changes).
    pub(super) fn set(&mut self, spec: FenceSpec) {
        if self.spec.as_ref() != Some(&spec) {
            self.spec = Some(spec);
            self.step = Step::Idle;
        }
    }

    /// Starts over (the vehicle rebooted): it is asked again from the top
    /// when [`Self::begin`] next finds it on the ground.
    pub(super) fn restart(&mut self) {
        if self.spec.is_some() {
            self.step = Step::Idle;
        }
    }

    /// Where it stands (`None`: no fence asked for).
    pub(super) fn state(&self) -> Option<FenceState> {
        self.spec.as_ref()?;
        Some(match &self.step {
            Step::Done(Ok(())) => FenceState::Carried,
            Step::Done(Err(reason)) => FenceState::Refused { reason: reason.clone() },
            Step::Idle => FenceState::Uploading { step: "waiting for the vehicle" },
            Step::Upload => FenceState::Uploading { step: "uploading the polygon" },
            Step::ReadCount | Step::ReadItem(_) => FenceState::Uploading { step: "reading it back" },
            Step::Param(_) => FenceState::Uploading { step: "setting its fence parameters" },
        })
    }

    /// Begins the upload to a vehicle of `autopilot` on the ground, if a
    /// fence is asked for and not yet begun.
    pub(super) fn begin(&mut self, autopilot: Autopilot, to: Target, now_s: f64, out: &mut Vec<MavMessage>) {
        if let (Some(spec), Step::Idle) = (&self.spec, &self.step) {
            self.params = fence_params(autopilot, spec);
            self.autopilot = Some(autopilot);
            self.starts = 1;
            self.enter(Step::Upload, to, now_s, out);
        }
    }

    fn enter(&mut self, step: Step, to: Target, now_s: f64, out: &mut Vec<MavMessage>) {
        self.step = step;
        self.asked = 0;
        self.ask(to, now_s, out);
    }

    /// Sends the current step's message.
    fn ask(&mut self, (sysid, compid): Target, now_s: f64, out: &mut Vec<MavMessage>) {
        let (Some(spec), Some(ap)) = (&self.spec, self.autopilot) else { return };
        let msg = match self.step {
            Step::Upload => MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                count: spec.polygon.len() as u16,
                target_system: sysid,
                target_component: compid,
                mission_type: FENCE,
                opaque_id: 0,
            }),
            Step::ReadCount => MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
                target_system: sysid,
                target_component: compid,
                mission_type: FENCE,
            }),
            Step::ReadItem(seq) => MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: sysid,
                target_component: compid,
                mission_type: FENCE,
            }),
            Step::Param(i) => {
                let Some(&p) = self.params.get(i) else { return };
                let (param_value, param_type) = encode_param(ap, p.value, p.integer);
                MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value,
                    target_system: sysid,
                    target_component: compid,
                    param_id: p.name.into(),
                    param_type,
                })
            }
            Step::Idle | Step::Done(_) => return,
        };
        self.asked += 1;
        self.last_s = now_s;
        out.push(msg);
    }

    /// When an unanswered step is next asked again (or given up).
    pub(super) fn due_at(&self) -> Option<f64> {
        match self.step {
            Step::Idle | Step::Done(_) => None,
            _ => Some(self.last_s + RETRY_S),
        }
    }

    /// Asks an unanswered step again, or gives up after its attempts.
    pub(super) fn poll(&mut self, to: Target, now_s: f64, out: &mut Vec<MavMessage>) {
        if self.due_at().is_none_or(|t| now_s < t) {
            return;
        }
        if self.asked < ATTEMPTS {
            self.ask(to, now_s, out);
            return;
        }
        let what = match &self.step {
            Step::Upload => "the fence upload (MISSION_COUNT)".to_string(),
            Step::ReadCount | Step::ReadItem(_) => "the fence read-back".to_string(),
            Step::Param(i) => {
                let name = self.params.get(*i).map_or("?", |p| p.name);
                format!("PARAM_SET {name}")
            }
            Step::Idle | Step::Done(_) => return,
        };
        self.step = Step::Done(Err(format!("no answer to {what} after {ATTEMPTS} tries")));
    }

    fn vertex(&self, seq: u16) -> Option<(i32, i32)> {
        let g = self.spec.as_ref()?.polygon.get(usize::from(seq))?;
        let (lat, lon, _) = g.to_mavlink();
        Some((lat, lon))
    }

    /// A mission-protocol or PARAM_VALUE message from the vehicle; taken
    /// when it answers the step in progress.
    // ArduPilot 4.x still requests mission items with MISSION_REQUEST.
    #[allow(deprecated)]
    pub(super) fn on_message(&mut self, msg: &MavMessage, to: Target, now_s: f64, out: &mut Vec<MavMessage>) {
        match (msg, self.step.clone()) {
            (MavMessage::MISSION_REQUEST_INT(r), Step::Upload) if r.mission_type == FENCE => {
                self.send_item(r.seq, to, now_s, out)
            }
            (MavMessage::MISSION_REQUEST(r), Step::Upload) if r.mission_type == FENCE => {
                self.send_item(r.seq, to, now_s, out)
            }
            (MavMessage::MISSION_ACK(a), Step::Upload) if a.mission_type == FENCE => {
                if a.mavtype == MavMissionResult::MAV_MISSION_ACCEPTED {
                    self.enter(Step::ReadCount, to, now_s, out);
                } else if a.mavtype == MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
                    && self.starts < UPLOAD_STARTS
                {
                    // Its own timeout, not a verdict on the polygon: start again.
                    self.starts += 1;
                    self.enter(Step::Upload, to, now_s, out);
                } else if a.mavtype == MavMissionResult::MAV_MISSION_OPERATION_CANCELLED {
                    self.step = Step::Done(Err(format!(
                        "it cancelled the fence upload {UPLOAD_STARTS} times (its timeout for the next item: a lossy link?)"
                    )));
                } else {
                    self.step = Step::Done(Err(format!("it refused the fence polygon ({:?})", a.mavtype)));
                }
            }
            (MavMessage::MISSION_COUNT(c), Step::ReadCount) if c.mission_type == FENCE => {
                let sent = self.spec.as_ref().map_or(0, |s| s.polygon.len());
                if usize::from(c.count) != sent {
                    self.step = Step::Done(Err(format!(
                        "it reads back a fence of {} vertices, {sent} were sent",
                        c.count
                    )));
                } else if sent == 0 {
                    self.enter(Step::Param(0), to, now_s, out);
                } else {
                    self.enter(Step::ReadItem(0), to, now_s, out);
                }
            }
            (MavMessage::MISSION_ITEM_INT(item), Step::ReadItem(seq))
                if item.mission_type == FENCE && item.seq == seq =>
            {
                self.check_item(item, to, now_s, out)
            }
            (MavMessage::PARAM_VALUE(p), Step::Param(i)) => {
                let Some(want) = self.params.get(i).copied() else { return };
                if p.param_id.to_str().unwrap_or_default() != want.name {
                    return;
                }
                let got = decode_param(self.autopilot, p.param_value, p.param_type);
                if (got - want.value).abs() > 1e-3 * want.value.abs().max(1.0) {
                    self.step = Step::Done(Err(format!(
                        "{} reads {got} after it was set to {}",
                        want.name, want.value
                    )));
                } else if i + 1 < self.params.len() {
                    self.enter(Step::Param(i + 1), to, now_s, out);
                } else {
                    self.step = Step::Done(Ok(()));
                }
            }
            _ => {}
        }
    }

    fn send_item(&mut self, seq: u16, (sysid, compid): Target, now_s: f64, out: &mut Vec<MavMessage>) {
        let Some((x, y)) = self.vertex(seq) else { return };
        let n = self.spec.as_ref().map_or(0, |s| s.polygon.len());
        // A request is an answer: the retry clock starts again.
        self.last_s = now_s;
        self.asked = 1;
        out.push(MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            param1: n as f32,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            x,
            y,
            z: 0.0,
            seq,
            command: VERTEX,
            target_system: sysid,
            target_component: compid,
            frame: MavFrame::MAV_FRAME_GLOBAL,
            current: 0,
            autocontinue: 0,
            mission_type: FENCE,
        }));
    }

    fn check_item(
        &mut self,
        item: &MISSION_ITEM_INT_DATA,
        to: Target,
        now_s: f64,
        out: &mut Vec<MavMessage>,
    ) {
        let n = self.spec.as_ref().map_or(0, |s| s.polygon.len());
        let sent = self.vertex(item.seq);
        if item.command != VERTEX || sent != Some((item.x, item.y)) {
            self.step = Step::Done(Err(format!(
                "vertex {} reads back as {:?} at ({}, {}), not what was sent",
                item.seq, item.command, item.x, item.y
            )));
            return;
        }
        if usize::from(item.seq) + 1 < n {
            self.enter(Step::ReadItem(item.seq + 1), to, now_s, out);
            return;
        }
        out.push(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.0,
            target_component: to.1,
            mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
            mission_type: FENCE,
            opaque_id: 0,
        }));
        self.enter(Step::Param(0), to, now_s, out);
    }
}

#[cfg(test)]
// ArduPilot 4.x still requests mission items with MISSION_REQUEST: the
// honest vehicle below does too.
#[allow(deprecated)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{MISSION_REQUEST_DATA, PARAM_VALUE_DATA};

    fn spec() -> FenceSpec {
        FenceSpec {
            polygon: vec![
                Geodetic::new(47.39, 8.54, 0.0),
                Geodetic::new(47.39, 8.55, 0.0),
                Geodetic::new(47.40, 8.55, 0.0),
            ],
            alt_max_m: 43.0,
            action: FailsafeAction::Rtl,
        }
    }

    const TO: Target = (3, 1);

    /// Plays an honest vehicle against the upload until it ends.
    fn answer(f: &mut FenceUpload, first: Vec<MavMessage>) {
        let mut stored: Vec<MISSION_ITEM_INT_DATA> = Vec::new();
        let mut queue = first;
        let mut exchanged = 0;
        while let Some(m) = queue.pop() {
            exchanged += 1;
            assert!(exchanged < 100, "bounded");
            let reply = match m {
                MavMessage::MISSION_COUNT(c) => {
                    stored.clear();
                    let first = MISSION_REQUEST_DATA {
                        seq: 0,
                        target_system: 255,
                        target_component: 190,
                        mission_type: FENCE,
                    };
                    vec![MavMessage::MISSION_REQUEST(first)].into_iter().filter(|_| c.count > 0).collect()
                }
                MavMessage::MISSION_ITEM_INT(i) => {
                    stored.push(i.clone());
                    if usize::from(i.seq) + 1 < i.param1 as usize {
                        vec![MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                            seq: i.seq + 1,
                            target_system: 255,
                            target_component: 190,
                            mission_type: FENCE,
                        })]
                    } else {
                        vec![MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                            mission_type: FENCE,
                            ..Default::default()
                        })]
                    }
                }
                MavMessage::MISSION_REQUEST_LIST(_) => vec![MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: stored.len() as u16,
                    mission_type: FENCE,
                    ..Default::default()
                })],
                MavMessage::MISSION_REQUEST_INT(r) => {
                    vec![MavMessage::MISSION_ITEM_INT(stored[usize::from(r.seq)].clone())]
                }
                MavMessage::PARAM_SET(p) => vec![MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                    param_value: p.param_value,
                    param_id: p.param_id,
                    param_type: p.param_type,
                    ..Default::default()
                })],
                _ => vec![],
            };
            for r in reply {
                let mut out = Vec::new();
                f.on_message(&r, TO, 0.0, &mut out);
                queue.extend(out);
            }
        }
    }

    #[test]
    fn an_honest_vehicle_carries_the_fence_after_upload_read_back_and_parameters() {
        for ap in [Autopilot::ArduPilot, Autopilot::Px4] {
            let mut f = FenceUpload::default();
            assert_eq!(f.state(), None, "nothing asked");
            f.set(spec());
            let mut out = Vec::new();
            f.begin(ap, TO, 0.0, &mut out);
            assert!(matches!(out[0], MavMessage::MISSION_COUNT(ref c) if c.count == 3));
            answer(&mut f, out);
            assert_eq!(f.state(), Some(FenceState::Carried), "{ap:?}");
        }
    }

    #[test]
    fn px4_integers_go_bytewise_ardupilot_as_floats() {
        let (v, t) = encode_param(Autopilot::Px4, 3.0, true);
        assert_eq!((v.to_bits(), t), (3, MavParamType::MAV_PARAM_TYPE_INT32));
        assert_eq!(decode_param(Some(Autopilot::Px4), v, t), 3.0);
        assert_eq!(encode_param(Autopilot::ArduPilot, 3.0, true).0, 3.0);
        assert_eq!(decode_param(Some(Autopilot::ArduPilot), 3.0, MavParamType::MAV_PARAM_TYPE_INT8), 3.0);
    }

    /// An upload to an ArduPilot begun at 0 s, and its first message.
    fn begun() -> (FenceUpload, Vec<MavMessage>) {
        let mut f = FenceUpload::default();
        f.set(spec());
        let mut out = Vec::new();
        f.begin(Autopilot::ArduPilot, TO, 0.0, &mut out);
        (f, out)
    }

    #[test]
    fn a_silent_vehicle_is_asked_ten_times_then_the_fence_is_refused_naming_the_step() {
        let (mut f, mut out) = begun();
        let mut t = 0.0;
        for _ in 0..2 * ATTEMPTS {
            t += RETRY_S;
            f.poll(TO, t, &mut out);
        }
        assert_eq!(out.len(), ATTEMPTS as usize, "one MISSION_COUNT an attempt, no more");
        match f.state() {
            Some(FenceState::Refused { reason }) => assert!(reason.contains("MISSION_COUNT"), "{reason}"),
            s => panic!("{s:?}"),
        }
    }

    #[test]
    fn an_upload_the_vehicle_cancels_on_its_timeout_starts_again_a_few_times_then_is_refused() {
        let (mut f, mut out) = begun();
        let cancel = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            mavtype: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            mission_type: FENCE,
            ..Default::default()
        });
        for start in 2..=UPLOAD_STARTS {
            out.clear();
            f.on_message(&cancel, TO, 10.0 * f64::from(start), &mut out);
            assert!(matches!(out[..], [MavMessage::MISSION_COUNT(_)]), "start {start}: {out:?}");
            assert!(matches!(f.state(), Some(FenceState::Uploading { .. })), "start {start}");
        }
        out.clear();
        f.on_message(&cancel, TO, 100.0, &mut out);
        assert!(out.is_empty(), "{out:?}");
        match f.state() {
            Some(FenceState::Refused { reason }) => assert!(reason.contains("cancelled"), "{reason}"),
            s => panic!("{s:?}"),
        }
        // Any other answer refuses at once.
        let (mut f, mut out) = begun();
        let denied = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            mavtype: MavMissionResult::MAV_MISSION_DENIED,
            mission_type: FENCE,
            ..Default::default()
        });
        f.on_message(&denied, TO, 1.0, &mut out);
        assert!(matches!(f.state(), Some(FenceState::Refused { .. })));
    }

    #[test]
    fn a_vertex_read_back_other_than_sent_refuses_the_fence() {
        let (mut f, mut out) = begun();
        f.step = Step::ReadItem(0);
        let (x, y) = f.vertex(0).unwrap();
        let item = MISSION_ITEM_INT_DATA {
            x,
            y: y + 100,
            command: VERTEX,
            mission_type: FENCE,
            ..Default::default()
        };
        f.on_message(&MavMessage::MISSION_ITEM_INT(item), TO, 0.0, &mut out);
        assert!(matches!(f.state(), Some(FenceState::Refused { .. })));
    }
}
