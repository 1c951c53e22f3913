//! The mission's phases: connecting, waiting for the start, taking off, flying, ending, shutdown.

use super::*;

/// Horizontal speed under which a vehicle holding at the end of a mission
/// counts as settled.
pub(super) const SETTLED_MPS: f64 = 0.3;

/// The longest the end of a mission waits for its holding vehicles to
/// settle (a real PX4 overshoots a stop by about 1.2 m and is back within
/// a few seconds; a vehicle that never settles must not keep the mission open).
pub(super) const END_SETTLE_MAX_S: f64 = 10.0;

impl Mission {
    /// True when the service may stop: the end action is done and the
    /// config asks to exit, the mission aborted, or shutdown is complete.
    pub fn finished(&self) -> bool {
        match self.phase {
            Phase::Done => self.cfg.mission.exit_when_done,
            Phase::Aborted => true,
            Phase::Shutdown { .. } => self.shutdown_complete(),
            _ => false,
        }
    }

    pub(super) fn shutdown_complete(&self) -> bool {
        self.vehicles.values().all(|v| !matches!(v.role(), Role::HoldMode { confirmed: None }))
    }

    /// Per-vehicle result of the shutdown hold: (sysid, confirmed, detail).
    pub fn shutdown_report(&self) -> Vec<(u8, bool, String)> {
        self.vehicles
            .values()
            .filter_map(|v| match v.role() {
                &Role::HoldMode { confirmed } => Some((
                    v.sysid,
                    confirmed == Some(true),
                    match confirmed {
                        Some(true) => "hold mode confirmed".to_string(),
                        Some(false) => "hold mode NOT confirmed".to_string(),
                        None => "hold mode requested, no confirmation yet".to_string(),
                    },
                )),
                _ => None,
            })
            .collect()
    }

    /// Starts the shutdown: every vehicle we control in the air is put in its
    /// hold mode (ArduPilot LOITER, PX4 AUTO.LOITER).
    pub fn begin_shutdown(&mut self, vehicles: &mut dyn Vehicles, now_s: f64) -> Vec<MissionEvent> {
        let mut out =
            vec![ev(now_s, K::Phase, None, "shutdown: putting every controlled vehicle in its hold mode")];
        if matches!(self.phase, Phase::Shutdown { .. }) {
            return out;
        }
        self.phase = Phase::Shutdown { since_s: now_s };
        for v in self.vehicles.values_mut() {
            // Vehicles already landing (LAND / RTL, the autopilot's own
            // descent) are left to it; everything else we fly is held, and so
            // is one we launched whose link came back (held out of the swarm
            // by the rejoin policy, it is still ours: leaving it armed on its
            // last setpoint left a real PX4 lost during its takeoff sinking in
            // POSCTL after the commander exited).
            let airborne = v.controlled_airborne()
                || matches!(v.role(), Role::Launching { .. })
                || (matches!(v.role(), Role::Recovered { .. }) && v.launched);
            let flying_state = v.state.as_ref().is_some_and(|s| s.armed);
            if airborne && flying_state {
                match vehicles.hold_mode(v.sysid, now_s) {
                    Ok(()) => v.go(Role::HoldMode { confirmed: None }),
                    Err(e) => {
                        out.push(ev(now_s, K::HoldFailed, Some(v.sysid), e.to_string()));
                        v.go(Role::HoldMode { confirmed: Some(false) });
                    }
                }
            }
        }
        out
    }

    /// Gives up waiting for shutdown confirmations (time limit reached).
    pub fn shutdown_timeout(&mut self) {
        for v in self.vehicles.values_mut() {
            if *v.role() == (Role::HoldMode { confirmed: None }) {
                v.go(Role::HoldMode { confirmed: Some(false) });
            }
        }
    }

    /// Moves the mission on from its phase, then admits late and rejoining
    /// vehicles once it flies.
    pub(super) fn advance_phase(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        match self.phase {
            Phase::Connecting { since_s } => self.advance_connecting(since_s, vehicles, now_s, out),
            Phase::WaitingStart => self.advance_waiting_start(now_s, out),
            Phase::TakingOff { since_s } => self.advance_taking_off(since_s, now_s, out),
            Phase::Flying => self.advance_flying(now_s, out),
            Phase::Ending => self.advance_ending(now_s, out),
            Phase::Done | Phase::Aborted | Phase::Shutdown { .. } => {}
        }
        if matches!(self.phase, Phase::Flying | Phase::Ending | Phase::Done) {
            self.launch_joining(vehicles, now_s, out);
            self.hand_joins_to_swarm(now_s, out);
        }
    }

