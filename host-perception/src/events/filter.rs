//! The per-pixel frequency filter.
//!
//! Each pixel and polarity keeps the start time of its last *pulse* (events of one
//! polarity closer than [`FilterConfig::burst_us`] to a pulse's first event belong to that
//! pulse: a reflector lit by the LiDAR fires a short burst of ON events, then of OFF
//! events) and the period between its last two pulses. A period is *in band* when it lies
//! in [`Band`]; a pixel polarity is *locked* when its last [`FilterConfig::periods`]
//! periods were all in band and each agreed with the one before within
//! [`FilterConfig::tolerance`]. A period of two or three times the locked one (a missed
//! pulse: the reflector turned away, an event lost) keeps the lock. Requiring agreeing periods, rather than one, is what
//! rejects uniform noise (whose intervals are exponential) and hot pixels; the band
//! rejects 100/120 Hz lamp flicker and the single pass of a moving edge.
//!
//! State: 16 bytes per pixel in one array sized by the sensor at set-up (14.7 MB for an
//! IMX636); one event touches one such entry and allocates nothing.

use super::Geometry;

/// Period resolution: periods are stored in units of this many microseconds.
pub const PERIOD_UNIT_US: u32 = 8;
/// Longest period that can be stored (u16 units): 524 ms, so bands start above 1.91 Hz.
pub const MAX_PERIOD_US: u32 = PERIOD_UNIT_US * u16::MAX as u32;

/// A pass band of blink frequencies, in hertz.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// Lowest frequency passed.
    pub lo_hz: f32,
    /// Highest frequency passed.
    pub hi_hz: f32,
}

impl Band {
    /// An Ouster spinning at 10 Hz (modes 512x10, 1024x10, 2048x10).
    pub const OUSTER_10HZ: Self = Self {
        lo_hz: 8.0,
        hi_hz: 12.5,
    };
    /// An Ouster spinning at 20 Hz (modes 512x20, 1024x20).
    pub const OUSTER_20HZ: Self = Self {
        lo_hz: 16.0,
        hi_hz: 25.0,
    };
    /// Both scan rates at once, for telling a 10 Hz robot from a 20 Hz one.
    pub const OUSTER_10_AND_20HZ: Self = Self {
        lo_hz: 8.0,
        hi_hz: 25.0,
    };

    /// A band from `LO:HI` in hertz (as the CLI's `--band` takes it).
    pub fn parse(s: &str) -> Result<Self, ConfigError> {
        let (lo, hi) = s.split_once(':').ok_or(ConfigError::BandSyntax)?;
        let lo: f32 = lo.trim().parse().map_err(|_| ConfigError::BandSyntax)?;
        let hi: f32 = hi.trim().parse().map_err(|_| ConfigError::BandSyntax)?;
        let b = Self {
            lo_hz: lo,
            hi_hz: hi,
        };
        b.validate()?;
        Ok(b)
    }

    /// Checks that `lo < hi`, both finite, and that the band's longest period fits.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let min_hz = 1e6 / MAX_PERIOD_US as f32;
        if !(self.lo_hz.is_finite() && self.hi_hz.is_finite())
            || self.lo_hz < min_hz
            || self.hi_hz <= self.lo_hz
            || self.hi_hz > 10_000.0
        {
            return Err(ConfigError::Band {
                lo_hz: self.lo_hz,
                hi_hz: self.hi_hz,
            });
        }
        Ok(())
    }
}

/// Settings of the frequency filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterConfig {
    /// Blink frequencies passed.
    pub band: Band,
    /// Consecutive in-band, mutually agreeing periods needed to lock a pixel (1..=15).
    pub periods: u8,
    /// Relative difference allowed between consecutive periods.
    pub tolerance: f32,
    /// Events of one polarity closer than this to the start of a pulse belong to it (us).
    /// Must be below half the band's shortest period.
    pub burst_us: u32,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            band: Band::OUSTER_10HZ,
            periods: 2,
            tolerance: 0.03,
            burst_us: 2_000,
        }
    }
}

