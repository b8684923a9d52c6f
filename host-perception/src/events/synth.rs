//! Synthetic event scenes for tests and benchmarks: LiDAR-lit reflectors blinking at the
//! scan rate (with the beam's sweep phase across pixels), helmet lamps flickering at
//! 100/120 Hz, edges moving across a lit tunnel, hot pixels and uniform noise.
//!
//! Everything is drawn from a seeded generator keyed by (seed, source, pixel, pulse) or
//! (seed, source, slice), so a scene's events over `[t0, t1)` are the same however the
//! interval is cut into calls (at multiples of [`SLICE_US`]), and the same on every run.

use super::{Event, Geometry};

/// Generation works in slices of this many microseconds.
pub const SLICE_US: u64 = 1_000;

/// SplitMix64: small, fast, good enough for synthetic scenes.
#[derive(Debug, Clone, Copy)]
pub struct Rng(u64);

impl Rng {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    /// A generator for one item of a scene, keyed by several numbers.
    pub fn keyed(seed: u64, keys: &[u64]) -> Self {
        let mut r = Self(seed);
        for &k in keys {
            r.0 ^= k.wrapping_mul(0x9E37_79B9_7F4A_7C15);
            r.next_u64();
        }
        r
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in `0..n` (n > 0).
    pub fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next_u64()) * u128::from(n)) >> 64) as u64
    }
    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u = self.unit().max(1e-300);
        let v = self.unit();
        (-2.0 * u.ln()).sqrt() * (core::f64::consts::TAU * v).cos()
    }
    /// Poisson with mean `m` (inversion for small means, normal approximation above 50).
    pub fn poisson(&mut self, m: f64) -> u64 {
        if m <= 0.0 {
            return 0;
        }
        if m > 50.0 {
            return (m + m.sqrt() * self.normal()).round().max(0.0) as u64;
        }
        let (mut k, mut p, l) = (0u64, 1.0, (-m).exp());
        loop {
            p *= self.unit();
            if p <= l {
                return k;
            }
            k += 1;
        }
    }
}

/// A retro-reflector lit once per revolution by a spinning LiDAR.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Centre column (pixels, sub-pixel allowed).
    pub cx: f32,
    /// Centre row.
    pub cy: f32,
    /// Half width and half height of the reflector patch (pixels).
    pub half_w: f32,
    /// Half height.
    pub half_h: f32,
    /// Scan rate (Hz): 10 or 20 for an Ouster.
    pub rate_hz: f64,
    /// Time of the first pulse at the centre column (us).
    pub phase_us: f64,
    /// The beam's sweep: delay per pixel column (us per pixel; 100 ms / 1280 px sweeps
    /// across the whole image, so tens of us for a typical lens).
    pub sweep_us_per_px: f64,
    /// How long each pixel stays lit (us).
    pub pulse_us: f64,
    /// ON events at each rising edge and OFF events at each falling edge.
    pub events_per_edge: u32,
    /// Standard deviation of each pulse's timing (us).
    pub jitter_us: f64,
    /// Probability that a pixel misses a pulse.
    pub miss: f64,
}

impl Marker {
    /// A 10 Hz marker with typical settings, centred at (`cx`, `cy`).
    pub fn new(cx: f32, cy: f32, rate_hz: f64) -> Self {
        Self {
            cx,
            cy,
            half_w: 3.0,
            half_h: 6.0,
            rate_hz,
            phase_us: 20_000.0,
            sweep_us_per_px: 30.0,
            pulse_us: 300.0,
            events_per_edge: 2,
            jitter_us: 40.0,
            miss: 0.02,
        }
    }

    /// The pixels the reflector covers (centres inside the patch), row by row.
    pub fn pixels(&self, g: Geometry) -> Vec<(u16, u16)> {
        let mut v = Vec::new();
        let y0 = (self.cy - self.half_h).ceil().max(0.0) as u32;
        let y1 = (self.cy + self.half_h)
            .floor()
            .min(f32::from(g.height) - 1.0) as u32;
        let x0 = (self.cx - self.half_w).ceil().max(0.0) as u32;
        let x1 = (self.cx + self.half_w)
            .floor()
            .min(f32::from(g.width) - 1.0) as u32;
        for y in y0..=y1 {
            for x in x0..=x1 {
                v.push((x as u16, y as u16));
            }
        }
        v
    }

