//! The operator's commands, applied at the start of a tick.

use super::*;

pub(super) fn swarm_err(e: SwarmError) -> CommandError {
    match e {
        SwarmError::UnknownUav(u) => CommandError::unknown(format!("unknown UAV {}", uav_text(u))),
        SwarmError::UavFailed(u) => CommandError::conflict(format!("UAV {} is lost (failed)", uav_text(u))),
        SwarmError::UnknownGroup(g) => CommandError::unknown(format!("unknown group {g}")),
        SwarmError::Invalid(m) => CommandError::bad(m),
    }
}

/// The operator's commands on vehicles that apply only in some roles
/// (`join` decides per role itself, with the reason for each).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Verb {
    Release,
    Hold,
    Resume,
    Dispatch,
}

impl Verb {
    fn name(self) -> &'static str {
        match self {
            Verb::Release => "release",
            Verb::Hold => "hold",
            Verb::Resume => "resume",
            Verb::Dispatch => "dispatch",
        }
    }

    /// What the command applies to, when `v` is not one of them. Only a
    /// vehicle flying for us, its position known, can be held, released or
    /// dispatched under our setpoints: one not ours (uncontrolled,
    /// preempted), with its estimate gone, refused, lost, killed, on the
    /// ground or landing would be streamed a target it never held.
    fn refusal(self, v: &Vehicle) -> Option<&'static str> {
        let known = v.pos().is_some();
        let under_control = known
            && matches!(
                v.role(),
                Role::Swarm | Role::Hold { .. } | Role::Ready { .. } | Role::Released { .. }
            );
        let applies = match self {
            Verb::Release | Verb::Dispatch => under_control,
            // An RTL's climb or a descent not yet sent stops where it is.
            Verb::Hold => known && v.controlled_airborne(),
            // Flying in its group already: nothing to do.
            Verb::Resume => *v.role() == Role::Swarm || (matches!(v.role(), Role::Hold { .. }) && !v.stale),
        };
        (!applies).then_some(match self {
            Verb::Resume => "a vehicle held with fresh telemetry (or flying in its group)",
            _ => "a vehicle flying under our control",
        })
    }
}

impl Mission {
    /// The vehicles `sel` names that `verb` applies to: all or nothing (one
    /// it does not apply to refuses the command, named with its state), or
    /// with an empty selection every vehicle it applies to.
    pub(super) fn applicable(&self, sel: &Selection, verb: Verb) -> Result<Vec<u8>, CommandError> {
        if sel.uavs.is_empty() {
            return Ok(self
                .vehicles
                .values()
                .filter(|v| verb.refusal(v).is_none())
                .map(|v| v.sysid)
                .collect());
        }
        let ids = self.select(sel)?;
        for id in &ids {
            let Some(v) = self.vehicles.get(id) else { continue };
            if let Some(applies_to) = verb.refusal(v) {
                return Err(CommandError::conflict(format!(
                    "UAV {id} is {}: {} applies to {applies_to}",
                    self.state_name(v),
                    verb.name()
                )));
            }
        }
        Ok(ids)
    }

    /// The vehicles a selection names (all controlled ones when empty), or
    /// the error naming the unknown or lost one.
    pub(super) fn select(&self, sel: &Selection) -> Result<Vec<u8>, CommandError> {
        if sel.uavs.is_empty() {
            return Ok(self
                .vehicles
                .values()
                .filter(|v| v.controlled_airborne() || matches!(v.role(), Role::Hold { .. }))
                .map(|v| v.sysid)
                .collect());
        }
        let mut out = Vec::new();
        for &u in &sel.uavs {
            let id = u8::try_from(u).map_err(|_| CommandError::unknown(format!("unknown UAV {u}")))?;
            let v =
                self.vehicles.get(&id).ok_or_else(|| CommandError::unknown(format!("unknown UAV {u}")))?;
            match v.role() {
                Role::Lost => return Err(CommandError::conflict(format!("UAV {u} is lost (no link)"))),
                Role::Preempted => {
                    return Err(CommandError::conflict(format!(
                        "UAV {u} was preempted (mode changed by someone else)"
                    )))
                }
                _ => {}
            }
            out.push(id);
        }
        Ok(out)
    }

