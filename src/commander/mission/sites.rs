//! The other sites of the mission (`[cluster]`): their vehicles as obstacles and group members.

use super::*;

/// Controller ids of other sites' vehicles start here (ours are below
/// 1000 x generation + 256, far under it).
const REMOTE_UAV_BASE: UavId = 1_000_000;

/// Another site's vehicle as the controller knows it: its site (numbered
/// here in the order sites were first heard), that site's generation here
/// (bumped when it is heard again after a silence: the swarm never lets a
/// failed id back in) and its sysid on its site. The one place its
/// controller id is made and read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct RemoteId {
    pub(super) site_ix: u32,
    pub(super) generation: u32,
    pub(super) sysid: u8,
}

impl RemoteId {
    /// Ids per site; a site's generations (up to 99) each take 1000.
    const PER_SITE: UavId = 100_000;
    const PER_GENERATION: UavId = 1000;

    /// Its controller id, at or above [`REMOTE_UAV_BASE`].
    pub(super) fn uav_id(self) -> UavId {
        REMOTE_UAV_BASE
            + self.site_ix * Self::PER_SITE
            + self.generation.min(99) * Self::PER_GENERATION
            + UavId::from(self.sysid)
    }

    /// The other site's vehicle a controller id names, or `None` for one of ours.
    pub(super) fn from_uav_id(id: UavId) -> Option<Self> {
        let r = id.checked_sub(REMOTE_UAV_BASE)?;
        Some(Self {
            site_ix: r / Self::PER_SITE,
            generation: (r % Self::PER_SITE) / Self::PER_GENERATION,
            sysid: u8::try_from(r % Self::PER_GENERATION).ok()?,
        })
    }

    /// Whether a controller id is another site's vehicle.
    pub(super) fn is_remote(id: UavId) -> bool {
        id >= REMOTE_UAV_BASE
    }
}

/// The sysids of our own vehicles among `ids` (another site's are named
/// apart, by [`Mission::remote_names`]).
pub(super) fn own_sysids(ids: &[UavId]) -> Vec<UavId> {
    ids.iter().filter(|&&m| !RemoteId::is_remote(m)).map(|&m| sysid_of(m)).collect()
}

/// Another site of the mission (`[cluster]`), as its state messages say.
#[derive(Debug, Clone)]
pub(super) struct RemoteSite {
    /// Its number here, in the order sites were first heard (part of its
    /// vehicles' controller ids).
    pub(super) ix: u32,
    /// Its run (a restarted site's sequence starts again).
    pub(super) boot_us: u64,
    pub(super) last_seq: Option<u64>,
    /// When its last message arrived, mission seconds.
    pub(super) heard_s: f64,
    /// Silent longer than `[safety] stale_telemetry_s`: its vehicles are
    /// obstacles standing where the estimate stopped, out of every core.
    pub(super) silent: bool,
    /// The sections that differ from ours, while it is refused.
    pub(super) refused: Option<String>,
    /// Bumped each time it is heard again after a silence: the swarm never
    /// lets a failed UAV id back in.
    pub(super) generation: u32,
    pub(super) vehicles: BTreeMap<u8, RemoteVehicle>,
}

/// Another site's vehicle: its owner's last word on it.
#[derive(Debug, Clone)]
pub(super) struct RemoteVehicle {
    pub(super) msg: SiteVehicle,
    /// When that word was sent, mission seconds here: the tick that
    /// applied it less the message's age (see [`MAX_MESSAGE_AGE_S`]).
    pub(super) sent_s: f64,
}

/// The most of a state message's age (from its send time, by the two
/// sites' wall clocks) that is counted: a larger one is a clock skew
/// between the sites more likely than a message that long on the way, and
/// counting it would run the vehicle's estimate that much too far.
pub(super) const MAX_MESSAGE_AGE_S: f64 = 1.0;

impl RemoteVehicle {
    /// How much longer than its message's age it may be dead-reckoned: the
    /// owner's horizon less the age the owner already reported.
    pub(super) fn horizon_s(&self) -> f64 {
        (self.msg.dead_reckon_s - self.msg.telemetry_age_s).max(0.0)
    }
}

impl RemoteSite {
    /// The controller id of its vehicle `sysid` now.
    pub(super) fn uav(&self, sysid: u8) -> UavId {
        RemoteId { site_ix: self.ix, generation: self.generation, sysid }.uav_id()
    }
}

impl Mission {
    /// Other sites' state messages, each with its age now (mission
    /// seconds since its sender sent it), applied at the next tick.
    pub fn receive_sites(&mut self, messages: impl IntoIterator<Item = (SiteMessage, f64)>) {
        self.inbox.extend(messages);
    }

