//! Straight line segments: the LSD detector (Grompone von Gioi, Jakubowicz, Morel &
//! Randall, "LSD: a fast line segment detector with a false detection control",
//! PAMI 2010). Pixels of strong gradient are grown, in order of gradient
//! magnitude, into regions whose level-line orientations agree within a
//! tolerance; each region is approximated by a rectangle, and kept when the count
//! of aligned pixels in it is too high to be chance (a contrario: the expected
//! number of such false detections in the image is below one).
//!
//! Coordinates in Parallax's pixel convention (the top-left pixel's centre at
//! (0.5, 0.5)).

use crate::GrayImage;
use nalgebra::Vector2;

/// Options of [`detect_line_segments`]. Defaults are LSD's.
#[derive(Clone, Debug)]
pub struct LineOptions {
    /// Gaussian blur before the gradient, in pixels (default 0.8, as LSD's
    /// scaling by 0.8 with sigma 0.6 / 0.8 smooths).
    pub sigma: f32,
    /// Angle tolerance of the level lines, radians (default 22.5°).
    pub angle_tolerance: f64,
    /// Quantisation error of the intensities, in [0, 1] units (default 2 / 255): the
    /// gradient threshold is `quantisation / sin(angle_tolerance)`.
    pub quantisation: f64,
    /// Least share of a rectangle's area that its region fills (default 0.7).
    pub min_density: f64,
    /// Largest log10 of the number of false alarms (default 0: fewer than one
    /// expected by chance in the image).
    pub max_log_nfa: f64,
    /// Shortest segment kept, in pixels (default 10).
    pub min_length: f64,
    /// Most segments, the longest kept (default 10 000).
    pub max_segments: usize,
}

impl Default for LineOptions {
    fn default() -> Self {
        Self {
            sigma: 0.8,
            angle_tolerance: 22.5f64.to_radians(),
            quantisation: 2.0 / 255.0,
            min_density: 0.7,
            max_log_nfa: 0.0,
            min_length: 10.0,
            max_segments: 10_000,
        }
    }
}

/// A detected segment.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LineSegment {
    pub start: Vector2<f64>,
    pub end: Vector2<f64>,
    /// The rectangle's width, pixels.
    pub width: f64,
    /// log10 of the number of false alarms (lower is more meaningful).
    pub log_nfa: f64,
}

impl LineSegment {
    pub fn length(&self) -> f64 {
        (self.end - self.start).norm()
    }

    /// Unit direction from start to end.
    pub fn direction(&self) -> Vector2<f64> {
        (self.end - self.start) / self.length()
    }
}

const NOT_DEFINED: f32 = f32::NAN;

/// The LSD segments of an image, longest first (ties in a fixed order).
pub fn detect_line_segments(image: &GrayImage, opt: &LineOptions) -> Vec<LineSegment> {
    let (w, h) = (image.width, image.height);
    if w < 3 || h < 3 {
        return Vec::new();
    }
    let img = image.gaussian_blur(opt.sigma);
    // 2 x 2 gradient at pixel corners: sample (x, y) sits at (x + 1, y + 1) in
    // Parallax's convention. The last row and column have none.
    let (gw, gh) = (w - 1, h - 1);
    let threshold = opt.quantisation / opt.angle_tolerance.sin();
    let mut angle = vec![NOT_DEFINED; gw * gh];
    let mut magnitude = vec![0f32; gw * gh];
    for y in 0..gh {
        for x in 0..gw {
            let a = img.at(x, y);
            let b = img.at(x + 1, y);
            let c = img.at(x, y + 1);
            let d = img.at(x + 1, y + 1);
            let gx = 0.5 * ((b + d) - (a + c));
            let gy = 0.5 * ((c + d) - (a + b));
            let m = (gx * gx + gy * gy).sqrt();
            magnitude[y * gw + x] = m;
            if m as f64 > threshold {
                // The level-line angle: the gradient turned by 90°.
                angle[y * gw + x] = gx.atan2(-gy);
            }
        }
    }
    // Pixels by decreasing magnitude, index order among equals.
    let mut order: Vec<u32> = (0..(gw * gh) as u32)
        .filter(|&i| !angle[i as usize].is_nan())
        .collect();
    order.sort_unstable_by(|&a, &b| {
        magnitude[b as usize]
            .total_cmp(&magnitude[a as usize])
            .then(a.cmp(&b))
    });
    let p = opt.angle_tolerance / std::f64::consts::PI;
    let log_tests = 5.0 * ((gw as f64).log10() + (gh as f64).log10()) / 2.0 + 11f64.log10();
    let min_region = (-log_tests / p.log10()).max(3.0) as usize;
    let mut used = vec![false; gw * gh];
    let mut out = Vec::new();
    let mut region: Vec<u32> = Vec::new();
    for &seed in &order {
        if used[seed as usize] {
            continue;
        }
        grow_region(
            seed,
            gw,
            gh,
            &angle,
            opt.angle_tolerance,
            &mut used,
            &mut region,
        );
        if region.len() < min_region {
            continue;
        }
        let Some(mut rect) = rectangle(&region, gw, &magnitude, &angle) else {
            continue;
        };
        // A region that fills too little of its rectangle (an arc, two segments
        // at an angle) is cut down around its seed until it fills enough, as
        // LSD's refinement by region radius does.
        let density = |region: &[u32], rect: &Rect| {
            region.len() as f64 / (rect.length() * rect.width).max(1.0)
        };
        let seed_at = position(seed as usize, gw);
        let mut radius = region
            .iter()
            .map(|&i| (position(i as usize, gw) - seed_at).norm())
            .fold(0.0, f64::max);
        let mut ok = density(&region, &rect) >= opt.min_density;
        while !ok && region.len() >= min_region {
            radius *= 0.75;
            region.retain(|&i| (position(i as usize, gw) - seed_at).norm() <= radius);
            if region.len() < min_region {
                break;
            }
            match rectangle(&region, gw, &magnitude, &angle) {
                Some(r) => rect = r,
                None => break,
            }
            ok = density(&region, &rect) >= opt.min_density;
        }
        if !ok || rect.length() < opt.min_length {
            continue;
        }
        let log_nfa = rect_log_nfa(&rect, gw, gh, &angle, opt.angle_tolerance, p, log_tests);
        if log_nfa > opt.max_log_nfa {
            continue;
        }
        out.push(LineSegment {
            start: rect.start,
            end: rect.end,
            width: rect.width,
            log_nfa,
        });
    }
    out.sort_by(|a, b| {
        b.length()
            .total_cmp(&a.length())
            .then(a.start.x.total_cmp(&b.start.x))
            .then(a.start.y.total_cmp(&b.start.y))
    });
    out.truncate(opt.max_segments);
    out
}

