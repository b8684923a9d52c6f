//! PX4's custom flight modes, as carried in `HEARTBEAT.custom_mode` and set with
//! `MAV_CMD_DO_SET_MODE`.
//!
//! PX4 packs its mode into the 32-bit `custom_mode` as `main_mode` in bits 16..23 and
//! `sub_mode` in bits 24..31 (`union px4_custom_mode` in PX4's `px4_custom_mode.h`); bits
//! 0..15 are reserved. OFFBOARD is main mode 6 with sub mode 0.

/// PX4 main mode OFFBOARD.
pub const MAIN_MODE_OFFBOARD: u8 = 6;
/// PX4 main mode AUTO (its sub modes include LOITER, which is PX4's "Hold").
pub const MAIN_MODE_AUTO: u8 = 4;
/// PX4 AUTO sub mode LOITER (shown as "Hold").
pub const SUB_MODE_AUTO_LOITER: u8 = 3;

/// A PX4 custom mode split into its main and sub mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Px4Mode {
    /// Main mode (1 MANUAL … 6 OFFBOARD …).
    pub main: u8,
    /// Sub mode (meaningful for AUTO and POSCTL).
    pub sub: u8,
}

impl Px4Mode {
    /// OFFBOARD.
    pub const OFFBOARD: Self = Self {
        main: MAIN_MODE_OFFBOARD,
        sub: 0,
    };
    /// AUTO.LOITER ("Hold"), where PX4's offboard-loss failsafe puts a rover by default.
    pub const HOLD: Self = Self {
        main: MAIN_MODE_AUTO,
        sub: SUB_MODE_AUTO_LOITER,
    };

    /// Splits a HEARTBEAT `custom_mode`.
    pub const fn from_custom_mode(custom_mode: u32) -> Self {
        Self {
            main: (custom_mode >> 16) as u8,
            sub: (custom_mode >> 24) as u8,
        }
    }

    /// Packs the mode into a HEARTBEAT `custom_mode`.
    pub const fn to_custom_mode(self) -> u32 {
        ((self.main as u32) << 16) | ((self.sub as u32) << 24)
    }

    /// True for OFFBOARD.
    pub const fn is_offboard(self) -> bool {
        self.main == MAIN_MODE_OFFBOARD
    }

    /// PX4's name for the mode, as QGroundControl shows it.
    pub fn name(self) -> &'static str {
        match (self.main, self.sub) {
            (1, _) => "MANUAL",
            (2, _) => "ALTCTL",
            (3, 1) => "POSCTL.ORBIT",
            (3, 2) => "POSCTL.SLOW",
            (3, _) => "POSCTL",
            (4, 1) => "AUTO.READY",
            (4, 2) => "AUTO.TAKEOFF",
            (4, 3) => "AUTO.LOITER",
            (4, 4) => "AUTO.MISSION",
            (4, 5) => "AUTO.RTL",
            (4, 6) => "AUTO.LAND",
            (4, 8) => "AUTO.FOLLOW_TARGET",
            (4, 9) => "AUTO.PRECLAND",
            (4, 10) => "AUTO.VTOL_TAKEOFF",
            (4, _) => "AUTO",
            (5, _) => "ACRO",
            (6, _) => "OFFBOARD",
            (7, _) => "STABILIZED",
            (8, _) => "RATTITUDE",
            (9, _) => "SIMPLE",
            (10, _) => "TERMINATION",
            _ => "UNKNOWN",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offboard_round_trip_and_bit_layout() {
        assert_eq!(Px4Mode::OFFBOARD.to_custom_mode(), 0x0006_0000);
        assert_eq!(Px4Mode::from_custom_mode(0x0006_0000), Px4Mode::OFFBOARD);
        assert_eq!(Px4Mode::HOLD.to_custom_mode(), 0x0304_0000);
        assert_eq!(Px4Mode::from_custom_mode(0x0304_0000).name(), "AUTO.LOITER");
        assert!(Px4Mode::from_custom_mode(6 << 16).is_offboard());
        assert_eq!(Px4Mode::from_custom_mode(0).name(), "UNKNOWN");
    }
}
