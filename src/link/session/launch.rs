//! Operations on the operator's behalf: launch (PreStream, SetGuided / SetOffboard, Arm, Climb), hold, land, RTL, disarm.

use mavlink::dialects::ardupilotmega::MavCmd;

use super::commands::{CmdPurpose, CommandOutcome};
use super::timer::{earliest, first_time};
use super::{build_setpoint_local, LocalTarget, Session, SessionEvent};
use crate::autopilot::{copter, px4, Autopilot};
use crate::frame::Vec3;

/// A high-level operation the session runs on the operator's behalf.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Operation {
    /// Mode for external control, arm, take off, climb to altitude.
    Launch,
    /// Hold position (ArduPilot LOITER/BRAKE, PX4 AUTO.LOITER).
    Hold,
    /// Land here.
    Land,
    /// Return to launch.
    Rtl,
    /// Disarm (or kill when forced).
    Disarm,
}

/// Why an operation (launch, hold, land, RTL, disarm) could not start or
/// did not finish. The texts are the operator's (`launch_failed` and the
/// like carry them); a reason the vehicle gave (its STATUSTEXT, or the
/// command's outcome) is kept verbatim.
#[derive(Debug, Clone, PartialEq, thiserror::Error, serde::Serialize)]
pub enum OperationError {
    /// Not heard from (no heartbeat yet, or the link is lost).
    #[error("no heartbeat from the vehicle")]
    NoHeartbeat,
    /// A takeoff altitude that is not a positive number, metres.
    #[error("takeoff altitude must be positive, got {0}")]
    BadAltitude(f64),
    /// A newer operation replaced it.
    #[error("superseded by {0:?}")]
    Superseded(Operation),
    /// Someone else changed the mode (named as the autopilot names it).
    #[error("preempted: mode changed to {mode}")]
    Preempted {
        /// The mode it was put in.
        mode: String,
    },
    /// The link was lost while it ran.
    #[error("link lost")]
    LinkLost,
    /// NAV_TAKEOFF refused.
    #[error("takeoff refused: {0}")]
    TakeoffRefused(String),
    /// DO_SET_MODE refused.
    #[error("mode change refused: {0}")]
    ModeRefused(String),
    /// Disarm refused.
    #[error("disarm refused: {0}")]
    DisarmRefused(String),
    /// The mode asked for was not confirmed by heartbeat in time.
    #[error("{mode} not entered: {why}")]
    NotEntered {
        /// The mode (`GUIDED`, `OFFBOARD`) or the operation (`Hold`, `Land`, `Rtl`).
        mode: String,
        /// The vehicle's reason, or what was missing.
        why: String,
    },
    /// Arming refused until the launch gave up.
    #[error("arming refused: {0}")]
    ArmingRefused(String),
    /// Disarmed before climbing, with no time left to arm again.
    #[error("takeoff failed: {0}")]
    TakeoffFailed(String),
    /// Did not reach the takeoff altitude in time.
    #[error("did not climb to {alt_m:.1} m within {timeout_s:.0} s")]
    NoClimb {
        /// The altitude asked for, metres.
        alt_m: f64,
        /// The takeoff timeout, seconds.
        timeout_s: f64,
    },
    /// Still armed when the disarm timed out.
    #[error("still armed")]
    StillArmed,
    /// Taking control of a vehicle that is not flying (never armed or
    /// launched by that path).
    #[error("not flying ({0}): taking control never arms or takes off")]
    NotFlying(String),
}

/// Whether a climbing vehicle is near enough to the altitude asked for to
/// call its takeoff done: within 10 % or 1 m, whichever is more. Autopilots
/// settle short of it: PX4 ends its takeoff within NAV_MC_ALT_RAD (0.8 m by
/// default) and a real PX4 SIH was seen holding 9.4 m of 10 m, which a
/// 0.5 m tolerance never accepted (the mission then aborted on its quorum).
pub fn reached_takeoff_altitude(height_m: f64, alt_m: f64) -> bool {
    height_m >= alt_m - (0.1 * alt_m).max(1.0)
}

/// Where a launch is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum LaunchStage {
    /// ArduPilot: GUIDED requested, waiting for HEARTBEAT.
    SetGuided,
    /// PX4: streaming setpoints before OFFBOARD, since `since_s` (`None`:
    /// OFFBOARD was refused, the stream's clock starts again at the next step).
    PreStream { since_s: Option<f64> },
    /// PX4: OFFBOARD requested.
    SetOffboard,
    /// Arm requested (or waiting to retry at `retry_s`).
    Arm { retry_s: Option<f64> },
    /// ArduPilot: NAV_TAKEOFF sent; PX4: climbing setpoint streaming.
    Climb { since_s: f64 },
}

