//! Reconfiguration (docs/MODEL.md, "Attraction between UAVs and the
//! virtual core": who counts toward which core): groups created directly
//! or by k-means, UAVs failing, joining, dispatched and released, targets
//! and altitudes changed, and the periodic re-clustering. Apart because
//! these are the operator's and the commander's operations, outside the
//! tick.

use super::group::Cluster;
use super::table::Uav;
use super::{kmeans, Group, GroupId, GroupSpec, Swarm, SwarmError, SwarmEvent, UavId, UavState, UavStatus};
use crate::frame::Vec2;

impl Swarm {
    /// Makes a UAV known (idle: in no group, no setpoints). UAVs seen in a
    /// tick are registered automatically.
    pub fn register(&mut self, uav: UavId) {
        self.uavs.entry(uav).or_insert_with(Uav::new);
    }

    /// Creates a group; its members leave any group they were in (a failed
    /// UAV is refused).
    pub fn add_group(&mut self, spec: GroupSpec) -> Result<GroupId, SwarmError> {
        self.add_group_as(self.next_group, spec)
    }

    /// [`Swarm::add_group`] under the id `id` (the mission's own id for
    /// it, the same on every site); refused when a group has it already.
    pub fn add_group_as(&mut self, id: GroupId, spec: GroupSpec) -> Result<GroupId, SwarmError> {
        if self.groups.contains_key(&id) {
            return Err(SwarmError::Invalid(format!("group {id} exists already")));
        }
        check_target(spec.target)?;
        if !(spec.cruise_alt_m.is_finite() && spec.cruise_alt_m > 0.0) {
            return Err(SwarmError::Invalid(format!(
                "cruise altitude {} m must be positive",
                spec.cruise_alt_m
            )));
        }
        if spec.members.is_empty() {
            return Err(SwarmError::Invalid("a group needs at least one UAV".into()));
        }
        for m in &spec.members {
            if let Some(u) = self.uavs.get(m) {
                if u.status == UavStatus::Failed {
                    return Err(SwarmError::UavFailed(*m));
                }
            }
        }
        self.next_group = self.next_group.max(id.saturating_add(1));
        let mut members = spec.members.clone();
        members.sort_unstable();
        members.dedup();
        for m in &members {
            self.detach(*m);
            let u = self.uavs.entry(*m).or_insert_with(Uav::new);
            u.status = UavStatus::Active;
            u.group = Some(id);
            u.in_formation = true;
            u.backtrack = None;
        }
        self.groups.insert(id, Group::new(id, members, spec.target, spec.cruise_alt_m));
        Ok(id)
    }

    /// Forms `specs.len()` groups by k-means over the positions in `states`
    /// (UAVs not failed), seeded by `kmeans_seed`; each cluster takes the
    /// target (and cruise altitude) nearest its centre. Returns the groups in
    /// the order of `specs`. These groups are re-clustered every
    /// `recluster_period_s` when that is positive.
    pub fn add_groups_kmeans(
        &mut self,
        states: &[UavState],
        specs: &[(Vec2, f64)],
    ) -> Result<Vec<GroupId>, SwarmError> {
        let pts: Vec<(UavId, Vec2)> = states
            .iter()
            .filter(|s| self.uavs.get(&s.id).is_none_or(|u| u.status != UavStatus::Failed))
            .filter(|s| s.pos.x.is_finite() && s.pos.y.is_finite())
            .map(|s| (s.id, s.pos.xy()))
            .collect();
        if specs.is_empty() || pts.len() < specs.len() {
            return Err(SwarmError::Invalid(format!(
                "k-means needs at least as many UAVs ({}) as groups ({})",
                pts.len(),
                specs.len()
            )));
        }
        for (t, alt) in specs {
            check_target(*t)?;
            if !(alt.is_finite() && *alt > 0.0) {
                return Err(SwarmError::Invalid(format!("cruise altitude {alt} m must be positive")));
            }
        }
        let p: Vec<Vec2> = pts.iter().map(|x| x.1).collect();
        let c = kmeans::kmeans(&p, specs.len(), self.params.kmeans_seed, None, 100);
        let targets: Vec<Vec2> = specs.iter().map(|s| s.0).collect();
        let to_spec = kmeans::match_labels(&targets, &c.centroids);
        let mut ids = vec![0; specs.len()];
        for (cluster, &spec_i) in to_spec.iter().enumerate() {
            let members: Vec<UavId> =
                pts.iter().zip(&c.labels).filter(|(_, &l)| l == cluster).map(|(x, _)| x.0).collect();
            let (target, alt) = specs[spec_i.min(specs.len() - 1)];
            let id = self.add_group(GroupSpec { members, target, cruise_alt_m: alt })?;
            if let Some(g) = self.groups.get_mut(&id) {
                g.from_kmeans = true;
            }
            ids[spec_i.min(specs.len() - 1)] = id;
        }
        Ok(ids)
    }

