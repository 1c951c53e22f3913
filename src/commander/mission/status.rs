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
                members: own_sysids(&g.members),
                joining: own_sysids(&g.joining),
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
            members: own_sysids(&g.members),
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

/// The run record's lines (`events.jsonl`) for a mission event, derived
/// from it: the swarm's reconfigurations and link events in the kinds the
/// offline simulator records too (one analysis reads both), a failure
/// (`facts.failed`) as `fail` after its cause, and every other event under
/// its own name with its vehicle, words and facts.
pub fn records(e: &MissionEvent) -> Vec<Event> {
    let f = &e.facts;
    let target = |t: &[f64; 2]| Vec2::new(t[0], t[1]);
    let mut out = match (e.kind, e.uav, &f.applied) {
        (K::Lost, Some(uav), _) => vec![Event::LinkLost { uav }],
        (K::Recovered, Some(uav), _) => vec![Event::LinkRecovered { uav }],
        (K::Preempted, Some(uav), _) => {
            vec![Event::Preempted { uav, mode: f.mode.clone().unwrap_or_default() }]
        }
        (K::Join, Some(uav), _) if f.group.is_some() => {
            vec![Event::Join { uav, group: f.group.unwrap_or_default() }]
        }
        (K::Command, _, Some(CommandReply::Released { released })) => {
            released.iter().map(|&u| Event::Release { uav: u.into() }).collect()
        }
        (K::Command, _, Some(CommandReply::Dispatched { group, uavs, target: t })) => vec![Event::Dispatch {
            uavs: uavs.iter().map(|&u| u.into()).collect(),
            group: *group,
            target: target(t),
        }],
        (K::Command | K::GroupTarget, _, Some(CommandReply::Retargeted { group, target: t })) => {
            vec![Event::SetTarget { group: *group, target: target(t) }]
        }
        _ => vec![other_record(e)],
    };
    if let (true, Some(uav)) = (f.failed, e.uav) {
        out.push(Event::Fail { uav });
    }
    out
}

/// `{"kind":"other","name":<the event's kind>,"data":{"uav":..,"detail":..,<facts>}}`.
fn other_record(e: &MissionEvent) -> Event {
    let mut data = serde_json::to_value(e).unwrap_or_default();
    if let Some(m) = data.as_object_mut() {
        m.remove("t_s");
        m.remove("kind");
    }
    Event::Other { name: e.kind.as_str().into(), data }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn facts(f: impl FnOnce(&mut EventFacts)) -> EventFacts {
        let mut x = EventFacts::default();
        f(&mut x);
        x
    }

    #[test]
    fn each_mission_event_is_recorded_once_in_the_kinds_the_analysis_reads() {
        let lost = ev(5.0, K::Lost, Some(3), "link lost").with(facts(|f| f.failed = true));
        assert_eq!(records(&lost), [Event::LinkLost { uav: 3 }, Event::Fail { uav: 3 }]);
        let lost_idle = ev(5.0, K::Lost, Some(3), "link lost");
        assert_eq!(records(&lost_idle), [Event::LinkLost { uav: 3 }], "never in the swarm: no failure");
        assert_eq!(records(&ev(6.0, K::Recovered, Some(3), "back")), [Event::LinkRecovered { uav: 3 }]);
        let preempted =
            ev(7.0, K::Preempted, Some(2), "by RC").with(facts(|f| f.mode = Some("LOITER".into())));
        assert_eq!(records(&preempted), [Event::Preempted { uav: 2, mode: "LOITER".into() }]);
        let join = ev(8.0, K::Join, Some(4), "joined group 1").with(facts(|f| f.group = Some(1)));
        assert_eq!(records(&join), [Event::Join { uav: 4, group: 1 }]);
        let command = |reply| ev(9.0, K::Command, None, "command").with(facts(|f| f.applied = Some(reply)));
        let released = command(CommandReply::Released { released: vec![1, 2] });
        assert_eq!(records(&released), [Event::Release { uav: 1 }, Event::Release { uav: 2 }]);
        let dispatched =
            command(CommandReply::Dispatched { group: 5, uavs: vec![1, 2], target: [30.0, -4.0] });
        assert_eq!(
            records(&dispatched),
            [Event::Dispatch { uavs: vec![1, 2], group: 5, target: Vec2::new(30.0, -4.0) }]
        );
        let retargeted = command(CommandReply::Retargeted { group: 0, target: [1.0, 2.0] });
        assert_eq!(records(&retargeted), [Event::SetTarget { group: 0, target: Vec2::new(1.0, 2.0) }]);

        let killed = ev(10.0, K::Killed, Some(6), "kill requested").with(facts(|f| f.failed = true));
        let r = records(&killed);
        let [Event::Other { name, data }, Event::Fail { uav: 6 }] = r.as_slice() else { panic!("{r:?}") };
        assert_eq!(name, "killed");
        assert_eq!(data, &serde_json::json!({"uav": 6, "detail": "kill requested", "failed": true}));
        let held = command(CommandReply::Holding { holding: vec![1] });
        let r = records(&held);
        let [Event::Other { name, data }] = r.as_slice() else { panic!("{r:?}") };
        assert_eq!((name.as_str(), &data["applied"]), ("command", &serde_json::json!({"holding": [1]})));
        let stale = ev(11.0, K::Stale, Some(1), "old").with(facts(|f| f.telemetry_age_s = Some(2.5)));
        let r = records(&stale);
        let [Event::Other { name, data }] = r.as_slice() else { panic!("{r:?}") };
        assert_eq!(
            (name.as_str(), &data["telemetry_age_s"], &data["uav"]),
            ("stale", &serde_json::json!(2.5), &serde_json::json!(1))
        );
    }
}
