//! The SVG report: a top-down map like the paper's figure (galleries coloured by
//! lighting, walls, signs, the named points, the person's path, the pipeline's
//! estimated positions and the robot's path) above a plot of the robot–person
//! distance over time with the standoff line.

use crate::geom::V2;
use crate::metrics::{CycleSample, Metrics, TruthSample};
use crate::world::{Mine, Section, Wall};
use std::fmt::Write as _;

/// A labelled time interval drawn on the distance plot (a fault being active).
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Start, seconds.
    pub from_s: f64,
    /// End, seconds.
    pub to_s: f64,
    /// Label.
    pub label: String,
}

const W: f64 = 1000.0;
const MAP_H_MAX: f64 = 620.0;
const PLOT_H: f64 = 230.0;

fn section_fill(s: Section) -> &'static str {
    match s {
        Section::Entrance => "#f4dc7a",
        Section::Roundel => "#8a94a6",
        Section::CaveRetreat => "#c9a66b",
    }
}

struct View {
    lo: V2,
    scale: f64,
    top: f64,
    height: f64,
}

impl View {
    fn x(&self, p: V2) -> f64 {
        20.0 + (p.x - self.lo.x) * self.scale
    }
    fn y(&self, p: V2) -> f64 {
        self.top + self.height - (p.y - self.lo.y) * self.scale
    }
}

fn polyline(v: &View, pts: impl Iterator<Item = V2>) -> String {
    let mut s = String::new();
    for p in pts {
        let _ = write!(s, "{:.1},{:.1} ", v.x(p), v.y(p));
    }
    s
}

