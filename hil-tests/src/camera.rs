//! The event camera: a 1280x720 pinhole under the LiDAR that sees the vest's bands
//! and the signs blink where the LiDAR's beams return from them, at the instants the
//! azimuth sweep passes, plus background noise, hot pixels, 100 Hz lamp flicker and
//! motion edges in the lit entrance.
//!
//! Model of the blinking: a retro-reflector sends the 865 nm pulse back towards its
//! source in a narrow cone; the camera, a few centimetres under the LiDAR, is inside
//! that cone. Each beam (one channel) lights a horizontal line on the reflector as it
//! sweeps, `spot_rows` pixels tall (the beam divergence), and each pixel on that line
//! gets an ON event when the beam passes its azimuth and an OFF event a few hundred
//! microseconds later. The chance that a lit pixel fires falls with ambient light
//! (less contrast in the lit entrance) and with range. A second robot's LiDAR lights
//! the same reflectors at its own rate; the camera sees those returns only at small
//! observation angles (Gaussian fall-off, `observation_deg`).

use crate::geom::{V2, ray_circle};
use crate::lidar::{Actors, LidarConfig, SensorPose};
use crate::person::Vest;
use crate::rng::Rng;
use crate::world::{Mine, Section};
use core::f64::consts::PI;

/// One change-detection event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct CamEvent {
    /// Time, microseconds.
    pub t_us: u64,
    /// Row.
    pub y: u16,
    /// Column.
    pub x: u16,
    /// Polarity: true for ON (brighter).
    pub on: bool,
}

/// Pinhole intrinsics and the sensor's noise figures.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraConfig {
    /// Width, pixels.
    pub width: u16,
    /// Height, pixels.
    pub height: u16,
    /// Focal length along u, pixels.
    pub fx: f64,
    /// Focal length along v, pixels.
    pub fy: f64,
    /// Principal point column.
    pub cx: f64,
    /// Principal point row.
    pub cy: f64,
    /// Background-activity rate over the whole sensor, events per second, in the
    /// lit, low-light and dark sections.
    pub noise_rate: [f64; 3],
    /// Number of hot pixels (random places from the seed).
    pub hot_pixels: u16,
    /// Mean event rate of a hot pixel, hertz (random times, not periodic).
    pub hot_rate_hz: f64,
    /// Height of the line a beam lights on a reflector, pixels.
    pub spot_rows: u16,
    /// Delay from ON to OFF of a lit pixel, microseconds.
    pub off_delay_us: f64,
    /// Timing jitter (one sigma), microseconds.
    pub jitter_us: f64,
    /// Observation angle scale for another source's returns, degrees.
    pub observation_deg: f64,
    /// Lamp flicker frequency, hertz (100 Hz: twice the 50 Hz mains).
    pub flicker_hz: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 1280,
            height: 720,
            fx: 640.0,
            fy: 640.0,
            cx: 640.0,
            cy: 360.0,
            noise_rate: [20_000.0, 40_000.0, 60_000.0],
            hot_pixels: 4,
            hot_rate_hz: 150.0,
            spot_rows: 4,
            off_delay_us: 300.0,
            jitter_us: 30.0,
            observation_deg: 6.0,
            flicker_hz: 100.0,
        }
    }
}

/// A LiDAR whose light the camera may see: its pose, beams and sweep timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LightSource {
    /// Pose of the LiDAR.
    pub pose: SensorPose,
    /// Its scan mode (channels, field of view, rate).
    pub lidar: LidarConfig,
    /// Start time of one of its revolutions, microseconds (its phase).
    pub phase_us: u64,
    /// Whether it is the camera's own LiDAR (no observation-angle loss).
    pub own: bool,
}

/// What the camera renders in one time window.
pub struct Frame<'a> {
    /// The mine.
    pub mine: &'a Mine,
    /// The person's vest.
    pub vest: &'a Vest,
    /// The scene in the middle of the window.
    pub actors: Actors,
    /// Camera pose at the start of the window (optical centre, yaw).
    pub cam_start: SensorPose,
    /// Camera pose at the end of the window.
    pub cam_end: SensorPose,
    /// LiDARs lighting the scene.
    pub sources: &'a [LightSource],
    /// Seed of the per-blink draws (a blink's events do not depend on how time is cut
    /// into windows).
    pub spot_seed: u64,
    /// The helmet lamp's direction (world yaw) while the person looks back at the
    /// robot; `None` when the lamp points away from the camera.
    pub glare: Option<f64>,
}

