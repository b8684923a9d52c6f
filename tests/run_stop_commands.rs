//! The commands `subtrack run`'s safe stop sends (`Link::hold_command`,
//! `Link::disarm_command`), for each autopilot profile, against the simulated firmware
//! (PX4 `rover_differential` and ArduPilot Rover, written from their sources): Hold is
//! the firmware's own Hold mode (PX4 AUTO.LOITER, ArduPilot HOLD = 4), and the disarm
//! disarms. The end-to-end test (`run_follow.rs`) covers PX4 over UDP.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use subtrack_bridge::common::MavMessage;
use subtrack_bridge::link::{Link, LinkConfig};
use subtrack_bridge::profile::ARDUPILOT_ROVER_HOLD;
use subtrack_bridge::sim::{SimAutopilot, SimConfig, SimFirmware};
use subtrack_bridge::{AutopilotKind, Codec, Profile, Px4Mode};

fn deliver(ap: &mut SimAutopilot, t: u64, m: &MavMessage) {
    let mut codec = Codec::new(1, 191, None);
    ap.handle_bytes(t, codec.encode(t, m).as_bytes());
}

#[test]
fn hold_and_disarm_reach_each_firmware_as_its_own_hold_and_a_disarm() {
    for (kind, fw, drive, hold) in [
        (
            AutopilotKind::Px4Rover,
            SimFirmware::Px4Rover,
            Px4Mode::OFFBOARD.to_custom_mode(),
            Px4Mode::HOLD.to_custom_mode(),
        ),
        (
            AutopilotKind::ArduPilotRover,
            SimFirmware::ArduPilotRover,
            15,
            ARDUPILOT_ROVER_HOLD,
        ),
    ] {
        let link = Link::new(LinkConfig {
            profile: Profile::new(kind),
            ..LinkConfig::default()
        })
        .unwrap();
        let mut ap = SimAutopilot::new(SimConfig::for_firmware(fw));
        // Armed as an operator would (param1 = 1), in Hold, then put in the drive mode.
        let mut arm = link.disarm_command();
        if let MavMessage::COMMAND_LONG(c) = &mut arm {
            c.param1 = 1.0;
        }
        deliver(&mut ap, 1_000, &arm);
        assert!(ap.armed(), "{kind:?}: armed");
        ap.set_custom_mode(drive);
        assert!(ap.in_drive_mode(), "{kind:?}: set up in its drive mode");
        deliver(&mut ap, 2_000, &link.hold_command());
        assert_eq!(ap.custom_mode(), hold, "{kind:?}: the firmware's Hold");
        assert!(!ap.in_drive_mode(), "{kind:?}: out of the drive mode");
        deliver(&mut ap, 3_000, &link.disarm_command());
        assert!(!ap.armed(), "{kind:?}: disarmed");
    }
}
