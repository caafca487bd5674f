//! A minimal SVG line-plot writer for the report: one or more named series of `(x, y)` points,
//! linear or logarithmic axes, a legend, a title and a caption line (machine and repeats). No
//! dependencies; the output is a standalone SVG 1.1 document.

use std::fmt::Write as _;

/// One named series.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend label.
    pub name: String,
    /// Points; non-finite or (on a log axis) non-positive points are skipped.
    pub points: Vec<(f64, f64)>,
}

/// A line plot.
#[derive(Clone, Debug)]
pub struct Plot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub log_x: bool,
    pub log_y: bool,
    /// Small print under the plot (machine, repeats, medians).
    pub caption: String,
    pub series: Vec<Series>,
}

const W: f64 = 640.0;
const H: f64 = 400.0;
const L: f64 = 70.0;
const R: f64 = 170.0;
const T: f64 = 40.0;
const B: f64 = 70.0;
const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn tr(v: f64, log: bool) -> Option<f64> {
    if !v.is_finite() {
        return None;
    }
    if log {
        (v > 0.0).then(|| v.log10())
    } else {
        Some(v)
    }
}

fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.3}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    } else {
        format!("{v:.4}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    }
}

fn ticks(lo: f64, hi: f64, log: bool) -> Vec<(f64, String)> {
    if log {
        let (a, b) = (lo.floor() as i32, hi.ceil() as i32);
        let step = ((b - a) / 6).max(1);
        let inside = |t: f64| t >= lo - 1e-9 && t <= hi + 1e-9;
        let decades: Vec<(f64, String)> = (a..=b)
            .step_by(step as usize)
            .map(|e| (f64::from(e), fmt_tick(10f64.powi(e))))
            .filter(|(t, _)| inside(*t))
            .collect();
        if decades.len() >= 2 {
            return decades;
        }
        // Less than a decade drawn: 1-2-5 steps within the decades, then (narrower still) the
        // linear axis's ticks of the values, placed at their logarithms.
        let sub: Vec<(f64, String)> = (a..=b)
            .flat_map(|e| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(e)))
            .map(|v| (v.log10(), fmt_tick(v)))
            .filter(|(t, _)| inside(*t))
            .collect();
        if sub.len() >= 2 {
            return sub;
        }
        ticks(10f64.powf(lo), 10f64.powf(hi), false)
            .into_iter()
            .filter(|(v, _)| *v > 0.0)
            .map(|(v, l)| (v.log10(), l))
            .filter(|(t, _)| inside(*t))
            .collect()
    } else {
        let span = (hi - lo).max(1e-300);
        let raw = span / 5.0;
        let mag = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0]
            .iter()
            .map(|m| m * mag)
            .find(|s| *s >= raw)
            .unwrap_or(raw);
        let mut t = (lo / step).ceil() * step;
        let mut out = Vec::new();
        while t <= hi + step * 1e-9 && out.len() < 20 {
            out.push((t, fmt_tick(t)));
            t += step;
        }
        out
    }
}

/// The data ranges drawn (in axis units: log10 on a log axis) and the plot area they map onto.
struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    pw: f64,
    ph: f64,
    /// The document's width: [`W`], wider when a legend name needs it.
    width: f64,
}

impl Frame {
    fn sx(&self, x: f64) -> f64 {
        L + (x - self.x0) / (self.x1 - self.x0) * self.pw
    }

    fn sy(&self, y: f64) -> f64 {
        T + self.ph - (y - self.y0) / (self.y1 - self.y0) * self.ph
    }
}

impl Plot {
    /// Each series' drawable points in axis units (non-finite and non-positive-on-log dropped).
    fn axis_points(&self) -> Vec<Vec<(f64, f64)>> {
        self.series
            .iter()
            .map(|s| {
                s.points
                    .iter()
                    .filter_map(|&(x, y)| Some((tr(x, self.log_x)?, tr(y, self.log_y)?)))
                    .collect()
            })
            .collect()
    }

