//! One vehicle as the mission sees it: its role, its last state, and the estimate it is flown on.

use super::*;

/// What the commander is doing with one vehicle, with what that role needs.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Role {
    /// Not flying for us (yet): on the ground, or not connected; `join`:
    /// launched this tick to join.
    Idle { join: Option<Join> },
    /// Launch requested; waiting for the vehicle's own height to reach
    /// `alt_m` (`reported`: the link already said the launch is done).
    Launching { alt_m: f64, reported: bool, join: Option<Join> },
    /// Launch scheduled for later (staggered takeoff).
    LaunchAt { t_s: f64, alt_m: f64 },
    /// Airborne, holding, waiting to be given to the swarm (`join`: to
    /// join it once its telemetry is fresh).
    Ready { join: Option<Join> },
    /// Flying in the swarm.
    Swarm,
    /// Holding at a point, held `by` the operator or by the mission
    /// (`join`: the group it rejoins once flown on).
    Hold { pos: Vec3, by: HeldBy, join: Option<Join> },
    /// Lost link: failed for the swarm.
    Lost,
    /// Link back; waits for the rejoin policy or an operator's join
    /// (`join`: it was given).
    Recovered { join: Option<Join> },
    /// Someone else took it; never switched back.
    Preempted,
    /// Operator released it: it holds under our setpoints, out of the swarm.
    Released { pos: Vec3 },
    /// Climbing to its staggered RTL altitude, then RTL.
    RtlClimb { pos: Vec3 },
    /// Landing or RTL requested (at or after `t_s`); mode confirmed later.
    Descending { rtl: bool, t_s: f64, sent: bool },
    /// Hold mode requested on shutdown.
    HoldMode { confirmed: Option<bool> },
    /// Down and disarmed.
    Landed,
    /// Failed its pre-flight check (`why`, for the operator): never armed
    /// in this mission.
    Refused { why: String },
    /// Found armed before we ever launched it (e.g. flying on its own
    /// failsafe after a commander crash, or by a pilot): not ours. Never
    /// armed, launched, switched or held by us; an obstacle while armed.
    Uncontrolled,
    /// Its own estimator reported its horizontal position bad (a GPS loss):
    /// out of the swarm and never steered again (its autopilot's failsafe
    /// has it); an obstacle standing at its last good position while armed.
    EstimateLost,
    /// The operator's kill: out of the swarm, force-disarmed (`sent`: the
    /// command is out; `unsent_told`: that it could not be handed to the
    /// link was said once, and it is retried each tick without repeating
    /// it), never commanded again; an obstacle until it reports itself on
    /// the ground.
    Killed { sent: bool, unsent_told: bool },
    /// An uncontrolled vehicle the operator told us to take (`join`): we
    /// switch it to GUIDED / OFFBOARD where it is (`asked`: the link was
    /// asked to), never arming or launching it; then it joins `join`.
    TakingOver { asked: bool, join: Option<Join> },
}

/// A join a vehicle waits to make (once airborne, with fresh telemetry):
/// into a named group, or the nearest core.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Join {
    /// The group nearest to it when it joins.
    Nearest,
    /// This group.
    Group(GroupId),
}

impl Join {
    /// The join an operator's `join` or the mission file names: a group,
    /// or the nearest when none.
    pub(super) fn named(group: Option<GroupId>) -> Self {
        group.map_or(Join::Nearest, Join::Group)
    }

    /// The group named, if one.
    pub(super) fn group(self) -> Option<GroupId> {
        match self {
            Join::Nearest => None,
            Join::Group(g) => Some(g),
        }
    }
}

/// Who holds a vehicle, which decides what flies it on again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum HeldBy {
    /// The operator's `hold`: only the operator flies it on (`resume`,
    /// `join`, `dispatch`).
    Operator,
    /// The mission: stale telemetry, its group's arrival, a launch below
    /// the quorum. Fresh telemetry or its group's new target flies it on.
    Mission,
}