/// Renders the report.
pub fn svg(
    mine: &Mine,
    truth: &[TruthSample],
    cycles: &[CycleSample],
    metrics: &Metrics,
    markers: &[Marker],
    full_map: bool,
    follow_m: f64,
) -> String {
    // The area shown: the whole mine, or the run's paths with a margin.
    let (lo, hi) = if full_map || truth.is_empty() {
        let (a, b) = mine.bounds();
        (a - V2::new(5.0, 5.0), b + V2::new(5.0, 5.0))
    } else {
        let mut lo = V2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = V2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        for s in truth {
            for p in [s.robot, s.person] {
                lo = V2::new(lo.x.min(p.x), lo.y.min(p.y));
                hi = V2::new(hi.x.max(p.x), hi.y.max(p.y));
            }
        }
        (lo - V2::new(9.0, 9.0), hi + V2::new(9.0, 9.0))
    };
    let span = hi - lo;
    let scale = ((W - 40.0) / span.x).min(MAP_H_MAX / span.y);
    let map_h = span.y * scale;
    let top = 70.0;
    let v = View {
        lo,
        scale,
        top,
        height: map_h,
    };
    let plot_top = top + map_h + 95.0;
    let total_h = plot_top + PLOT_H + 60.0;
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{total_h:.0}" viewBox="0 0 {W} {total_h:.0}" font-family="DejaVu Sans, Arial, sans-serif">
<rect width="100%" height="100%" fill="white"/>
<defs><clipPath id="map"><rect x="20" y="{top:.1}" width="{:.1}" height="{map_h:.1}"/></clipPath></defs>
"#,
        W - 40.0
    );
    let m = metrics;
    let _ = write!(
        s,
        r##"<text x="20" y="28" font-size="20" font-weight="bold">subtrack simulation: {} (seed {})</text>
<text x="20" y="52" font-size="13" fill="#333">robot drove {:.0} m · min distance {:.2} m (standoff 1.5 m) · standoff violations {:.1} s · recall {:.0} % · target RMSE {:.2} m · false targets {}</text>
"##,
        xml(&m.scenario),
        m.seed,
        m.robot_distance_m,
        m.min_distance_m,
        m.standoff_violation_s,
        100.0 * m.recall_all.recall,
        m.target_rmse_m,
        m.false_targets
    );
    let _ = writeln!(
        s,
        r##"<rect x="20" y="{top:.1}" width="{:.1}" height="{map_h:.1}" fill="#3b3b3b"/>"##,
        W - 40.0
    );
    let _ = writeln!(s, r#"<g clip-path="url(#map)">"#);
    // Gallery floors, coloured by lighting section.
    let ring_px = mine.ring_width * scale;
    let _ = writeln!(
        s,
        r#"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="none" stroke="{}" stroke-width="{ring_px:.1}"/>"#,
        v.x(mine.ring_centre),
        v.y(mine.ring_centre),
        mine.ring_radius * scale,
        section_fill(Section::Roundel)
    );
    for g in &mine.galleries {
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{}" stroke-width="{:.1}" stroke-linejoin="miter"/>"#,
            polyline(&v, g.centre_line.iter().copied()),
            section_fill(g.section),
            g.width * scale
        );
    }
    // Walls.
    for w in &mine.walls {
        match w {
            Wall::Segment(a, b) => {
                let _ = writeln!(
                    s,
                    r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#111" stroke-width="1.5"/>"##,
                    v.x(*a),
                    v.y(*a),
                    v.x(*b),
                    v.y(*b)
                );
            }
            Wall::Circle { centre, radius, .. } => {
                let _ = writeln!(
                    s,
                    r##"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" fill="none" stroke="#111" stroke-width="1.5"/>"##,
                    v.x(*centre),
                    v.y(*centre),
                    radius * scale
                );
            }
        }
    }
    // Signs.
    for sg in &mine.signs {
        let (c, _) = sg.centre();
        let _ = writeln!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="7" height="7" fill="#ff8c00" stroke="#000" stroke-width="0.6"/>"##,
            v.x(c) - 3.5,
            v.y(c) - 3.5
        );
    }
    // Estimates (red dots) under the person's path (green) and the robot's (blue).
    let est_step = (cycles.len() / 3000).max(1);
    for c in cycles.iter().step_by(est_step) {
        if let Some(e) = c.estimate {
            let fill = if c.fused { "#e0301e" } else { "#ff9f9f" };
            let _ = writeln!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="2.2" fill="{fill}" fill-opacity="0.8"/>"#,
                v.x(e),
                v.y(e)
            );
        }
    }
    let step = (truth.len() / 4000).max(1);
    let _ = writeln!(
        s,
        r##"<polyline points="{}" fill="none" stroke="#18a558" stroke-width="1.6"/>"##,
        polyline(&v, truth.iter().step_by(step).map(|t| t.person))
    );
    let _ = writeln!(
        s,
        r##"<polyline points="{}" fill="none" stroke="#1f5fd6" stroke-width="2" stroke-dasharray="6 3"/>"##,
        polyline(&v, truth.iter().step_by(step).map(|t| t.robot))
    );
    if let (Some(a), Some(b)) = (truth.first(), truth.last()) {
        for (p, label) in [(a.person, "start"), (b.person, "end")] {
            let _ = writeln!(
                s,
                r##"<circle cx="{:.1}" cy="{:.1}" r="5" fill="#18a558" stroke="white" stroke-width="1.5"/><text x="{:.1}" y="{:.1}" font-size="12" fill="white">{label}</text>"##,
                v.x(p),
                v.y(p),
                v.x(p) + 7.0,
                v.y(p) + 14.0
            );
        }
    }
    // Named points.
    for (p, name) in [(mine.a, "A"), (mine.b, "B"), (mine.c, "C")] {
        let _ = writeln!(
            s,
            r##"<circle cx="{:.1}" cy="{:.1}" r="6" fill="white" stroke="#000"/><text x="{:.1}" y="{:.1}" font-size="18" font-weight="bold" fill="white" stroke="#000" stroke-width="0.6">{name}</text>"##,
            v.x(p),
            v.y(p),
            v.x(p) + 9.0,
            v.y(p) - 8.0
        );
    }
    let _ = writeln!(s, "</g>");
    // Scale bar.
    let bar_m = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0]
        .into_iter()
        .find(|m| m * scale >= 80.0)
        .unwrap_or(100.0);
    let by = top + map_h - 16.0;
    let _ = writeln!(
        s,
        r#"<line x1="34" y1="{by:.1}" x2="{:.1}" y2="{by:.1}" stroke="white" stroke-width="4"/><text x="34" y="{:.1}" font-size="12" fill="white">{bar_m} m</text>"#,
        34.0 + bar_m * scale,
        by - 7.0
    );
    // Legend: a strip under the map.
    let legend: [(&str, &str, &str); 8] = [
        ("line", "#18a558", "person (truth)"),
        ("dash", "#1f5fd6", "robot"),
        ("dot", "#e0301e", "estimate, both sensors"),
        ("dot", "#ff9f9f", "estimate, LiDAR only"),
        ("sign", "#ff8c00", "reflective sign"),
        ("box", "#f4dc7a", "Entrance (lit)"),
        ("box", "#8a94a6", "Roundel (dark)"),
        ("box", "#c9a66b", "Cave retreat (low light)"),
    ];
    let ly = top + map_h + 18.0;
    for (i, (kind, color, label)) in legend.iter().enumerate() {
        let lx = 20.0 + (i % 4) as f64 * 240.0;
        let y = ly + (i / 4) as f64 * 20.0;
        let mark = match *kind {
            "line" => format!(
                r#"<line x1="{lx}" y1="{y}" x2="{}" y2="{y}" stroke="{color}" stroke-width="3"/>"#,
                lx + 22.0
            ),
            "dash" => format!(
                r#"<line x1="{lx}" y1="{y}" x2="{}" y2="{y}" stroke="{color}" stroke-width="2.5" stroke-dasharray="6 3"/>"#,
                lx + 22.0
            ),
            "dot" => format!(
                r#"<circle cx="{}" cy="{y}" r="4" fill="{color}"/>"#,
                lx + 11.0
            ),
            "sign" => format!(
                r#"<rect x="{}" y="{}" width="8" height="8" fill="{color}" stroke="black" stroke-width="0.6"/>"#,
                lx + 7.0,
                y - 4.0
            ),
            _ => format!(
                r#"<rect x="{lx}" y="{}" width="22" height="12" fill="{color}"/>"#,
                y - 6.0
            ),
        };
        let _ = writeln!(
            s,
            r#"{mark}<text x="{}" y="{}" font-size="12">{label}</text>"#,
            lx + 30.0,
            y + 4.0
        );
    }
    distance_plot(&mut s, truth, markers, plot_top, follow_m);
    s.push_str("</svg>\n");
    s
}