    /// Removes `uav` from its group and its cluster (removing either when
    /// it empties).
    fn detach(&mut self, uav: UavId) {
        let Some(u) = self.uavs.get_mut(&uav) else { return };
        let Some(gid) = u.group.take() else { return };
        u.in_formation = false;
        u.backtrack = None;
        let cluster = u.cluster.take();
        let Some(g) = self.groups.get_mut(&gid) else { return };
        g.members.retain(|m| *m != uav);
        if g.members.is_empty() {
            self.groups.remove(&gid);
            return;
        }
        let Some(k) = cluster.map(|k| k as usize).filter(|k| *k < g.clusters.len()) else { return };
        g.clusters[k].members.retain(|m| *m != uav);
        if g.clusters[k].members.is_empty() {
            g.clusters.remove(k);
            // The clusters after it move down one place.
            for c in &g.clusters[k..] {
                for m in &c.members {
                    if let Some(u) = self.uavs.get_mut(m) {
                        u.cluster = u.cluster.map(|x| x - 1);
                    }
                }
            }
        }
    }

    /// Keeps group `gid`'s clusters together as it flies (`present`: its
    /// members' ids and positions this tick): a member left more than two
    /// formation reaches from its cluster's core (held behind an obstacle
    /// while the cluster flew on) becomes a cluster of its own, with its
    /// own stall and fills, as a lone UAV of the paper; a lone member that
    /// comes within a cluster's formation reach joins it when it has room.
    /// Only for groups larger than the paper's (a paper group stalls as
    /// one), and never while a backtrack is under way in either.
    pub(super) fn regroup_clusters(&mut self, gid: GroupId, present: &[(UavId, Vec2)]) {
        let p = &self.params;
        let Some(g) = self.groups.get_mut(&gid) else { return };
        if !(g.spread_m > 0.0) {
            return;
        }
        let max = p.cluster_size_max.max(1);
        let reach = |c: &Cluster| p.formation_radius_m + c.spread_m;
        let mut changed = false;
        // Stragglers leave.
        for &(id, q) in present {
            let Some(u) = self.uavs.get(&id) else { continue };
            let Some(k) = u.cluster.map(|k| k as usize).filter(|k| *k < g.clusters.len()) else { continue };
            let c = &g.clusters[k];
            if c.members.len() > 1 && c.backtrack.is_none() && (q - c.core).norm() > 2.0 * reach(c) {
                g.clusters[k].members.retain(|m| *m != id);
                g.clusters.push(Cluster::new(vec![id], q));
                changed = true;
            }
        }
        // Lone members rejoin.
        let mut gone = vec![false; g.clusters.len()];
        for k in 0..g.clusters.len() {
            let c = &g.clusters[k];
            if c.members.len() != 1 || c.backtrack.is_some() || gone[k] {
                continue;
            }
            let q = c.core;
            let into = (0..g.clusters.len())
                .filter(|&j| j != k && !gone[j])
                .filter(|&j| {
                    let o = &g.clusters[j];
                    o.members.len() < max
                        && o.members.len() > 1
                        && o.backtrack.is_none()
                        && (q - o.core).norm() <= reach(o)
                })
                .min_by(|&a, &b| (g.clusters[a].core - q).norm().total_cmp(&(g.clusters[b].core - q).norm()));
            if let Some(j) = into {
                let id = g.clusters[k].members[0];
                g.clusters[j].members.push(id);
                g.clusters[j].members.sort_unstable();
                gone[k] = true;
                changed = true;
            }
        }
        if !changed {
            return;
        }
        gone.resize(g.clusters.len(), false);
        let mut k = 0;
        g.clusters.retain(|_| {
            k += 1;
            !gone[k - 1]
        });
        for (k, c) in g.clusters.iter().enumerate() {
            for m in &c.members {
                if let Some(u) = self.uavs.get_mut(m) {
                    u.cluster = Some(k as u32);
                }
            }
        }
    }

