//! The event-camera detector: frequency filter and clustering over fixed windows.
//!
//! Windows are aligned on multiples of [`DetectorConfig::window_us`] of the events' own
//! clock (time is only what the events say). When an event arrives at or past the end of
//! the current window, that window is closed: its locked pixels are clustered and handed
//! to the caller, then a new window starts at the one holding the event (empty windows
//! are skipped, not reported). With the default window of one LiDAR revolution, every
//! pixel of a reflector pulses once per window whatever its sweep phase, so a reflector
//! is never cut in two by a window boundary.

use super::cluster::{ClusterConfig, ClusterStats, Clusterer, EventCluster};
use super::filter::{ConfigError, FilterConfig, Limits, Pixel, check_geometry};
use super::{Event, EventSink, Geometry};

/// Events a [`DetectorSink`] holds back to process together.
pub const BATCH: usize = 128;

/// Settings of the detector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    /// Sensor size; the state arrays are sized by it.
    pub geometry: Geometry,
    /// Frequency filter.
    pub filter: FilterConfig,
    /// Clustering.
    pub cluster: ClusterConfig,
    /// Window length in microseconds (default 100 ms: one revolution at 10 Hz).
    pub window_us: u64,
}

impl DetectorConfig {
    /// Defaults for a sensor: 10 Hz band, 100 ms windows.
    pub fn new(geometry: Geometry) -> Self {
        Self {
            geometry,
            filter: FilterConfig::default(),
            cluster: ClusterConfig::default(),
            window_us: 100_000,
        }
    }
}

/// One closed window and its clusters, largest first.
#[derive(Debug, Clone, Copy)]
pub struct Window<'a> {
    /// Start of the window (us).
    pub t_start: u64,
    /// End of the window, exclusive (us).
    pub t_end: u64,
    /// Events that fell in the window.
    pub events: u64,
    /// Its clusters.
    pub clusters: &'a [EventCluster],
}

/// Counts over the life of a detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DetectorStats {
    /// Events taken.
    pub events: u64,
    /// Windows closed (and reported).
    pub windows: u64,
    /// Clustering counts.
    pub clusters: ClusterStats,
}

/// Frequency filter + clustering, fed event by event.
#[derive(Debug, Clone)]
pub struct Detector {
    width: usize,
    height: usize,
    px: Vec<Pixel>,
    active: Vec<u32>,
    limits: Limits,
    clusterer: Clusterer,
    window_us: u64,
    /// Current window, once the first event has come.
    t_start: u64,
    t_end: u64,
    started: bool,
    stamp: u8,
    win_events: u64,
    stats: DetectorStats,
}

impl Detector {
    /// A detector with its arrays allocated for `cfg.geometry` (the only allocation).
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
    /// outside the geometry are ignored (decoders never produce them).
    #[inline(always)]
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

    /// Takes a slice of events, [`BATCH`] at a time: first touching every event's pixel
    /// (independent loads the processor overlaps, so the pixel array's cache misses are
    /// paid in parallel), then updating them in order.
    pub fn push_slice<F: FnMut(&Window<'_>)>(&mut self, events: &[Event], mut on_window: F) {
        for batch in events.chunks(BATCH) {
            self.touch(batch);
            for &e in batch {
                self.push(e, &mut on_window);
            }
        }
    }

    /// Reads the state of each event's pixel, to bring it into the cache.
    #[inline(always)]
    fn touch(&self, batch: &[Event]) {
        let mut acc = 0u8;
        for e in batch {
            let idx = usize::from(e.y) * self.width + usize::from(e.x);
            acc ^= self.px.get(idx).map_or(0, |p| p.stamp);
        }
        core::hint::black_box(acc);
    }

    /// Closes the current window (end of stream), reporting it if it holds events.
    pub fn finish<F: FnMut(&Window<'_>)>(&mut self, mut on_window: F) {
        if self.started && self.win_events > 0 {
            self.close(&mut on_window);
        }
        self.started = false;
        self.t_end = 0;
    }

    /// An [`EventSink`] that feeds this detector, so a decoder can drive it directly.
    /// It holds up to [`BATCH`] events back (see [`Detector::push_slice`]); they are
    /// pushed when it is dropped or [`DetectorSink::flush`]ed.
    pub fn sink<F: FnMut(&Window<'_>)>(&mut self, on_window: F) -> DetectorSink<'_, F> {
        DetectorSink {
            det: self,
            on_window,
            batch: [Event::default(); BATCH],
            len: 0,
        }
    }

    #[cold]
    #[inline(never)]
    fn advance<F: FnMut(&Window<'_>)>(&mut self, t: u64, on_window: &mut F) {
        if self.started && self.win_events > 0 {
            self.close(on_window);
        }
        self.started = true;
        self.t_start = t - t % self.window_us;
        self.t_end = self.t_start + self.window_us;
    }

    fn close<F: FnMut(&Window<'_>)>(&mut self, on_window: &mut F) {
        let view = super::reference::View {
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

/// A decoder's sink that feeds a [`Detector`] (see [`Detector::sink`]).
#[derive(Debug)]
pub struct DetectorSink<'a, F: FnMut(&Window<'_>)> {
    det: &'a mut Detector,
    on_window: F,
    batch: [Event; BATCH],
    len: usize,
}

impl<F: FnMut(&Window<'_>)> DetectorSink<'_, F> {
    /// Pushes the events held back.
    pub fn flush(&mut self) {
        let n = self.len;
        self.len = 0;
        self.det.push_slice(&self.batch[..n], &mut self.on_window);
    }
}

impl<F: FnMut(&Window<'_>)> EventSink for DetectorSink<'_, F> {
    #[inline(always)]
    fn events(&mut self, es: &[Event]) {
        self.flush();
        self.det.push_slice(es, &mut self.on_window);
    }
    #[inline(always)]
    fn event(&mut self, e: Event) {
        if let Some(slot) = self.batch.get_mut(self.len) {
            *slot = e;
            self.len += 1;
        }
        if self.len == BATCH {
            self.flush();
        }
    }
}

impl<F: FnMut(&Window<'_>)> Drop for DetectorSink<'_, F> {
    fn drop(&mut self) {
        self.flush();
    }
}