impl CameraConfig {
    /// Pixel of a world point seen from `cam`, if in front of the camera and inside
    /// the image (returns unrounded coordinates and the depth).
    pub fn project(&self, cam: &SensorPose, p: V2, z: f64) -> Option<(f64, f64, f64)> {
        let rel = (p - cam.origin).rotate(-cam.yaw);
        let depth = rel.x;
        if depth < 0.1 {
            return None;
        }
        let u = self.cx - self.fx * rel.y / depth;
        let v = self.cy - self.fy * (z - cam.z) / depth;
        (u >= 0.0 && v >= 0.0 && u < self.width as f64 && v < self.height as f64)
            .then_some((u, v, depth))
    }

    /// Pixel of a world point seen from `cam` wherever it falls on the image plane (it
    /// may be outside the sensor), if in front of the camera: for blobs that overlap
    /// the image edge.
    pub fn project_unclipped(&self, cam: &SensorPose, p: V2, z: f64) -> Option<(f64, f64, f64)> {
        let rel = (p - cam.origin).rotate(-cam.yaw);
        let depth = rel.x;
        (depth >= 0.1).then(|| {
            (
                self.cx - self.fx * rel.y / depth,
                self.cy - self.fy * (z - cam.z) / depth,
                depth,
            )
        })
    }

    /// The hot pixels for a seed (fixed for a camera).
    pub fn hot_pixel_sites(&self, rng: &mut Rng) -> Vec<(u16, u16)> {
        (0..self.hot_pixels)
            .map(|_| {
                (
                    rng.below(self.width as u64) as u16,
                    rng.below(self.height as u64) as u16,
                )
            })
            .collect()
    }
}

fn lerp_pose(a: &SensorPose, b: &SensorPose, f: f64) -> SensorPose {
    SensorPose {
        origin: a.origin + (b.origin - a.origin) * f,
        z: a.z + (b.z - a.z) * f,
        yaw: a.yaw + crate::geom::wrap(b.yaw - a.yaw) * f,
    }
}

/// Renders all events with times in `[t0, t1)`, sorted by time, into `out`.
pub fn render_window(
    cfg: &CameraConfig,
    frame: &Frame<'_>,
    t0: u64,
    t1: u64,
    hot: &[(u16, u16)],
    rng: &mut Rng,
    out: &mut Vec<CamEvent>,
) {
    let start = out.len();
    let cam = lerp_pose(&frame.cam_start, &frame.cam_end, 0.5);
    let section = frame.mine.section_at(cam.origin);
    let dt_s = (t1 - t0) as f64 * 1e-6;
    reflectors(cfg, frame, &cam, section, t0, t1, out);
    // Background activity: uniform in space and time, random polarity.
    let rate = match section {
        Section::Entrance => cfg.noise_rate[0],
        Section::CaveRetreat => cfg.noise_rate[1],
        Section::Roundel => cfg.noise_rate[2],
    };
    let mut t = t0 as f64 + rng.exponential(1e6 / rate);
    while t < t1 as f64 {
        out.push(CamEvent {
            t_us: t as u64,
            x: rng.below(cfg.width as u64) as u16,
            y: rng.below(cfg.height as u64) as u16,
            on: rng.chance(0.5),
        });
        t += rng.exponential(1e6 / rate);
    }
    for &(x, y) in hot {
        let mut t = t0 as f64 + rng.exponential(1e6 / cfg.hot_rate_hz);
        while t < t1 as f64 {
            out.push(CamEvent {
                t_us: t as u64,
                x,
                y,
                on: rng.chance(0.5),
            });
            t += rng.exponential(1e6 / cfg.hot_rate_hz);
        }
    }
    // Flickering lamps: the helmet lamp during glare, the entrance's roof lamps.
    let p = &frame.actors.person;
    let mut lamps: Vec<(V2, f64, f64)> = Vec::new();
    if let Some(lamp_yaw) = frame.glare {
        let lamp = p.position + V2::from_angle(lamp_yaw) * 0.15;
        let to_cam = (cam.origin - lamp).unit();
        if V2::from_angle(lamp_yaw).dot(to_cam) > 0.5 {
            // The lamp shining into the lens: its flicker lights a flare around it.
            lamps.push((lamp, frame.vest.lamp_height, 100.0));
        }
    }
    if section == Section::Entrance {
        for &(at, z) in &frame.mine.lamps {
            if at.dist(cam.origin) < 30.0 {
                lamps.push((at, z, 6.0));
            }
        }
    }
    let period = 1e6 / cfg.flicker_hz;
    for (at, z, size) in lamps {
        let Some((u, v, depth)) = cfg.project_unclipped(&cam, at, z) else {
            continue;
        };
        let r = (size / depth).clamp(2.0, 60.0);
        if u + r < 0.0 || v + r < 0.0 || u - r >= cfg.width as f64 || v - r >= cfg.height as f64 {
            continue;
        }
        let phase = rng.uniform() * period;
        let mut k = ((t0 as f64 - phase) / period).floor();
        loop {
            let tk = phase + k * period;
            if tk >= t1 as f64 {
                break;
            }
            for (dt, on) in [(0.0, true), (period / 2.0, false)] {
                let te = tk + dt;
                if te < t0 as f64 || te >= t1 as f64 {
                    continue;
                }
                let ri = r.ceil() as i32;
                for dy in -ri..=ri {
                    for dx in -ri..=ri {
                        if (dx * dx + dy * dy) as f64 > r * r || !rng.chance(0.9) {
                            continue;
                        }
                        let (x, y) = (u as i32 + dx, v as i32 + dy);
                        if x < 0 || y < 0 || x >= cfg.width as i32 || y >= cfg.height as i32 {
                            continue;
                        }
                        let jt = te + rng.normal() * cfg.jitter_us;
                        out.push(CamEvent {
                            t_us: jt.clamp(t0 as f64, t1 as f64 - 1.0) as u64,
                            x: x as u16,
                            y: y as u16,
                            on,
                        });
                    }
                }
            }
            k += 1.0;
        }
    }
    if section == Section::Entrance {
        motion_edges(cfg, frame, t0, t1, dt_s, rng, out);
    }
    out[start..].sort_unstable();
}

