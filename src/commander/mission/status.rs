//! What the mission tells the API and the recorder: status and the state log's records.

use super::*;

pub(super) fn lifecycle_name(l: Lifecycle) -> &'static str {
    match l {
        Lifecycle::Waiting => "waiting",
        Lifecycle::Discovered => "discovered",
        Lifecycle::Configured => "configured",
        Lifecycle::Ready => "ready",
        Lifecycle::Armed => "armed",
        Lifecycle::Airborne => "airborne",
        Lifecycle::InSwarm => "in_swarm",
        Lifecycle::Holding => "holding",
        Lifecycle::Landing => "landing",
        Lifecycle::Landed => "landed",
        Lifecycle::Lost => "lost",
        Lifecycle::Recovered => "recovered",
        Lifecycle::Preempted => "preempted",
    }
}

pub(super) fn autopilot_name(a: Option<Autopilot>) -> &'static str {
    a.map_or("unknown", Autopilot::name)
}

impl Mission {
    pub(super) fn tick_record(&self, now_s: f64, live: &BTreeMap<UavId, u8>) -> TickRecord {
        let snap = self.swarm.snapshot();
        let mut uavs = Vec::new();
        for v in self.vehicles.values() {
            let Some(p) = v.pos() else { continue };
            if !live.contains_key(&v.uav()) && !matches!(v.role(), Role::Lost) {
                continue;
            }
            let st = UavState { id: v.sysid as UavId, pos: p, vel: v.vel() };
            let group = self.swarm.group_of(v.uav());
            let mut rec = UavRecord::new(&st, group, v.last_sp.as_ref());
            rec.battery_pct = v.state.as_ref().and_then(|s| s.battery?.remaining_pct);
            // A preempted vehicle is recorded (it is an obstacle) but is no
            // longer ours to bring to a target; nor is one taken out of its
            // group on its way down or released (battery, operator), unlike
            // a group landing or returning at the mission's end.
            let taken_out = group.is_none()
                && matches!(
                    v.role(),
                    Role::RtlClimb { .. } | Role::Descending { .. } | Role::Released { .. }
                );
            rec.live = !taken_out
                && !matches!(
                    v.role(),
                    Role::Lost
                        | Role::Preempted
                        | Role::Uncontrolled
                        | Role::EstimateLost
                        | Role::Killed { .. }
                );
            uavs.push(rec);
        }
        let groups = snap
            .groups
            .iter()
            .map(|g| GroupRecord {
                id: g.id,
                core: g.core,
                target: g.target,
                alt_m: g.cruise_alt_m,
                // Our members by sysid (as without sites); another site's
                // by `site/sysid`, apart (empty, so absent, without sites).
                members: g.members.iter().filter(|&&m| m < REMOTE_UAV_BASE).map(|&m| sysid_of(m)).collect(),
                joining: g.joining.iter().filter(|&&m| m < REMOTE_UAV_BASE).map(|&m| sysid_of(m)).collect(),
                remote_members: self.remote_names(&g.members),
                arrival_spread_m: g.arrival_spread_m,
            })
            .collect();
        TickRecord { t_s: now_s, uavs, groups, remote: self.remote_records(now_s) }
    }

    /// The status snapshot for the API and the terminal.
    pub fn status(&self) -> Status {
        let snap = self.swarm.snapshot();
        let targets: BTreeMap<GroupId, Vec2> = snap.groups.iter().map(|g| (g.id, g.target)).collect();
        let vehicles = self
            .vehicles
            .values()
            .map(|v| self.vehicle_status(v, &targets))
            .chain(self.remote_status(&targets))
            .collect();
        let groups = snap.groups.iter().map(|g| self.group_status(g)).collect();
        let virtual_obstacles = snap.fills.iter().map(|f| [f.center.x, f.center.y, f.radius_m]).collect();
        Status {
            mission: MissionStatus {
                name: self.cfg.mission.name.clone(),
                phase: self.phase.name().into(),
                t_s: self.last_t_s,
                ticks: self.ticks,
                overruns: self.overruns,
                rate_hz: self.rate_hz,
                separation_breaches: self.separation.breaches.len(),
                min_separation_m: self
                    .separation
                    .min_seen_m
                    .is_finite()
                    .then_some(self.separation.min_seen_m),
                envelope_corrections: self.corrections,
            },
            vehicles,
            groups,
            virtual_obstacles,
            // The sockets are the service's: it fills these in.
            link: Default::default(),
            forwards: Vec::new(),
        }
    }