impl Role {
    /// Not ours to command: killed, taken by someone else, found flying
    /// on its own, its estimate gone, or refused at pre-flight.
    pub(super) fn is_foreign(&self) -> bool {
        matches!(
            self,
            Role::Killed { .. }
                | Role::Preempted
                | Role::Uncontrolled
                | Role::EstimateLost
                | Role::Refused { .. }
        )
    }

    /// We command it: setpoints, a mode, a launch or a take-over.
    pub(super) fn commands(&self) -> bool {
        !self.is_foreign()
            && !matches!(self, Role::Idle { .. } | Role::Lost | Role::Recovered { .. } | Role::Landed)
    }

    /// The join it waits to make, in the roles that carry one.
    pub(super) fn join(&self) -> Option<Join> {
        match self {
            Role::Idle { join }
            | Role::Launching { join, .. }
            | Role::Ready { join }
            | Role::Hold { join, .. }
            | Role::Recovered { join }
            | Role::TakingOver { join, .. } => *join,
            _ => None,
        }
    }

    /// Its name in a refused transition.
    fn name(&self) -> &'static str {
        match self {
            Role::Idle { .. } => "idle",
            Role::Launching { .. } => "launching",
            Role::LaunchAt { .. } => "launch scheduled",
            Role::Ready { .. } => "ready",
            Role::Swarm => "in the swarm",
            Role::Hold { .. } => "holding",
            Role::Lost => "lost",
            Role::Recovered { .. } => "recovered",
            Role::Preempted => "preempted",
            Role::Released { .. } => "released",
            Role::RtlClimb { .. } => "climbing for RTL",
            Role::Descending { .. } => "descending",
            Role::HoldMode { .. } => "in its hold mode",
            Role::Landed => "landed",
            Role::Refused { .. } => "refused",
            Role::Uncontrolled => "uncontrolled",
            Role::EstimateLost => "estimate lost",
            Role::Killed { .. } => "killed",
            Role::TakingOver { .. } => "taking over",
        }
    }
}

/// A role change [`Vehicle::transition`] refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct TransitionRefused {
    pub(super) sysid: u8,
    pub(super) from: &'static str,
    pub(super) to: &'static str,
}

impl std::fmt::Display for TransitionRefused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "sysid {}: {} -> {} refused: not ours to command", self.sysid, self.from, self.to)
    }
}

/// A killed vehicle below this height above home is on the ground (no
/// longer an obstacle in the air), metres.
pub(super) const KILLED_DOWN_M: f64 = 1.0;

/// A position the vehicle's estimator vouched for, and when it was
/// measured (mission seconds).
#[derive(Debug, Clone, Copy)]
pub(super) struct GoodFix {
    pub(super) pos: [f64; 3],
    pub(super) at_s: f64,
}

#[derive(Debug, Clone)]
pub(super) struct Vehicle {
    /// Its sysid and controller generation (bumped when it rejoins after a failure).
    pub(super) id: ControllerId,
    pub(super) sysid: u8,
    pub(super) group: u32,
    pub(super) late: bool,
    /// What we do with it; changed only by [`Vehicle::transition`].
    role: Role,
    /// Stale telemetry: held, out of the core.
    pub(super) stale: bool,
    /// Last state snapshot.
    pub(super) state: Option<VehicleState>,
    /// Last setpoint sent (mission frame), for the state log.
    pub(super) last_sp: Option<Setpoint>,
    pub(super) expected_autopilot: Option<Autopilot>,
    /// How far the position estimate runs the last velocity, seconds
    /// (`[safety] stale_telemetry_s`: beyond it the vehicle is held).
    pub(super) dead_reckon_s: f64,
    /// How hard the estimate brakes after that, m/s^2 (`[controller]
    /// a_max_mps2`).
    pub(super) brake_mps2: f64,
    /// `[signing] setup_on_vehicle`: `Some(false)` once SETUP_SIGNING went
    /// out, `Some(true)` once its frames came signed with our key. A
    /// vehicle with `Some(false)` is not armed.
    pub(super) signing_confirmed: Option<bool>,
    /// A launch reported done below its altitude was announced once.
    pub(super) climb_wait_reported: bool,
    /// When its last launch was requested, mission seconds.
    pub(super) launch_s: f64,
    /// We asked it to launch at least once in this run.
    pub(super) launched: bool,
    /// Its last position while its estimator reported it good.
    pub(super) good_fix: Option<GoodFix>,
    /// Since when its estimator has reported its position bad.
    pub(super) estimate_bad_since: Option<f64>,
}

