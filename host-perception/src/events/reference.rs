//! The exact detector as first written: the specification the fast [`Detector`] is
//! tested against.
//!
//! It keeps one 16-byte `Pixel` per pixel (both polarities, the window stamp, count
//! and listed flag) and takes events one at a time. Its rules are those of
//! [`filter`](super::filter) and [`cluster`](super::cluster); the fast detector must give
//! the same windows with the same clusters, bit for bit, on every stream
//! (`tests/events_reference.rs` checks it on the real recordings and synthetic scenes).
//!
//! [`Detector`]: super::detector::Detector

use super::Event;
use super::cluster::{Clusterer, PixelStates};
use super::detector::{DetectorConfig, DetectorStats, Window};
use super::filter::{ConfigError, Limits, Pixel, check_geometry};

/// Frequency filter + clustering, fed event by event, on 16-byte pixel states.
#[derive(Debug, Clone)]
pub struct Detector {
    width: usize,
    height: usize,
    px: Vec<Pixel>,
    active: Vec<u32>,
    limits: Limits,
    clusterer: Clusterer,
    window_us: u64,
    t_start: u64,
    t_end: u64,
    started: bool,
    stamp: u8,
    win_events: u64,
    stats: DetectorStats,
}

/// The pixel array as the clustering reads it in the window with `stamp`.
pub(crate) struct View<'a> {
    pub px: &'a [Pixel],
    pub stamp: u8,
    pub limits: &'a Limits,
}

impl PixelStates for View<'_> {
    fn usable(&self, i: usize) -> bool {
        self.px.get(i).is_some_and(|p| {
            p.stamp == self.stamp && p.listed != 0 && p.locked_period(self.limits) != 0
        })
    }
    fn locked_period(&self, i: usize) -> u32 {
        self.px.get(i).map_or(0, |p| p.locked_period(self.limits))
    }
    fn count(&self, i: usize) -> u32 {
        self.px.get(i).map_or(0, |p| u32::from(p.count))
    }
    fn pulses(&self, i: usize) -> [u32; 2] {
        self.px.get(i).map_or([0; 2], |p| p.pulse)
    }
}

impl Detector {
    /// A detector with its arrays allocated for `cfg.geometry`.
    pub fn new(cfg: &DetectorConfig) -> Result<Self, ConfigError> {
        check_geometry(cfg.geometry)?;
        if cfg.window_us < 1_000 {
            return Err(ConfigError::Window);
        }
        let limits = Limits::new(&cfg.filter)?;
        if !(cfg.cluster.tolerance > 0.0 && cfg.cluster.tolerance <= 0.5) {
            return Err(ConfigError::Tolerance(cfg.cluster.tolerance));
        }
        let n = cfg.geometry.pixels();
        Ok(Self {
            width: usize::from(cfg.geometry.width),
            height: usize::from(cfg.geometry.height),
            px: vec![Pixel::default(); n],
            active: Vec::with_capacity(n),
            limits,
            clusterer: Clusterer::new(cfg.geometry.width, cfg.geometry.height, &cfg.cluster),
            window_us: cfg.window_us,
            t_start: 0,
            t_end: 0,
            started: false,
            stamp: 1,
            win_events: 0,
            stats: DetectorStats::default(),
        })
    }

    /// Counts so far.
    pub fn stats(&self) -> DetectorStats {
        DetectorStats {
            events: self.stats.events + self.win_events,
            clusters: self.clusterer.stats,
            ..self.stats
        }
    }

    /// Takes one event; calls `on_window` for the window it closes, if any. Events
    /// outside the geometry are ignored.
    pub fn push<F: FnMut(&Window<'_>)>(&mut self, e: Event, on_window: &mut F) {
        if e.t >= self.t_end {
            self.advance(e.t, on_window);
        }
        let (x, y) = (usize::from(e.x), usize::from(e.y));
        if x >= self.width || y >= self.height {
            return;
        }
        let idx = y * self.width + x;
        let Some(p) = self.px.get_mut(idx) else {
            return;
        };
        self.win_events += 1;
        if p.stamp != self.stamp {
            p.stamp = self.stamp;
            p.count = 0;
            p.listed = 0;
        }
        p.count = p.count.saturating_add(1);
        if p.update(usize::from(e.p & 1), e.t as u32, &self.limits) && p.listed == 0 {
            p.listed = 1;
            self.active.push(idx as u32);
        }
    }

    /// Closes the current window (end of stream), reporting it if it holds events.
    pub fn finish<F: FnMut(&Window<'_>)>(&mut self, mut on_window: F) {
        if self.started && self.win_events > 0 {
            self.close(&mut on_window);
        }
        self.started = false;
        self.t_end = 0;
    }

    fn advance<F: FnMut(&Window<'_>)>(&mut self, t: u64, on_window: &mut F) {
        if self.started && self.win_events > 0 {
            self.close(on_window);
        }
        self.started = true;
        self.t_start = t - t % self.window_us;
        self.t_end = self.t_start + self.window_us;
    }

    fn close<F: FnMut(&Window<'_>)>(&mut self, on_window: &mut F) {
        let view = View {
            px: &self.px,
            stamp: self.stamp,
            limits: &self.limits,
        };
        self.clusterer
            .run(&view, &self.active, self.t_end, self.window_us);
        self.stats.windows += 1;
        on_window(&Window {
            t_start: self.t_start,
            t_end: self.t_end,
            events: self.win_events,
            clusters: &self.clusterer.clusters,
        });
        self.active.clear();
        self.stats.events += self.win_events;
        self.win_events = 0;
        // Stamps cycle through 1..=255; before one is reused, no pixel may still hold it.
        if self.stamp == u8::MAX {
            for p in &mut self.px {
                p.stamp = 0;
            }
            self.stamp = 1;
        } else {
            self.stamp += 1;
        }
    }
}