    /// This site's state message body: every vehicle we own with a
    /// position, as we plan it now.
    pub fn site_vehicles(&self) -> Vec<SiteVehicle> {
        self.vehicles
            .values()
            .filter_map(|v| {
                let p = v.pos()?;
                let vel = v.vel();
                let group = self.swarm.group_of(v.uav());
                Some(SiteVehicle {
                    sysid: v.sysid,
                    group,
                    state: self.state_name(v),
                    in_core: *v.role() == Role::Swarm && group.is_some(),
                    in_formation: *v.role() == Role::Swarm && self.swarm.in_formation(v.uav()),
                    airborne: v.occupies_air(),
                    pos: [p.x, p.y, p.z],
                    vel: [vel.x, vel.y, vel.z],
                    telemetry_age_s: v.state.as_ref().and_then(|s| s.telemetry_age_s).unwrap_or(0.0),
                    dead_reckon_s: v.dead_reckon_s,
                    hold: v.hold_point(),
                })
            })
            .collect()
    }

    /// Whether `site` is another site of this mission that is heard now:
    /// `Err` says why a command for it cannot be forwarded.
    pub fn site_reachable(&self, site: &str) -> Result<(), CommandError> {
        match self.sites.get(site) {
            None => Err(CommandError::unknown(format!(
                "no site {site} in this mission (sites heard: {})",
                if self.sites.is_empty() {
                    "none".to_string()
                } else {
                    self.sites.keys().cloned().collect::<Vec<_>>().join(", ")
                }
            ))),
            Some(s) if s.refused.is_some() => Err(CommandError::conflict(format!(
                "site {site} flies a different mission ({}): refused",
                s.refused.as_deref().unwrap_or_default()
            ))),
            Some(s) if s.silent => Err(CommandError::Unavailable(format!(
                "site {site} is silent (no state for {:.1} s): its commander is gone",
                self.last_t_s - s.heard_s
            ))),
            Some(_) => Ok(()),
        }
    }

    /// Applies the other sites' messages: refuses a site whose mission
    /// differs, drops reordered messages, declares a site silent after
    /// `[safety] stale_telemetry_s` (its vehicles fail out of every core and
    /// stay obstacles), and keeps each remote vehicle's group membership as
    /// its owner says (in formation: a member of its group's core here too).
    pub(super) fn update_sites(&mut self, now_s: f64, out: &mut TickOutput) {
        for (m, age_s) in std::mem::take(&mut self.inbox) {
            let sent_s = now_s - age_s.clamp(0.0, MAX_MESSAGE_AGE_S);
            self.receive_site(m, sent_s, now_s, out);
        }
        let stale = self.cfg.safety.stale_telemetry_s;
        for (name, site) in self.sites.iter_mut() {
            if site.refused.is_some() {
                continue;
            }
            if !site.silent && now_s - site.heard_s > stale {
                site.silent = true;
                let names: Vec<String> = site.vehicles.keys().map(|s| format!("{name}/{s}")).collect();
                for sysid in site.vehicles.keys() {
                    let _ = self.swarm.fail(site.uav(*sysid));
                }
                out.events.push(ev(
                    now_s,
                    K::SiteSilent,
                    None,
                    format!(
                        "site {name} silent for {:.1} s: {} are obstacles where they were last seen, out of every core",
                        now_s - site.heard_s,
                        if names.is_empty() { "no vehicles".into() } else { names.join(", ") }
                    ),
                ));
            }
            if site.silent {
                continue;
            }
            for (sysid, rv) in &site.vehicles {
                let uav = site.uav(*sysid);
                // A group none of ours ever flew in is not one here.
                let want = rv.msg.group.filter(|g| rv.msg.in_core && self.swarm.has_group(*g));
                let have = self.swarm.group_of(uav);
                if want != have {
                    self.swarm.set_remote(uav, true);
                    match want {
                        Some(g) => {
                            if let Err(e) = self.swarm.join(uav, Some(g)) {
                                tracing::debug!(site = %name, sysid, error = %e, "remote vehicle not joined");
                            }
                        }
                        None => {
                            let _ = self.swarm.release(uav);
                        }
                    }
                }
                // In the core as its owner counts it: one core on every site.
                self.swarm.set_remote_formation(uav, rv.msg.in_formation);
            }
        }
    }