/// Vertical edges (wall features, the person's outline) that move across the image
/// while the robot moves or turns in the lit section.
fn motion_edges(
    cfg: &CameraConfig,
    frame: &Frame<'_>,
    t0: u64,
    t1: u64,
    dt_s: f64,
    rng: &mut Rng,
    out: &mut Vec<CamEvent>,
) {
    let cam0 = &frame.cam_start;
    let p = &frame.actors.person;
    let side = (p.position - cam0.origin).unit().perp() * frame.vest.radius;
    let mut edges: Vec<(V2, f64, f64)> = frame
        .mine
        .features
        .iter()
        .filter(|f| f.at.dist(cam0.origin) < 25.0)
        .map(|f| (f.at, f.z_lo, f.z_hi))
        .collect();
    edges.push((p.position + side, 0.0, frame.vest.height));
    edges.push((p.position - side, 0.0, frame.vest.height));
    let steps = ((dt_s / 0.002).round() as usize).max(1);
    for (at, z_lo, z_hi) in edges {
        // Hidden behind a wall or the person: no edge.
        let dir = at - cam0.origin;
        let dist = dir.norm();
        let hits = frame.mine.cast(cam0.origin, dir.unit(), dist + 1.0);
        if hits.wall.is_some_and(|w| w < dist - 0.1) {
            continue;
        }
        if let Some((s, _)) = ray_circle(cam0.origin, dir.unit(), p.position, frame.vest.radius)
            && s > 0.0
            && s < dist - 0.05
        {
            continue;
        }
        let mut prev = None;
        for k in 0..=steps {
            let f = k as f64 / steps as f64;
            let cam = lerp_pose(&frame.cam_start, &frame.cam_end, f);
            let Some((u, _, depth)) = cfg.project(&cam, at, 0.5 * (z_lo + z_hi)) else {
                prev = None;
                continue;
            };
            if let Some(u_prev) = prev {
                let (a, b): (f64, f64) = (u_prev, u);
                let on = b > a;
                let (lo, hi) = (a.min(b).ceil() as i32, a.max(b).floor() as i32);
                let v_top = cfg.cy - cfg.fy * (z_hi - cam.z) / depth;
                let v_bot = cfg.cy - cfg.fy * (z_lo - cam.z) / depth;
                let (r0, r1) = (
                    v_top.max(0.0) as i32,
                    v_bot.min(cfg.height as f64 - 1.0) as i32,
                );
                let t_step = t0 as f64 + (f - 0.5 / steps as f64) * (t1 - t0) as f64;
                for x in lo..=hi.min(lo + 40) {
                    if x < 0 || x >= cfg.width as i32 {
                        continue;
                    }
                    for y in r0..=r1 {
                        if rng.chance(0.3) {
                            let t = t_step + rng.uniform() * 2000.0;
                            out.push(CamEvent {
                                t_us: (t as u64).clamp(t0, t1 - 1),
                                x: x as u16,
                                y: y as u16,
                                on,
                            });
                        }
                    }
                }
            }
            prev = Some(u);
        }
    }
}

