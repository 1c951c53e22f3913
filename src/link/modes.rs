//! Flight mode numbers (HEARTBEAT.custom_mode) of ArduCopter and PX4: the
//! one definition both the link (which commands them) and the built-in
//! autopilots (which fly them) use, so the two can never disagree.

/// ArduCopter custom modes.
pub mod copter {
    /// STABILIZE: the mode ArduCopter boots in.
    pub const STABILIZE: u32 = 0;
    /// ALT_HOLD.
    pub const ALT_HOLD: u32 = 2;
    /// GUIDED: external position/velocity targets (SET_POSITION_TARGET_*).
    pub const GUIDED: u32 = 4;
    /// LOITER: hold position (needs GPS).
    pub const LOITER: u32 = 5;
    /// RTL: return to launch and land.
    pub const RTL: u32 = 6;
    /// LAND: land here and disarm.
    pub const LAND: u32 = 9;
    /// POSHOLD: hold position.
    pub const POSHOLD: u32 = 16;
    /// BRAKE: stop and hold.
    pub const BRAKE: u32 = 17;
}

/// PX4 custom modes: main_mode << 16 | sub_mode << 24.
pub mod px4 {
    /// PX4 custom_mode from main and sub mode.
    pub const fn custom(main: u32, sub: u32) -> u32 {
        (main << 16) | (sub << 24)
    }
    /// Main mode AUTO.
    pub const MAIN_AUTO: u32 = 4;
    /// Main mode OFFBOARD.
    pub const MAIN_OFFBOARD: u32 = 6;
    /// MANUAL.
    pub const MANUAL: u32 = custom(1, 0);
    /// POSCTL.
    pub const POSCTL: u32 = custom(3, 0);
    /// OFFBOARD (393216).
    pub const OFFBOARD: u32 = custom(MAIN_OFFBOARD, 0);
    /// AUTO.TAKEOFF.
    pub const AUTO_TAKEOFF: u32 = custom(MAIN_AUTO, 2);
    /// AUTO.LOITER, PX4's hold mode.
    pub const AUTO_LOITER: u32 = custom(MAIN_AUTO, 3);
    /// AUTO.RTL.
    pub const AUTO_RTL: u32 = custom(MAIN_AUTO, 5);
    /// AUTO.LAND.
    pub const AUTO_LAND: u32 = custom(MAIN_AUTO, 6);
    /// AUTO.TAKEOFF (the built-in autopilot's short name).
    pub const TAKEOFF: u32 = AUTO_TAKEOFF;
    /// AUTO.LOITER (the built-in autopilot's short name: PX4 calls it Hold).
    pub const HOLD: u32 = AUTO_LOITER;
    /// AUTO.RTL (the built-in autopilot's short name).
    pub const RTL: u32 = AUTO_RTL;
    /// AUTO.LAND (the built-in autopilot's short name).
    pub const LAND: u32 = AUTO_LAND;
}
