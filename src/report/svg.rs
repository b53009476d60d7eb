//! A very small inline-SVG plotting kit for report.html: axes with ticks (linear or
//! log y), polylines, bands, bars. No scripts, no external resources.

use std::fmt::Write as _;

/// XML-escapes text.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A plot area mapping data to pixels.
#[derive(Debug, Clone)]
pub struct Axes {
    /// Data x range.
    pub x: (f64, f64),
    /// Data y range (positive for log).
    pub y: (f64, f64),
    /// Log-scaled y axis.
    pub log_y: bool,
    /// Total width and height, px.
    pub size: (f64, f64),
    /// Margins left, right, top, bottom, px.
    pub margin: (f64, f64, f64, f64),
    /// Draw numeric x ticks (off for category axes).
    pub x_ticks: bool,
}

/// Round tick values covering `[lo, hi]`, about `n` of them.
pub fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        return vec![lo];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

/// The y range of a bar chart of these values (finite, positive ones count): log scale
/// when they differ by more than 20x (else the small bars vanish), whole decades then;
/// else from 0 to 10 % above the largest. Returns `(log_y, (lo, hi))`.
pub fn bar_y_range(values: impl IntoIterator<Item = f64>) -> (bool, (f64, f64)) {
    let fin: Vec<f64> = values
        .into_iter()
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let ymax = fin.iter().cloned().fold(0.0f64, f64::max).max(1e-12);
    let ymin = fin.iter().cloned().fold(f64::INFINITY, f64::min).min(ymax);
    let log_y = ymax / ymin > 20.0;
    let y = if log_y {
        (
            10f64.powf(ymin.log10().floor()),
            10f64.powf(ymax.log10().ceil()),
        )
    } else {
        (0.0, ymax * 1.1)
    };
    (log_y, y)
}

