//! The core's error type: small, `Copy`, and specific about which rule an input broke.

use core::fmt;

/// An input that breaks a documented rule of the core.
///
/// Statuses such as "did not converge" or "target lost" are not errors; they are
/// reported through the status types of the stage that produced them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CoreError {
    /// A value that must be finite was NaN or infinite; names the value.
    NonFinite(&'static str),
    /// More items were given than the fixed capacity holds.
    CapacityExceeded {
        /// Which input overflowed.
        what: &'static str,
        /// The fixed capacity.
        capacity: usize,
    },
    /// A parameter is outside its documented range; names the parameter.
    InvalidParameter(&'static str),
    /// Timestamps went backwards; names the stage that saw it.
    TimeWentBackwards(&'static str),
}

impl fmt::Display for CoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFinite(what) => write!(f, "{what} is NaN or infinite"),
            Self::CapacityExceeded { what, capacity } => {
                write!(f, "too many {what}: the capacity is {capacity}")
            }
            Self::InvalidParameter(what) => write!(f, "parameter {what} is out of range"),
            Self::TimeWentBackwards(what) => write!(f, "time went backwards in {what}"),
        }
    }
}

impl core::error::Error for CoreError {}

/// Returns `Ok(v)` when `v` is finite, else `CoreError::NonFinite(what)`.
#[inline]
pub fn finite(v: f32, what: &'static str) -> Result<f32, CoreError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CoreError::NonFinite(what))
    }
}