impl Vehicle {
    /// A vehicle of the mission file, not yet heard of.
    pub(super) fn new(
        sysid: u8,
        group: u32,
        late: bool,
        expected_autopilot: Option<Autopilot>,
        dead_reckon_s: f64,
        brake_mps2: f64,
    ) -> Self {
        Self {
            id: ControllerId::new(sysid, 0),
            sysid,
            group,
            late,
            role: Role::Idle { join: None },
            stale: false,
            state: None,
            last_sp: None,
            expected_autopilot,
            dead_reckon_s,
            brake_mps2,
            signing_confirmed: None,
            climb_wait_reported: false,
            launch_s: 0.0,
            launched: false,
            good_fix: None,
            estimate_bad_since: None,
        }
    }

    /// What we do with it now.
    pub(super) fn role(&self) -> &Role {
        &self.role
    }

    /// The one place its role changes. A vehicle not ours to command
    /// (killed, preempted, uncontrolled, its estimate lost, refused at
    /// pre-flight) is never put back in a role we command it in, but for
    /// the operator's take-over of an uncontrolled one (`join`).
    pub(super) fn transition(&mut self, to: Role) -> Result<(), TransitionRefused> {
        let taking_over = self.role == Role::Uncontrolled && matches!(to, Role::TakingOver { .. });
        if self.role.is_foreign() && to.commands() && !taking_over {
            return Err(TransitionRefused { sysid: self.sysid, from: self.role.name(), to: to.name() });
        }
        self.role = to;
        Ok(())
    }

    /// [`Self::transition`] where the mission's own logic asks it: a
    /// refusal is a defect of that logic, logged, and the role stays.
    pub(super) fn go(&mut self, to: Role) {
        if let Err(e) = self.transition(to) {
            tracing::error!(%e, "role change refused");
        }
    }

    /// Its battery's remaining charge, percent, when its autopilot
    /// estimates it.
    pub(super) fn battery_pct(&self) -> Option<f64> {
        self.state.as_ref()?.battery?.remaining_pct.map(f64::from)
    }

