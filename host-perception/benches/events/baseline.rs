//! The straightforward implementation the fast path is measured against, written the way
//! the common open decoders and detectors are: an EVT 3.0 decoder that pushes every event
//! into a growing `Vec` and recomputes the time per event, and a detector that keeps its
//! per-pixel state in a `HashMap`, collects the window's pixels in a `HashSet` and
//! clusters them with a breadth-first search over `HashMap` lookups.
#![allow(
    clippy::unwrap_used,
    clippy::collapsible_if,
    clippy::collapsible_match,
    dead_code,
    missing_docs
)]

use std::collections::{HashMap, HashSet, VecDeque};

use subtrack_perception::events::Event;

/// Decodes EVT 3.0 words (no header) into a new `Vec`.
pub fn decode_evt3(bytes: &[u8]) -> Vec<Event> {
    let mut out = Vec::new();
    let (mut y, mut base_x, mut vp) = (0u16, 0u32, 0u8);
    let (mut high, mut low, mut last_high, mut epoch, mut have) = (0u64, 0u64, 0u64, 0u64, false);
    let mut i = 0;
    while i + 1 < bytes.len() {
        let w = u16::from(bytes[i]) | (u16::from(bytes[i + 1]) << 8);
        i += 2;
        let t = epoch + (high << 12) + low;
        match w >> 12 {
            0x0 => y = w & 0x7FF,
            0x2 => {
                if have {
                    out.push(Event {
                        t,
                        x: w & 0x7FF,
                        y,
                        p: ((w >> 11) & 1) as u8,
                    });
                }
            }
            0x3 => {
                base_x = u32::from(w & 0x7FF);
                vp = ((w >> 11) & 1) as u8;
            }
            0x4 | 0x5 => {
                let n = if w >> 12 == 4 { 12 } else { 8 };
                for b in 0..n {
                    if have && (w >> b) & 1 == 1 {
                        out.push(Event {
                            t,
                            x: (base_x + b) as u16,
                            y,
                            p: vp,
                        });
                    }
                }
                base_x += n;
            }
            0x6 => low = u64::from(w & 0xFFF),
            0x8 => {
                let h = u64::from(w & 0xFFF);
                if have && h + 2048 <= last_high {
                    epoch += 1 << 24;
                }
                last_high = h;
                high = h;
                low = 0;
                have = true;
            }
            _ => {}
        }
    }
    out
}

#[derive(Default, Clone, Copy)]
struct Px {
    pulse: u64,
    period: u64,
    agree: u32,
}

/// A cluster: centroid, frequency, pixel count.
#[derive(Debug, Clone, Copy)]
pub struct Cluster {
    pub u: f32,
    pub v: f32,
    pub freq_hz: f32,
    pub pixels: u32,
}

/// The same filter and clustering rules as the fast detector, on hash maps.
#[derive(Default)]
pub struct Detector {
    px: HashMap<(u16, u16, u8), Px>,
    locked: HashSet<(u16, u16)>,
    t_end: u64,
    pub windows: Vec<Vec<Cluster>>,
}

impl Detector {
    pub fn push(&mut self, e: Event) {
        if e.t >= self.t_end {
            if self.t_end > 0 {
                self.close();
            }
            self.t_end = e.t - e.t % 100_000 + 100_000;
        }
        let p = self.px.entry((e.x, e.y, e.p)).or_default();
        let dt = e.t.wrapping_sub(p.pulse);
        if dt < 2_000 {
            return;
        }
        p.pulse = e.t;
        if (80_000..=125_000).contains(&dt) {
            if p.agree > 0 && dt.abs_diff(p.period) * 100 <= 3 * p.period {
                p.agree += 1;
            } else {
                p.agree = 1;
            }
            p.period = dt;
        } else {
            p.agree = 0;
        }
        if p.agree >= 2 {
            self.locked.insert((e.x, e.y));
        }
    }

    fn period(&self, x: u16, y: u16) -> Option<u64> {
        [0u8, 1]
            .iter()
            .filter_map(|&q| {
                self.px
                    .get(&(x, y, q))
                    .filter(|p| p.agree >= 2)
                    .map(|p| p.period)
            })
            .next()
    }

    pub fn close(&mut self) {
        let mut seen = HashSet::new();
        let mut clusters = Vec::new();
        for &(x, y) in &self.locked {
            if !seen.insert((x, y)) {
                continue;
            }
            let mut q = VecDeque::from([(x, y)]);
            let (mut n, mut sx, mut sy, mut sf) = (0u32, 0f64, 0f64, 0f64);
            while let Some((cx, cy)) = q.pop_front() {
                let per = self.period(cx, cy).unwrap_or(1);
                n += 1;
                sx += f64::from(cx);
                sy += f64::from(cy);
                sf += 1e6 / per as f64;
                for dy in -1i32..=1 {
                    for dx in -1i32..=1 {
                        let (nx, ny) = (i32::from(cx) + dx, i32::from(cy) + dy);
                        if nx < 0 || ny < 0 {
                            continue;
                        }
                        let k = (nx as u16, ny as u16);
                        if self.locked.contains(&k) && !seen.contains(&k) {
                            if let Some(p2) = self.period(k.0, k.1) {
                                if p2.abs_diff(per) * 10 <= per {
                                    seen.insert(k);
                                    q.push_back(k);
                                }
                            }
                        }
                    }
                }
            }
            if n >= 4 {
                clusters.push(Cluster {
                    u: (sx / f64::from(n)) as f32,
                    v: (sy / f64::from(n)) as f32,
                    freq_hz: (sf / f64::from(n)) as f32,
                    pixels: n,
                });
            }
        }
        self.windows.push(clusters);
        self.locked.clear();
    }
}
