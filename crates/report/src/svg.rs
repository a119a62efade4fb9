//! Small SVG plots generated in Rust: histograms, bar charts, a pair matrix and a
//! plan view. Plain markup, no scripts, so they render anywhere.

use std::fmt::Write as _;

const W: f64 = 460.0;
const H: f64 = 260.0;
const ML: f64 = 52.0; // margins: left, right, top, bottom
const MR: f64 = 14.0;
const MT: f64 = 28.0;
const MB: f64 = 44.0;

pub(crate) fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A "nice" tick step (1, 2 or 5 × 10^k) for about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    if span.is_nan() || span <= 0.0 {
        return 1.0;
    }
    let raw = span / n;
    let p = 10f64.powf(raw.log10().floor());
    let m = raw / p;
    p * if m < 1.5 {
        1.0
    } else if m < 3.5 {
        2.0
    } else if m < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn fmt_tick(v: f64, step: f64) -> String {
    if step >= 1.0 {
        format!("{v:.0}")
    } else {
        let d = (-step.log10()).ceil().max(0.0) as usize;
        format!("{v:.d$}")
    }
}

fn frame(title: &str, xlabel: &str, ylabel: &str, body: &str) -> String {
    format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {W} {H}" width="{W}" height="{H}" class="plot" role="img"><title>{t}</title><text x="{cx}" y="16" text-anchor="middle" class="pt">{t}</text>{body}<text x="{cx}" y="{xl}" text-anchor="middle" class="pl">{x}</text><text transform="translate(12 {cy}) rotate(-90)" text-anchor="middle" class="pl">{y}</text></svg>"##,
        t = esc(title),
        x = esc(xlabel),
        y = esc(ylabel),
        cx = (ML + W - MR) / 2.0,
        cy = (MT + H - MB) / 2.0,
        xl = H - 6.0,
    )
}

fn y_axis(body: &mut String, ymax: f64) -> f64 {
    let step = tick_step(ymax, 4.0);
    let top = (ymax / step).ceil().max(1.0) * step;
    let mut v = 0.0;
    while v <= top + 1e-9 {
        let y = H - MB - v / top * (H - MB - MT);
        let _ = write!(
            body,
            r##"<line x1="{ML}" x2="{}" y1="{y:.1}" y2="{y:.1}" class="grid"/><text x="{}" y="{:.1}" text-anchor="end" class="tk">{}</text>"##,
            W - MR,
            ML - 4.0,
            y + 3.5,
            fmt_tick(v, step)
        );
        v += step;
    }
    top
}

/// Histogram of `values` over [0, `max`] (larger values go to the last bin, counted
/// in the caption), `bins` bins.
pub fn histogram(title: &str, xlabel: &str, values: &[f64], max: f64, bins: usize) -> String {
    let bins = bins.max(1);
    let mut counts = vec![0usize; bins];
    let mut over = 0;
    for &v in values.iter().filter(|v| v.is_finite()) {
        let b = ((v / max) * bins as f64).floor();
        if b >= bins as f64 {
            over += 1;
        }
        counts[(b.max(0.0) as usize).min(bins - 1)] += 1;
    }
    let mut body = String::new();
    let top = y_axis(&mut body, *counts.iter().max().unwrap_or(&1) as f64);
    let bw = (W - ML - MR) / bins as f64;
    for (k, &c) in counts.iter().enumerate() {
        let h = c as f64 / top * (H - MB - MT);
        let _ = write!(
            body,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{h:.1}" class="bar"><title>{:.3}–{:.3}: {c}</title></rect>"##,
            ML + k as f64 * bw + 0.5,
            H - MB - h,
            (bw - 1.0).max(0.5),
            k as f64 * max / bins as f64,
            (k + 1) as f64 * max / bins as f64,
        );
    }
    let step = tick_step(max, 5.0);
    let mut v = 0.0;
    while v <= max + 1e-9 {
        let x = ML + v / max * (W - ML - MR);
        let _ = write!(
            body,
            r##"<text x="{x:.1}" y="{}" text-anchor="middle" class="tk">{}</text>"##,
            H - MB + 14.0,
            fmt_tick(v, step)
        );
        v += step;
    }
    let xl = if over > 0 {
        format!("{xlabel} ({over} above {max} in the last bin)")
    } else {
        xlabel.to_string()
    };
    frame(title, &xl, "count", &body)
}

/// Bar chart with one labelled bar per item.
pub fn bars(title: &str, ylabel: &str, items: &[(String, f64)]) -> String {
    let mut body = String::new();
    let ymax = items.iter().map(|i| i.1).fold(0.0, f64::max);
    let top = y_axis(&mut body, ymax.max(1.0));
    let n = items.len().max(1);
    let bw = (W - ML - MR) / n as f64;
    let label_every = n.div_ceil(24).max(1);
    for (k, (name, v)) in items.iter().enumerate() {
        let h = v / top * (H - MB - MT);
        let x = ML + k as f64 * bw;
        let _ = write!(
            body,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{h:.1}" class="bar"><title>{}: {v}</title></rect>"##,
            x + 0.5,
            H - MB - h,
            (bw - 1.0).max(0.5),
            esc(name)
        );
        if k % label_every == 0 {
            let _ = write!(
                body,
                r##"<text transform="translate({:.1} {}) rotate(-45)" text-anchor="end" class="tk">{}</text>"##,
                x + bw / 2.0,
                H - MB + 10.0,
                esc(&name.chars().take(12).collect::<String>())
            );
        }
    }
    frame(title, "", ylabel, &body)
}