/// Events from LiDAR light returned by the vest's bands and the signs.
#[allow(clippy::too_many_arguments)]
fn reflectors(
    cfg: &CameraConfig,
    frame: &Frame<'_>,
    cam: &SensorPose,
    section: Section,
    t0: u64,
    t1: u64,
    out: &mut Vec<CamEvent>,
) {
    let mine = frame.mine;
    let vest = frame.vest;
    let person = &frame.actors.person;
    // Columns where a reflector can be: the person's and the signs' extents.
    let mut spans: Vec<(i32, i32)> = Vec::new();
    let mut span_of = |c: V2, half: f64, z: f64| {
        let d = c - cam.origin;
        if d.norm() > 40.0 {
            return;
        }
        let side = d.unit().perp() * half;
        let a = cfg.project(cam, c + side, z).map(|x| x.0);
        let b = cfg.project(cam, c - side, z).map(|x| x.0);
        let (lo, hi) = match (a, b) {
            (Some(a), Some(b)) => (a.min(b), a.max(b)),
            (Some(a), None) | (None, Some(a)) => {
                if (c - cam.origin).rotate(-cam.yaw).y > 0.0 {
                    (0.0, a)
                } else {
                    (a, cfg.width as f64 - 1.0)
                }
            }
            (None, None) => return,
        };
        spans.push((lo.floor() as i32 - 1, hi.ceil() as i32 + 1));
    };
    span_of(person.position, vest.radius, cam.z);
    for sg in &mine.signs {
        let (c, _) = sg.centre();
        span_of(c, sg.a.dist(sg.b) / 2.0, cam.z);
    }
    let light = section.light();
    let contrast = 1.0 - 0.45 * light;
    let half_rows = cfg.spot_rows as f64 / 2.0;
    let mut lit_columns = vec![false; cfg.width as usize];
    for (lo, hi) in spans {
        for u in lo.max(0)..=hi.min(cfg.width as i32 - 1) {
            lit_columns[u as usize] = true;
        }
    }
    let margin = cfg.off_delay_us + 5.0 * cfg.jitter_us;
    let (lo_t, hi_t) = (t0 as f64 - margin, t1 as f64 + 5.0 * cfg.jitter_us);
    for (u, _) in lit_columns.iter().enumerate().filter(|(_, l)| **l) {
        let psi = cam.yaw - ((u as f64 + 0.5 - cfg.cx) / cfg.fx).atan();
        // Skip columns no beam sweeps during the window (the own LiDAR is above the
        // camera, so its sweep time follows from the column's azimuth).
        let maybe = frame.sources.iter().any(|src| {
            if !src.own {
                return true;
            }
            let frac = LidarConfig::sweep_fraction(crate::geom::wrap(psi - src.pose.yaw));
            let period = src.lidar.period_us() as f64;
            let k = ((lo_t - 2000.0 - src.phase_us as f64 - frac * period) / period).ceil();
            src.phase_us as f64 + (k + frac) * period < hi_t + 2000.0
        });
        if !maybe {
            continue;
        }
        let d = V2::from_angle(psi);
        let hits = mine.cast(cam.origin, d, 60.0);
        let wall = hits.wall.unwrap_or(60.0);
        // The first reflector along this column: the person (if nearer) or a sign.
        let mut target: Option<(f64, Option<usize>)> = None;
        if let Some((s, _)) = ray_circle(cam.origin, d, person.position, vest.radius)
            && s > 0.0
            && s < wall
        {
            target = Some((s, None));
        }
        if let Some((i, s)) = hits.sign
            && target.is_none_or(|(sp, _)| s < sp)
        {
            target = Some((s, Some(i)));
        }
        let Some((s, sign)) = target else { continue };
        let pt = cam.origin + d * s;
        let depth = s * (psi - cam.yaw).cos();
        let normal = match sign {
            None => (pt - person.position).unit(),
            Some(_) => (cam.origin - pt).unit(),
        };
        for (si, src) in frame.sources.iter().enumerate() {
            let to_src = src.pose.origin - pt;
            let h = to_src.norm();
            if h < 0.05 || normal.dot(to_src.unit()) <= 0.05 {
                continue;
            }
            let mut gain = 1.0;
            if !src.own {
                // Light from elsewhere must reach the reflector, and come back to the
                // camera within the reflector's return cone.
                let back = mine.cast(src.pose.origin, (-to_src).unit(), h);
                if back.wall.is_some_and(|w| w < h - 0.05) {
                    continue;
                }
                let obs = to_src
                    .unit()
                    .dot((cam.origin - pt).unit())
                    .clamp(-1.0, 1.0)
                    .acos();
                let k = obs / cfg.observation_deg.to_radians();
                gain = (-k * k).exp();
            }
            // Sweep timing: when this source's beam points at the reflector.
            let az = ((-to_src).angle() - src.pose.yaw + PI).rem_euclid(2.0 * PI) - PI;
            if !src.lidar.in_window(az) {
                continue;
            }
            let period = src.lidar.period_us() as f64;
            let frac = LidarConfig::sweep_fraction(az);
            for ring in 0..src.lidar.channels {
                let z = src.pose.z + h * src.lidar.elevation(ring).tan();
                let on_reflector = match sign {
                    None => vest.is_band(person.heading, (pt - person.position).angle(), z),
                    Some(i) => z >= mine.signs[i].z_lo && z <= mine.signs[i].z_hi,
                };
                if !on_reflector {
                    continue;
                }
                let v = cfg.cy - cfg.fy * (z - cam.z) / depth;
                let p_fire = gain * contrast * (1.0 - (h / 40.0).min(1.0) * 0.6);
                // Each revolution of this source that lights the point near the window;
                // a blink's draws come from its own seed, so an ON and its OFF agree
                // when they fall in different windows.
                let first = ((lo_t - src.phase_us as f64 - frac * period) / period).ceil();
                let mut kk = first;
                loop {
                    let t_on = src.phase_us as f64 + (kk + frac) * period;
                    if t_on >= hi_t {
                        break;
                    }
                    let rev = kk as i64 as u64;
                    kk += 1.0;
                    let r0 = (v - half_rows).round() as i32;
                    for y in r0..r0 + cfg.spot_rows as i32 {
                        if y < 0 || y >= cfg.height as i32 {
                            continue;
                        }
                        let key = frame
                            .spot_seed
                            .wrapping_add((si as u64) << 56)
                            .wrapping_add(rev.wrapping_mul(0x9E37_79B9))
                            .wrapping_add((u as u64) << 20)
                            .wrapping_add((y as u64) << 8)
                            .wrapping_add(u64::from(ring));
                        let mut sr = Rng::new(key);
                        if !sr.chance(p_fire) {
                            continue;
                        }
                        let ton = t_on + sr.normal() * cfg.jitter_us;
                        let toff = ton + cfg.off_delay_us + sr.normal() * cfg.jitter_us;
                        for (t, on) in [(ton, true), (toff, false)] {
                            if t >= t0 as f64 && t < t1 as f64 {
                                out.push(CamEvent {
                                    t_us: t as u64,
                                    x: u as u16,
                                    y: y as u16,
                                    on,
                                });
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::person::PersonState;

    fn scene(glare: bool) -> (Mine, Vest, Actors, SensorPose) {
        let mine = Mine::standard();
        let vest = Vest::default();
        let actors = Actors {
            person: PersonState {
                position: V2::new(0.0, -18.0) + V2::new(2.5, 0.0),
                velocity: V2::default(),
                heading: if glare { PI } else { 0.0 },
                looking_back: glare,
                walked_m: 0.0,
            },
            other: None,
        };
        let cam = SensorPose {
            origin: V2::new(0.0, -18.0),
            z: 0.67,
            yaw: 0.0,
        };
        (mine, vest, actors, cam)
    }

    fn own(cam: &SensorPose, rate: f64) -> LightSource {
        LightSource {
            pose: SensorPose {
                z: cam.z + 0.08,
                ..*cam
            },
            lidar: LidarConfig::os0(128, 1024, rate),
            phase_us: 0,
            own: true,
        }
    }

    #[test]
    fn vest_blinks_once_per_revolution_at_the_sweep_time() {
        let (mine, vest, actors, cam) = scene(false);
        let cfg = CameraConfig {
            noise_rate: [0.0; 3],
            hot_pixels: 0,
            ..CameraConfig::default()
        };
        let src = [own(&cam, 10.0)];
        let frame = Frame {
            mine: &mine,
            vest: &vest,
            actors,
            cam_start: cam,
            cam_end: cam,
            sources: &src,
            spot_seed: 7,
            glare: None,
        };
        let mut rng = Rng::new(3);
        let mut ev = Vec::new();
        render_window(&cfg, &frame, 0, 300_000, &[], &mut rng, &mut ev);
        let on: Vec<&CamEvent> = ev.iter().filter(|e| e.on).collect();
        assert!(on.len() > 200, "{}", on.len());
        // All ON events fall in three bursts, 100 ms apart, around mid-scan.
        for e in &on {
            let phase = (e.t_us % 100_000) as f64;
            assert!((phase - 50_000.0).abs() < 4_000.0, "t {}", e.t_us);
            assert!((e.x as f64 - 640.0).abs() < 60.0, "x {}", e.x);
        }
        // Per pixel: ON events a whole number of revolutions apart (10 Hz), at most
        // one per revolution (a pixel may miss a blink).
        for px in on.iter().take(50) {
            let same: Vec<u64> = on
                .iter()
                .filter(|e| e.x == px.x && e.y == px.y)
                .map(|e| e.t_us)
                .collect();
            for w in same.windows(2) {
                let d = (w[1] - w[0]) as f64 / 100_000.0;
                assert!(d > 0.9 && (d - d.round()).abs() < 0.01, "{same:?}");
            }
        }
        // Rows sit at the band heights projected through the pinhole.
        // The body surface is 2.3 m (centre) to 2.5 m (edges) from the camera.
        let v_of = |z: f64, depth: f64| 360.0 - 640.0 * (z - 0.67) / depth;
        for e in &on {
            let y = e.y as f64;
            let in_lo = y <= v_of(1.0, 2.5) + 3.0 && y >= v_of(1.05, 2.3) - 3.0;
            let in_hi = y <= v_of(1.25, 2.5) + 3.0 && y >= v_of(1.30, 2.3) - 3.0;
            assert!(in_lo || in_hi, "row {y}");
        }
        assert!(ev.windows(2).all(|w| w[0].t_us <= w[1].t_us));
    }

    #[test]
    fn twenty_hertz_source_and_glare_and_noise() {
        let (mine, vest, actors, cam) = scene(true);
        let cfg = CameraConfig::default();
        let src = [own(&cam, 20.0)];
        let frame = Frame {
            mine: &mine,
            vest: &vest,
            actors,
            cam_start: cam,
            cam_end: cam,
            sources: &src,
            spot_seed: 7,
            glare: Some(PI),
        };
        let mut rng = Rng::new(4);
        let hot = cfg.hot_pixel_sites(&mut rng);
        let mut ev = Vec::new();
        render_window(&cfg, &frame, 0, 100_000, &hot, &mut rng, &mut ev);
        // The bands blink twice in 100 ms at 20 Hz.
        let band_on: Vec<u64> = ev
            .iter()
            .filter(|e| e.on && (e.x as i32 - 640).abs() < 40 && e.y > 200 && e.y < 300)
            .map(|e| e.t_us)
            .collect();
        let early = band_on.iter().filter(|t| **t < 50_000).count();
        let late = band_on.len() - early;
        assert!(early > 20 && late > 20, "{early} {late}");
        // The helmet lamp flickers at 100 Hz: ten ON bursts in the window.
        let lamp_v = 360.0 - 640.0 * (1.72 - 0.67) / 2.35;
        let lamp_on: Vec<u64> = ev
            .iter()
            .filter(|e| e.on && ((e.y as f64) - lamp_v).abs() < 8.0 && (e.x as i32 - 640).abs() < 8)
            .map(|e| e.t_us / 10_000)
            .collect();
        let mut bursts = lamp_on.clone();
        bursts.dedup();
        assert!(bursts.len() >= 9, "{bursts:?}");
        // Roughly 60 kev/s of noise in the dark roundel.
        assert!(ev.len() > 5_000, "{}", ev.len());
    }
}