/// The operation in progress.
#[derive(Debug, Clone)]
pub(super) struct OpState {
    pub(super) op: Operation,
    pub(super) started_s: f64,
    pub(super) launch: Option<LaunchStage>,
    pub(super) alt_m: f64,
    /// Mode we wait to see in HEARTBEAT.
    pub(super) want_mode: Option<u32>,
    pub(super) last_reason: Option<String>,
    /// A launch that takes a vehicle already flying (never arms or takes
    /// off): done once in GUIDED / OFFBOARD.
    pub(super) take_over: bool,
}

/// The session's own setpoint stream (PX4 launches: OFFBOARD needs one, and
/// the climb is flown by setpoint) and whether the caller streams instead.
#[derive(Debug, Clone, Default)]
pub(super) struct LaunchStream {
    /// The caller streams setpoints: ours stops.
    pub(super) caller_streams: bool,
    /// When the last setpoint (ours or the caller's) went out.
    pub(super) last_s: Option<f64>,
    /// Where our stream holds the vehicle, local NED.
    pub(super) target_local: Option<Vec3>,
}

impl LaunchStream {
    /// When the stream at `rate_hz` is due again (`last_s` none: at once, `now_s`).
    pub(super) fn due_at(&self, now_s: f64, rate_hz: f64) -> Option<f64> {
        match self.last_s {
            None => Some(now_s),
            Some(t) => first_time(t, 1.0 / rate_hz.max(2.0) - 1e-9, false),
        }
    }

    /// Whether the stream at `rate_hz` is due at `now_s`.
    pub(super) fn due(&self, now_s: f64, rate_hz: f64) -> bool {
        self.last_s.is_none_or(|t| now_s - t >= 1.0 / rate_hz.max(2.0) - 1e-9)
    }
}

/// The time an operation waits for its mode to show in HEARTBEAT: the
/// confirmation timeout after every attempt of the command.
fn mode_wait_s(cfg: &super::SessionConfig) -> f64 {
    cfg.mode_confirm_timeout_s + cfg.command_retry_s * cfg.command_attempts as f64
}

/// How long taking over a flying vehicle may wait for its mode, from the
/// start: PX4's pre-stream, then the mode's own wait.
fn take_over_wait_s(cfg: &super::SessionConfig) -> f64 {
    cfg.px4_prestream_s + mode_wait_s(cfg)
}

impl Session {
    pub(super) fn mode_custom(&self, which: Operation) -> u32 {
        let ap = self.vehicle.stack();
        match which {
            Operation::Launch => ap.guided_mode(),
            Operation::Hold if ap == Autopilot::ArduPilot => self.cfg.ardupilot_hold_mode,
            Operation::Hold => ap.hold_mode(),
            Operation::Land => ap.land_mode(),
            Operation::Rtl => ap.rtl_mode(),
            Operation::Disarm => self.vehicle.custom_mode.unwrap_or(0),
        }
    }

    pub(super) fn request_mode(&mut self, now_s: f64, custom_mode: u32) {
        let (p2, p3) = self.vehicle.stack().set_mode_params(custom_mode);
        let params = [1.0, p2, p3, 0.0, 0.0, 0.0, 0.0];
        self.requested_mode = Some((custom_mode, now_s));
        self.send_command(now_s, MavCmd::MAV_CMD_DO_SET_MODE, params, CmdPurpose::Op);
    }

    pub(super) fn start_op(&mut self, now_s: f64, op: Operation, alt_m: f64) -> Result<(), OperationError> {
        if self.vehicle.autopilot.is_none() || self.lost {
            return Err(OperationError::NoHeartbeat);
        }
        if let Some(old) = self.op.take() {
            self.events.push_back(SessionEvent::OperationFinished {
                op: old.op,
                result: Err(OperationError::Superseded(op)),
            });
        }
        // The operator acted: a preempted or recovered vehicle is ours again.
        self.preempted = false;
        self.recovered = false;
        self.op = Some(OpState {
            op,
            started_s: now_s,
            launch: None,
            alt_m,
            want_mode: None,
            last_reason: None,
            take_over: false,
        });
        Ok(())
    }

