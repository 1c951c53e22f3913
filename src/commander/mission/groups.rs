//! The mission's groups: one id space on every site. A group's id is the
//! controller's id for it and the one the operator uses: the mission file's
//! `[[group]] id` (below [`MINTED_BASE`]), or for a group made in flight
//! (`dispatch`) an id from this site's own block, so two sites never mint
//! the same one. Each group's target is a versioned register that every
//! site's state message carries: the highest version wins, a tie goes to
//! the greater site name, so a new target given on any site reaches every
//! site, and a restarted site learns the targets it missed.

use super::*;
use crate::commander::cluster::SiteGroup;
use crate::commander::config::MINTED_BASE;

/// Ids a site mints in flight: `block..block + MINTED_BASE` (the first is
/// kept free).
pub(super) fn minted_block(site: &str) -> GroupId {
    use sha2::{Digest, Sha256};
    let d = Sha256::digest(site.as_bytes());
    let h = u32::from_le_bytes([d[0], d[1], d[2], d[3]]);
    MINTED_BASE * (1 + h % 999_999)
}

/// A group's target as the sites agree on it (see the module's words).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct GroupTarget {
    pub(super) target: Vec2,
    /// 0 as the mission file (or the dispatch) set it, then one up per new target.
    pub(super) version: u64,
    /// The site that set this version (empty for the mission file's).
    pub(super) by: String,
    /// Its cruise altitude, metres up (as it was made; not versioned).
    pub(super) cruise_alt_m: f64,
}

/// The cruise altitude a vehicle of `group` launches and flies at, metres
/// up (10 m for a group not known here).
pub(super) fn cruise_alt_m(groups: &BTreeMap<GroupId, GroupTarget>, group: GroupId) -> f64 {
    groups.get(&group).map_or(10.0, |g| g.cruise_alt_m)
}

impl GroupTarget {
    fn beats(&self, other: &GroupTarget) -> bool {
        (self.version, &self.by) > (other.version, &other.by)
    }
}

impl Mission {
    /// The mission file's groups, each at version 0.
    pub(super) fn file_groups(cfg: &MissionConfig) -> BTreeMap<GroupId, GroupTarget> {
        cfg.groups
            .iter()
            .map(|g| {
                let by = String::new();
                (g.id, GroupTarget { target: g.target, version: 0, by, cruise_alt_m: g.cruise_alt_m })
            })
            .collect()
    }

    /// The id for a group made now: the next of this site's block, or
    /// with no sites the next above every group's.
    pub(super) fn mint_group_id(&self) -> Result<GroupId, CommandError> {
        let Some(site) = &self.site else {
            let top = self.groups.keys().chain(self.swarm.group_ids().iter()).max().copied().unwrap_or(0);
            return Ok(top + 1);
        };
        let block = minted_block(site);
        let used = self.groups.range(block..block + MINTED_BASE).next_back().map_or(block, |(g, _)| *g);
        if used + 1 >= block + MINTED_BASE {
            return Err(CommandError::conflict(format!(
                "site {site} has made {} groups in flight: no group id left for another",
                MINTED_BASE - 1
            )));
        }
        Ok(used + 1)
    }

    /// Every group this site knows, with its target's version, for the
    /// state message.
    pub fn site_groups(&self) -> Vec<SiteGroup> {
        self.groups
            .iter()
            .map(|(id, g)| SiteGroup {
                id: *id,
                target: [g.target.x, g.target.y],
                version: g.version,
                by: g.by.clone(),
                cruise_alt_m: g.cruise_alt_m,
            })
            .collect()
    }