    /// The axis ranges: the points' extent, widened when flat, from zero for a linear y axis whose
    /// data starts low, with 5% headroom on y.
    fn frame(&self, pts: &[Vec<(f64, f64)>]) -> Frame {
        let all: Vec<(f64, f64)> = pts.iter().flatten().copied().collect();
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in &all {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if all.is_empty() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        if y1 - y0 < 1e-12 {
            y0 -= if self.log_y {
                0.5
            } else {
                0.5 * y0.abs().max(1e-3)
            };
            y1 += if self.log_y {
                0.5
            } else {
                0.5 * y1.abs().max(1e-3)
            };
        }
        if !self.log_y && y0 > 0.0 && y0 < 0.3 * y1 {
            y0 = 0.0;
        }
        let pad = (y1 - y0) * 0.05;
        y1 += pad;
        if self.log_y || y0 != 0.0 {
            y0 -= pad;
        }
        Frame {
            x0,
            x1,
            y0,
            y1,
            pw: W - L - R,
            ph: H - T - B,
            width: W + self.legend_extra(),
        }
    }

    /// Extra width for legend names longer than the right margin holds (about 6.2 px a
    /// character at font size 11), so no name is clipped.
    fn legend_extra(&self) -> f64 {
        let longest = self
            .series
            .iter()
            .map(|s| s.name.chars().count())
            .max()
            .unwrap_or(0);
        (30.0 + 6.2 * longest as f64 + 8.0 - R).max(0.0).ceil()
    }

    /// The document header, background, title and plot border.
    fn write_header(&self, s: &mut String, f: &Frame) {
        let (pw, ph, w) = (f.pw, f.ph, f.width);
        let _ = writeln!(s, r#"<?xml version="1.0" encoding="UTF-8"?>"#);
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{w}" height="{H}" viewBox="0 0 {w} {H}" font-family="sans-serif" font-size="11">"#
        );
        let _ = writeln!(
            s,
            r#"<rect x="0" y="0" width="{w}" height="{H}" fill="white"/>"#
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="20" text-anchor="middle" font-size="14">{}</text>"#,
            L + pw / 2.0,
            esc(&self.title)
        );
        let _ = writeln!(
            s,
            r#"<rect x="{L}" y="{T}" width="{pw}" height="{ph}" fill="none" stroke="black"/>"#
        );
    }

    /// Grid lines with tick labels on both axes, the axis labels and the caption.
    fn write_axes(&self, s: &mut String, f: &Frame) {
        let (pw, ph) = (f.pw, f.ph);
        for (t, label) in ticks(f.x0, f.x1, self.log_x) {
            let x = f.sx(t);
            let _ = writeln!(
                s,
                r##"<line x1="{x:.1}" y1="{:.1}" x2="{x:.1}" y2="{T}" stroke="#ddd"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                T + ph,
                T + ph + 14.0,
                esc(&label)
            );
        }
        for (t, label) in ticks(f.y0, f.y1, self.log_y) {
            let y = f.sy(t);
            let _ = writeln!(
                s,
                r##"<line x1="{L}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                L + pw,
                L - 4.0,
                y + 4.0,
                esc(&label)
            );
        }
        let lx = |l: &str, log: bool| {
            if log {
                format!("{l} (log)")
            } else {
                l.to_string()
            }
        };
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            L + pw / 2.0,
            T + ph + 32.0,
            esc(&lx(&self.x_label, self.log_x))
        );
        let _ = writeln!(
            s,
            r#"<text x="16" y="{:.1}" text-anchor="middle" transform="rotate(-90 16 {:.1})">{}</text>"#,
            T + ph / 2.0,
            T + ph / 2.0,
            esc(&lx(&self.y_label, self.log_y))
        );
        let _ = writeln!(
            s,
            r##"<text x="{L}" y="{:.1}" font-size="9" fill="#444">{}</text>"##,
            H - 12.0,
            esc(&self.caption)
        );
    }