    /// Connecting: on with every expected vehicle ready (or a quorum at the
    /// timeout) once the mission frame is known; aborted below the quorum;
    /// the missing ones named halfway.
    pub(super) fn advance_connecting(
        &mut self,
        since_s: f64,
        vehicles: &mut dyn Vehicles,
        now_s: f64,
        out: &mut TickOutput,
    ) {
        // Ready: on the ground, or taken over in the air by the operator's
        // join; one found in the air that is not ours is not expected.
        let ready: Vec<u8> = self
            .vehicles
            .values()
            .filter(|v| {
                !v.late
                    && (matches!(v.lifecycle(), Lifecycle::Ready) || matches!(v.role(), Role::Ready { .. }))
            })
            .map(|v| v.sysid)
            .collect();
        let expected = self.expected();
        let timed_out = now_s - since_s >= self.cfg.mission.connect_timeout_s;
        let quorum = self.cfg.quorum();
        if (expected > 0 && ready.len() == expected) || (timed_out && ready.len() >= quorum) {
            if ready.len() < expected {
                let missing = self.missing(&ready);
                out.events.push(ev(
                    now_s,
                    K::Quorum,
                    None,
                    format!("starting with {} of {expected}; missing: {missing}", ready.len()),
                ));
            }
            self.ensure_frame(vehicles, &ready, now_s, out);
            if self.frame.is_none() {
                return;
            }
            // WaitingStart moves on at once in auto mode.
            self.phase = Phase::WaitingStart;
            out.events.push(ev(now_s, K::Phase, None, "connected"));
        } else if timed_out {
            let missing = self.missing(&ready);
            out.events.push(ev(
                now_s,
                K::Aborted,
                None,
                format!(
                    "only {} of {expected} vehicles ready after {:.0} s (quorum {quorum}); missing: {missing}",
                    ready.len(),
                    self.cfg.mission.connect_timeout_s
                ),
            ));
            self.phase = Phase::Aborted;
        } else if !self.missing_reported && now_s - since_s > self.cfg.mission.connect_timeout_s / 2.0 {
            self.missing_reported = true;
            out.events.push(ev(
                now_s,
                K::Waiting,
                None,
                format!("still waiting for {}", self.missing(&ready)),
            ));
        }
    }

    /// The vehicles the mission waits for: on time, and ours (not found
    /// in the air uncontrolled).
    pub(super) fn expected(&self) -> usize {
        self.vehicles.values().filter(|v| !v.late && *v.role() != Role::Uncontrolled).count()
    }

    /// Waiting for start: on `start` (or at once in auto mode) the
    /// pre-flight check, the launch schedule, and taking off.
    pub(super) fn advance_waiting_start(&mut self, now_s: f64, out: &mut TickOutput) {
        if self.start_mode == StartMode::Auto || self.start_requested {
            // Each vehicle ends its fence upload itself, in seconds.
            let taking = self.taking_fence();
            if !taking.is_empty() {
                if !self.fence_wait_reported {
                    self.fence_wait_reported = true;
                    let detail = format!("waiting for {} to take the mission's fence", taking.join(", "));
                    out.events.push(ev(now_s, K::Waiting, None, detail));
                }
                return;
            }
            if !self.preflight_all(now_s, out) {
                self.phase = Phase::Aborted;
                return;
            }
            self.schedule_launches(now_s);
            self.phase = Phase::TakingOff { since_s: now_s };
            out.events.push(ev(now_s, K::Phase, None, "taking off"));
        }
    }

    /// Taking off: once no launch is pending (or at the timeout) the groups
    /// form and the swarm flies, or the mission aborts below the quorum.
    pub(super) fn advance_taking_off(&mut self, since_s: f64, now_s: f64, out: &mut TickOutput) {
        let pending = self
            .vehicles
            .values()
            .any(|v| matches!(v.role(), Role::Launching { .. } | Role::LaunchAt { .. }));
        let timed_out = now_s - since_s > self.cfg.mission.takeoff_timeout_s;
        if !pending || timed_out {
            let ready: Vec<u8> = self
                .vehicles
                .values()
                .filter(|v| matches!(v.role(), Role::Ready { .. }))
                .map(|v| v.sysid)
                .collect();
            if ready.len() < self.cfg.quorum().min(self.expected()) {
                out.events.push(ev(
                    now_s,
                    K::Aborted,
                    None,
                    format!("only {} vehicles airborne, below the quorum {}", ready.len(), self.cfg.quorum()),
                ));
                for v in self.vehicles.values_mut() {
                    if let Role::Ready { join } = *v.role() {
                        v.go(Role::Hold { pos: v.pos().unwrap_or_default(), by: HeldBy::Mission, join });
                    }
                }
                self.phase = Phase::Aborted;
                return;
            }
            self.form_groups(now_s, out);
            self.phase = Phase::Flying;
            out.events.push(ev(now_s, K::Phase, None, "flying"));
        }
    }

