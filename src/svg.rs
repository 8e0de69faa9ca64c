//! Minimal SVG line charts for reports: axes with ticks, several series, a legend, and grids of
//! small panels. Written here rather than pulled in because reports need only lines and text.

use std::fmt::Write as _;

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// x values.
    pub x: Vec<f64>,
    /// y values.
    pub y: Vec<f64>,
    /// Dashed line.
    pub dashed: bool,
}

/// A chart panel.
#[derive(Debug, Clone, Default)]
pub struct Chart {
    /// Title above the panel.
    pub title: String,
    /// x-axis label (with unit).
    pub x_label: String,
    /// y-axis label (with unit).
    pub y_label: String,
    /// Lines.
    pub series: Vec<Series>,
    /// Vertical marker lines at these x values.
    pub markers: Vec<f64>,
}

const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
];

fn nice_step(range: f64) -> f64 {
    let raw = range / 5.0;
    let mag = 10f64.powf(raw.abs().log10().floor());
    let f = raw / mag;
    mag * if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    (lo, hi)
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

impl Chart {
    /// Draws the panel into `out` at offset (ox, oy) with size (w, h) in px.
    fn draw(&self, out: &mut String, ox: f64, oy: f64, w: f64, h: f64) {
        let (l, r, t, b) = (ox + 60.0, ox + w - 10.0, oy + 28.0, oy + h - 40.0);
        let (x0, x1) = bounds(self.series.iter().flat_map(|s| s.x.iter().copied()));
        let (y0, y1) = bounds(self.series.iter().flat_map(|s| s.y.iter().copied()));
        let pad = 0.05 * (y1 - y0);
        let (y0, y1) = (y0 - pad, y1 + pad);
        let sx = |x: f64| l + (x - x0) / (x1 - x0) * (r - l);
        let sy = |y: f64| b - (y - y0) / (y1 - y0) * (b - t);
        let _ = writeln!(
            out,
            r#"<text x="{:.1}" y="{:.1}" font-size="13" font-weight="bold">{}</text>"#,
            l,
            oy + 16.0,
            esc(&self.title)
        );
        let _ = writeln!(
            out,
            r##"<rect x="{l:.1}" y="{t:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#444"/>"##,
            r - l,
            b - t
        );
        for (lo, hi, vertical) in [(x0, x1, true), (y0, y1, false)] {
            let step = nice_step(hi - lo);
            let mut v = (lo / step).ceil() * step;
            while v <= hi + 1e-9 * step {
                if v.abs() < 1e-9 * step {
                    v = 0.0;
                }
                let label = if step >= 1.0 {
                    format!("{v:.0}")
                } else {
                    format!("{v:.*}", (-step.log10().floor()) as usize)
                };
                if vertical {
                    let x = sx(v);
                    let _ = writeln!(
                        out,
                        r##"<line x1="{x:.1}" y1="{b:.1}" x2="{x:.1}" y2="{t:.1}" stroke="#ddd"/><text x="{x:.1}" y="{:.1}" font-size="10" text-anchor="middle">{label}</text>"##,
                        b + 13.0
                    );
                } else {
                    let y = sy(v);
                    let _ = writeln!(
                        out,
                        r##"<line x1="{l:.1}" y1="{y:.1}" x2="{r:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" font-size="10" text-anchor="end">{label}</text>"##,
                        l - 4.0,
                        y + 3.0
                    );
                }
                v += step;
            }
        }
        for &m in &self.markers {
            if m >= x0 && m <= x1 {
                let x = sx(m);
                let _ = writeln!(
                    out,
                    r##"<line x1="{x:.1}" y1="{b:.1}" x2="{x:.1}" y2="{t:.1}" stroke="#000" stroke-dasharray="2,3"/>"##
                );
            }
        }
        let _ = writeln!(
            out,
            r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="middle">{}</text>"#,
            (l + r) / 2.0,
            b + 30.0,
            esc(&self.x_label)
        );
        let _ = writeln!(
            out,
            r#"<text x="{:.1}" y="{:.1}" font-size="11" text-anchor="middle" transform="rotate(-90 {:.1} {:.1})">{}</text>"#,
            ox + 14.0,
            (t + b) / 2.0,
            ox + 14.0,
            (t + b) / 2.0,
            esc(&self.y_label)
        );
        for (k, s) in self.series.iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            let mut d = String::new();
            for (i, (x, y)) in s.x.iter().zip(&s.y).enumerate() {
                if x.is_finite() && y.is_finite() {
                    let _ = write!(
                        d,
                        "{}{:.1},{:.1} ",
                        if i == 0 || d.is_empty() { "M" } else { "L" },
                        sx(*x),
                        sy(*y)
                    );
                }
            }
            let dash = if s.dashed {
                r#" stroke-dasharray="6,3""#
            } else {
                ""
            };
            let _ = writeln!(
                out,
                r#"<path d="{d}" fill="none" stroke="{colour}" stroke-width="1.5"{dash}/>"#
            );
            let ly = t + 12.0 + 13.0 * k as f64;
            let _ = writeln!(
                out,
                r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{colour}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}" font-size="10">{}</text>"#,
                r - 110.0,
                ly - 3.0,
                r - 95.0,
                ly - 3.0,
                r - 90.0,
                ly,
                esc(&s.name)
            );
        }
    }
}

/// One chart as an SVG document.
pub fn chart(c: &Chart) -> String {
    grid(std::slice::from_ref(c), 1)
}

/// Charts in a grid with `columns` columns, as one SVG document.
pub fn grid(charts: &[Chart], columns: usize) -> String {
    let (w, h) = (420.0, 280.0);
    let columns = columns.max(1);
    let rows = charts.len().div_ceil(columns);
    let mut out = String::new();
    let _ = writeln!(
        out,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{:.0}" height="{:.0}" font-family="sans-serif"><rect width="100%" height="100%" fill="white"/>"#,
        w * columns as f64,
        h * rows as f64
    );
    for (i, c) in charts.iter().enumerate() {
        c.draw(
            &mut out,
            w * (i % columns) as f64,
            h * (i / columns) as f64,
            w,
            h,
        );
    }
    out.push_str("</svg>\n");
    out
}