    pub(super) fn check_target(&self, t: [f64; 2]) -> Result<Vec2, CommandError> {
        let p = Vec2::new(t[0], t[1]);
        if !p.iter().all(|x| x.is_finite()) {
            return Err(CommandError::bad("target must be two finite numbers [north, east]"));
        }
        if !self.envelope.contains(p) {
            return Err(CommandError::bad(format!(
                "target [{}, {}] is outside the geofence (less its {} m margin)",
                t[0], t[1], self.cfg.safety.geofence_margin_m
            )));
        }
        if self.swarm.world().clearance(p, 10.0) < 0.0 {
            return Err(CommandError::bad(format!("target [{}, {}] is inside an obstacle", t[0], t[1])));
        }
        Ok(p)
    }

    pub(super) fn require_flying(&self) -> Result<(), CommandError> {
        match self.phase {
            Phase::Flying | Phase::Ending | Phase::Done => Ok(()),
            p => Err(CommandError::conflict(format!("the mission is {}, not flying", p.name()))),
        }
    }

    pub(super) fn apply_command(
        &mut self,
        cmd: &Command,
        now_s: f64,
        out: &mut TickOutput,
    ) -> Result<CommandReply, CommandError> {
        match cmd {
            Command::Start => match self.phase {
                Phase::Connecting { .. } | Phase::WaitingStart => {
                    self.start_requested = true;
                    Ok(CommandReply::Started { ok: true, phase: self.phase.name().into() })
                }
                p => Err(CommandError::conflict(format!("the mission has already started ({})", p.name()))),
            },
            Command::Dispatch { uavs, target, .. } => self.dispatch(uavs, *target),
            Command::SetTarget { group, target } => self.set_target(*group, *target),
            Command::Join { uavs, group, .. } => self.join(uavs, *group),
            Command::Release(sel) => {
                let ids = self.applicable(sel, Verb::Release)?;
                for id in &ids {
                    let v = self
                        .vehicles
                        .get_mut(id)
                        .ok_or_else(|| CommandError::unknown(format!("unknown UAV {id}")))?;
                    let _ = self.swarm.release(v.uav());
                    v.go(Role::Released { pos: v.pos().unwrap_or_default() });
                }
                Ok(CommandReply::Released { released: ids })
            }
            Command::Hold(sel) => {
                let ids = self.applicable(sel, Verb::Hold)?;
                for id in &ids {
                    let Some(v) = self.vehicles.get_mut(id) else { continue };
                    if let Some(pos) = v.pos() {
                        let join = v.role().join();
                        v.go(Role::Hold { pos, by: HeldBy::Operator, join });
                    }
                }
                Ok(CommandReply::Holding { holding: ids })
            }
            Command::Resume(sel) => self.resume(sel),
            Command::Land(sel) => self.descend(sel, false, now_s),
            Command::Rtl(sel) => self.descend(sel, true, now_s),
            Command::Kill { uavs, confirm, .. } => self.kill(uavs, confirm, now_s, out),
        }
    }