    /// Its id in the swarm now.
    pub(super) fn uav(&self) -> UavId {
        self.id.uav_id()
    }
    /// Telemetry age and the reported velocity, as the estimate uses them.
    pub(super) fn age_and_reported_vel(&self) -> (f64, Vec3) {
        let s = self.state.as_ref();
        let age = s.and_then(|s| s.telemetry_age_s).unwrap_or(0.0).max(0.0);
        let v = s.and_then(|s| s.velocity_mps).map(|p| Vec3::new(p[0], p[1], p[2])).unwrap_or_default();
        (age, v)
    }
    /// Where the vehicle is now, as best we know: the last report run
    /// forward by its velocity for the telemetry's age, up to
    /// `dead_reckon_s`. A frozen report with a live velocity would tell the
    /// others' brake it is moving away from a point it has long left (a
    /// lost datagram or a cut link); planning with the estimate keeps the
    /// separation on what the vehicle most likely does: fly on.
    pub(super) fn pos(&self) -> Option<Vec3> {
        let p = self.state.as_ref().and_then(|s| s.position_m).map(|p| Vec3::new(p[0], p[1], p[2]))?;
        let (age, v) = self.age_and_reported_vel();
        Some(dead_reckon(p, v, age, self.dead_reckon_s, self.brake_mps2).0)
    }
    /// The velocity of the estimate: the reported one, zero once the
    /// telemetry is older than `dead_reckon_s` (the estimate stops there).
    pub(super) fn vel(&self) -> Vec3 {
        let (age, v) = self.age_and_reported_vel();
        dead_reckon(Vec3::zeros(), v, age, self.dead_reckon_s, self.brake_mps2).1
    }
    /// Whether it is in the air beside the others, so the controller and
    /// the separation check must see it (ours or not).
    pub(super) fn occupies_air(&self) -> bool {
        matches!(self.role(), Role::Swarm | Role::Hold { .. } | Role::Ready { .. } | Role::Released { .. })
            || matches!(self.role(), Role::RtlClimb { .. } | Role::Descending { .. } | Role::Recovered { .. })
            || matches!(self.role(), Role::TakingOver { .. })
            // A lost vehicle still occupies the air at its last known
            // position: the others keep avoiding it (safety knows no groups).
            || *self.role() == Role::Lost
            // So does one a pilot took over, until it is seen disarmed on
            // the ground: it gets no setpoints from us, but it is in the air
            // beside its old group (and its estimate stops where its
            // telemetry does, as a lost one's).
            || (*self.role() == Role::Preempted && self.lifecycle() != Lifecycle::Landed)
            // And one found in the air that is not ours, or whose position
            // estimate failed, while armed.
            || (matches!(self.role(), Role::Uncontrolled | Role::EstimateLost)
                && self.state.as_ref().is_some_and(|s| s.armed))
            // A killed one falls: in the air until its height says down.
            || (matches!(self.role(), Role::Killed { .. })
                && !self.state.as_ref().and_then(|s| s.height_m).is_some_and(|h| h < KILLED_DOWN_M))
    }
    pub(super) fn lifecycle(&self) -> Lifecycle {
        self.state.as_ref().map(|s| s.lifecycle).unwrap_or(Lifecycle::Waiting)
    }
    /// Plans the vehicle standing at its last good fix (its estimate
    /// failed and its failsafe stops it): the snapshot's position is
    /// replaced by that fix, with no velocity.
    pub(super) fn plan_at_good_fix(&mut self, now_s: f64) {
        if let (Some(s), Some(g)) = (self.state.as_mut(), self.good_fix) {
            s.position_m = Some(g.pos);
            s.velocity_mps = Some([0.0; 3]);
            s.telemetry_age_s = Some(now_s - g.at_s);
        }
    }
    /// Where it holds if our setpoints stop now, and how fast it gets
    /// there: an ArduCopter flies its last position + velocity target
    /// forward for GUID_TIMEOUT, then holds where it had got to. `None`
    /// when it is not under our setpoints, or is a PX4 (it brakes where it
    /// is after COM_OF_LOSS_T) or of an autopilot not known yet.
    pub(super) fn hold_point(&self) -> Option<HoldPoint> {
        let autopilot = self.state.as_ref().and_then(|s| s.autopilot).or(self.expected_autopilot);
        if autopilot != Some(Autopilot::ArduPilot) || !self.controlled_airborne() {
            return None;
        }
        let sp = self.last_sp.as_ref()?;
        let at = sp.pos + sp.vel * ARDUPILOT_GUID_TIMEOUT_S;
        Some(HoldPoint {
            pos: [at.x, at.y, at.z],
            vel: [sp.vel.x, sp.vel.y, sp.vel.z],
            in_s: ARDUPILOT_GUID_TIMEOUT_S,
        })
    }
    /// Under our control and in the air: gets setpoints from us.
    pub(super) fn controlled_airborne(&self) -> bool {
        matches!(
            self.role(),
            Role::Ready { .. }
                | Role::Swarm
                | Role::Hold { .. }
                | Role::Released { .. }
                | Role::RtlClimb { .. }
        ) || matches!(self.role(), Role::Descending { sent: false, .. })
    }
}