/// The difference of two angles, in [0, pi].
#[inline]
fn angle_diff(a: f64, b: f64) -> f64 {
    let mut d = (a - b).abs() % std::f64::consts::TAU;
    if d > std::f64::consts::PI {
        d = std::f64::consts::TAU - d;
    }
    d
}

/// Grows the region of `seed` over 8-neighbours whose level-line angle is within
/// `tolerance` of the region's mean angle (updated as pixels join).
fn grow_region(
    seed: u32,
    gw: usize,
    gh: usize,
    angle: &[f32],
    tolerance: f64,
    used: &mut [bool],
    region: &mut Vec<u32>,
) {
    region.clear();
    region.push(seed);
    used[seed as usize] = true;
    let a0 = angle[seed as usize] as f64;
    let (mut sx, mut sy) = (a0.cos(), a0.sin());
    let mut mean = a0;
    let mut k = 0;
    while k < region.len() {
        let i = region[k] as usize;
        let (x, y) = ((i % gw) as i64, (i / gw) as i64);
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (nx, ny) = (x + dx, y + dy);
                if nx < 0 || ny < 0 || nx >= gw as i64 || ny >= gh as i64 {
                    continue;
                }
                let j = ny as usize * gw + nx as usize;
                let a = angle[j];
                if used[j] || a.is_nan() || angle_diff(a as f64, mean) > tolerance {
                    continue;
                }
                used[j] = true;
                region.push(j as u32);
                sx += (a as f64).cos();
                sy += (a as f64).sin();
                mean = sy.atan2(sx);
            }
        }
        k += 1;
    }
}

/// A region's rectangle: centre, axis, extent.
struct Rect {
    start: Vector2<f64>,
    end: Vector2<f64>,
    centre: Vector2<f64>,
    dir: Vector2<f64>,
    angle: f64,
    width: f64,
    half_length: [f64; 2],
    half_width: [f64; 2],
}

impl Rect {
    fn length(&self) -> f64 {
        (self.end - self.start).norm()
    }
}

/// The position of gradient sample `i` in Parallax's convention.
#[inline]
fn position(i: usize, gw: usize) -> Vector2<f64> {
    Vector2::new((i % gw) as f64 + 1.0, (i / gw) as f64 + 1.0)
}