    /// `kill`: each named vehicle, armed and in reach, out of the swarm (its
    /// group reconfigures) and force-disarmed on this tick's flight. All or
    /// nothing: one that cannot be killed refuses the whole command.
    pub(super) fn kill(
        &mut self,
        uavs: &[u32],
        confirm: &str,
        now_s: f64,
        out: &mut TickOutput,
    ) -> Result<CommandReply, CommandError> {
        Command::check_kill(uavs, confirm)?;
        let mut ids = Vec::new();
        for &u in uavs {
            let id = u8::try_from(u).map_err(|_| CommandError::unknown(format!("unknown UAV {u}")))?;
            let v =
                self.vehicles.get(&id).ok_or_else(|| CommandError::unknown(format!("unknown UAV {u}")))?;
            let armed = v.state.as_ref().is_some_and(|s| s.armed);
            match v.role() {
                Role::Lost => {
                    return Err(CommandError::conflict(format!(
                        "UAV {u} is lost (no link): a kill cannot reach it"
                    )))
                }
                Role::Killed { .. } => {
                    return Err(CommandError::conflict(format!("UAV {u} is killed already")))
                }
                _ if !armed => {
                    return Err(CommandError::conflict(format!("UAV {u} is not armed: nothing to kill")))
                }
                _ => ids.push(id),
            }
        }
        for id in &ids {
            let Some(v) = self.vehicles.get_mut(id) else { continue };
            // The controller refuses ids it never knew (one never launched).
            let failed = self.swarm.fail(v.uav()).is_ok();
            v.go(Role::Killed { sent: false, unsent_told: false });
            out.events.push(
                ev(now_s, K::Killed, Some(*id), "kill: force-disarm requested by the operator")
                    .with(EventFacts { failed, ..Default::default() }),
            );
        }
        Ok(CommandReply::Killed { killed: ids })
    }

    /// `dispatch`: the named vehicles, flying under control, leave their groups
    /// for `target` as a new group.
    pub(super) fn dispatch(&mut self, uavs: &[u32], target: [f64; 2]) -> Result<CommandReply, CommandError> {
        let t = self.check_target(target)?;
        let sel = Selection { uavs: uavs.to_vec(), site: None };
        // Unknown or lost ones first, then the mission's phase, then roles.
        self.select(&sel)?;
        self.require_flying()?;
        let ids = self.applicable(&sel, Verb::Dispatch)?;
        let uav_ids: Vec<UavId> = ids.iter().map(|id| self.vehicles[id].uav()).collect();
        let gid = self.mint_group_id()?;
        let gid = self.swarm.dispatch_as(gid, &uav_ids, t).map_err(swarm_err)?;
        let by = self.site.clone().unwrap_or_default();
        let cruise_alt_m =
            self.swarm.snapshot().groups.iter().find(|g| g.id == gid).map_or(10.0, |g| g.cruise_alt_m);
        self.groups.insert(gid, GroupTarget { target: t, version: 0, by, cruise_alt_m });
        for id in &ids {
            if let Some(v) = self.vehicles.get_mut(id) {
                v.go(Role::Swarm);
            }
        }
        if self.phase != Phase::Flying {
            self.phase = Phase::Flying;
        }
        Ok(CommandReply::Dispatched { group: gid, uavs: ids, target })
    }