/// The planning estimate of a vehicle last reported at `p` moving at `v`,
/// `age_s` ago: run forward by its velocity up to `horizon_s`, then braking
/// at `brake_mps2` to a stop (position, velocity). One rule for our own
/// vehicles (telemetry age) and for another site's (the age of its state
/// message). Why the brake: a vehicle at the end of ArduCopter's
/// GUID_TIMEOUT (or PX4's COM_OF_LOSS_T) cannot stand at once; planned
/// standing there, an orphaned built-in copter flying 2.4 m/s came 1.3-1.9 m
/// beyond it, and a neighbour passed it at 2.90 m (3 m the limit).
pub(super) fn dead_reckon(p: Vec3, v: Vec3, age_s: f64, horizon_s: f64, brake_mps2: f64) -> (Vec3, Vec3) {
    if age_s < horizon_s {
        return (p + v * age_s, v);
    }
    let at_horizon = p + v * horizon_s;
    let speed = v.norm();
    if speed <= 0.0 || brake_mps2 <= 0.0 {
        return (at_horizon, Vec3::zeros());
    }
    let dir = v / speed;
    let t = (age_s - horizon_s).min(speed / brake_mps2);
    let moved = speed * t - 0.5 * brake_mps2 * t * t;
    (at_horizon + dir * moved, dir * (speed - brake_mps2 * t).max(0.0))
}

/// The planning estimate of a vehicle whose owner said where it holds if
/// its setpoints stop (`hold`, reached at `hold_vel`), `age_s` after its
/// last report at `p` moving at `v`: until `horizon_s` (when it gets
/// there) that report run
/// forward and drawn linearly onto the hold point, which it reaches at the
/// horizon; then past it, coasting `lag_s` and braking at `brake_mps2`, and
/// back to it as fast, standing there after. Why: an ArduCopter whose
/// setpoints stop flies its last target forward, not its measured velocity
/// (a turning one's differ by 10 degrees or more), and when GUID_TIMEOUT
/// ends it comes back to where that target had got to. Planned where a
/// brake from its measured state ended, a silent site's orphan stood 1.0 m
/// from its plan and a neighbour passed it at 2.56-2.90 m (3 m the limit).
pub(super) fn dead_reckon_to_hold(
    (p, v): (Vec3, Vec3),
    age_s: f64,
    horizon_s: f64,
    (hold, hold_vel): (Vec3, Vec3),
    brake_mps2: f64,
    lag_s: f64,
) -> (Vec3, Vec3) {
    if age_s < horizon_s {
        let drift = (hold - (p + v * horizon_s)) / horizon_s;
        return (p + (v + drift) * age_s, v + drift);
    }
    let speed = hold_vel.norm();
    if speed <= 0.0 || brake_mps2 <= 0.0 {
        return (hold, Vec3::zeros());
    }
    let (x, x_dot) = overshoot(speed, age_s - horizon_s, brake_mps2, lag_s.max(0.0));
    let dir = hold_vel / speed;
    (hold + dir * x, dir * x_dot)
}

/// How far past its hold point a vehicle arriving at `speed` is `t_s` later
/// (and its speed along that line): it coasts `lag_s`, brakes at `a` to a
/// stop, then comes back at `a`, speeding up halfway and slowing the rest.
fn overshoot(speed: f64, t_s: f64, a: f64, lag_s: f64) -> (f64, f64) {
    if t_s < lag_s {
        return (speed * t_s, speed);
    }
    let braking_s = speed / a;
    let t = t_s - lag_s;
    if t < braking_s {
        return (speed * lag_s + speed * t - 0.5 * a * t * t, speed - a * t);
    }
    let far = speed * lag_s + speed * speed / (2.0 * a);
    let back_s = 2.0 * (far / a).sqrt();
    let t = t - braking_s;
    if t < back_s / 2.0 {
        (far - 0.5 * a * t * t, -a * t)
    } else if t < back_s {
        let left = back_s - t;
        (0.5 * a * left * left, -a * left)
    } else {
        (0.0, 0.0)
    }
}

/// ArduCopter's GUID_TIMEOUT default: how long it flies on a position +
/// velocity target (running it forward by its velocity) when no new one
/// comes, before it brakes.
pub(super) const ARDUPILOT_GUID_TIMEOUT_S: f64 = 3.0;