    /// Another site's word on the groups: each newer target is taken (and
    /// flown, when the group flies here), said once as a `group_target` event.
    pub(super) fn hear_groups(&mut self, site: &str, groups: &[SiteGroup], now_s: f64, out: &mut TickOutput) {
        for g in groups {
            let heard = GroupTarget {
                target: Vec2::new(g.target[0], g.target[1]),
                version: g.version,
                by: g.by.clone(),
                cruise_alt_m: g.cruise_alt_m,
            };
            if !heard.target.iter().all(|x| x.is_finite()) || !(heard.cruise_alt_m > 0.0) {
                continue;
            }
            if self.groups.get(&g.id).is_some_and(|ours| !heard.beats(ours)) {
                continue;
            }
            let known = self.groups.contains_key(&g.id);
            self.groups.insert(g.id, heard.clone());
            let flown = self.fly_target(g.id, heard.target);
            // A group first heard of at version 0 is news of no command.
            if known || heard.version > 0 {
                let by = if heard.by.is_empty() { site } else { heard.by.as_str() };
                out.events.push(
                    ev(
                        now_s,
                        K::GroupTarget,
                        None,
                        format!(
                            "group {}'s target is now [{:.1}, {:.1}], set at site {by} (version {}){}",
                            g.id,
                            g.target[0],
                            g.target[1],
                            heard.version,
                            if flown { "" } else { ": none of our vehicles flies in it" }
                        ),
                    )
                    .with(EventFacts {
                        group: Some(g.id),
                        applied: Some(CommandReply::Retargeted { group: g.id, target: g.target }),
                        ..Default::default()
                    }),
                );
            }
        }
    }

    /// `target`: a group's new target, a new version of it for every site.
    pub(super) fn set_target(
        &mut self,
        group: GroupId,
        target: [f64; 2],
    ) -> Result<CommandReply, CommandError> {
        let t = self.check_target(target)?;
        let Some(now) = self.groups.get(&group) else {
            return Err(CommandError::unknown(format!("unknown group {group}")));
        };
        let next = GroupTarget {
            target: t,
            version: now.version + 1,
            by: self.site.clone().unwrap_or_default(),
            cruise_alt_m: now.cruise_alt_m,
        };
        self.groups.insert(group, next);
        self.fly_target(group, t);
        Ok(CommandReply::Retargeted { group, target })
    }

    /// `uav` into group `g` (the nearest when `None`): a group of the
    /// mission that flies none of our vehicles yet (another site's) is made
    /// here with it, as the sites know it; the others' members join it as
    /// their owners report them in it.
    pub(super) fn join_swarm(&mut self, uav: UavId, g: Option<GroupId>) -> Result<GroupId, SwarmError> {
        match g.and_then(|g| Some((g, self.groups.get(&g)?))) {
            Some((g, known)) if !self.swarm.has_group(g) => {
                let spec =
                    GroupSpec { members: vec![uav], target: known.target, cruise_alt_m: known.cruise_alt_m };
                self.swarm.add_group_as(g, spec)
            }
            _ => self.swarm.join(uav, g),
        }
    }

    /// Flies `group` to `t` if it flies here: its members held by the
    /// safety logic (not by the operator) fly on, and a mission that had
    /// ended flies again. Whether the group flies here.
    fn fly_target(&mut self, group: GroupId, t: Vec2) -> bool {
        if self.swarm.set_target(group, t).is_err() {
            return false;
        }
        for v in self.vehicles.values_mut() {
            if self.swarm.group_of(v.uav()) == Some(group)
                && matches!(v.role(), Role::Hold { by: HeldBy::Mission, .. })
            {
                v.go(Role::Swarm);
            }
        }
        if matches!(self.phase, Phase::Ending | Phase::Done) {
            self.phase = Phase::Flying;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sites_mint_in_blocks_of_their_own_above_the_mission_files_ids() {
        let blocks: Vec<GroupId> = ["A", "B", "C", "north-field"].iter().map(|s| minted_block(s)).collect();
        for (i, b) in blocks.iter().enumerate() {
            assert!(*b >= MINTED_BASE && b % MINTED_BASE == 0, "{b}");
            assert!(b.checked_add(MINTED_BASE).is_some());
            assert!(blocks[i + 1..].iter().all(|o| o != b), "{blocks:?}");
        }
        assert_eq!(minted_block("A"), minted_block("A"), "the same on every site");
    }

    #[test]
    fn the_newer_version_wins_and_a_tie_goes_to_the_greater_site() {
        let t = |version, by: &str| GroupTarget {
            target: Vec2::zeros(),
            version,
            by: by.into(),
            cruise_alt_m: 10.0,
        };
        assert!(t(2, "A").beats(&t(1, "B")));
        assert!(t(1, "B").beats(&t(1, "A")));
        assert!(!t(1, "A").beats(&t(1, "A")));
        assert!(t(1, "A").beats(&t(0, "")));
    }
}
