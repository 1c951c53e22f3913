//! One control tick in the air: the swarm's setpoints through the envelope, holds and kills.

use super::*;

/// The operator's kill of `v`, due: the force-disarm to its session (tried
/// again next tick when it cannot be sent).
pub(super) fn send_kill(v: &mut Vehicle, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
    match vehicles.kill(v.sysid, now_s) {
        Ok(()) => {
            v.go(Role::Killed { sent: true, unsent_told: false });
            out.events.push(ev(now_s, K::Killed, Some(v.sysid), "force-disarm sent"));
        }
        Err(_) if *v.role() == (Role::Killed { sent: false, unsent_told: true }) => {}
        Err(e) => {
            v.go(Role::Killed { sent: false, unsent_told: true });
            out.events.push(ev(
                now_s,
                K::Killed,
                Some(v.sysid),
                format!("kill not sent: {e}; retried each tick"),
            ));
        }
    }
}

/// The setpoint `v`'s role asks for this tick, if any: the swarm's, a
/// hold, the climb to cruise, the RTL climb (its end starts the descent).
fn wanted_setpoint(
    v: &mut Vehicle,
    sp_by: &BTreeMap<UavId, Setpoint>,
    cruise_alt: f64,
    now_s: f64,
) -> Option<Setpoint> {
    let cur = v.pos();
    let uav_id = v.uav();
    let hold_at = |p: Vec3| Setpoint { id: uav_id, pos: p, vel: Vec3::zeros(), forces: Default::default() };
    match v.role().clone() {
        Role::Swarm => sp_by.get(&uav_id).copied().or_else(|| cur.map(hold_at)),
        Role::Hold { pos, .. } | Role::Released { pos } => Some(hold_at(pos)),
        Role::Ready { .. } => cur.map(|p| hold_at(Vec3::new(p.x, p.y, -cruise_alt.max(-p.z)))),
        Role::RtlClimb { pos } => {
            let reached = cur.is_some_and(|c| (c.z - pos.z).abs() < 1.0);
            if reached {
                v.go(Role::Descending { rtl: true, t_s: now_s, sent: false });
            }
            Some(hold_at(pos))
        }
        Role::Descending { sent: false, .. } => cur.map(hold_at),
        _ => None,
    }
}

/// A descent (LAND or RTL) whose time has come, asked of the link: true
/// when it was due (sent, or put off by `stagger_s` when it could not be).
fn descent_due(
    v: &mut Vehicle,
    vehicles: &mut dyn Vehicles,
    now_s: f64,
    stagger_s: f64,
    out: &mut TickOutput,
) -> bool {
    let Role::Descending { rtl, t_s, sent: false } = v.role().clone() else { return false };
    if now_s < t_s {
        return false;
    }
    let r = if rtl { vehicles.rtl(v.sysid, now_s) } else { vehicles.land(v.sysid, now_s) };
    match r {
        Ok(()) => {
            v.go(Role::Descending { rtl, t_s, sent: true });
            out.events.push(ev(now_s, if rtl { K::Rtl } else { K::Land }, Some(v.sysid), "requested"));
        }
        Err(e) => {
            out.events.push(ev(now_s, K::DescendFailed, Some(v.sysid), e.to_string()));
            v.go(Role::Descending { rtl, t_s: now_s + stagger_s, sent: false });
        }
    }
    true
}