/// How long a vehicle's estimate is run forward from its last report. An
/// ArduCopter behind a cut link keeps flying its last target for
/// GUID_TIMEOUT, so its neighbours must plan it moving that long (planned
/// standing after `stale_telemetry_s`, a neighbour's brake closed on it:
/// 2.87 m against 3 m in a link-cut demo); PX4 holds `COM_OF_LOSS_T` (1 s)
/// after its setpoints stop. An unnamed autopilot is planned as the longer.
pub(super) fn dead_reckon_s(autopilot: Option<Autopilot>, stale_telemetry_s: f64) -> f64 {
    match autopilot {
        Some(Autopilot::Px4) => stale_telemetry_s,
        _ => stale_telemetry_s.max(ARDUPILOT_GUID_TIMEOUT_S),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle_in(role: Role) -> Vehicle {
        let mut v = Vehicle::new(4, 0, false, None, 1.5, 3.0);
        v.role = role;
        v
    }

    /// One of each role, with placeholder data.
    fn every_role() -> Vec<Role> {
        let pos = Vec3::new(1.0, 2.0, -10.0);
        vec![
            Role::Idle { join: None },
            Role::Launching { alt_m: 10.0, reported: false, join: None },
            Role::LaunchAt { t_s: 3.0, alt_m: 10.0 },
            Role::Ready { join: Some(Join::Nearest) },
            Role::Swarm,
            Role::Hold { pos, by: HeldBy::Operator, join: None },
            Role::Hold { pos, by: HeldBy::Mission, join: Some(Join::Group(2)) },
            Role::Lost,
            Role::Recovered { join: None },
            Role::Preempted,
            Role::Released { pos },
            Role::RtlClimb { pos },
            Role::Descending { rtl: true, t_s: 0.0, sent: false },
            Role::HoldMode { confirmed: None },
            Role::Landed,
            Role::Refused { why: "outside the fence".into() },
            Role::Uncontrolled,
            Role::EstimateLost,
            Role::Killed { sent: false, unsent_told: false },
            Role::TakingOver { asked: false, join: Some(Join::Group(0)) },
        ]
    }

    #[test]
    fn a_vehicle_not_ours_to_command_is_never_put_back_in_a_commanded_role() {
        let pos = Vec3::new(1.0, 2.0, -10.0);
        let killed = Role::Killed { sent: true, unsent_told: false };
        let refused = Role::Refused { why: "outside the fence".into() };
        let cases = [
            (killed.clone(), Role::Swarm, false),
            (killed.clone(), Role::HoldMode { confirmed: None }, false),
            (killed.clone(), Role::Landed, true),
            (Role::Preempted, Role::Hold { pos, by: HeldBy::Mission, join: None }, false),
            (Role::Preempted, Role::Lost, true),
            (Role::EstimateLost, Role::Released { pos }, false),
            (Role::EstimateLost, killed.clone(), true),
            (refused.clone(), Role::Launching { alt_m: 10.0, reported: false, join: None }, false),
            (Role::Uncontrolled, Role::Swarm, false),
            (Role::Uncontrolled, Role::TakingOver { asked: false, join: None }, true),
            (Role::Lost, Role::Recovered { join: None }, true),
            (Role::Recovered { join: Some(Join::Nearest) }, Role::Ready { join: Some(Join::Nearest) }, true),
            (Role::Swarm, killed.clone(), true),
            (Role::Hold { pos, by: HeldBy::Operator, join: None }, Role::Swarm, true),
        ];
        for (from, to, allowed) in cases {
            let mut v = vehicle_in(from.clone());
            let r = v.transition(to.clone());
            assert_eq!(r.is_ok(), allowed, "{from:?} -> {to:?}: {r:?}");
            assert_eq!(*v.role(), if allowed { to } else { from }, "a refusal leaves the role");
        }
        // Every pair: a refused change names the vehicle and leaves the role.
        for from in every_role() {
            for to in every_role() {
                let mut v = vehicle_in(from.clone());
                if let Err(e) = v.transition(to) {
                    assert!(e.to_string().contains("sysid 4"), "{e}");
                    assert_eq!(*v.role(), from);
                }
            }
        }
        let commanded: Vec<&str> = every_role().iter().filter(|r| r.commands()).map(Role::name).collect();
        assert_eq!(
            commanded,
            [
                "launching",
                "launch scheduled",
                "ready",
                "in the swarm",
                "holding",
                "holding",
                "released",
                "climbing for RTL",
                "descending",
                "in its hold mode",
                "taking over"
            ]
        );
    }
}