    /// The true centroid: the mean of [`Marker::pixels`].
    pub fn truth(&self, g: Geometry) -> (f32, f32) {
        let p = self.pixels(g);
        let n = p.len().max(1) as f64;
        let sx: f64 = p.iter().map(|&(x, _)| f64::from(x)).sum();
        let sy: f64 = p.iter().map(|&(_, y)| f64::from(y)).sum();
        ((sx / n) as f32, (sy / n) as f32)
    }
}

/// A lamp flickering at twice the mains frequency (100 Hz on 50 Hz mains, 120 on 60).
#[derive(Debug, Clone, PartialEq)]
pub struct Lamp {
    /// Centre column.
    pub cx: f32,
    /// Centre row.
    pub cy: f32,
    /// Radius (pixels).
    pub radius: f32,
    /// Flicker frequency (Hz).
    pub flicker_hz: f64,
    /// Events per edge.
    pub events_per_edge: u32,
    /// Timing jitter (us).
    pub jitter_us: f64,
    /// Probability that a pixel misses an edge (a lamp near the contrast threshold).
    pub miss: f64,
}

/// A vertical edge (a person, a cable) moving across the image, wrapping at its sides.
#[derive(Debug, Clone, PartialEq)]
pub struct Edge {
    /// Column at time 0.
    pub x0: f64,
    /// Speed in pixels per second (sign: direction).
    pub speed_px_s: f64,
    /// First row covered.
    pub y0: u16,
    /// Last row covered (exclusive).
    pub y1: u16,
    /// Events per pixel crossed.
    pub events_per_px: u32,
    /// Timing jitter (us).
    pub jitter_us: f64,
}

/// A horizontal edge (the top of a rock, a pipe) moving vertically across textured
/// ground: when it crosses a row, a fraction of that row's pixels fire, read out
/// together with one timestamp, as a row-scanning sensor does.
#[derive(Debug, Clone, PartialEq)]
pub struct RowEdge {
    /// Row at time 0.
    pub y0: f64,
    /// Speed in rows per second (sign: direction); wraps at the top and bottom.
    pub speed_px_s: f64,
    /// First column covered.
    pub x0: u16,
    /// Last column covered (exclusive).
    pub x1: u16,
    /// Fraction of the row's pixels that fire (texture).
    pub fill: f64,
    /// Events per pixel crossed.
    pub events_per_px: u32,
    /// Timing jitter of each row's readout (us).
    pub jitter_us: f64,
}

/// A pixel that fires on its own at random times.
#[derive(Debug, Clone, PartialEq)]
pub struct HotPixel {
    /// Column.
    pub x: u16,
    /// Row.
    pub y: u16,
    /// Mean rate (events per second, Poisson).
    pub rate_hz: f64,
}

/// Anything that makes events in a scene.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// A LiDAR-lit reflector.
    Marker(Marker),
    /// A flickering lamp.
    Lamp(Lamp),
    /// A moving edge.
    Edge(Edge),
    /// A horizontal edge moving vertically, read out row by row.
    RowEdge(RowEdge),
    /// A hot pixel.
    HotPixel(HotPixel),
    /// Uniform background noise over the whole sensor (events per second).
    Noise(f64),
}

/// A scene: a sensor, a seed and sources.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Sensor size.
    pub geometry: Geometry,
    /// Seed of every random draw.
    pub seed: u64,
    /// What makes events.
    pub sources: Vec<Source>,
}

