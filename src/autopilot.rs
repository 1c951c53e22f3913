//! The MAVLink vocabulary of the two flight stacks we fly: which autopilot a
//! vehicle runs, its flight mode numbers (HEARTBEAT.custom_mode) and their
//! names, and PX4's main/sub mode split.
//!
//! One definition, used by the link's sessions (which command the modes)
//! and the built-in autopilots (which fly them), so the two can never
//! disagree. The numbers are ArduCopter's `Copter::Mode::Number` and PX4's
//! `px4_custom_mode.h` (docs/PROTOCOL.md, "Commands").

use mavlink::dialects::ardupilotmega::MavAutopilot;
use serde::{Deserialize, Serialize};

/// A flight stack: what a vehicle's HEARTBEAT.autopilot names, and which
/// firmware a built-in vehicle imitates. Config files and the CLI spell it
/// `ardupilot` or `px4`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Autopilot {
    /// ArduPilot Copter (MAV_AUTOPILOT_ARDUPILOTMEGA, 3).
    ArduPilot,
    /// PX4 multicopter (MAV_AUTOPILOT_PX4, 12).
    Px4,
}

/// Where a vehicle goes when it leaves the mission on a failsafe (its
/// battery low, its own fence breached): config files spell it `rtl` or
/// `land`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FailsafeAction {
    /// Return to launch (ArduPilot RTL, PX4 AUTO.RTL).
    Rtl,
    /// Land where it is.
    Land,
}

impl Autopilot {
    /// The stack a HEARTBEAT.autopilot names, if it is one we speak.
    pub fn from_heartbeat(a: MavAutopilot) -> Option<Self> {
        match a {
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Some(Self::ArduPilot),
            MavAutopilot::MAV_AUTOPILOT_PX4 => Some(Self::Px4),
            _ => None,
        }
    }

    /// HEARTBEAT.autopilot for this stack.
    pub fn to_heartbeat(self) -> MavAutopilot {
        match self {
            Self::ArduPilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            Self::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
        }
    }

    /// The name config files, the CLI and the API use: `ardupilot` or `px4`.
    pub fn name(self) -> &'static str {
        match self {
            Self::ArduPilot => "ardupilot",
            Self::Px4 => "px4",
        }
    }

    /// The parameter that says what the vehicle does when its ground
    /// station falls silent: ArduPilot `FS_GCS_ENABLE`, PX4 `NAV_DLL_ACT`;
    /// 0 in either is no failsafe at all.
    pub const fn gcs_failsafe_param(self) -> &'static str {
        match self {
            Self::ArduPilot => "FS_GCS_ENABLE",
            Self::Px4 => "NAV_DLL_ACT",
        }
    }

    /// The mode that flies external SET_POSITION_TARGET_* setpoints:
    /// ArduCopter GUIDED, PX4 OFFBOARD.
    pub const fn guided_mode(self) -> u32 {
        match self {
            Self::ArduPilot => copter::GUIDED,
            Self::Px4 => px4::OFFBOARD,
        }
    }

    /// The mode that holds position (a pilot's RC takeover, our exit hold):
    /// ArduCopter LOITER, PX4 AUTO.LOITER.
    pub const fn hold_mode(self) -> u32 {
        match self {
            Self::ArduPilot => copter::LOITER,
            Self::Px4 => px4::AUTO_LOITER,
        }
    }

    /// The mode that lands where it is: ArduCopter LAND, PX4 AUTO.LAND.
    pub const fn land_mode(self) -> u32 {
        match self {
            Self::ArduPilot => copter::LAND,
            Self::Px4 => px4::AUTO_LAND,
        }
    }

    /// The mode that returns to launch: ArduCopter RTL, PX4 AUTO.RTL.
    pub const fn rtl_mode(self) -> u32 {
        match self {
            Self::ArduPilot => copter::RTL,
            Self::Px4 => px4::AUTO_RTL,
        }
    }

    /// MAV_CMD_DO_SET_MODE param2 and param3 for `custom_mode` (param1 is
    /// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED): ArduPilot takes the mode number
    /// in param2, PX4 its main mode in param2 and its sub mode in param3.
    pub fn set_mode_params(self, custom_mode: u32) -> (f32, f32) {
        match self {
            Self::ArduPilot => (custom_mode as f32, 0.0),
            Self::Px4 => (px4::main_mode(custom_mode) as f32, px4::sub_mode(custom_mode) as f32),
        }
    }

    /// A mode's name for logs and the API (`GUIDED`, `AUTO.LOITER`; an
    /// unknown number as `MODE(n)` / `PX4(main.sub)`).
    pub fn mode_name(self, custom_mode: u32) -> String {
        match self {
            Self::ArduPilot => match name_of(copter::NAMES, custom_mode) {
                Some(n) => n.to_string(),
                None => format!("MODE({custom_mode})"),
            },
            Self::Px4 => px4::name(custom_mode),
        }
    }

    /// The custom_mode a mode name stands for (the inverse of
    /// [`mode_name`](Self::mode_name) for the named modes; case-insensitive).
    pub fn mode_number(self, name: &str) -> Option<u32> {
        let table = match self {
            Self::ArduPilot => copter::NAMES,
            Self::Px4 => px4::NAMES,
        };
        table.iter().find(|(_, n)| n.eq_ignore_ascii_case(name)).map(|(m, _)| *m)
    }
}