/// A setting that cannot work.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// `--band` is not `LO:HI`.
    #[error("band must be LO:HI in hertz, e.g. 8:12.5")]
    BandSyntax,
    /// The band is empty, not finite or reaches below 1.91 Hz.
    #[error("band {lo_hz}:{hi_hz} Hz is unusable (need 1.91 <= lo < hi <= 10000)")]
    Band {
        /// Lower edge.
        lo_hz: f32,
        /// Upper edge.
        hi_hz: f32,
    },
    /// `periods` outside 1..=15.
    #[error("periods must be in 1..=15, got {0}")]
    Periods(u8),
    /// A tolerance outside (0, 0.5].
    #[error("tolerance {0} must be in (0, 0.5]")]
    Tolerance(f32),
    /// The burst window reaches half the band's shortest period.
    #[error(
        "burst window {burst_us} us must be below half the shortest period {half_period_us} us"
    )]
    Burst {
        /// The burst window.
        burst_us: u32,
        /// Half the shortest period of the band.
        half_period_us: u32,
    },
    /// Geometry with a zero or too large side.
    #[error("geometry {width}x{height} is unusable")]
    Geometry {
        /// Columns.
        width: u16,
        /// Rows.
        height: u16,
    },
    /// A window of zero length.
    #[error("window must be at least 1 ms")]
    Window,
}

/// One pixel's state (both polarities), 16 bytes.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Pixel {
    /// Start of the last pulse per polarity (us, wrapping).
    pub pulse: [u32; 2],
    /// Last period per polarity, in [`PERIOD_UNIT_US`].
    pub period: [u16; 2],
    /// Agreeing in-band periods so far: OFF in bits 3..0, ON in bits 7..4 (saturating).
    pub agree: u8,
    /// Window stamp of `count` and `listed`.
    pub stamp: u8,
    /// Events in the stamped window (saturating).
    pub count: u8,
    /// Listed as locked in the stamped window.
    pub listed: u8,
}

const _: () = assert!(core::mem::size_of::<Pixel>() == 16);

/// The filter's fixed settings in integer form, derived once.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Limits {
    pub pmin: u32,
    pub pmax: u32,
    pub tol_q10: u32,
    pub burst_us: u32,
    pub periods: u8,
}

impl Limits {
    pub fn new(c: &FilterConfig) -> Result<Self, ConfigError> {
        c.band.validate()?;
        if !(1..=15).contains(&c.periods) {
            return Err(ConfigError::Periods(c.periods));
        }
        if !(c.tolerance > 0.0 && c.tolerance <= 0.5) {
            return Err(ConfigError::Tolerance(c.tolerance));
        }
        let min_period_us = (1e6 / c.band.hi_hz) as u32;
        if c.burst_us.saturating_mul(2) >= min_period_us {
            return Err(ConfigError::Burst {
                burst_us: c.burst_us,
                half_period_us: min_period_us / 2,
            });
        }
        Ok(Self {
            pmin: min_period_us / PERIOD_UNIT_US,
            pmax: ((1e6 / c.band.lo_hz) as u32)
                .div_ceil(PERIOD_UNIT_US)
                .min(u32::from(u16::MAX)),
            tol_q10: (c.tolerance * 1024.0) as u32,
            burst_us: c.burst_us,
            periods: c.periods,
        })
    }
}

impl Pixel {
    /// Takes one event of polarity `q` at `t` (wrapping us). Returns true when it started
    /// a pulse that leaves this polarity locked.
    #[inline(always)]
    pub fn update(&mut self, q: usize, t: u32, l: &Limits) -> bool {
        let dt = t.wrapping_sub(self.pulse[q]);
        if dt < l.burst_us {
            return false;
        }
        self.pulse[q] = t;
        let per = dt / PERIOD_UNIT_US;
        let shift = 4 * q as u32;
        let mut a = u32::from(self.agree >> shift) & 0xF;
        let prev = u32::from(self.period[q]);
        let tol = (prev * l.tol_q10) >> 10;
        if a > 0 && per.abs_diff(prev) <= tol {
            a = (a + 1).min(15);
            self.period[q] = per as u16;
        } else if a > 0 && (per.abs_diff(2 * prev) <= 2 * tol || per.abs_diff(3 * prev) <= 3 * tol)
        {
            // One or two pulses missed: the pixel keeps its lock and its period.
        } else if per >= l.pmin && per <= l.pmax {
            a = 1;
            self.period[q] = per as u16;
        } else {
            a = 0;
        }
        self.agree = (self.agree & !(0xF << shift)) | ((a as u8) << shift);
        a >= u32::from(l.periods)
    }

