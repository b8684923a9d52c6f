//! The event-camera detector: frequency filter and clustering over fixed windows.
//!
//! Windows are aligned on multiples of [`DetectorConfig::window_us`] of the events' own
//! clock (time is only what the events say). When an event arrives at or past the end of
//! the current window, that window is closed: its locked pixels are clustered and handed
//! to the caller, then a new window starts at the one holding the event (empty windows
//! are skipped, not reported). With the default window of one LiDAR revolution, every
//! pixel of a reflector pulses once per window whatever its sweep phase, so a reflector
//! is never cut in two by a window boundary.

use super::cluster::{ClusterConfig, ClusterStats, Clusterer, EventCluster, PixelStates};
use super::filter::{ConfigError, FilterConfig, Half, Limits, STAMPS, check_geometry};
use super::{Event, EventSink, Geometry, Run};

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

/// Frequency filter + clustering, fed event by event or run by run.
///
/// The filter's state is two planes of 8-byte `Half`s, one per polarity (OFF then ON),
/// each in row-major pixel order: an event touches one entry, and the up to 12 events of
/// an EVT 3.0 vector (one row, time and polarity) touch at most 96 neighbouring bytes.
/// It gives the same windows as [`reference::Detector`](super::reference::Detector),
/// bit for bit.
#[derive(Debug, Clone)]
pub struct Detector {
    width: usize,
    height: usize,
    /// Pixels per plane.
    plane: usize,
    st: Vec<Half>,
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

/// The two planes as the clustering reads them in the window with `stamp`.
struct View<'a> {
    st: &'a [Half],
    plane: usize,
    stamp: u8,
    limits: &'a Limits,
}

impl View<'_> {
    #[inline]
    fn halves(&self, i: usize) -> Option<(&Half, &Half)> {
        Some((self.st.get(i)?, self.st.get(i + self.plane)?))
    }
}