    /// One message from another site (see [`Mission::update_sites`]).
    pub(super) fn receive_site(&mut self, mut m: SiteMessage, sent_s: f64, now_s: f64, out: &mut TickOutput) {
        if self.site.as_deref() == Some(m.site.as_str()) {
            return;
        }
        let mut differ: Vec<&str> = self
            .hash
            .iter()
            .filter(|(k, h)| m.hash.iter().find(|(k2, _)| k2 == k).map(|(_, h2)| h2) != Some(h))
            .map(|(k, _)| k.as_str())
            .collect();
        // Two names that hash alike would mint the same group ids.
        if self.site.as_deref().is_some_and(|s| minted_block(s) == minted_block(&m.site)) {
            differ.push("site name (it mints the same group ids as ours: rename one of the two sites)");
        }
        let n = self.sites.len() as u32;
        let site = self.sites.entry(m.site.clone()).or_insert_with(|| RemoteSite {
            ix: n,
            boot_us: 0,
            last_seq: None,
            heard_s: now_s,
            silent: false,
            refused: None,
            generation: 0,
            vehicles: BTreeMap::new(),
        });
        if !differ.is_empty() {
            let text = differ.join(", ");
            if site.refused.as_deref() != Some(text.as_str()) {
                out.events.push(ev(
                    now_s,
                    K::SiteRefused,
                    None,
                    format!("site {} flies a different mission: its {text} differ from ours: refused (its states are ignored)", m.site),
                ));
                site.refused = Some(text.clone());
                let strict = self.cfg.cluster.as_ref().is_some_and(|c| c.strict);
                if strict && matches!(self.phase, Phase::Connecting { .. } | Phase::WaitingStart) {
                    out.events.push(ev(
                        now_s,
                        K::Aborted,
                        None,
                        format!(
                            "[cluster] strict: site {} flies a different mission ({text} differ)",
                            m.site
                        ),
                    ));
                    self.phase = Phase::Aborted;
                }
            }
            return;
        }
        let first = site.boot_us == 0 || site.refused.is_some();
        let same_run = m.boot_us == site.boot_us;
        site.refused = None;
        if m.boot_us != site.boot_us {
            site.boot_us = m.boot_us;
            site.last_seq = None;
        } else if site.last_seq.is_some_and(|s| m.seq <= s) {
            return;
        }
        site.last_seq = Some(m.seq);
        let joined = if site.silent {
            site.silent = false;
            site.generation += 1;
            let restarted = if same_run { "" } else { " (restarted: a new run)" };
            Some(format!("site {} heard again after {:.1} s silent{restarted}", m.site, now_s - site.heard_s))
        } else {
            first.then(|| joined_with(&m))
        };
        if let Some(detail) = joined {
            out.events.push(ev(now_s, K::SiteJoined, None, detail));
        }
        site.heard_s = now_s;
        for v in m.vehicles {
            site.vehicles.insert(v.sysid, RemoteVehicle { msg: v, sent_s });
        }
        let groups = std::mem::take(&mut m.groups);
        self.hear_groups(&m.site, &groups, now_s, out);
    }

    /// Other sites' vehicles in the air, as the controller plans them now:
    /// their owner's estimate run forward for the message's age, up to the
    /// owner's dead-reckoning horizon counted from its last report, then
    /// braking to a stand (the rule our own vehicles obey); one whose owner
    /// says where it holds if its setpoints stop is drawn onto that point,
    /// overshoots it and comes back ([`dead_reckon_to_hold`]).
    pub(super) fn remote_states(&self, now_s: f64) -> Vec<UavState> {
        let mut out = Vec::new();
        for s in self.sites.values().filter(|s| s.refused.is_none()) {
            for (sysid, rv) in &s.vehicles {
                if !rv.msg.airborne {
                    continue;
                }
                let p = Vec3::new(rv.msg.pos[0], rv.msg.pos[1], rv.msg.pos[2]);
                let v = Vec3::new(rv.msg.vel[0], rv.msg.vel[1], rv.msg.vel[2]);
                let horizon = rv.horizon_s();
                let age_s = (now_s - rv.sent_s).max(0.0);
                let brake = self.cfg.controller.a_max_mps2;
                let (pos, vel) = match rv.msg.hold {
                    Some(h) => dead_reckon_to_hold(
                        (p, v),
                        age_s,
                        h.in_s,
                        (Vec3::from(h.pos), Vec3::from(h.vel)),
                        brake,
                        self.cfg.controller.response_lag_s,
                    ),
                    None => dead_reckon(p, v, age_s, horizon, brake),
                };
                out.push(UavState { id: s.uav(*sysid), pos, vel });
            }
        }
        out
    }

    /// `site/sysid` of the other sites' vehicles among `members` (ours are
    /// [`own_sysids`]).
    pub(super) fn remote_names(&self, members: &[UavId]) -> Vec<String> {
        members.iter().filter(|&&m| RemoteId::is_remote(m)).map(|&m| self.uav_name(m)).collect()
    }