fn name_of(table: &[(u32, &'static str)], custom_mode: u32) -> Option<&'static str> {
    table.iter().find(|(m, _)| *m == custom_mode).map(|(_, n)| *n)
}

/// ArduCopter custom modes (`Copter::Mode::Number`).
pub mod copter {
    /// STABILIZE: the mode ArduCopter boots in.
    pub const STABILIZE: u32 = 0;
    /// ACRO.
    pub const ACRO: u32 = 1;
    /// ALT_HOLD.
    pub const ALT_HOLD: u32 = 2;
    /// AUTO: the onboard mission.
    pub const AUTO: u32 = 3;
    /// GUIDED: external position/velocity targets (SET_POSITION_TARGET_*).
    pub const GUIDED: u32 = 4;
    /// LOITER: hold position (needs GPS).
    pub const LOITER: u32 = 5;
    /// RTL: return to launch and land.
    pub const RTL: u32 = 6;
    /// CIRCLE.
    pub const CIRCLE: u32 = 7;
    /// LAND: land here and disarm.
    pub const LAND: u32 = 9;
    /// POSHOLD: hold position.
    pub const POSHOLD: u32 = 16;
    /// BRAKE: stop and hold.
    pub const BRAKE: u32 = 17;

    /// Every mode above with its name, as ArduPilot's GCS messages spell it.
    pub const NAMES: &[(u32, &str)] = &[
        (STABILIZE, "STABILIZE"),
        (ACRO, "ACRO"),
        (ALT_HOLD, "ALT_HOLD"),
        (AUTO, "AUTO"),
        (GUIDED, "GUIDED"),
        (LOITER, "LOITER"),
        (RTL, "RTL"),
        (CIRCLE, "CIRCLE"),
        (LAND, "LAND"),
        (POSHOLD, "POSHOLD"),
        (BRAKE, "BRAKE"),
    ];
}

/// PX4 custom modes: `main_mode << 16 | sub_mode << 24` (`px4_custom_mode.h`).
/// The split is here and nowhere else.
pub mod px4 {
    /// PX4 custom_mode from a main and a sub mode.
    pub const fn custom(main: u32, sub: u32) -> u32 {
        ((main & 0xFF) << 16) | ((sub & 0xFF) << 24)
    }
    /// The main mode of a PX4 custom_mode.
    pub const fn main_mode(custom_mode: u32) -> u32 {
        (custom_mode >> 16) & 0xFF
    }
    /// The sub mode of a PX4 custom_mode (AUTO's: takeoff, loiter, ...).
    pub const fn sub_mode(custom_mode: u32) -> u32 {
        (custom_mode >> 24) & 0xFF
    }

    /// Main mode MANUAL.
    pub const MAIN_MANUAL: u32 = 1;
    /// Main mode ALTCTL.
    pub const MAIN_ALTCTL: u32 = 2;
    /// Main mode POSCTL.
    pub const MAIN_POSCTL: u32 = 3;
    /// Main mode AUTO (its sub modes below).
    pub const MAIN_AUTO: u32 = 4;
    /// Main mode ACRO.
    pub const MAIN_ACRO: u32 = 5;
    /// Main mode OFFBOARD.
    pub const MAIN_OFFBOARD: u32 = 6;
    /// Main mode STABILIZED.
    pub const MAIN_STABILIZED: u32 = 7;
    /// AUTO sub mode TAKEOFF.
    pub const SUB_TAKEOFF: u32 = 2;
    /// AUTO sub mode LOITER (PX4's "Hold").
    pub const SUB_LOITER: u32 = 3;
    /// AUTO sub mode MISSION.
    pub const SUB_MISSION: u32 = 4;
    /// AUTO sub mode RTL ("Return").
    pub const SUB_RTL: u32 = 5;
    /// AUTO sub mode LAND.
    pub const SUB_LAND: u32 = 6;

    /// MANUAL.
    pub const MANUAL: u32 = custom(MAIN_MANUAL, 0);
    /// ALTCTL.
    pub const ALTCTL: u32 = custom(MAIN_ALTCTL, 0);
    /// POSCTL.
    pub const POSCTL: u32 = custom(MAIN_POSCTL, 0);
    /// OFFBOARD (393216).
    pub const OFFBOARD: u32 = custom(MAIN_OFFBOARD, 0);
    /// STABILIZED.
    pub const STABILIZED: u32 = custom(MAIN_STABILIZED, 0);
    /// AUTO.TAKEOFF.
    pub const AUTO_TAKEOFF: u32 = custom(MAIN_AUTO, SUB_TAKEOFF);
    /// AUTO.LOITER, PX4's hold mode.
    pub const AUTO_LOITER: u32 = custom(MAIN_AUTO, SUB_LOITER);
    /// AUTO.MISSION.
    pub const AUTO_MISSION: u32 = custom(MAIN_AUTO, SUB_MISSION);
    /// AUTO.RTL.
    pub const AUTO_RTL: u32 = custom(MAIN_AUTO, SUB_RTL);
    /// AUTO.LAND.
    pub const AUTO_LAND: u32 = custom(MAIN_AUTO, SUB_LAND);
    /// AUTO.TAKEOFF under the name QGroundControl shows ("Takeoff").
    pub const TAKEOFF: u32 = AUTO_TAKEOFF;
    /// AUTO.LOITER under the name QGroundControl shows ("Hold").
    pub const HOLD: u32 = AUTO_LOITER;
    /// AUTO.RTL under the name QGroundControl shows ("Return").
    pub const RTL: u32 = AUTO_RTL;
    /// AUTO.LAND under the name QGroundControl shows ("Land").
    pub const LAND: u32 = AUTO_LAND;

    /// The named modes, as PX4's commander spells them.
    pub const NAMES: &[(u32, &str)] = &[
        (MANUAL, "MANUAL"),
        (ALTCTL, "ALTCTL"),
        (POSCTL, "POSCTL"),
        (AUTO_TAKEOFF, "AUTO.TAKEOFF"),
        (AUTO_LOITER, "AUTO.LOITER"),
        (AUTO_MISSION, "AUTO.MISSION"),
        (AUTO_RTL, "AUTO.RTL"),
        (AUTO_LAND, "AUTO.LAND"),
        (custom(MAIN_AUTO, 0), "AUTO"),
        (custom(MAIN_ACRO, 0), "ACRO"),
        (OFFBOARD, "OFFBOARD"),
        (STABILIZED, "STABILIZED"),
    ];

    /// A PX4 mode's name: main modes other than AUTO by their main mode
    /// alone (PX4 ignores their sub mode), AUTO by its sub mode.
    pub(super) fn name(custom_mode: u32) -> String {
        let (main, sub) = (main_mode(custom_mode), sub_mode(custom_mode));
        let key = match main {
            MAIN_AUTO if super::name_of(NAMES, custom(main, sub)).is_some() => custom(main, sub),
            _ => custom(main, 0),
        };
        match super::name_of(NAMES, key) {
            Some(n) => n.to_string(),
            None => format!("PX4({main}.{sub})"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_split_round_trips() {
        for main in 0..=8 {
            for sub in 0..=8 {
                let m = px4::custom(main, sub);
                assert_eq!((px4::main_mode(m), px4::sub_mode(m)), (main, sub));
            }
        }
        assert_eq!(px4::OFFBOARD, 393_216);
        assert_eq!(px4::AUTO_LOITER, 0x0304_0000);
    }

    #[test]
    fn names_are_the_ones_logs_and_the_api_always_showed() {
        let ap = Autopilot::ArduPilot;
        assert_eq!(ap.mode_name(copter::GUIDED), "GUIDED");
        assert_eq!(ap.mode_name(copter::BRAKE), "BRAKE");
        assert_eq!(ap.mode_name(8), "MODE(8)");
        let px = Autopilot::Px4;
        assert_eq!(px.mode_name(px4::OFFBOARD), "OFFBOARD");
        assert_eq!(px.mode_name(px4::AUTO_LOITER), "AUTO.LOITER");
        assert_eq!(px.mode_name(px4::custom(4, 7)), "AUTO");
        assert_eq!(px.mode_name(px4::custom(3, 5)), "POSCTL");
        assert_eq!(px.mode_name(px4::custom(9, 1)), "PX4(9.1)");
    }

    #[test]
    fn every_named_mode_maps_back_to_its_number() {
        for ap in [Autopilot::ArduPilot, Autopilot::Px4] {
            let table = if ap == Autopilot::Px4 { px4::NAMES } else { copter::NAMES };
            for (m, n) in table {
                assert_eq!(ap.mode_name(*m), *n);
                assert_eq!(ap.mode_number(n), Some(*m), "{n}");
                assert_eq!(ap.mode_number(&n.to_lowercase()), Some(*m), "{n}");
            }
            assert_eq!(ap.mode_number("NO_SUCH_MODE"), None);
        }
    }

    #[test]
    fn set_mode_params_split_px4_modes() {
        assert_eq!(Autopilot::Px4.set_mode_params(px4::AUTO_RTL), (4.0, 5.0));
        assert_eq!(Autopilot::Px4.set_mode_params(px4::OFFBOARD), (6.0, 0.0));
        assert_eq!(Autopilot::ArduPilot.set_mode_params(copter::BRAKE), (17.0, 0.0));
    }

    #[test]
    fn names_on_disk_and_on_the_wire() {
        for ap in [Autopilot::ArduPilot, Autopilot::Px4] {
            assert_eq!(crate::files::parse_name::<Autopilot>(ap.name()), Ok(ap));
            assert_eq!(Autopilot::from_heartbeat(ap.to_heartbeat()), Some(ap));
        }
        assert_eq!(Autopilot::from_heartbeat(MavAutopilot::MAV_AUTOPILOT_GENERIC), None);
    }
}