/// Emits the edge events of periodic pulses of one pixel falling in `[s, e)`.
#[allow(clippy::too_many_arguments)]
fn pulses(
    out: &mut Vec<Event>,
    seed: u64,
    key: [u64; 2],
    (x, y): (u16, u16),
    offset_us: f64,
    period_us: f64,
    on_us: f64,
    per_edge: u32,
    jitter_us: f64,
    miss: f64,
    (s, e): (u64, u64),
) {
    let margin = on_us + 6.0 * jitter_us + 100.0;
    let k0 = (((s as f64 - offset_us - margin) / period_us).floor()).max(0.0) as u64;
    let k1 = ((e as f64 - offset_us + margin) / period_us)
        .ceil()
        .max(0.0) as u64;
    for k in k0..=k1 {
        let mut r = Rng::keyed(seed, &[key[0], key[1], u64::from(x), u64::from(y), k]);
        if r.unit() < miss {
            continue;
        }
        let rise = offset_us + k as f64 * period_us + jitter_us * r.normal();
        let fall = rise + on_us + jitter_us * r.normal();
        for (edge, p) in [(rise, 1u8), (fall, 0u8)] {
            for i in 0..per_edge {
                let t = edge + f64::from(i) * 15.0 + 5.0 * r.unit();
                if t >= s as f64 && t < e as f64 {
                    out.push(Event {
                        t: t as u64,
                        x,
                        y,
                        p,
                    });
                }
            }
        }
    }
}

impl Scene {
    /// An empty scene.
    pub fn new(geometry: Geometry, seed: u64) -> Self {
        Self {
            geometry,
            seed,
            sources: Vec::new(),
        }
    }

    /// Adds a source.
    pub fn with(mut self, s: Source) -> Self {
        self.sources.push(s);
        self
    }

    /// The markers of the scene, in order.
    pub fn markers(&self) -> impl Iterator<Item = &Marker> {
        self.sources.iter().filter_map(|s| match s {
            Source::Marker(m) => Some(m),
            _ => None,
        })
    }