/// The rectangle of a region (LSD's `region2rect`): its magnitude-weighted
/// centre, the principal axis of the weighted scatter (oriented with the level
/// lines), and the extents along and across it.
fn rectangle(region: &[u32], gw: usize, magnitude: &[f32], angle: &[f32]) -> Option<Rect> {
    let (mut sw, mut c) = (0.0, Vector2::zeros());
    for &i in region {
        let m = magnitude[i as usize] as f64;
        sw += m;
        c += position(i as usize, gw) * m;
    }
    if sw <= 0.0 {
        return None;
    }
    c /= sw;
    let (mut ixx, mut iyy, mut ixy) = (0.0, 0.0, 0.0);
    for &i in region {
        let m = magnitude[i as usize] as f64;
        let d = position(i as usize, gw) - c;
        ixx += m * d.x * d.x;
        iyy += m * d.y * d.y;
        ixy += m * d.x * d.y;
    }
    // The axis of the largest second moment.
    let theta = 0.5 * (2.0 * ixy).atan2(ixx - iyy);
    let mut dir = Vector2::new(theta.cos(), theta.sin());
    // Orient it as the region's level lines, so that start and end keep the
    // gradient's side (dark on one side) across images.
    let (mut ax, mut ay) = (0.0, 0.0);
    for &i in region {
        let a = angle[i as usize] as f64;
        ax += a.cos();
        ay += a.sin();
    }
    if dir.x * ax + dir.y * ay < 0.0 {
        dir = -dir;
    }
    let across = Vector2::new(-dir.y, dir.x);
    let (mut lmin, mut lmax, mut wmin, mut wmax) = (0f64, 0f64, 0f64, 0f64);
    for &i in region {
        let d = position(i as usize, gw) - c;
        let (l, w) = (d.dot(&dir), d.dot(&across));
        lmin = lmin.min(l);
        lmax = lmax.max(l);
        wmin = wmin.min(w);
        wmax = wmax.max(w);
    }
    // Each sample covers a pixel: half a pixel more at either end.
    let (lmin, lmax, wmin, wmax) = (lmin - 0.5, lmax + 0.5, wmin - 0.5, wmax + 0.5);
    Some(Rect {
        start: c + dir * lmin,
        end: c + dir * lmax,
        centre: c,
        dir,
        angle: dir.y.atan2(dir.x),
        width: (wmax - wmin).max(1.0),
        half_length: [lmin, lmax],
        half_width: [wmin, wmax],
    })
}

/// log10 of the number of false alarms of a rectangle: the number of tests times
/// the probability that at least as many of its pixels are aligned with it by
/// chance (a binomial tail at precision `p`).
fn rect_log_nfa(
    r: &Rect,
    gw: usize,
    gh: usize,
    angle: &[f32],
    tolerance: f64,
    p: f64,
    log_tests: f64,
) -> f64 {
    let across = Vector2::new(-r.dir.y, r.dir.x);
    let corners = [
        r.centre + r.dir * r.half_length[0] + across * r.half_width[0],
        r.centre + r.dir * r.half_length[1] + across * r.half_width[0],
        r.centre + r.dir * r.half_length[0] + across * r.half_width[1],
        r.centre + r.dir * r.half_length[1] + across * r.half_width[1],
    ];
    let lo = corners
        .iter()
        .fold(Vector2::repeat(f64::INFINITY), |a, c| a.inf(c));
    let hi = corners
        .iter()
        .fold(Vector2::repeat(f64::NEG_INFINITY), |a, c| a.sup(c));
    // Sample (x, y) sits at (x + 1, y + 1).
    let x0 = (lo.x - 1.0).floor().max(0.0) as usize;
    let y0 = (lo.y - 1.0).floor().max(0.0) as usize;
    let x1 = ((hi.x - 1.0).ceil().max(0.0) as usize).min(gw - 1);
    let y1 = ((hi.y - 1.0).ceil().max(0.0) as usize).min(gh - 1);
    let (mut n, mut k) = (0u64, 0u64);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let d = Vector2::new(x as f64 + 1.0, y as f64 + 1.0) - r.centre;
            let (l, w) = (d.dot(&r.dir), d.dot(&across));
            if l < r.half_length[0]
                || l > r.half_length[1]
                || w < r.half_width[0]
                || w > r.half_width[1]
            {
                continue;
            }
            n += 1;
            let a = angle[y * gw + x];
            if !a.is_nan() && angle_diff(a as f64, r.angle) <= tolerance {
                k += 1;
            }
        }
    }
    log_tests + log10_binomial_tail(n, k, p)
}

/// log10 of `P(X >= k)` for `X ~ Binomial(n, p)`.
pub fn log10_binomial_tail(n: u64, k: u64, p: f64) -> f64 {
    if k == 0 {
        return 0.0;
    }
    if k > n {
        return f64::NEG_INFINITY;
    }
    let (nf, lp, lq) = (n as f64, p.ln(), (1.0 - p).ln());
    let log_term = |i: f64| {
        ln_gamma(nf + 1.0) - ln_gamma(i + 1.0) - ln_gamma(nf - i + 1.0) + i * lp + (nf - i) * lq
    };
    // Terms past the mode fall geometrically: sum until they no longer count.
    let first = log_term(k as f64);
    let mut sum = 1.0;
    let mut i = k + 1;
    while i <= n {
        let r = (log_term(i as f64) - first).exp();
        sum += r;
        if r < 1e-12 * sum && (i as f64) > nf * p {
            break;
        }
        i += 1;
    }
    (first + sum.ln()) / std::f64::consts::LN_10
}