    /// Places group `gid`'s present members that are in no cluster yet
    /// (`fresh`: id and position): a group seen for the first time is
    /// split by k-means into clusters of about `cluster_size_max` (one
    /// cluster up to that size, and for a group without spread), seeded by
    /// `kmeans_seed`; a newcomer to a group already flying joins the
    /// nearest cluster with room, or starts one.
    pub(super) fn assign_clusters(&mut self, gid: GroupId, fresh: &[(UavId, Vec2)]) {
        let Some(g) = self.groups.get_mut(&gid) else { return };
        // A group held by the paper's law alone flies about one core.
        let max = if g.spread_m > 0.0 { self.params.cluster_size_max.max(1) } else { usize::MAX };
        let mut placed: Vec<(UavId, usize)> = Vec::with_capacity(fresh.len());
        if g.clusters.is_empty() {
            let k = fresh.len().div_ceil(max);
            let labels = if k <= 1 {
                vec![0; fresh.len()]
            } else {
                let pts: Vec<Vec2> = fresh.iter().map(|x| x.1).collect();
                kmeans::kmeans(&pts, k, self.params.kmeans_seed, None, 100).labels
            };
            // Clusters numbered in the order their first member comes.
            let mut index: Vec<Option<usize>> = vec![None; k.max(1)];
            for ((id, q), &l) in fresh.iter().zip(&labels) {
                let c = *index[l.min(k.max(1) - 1)].get_or_insert_with(|| {
                    g.clusters.push(Cluster::new(Vec::new(), *q));
                    g.clusters.len() - 1
                });
                g.clusters[c].members.push(*id);
                placed.push((*id, c));
            }
        } else {
            for (id, q) in fresh {
                let nearest = g
                    .clusters
                    .iter()
                    .enumerate()
                    .filter(|(_, c)| c.members.len() < max)
                    .min_by(|a, b| (a.1.core - q).norm().total_cmp(&(b.1.core - q).norm()))
                    .map(|(k, _)| k);
                let c = nearest.unwrap_or_else(|| {
                    g.clusters.push(Cluster::new(Vec::new(), *q));
                    g.clusters.len() - 1
                });
                g.clusters[c].members.push(*id);
                placed.push((*id, c));
            }
        }
        for c in &mut g.clusters {
            c.members.sort_unstable();
        }
        for (id, c) in placed {
            if let Some(u) = self.uavs.get_mut(&id) {
                u.cluster = Some(c as u32);
            }
        }
    }

    /// Marks a UAV as flown by another site (`remote`) or by us: a remote
    /// UAV in a group counts toward its core and its arrival and repels
    /// every other UAV, as a member flown here does, but [`Swarm::tick`]
    /// gives it no setpoint (its own site does). Unknown UAVs are
    /// registered.
    pub fn set_remote(&mut self, uav: UavId, remote: bool) {
        self.uavs.entry(uav).or_insert_with(Uav::new).remote = remote;
    }

    /// Whether a remote UAV counts toward its group's core, as its own site
    /// says: the owner decides when a joiner is in formation, so every site
    /// averages the same members (a local rule would let each site count
    /// only its own vehicles while the group is spread out). No effect on
    /// a UAV flown here or one in no group.
    pub fn set_remote_formation(&mut self, uav: UavId, in_formation: bool) {
        if let Some(u) = self.uavs.get_mut(&uav).filter(|u| u.remote && u.group.is_some()) {
            u.in_formation = in_formation;
        }
    }

    /// Whether `uav` counts toward its group's core now (false for an
    /// unknown UAV or one in no group).
    pub fn in_formation(&self, uav: UavId) -> bool {
        self.uavs.get(&uav).is_some_and(|u| u.group.is_some() && u.in_formation)
    }

    /// A UAV has failed (lost link, crash): it leaves its group, which
    /// regroups around the rest on the next tick.
    pub fn fail(&mut self, uav: UavId) -> Result<(), SwarmError> {
        if !self.uavs.contains_key(&uav) {
            return Err(SwarmError::UnknownUav(uav));
        }
        self.detach(uav);
        if let Some(u) = self.uavs.get_mut(&uav) {
            u.status = UavStatus::Failed;
        }
        Ok(())
    }