    /// Takes a vehicle that is already flying (armed and off the ground,
    /// e.g. on its own failsafe after a commander restart) under control,
    /// where it is: ArduPilot GUIDED (which holds where it is on entry);
    /// PX4 setpoints at its current position streamed first, then OFFBOARD
    /// (as a launch does). Never arms and never takes off: a disarmed or
    /// grounded vehicle is refused. Ends with
    /// [`SessionEvent::OperationFinished`] of [`Operation::Launch`] once the
    /// heartbeat shows the mode.
    pub fn take_control(&mut self, now_s: f64) -> Result<(), OperationError> {
        if self.vehicle.autopilot.is_none() || self.lost {
            return Err(OperationError::NoHeartbeat);
        }
        let height = self.vehicle.height_m();
        if !self.vehicle.armed || !self.vehicle.flying {
            let h = height.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
            let why = if self.vehicle.armed { "on the ground" } else { "disarmed" };
            return Err(OperationError::NotFlying(format!("{why}, at {h}")));
        }
        self.launch(now_s, height.unwrap_or(0.0).max(0.1))?;
        if let Some(op) = &mut self.op {
            op.take_over = true;
        }
        Ok(())
    }

    /// Takes off to `alt_m` above home. ArduPilot: GUIDED, arm (retried while
    /// refused during start-up), NAV_TAKEOFF, wait for the climb. PX4: stream
    /// setpoints, OFFBOARD, arm, climb by setpoint. Ends with
    /// [`SessionEvent::OperationFinished`] and the Airborne lifecycle.
    pub fn launch(&mut self, now_s: f64, alt_m: f64) -> Result<(), OperationError> {
        if !(alt_m.is_finite() && alt_m > 0.0) {
            return Err(OperationError::BadAltitude(alt_m));
        }
        self.start_op(now_s, Operation::Launch, alt_m)?;
        let stage = if self.vehicle.autopilot == Some(Autopilot::Px4) {
            LaunchStage::PreStream { since_s: Some(now_s) }
        } else {
            self.request_mode(now_s, copter::GUIDED);
            LaunchStage::SetGuided
        };
        if let Some(op) = &mut self.op {
            op.launch = Some(stage);
            if !matches!(stage, LaunchStage::PreStream { .. }) {
                op.want_mode = Some(copter::GUIDED);
            }
        }
        if matches!(stage, LaunchStage::PreStream { .. }) {
            // Hold the current position (on the ground) while the stream builds up.
            self.stream.target_local = self.vehicle.local.map(|f| f.pos);
            self.stream.caller_streams = false;
            self.stream_launch_setpoint(now_s);
        }
        Ok(())
    }

    pub(super) fn mode_op(&mut self, now_s: f64, op: Operation) -> Result<(), OperationError> {
        self.start_op(now_s, op, 0.0)?;
        let m = self.mode_custom(op);
        self.in_swarm = false;
        self.stream.caller_streams = false;
        // No own stream in hold / land / RTL (PX4 would not use it anyway).
        self.stream.target_local = None;
        self.request_mode(now_s, m);
        if let Some(o) = &mut self.op {
            o.want_mode = Some(m);
        }
        Ok(())
    }

    /// Holds position: ArduPilot LOITER (or BRAKE, by config), PX4 AUTO.LOITER.
    pub fn hold(&mut self, now_s: f64) -> Result<(), OperationError> {
        self.mode_op(now_s, Operation::Hold)
    }

    /// Lands here: ArduPilot LAND, PX4 AUTO.LAND.
    pub fn land(&mut self, now_s: f64) -> Result<(), OperationError> {
        self.mode_op(now_s, Operation::Land)
    }

    /// Returns to launch: ArduPilot RTL, PX4 AUTO.RTL.
    pub fn rtl(&mut self, now_s: f64) -> Result<(), OperationError> {
        self.mode_op(now_s, Operation::Rtl)
    }