fn distance_plot(s: &mut String, truth: &[TruthSample], markers: &[Marker], top: f64, follow: f64) {
    let left = 70.0;
    let width = W - left - 30.0;
    let t_end = truth.last().map_or(1.0, |x| x.t).max(1.0);
    let d_max = truth
        .iter()
        .map(|x| x.robot.dist(x.person))
        .fold(3.0f64, f64::max)
        .min(15.0)
        .ceil();
    let px = |t: f64| left + t / t_end * width;
    let py = |d: f64| top + PLOT_H - d.min(d_max) / d_max * PLOT_H;
    let _ = writeln!(
        s,
        r#"<text x="{left}" y="{:.1}" font-size="15" font-weight="bold">Robot–person distance over time</text>"#,
        top - 14.0
    );
    // Section bands behind the plot, from the person's section.
    let mut i = 0;
    while i < truth.len() {
        let sec = truth[i].section;
        let mut j = i;
        while j + 1 < truth.len() && truth[j + 1].section == sec {
            j += 1;
        }
        let _ = writeln!(
            s,
            r#"<rect x="{:.1}" y="{top:.1}" width="{:.1}" height="{PLOT_H}" fill="{}" fill-opacity="0.45"/>"#,
            px(truth[i].t),
            (px(truth[j].t) - px(truth[i].t)).max(0.5),
            section_fill(sec)
        );
        i = j + 1;
    }
    for mk in markers {
        let _ = writeln!(
            s,
            r##"<rect x="{:.1}" y="{top:.1}" width="{:.1}" height="{PLOT_H}" fill="#d62728" fill-opacity="0.15" stroke="#d62728" stroke-dasharray="3 2"/><text x="{:.1}" y="{:.1}" font-size="11" fill="#a01010">{}</text>"##,
            px(mk.from_s),
            (px(mk.to_s) - px(mk.from_s)).max(1.0),
            px(mk.from_s) + 3.0,
            top + 13.0,
            xml(&mk.label)
        );
    }
    // Axes and grid.
    let _ = writeln!(
        s,
        r##"<rect x="{left}" y="{top:.1}" width="{width:.1}" height="{PLOT_H}" fill="none" stroke="#333"/>"##
    );
    let mut d = 0.0;
    let dstep = if d_max > 8.0 { 2.0 } else { 1.0 };
    while d <= d_max + 1e-9 {
        let _ = writeln!(
            s,
            r##"<line x1="{left}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#ccc" stroke-width="0.6"/><text x="{:.1}" y="{:.1}" font-size="11" text-anchor="end">{d:.0} m</text>"##,
            py(d),
            left + width,
            py(d),
            left - 6.0,
            py(d) + 4.0
        );
        d += dstep;
    }
    let tstep = [5.0, 10.0, 20.0, 30.0, 60.0, 120.0]
        .into_iter()
        .find(|st| t_end / st <= 12.0)
        .unwrap_or(120.0);
    let mut t = 0.0;
    while t <= t_end + 1e-9 {
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="middle">{t:.0}</text>"#,
            px(t),
            top + PLOT_H + 16.0
        );
        t += tstep;
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" font-size="12" text-anchor="middle">time (s)</text>"#,
        left + width / 2.0,
        top + PLOT_H + 34.0
    );
    // Standoff line and the distance curve.
    let _ = writeln!(
        s,
        r##"<line x1="{left}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#d62728" stroke-width="1.5" stroke-dasharray="8 4"/><text x="{:.1}" y="{:.1}" font-size="11" fill="#d62728" text-anchor="end">standoff 1.5 m</text>"##,
        py(1.5),
        left + width,
        py(1.5),
        left + width - 4.0,
        py(1.5) + 14.0
    );
    if (follow - 1.5).abs() > 1e-6 {
        let _ = writeln!(
            s,
            r##"<line x1="{left}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#555" stroke-width="1" stroke-dasharray="2 3"/><text x="{:.1}" y="{:.1}" font-size="11" fill="#555" text-anchor="end">following distance {follow:.1} m</text>"##,
            py(follow),
            left + width,
            py(follow),
            left + width - 4.0,
            py(follow) - 5.0
        );
    }
    let step = (truth.len() / 3000).max(1);
    let mut pts = String::new();
    for x in truth.iter().step_by(step) {
        let _ = write!(pts, "{:.1},{:.1} ", px(x.t), py(x.robot.dist(x.person)));
    }
    let _ = writeln!(
        s,
        r##"<polyline points="{pts}" fill="none" stroke="#1f5fd6" stroke-width="1.8"/>"##
    );
}