    /// Other sites' vehicles in the air as the controller planned them this
    /// tick (the states [`Mission::remote_states`] gives it), for the record.
    pub(super) fn remote_records(&self, now_s: f64) -> Vec<RemoteRecord> {
        if self.sites.is_empty() {
            return Vec::new();
        }
        let mut out = Vec::new();
        for (name, s, sysid, rv, here) in self.remote_planned(now_s) {
            let Some(u) = here else { continue };
            let uav = s.uav(sysid);
            let horizon = rv.horizon_s();
            out.push(RemoteRecord {
                site: name.to_string(),
                sysid,
                pos: u.pos,
                vel: u.vel,
                group: self.swarm.group_of(uav),
                in_formation: self.swarm.in_formation(uav),
                state: if s.silent { "silent".to_string() } else { rv.msg.state.clone() },
                standing: s.silent || now_s - rv.sent_s >= horizon,
            });
        }
        out
    }

    /// Every other site's vehicle (site name, site, sysid, its owner's last
    /// word) and how the controller plans it now ([`Mission::remote_states`]:
    /// `None` when it is not in the air or its site is refused).
    #[allow(clippy::type_complexity)]
    pub(super) fn remote_planned(
        &self,
        now_s: f64,
    ) -> Vec<(&str, &RemoteSite, u8, &RemoteVehicle, Option<UavState>)> {
        let planned: BTreeMap<UavId, UavState> =
            self.remote_states(now_s).into_iter().map(|u| (u.id, u)).collect();
        let mut out = Vec::new();
        for (name, s) in &self.sites {
            for (sysid, rv) in &s.vehicles {
                out.push((name.as_str(), s, *sysid, rv, planned.get(&s.uav(*sysid)).copied()));
            }
        }
        out
    }

    /// Other sites' vehicles in the status, each with its site; a silent
    /// site's as `silent`, a refused one's as `refused_site`.
    pub(super) fn remote_status(&self, targets: &BTreeMap<GroupId, Vec2>) -> Vec<VehicleStatus> {
        let now_s = self.last_t_s;
        let mut out = Vec::new();
        for (name, s, sysid, rv, here) in self.remote_planned(now_s) {
            let uav = s.uav(sysid);
            let group = self.swarm.group_of(uav);
            let pos = here.map(|u| u.pos);
            let age = rv.msg.telemetry_age_s + (now_s - rv.sent_s).max(0.0);
            let state = if s.refused.is_some() {
                "refused_site".to_string()
            } else if s.silent {
                "silent".to_string()
            } else {
                rv.msg.state.clone()
            };
            out.push(VehicleStatus {
                site: Some(name.to_string()),
                sysid,
                generation: s.generation,
                autopilot: "unknown".into(),
                state,
                preflight: None,
                mode: None,
                armed: None,
                pos: pos.map(|p| [p.x, p.y, p.z]),
                vel: here.map(|u| [u.vel.x, u.vel.y, u.vel.z]),
                // The controller's group here (as for ours): a group
                // none of our vehicles flies is not one here.
                group,
                battery: None,
                gps: None,
                fence: None,
                distance_to_target_m: match (group.and_then(|g| targets.get(&g)), pos) {
                    (Some(t), Some(p)) => Some((p.xy() - t).norm()),
                    _ => None,
                },
                link: LinkHealth {
                    heartbeat_age_s: None,
                    telemetry_age_s: Some(age),
                    lost: false,
                    stale: s.silent,
                    frames_in: 0,
                    frames_out: 0,
                },
            });
        }
        out
    }
}

/// "site B joined with B/1, B/2": a site's first message, as the operator reads it.
fn joined_with(m: &SiteMessage) -> String {
    let names: Vec<String> = m.vehicles.iter().map(|v| format!("{}/{}", m.site, v.sysid)).collect();
    let names = if names.is_empty() { "no vehicles yet".into() } else { names.join(", ") };
    format!("site {} joined with {names}", m.site)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_remote_id_decodes_back_and_never_meets_one_of_ours() {
        for (site_ix, generation, sysid) in [(0, 0, 1), (3, 7, 255), (9, 99, 0)] {
            let r = RemoteId { site_ix, generation, sysid };
            assert_eq!(RemoteId::from_uav_id(r.uav_id()), Some(r));
        }
        // Ours: every sysid in 999 generations stays below.
        let ours = ControllerId::new(255, 999).uav_id();
        assert!(!RemoteId::is_remote(ours) && RemoteId::is_remote(REMOTE_UAV_BASE));
        let a = RemoteId { site_ix: 1, generation: 0, sysid: 4 };
        let again = RemoteId { generation: 1, ..a };
        assert_ne!(a.uav_id(), again.uav_id(), "heard again: new ids");
    }
}