/// Short tick label.
pub fn tick_label(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e4).contains(&a) {
        format!("{v:.0e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    }
}

impl Axes {
    /// Pixel x of a data x.
    pub fn px(&self, x: f64) -> f64 {
        let (l, r, _, _) = self.margin;
        let w = self.size.0 - l - r;
        l + (x - self.x.0) / (self.x.1 - self.x.0) * w
    }
    /// Pixel y of a data y.
    pub fn py(&self, y: f64) -> f64 {
        let (_, _, t, b) = self.margin;
        let h = self.size.1 - t - b;
        let f = if self.log_y {
            let y = y.max(self.y.0 * 1e-3);
            (y.ln() - self.y.0.ln()) / (self.y.1.ln() - self.y.0.ln())
        } else {
            (y - self.y.0) / (self.y.1 - self.y.0)
        };
        t + (1.0 - f) * h
    }

    /// `<svg>` opening tag, clip path, grid, axes, ticks, labels and title.
    pub fn open(&self, id: &str, title: &str, xlabel: &str, ylabel: &str) -> String {
        let (w, h) = self.size;
        let (l, r, t, b) = self.margin;
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="11"><defs><clipPath id="{id}"><rect x="{l}" y="{t}" width="{}" height="{}"/></clipPath></defs>"#,
            w - l - r,
            h - t - b
        );
        let _ = write!(
            s,
            r##"<rect x="{l}" y="{t}" width="{}" height="{}" fill="#fcfcfc" stroke="#999"/>"##,
            w - l - r,
            h - t - b
        );
        let xt = if self.x_ticks {
            nice_ticks(self.x.0, self.x.1, 6)
        } else {
            Vec::new()
        };
        for xv in xt {
            let x = self.px(xv);
            let _ = write!(
                s,
                r##"<line x1="{x:.1}" y1="{t}" x2="{x:.1}" y2="{:.1}" stroke="#e4e4e4"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
                h - b,
                h - b + 13.0,
                tick_label(xv)
            );
        }
        let yt: Vec<f64> = if self.log_y {
            let (a, bb) = (
                self.y.0.log10().floor() as i32,
                self.y.1.log10().ceil() as i32,
            );
            (a..=bb)
                .map(|e| 10f64.powi(e))
                .filter(|v| *v >= self.y.0 * 0.999 && *v <= self.y.1 * 1.001)
                .collect()
        } else {
            nice_ticks(self.y.0, self.y.1, 5)
        };
        for yv in yt {
            let y = self.py(yv);
            let _ = write!(
                s,
                r##"<line x1="{l}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e4e4e4"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
                w - r,
                l - 4.0,
                y + 4.0,
                tick_label(yv)
            );
        }
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="14" text-anchor="middle" font-weight="bold">{}</text>"#,
            w / 2.0,
            esc(title)
        );
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            l + (w - l - r) / 2.0,
            h - 4.0,
            esc(xlabel)
        );
        let _ = write!(
            s,
            r#"<text transform="translate(12 {:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
            t + (h - t - b) / 2.0,
            esc(ylabel)
        );
        s
    }

    /// A polyline through finite points, clipped to the plot area.
    pub fn line(
        &self,
        clip: &str,
        pts: &[(f64, f64)],
        color: &str,
        width: f64,
        dash: Option<&str>,
    ) -> String {
        let mut d = String::new();
        let mut pen = false;
        for &(x, y) in pts {
            if !(x.is_finite() && y.is_finite()) || (self.log_y && y <= 0.0) {
                pen = false;
                continue;
            }
            let (px, py) = (self.px(x), self.py(y).clamp(-1e4, 1e4));
            let _ = write!(d, "{}{px:.1} {py:.1}", if pen { " L" } else { " M" });
            pen = true;
        }
        if d.is_empty() {
            return String::new();
        }
        let dash = dash
            .map(|v| format!(r#" stroke-dasharray="{v}""#))
            .unwrap_or_default();
        format!(
            r#"<path clip-path="url(#{clip})" d="{}" fill="none" stroke="{color}" stroke-width="{width}"{dash}/>"#,
            d.trim_start()
        )
    }

    /// A filled band between `lo` and `hi` at the `xs`.
    pub fn band(
        &self,
        clip: &str,
        xs: &[f64],
        lo: &[f64],
        hi: &[f64],
        color: &str,
        opacity: f64,
    ) -> String {
        let pts: Vec<(f64, f64, f64)> = xs
            .iter()
            .zip(lo.iter().zip(hi))
            .filter(|(x, (a, b))| {
                x.is_finite() && a.is_finite() && b.is_finite() && (!self.log_y || **a > 0.0)
            })
            .map(|(x, (a, b))| (*x, *a, *b))
            .collect();
        if pts.len() < 2 {
            return String::new();
        }
        let mut d = String::new();
        for (i, (x, _, b)) in pts.iter().enumerate() {
            let _ = write!(
                d,
                "{}{:.1} {:.1}",
                if i == 0 { "M" } else { " L" },
                self.px(*x),
                self.py(*b)
            );
        }
        for (x, a, _) in pts.iter().rev() {
            let _ = write!(d, " L{:.1} {:.1}", self.px(*x), self.py(*a));
        }
        format!(
            r#"<path clip-path="url(#{clip})" d="{d} Z" fill="{color}" fill-opacity="{opacity}" stroke="none"/>"#
        )
    }
}

/// A legend row of colour swatches, placed at (x, y).
pub fn legend(x: f64, y: f64, items: &[(&str, &str)]) -> String {
    let mut s = String::new();
    let mut cx = x;
    for (label, color) in items {
        let _ = write!(
            s,
            r#"<rect x="{cx:.1}" y="{:.1}" width="12" height="4" fill="{color}"/><text x="{:.1}" y="{:.1}">{}</text>"#,
            y - 4.0,
            cx + 16.0,
            y,
            esc(label)
        );
        cx += 24.0 + 6.5 * label.chars().count() as f64;
    }
    s
}

/// Every `stride`-th index so that at most `max` points remain (always keeps the last).
pub fn decimate(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    let stride = n.div_ceil(max);
    let mut v: Vec<usize> = (0..n).step_by(stride).collect();
    if *v.last().unwrap_or(&0) != n - 1 {
        v.push(n - 1);
    }
    v
}