impl Mission {
    /// The per-tick flight: launches due, the controller, the envelope, the
    /// hold setpoints, the descents.
    pub(super) fn fly(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        if matches!(self.phase, Phase::Shutdown { .. }) {
            return;
        }
        self.launches_due(vehicles, now_s, out);
        let (states, by_uav) = self.snapshot(now_s);
        let flying = matches!(self.phase, Phase::Flying | Phase::Ending | Phase::Done);
        let setpoints =
            if flying && !states.is_empty() { self.swarm.tick(&states, now_s) } else { Vec::new() };
        // What the controller did (stalls, fills, ...), recorded as the
        // offline simulator records it.
        out.swarm_events.extend(report::swarm_events(&mut self.swarm));
        if flying {
            self.report_breaches(&states, now_s, out);
        }
        let sp_by: BTreeMap<UavId, Setpoint> = setpoints.into_iter().map(|s| (s.id, s)).collect();
        let stagger = self.cfg.mission.takeoff_stagger_s.max(0.5);
        for v in self.vehicles.values_mut() {
            let cruise_alt = cruise_alt_m(&self.groups, v.group);
            let want = wanted_setpoint(v, &sp_by, cruise_alt, now_s);
            if matches!(v.role(), Role::Killed { sent: false, .. }) {
                send_kill(v, vehicles, now_s, out);
                continue;
            }
            if descent_due(v, vehicles, now_s, stagger, out) {
                continue;
            }
            let Some(sp) = want else { continue };
            let cur = v.pos();
            let (safe, fixes) = self.envelope.apply(&sp, cur.unwrap_or(sp.pos));
            if !fixes.is_empty() {
                self.corrections += 1;
                tracing::debug!(sysid = v.sysid, ?fixes, "safety envelope corrected a setpoint");
            }
            let target = if safe.vel.norm() > 0.0 {
                Target::PositionVelocity(safe.pos, safe.vel)
            } else {
                Target::Position(safe.pos)
            };
            if let Err(e) = vehicles.setpoint(v.sysid, now_s, target) {
                tracing::debug!(sysid = v.sysid, error = %e, "setpoint not sent");
            }
            v.last_sp = Some(safe);
        }
        if flying {
            out.record = Some(self.tick_record(now_s, &by_uav));
        }
    }

    /// The launches whose time has come.
    fn launches_due(&mut self, vehicles: &mut dyn Vehicles, now_s: f64, out: &mut TickOutput) {
        for v in self.vehicles.values_mut() {
            if let Role::LaunchAt { t_s, alt_m } = v.role().clone() {
                if now_s >= t_s && !launch(v, vehicles, now_s, alt_m, false, out) {
                    v.go(Role::Idle { join: None });
                }
            }
        }
    }

    /// One snapshot of every live vehicle in the mission frame, other
    /// sites' included (neighbours like ours, members of a shared group's
    /// core, never given a setpoint here), and the sysid of each of ours.
    fn snapshot(&self, now_s: f64) -> (Vec<UavState>, BTreeMap<UavId, u8>) {
        let mut states: Vec<UavState> = Vec::new();
        let mut by_uav: BTreeMap<UavId, u8> = BTreeMap::new();
        for v in self.vehicles.values() {
            if !v.occupies_air() {
                continue;
            }
            if let Some(p) = v.pos() {
                states.push(UavState { id: v.uav(), pos: p, vel: v.vel() });
                by_uav.insert(v.uav(), v.sysid);
            }
        }
        states.extend(self.remote_states(now_s));
        (states, by_uav)
    }

    /// Pairs closer than the minimum separation, as events and records.
    pub(super) fn report_breaches(&mut self, states: &[UavState], now_s: f64, out: &mut TickOutput) {
        for b in self.separation.check(states, now_s) {
            // Two of another site's vehicles: that site's to report.
            if RemoteId::is_remote(b.pair.0) && RemoteId::is_remote(b.pair.1) {
                continue;
            }
            // Named `site/sysid` with sites (strings), by sysid without
            // (numbers, as before).
            let (a, c) = if self.site.is_some() {
                (self.uav_name(b.pair.0), self.uav_name(b.pair.1))
            } else {
                (sysid_of(b.pair.0).to_string(), sysid_of(b.pair.1).to_string())
            };
            let detail = format!(
                "separation breach: UAVs {a} and {c} at {:.2} m (minimum {} m)",
                b.min_distance_m, self.cfg.safety.min_separation_m
            );
            out.events.push(ev(now_s, K::Breach, None, detail).with(EventFacts {
                pair: Some([a, c]),
                distance_m: Some(b.min_distance_m),
                ..Default::default()
            }));
        }
    }
}