    /// Each series as a polyline (with point markers when there are at most 40) and its legend
    /// entry.
    fn write_series(&self, s: &mut String, f: &Frame, pts: &[Vec<(f64, f64)>]) {
        let pw = f.pw;
        for (i, (ser, p)) in self.series.iter().zip(pts).enumerate() {
            let c = COLORS[i % COLORS.len()];
            if !p.is_empty() {
                let path: Vec<String> = p
                    .iter()
                    .map(|&(x, y)| format!("{:.1},{:.1}", f.sx(x), f.sy(y)))
                    .collect();
                let _ = writeln!(
                    s,
                    r#"<polyline fill="none" stroke="{c}" stroke-width="1.5" points="{}"/>"#,
                    path.join(" ")
                );
                if p.len() <= 40 {
                    for &(x, y) in p {
                        let _ = writeln!(
                            s,
                            r#"<circle cx="{:.1}" cy="{:.1}" r="2.5" fill="{c}"/>"#,
                            f.sx(x),
                            f.sy(y)
                        );
                    }
                }
            }
            let ly = T + 12.0 + 16.0 * i as f64;
            let _ = writeln!(
                s,
                r#"<line x1="{:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{c}" stroke-width="2"/><text x="{:.1}" y="{:.1}">{}</text>"#,
                L + pw + 8.0,
                L + pw + 26.0,
                L + pw + 30.0,
                ly + 4.0,
                esc(&ser.name)
            );
        }
    }

    /// Renders the plot as an SVG document.
    #[must_use]
    pub fn to_svg(&self) -> String {
        let pts = self.axis_points();
        let f = self.frame(&pts);
        let mut s = String::new();
        self.write_header(&mut s, &f);
        self.write_axes(&mut s, &f);
        self.write_series(&mut s, &f, &pts);
        s.push_str("</svg>\n");
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_valid_header_and_skips_bad_points() {
        let p = Plot {
            title: "t <&>".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_x: true,
            log_y: true,
            caption: "c".into(),
            series: vec![Series {
                name: "a".into(),
                points: vec![(1.0, 1.0), (10.0, 0.1), (0.0, 1.0), (f64::NAN, 2.0)],
            }],
        };
        let s = p.to_svg();
        assert!(s.starts_with("<?xml") && s.contains("<svg") && s.trim_end().ends_with("</svg>"));
        assert!(s.contains("t &lt;&amp;&gt;"));
        assert!(!s.contains("NaN"));
    }

    /// A log axis spanning less than a decade still gets at least two labelled ticks, all inside
    /// the range and increasing (the report's section 10 plot spans 0.40–0.53).
    #[test]
    fn narrow_log_axes_get_ticks() {
        for (lo, hi) in [
            (0.40f64, 0.53f64),
            (0.2, 0.7),
            (3.0, 4.0),
            (1.0, 1000.0),
            (0.9, 1.1),
        ] {
            let (a, b) = (lo.log10(), hi.log10());
            let t = ticks(a, b, true);
            assert!(t.len() >= 2, "{lo}..{hi}: {t:?}");
            assert!(
                t.iter().all(|(v, _)| *v >= a - 1e-9 && *v <= b + 1e-9),
                "{t:?}"
            );
            assert!(t.windows(2).all(|w| w[0].0 < w[1].0), "{t:?}");
        }
    }

    /// A long legend name widens the document instead of being clipped; short names keep the
    /// standard width.
    #[test]
    fn long_legend_names_widen_the_plot() {
        let plot = |name: &str| Plot {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            log_x: false,
            log_y: false,
            caption: String::new(),
            series: vec![Series {
                name: name.into(),
                points: vec![(0.0, 0.0), (1.0, 1.0)],
            }],
        };
        assert!(plot("short").to_svg().contains(&format!("width=\"{W}\"")));
        let long = "EM working resolution (9+11, paper fit)";
        let svg = plot(long).to_svg();
        let extra = plot(long).legend_extra();
        assert!(extra > 0.0);
        assert!(svg.contains(&format!("width=\"{}\"", W + extra)), "{svg}");
        // The text ends inside the document: its start plus ~6.2 px a character.
        assert!(L + (W - L - R) + 30.0 + 6.2 * long.len() as f64 <= W + extra);
    }
}
