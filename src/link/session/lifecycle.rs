//! The lifecycle, derived from facts at each step rather than driven by transitions.

use super::Operation;

/// A vehicle's place in the lifecycle of docs/ARCHITECTURE.md.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Lifecycle {
    /// Expected from config, no heartbeat yet.
    Waiting,
    /// Heartbeat seen, autopilot known.
    Discovered,
    /// Message intervals requested and the EKF origin known.
    Configured,
    /// Configured, with a fresh position that its estimator (when it reports
    /// one) vouches for: armable as far as we can tell.
    Ready,
    /// Armed, on the ground.
    Armed,
    /// Armed and climbed to the takeoff altitude; not yet streaming targets.
    Airborne,
    /// In GUIDED / OFFBOARD, following our setpoints.
    InSwarm,
    /// In a hold mode we asked for.
    Holding,
    /// Landing (LAND or RTL), by our request.
    Landing,
    /// Disarmed after a flight.
    Landed,
    /// Link timeout: a failure for the swarm.
    Lost,
    /// Heartbeat back after a loss; rejoins only when the operator allows.
    Recovered,
    /// Someone else changed the mode; we never switch it back.
    Preempted,
}

/// The facts the lifecycle is derived from.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Facts {
    pub(super) discovered: bool,
    pub(super) lost: bool,
    pub(super) recovered: bool,
    pub(super) preempted: bool,
    pub(super) armed: bool,
    pub(super) flying: bool,
    pub(super) has_flown: bool,
    pub(super) in_swarm: bool,
    /// Intervals requested and a frame map.
    pub(super) configured: bool,
    pub(super) fresh_position: bool,
    /// The estimator's last report says its horizontal position is not
    /// usable. A PX4 SIH sends LOCAL_POSITION_NED from boot while its EKF
    /// has not fused GPS yet (about 35 s, longer under load;
    /// ESTIMATOR_STATUS: no absolute position, constant-position mode), and
    /// that position drifts, 20-150 m by 40 s in CI: Ready on the position
    /// alone had the pre-flight check refuse it as outside the geofence.
    pub(super) estimate_bad: bool,
    pub(super) op: Option<Operation>,
    pub(super) custom_mode: Option<u32>,
    pub(super) controlled_mode: Option<u32>,
    /// The stack's hold, land and RTL mode numbers.
    pub(super) hold_mode: u32,
    pub(super) land_mode: u32,
    pub(super) rtl_mode: u32,
}

impl Lifecycle {
    /// The lifecycle the facts say. Side states (lost, recovered, preempted)
    /// come first: they stay until the operator acts.
    pub(super) fn derive(f: &Facts) -> Lifecycle {
        if !f.discovered {
            Lifecycle::Waiting
        } else if f.lost {
            Lifecycle::Lost
        } else if f.recovered {
            Lifecycle::Recovered
        } else if f.preempted {
            if !f.armed && f.has_flown {
                Lifecycle::Landed
            } else {
                Lifecycle::Preempted
            }
        } else if f.armed {
            Self::derive_armed(f)
        } else if f.has_flown {
            Lifecycle::Landed
        } else if f.configured && f.fresh_position && !f.estimate_bad {
            Lifecycle::Ready
        } else if f.configured {
            Lifecycle::Configured
        } else {
            Lifecycle::Discovered
        }
    }

    fn derive_armed(f: &Facts) -> Lifecycle {
        match f.op {
            Some(Operation::Land | Operation::Rtl) => Lifecycle::Landing,
            Some(Operation::Hold) => Lifecycle::Holding,
            _ if f.custom_mode.is_some()
                && (f.custom_mode == Some(f.hold_mode))
                && f.flying
                && f.controlled_mode == f.custom_mode
                && !f.in_swarm =>
            {
                Lifecycle::Holding
            }
            _ if f.controlled_mode.is_some()
                && (f.controlled_mode == Some(f.land_mode) || f.controlled_mode == Some(f.rtl_mode)) =>
            {
                Lifecycle::Landing
            }
            _ if f.in_swarm => Lifecycle::InSwarm,
            _ if f.flying && f.op != Some(Operation::Launch) => Lifecycle::Airborne,
            _ => Lifecycle::Armed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ground() -> Facts {
        Facts { discovered: true, hold_mode: 5, land_mode: 9, rtl_mode: 6, ..Facts::default() }
    }

    #[test]
    fn on_the_ground_from_waiting_to_ready() {
        assert_eq!(Lifecycle::derive(&Facts::default()), Lifecycle::Waiting);
        let mut f = ground();
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Discovered);
        f.configured = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Configured);
        f.fresh_position = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Ready);
        f.estimate_bad = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Configured, "a position its estimator disowns");
        f.armed = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Armed, "in the air the mission judges the estimate");
    }

    #[test]
    fn in_the_air_the_mode_we_set_says_which() {
        let mut f = Facts { armed: true, configured: true, fresh_position: true, ..ground() };
        f.op = Some(Operation::Launch);
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Armed);
        f.flying = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Armed, "launch not finished");
        f.op = None;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Airborne);
        f.in_swarm = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::InSwarm);
        f.in_swarm = false;
        f.custom_mode = Some(5);
        f.controlled_mode = Some(5);
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Holding);
        f.custom_mode = Some(6);
        f.controlled_mode = Some(6);
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Landing);
    }

    #[test]
    fn side_states_come_first_and_preempted_ends_landed() {
        let mut f = Facts { armed: true, flying: true, has_flown: true, in_swarm: true, ..ground() };
        f.preempted = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Preempted);
        f.armed = false;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Landed);
        f.recovered = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Recovered);
        f.lost = true;
        assert_eq!(Lifecycle::derive(&f), Lifecycle::Lost);
    }
}