/// ln Γ(x) for x > 0 (Lanczos, g = 7, nine terms: about 15 digits).
pub fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln_gamma_and_the_binomial_tail() {
        // Γ(n) = (n - 1)!
        let mut f = 1.0f64;
        for n in 1..30u32 {
            assert!(
                (ln_gamma(n as f64) - f.ln()).abs() < 1e-10 * (1.0 + f.ln().abs()),
                "{n}"
            );
            f *= n as f64;
        }
        assert!((ln_gamma(0.5) - std::f64::consts::PI.sqrt().ln()).abs() < 1e-12);
        // Against a direct sum.
        for (n, k, p) in [
            (20u64, 5u64, 0.125f64),
            (50, 30, 0.125),
            (10, 10, 0.5),
            (200, 12, 0.05),
        ] {
            let mut direct = 0.0;
            for i in k..=n {
                let c: f64 = (0..i).map(|j| (n - j) as f64 / (j + 1) as f64).product();
                direct += c * p.powi(i as i32) * (1.0 - p).powi((n - i) as i32);
            }
            let got = log10_binomial_tail(n, k, p);
            assert!(
                (got - direct.log10()).abs() < 1e-9,
                "{n} {k} {p}: {got} vs {}",
                direct.log10()
            );
        }
        assert_eq!(log10_binomial_tail(10, 0, 0.3), 0.0);
    }

    /// A rendered image of dark quadrilaterals on a light ground, edges known:
    /// every edge is found to a tenth of a pixel, and noise alone gives nothing.
    #[test]
    fn the_edges_of_a_rendered_polygon_are_found() {
        let (w, h) = (200usize, 160usize);
        // A square rotated by 20°, centre (100, 80), half side 40.
        let (c, s) = (20f64.to_radians().cos(), 20f64.to_radians().sin());
        let corner = |i: usize| {
            let (u, v) = [(-40.0, -40.0), (40.0, -40.0), (40.0, 40.0), (-40.0, 40.0)][i];
            Vector2::new(100.0 + c * u - s * v, 80.0 + s * u + c * v)
        };
        let inside = |p: Vector2<f64>| {
            let d = p - Vector2::new(100.0, 80.0);
            let (u, v) = (c * d.x + s * d.y, -s * d.x + c * d.y);
            u.abs() <= 40.0 && v.abs() <= 40.0
        };
        // 4 x 4 supersampling.
        let mut data = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let p = Vector2::new(
                            x as f64 + (sx as f64 + 0.5) / 4.0,
                            y as f64 + (sy as f64 + 0.5) / 4.0,
                        );
                        acc += if inside(p) { 0.2 } else { 0.8 };
                    }
                }
                data[y * w + x] = (acc / 16.0) as f32;
            }
        }
        let img = GrayImage::from_data(w, h, data).unwrap();
        let segs = detect_line_segments(&img, &LineOptions::default());
        assert!(segs.len() >= 4, "{}", segs.len());
        for i in 0..4 {
            let (a, b) = (corner(i), corner((i + 1) % 4));
            let normal = {
                let d = (b - a).normalize();
                Vector2::new(-d.y, d.x)
            };
            // The segment along this edge: both ends on its line, covering most of it.
            let best = segs
                .iter()
                .filter(|sg| {
                    (sg.start - a).dot(&normal).abs() < 1.0 && (sg.end - a).dot(&normal).abs() < 1.0
                })
                .max_by(|x, y| x.length().total_cmp(&y.length()))
                .unwrap_or_else(|| panic!("edge {i} not found: {segs:?}"));
            let off = (best.start - a)
                .dot(&normal)
                .abs()
                .max((best.end - a).dot(&normal).abs());
            assert!(off < 0.05, "edge {i}: {off} px off");
            assert!(
                best.length() > 0.95 * 80.0,
                "edge {i}: {} px",
                best.length()
            );
        }
        assert_eq!(segs.len(), 4, "{segs:?}");
        // Smooth noise (no edges) gives no segment.
        let mut rng = 12345u64;
        let noise: Vec<f32> = (0..w * h)
            .map(|_| {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                0.5 + 0.02 * ((rng >> 33) as f32 / (1u64 << 31) as f32 - 0.5)
            })
            .collect();
        let segs = detect_line_segments(
            &GrayImage::from_data(w, h, noise).unwrap(),
            &LineOptions::default(),
        );
        assert!(segs.is_empty(), "{segs:?}");
    }
}