    /// `join`: the named vehicles (re)join `group` (nearest when `None`):
    /// airborne ones at once, ready or recovered ones after their launch.
    pub(super) fn join(
        &mut self,
        uavs: &[u32],
        group: Option<GroupId>,
    ) -> Result<CommandReply, CommandError> {
        let ids = self.select(&Selection { uavs: uavs.to_vec(), site: None })?;
        // Taking an uncontrolled vehicle in the air is not bound to the
        // mission flying: a restarted commander finds every vehicle so.
        let all_uncontrolled =
            ids.iter().all(|id| self.vehicles.get(id).is_some_and(|v| *v.role() == Role::Uncontrolled));
        if !all_uncontrolled || matches!(self.phase, Phase::Aborted | Phase::Shutdown { .. }) {
            self.require_flying()?;
        }
        if let Some(g) = group {
            if !self.swarm.has_group(g) && !self.groups.contains_key(&g) {
                return Err(CommandError::unknown(format!("unknown group {g}")));
            }
        }
        for id in &ids {
            let v = self
                .vehicles
                .get_mut(id)
                .ok_or_else(|| CommandError::unknown(format!("unknown UAV {id}")))?;
            match v.role().clone() {
                // Already in: in its group, or (no group named) in one.
                Role::Swarm => {
                    let now = self.swarm.group_of(v.uav());
                    if let Some(g) = group.filter(|g| now.is_some_and(|n| n != *g)) {
                        return Err(CommandError::conflict(format!(
                            "UAV {id} flies in group {}: release it before it joins group {g}",
                            now.unwrap_or_default()
                        )));
                    }
                }
                Role::Idle { .. } if v.lifecycle() == Lifecycle::Ready => {
                    v.go(Role::Idle { join: Some(Join::named(group)) })
                }
                Role::Idle { .. } => {
                    return Err(CommandError::conflict(format!(
                        "UAV {id} is not ready to take off ({})",
                        lifecycle_name(v.lifecycle())
                    )))
                }
                Role::Recovered { .. } => v.go(Role::Recovered { join: Some(Join::named(group)) }),
                Role::Refused { ref why } => {
                    return Err(CommandError::conflict(format!(
                        "UAV {id} failed its pre-flight check: {why}"
                    )))
                }
                Role::Uncontrolled => {
                    let s = v.state.as_ref();
                    let h = s.and_then(|s| s.height_m);
                    if !s.is_some_and(|s| s.armed) || !h.is_some_and(|h| h > 1.0) {
                        let h = h.map_or("an unknown height".to_string(), |h| format!("{h:.1} m"));
                        let why = if s.is_some_and(|s| s.armed) { "on the ground" } else { "disarmed" };
                        return Err(CommandError::conflict(format!(
                            "UAV {id} is not flying ({why}, at {h}): taking control never arms or \
                             takes off"
                        )));
                    }
                    v.go(Role::TakingOver { asked: false, join: Some(Join::named(group)) });
                }
                Role::EstimateLost => {
                    return Err(CommandError::conflict(format!(
                        "UAV {id} lost its position estimate: its autopilot's failsafe has it"
                    )))
                }
                Role::Ready { .. } | Role::Hold { .. } | Role::Released { .. } => {
                    v.go(Role::Ready { join: Some(Join::named(group)) })
                }
                _ => return Err(CommandError::conflict(format!("UAV {id} cannot join now"))),
            }
        }
        Ok(CommandReply::Joining { uavs: ids, group })
    }

    /// `resume`: vehicles the operator held fly on (in the swarm if they are in a group).
    pub(super) fn resume(&mut self, sel: &Selection) -> Result<CommandReply, CommandError> {
        let ids = self.applicable(sel, Verb::Resume)?;
        for id in &ids {
            let Some(v) = self.vehicles.get_mut(id) else { continue };
            if let Role::Hold { join, .. } = *v.role() {
                v.go(if self.swarm.group_of(v.uav()).is_some() { Role::Swarm } else { Role::Ready { join } });
            }
        }
        if self.phase == Phase::Done || self.phase == Phase::Ending {
            self.phase = Phase::Flying;
        }
        Ok(CommandReply::Resumed { resumed: ids })
    }

    /// `land` / `rtl` (`rtl`): staggered, the selected vehicles leave the swarm;
    /// RTL climbs to a staggered altitude first.
    /// Takes vehicle `id` out of the swarm and down, the `k`-th of a batch:
    /// RTL, climbing first to an altitude staggered by `k`, or LAND,
    /// staggered by `k` in time.
    pub(super) fn send_down(&mut self, id: u8, rtl: bool, k: usize, now_s: f64) {
        let stagger = self.cfg.mission.takeoff_stagger_s.max(0.5);
        let Some(v) = self.vehicles.get_mut(&id) else { return };
        let _ = self.swarm.release(v.uav());
        let pos = v.pos().unwrap_or_default();
        v.go(if rtl {
            Role::RtlClimb { pos: Vec3::new(pos.x, pos.y, pos.z - k as f64 * self.cfg.mission.rtl_stagger_m) }
        } else {
            Role::Descending { rtl: false, t_s: now_s + k as f64 * stagger, sent: false }
        });
    }

    pub(super) fn descend(
        &mut self,
        sel: &Selection,
        rtl: bool,
        now_s: f64,
    ) -> Result<CommandReply, CommandError> {
        let ids = self.select(sel)?;
        for (k, id) in ids.iter().enumerate() {
            if self.vehicles.get(id).is_some_and(|v| v.controlled_airborne()) {
                self.send_down(*id, rtl, k, now_s);
            }
        }
        Ok(if rtl { CommandReply::Rtl { rtl: ids } } else { CommandReply::Landing { landing: ids } })
    }
}