    /// Flying: every group arrived starts the end action.
    pub(super) fn advance_flying(&mut self, now_s: f64, out: &mut TickOutput) {
        let any_active = self.vehicles.values().any(|v| *v.role() == Role::Swarm);
        if any_active && self.swarm.all_arrived() {
            out.events.push(ev(now_s, K::Arrived, None, "every group has arrived"));
            self.begin_end_action(now_s);
            self.phase = Phase::Ending;
        }
    }

    /// Ending: done once no vehicle is still climbing for RTL or descending.
    pub(super) fn advance_ending(&mut self, now_s: f64, out: &mut TickOutput) {
        // Told to hold as its group arrived, a vehicle is still braking:
        // done (and, with `exit_when_done`, handed to its hold mode, which
        // stops wherever it is) once each has settled on its hold point, or
        // after END_SETTLE_MAX_S.
        let settling = self.end_started_s.is_some_and(|t| now_s - t < END_SETTLE_MAX_S)
            && self.vehicles.values().any(|v| {
                matches!(v.role(), Role::Hold { by: HeldBy::Mission, .. })
                    && !v.stale
                    && v.vel().xy().norm() > SETTLED_MPS
            });
        let busy = settling
            || self.vehicles.values().any(|v| {
                matches!(v.role(), Role::RtlClimb { .. })
                    || matches!(v.role(), Role::Descending { .. }) && v.lifecycle() != Lifecycle::Landed
            });
        if !busy {
            self.phase = Phase::Done;
            out.events.push(ev(now_s, K::Phase, None, "mission done"));
        }
    }

    /// Late or rejoining vehicles: launched when ready (after the pre-flight
    /// check), a recovered one with a join pending under its next generation.
    pub(super) fn launch_joining(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        let flying = self.phase == Phase::Flying;
        for v in self.vehicles.values_mut() {
            if v.late && matches!(v.role(), Role::Idle { .. }) && v.lifecycle() == Lifecycle::Ready && flying
            {
                let formed = self.swarm.has_group(v.group);
                v.go(Role::Idle { join: Some(Join::named(formed.then_some(v.group))) });
            }
            if matches!(v.role(), Role::Idle { join: Some(_) }) && v.lifecycle() == Lifecycle::Ready {
                if fence_pending(v) && self.cfg.safety.vehicle_fence {
                    continue;
                }
                // A late vehicle is checked like the others before it is armed.
                let origin_configured = self.cfg.mission.origin.is_some();
                if let Some(frame) = &self.frame {
                    if let Err(why) = preflight(v, frame, origin_configured, &self.envelope) {
                        refuse(v, why, now_s, out);
                        continue;
                    }
                }
                let alt_m = cruise_alt_m(&self.groups, v.group);
                if !launch(v, vehicles, now_s, alt_m, true, out) {
                    v.go(Role::Idle { join: None });
                }
            }
            if let Role::Recovered { join: Some(join) } = *v.role() {
                vehicles.rejoin(v.sysid);
                v.id = v.id.next_generation();
                let generation = v.id.generation;
                let detail = format!("rejoining the swarm under controller generation {generation}");
                out.events.push(
                    ev(now_s, K::Rejoin, Some(v.sysid), detail)
                        .with(EventFacts { generation: Some(generation), ..Default::default() }),
                );
                v.go(Role::Ready { join: Some(join) });
            }
        }
    }