    /// A UAV joins `group` (or the nearest group when `None`).
    ///
    /// It is pulled to the group's core at once but counts toward the core
    /// only once within `formation_radius_m` of it, so the group does not
    /// turn back for it.
    pub fn join(&mut self, uav: UavId, group: Option<GroupId>) -> Result<GroupId, SwarmError> {
        let u = self.uavs.get(&uav).ok_or(SwarmError::UnknownUav(uav))?;
        if u.status == UavStatus::Failed {
            return Err(SwarmError::UavFailed(uav));
        }
        let gid = match group {
            Some(g) => {
                if !self.groups.contains_key(&g) {
                    return Err(SwarmError::UnknownGroup(g));
                }
                g
            }
            None => {
                let pos = u.last_pos;
                self.groups
                    .values()
                    .filter(|g| !g.members.contains(&uav))
                    .min_by(|a, b| {
                        let da = pos.map_or(0.0, |p| (a.core - p).norm());
                        let db = pos.map_or(0.0, |p| (b.core - p).norm());
                        da.total_cmp(&db).then(a.id.cmp(&b.id))
                    })
                    .map(|g| g.id)
                    .or(u.group)
                    .ok_or_else(|| SwarmError::Invalid("there is no group to join".into()))?
            }
        };
        if self.uavs.get(&uav).and_then(|u| u.group) == Some(gid) {
            return Ok(gid);
        }
        self.detach(uav);
        if let Some(g) = self.groups.get_mut(&gid) {
            g.members.push(uav);
            g.members.sort_unstable();
            // It has not arrived yet.
            g.arrived = false;
        }
        if let Some(u) = self.uavs.get_mut(&uav) {
            u.status = UavStatus::Active;
            u.group = Some(gid);
            u.in_formation = false;
            u.backtrack = None;
        }
        Ok(gid)
    }

    /// Sends `uavs` to `target`: they leave their groups and form a new group
    /// with its own core.
    pub fn dispatch(&mut self, uavs: &[UavId], target: Vec2) -> Result<GroupId, SwarmError> {
        self.dispatch_as(self.next_group, uavs, target)
    }

    /// [`Swarm::dispatch`] into a new group of id `id` (see [`Swarm::add_group_as`]).
    pub fn dispatch_as(&mut self, id: GroupId, uavs: &[UavId], target: Vec2) -> Result<GroupId, SwarmError> {
        check_target(target)?;
        if uavs.is_empty() {
            return Err(SwarmError::Invalid("dispatch needs at least one UAV".into()));
        }
        let mut alt = None;
        for id in uavs {
            let u = self.uavs.get(id).ok_or(SwarmError::UnknownUav(*id))?;
            if u.status == UavStatus::Failed {
                return Err(SwarmError::UavFailed(*id));
            }
            if alt.is_none() {
                alt = u.group.and_then(|g| self.groups.get(&g)).map(|g| g.cruise_alt_m);
            }
        }
        let cruise_alt_m = alt.unwrap_or(self.params.default_cruise_alt_m);
        self.add_group_as(id, GroupSpec { members: uavs.to_vec(), target, cruise_alt_m })
    }

    /// A UAV leaves the swarm under control (operator release, preemption).
    pub fn release(&mut self, uav: UavId) -> Result<(), SwarmError> {
        let u = self.uavs.get(&uav).ok_or(SwarmError::UnknownUav(uav))?;
        if u.status == UavStatus::Failed {
            return Err(SwarmError::UavFailed(uav));
        }
        self.detach(uav);
        if let Some(u) = self.uavs.get_mut(&uav) {
            u.status = UavStatus::Released;
        }
        Ok(())
    }

    /// Gives `group` a new target.
    pub fn set_target(&mut self, group: GroupId, target: Vec2) -> Result<(), SwarmError> {
        check_target(target)?;
        let g = self.groups.get_mut(&group).ok_or(SwarmError::UnknownGroup(group))?;
        g.target = target;
        g.reset_stall();
        g.arrived = false;
        Ok(())
    }

    /// Changes a group's cruise altitude, metres up.
    pub fn set_cruise_alt(&mut self, group: GroupId, cruise_alt_m: f64) -> Result<(), SwarmError> {
        if !(cruise_alt_m.is_finite() && cruise_alt_m > 0.0) {
            return Err(SwarmError::Invalid(format!("cruise altitude {cruise_alt_m} m must be positive")));
        }
        let g = self.groups.get_mut(&group).ok_or(SwarmError::UnknownGroup(group))?;
        g.cruise_alt_m = cruise_alt_m;
        Ok(())
    }