    /// The locked period in [`PERIOD_UNIT_US`] (mean over locked polarities), or 0.
    #[inline]
    pub fn locked_period(&self, l: &Limits) -> u32 {
        let k = u32::from(l.periods);
        let off = u32::from(self.agree & 0xF) >= k;
        let on = u32::from(self.agree >> 4) >= k;
        match (off, on) {
            (true, true) => (u32::from(self.period[0]) + u32::from(self.period[1])) / 2,
            (true, false) => u32::from(self.period[0]),
            (false, true) => u32::from(self.period[1]),
            (false, false) => 0,
        }
    }
}

/// Window stamps a [`Half`] can hold: `1..STAMPS` (0 means none).
pub(crate) const STAMPS: u8 = 8;

/// One polarity of one pixel, 8 bytes: the fast detector's state (two planes of these,
/// one per polarity). The same rule as [`Pixel`], with the window's count and listed flag
/// kept per polarity (the pixel's count is the sum of both, saturating at 255; it is
/// listed when either is) and a 3-bit stamp.
#[derive(Debug, Clone, Copy, Default)]
#[repr(C, align(8))]
pub(crate) struct Half {
    /// Start of the last pulse (us, wrapping).
    pub pulse: u32,
    /// Last period in [`PERIOD_UNIT_US`].
    period: u16,
    /// Events in the stamped window (saturating).
    count: u8,
    /// Agreeing in-band periods in bits 3..0, listed in the stamped window in bit 4, the
    /// window stamp in bits 7..5.
    meta: u8,
}

const _: () = assert!(core::mem::size_of::<Half>() == 8);
const LISTED: u8 = 0x10;
const AGREE: u8 = 0x0F;

impl Half {
    /// Takes one event at `t` (wrapping us) in the window with `stamp`: counts it, and
    /// applies [`Pixel::update`]'s rule. Returns true when it started a pulse that leaves
    /// this polarity locked and the polarity is not yet listed in this window.
    ///
    /// Written with selects rather than branches: on noise, whether an event starts a
    /// pulse, agrees with the last period or lies in the band is a coin toss the branch
    /// predictor loses about half the time.
    #[inline(always)]
    pub fn step(&mut self, t: u32, stamp: u8, l: &Limits) -> bool {
        // A stale stamp clears the count and the listed flag: masks, not branches.
        // 0xFF when the stamps differ (arithmetic, so that the compiler keeps no branch).
        let d = u16::from((self.meta >> 5) ^ stamp);
        let stale = (((d + 0xFF) >> 8) as u8).wrapping_neg();
        let meta = (self.meta & (AGREE | (LISTED & !stale))) | (stamp << 5);
        let count = self.count & !stale;
        self.count = count + u8::from(count != u8::MAX);
        let dt = t.wrapping_sub(self.pulse);
        let pulse = dt >= l.burst_us;
        let per = dt / PERIOD_UNIT_US;
        let a = u32::from(meta & AGREE);
        if a == 0 {
            return self.step_unagreed(t, pulse, per, meta, l);
        }
        let prev = u32::from(self.period);
        let tol = (prev * l.tol_q10) >> 10;
        let agrees = (a > 0) & (per.abs_diff(prev) <= tol);
        // One or two pulses missed: the polarity keeps its lock and its period.
        let missed =
            (a > 0) & ((per.abs_diff(2 * prev) <= 2 * tol) | (per.abs_diff(3 * prev) <= 3 * tol));
        let in_band = (per >= l.pmin) & (per <= l.pmax);
        let next = if agrees {
            (a + 1).min(15)
        } else if missed {
            a
        } else {
            u32::from(in_band)
        };
        let take = u16::from(pulse & (agrees | (!missed & in_band))).wrapping_neg();
        self.period = (per as u16 & take) | (self.period & !take);
        let keep = u32::from(pulse).wrapping_sub(1);
        self.pulse = (t & !keep) | (self.pulse & keep);
        let a = if pulse { next } else { a };
        self.meta = (meta & !AGREE) | a as u8;
        pulse & (a >= u32::from(l.periods)) & (meta & LISTED == 0)
    }