fn xml(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::{MetricParams, compute};

    #[test]
    fn report_has_map_paths_and_plot() {
        let mine = Mine::standard();
        let truth: Vec<TruthSample> = (0..100)
            .map(|i| TruthSample {
                t: i as f64 * 0.1,
                robot: V2::new(-40.0 + i as f64 * 0.07, 0.0),
                robot_yaw: 0.0,
                person: V2::new(-38.0 + i as f64 * 0.07, 0.0),
                person_vel: V2::new(0.7, 0.0),
                robot_v: 0.7,
                section: Section::Entrance,
            })
            .collect();
        let p = MetricParams {
            standoff: 1.5,
            follow: 1.5,
            reverse_speed: 0.7,
            warmup_s: 0.0,
        };
        let m = compute("unit <test>", 3, &truth, &[], &p);
        let svg = svg(&mine, &truth, &[], &m, &[], false, 2.0);
        assert!(svg.starts_with("<svg"));
        assert!(svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("unit &lt;test&gt;"));
        assert!(svg.contains("#18a558") && svg.contains("#1f5fd6"));
        assert!(svg.contains("standoff 1.5 m"));
        assert_eq!(svg.matches("<polyline").count(), 3 + 3);
        assert!(svg.contains("following distance 2.0 m"));
    }
}