    /// Hands airborne vehicles with a pending join to the swarm.
    pub(super) fn hand_joins_to_swarm(&mut self, now_s: f64, out: &mut TickOutput) {
        let ids: Vec<u8> = self
            .vehicles
            .values()
            .filter(|v| matches!(v.role(), Role::Ready { join: Some(_) }) && !v.stale)
            .map(|v| v.sysid)
            .collect();
        for id in ids {
            let Some(v) = self.vehicles.get_mut(&id) else { continue };
            let uav = v.uav();
            let named = v.role().join().and_then(Join::group);
            // The join is made now, or not at all.
            v.go(Role::Ready { join: None });
            let pos = v.pos();
            // No group named: the nearest core (a fresh controller id has
            // no position in the controller yet to pick one itself).
            let g = named.or_else(|| {
                let p = pos?.xy();
                self.swarm
                    .snapshot()
                    .groups
                    .iter()
                    .min_by(|a, b| (a.core - p).norm().total_cmp(&(b.core - p).norm()))
                    .map(|g| g.id)
            });
            self.swarm.register(uav);
            let joined = self.join_swarm(uav, g);
            let Some(v) = self.vehicles.get_mut(&id) else { continue };
            match joined {
                Ok(gid) => {
                    v.go(Role::Swarm);
                    out.events.push(
                        ev(now_s, K::Join, Some(id), format!("joined group {gid}"))
                            .with(EventFacts { group: Some(gid), ..Default::default() }),
                    );
                    if self.phase != Phase::Flying {
                        self.phase = Phase::Flying;
                    }
                }
                Err(e) => out.events.push(ev(now_s, K::JoinFailed, Some(id), e.to_string())),
            }
        }
    }

    /// Staggered takeoff: vehicles whose launch points are within
    /// `shared_base_m` of an earlier one wait `takeoff_stagger_s` per
    /// vehicle ahead of them on that base.
    pub(super) fn schedule_launches(&mut self, now_s: f64) {
        let mut placed: Vec<Vec2> = Vec::new();
        let share = self.cfg.mission.shared_base_m;
        let stagger = self.cfg.mission.takeoff_stagger_s;
        for v in self.vehicles.values_mut() {
            if v.late
                || v.lifecycle() != Lifecycle::Ready
                || matches!(v.role(), Role::Refused { .. } | Role::Uncontrolled)
            {
                continue;
            }
            let p = v.pos().map(|p| p.xy()).unwrap_or_default();
            let ahead = placed.iter().filter(|q| (*q - p).norm() < share).count();
            placed.push(p);
            let alt_m = cruise_alt_m(&self.groups, v.group);
            v.go(Role::LaunchAt { t_s: now_s + ahead as f64 * stagger, alt_m });
        }
    }

    pub(super) fn form_groups(&mut self, now_s: f64, out: &mut TickOutput) {
        for g in &self.cfg.groups {
            let members: Vec<UavId> = self
                .vehicles
                .values()
                .filter(|v| v.group == g.id && matches!(v.role(), Role::Ready { .. }))
                .map(|v| v.uav())
                .collect();
            if members.is_empty() {
                continue;
            }
            // Its target now: another site may have given it a new one.
            let target = self.groups.get(&g.id).map_or(g.target, |r| r.target);
            match self.swarm.add_group_as(
                g.id,
                GroupSpec { members: members.clone(), target, cruise_alt_m: g.cruise_alt_m },
            ) {
                Ok(_) => {
                    out.events.push(ev(
                        now_s,
                        K::Group,
                        None,
                        format!("group {} formed with {members:?}", g.id),
                    ));
                }
                Err(e) => out.events.push(ev(now_s, K::GroupFailed, None, format!("group {}: {e}", g.id))),
            }
        }
        for v in self.vehicles.values_mut() {
            if matches!(v.role(), Role::Ready { .. }) && self.swarm.group_of(v.uav()).is_some() {
                v.go(Role::Swarm);
            }
        }
    }

    pub(super) fn begin_end_action(&mut self, now_s: f64) {
        self.end_started_s = Some(now_s);
        let stagger = self.cfg.mission.takeoff_stagger_s.max(0.5);
        let mut k = 0.0;
        for v in self.vehicles.values_mut() {
            if *v.role() != Role::Swarm {
                continue;
            }
            let pos = v.pos().unwrap_or_default();
            match self.cfg.mission.on_arrival {
                EndAction::Hold => v.go(Role::Hold { pos, by: HeldBy::Mission, join: None }),
                EndAction::Land => {
                    v.go(Role::Descending { rtl: false, t_s: now_s + k * stagger, sent: false });
                    k += 1.0;
                }
                EndAction::Rtl => {
                    let climb = Vec3::new(pos.x, pos.y, pos.z - k * self.cfg.mission.rtl_stagger_m);
                    v.go(Role::RtlClimb { pos: climb });
                    k += 1.0;
                }
            }
        }
    }
}