/// Colour ramp from pale to dark blue for t in [0, 1].
fn ramp(t: f64) -> String {
    let t = t.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| (a + (b - a) * t).round() as u8;
    format!(
        "#{:02x}{:02x}{:02x}",
        lerp(222.0, 8.0),
        lerp(235.0, 48.0),
        lerp(247.0, 107.0)
    )
}

/// The view graph as an n×n matrix: cell (i, j) coloured by the verified inliers
/// of the pair (white: not verified).
pub fn pair_matrix(title: &str, names: &[String], pairs: &[(usize, usize, usize)]) -> String {
    let n = names.len().max(1);
    let size = 420.0;
    let m = 8.0;
    let cell = size / n as f64;
    let maxv = pairs.iter().map(|p| p.2).max().unwrap_or(1).max(1) as f64;
    let mut body = String::new();
    let _ = write!(
        body,
        r##"<rect x="{m}" y="{}" width="{size}" height="{size}" fill="#fff" stroke="#999"/>"##,
        m + 24.0
    );
    for &(i, j, v) in pairs {
        for (a, b) in [(i, j), (j, i)] {
            let _ = write!(
                body,
                r##"<rect x="{:.2}" y="{:.2}" width="{:.2}" height="{:.2}" fill="{}"><title>{} – {}: {v} inliers</title></rect>"##,
                m + b as f64 * cell,
                m + 24.0 + a as f64 * cell,
                cell,
                cell,
                ramp((v as f64 / maxv).sqrt()),
                esc(&names[i]),
                esc(&names[j])
            );
        }
    }
    // Legend.
    let lx = m + size + 14.0;
    for k in 0..=10 {
        let t = k as f64 / 10.0;
        let _ = write!(
            body,
            r##"<rect x="{lx}" y="{:.1}" width="14" height="{:.1}" fill="{}"/>"##,
            m + 20.0 + (1.0 - t) * 200.0,
            200.0 / 10.0 + 0.5,
            ramp(t.sqrt())
        );
    }
    let _ = write!(
        body,
        r##"<text x="{}" y="{}" class="tk">{}</text><text x="{}" y="{}" class="tk">0</text>"##,
        lx + 18.0,
        m + 30.0,
        maxv as usize,
        lx + 18.0,
        m + 220.0 + 10.0
    );
    format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {h}" width="{w}" height="{h}" class="plot" role="img"><title>{t}</title><text x="{m}" y="14" class="pt">{t}</text><text x="{m}" y="26" class="tk">colour: verified inliers (square-root scale); hover a cell for the pair</text>{body}</svg>"##,
        t = esc(title),
        w = m + size + 60.0,
        h = m + size + 34.0,
    )
}

/// Plan view: estimated (after alignment) versus true positions, projected on two
/// axes, with a segment joining each pair.
pub fn plan_view(title: &str, items: &[(String, [f64; 2], [f64; 2])]) -> String {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for (_, a, b) in items {
        for p in [a, b] {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
    }
    let span = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-9) * 1.1;
    let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let size = 360.0;
    let off = 30.0;
    let px = |p: &[f64; 2]| {
        (
            off + size / 2.0 + (p[0] - mid[0]) / span * size,
            off + size / 2.0 - (p[1] - mid[1]) / span * size,
        )
    };
    let mut body = String::new();
    for (name, est, gt) in items {
        let (x1, y1) = px(gt);
        let (x2, y2) = px(est);
        let _ = write!(
            body,
            r##"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="#c33"/><circle cx="{x1:.1}" cy="{y1:.1}" r="5" fill="none" stroke="#222"><title>{n} (true)</title></circle><path d="M{:.1} {:.1}l6 6m0 -6l-6 6" stroke="#c33" stroke-width="1.6"><title>{n} (estimated)</title></path><text x="{:.1}" y="{:.1}" class="tk">{n}</text>"##,
            x2 - 3.0,
            y2 - 3.0,
            x1 + 7.0,
            y1 - 6.0,
            n = esc(name)
        );
    }
    let _ = write!(
        body,
        r##"<circle cx="{}" cy="{}" r="5" fill="none" stroke="#222"/><text x="{}" y="{}" class="tk">true</text><path d="M{} {}l6 6m0 -6l-6 6" stroke="#c33" stroke-width="1.6"/><text x="{}" y="{}" class="tk">estimated (aligned)</text>"##,
        off + 6.0,
        off + size + 16.0,
        off + 16.0,
        off + size + 20.0,
        off + 60.0,
        off + size + 13.0,
        off + 72.0,
        off + size + 20.0
    );
    format!(
        r##"<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {w} {h}" width="{w}" height="{h}" class="plot" role="img"><title>{t}</title><text x="{off}" y="16" class="pt">{t}</text>{body}</svg>"##,
        t = esc(title),
        w = size + 2.0 * off + 40.0,
        h = size + 2.0 * off + 10.0,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice() {
        assert_eq!(tick_step(10.0, 5.0), 2.0);
        assert_eq!(tick_step(1.0, 4.0), 0.2);
        assert_eq!(tick_step(730.0, 4.0), 200.0);
    }

    #[test]
    fn histogram_counts_and_overflow() {
        let s = histogram("e", "px", &[0.1, 0.2, 0.9, 5.0, f64::NAN], 1.0, 2);
        assert!(s.contains("0.000–0.500: 2"), "{s}");
        assert!(s.contains("0.500–1.000: 2"), "{s}");
        assert!(s.contains("1 above 1"), "{s}");
        assert!(s.starts_with("<svg") && s.ends_with("</svg>"));
    }

    #[test]
    fn names_are_escaped() {
        let s = bars("b", "n", &[("<a&b>".into(), 3.0)]);
        assert!(s.contains("&lt;a&amp;b&gt;") && !s.contains("<a&b>"));
    }
}