    /// [`Half::step`] for a polarity with no agreeing period (`meta`'s agree count is 0,
    /// `meta` already restamped): neither the agreement nor the missed-pulse test can hold,
    /// so a pulse only takes its period if it lies in the band. Most entries are here
    /// (all of the background's), so the common case skips the tolerance products; whether
    /// it is taken follows the entry's history (on noise, only the events after an
    /// interval that happened to lie in the band take the other way).
    #[inline(always)]
    fn step_unagreed(&mut self, t: u32, pulse: bool, per: u32, meta: u8, l: &Limits) -> bool {
        let in_band = (per >= l.pmin) & (per <= l.pmax);
        // `select_unpredictable`: written as masks, these were compiled to branches on
        // `pulse`, a coin toss on motion (two events per pixel per edge).
        let take = pulse & in_band;
        self.period = core::hint::select_unpredictable(take, per as u16, self.period);
        self.pulse = core::hint::select_unpredictable(pulse, t, self.pulse);
        let a = u32::from(take);
        self.meta = (meta & !AGREE) | a as u8;
        pulse & (a >= u32::from(l.periods)) & (meta & LISTED == 0)
    }

    /// Marks the polarity listed in its stamped window.
    #[inline]
    pub fn set_listed(&mut self) {
        self.meta |= LISTED;
    }

    /// Whether it was listed in the window with `stamp`.
    #[inline]
    pub fn listed(&self, stamp: u8) -> bool {
        self.meta >> 5 == stamp && self.meta & LISTED != 0
    }

    /// Its events in the window with `stamp`.
    #[inline]
    pub fn count(&self, stamp: u8) -> u32 {
        if self.meta >> 5 == stamp {
            u32::from(self.count)
        } else {
            0
        }
    }

    /// Forgets the window stamp (before stamps are reused).
    #[inline]
    pub fn clear_stamp(&mut self) {
        self.meta &= AGREE | LISTED;
    }

    /// The pixel's locked period from its two polarities, as [`Pixel::locked_period`].
    #[inline]
    pub fn locked_period(off: &Self, on: &Self, l: &Limits) -> u32 {
        let k = u32::from(l.periods);
        let lo = u32::from(off.meta & AGREE) >= k;
        let hi = u32::from(on.meta & AGREE) >= k;
        match (lo, hi) {
            (true, true) => (u32::from(off.period) + u32::from(on.period)) / 2,
            (true, false) => u32::from(off.period),
            (false, true) => u32::from(on.period),
            (false, false) => 0,
        }
    }
}

/// Checks a geometry for the filter's arrays.
pub(crate) fn check_geometry(g: Geometry) -> Result<(), ConfigError> {
    if g.is_valid() {
        Ok(())
    } else {
        Err(ConfigError::Geometry {
            width: g.width,
            height: g.height,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn locks_after_agreeing_periods_only() {
        let l = Limits::new(&FilterConfig::default()).unwrap();
        let mut p = Pixel::default();
        // Pulses every 100 ms with bursts: locks on the third pulse (two agreeing periods).
        let mut locked = vec![];
        for k in 0..5u32 {
            let t = 1_000_000 + k * 100_000;
            locked.push(p.update(1, t, &l));
            assert!(
                !p.update(1, t + 30, &l),
                "burst events are part of the pulse"
            );
        }
        assert_eq!(locked, [false, false, true, true, true]);
        assert_eq!(p.locked_period(&l), 100_000 / PERIOD_UNIT_US);
        // A 100 Hz flicker never locks.
        let mut q = Pixel::default();
        assert!((0..50u32).all(|k| !q.update(0, k * 10_000, &l)));
        // Disagreeing in-band periods do not lock.
        let mut r = Pixel::default();
        let ts = [0u32, 90_000, 200_000, 290_000, 400_000];
        assert!(ts.iter().all(|&t| !r.update(0, t, &l)));
    }

    #[test]
    fn bad_settings_are_refused() {
        assert!(Band::parse("8:12.5").is_ok());
        assert!(Band::parse("12:8").is_err());
        assert!(Band::parse("1:8").is_err());
        assert!(Band::parse("8-12").is_err());
        let c = FilterConfig {
            burst_us: 45_000,
            ..Default::default()
        };
        assert!(Limits::new(&c).is_err());
        let c = FilterConfig {
            periods: 0,
            ..Default::default()
        };
        assert!(Limits::new(&c).is_err());
    }
}