    /// One of our vehicles as the status shows it (`targets`: each group's).
    fn vehicle_status(&self, v: &Vehicle, targets: &BTreeMap<GroupId, Vec2>) -> VehicleStatus {
        let s = v.state.as_ref();
        let group = self.swarm.group_of(v.uav());
        let pos = v.pos();
        let state = self.state_name(v);
        VehicleStatus {
            site: self.site.clone(),
            sysid: v.sysid,
            generation: v.id.generation,
            autopilot: autopilot_name(s.and_then(|s| s.autopilot)).to_string(),
            state,
            mode: s.map(|s| s.mode.clone()).filter(|m| !m.is_empty()),
            armed: s.filter(|s| s.heartbeat_age_s.is_some()).map(|s| s.armed),
            pos: pos.map(|p| [p.x, p.y, p.z]),
            vel: s.and_then(|s| s.velocity_mps),
            group,
            preflight: match &v.role() {
                Role::Refused { why } => Some(why.clone()),
                _ => None,
            },
            battery: s.and_then(|s| s.battery).map(|b| self.battery_status(&b)),
            gps: s.and_then(|s| s.gps).map(|g| GpsStatus {
                fix_type: g.fix_type,
                fix: g.fix_name().to_string(),
                satellites: g.satellites,
                age_s: (self.last_t_s - g.at_s).max(0.0),
            }),
            fence: s.and_then(|s| s.fence.as_ref()).map(ToString::to_string),
            distance_to_target_m: match (group.and_then(|g| targets.get(&g)), pos) {
                (Some(t), Some(p)) => Some((p.xy() - t).norm()),
                _ => None,
            },
            link: LinkHealth {
                heartbeat_age_s: s.and_then(|s| s.heartbeat_age_s),
                telemetry_age_s: s.and_then(|s| s.telemetry_age_s),
                lost: v.lifecycle() == Lifecycle::Lost,
                stale: v.stale,
                frames_in: s.map(|s| s.counters.frames_in).unwrap_or(0),
                frames_out: s.map(|s| s.counters.frames_out).unwrap_or(0),
            },
        }
    }

    /// A group as the status shows it.
    fn group_status(&self, g: &crate::swarm::GroupSnapshot) -> GroupStatus {
        GroupStatus {
            id: g.id,
            // Ours: another site's members are listed with their site.
            members: g.members.iter().filter(|&&m| m < REMOTE_UAV_BASE).map(|&m| sysid_of(m)).collect(),
            remote_members: self.remote_names(&g.members),
            in_core: self.site.is_some().then(|| g.members.len() - g.joining.len()),
            core: Some([g.core.x, g.core.y]),
            target: [g.target.x, g.target.y],
            cruise_alt_m: g.cruise_alt_m,
            mu_t: g.mu_t,
            arrival_spread_m: g.arrival_spread_m,
            phase: serde_json::to_value(g.phase)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
        }
    }

    /// A battery report as the status shows it (low by `[safety]
    /// battery_low_pct`).
    fn battery_status(&self, b: &crate::link::session::Battery) -> BatteryStatus {
        BatteryStatus {
            voltage_v: b.voltage_v,
            current_a: b.current_a,
            remaining_pct: b.remaining_pct,
            consumed_mah: b.consumed_mah,
            age_s: (self.last_t_s - b.at_s).max(0.0),
            low: b.remaining_pct.is_some_and(|p| f64::from(p) <= self.envelope.config().battery_low_pct),
        }
    }

    /// A vehicle's state name in the status (and in this site's messages).
    pub(super) fn state_name(&self, v: &Vehicle) -> String {
        match v.role() {
            Role::Released { .. } => "released".to_string(),
            Role::Refused { .. } => "refused".to_string(),
            Role::Uncontrolled => "uncontrolled".to_string(),
            Role::EstimateLost => "estimate_lost".to_string(),
            Role::Killed { .. } => "killed".to_string(),
            Role::Hold { .. } if v.lifecycle() == Lifecycle::InSwarm => "holding".to_string(),
            _ => lifecycle_name(v.lifecycle()).to_string(),
        }
    }

    /// UAV statuses by sysid as the controller sees them (for tests and the summary).
    pub fn uav_status(&self, sysid: u8) -> Option<UavStatus> {
        let v = self.vehicles.get(&sysid)?;
        self.swarm.snapshot().uavs.iter().find(|u| u.id == v.uav()).map(|u| u.status)
    }
}
