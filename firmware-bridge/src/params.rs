//! Reading the PX4 rover's yaw-controller gains from the autopilot itself
//! (`PARAM_REQUEST_READ` → `PARAM_VALUE`, as PX4's `MavlinkParametersManager` answers a
//! request by name), so the heading lead the link sends matches the firmware's loop and
//! not a copy in the config. The config's gains stay in use until the autopilot answers,
//! and when it never does.

use mavlink::dialects::common::{MavMessage, PARAM_REQUEST_READ_DATA, PARAM_VALUE_DATA};

use crate::profile::Px4RoverGains;
use subtrack_core::TimeUs;

/// The parameters read, in the order asked: `RO_YAW_P` (1/s) and `RO_YAW_RATE_LIM`
/// (degrees per second in PX4; radians per second in [`Px4RoverGains`]).
pub const GAIN_PARAMS: [&str; 2] = ["RO_YAW_P", "RO_YAW_RATE_LIM"];

/// Requests per parameter before the link gives up and keeps the config's value.
pub const GAIN_REQUEST_ATTEMPTS: u8 = 3;

/// Time between two requests of the same parameter.
pub const GAIN_REQUEST_RETRY_US: u64 = 1_000_000;

/// What became of one gain's read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
enum Read {
    /// Still asking: `sent` requests so far.
    #[default]
    Asking,
    /// The autopilot answered.
    Answered,
    /// No answer after every attempt.
    GaveUp,
}

/// The state of the gain reads of one connection.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct GainReads {
    read: [Read; 2],
    sent: [u8; 2],
    next_us: TimeUs,
}

/// What [`GainReads::due`] asks the link to do.
pub(crate) enum GainStep {
    /// Send this request (the parameter's index in [`GAIN_PARAMS`]).
    Request(usize),
    /// This parameter was never answered: keep the config's value and say so.
    GaveUp(usize),
}

impl GainReads {
    /// The next thing to do at `t`, if any: one request per call, retried every
    /// [`GAIN_REQUEST_RETRY_US`].
    pub(crate) fn due(&mut self, t: TimeUs) -> Option<GainStep> {
        if t < self.next_us {
            return None;
        }
        let i = self.read.iter().position(|r| *r == Read::Asking)?;
        if self.sent[i] >= GAIN_REQUEST_ATTEMPTS {
            self.read[i] = Read::GaveUp;
            return Some(GainStep::GaveUp(i));
        }
        self.sent[i] += 1;
        self.next_us = t.saturating_add(GAIN_REQUEST_RETRY_US);
        Some(GainStep::Request(i))
    }

    /// Records an answer; the index of the parameter in [`GAIN_PARAMS`] when it is one
    /// of ours and not answered before.
    pub(crate) fn answered(&mut self, p: &PARAM_VALUE_DATA) -> Option<usize> {
        let name = p.param_id.to_str().ok()?;
        let i = GAIN_PARAMS.iter().position(|n| *n == name)?;
        if self.read[i] == Read::Answered {
            return None;
        }
        self.read[i] = Read::Answered;
        // The next parameter is asked at once.
        self.next_us = 0;
        Some(i)
    }
}

/// `PARAM_REQUEST_READ` of parameter `i` of [`GAIN_PARAMS`], by name.
pub(crate) fn request(i: usize, target_system: u8, target_component: u8) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system,
        target_component,
        param_id: GAIN_PARAMS[i].into(),
    })
}

/// The gain `i` as [`Px4RoverGains`] holds it (radians for the rate limit).
pub(crate) fn configured(gains: &Px4RoverGains, i: usize) -> f32 {
    if i == 0 {
        gains.yaw_p
    } else {
        gains.yaw_rate_limit
    }
}

/// Sets gain `i` from the autopilot's `value` (PX4 units) when it is usable: finite and
/// positive. Returns whether it was used.
pub(crate) fn apply(gains: &mut Px4RoverGains, i: usize, value: f32) -> bool {
    if !(value.is_finite() && value > 0.0) {
        return false;
    }
    if i == 0 {
        gains.yaw_p = value;
    } else {
        gains.yaw_rate_limit = value.to_radians();
    }
    true
}

/// A gain in PX4's units (degrees per second for the rate limit), for messages.
pub fn in_px4_units(i: usize, value: f32) -> f32 {
    if i == 0 { value } else { value.to_degrees() }
}