    /// Disarms; `force` kills the motors even in flight (param2 = 21196).
    pub fn disarm(&mut self, now_s: f64, force: bool) -> Result<(), OperationError> {
        self.start_op(now_s, Operation::Disarm, 0.0)?;
        let p2 = if force { 21196.0 } else { 0.0 };
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [0.0, p2, 0.0, 0.0, 0.0, 0.0, 0.0],
            CmdPurpose::Op,
        );
        Ok(())
    }

    /// Lets a recovered or preempted vehicle take part again (operator's call).
    pub fn rejoin(&mut self) {
        self.recovered = false;
        self.preempted = false;
    }

    pub(super) fn finish_op(&mut self, result: Result<(), OperationError>) {
        if let Some(op) = self.op.take() {
            if let Err(e) = &result {
                tracing::warn!(sysid = self.cfg.sysid, op = ?op.op, error = %e, "operation failed");
            }
            self.events.push_back(SessionEvent::OperationFinished { op: op.op, result });
        }
    }

    pub(super) fn on_op_command(
        &mut self,
        cmd: MavCmd,
        outcome: CommandOutcome,
        reason: Option<String>,
        at_s: f64,
        attempts: u32,
    ) {
        let Some(op) = self.op.clone() else { return };
        let refused = !matches!(outcome, CommandOutcome::Accepted);
        match (op.launch, cmd) {
            (Some(LaunchStage::Arm { .. }), MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) => {
                if refused {
                    // ArduPilot refuses arming until its EKF is ready: retry.
                    if let Some(o) = &mut self.op {
                        // Retry a period after the refusal, not after its reason arrived.
                        o.launch = Some(LaunchStage::Arm { retry_s: Some(at_s + self.cfg.arm_retry_s) });
                        if reason.is_some() {
                            o.last_reason = reason;
                        }
                    }
                } else {
                    // Its own word that it armed: heartbeats (1 Hz) may be
                    // lost for seconds on a bad radio, and a launch that
                    // still thought it disarmed re-armed a climbing copter
                    // and took its refused second NAV_TAKEOFF for a failure.
                    self.vehicle.armed = true;
                    if self.vehicle.autopilot != Some(Autopilot::Px4) {
                        // Take off at once: ArduPilot disarms if no takeoff follows soon.
                        self.send_takeoff(op.alt_m);
                    }
                }
            }
            // A lost ack is not a refusal: the climb decides (Climb stage timeout).
            // Nor is a refusal of a retry while armed: the first attempt may
            // have been accepted (its ack lost) and the copter, already
            // spooling up, refuses the second as "already flying".
            // A Cancelled one was replaced by our own newer NAV_TAKEOFF.
            (_, MavCmd::MAV_CMD_NAV_TAKEOFF)
                if refused
                    && !matches!(outcome, CommandOutcome::TimedOut | CommandOutcome::Cancelled)
                    && !self.vehicle.flying
                    && !(attempts > 1 && self.vehicle.armed) =>
            {
                let why = reason.or(op.last_reason).unwrap_or_else(|| format!("{outcome:?}"));
                self.finish_op(Err(OperationError::TakeoffRefused(why)));
            }
            // Every attempt unanswered (a lossy link), which is no refusal:
            // asked again while the operation has time; its own wait decides.
            (_, MavCmd::MAV_CMD_DO_SET_MODE)
                if outcome == CommandOutcome::TimedOut && at_s < self.mode_deadline_s(&op) =>
            {
                if let Some(m) = op.want_mode {
                    self.request_mode(at_s, m);
                }
            }
            (_, MavCmd::MAV_CMD_DO_SET_MODE) if refused => {
                let why = reason.or(op.last_reason).unwrap_or_else(|| format!("{outcome:?}"));
                self.requested_mode = None;
                if op.launch == Some(LaunchStage::SetOffboard) && outcome != CommandOutcome::TimedOut {
                    // PX4 refuses OFFBOARD until the stream is fresh: stream longer, retry.
                    if let Some(o) = &mut self.op {
                        o.launch = Some(LaunchStage::PreStream { since_s: None });
                        o.last_reason = Some(why);
                    }
                } else {
                    self.finish_op(Err(OperationError::ModeRefused(why)));
                }
            }
            (_, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) if op.op == Operation::Disarm && refused => {
                let why = reason.or(op.last_reason).unwrap_or_else(|| format!("{outcome:?}"));
                self.finish_op(Err(OperationError::DisarmRefused(why)));
            }
            _ => {}
        }
    }

    /// Until when an operation's mode may still be asked for: its stage's
    /// own wait for the mode, from the operation's start.
    fn mode_deadline_s(&self, op: &OpState) -> f64 {
        let wait = match op.launch {
            _ if op.take_over => take_over_wait_s(&self.cfg),
            Some(LaunchStage::SetOffboard) => self.cfg.arm_give_up_s,
            _ => mode_wait_s(&self.cfg),
        };
        op.started_s + wait
    }

    pub(super) fn send_takeoff(&mut self, alt_m: f64) {
        let now_s = self.last_now_s;
        if let Some(o) = &mut self.op {
            o.launch = Some(LaunchStage::Climb { since_s: now_s });
        }
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, alt_m as f32],
            CmdPurpose::Op,
        );
    }

    pub(super) fn progress_op(&mut self, now_s: f64, op: OpState, height: Option<f64>) {
        let confirmed = |want: Option<u32>| want.is_some() && self.vehicle.custom_mode == want;
        match op.launch {
            Some(LaunchStage::SetGuided | LaunchStage::SetOffboard) if op.take_over => {
                if confirmed(op.want_mode) {
                    self.finish_op(Ok(()));
                } else if now_s - op.started_s > take_over_wait_s(&self.cfg) {
                    let why = op.last_reason.unwrap_or_else(|| "mode not confirmed by HEARTBEAT".into());
                    let mode = self.mode_name(self.vehicle.stack().guided_mode());
                    self.finish_op(Err(OperationError::NotEntered { mode, why }));
                }
            }
            Some(LaunchStage::SetGuided) => {
                if confirmed(op.want_mode) {
                    self.set_launch_stage(LaunchStage::Arm { retry_s: None });
                    self.send_arm(now_s);
                } else if now_s - op.started_s > mode_wait_s(&self.cfg) {
                    let why = op.last_reason.unwrap_or_else(|| "mode not confirmed by HEARTBEAT".into());
                    self.finish_op(Err(OperationError::NotEntered { mode: "GUIDED".into(), why }));
                }
            }
            Some(LaunchStage::PreStream { since_s }) => {
                let since_s = since_s.unwrap_or_else(|| {
                    // OFFBOARD was refused: the stream's clock starts again now.
                    self.set_launch_stage(LaunchStage::PreStream { since_s: Some(now_s) });
                    now_s
                });
                if self.stream.target_local.is_none() {
                    self.stream.target_local = self.vehicle.local.map(|f| f.pos);
                }
                if now_s - since_s >= self.cfg.px4_prestream_s && self.stream.target_local.is_some() {
                    self.set_launch_stage(LaunchStage::SetOffboard);
                    self.request_mode(now_s, px4::OFFBOARD);
                    if let Some(o) = &mut self.op {
                        o.want_mode = Some(px4::OFFBOARD);
                    }
                }
                if now_s - op.started_s > self.cfg.arm_give_up_s {
                    let why = op.last_reason.unwrap_or_else(|| "no position estimate".into());
                    self.finish_op(Err(OperationError::NotEntered { mode: "OFFBOARD".into(), why }));
                }
            }
            Some(LaunchStage::SetOffboard) => {
                if confirmed(op.want_mode) {
                    self.set_launch_stage(LaunchStage::Arm { retry_s: None });
                    self.send_arm(now_s);
                }
            }
            Some(LaunchStage::Arm { retry_s }) => {
                if self.vehicle.armed && self.vehicle.flying {
                    // Already in the air (a rejoin): the mode change was all it took.
                    self.finish_op(Ok(()));
                } else if self.vehicle.armed {
                    if self.vehicle.autopilot == Some(Autopilot::Px4) {
                        let ground = self.stream.target_local.or(self.vehicle.local.map(|f| f.pos));
                        if let Some(g) = ground {
                            self.vehicle.ground_z.get_or_insert(g.z);
                            self.stream.target_local = Some(Vec3::new(g.x, g.y, g.z - op.alt_m));
                        }
                        self.set_launch_stage(LaunchStage::Climb { since_s: now_s });
                    } else if !self.commands.in_flight(MavCmd::MAV_CMD_NAV_TAKEOFF) {
                        self.send_takeoff(op.alt_m);
                    }
                } else if now_s - op.started_s > self.cfg.arm_give_up_s {
                    let why = op.last_reason.unwrap_or_else(|| "no reason given".into());
                    self.finish_op(Err(OperationError::ArmingRefused(why)));
                } else if let Some(t) = retry_s {
                    if now_s >= t {
                        self.set_launch_stage(LaunchStage::Arm { retry_s: None });
                        self.send_arm(now_s);
                    }
                }
            }
            Some(LaunchStage::Climb { since_s }) => self.progress_climb(now_s, op, since_s, height),
            None => self.progress_mode_op(now_s, op),
        }
    }

    /// The climb of a launch: done near the altitude, armed again if the
    /// vehicle disarmed before climbing (while the launch has time), failed
    /// otherwise or when it does not climb in time.
    pub(super) fn progress_climb(&mut self, now_s: f64, op: OpState, since_s: f64, height: Option<f64>) {
        if height.is_some_and(|h| reached_takeoff_altitude(h, op.alt_m)) && self.vehicle.armed {
            self.vehicle.flying = true;
            self.vehicle.has_flown = true;
            self.finish_op(Ok(()));
        } else if !self.vehicle.armed
            && now_s - since_s > 2.0
            && now_s - op.started_s < self.cfg.arm_give_up_s
        {
            // ArduCopter disarms itself when no takeoff follows the arming
            // soon enough (a NAV_TAKEOFF lost on a bad link): arm and take
            // off again while the launch has time left.
            tracing::info!(sysid = self.cfg.sysid, "disarmed before climbing: arming again");
            self.set_launch_stage(LaunchStage::Arm { retry_s: None });
            self.send_arm(now_s);
        } else if !self.vehicle.armed && now_s - since_s > 2.0 {
            let why = op.last_reason.unwrap_or_else(|| "disarmed before climbing".into());
            self.finish_op(Err(OperationError::TakeoffFailed(why)));
        } else if now_s - since_s > self.cfg.takeoff_timeout_s {
            self.finish_op(Err(OperationError::NoClimb {
                alt_m: op.alt_m,
                timeout_s: self.cfg.takeoff_timeout_s,
            }));
        }
    }

    /// A hold, land, RTL or disarm: done once the heartbeat shows it.
    pub(super) fn progress_mode_op(&mut self, now_s: f64, op: OpState) {
        match op.op {
            Operation::Hold | Operation::Land | Operation::Rtl => {
                if op.want_mode.is_some()
                    && self.vehicle.custom_mode == op.want_mode
                    && self.requested_mode.is_none()
                {
                    // Hold is done once in the mode; land and RTL once disarmed.
                    if op.op == Operation::Hold || !self.vehicle.armed {
                        self.finish_op(Ok(()));
                    }
                } else if self.requested_mode.is_some_and(|(_, t)| now_s - t > mode_wait_s(&self.cfg)) {
                    self.requested_mode = None;
                    let why = op.last_reason.unwrap_or_else(|| "mode not confirmed by HEARTBEAT".into());
                    self.finish_op(Err(OperationError::NotEntered { mode: format!("{:?}", op.op), why }));
                }
            }
            Operation::Disarm => {
                if !self.vehicle.armed {
                    self.finish_op(Ok(()));
                } else if now_s - op.started_s > mode_wait_s(&self.cfg) {
                    self.finish_op(Err(OperationError::StillArmed));
                }
            }
            Operation::Launch => {}
        }
    }

    pub(super) fn set_launch_stage(&mut self, stage: LaunchStage) {
        if let Some(o) = &mut self.op {
            o.launch = Some(stage);
        }
    }

    pub(super) fn send_arm(&mut self, now_s: f64) {
        if !self.vehicle.armed {
            self.vehicle.ground_z = self.vehicle.local.map(|f| f.pos.z);
        }
        self.send_command(
            now_s,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            CmdPurpose::Op,
        );
    }

    pub(super) fn px4_launch_streaming(&self) -> bool {
        self.vehicle.autopilot == Some(Autopilot::Px4)
            && !self.stream.caller_streams
            && self.stream.target_local.is_some()
            && self.armed_or_launching()
    }

    pub(super) fn armed_or_launching(&self) -> bool {
        self.op.as_ref().is_some_and(|o| o.op == Operation::Launch)
            || (self.vehicle.armed && self.vehicle.flying && !self.preempted)
    }

    pub(super) fn stream_launch_setpoint(&mut self, now_s: f64) {
        if let Some(t) = self.stream.target_local {
            let msg =
                build_setpoint_local(self.cfg.sysid, self.vehicle.compid, now_s, LocalTarget::Position(t));
            if let Ok(msg) = msg {
                self.queue(now_s, &msg);
                self.stream.last_s = Some(now_s);
            }
        }
    }

    /// When the operation in progress next needs a step by the clock alone
    /// (a frame may move it sooner): a stage's timeout or retry, PX4's
    /// pre-stream, a mode or disarm confirmation running out. `last_now_s`
    /// when the step is due at once (a stage waiting to start its clock).
    pub(super) fn op_timeout(&self) -> Option<f64> {
        let op = self.op.as_ref()?;
        let cfg = &self.cfg;
        let now = Some(self.last_now_s);
        let armed = self.vehicle.armed;
        let confirmed = op.want_mode.is_some() && self.vehicle.custom_mode == op.want_mode;
        let give_up = first_time(op.started_s, cfg.arm_give_up_s, true);
        match op.launch {
            Some(LaunchStage::SetGuided | LaunchStage::SetOffboard) if op.take_over && confirmed => now,
            Some(LaunchStage::SetGuided | LaunchStage::SetOffboard) if op.take_over => {
                first_time(op.started_s, take_over_wait_s(cfg), true)
            }
            Some(LaunchStage::SetGuided) if confirmed => now,
            Some(LaunchStage::SetGuided) => first_time(op.started_s, mode_wait_s(cfg), true),
            Some(LaunchStage::PreStream { since_s: None }) => now,
            Some(LaunchStage::PreStream { since_s: Some(since) }) => {
                let has_target = self.stream.target_local.is_some() || self.vehicle.local.is_some();
                let offboard = if has_target { first_time(since, cfg.px4_prestream_s, false) } else { None };
                earliest([offboard, give_up])
            }
            // OFFBOARD is confirmed by HEARTBEAT, or refused through its command.
            Some(LaunchStage::SetOffboard) => confirmed.then_some(self.last_now_s),
            Some(LaunchStage::Arm { .. }) if armed => {
                let px4_or_flying = self.vehicle.flying || self.vehicle.autopilot == Some(Autopilot::Px4);
                // An ArduPilot takeoff in flight: its command's timer decides.
                (px4_or_flying || !self.commands.in_flight(MavCmd::MAV_CMD_NAV_TAKEOFF))
                    .then_some(self.last_now_s)
            }
            Some(LaunchStage::Arm { retry_s }) => earliest([give_up, retry_s]),
            Some(LaunchStage::Climb { .. })
                if armed
                    && self.vehicle.height_m().is_some_and(|h| reached_takeoff_altitude(h, op.alt_m)) =>
            {
                now
            }
            Some(LaunchStage::Climb { since_s }) => {
                let disarmed = if armed { None } else { first_time(since_s, 2.0, true) };
                earliest([disarmed, first_time(since_s, cfg.takeoff_timeout_s, true)])
            }
            None => match op.op {
                Operation::Hold | Operation::Land | Operation::Rtl => {
                    if confirmed && self.requested_mode.is_none() {
                        // Hold is done once in the mode; land and RTL once disarmed.
                        (op.op == Operation::Hold || !armed).then_some(self.last_now_s)
                    } else {
                        self.requested_mode.and_then(|(_, t)| first_time(t, mode_wait_s(cfg), true))
                    }
                }
                Operation::Disarm if armed => first_time(op.started_s, mode_wait_s(cfg), true),
                Operation::Disarm => now,
                Operation::Launch => None,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use mavlink::dialects::ardupilotmega::{MavMessage, MavResult};

    use super::super::tests::{ack, discovered, heartbeat, local, walk};
    use super::*;
    use crate::link::codec::Decoder;
    use crate::link::session::Lifecycle;

    #[test]
    fn takeoff_altitude_allows_what_autopilots_settle_at() {
        // The real PX4 SIH that stalled a mission: 9.4 m of 10 m.
        assert!(reached_takeoff_altitude(9.4, 10.0));
        assert!(reached_takeoff_altitude(9.0, 10.0));
        assert!(!reached_takeoff_altitude(8.9, 10.0));
        // 10 % above 10 m: 27 m of 30 m is done, 26.9 m is not.
        assert!(reached_takeoff_altitude(27.0, 30.0));
        assert!(!reached_takeoff_altitude(26.9, 30.0));
        // Near the ground nothing counts as a takeoff.
        assert!(!reached_takeoff_altitude(0.3, 10.0));
    }

    #[test]
    fn a_refused_offboard_streams_again_from_the_next_step() {
        let mut s = discovered(true);
        s.launch(0.0, 10.0).expect("heard");
        s.poll(1.0);
        assert_eq!(s.op.as_ref().and_then(|o| o.launch), Some(LaunchStage::SetOffboard));
        s.handle_message(1.1, 1, &ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_DENIED));
        let grace = first_time(1.1, s.cfg.refusal_reason_grace_s, false).expect("finite");
        for _ in 0..10 {
            if s.op.as_ref().and_then(|o| o.launch) != Some(LaunchStage::SetOffboard) {
                break;
            }
            walk(&mut s, 1);
        }
        // Refused: the pre-stream's clock starts again at the refusal's end (no NaN "not started").
        assert_eq!(
            s.op.as_ref().and_then(|o| o.launch),
            Some(LaunchStage::PreStream { since_s: Some(grace) })
        );
        let again = first_time(grace, s.cfg.px4_prestream_s, false);
        let times = walk(&mut s, 14);
        assert!(again.is_some_and(|t| times.contains(&t)), "OFFBOARD asked again at {again:?}: {times:?}");
        assert_eq!(s.op.as_ref().and_then(|o| o.launch), Some(LaunchStage::SetOffboard));
    }

    #[test]
    fn a_mode_request_unanswered_on_every_attempt_is_asked_again_while_the_launch_has_time() {
        let mut s = discovered(false);
        s.launch(0.0, 10.0).expect("heard");
        let mut t = 0.0;
        let (mut asked, mut failed) = (0, false);
        while t < 7.0 {
            t += 0.1;
            // Its heartbeats arrive (still STABILIZE); every DO_SET_MODE is lost.
            s.handle_message(t, 1, &heartbeat(false, copter::STABILIZE, false));
            s.poll(t);
            asked += s
                .drain_transmit()
                .iter()
                .flat_map(|d| Decoder::new().decode(d))
                .filter(|f| {
                    matches!(&f.message, MavMessage::COMMAND_LONG(c) if c.command == MavCmd::MAV_CMD_DO_SET_MODE)
                })
                .count();
            failed |=
                s.drain_events().into_iter().any(|e| matches!(e, SessionEvent::OperationFinished { .. }));
        }
        assert!(!failed, "the launch ended while it had time for its mode");
        assert!(asked > s.cfg.command_attempts as usize, "asked again after its attempts: {asked}");
        s.handle_message(t, 1, &heartbeat(false, copter::GUIDED, false));
        s.poll(t);
        assert_eq!(s.op.as_ref().and_then(|o| o.launch), Some(LaunchStage::Arm { retry_s: None }));
    }

    #[test]
    fn an_arm_acked_but_no_armed_heartbeat_heard_is_armed_and_its_refused_takeoff_retry_no_failure() {
        let mut s = discovered(false);
        s.handle_message(0.0, 1, &heartbeat(false, copter::GUIDED, false));
        s.launch(0.0, 10.0).expect("heard");
        s.poll(0.0);
        // The arm is acked; every heartbeat after it is lost (a bad radio).
        s.handle_message(0.1, 1, &ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED));
        assert_eq!(s.lifecycle(), Lifecycle::Armed, "its ack says it armed");
        s.drain_transmit();
        let mut t = 0.1;
        let mut z = 0.0;
        for _ in 0..80 {
            t += 0.05;
            if t > 3.2 {
                z -= 0.1; // it lifted off 3 s after the takeoff (spooling up)
            }
            s.handle_message(t, 1, &local(t, z));
            s.poll(t);
            if (1.2..1.25).contains(&t) {
                // The takeoff's ack was lost; the vehicle refuses the retry
                // because it is already spooling up.
                s.handle_message(t, 1, &ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_FAILED));
            }
        }
        let rearmed = s.drain_transmit().iter().any(|d| {
            Decoder::new().decode(d).iter().any(|f| {
                matches!(&f.message, MavMessage::COMMAND_LONG(c)
                    if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            })
        });
        assert!(!rearmed, "armed again though its ack said armed");
        let failed = s
            .drain_events()
            .into_iter()
            .any(|e| matches!(e, SessionEvent::OperationFinished { op: Operation::Launch, result: Err(_) }));
        assert!(!failed, "the launch failed");
        assert!(matches!(s.op.as_ref().and_then(|o| o.launch), Some(LaunchStage::Climb { .. })));
    }

    #[test]
    fn an_ardupilot_that_disarms_before_climbing_is_armed_again_just_after_two_seconds() {
        let mut s = discovered(false);
        s.handle_message(0.0, 1, &heartbeat(false, copter::GUIDED, false));
        s.launch(0.0, 10.0).expect("heard");
        s.poll(0.0);
        s.handle_message(0.1, 1, &heartbeat(false, copter::GUIDED, true));
        s.handle_message(0.1, 1, &ack(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED));
        let since = match s.op.as_ref().and_then(|o| o.launch) {
            Some(LaunchStage::Climb { since_s }) => since_s,
            other => panic!("climbing, not {other:?}"),
        };
        s.handle_message(0.2, 1, &ack(MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_ACCEPTED));
        s.handle_message(0.3, 1, &heartbeat(false, copter::GUIDED, false));
        s.handle_message(0.3, 1, &local(0.3, 0.0));
        // Disarmed: the climb's two seconds run from its start, strictly.
        let t = s.poll_timeout().expect("climb timer");
        assert_eq!(Some(t), first_time(since, 2.0, true));
        walk(&mut s, 1);
        assert_eq!(s.op.as_ref().and_then(|o| o.launch), Some(LaunchStage::Arm { retry_s: None }));
    }
}