    /// Appends the events with `t` in `[t0, t1)` to `out`, sorted by time (ties in a fixed
    /// order). `t0` and `t1` are rounded down to multiples of [`SLICE_US`].
    pub fn generate(&self, t0: u64, t1: u64, out: &mut Vec<Event>) {
        let g = self.geometry;
        let mut slice = Vec::new();
        let mut s = t0 - t0 % SLICE_US;
        let end = t1 - t1 % SLICE_US;
        while s < end {
            let e = s + SLICE_US;
            slice.clear();
            for (si, src) in self.sources.iter().enumerate() {
                let key = [si as u64, 0];
                match src {
                    Source::Marker(m) => {
                        let period = 1e6 / m.rate_hz;
                        for (x, y) in m.pixels(g) {
                            let off =
                                m.phase_us + m.sweep_us_per_px * (f64::from(x) - f64::from(m.cx));
                            let off = off.rem_euclid(period);
                            pulses(
                                &mut slice,
                                self.seed,
                                key,
                                (x, y),
                                off,
                                period,
                                m.pulse_us,
                                m.events_per_edge,
                                m.jitter_us,
                                m.miss,
                                (s, e),
                            );
                        }
                    }
                    Source::Lamp(l) => {
                        let period = 1e6 / l.flicker_hz;
                        let r2 = l.radius * l.radius;
                        let (x0, x1) = (
                            (l.cx - l.radius).max(0.0) as u16,
                            (l.cx + l.radius).min(f32::from(g.width) - 1.0) as u16,
                        );
                        let (y0, y1) = (
                            (l.cy - l.radius).max(0.0) as u16,
                            (l.cy + l.radius).min(f32::from(g.height) - 1.0) as u16,
                        );
                        for y in y0..=y1 {
                            for x in x0..=x1 {
                                let (dx, dy) = (f32::from(x) - l.cx, f32::from(y) - l.cy);
                                if dx * dx + dy * dy <= r2 {
                                    pulses(
                                        &mut slice,
                                        self.seed,
                                        key,
                                        (x, y),
                                        0.0,
                                        period,
                                        period / 2.0,
                                        l.events_per_edge,
                                        l.jitter_us,
                                        l.miss,
                                        (s, e),
                                    );
                                }
                            }
                        }
                    }
                    Source::Edge(ed) => {
                        let w = f64::from(g.width);
                        let pos = |t: u64| ed.x0 + ed.speed_px_s * t as f64 * 1e-6;
                        let (a, b) = (pos(s), pos(e));
                        let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
                        let mut c = lo.ceil();
                        while c < hi {
                            let tc = (c - ed.x0) / ed.speed_px_s * 1e6;
                            let x = c.rem_euclid(w) as u16;
                            let mut r = Rng::keyed(self.seed, &[si as u64, 1, c.to_bits()]);
                            for y in ed.y0..ed.y1.min(g.height) {
                                for i in 0..ed.events_per_px {
                                    let t = tc + ed.jitter_us * r.normal() + f64::from(i) * 20.0;
                                    if t >= s as f64 && t < e as f64 {
                                        slice.push(Event {
                                            t: t as u64,
                                            x,
                                            y,
                                            p: u8::from(ed.speed_px_s > 0.0),
                                        });
                                    }
                                }
                            }
                            c += 1.0;
                        }
                    }
                    Source::RowEdge(ed) => {
                        let hgt = f64::from(g.height);
                        let pos = |t: u64| ed.y0 + ed.speed_px_s * t as f64 * 1e-6;
                        let (a, b) = (pos(s), pos(e));
                        let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
                        let mut c = lo.ceil();
                        while c < hi {
                            let tc = (c - ed.y0) / ed.speed_px_s * 1e6;
                            let y = c.rem_euclid(hgt) as u16;
                            let mut r = Rng::keyed(self.seed, &[si as u64, 4, c.to_bits()]);
                            let t0 = tc + ed.jitter_us * r.normal();
                            for i in 0..ed.events_per_px {
                                let t = t0 + f64::from(i) * 20.0;
                                if t < s as f64 || t >= e as f64 {
                                    continue;
                                }
                                for x in ed.x0..ed.x1.min(g.width) {
                                    if r.unit() < ed.fill {
                                        slice.push(Event {
                                            t: t as u64,
                                            x,
                                            y,
                                            p: u8::from(ed.speed_px_s > 0.0),
                                        });
                                    }
                                }
                            }
                            c += 1.0;
                        }
                    }
                    Source::HotPixel(h) => {
                        let mut r = Rng::keyed(self.seed, &[si as u64, 2, s]);
                        for _ in 0..r.poisson(h.rate_hz * SLICE_US as f64 * 1e-6) {
                            let t = s + r.below(SLICE_US);
                            slice.push(Event {
                                t,
                                x: h.x,
                                y: h.y,
                                p: (r.next_u64() & 1) as u8,
                            });
                        }
                    }
                    Source::Noise(rate) => {
                        let mut r = Rng::keyed(self.seed, &[si as u64, 3, s]);
                        for _ in 0..r.poisson(rate * SLICE_US as f64 * 1e-6) {
                            let v = r.next_u64();
                            slice.push(Event {
                                t: s + (((v & 0x3FF) * SLICE_US) >> 10),
                                x: ((((v >> 10) & 0xFFFF_FFFF) * u64::from(g.width)) >> 32) as u16,
                                y: ((((v >> 42) & 0x1F_FFFF) * u64::from(g.height)) >> 21) as u16,
                                p: (v >> 63) as u8,
                            });
                        }
                    }
                }
            }
            slice.sort_by_key(|e| e.t);
            out.extend_from_slice(&slice);
            s = e;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_cut_independent() {
        let sc = Scene::new(Geometry::IMX636, 7)
            .with(Source::Marker(Marker::new(100.5, 200.0, 10.0)))
            .with(Source::Noise(100_000.0))
            .with(Source::HotPixel(HotPixel {
                x: 3,
                y: 4,
                rate_hz: 500.0,
            }));
        let mut a = Vec::new();
        sc.generate(0, 300_000, &mut a);
        let mut b = Vec::new();
        sc.generate(0, 123_000, &mut b);
        sc.generate(123_000, 300_000, &mut b);
        assert_eq!(a, b);
        assert!(a.windows(2).all(|w| w[0].t <= w[1].t));
        assert!(a.iter().all(|e| e.x < 1280 && e.y < 720));
        let n = a.len() as f64;
        assert!((25_000.0..40_000.0).contains(&n), "{n}");
    }

    #[test]
    fn marker_truth_is_the_pixel_mean() {
        let m = Marker::new(100.5, 200.0, 10.0);
        let p = m.pixels(Geometry::IMX636);
        assert_eq!(p.len(), 6 * 13);
        assert_eq!(m.truth(Geometry::IMX636), (100.5, 200.0));
    }
}