impl PixelStates for View<'_> {
    fn usable(&self, i: usize) -> bool {
        i < self.plane
            && self.halves(i).is_some_and(|(off, on)| {
                (off.listed(self.stamp) || on.listed(self.stamp))
                    && Half::locked_period(off, on, self.limits) != 0
            })
    }
    fn locked_period(&self, i: usize) -> u32 {
        self.halves(i)
            .map_or(0, |(off, on)| Half::locked_period(off, on, self.limits))
    }
    fn count(&self, i: usize) -> u32 {
        self.halves(i).map_or(0, |(off, on)| {
            (off.count(self.stamp) + on.count(self.stamp)).min(255)
        })
    }
    fn pulses(&self, i: usize) -> [u32; 2] {
        self.halves(i)
            .map_or([0; 2], |(off, on)| [off.pulse, on.pulse])
    }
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
            plane: n,
            st: vec![Half::default(); 2 * n],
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
        self.win_events += 1;
        self.update(y * self.width + x, usize::from(e.p & 1), e.t as u32);
    }

    /// One event of polarity `q` at pixel `idx` (inside the sensor) and time `t`.
    #[inline(always)]
    fn update(&mut self, idx: usize, q: usize, t: u32) {
        let k = idx + q * self.plane;
        let Some(h) = self.st.get_mut(k) else {
            return;
        };
        if h.step(t, self.stamp, &self.limits) {
            self.list(idx, k);
        }
    }

    /// The entry `k` of pixel `idx` has just locked in this window: lists the pixel
    /// unless its other polarity already did.
    #[inline(never)]
    fn list(&mut self, idx: usize, k: usize) {
        list(
            &mut self.st,
            &mut self.active,
            self.plane,
            self.stamp,
            idx,
            k,
        );
    }

    /// Takes runs of events (see [`Run`]) in stream order: first touching each run's
    /// entry (independent loads the processor overlaps, so their cache misses are paid in
    /// parallel), then updating them in order, the events of one run together.
    pub fn push_runs<F: FnMut(&Window<'_>)>(&mut self, runs: &[Run], on_window: &mut F) {
        let mut acc = 0u32;
        for r in runs {
            let k = usize::from(r.y) * self.width
                + usize::from(r.x)
                + usize::from(r.p & 1) * self.plane;
            acc ^= self.st.get(k).map_or(0, |h| h.pulse);
        }
        core::hint::black_box(acc);
        let limits = self.limits;
        for r in runs {
            if r.t >= self.t_end {
                self.advance(r.t, on_window);
            }
            let (x, y) = (usize::from(r.x), usize::from(r.y));
            let m = u32::from(r.mask);
            let top = x + 31 - (m | 1).leading_zeros() as usize;
            if y >= self.height || top >= self.width {
                // Partly outside the sensor (never from a decoder): event by event.
                let mut m = u32::from(r.mask);
                while m != 0 {
                    let x = r.x.wrapping_add(m.trailing_zeros() as u16);
                    let e = Event {
                        t: r.t,
                        x,
                        y: r.y,
                        p: r.p,
                    };
                    self.push(e, on_window);
                    m &= m - 1;
                }
                continue;
            }
            let idx = y * self.width + x;
            let q = usize::from(r.p & 1);
            self.win_events += self.update_run(&limits, idx, q, r.t as u32, m);
        }
    }

    /// The events of one run inside the sensor: polarity `q` at time `t` on the pixels
    /// `idx + i` for each set bit `i` of `mask`; returns how many. The settings come as
    /// the caller's local copy `limits` and the rest is copied into locals: the state
    /// array's stores could otherwise alias them, and the compiler reloaded every one of
    /// them for every event. Events are counted in the loop: `count_ones` is a dozen
    /// instructions on the baseline x86-64 target.
    #[inline(always)]
    fn update_run(&mut self, limits: &Limits, idx: usize, q: usize, t: u32, mask: u32) -> u64 {
        let (stamp, plane) = (self.stamp, self.plane);
        let (st, active) = (&mut self.st[..], &mut self.active);
        let off = q * plane;
        let mut m = mask;
        let mut n = 0u64;
        while m != 0 {
            let i = idx + m.trailing_zeros() as usize;
            m &= m - 1;
            n += 1;
            let Some(h) = st.get_mut(i + off) else {
                continue;
            };
            if h.step(t, stamp, limits) {
                list(st, active, plane, stamp, i, i + off);
            }
        }
        n
    }

    /// Takes a slice of events, [`BATCH`] at a time: first touching every event's entry,
    /// then updating them in order.
    pub fn push_slice<F: FnMut(&Window<'_>)>(&mut self, events: &[Event], mut on_window: F) {
        for batch in events.chunks(BATCH) {
            self.touch(batch);
            for &e in batch {
                self.push(e, &mut on_window);
            }
        }
    }

    /// Reads the state of each event's entry, to bring it into the cache.
    #[inline(always)]
    fn touch(&self, batch: &[Event]) {
        let mut acc = 0u32;
        for e in batch {
            let k = usize::from(e.y) * self.width
                + usize::from(e.x)
                + usize::from(e.p & 1) * self.plane;
            acc ^= self.st.get(k).map_or(0, |h| h.pulse);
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
    /// pushed when it is dropped or [`DetectorSink::flush`]ed. Runs are taken whole
    /// ([`Detector::push_runs`]).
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
        let view = View {
            st: &self.st,
            plane: self.plane,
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
        // Stamps cycle through 1..STAMPS; before one is reused, no entry may still hold it.
        if self.stamp + 1 == STAMPS {
            for h in &mut self.st {
                h.clear_stamp();
            }
            self.stamp = 1;
        } else {
            self.stamp += 1;
        }
    }
}

/// The entry `k` of pixel `idx` in the planes `st` (`plane` pixels each) has just locked
/// in the window with `stamp`: marks it listed, and adds the pixel to `active` unless its
/// other polarity was listed already.
#[inline(never)]
fn list(st: &mut [Half], active: &mut Vec<u32>, plane: usize, stamp: u8, idx: usize, k: usize) {
    let other = if k >= plane { idx } else { idx + plane };
    let listed = st.get(other).is_some_and(|o| o.listed(stamp));
    if let Some(h) = st.get_mut(k) {
        h.set_listed();
    }
    if !listed {
        active.push(idx as u32);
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
    #[inline(always)]
    fn runs(&mut self, rs: &[Run]) {
        if self.len > 0 {
            self.flush();
        }
        self.det.push_runs(rs, &mut self.on_window);
    }
}

impl<F: FnMut(&Window<'_>)> Drop for DetectorSink<'_, F> {
    fn drop(&mut self) {
        self.flush();
    }
}
