//! Every UAV the swarm knows, in a flat table of slots that never change,
//! with a fast hash index from the id; and what the controller keeps per
//! UAV (standing, group, trail, backtrack, last command). Apart because the
//! tick works on slots, not ids, and the table's one invariant (a slot is
//! never reused or moved) is what makes the per-tick slot cache safe.

use super::{GroupId, UavId, UavStatus};
use crate::frame::Vec2;
use std::collections::{HashMap, VecDeque};

/// One member's backtrack (paper step 4), kept with the member.
#[derive(Debug, Clone, Copy)]
pub(super) struct Backtrack {
    /// The member's own backtrack point (paper step 4).
    pub(super) target_index: usize,
    /// Where the member is along its trail (its nearest trail point).
    pub(super) next_index: usize,
    /// The trail point it is pulled toward.
    pub(super) aim_index: usize,
    /// Whether it has reached its own backtrack point.
    pub(super) done: bool,
}

#[derive(Debug, Clone)]
pub(super) struct Uav {
    pub(super) status: UavStatus,
    pub(super) group: Option<GroupId>,
    pub(super) in_formation: bool,
    /// Its cluster: an index into its group's `clusters`, once its group
    /// has placed it (see `Swarm::assign_clusters`).
    pub(super) cluster: Option<u32>,
    pub(super) last_pos: Option<Vec2>,
    pub(super) cmd_vel: Option<Vec2>,
    pub(super) trail: VecDeque<Vec2>,
    pub(super) backtrack: Option<Backtrack>,
    /// Flown by another site (`Swarm::set_remote`): it counts toward its
    /// group's core and arrival and repels the others, but gets no setpoint.
    pub(super) remote: bool,
}

impl Uav {
    pub(super) fn new() -> Self {
        Self {
            status: UavStatus::Idle,
            group: None,
            in_formation: false,
            cluster: None,
            last_pos: None,
            cmd_vel: None,
            trail: VecDeque::new(),
            backtrack: None,
            remote: false,
        }
    }
}

/// A fast, deterministic hasher for UAV ids (the per-tick lookups of a
/// large swarm; SipHash's DoS resistance buys nothing for our own ids).
#[derive(Debug, Default, Clone, Copy)]
struct IdHasher(u64);

impl std::hash::Hasher for IdHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.0 = (self.0.rotate_left(5) ^ u64::from(*b)).wrapping_mul(0x517c_c1b7_2722_0a95);
        }
    }
    fn write_u32(&mut self, n: u32) {
        self.0 = (self.0.rotate_left(5) ^ u64::from(n)).wrapping_mul(0x517c_c1b7_2722_0a95);
    }
}

type IdMap<V> = HashMap<UavId, V, std::hash::BuildHasherDefault<IdHasher>>;

/// Every known UAV, in a flat table addressed by a slot that never changes
/// (UAVs are never forgotten), with a hash index from the id. The tick
/// looks each state's id up once and then works on slots; the other paths
/// use the map-like `get` / `get_mut` / `entry`.
#[derive(Debug, Clone, Default)]
pub(super) struct UavTable {
    index: IdMap<u32>,
    pub(super) ids: Vec<UavId>,
    pub(super) uavs: Vec<Uav>,
}

/// The `entry(id).or_insert_with(f)` idiom of a map, for [`UavTable`].
pub(super) struct UavEntry<'a> {
    table: &'a mut UavTable,
    id: UavId,
}

impl<'a> UavEntry<'a> {
    pub(super) fn or_insert_with(self, f: impl FnOnce() -> Uav) -> &'a mut Uav {
        let k = self.table.slot_or_insert_with(self.id, f);
        &mut self.table.uavs[k]
    }
}

impl UavTable {
    pub(super) fn slot(&self, id: UavId) -> Option<usize> {
        self.index.get(&id).map(|&k| k as usize)
    }

    pub(super) fn slot_or_insert_with(&mut self, id: UavId, f: impl FnOnce() -> Uav) -> usize {
        let next = self.uavs.len() as u32;
        let k = *self.index.entry(id).or_insert(next);
        if k == next {
            self.ids.push(id);
            self.uavs.push(f());
        }
        k as usize
    }

    pub(super) fn get(&self, id: &UavId) -> Option<&Uav> {
        self.slot(*id).map(|k| &self.uavs[k])
    }

    pub(super) fn get_mut(&mut self, id: &UavId) -> Option<&mut Uav> {
        self.slot(*id).map(|k| &mut self.uavs[k])
    }

    pub(super) fn entry(&mut self, id: UavId) -> UavEntry<'_> {
        UavEntry { table: self, id }
    }

    pub(super) fn contains_key(&self, id: &UavId) -> bool {
        self.index.contains_key(id)
    }

    pub(super) fn keys(&self) -> impl Iterator<Item = &UavId> + '_ {
        self.ids.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::hash::Hasher;

    #[test]
    fn slots_are_stable_and_never_reused() {
        let mut t = UavTable::default();
        let a = t.slot_or_insert_with(50, Uav::new);
        let b = t.slot_or_insert_with(7, Uav::new);
        assert_eq!((a, b), (0, 1));
        t.entry(7).or_insert_with(|| panic!("7 is known")).in_formation = true;
        assert_eq!(t.slot_or_insert_with(7, || panic!("7 is known")), 1);
        assert_eq!(t.slot(50), Some(0));
        assert_eq!(t.slot(8), None);
        assert!(t.get(&7).is_some_and(|u| u.in_formation));
        assert!(t.get(&50).is_some_and(|u| !u.in_formation));
        t.entry(9).or_insert_with(Uav::new);
        assert_eq!(t.keys().copied().collect::<Vec<_>>(), vec![50, 7, 9]);
        assert_eq!(t.slot(9), Some(2));
        assert!(t.contains_key(&9) && !t.contains_key(&10));
    }

    #[test]
    fn id_hasher_is_deterministic_and_spreads_ids() {
        let h = |n: u32| {
            let mut s = IdHasher::default();
            s.write_u32(n);
            s.finish()
        };
        assert_eq!(h(12), h(12));
        let mut all: Vec<u64> = (0..1000).map(h).collect();
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), 1000);
    }
}