    pub(super) fn recluster(&mut self, states: &[UavState], pos: &[Option<Vec2>]) {
        let kg: Vec<GroupId> = self.groups.values().filter(|g| g.from_kmeans).map(|g| g.id).collect();
        if kg.len() < 2 {
            return;
        }
        let mut ids = Vec::new();
        let mut pts = Vec::new();
        for (s, p) in states.iter().zip(pos) {
            let (Some(u), Some(p)) = (self.uavs.get(&s.id), p) else { continue };
            if u.status == UavStatus::Active
                && u.group.is_some_and(|g| kg.contains(&g))
                && u.backtrack.is_none()
            {
                ids.push(s.id);
                pts.push(*p);
            }
        }
        if pts.len() < kg.len() {
            return;
        }
        let cores: Vec<Vec2> = kg.iter().filter_map(|g| self.groups.get(g).map(|g| g.core)).collect();
        let c = kmeans::kmeans(&pts, kg.len(), self.params.kmeans_seed, Some(&cores), 50);
        let m = kmeans::match_labels(&cores, &c.centroids);
        for (id, &l) in ids.iter().zip(&c.labels) {
            let Some(&new_g) = m.get(l).and_then(|&old| kg.get(old)) else { continue };
            let from = self.group_of(*id);
            if from != Some(new_g) {
                self.detach(*id);
                if let Some(g) = self.groups.get_mut(&new_g) {
                    g.members.push(*id);
                    g.members.sort_unstable();
                    g.arrived = false;
                }
                if let Some(u) = self.uavs.get_mut(id) {
                    u.group = Some(new_g);
                    u.status = UavStatus::Active;
                    u.in_formation = true;
                }
                self.events.push(SwarmEvent::Reclustered { uav: *id, from, to: new_g });
            }
        }
    }
}

pub(super) fn check_target(t: Vec2) -> Result<(), SwarmError> {
    if t.x.is_finite() && t.y.is_finite() && t.norm() < 1e9 {
        Ok(())
    } else {
        Err(SwarmError::Invalid(format!("target [{}, {}] is not a usable point", t.x, t.y)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::World;

    fn swarm() -> Swarm {
        Swarm::new(super::super::ControllerParams::default(), World::new(vec![]))
    }

    fn spec(members: Vec<UavId>, alt: f64) -> GroupSpec {
        GroupSpec { members, target: Vec2::new(100.0, 0.0), cruise_alt_m: alt }
    }

    #[test]
    fn a_joiner_is_pulled_in_but_does_not_count_toward_the_core_yet() {
        let mut s = swarm();
        let g = s.add_group(spec(vec![2, 1, 2], 15.0)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.groups[&g].members, vec![1, 2], "sorted, deduplicated");
        s.register(3);
        assert_eq!(s.join(3, None), Ok(g));
        assert_eq!(s.groups[&g].members, vec![1, 2, 3]);
        let u = s.uavs.get(&3).map(|u| (u.status, u.group, u.in_formation));
        assert_eq!(u, Some((UavStatus::Active, Some(g), false)));
        assert!(s.uavs.get(&1).is_some_and(|u| u.in_formation));
    }

    #[test]
    fn an_emptied_group_goes_and_a_failed_uav_is_refused() {
        let mut s = swarm();
        let g = s.add_group(spec(vec![1], 15.0)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.fail(1), Ok(()));
        assert!(!s.groups.contains_key(&g));
        assert_eq!(s.add_group(spec(vec![1], 15.0)), Err(SwarmError::UavFailed(1)));
        assert_eq!(s.join(1, None), Err(SwarmError::UavFailed(1)));
        assert_eq!(s.release(9), Err(SwarmError::UnknownUav(9)));
        assert_eq!(s.dispatch(&[9], Vec2::zeros()), Err(SwarmError::UnknownUav(9)));
    }

    #[test]
    fn dispatch_keeps_the_altitude_and_targets_must_be_usable_points() {
        let mut s = swarm();
        let g = s.add_group(spec(vec![1, 2], 22.0)).unwrap_or_else(|e| panic!("{e}"));
        let d = s.dispatch(&[2], Vec2::new(5.0, 5.0)).unwrap_or_else(|e| panic!("{e}"));
        assert_ne!(d, g);
        assert_eq!((s.groups[&d].members.clone(), s.groups[&d].cruise_alt_m), (vec![2], 22.0));
        assert_eq!(s.groups[&g].members, vec![1]);
        assert!(check_target(Vec2::new(1.0, 2.0)).is_ok());
        assert!(check_target(Vec2::new(f64::NAN, 0.0)).is_err());
        assert!(check_target(Vec2::new(2e9, 0.0)).is_err());
        assert!(s.set_target(g, Vec2::new(f64::INFINITY, 0.0)).is_err());
    }
}
