//! Harris corners (Harris & Stephens, "A combined corner and edge detector",
//! 1988) at sub-pixel accuracy (quadratic fit of the response), the classic
//! features of the seeds for small-motion video frames.

use crate::image::GrayImage;
use rayon::prelude::*;

/// Options of [`harris_corners`]. Defaults: derivative scale 1.0, integration scale 2.0,
/// k = 0.04, at most 4000 corners at least 5 px apart, relative threshold 1e-3 of the
/// strongest, Harris's measure.
#[derive(Clone, Debug)]
pub struct HarrisOptions {
    pub derivative_sigma: f32,
    pub integration_sigma: f32,
    pub k: f32,
    pub max_corners: usize,
    pub min_distance: f32,
    pub relative_threshold: f32,
    /// Rank by the least eigenvalue of the structure tensor instead (Shi & Tomasi,
    /// "Good features to track", CVPR 1994): what Lucas–Kanade's conditioning
    /// depends on, and quadratic in the contrast where Harris's measure is quartic,
    /// so a relative threshold keeps the moderate corners of an image that also has
    /// a few very strong ones.
    pub min_eigenvalue: bool,
}

impl Default for HarrisOptions {
    fn default() -> Self {
        Self {
            derivative_sigma: 1.0,
            integration_sigma: 2.0,
            k: 0.04,
            max_corners: 4000,
            min_distance: 5.0,
            relative_threshold: 1e-3,
            min_eigenvalue: false,
        }
    }
}

/// Harris corners as `(x, y, response)` in Parallax's pixel convention, strongest first.
pub fn harris_corners(image: &GrayImage, opt: &HarrisOptions) -> Vec<(f32, f32, f32)> {
    let (w, h) = (image.width, image.height);
    if w < 8 || h < 8 {
        return vec![];
    }
    let g = image.gaussian_blur(opt.derivative_sigma);
    let mut ixx = GrayImage::new(w, h);
    let mut iyy = GrayImage::new(w, h);
    let mut ixy = GrayImage::new(w, h);
    ixx.data
        .par_chunks_mut(w)
        .zip(iyy.data.par_chunks_mut(w))
        .zip(ixy.data.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, ((a, b), c))| {
            if y == 0 || y == h - 1 {
                return;
            }
            for x in 1..w - 1 {
                let dx = 0.5 * (g.at(x + 1, y) - g.at(x - 1, y));
                let dy = 0.5 * (g.at(x, y + 1) - g.at(x, y - 1));
                a[x] = dx * dx;
                b[x] = dy * dy;
                c[x] = dx * dy;
            }
        });
    let (sxx, syy, sxy) = (
        ixx.gaussian_blur(opt.integration_sigma),
        iyy.gaussian_blur(opt.integration_sigma),
        ixy.gaussian_blur(opt.integration_sigma),
    );
    let resp: Vec<f32> = (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (a, b, c) = (sxx.data[i], syy.data[i], sxy.data[i]);
            if opt.min_eigenvalue {
                0.5 * (a + b) - (0.25 * (a - b) * (a - b) + c * c).sqrt()
            } else {
                a * b - c * c - opt.k * (a + b) * (a + b)
            }
        })
        .collect();
    let rmax = resp.iter().cloned().fold(0.0f32, f32::max);
    if rmax <= 0.0 {
        return vec![];
    }
    let thr = opt.relative_threshold * rmax;
    let border = 3;
    let mut cands: Vec<(f32, f32, f32)> = (border..h - border)
        .into_par_iter()
        .flat_map_iter(|y| {
            let resp = &resp;
            (border..w - border).filter_map(move |x| {
                let v = resp[y * w + x];
                if v <= thr {
                    return None;
                }
                for dy in -1isize..=1 {
                    for dx in -1isize..=1 {
                        if (dx, dy) != (0, 0)
                            && resp[(y as isize + dy) as usize * w + (x as isize + dx) as usize]
                                >= v
                        {
                            return None;
                        }
                    }
                }
                // Sub-pixel peak by a separable quadratic fit.
                let (l, r) = (resp[y * w + x - 1], resp[y * w + x + 1]);
                let (u, d) = (resp[(y - 1) * w + x], resp[(y + 1) * w + x]);
                let ox = 0.5 * (l - r) / (l - 2.0 * v + r);
                let oy = 0.5 * (u - d) / (u - 2.0 * v + d);
                Some((
                    x as f32 + ox.clamp(-0.5, 0.5) + 0.5,
                    y as f32 + oy.clamp(-0.5, 0.5) + 0.5,
                    v,
                ))
            })
        })
        .collect();
    cands.sort_by(|a, b| {
        b.2.total_cmp(&a.2)
            .then(a.1.total_cmp(&b.1))
            .then(a.0.total_cmp(&b.0))
    });
    // Greedy minimum-distance suppression on a coarse grid.
    let cell = opt.min_distance.max(1.0);
    let gw = (w as f32 / cell).ceil() as usize + 1;
    let gh = (h as f32 / cell).ceil() as usize + 1;
    let mut grid: Vec<Vec<(f32, f32)>> = vec![Vec::new(); gw * gh];
    let mut out = Vec::new();
    for c in cands {
        if out.len() >= opt.max_corners {
            break;
        }
        let (cx, cy) = ((c.0 / cell) as usize, (c.1 / cell) as usize);
        let mut ok = true;
        'n: for yy in cy.saturating_sub(1)..=(cy + 1).min(gh - 1) {
            for xx in cx.saturating_sub(1)..=(cx + 1).min(gw - 1) {
                for p in &grid[yy * gw + xx] {
                    if (p.0 - c.0).powi(2) + (p.1 - c.1).powi(2) < cell * cell {
                        ok = false;
                        break 'n;
                    }
                }
            }
        }
        if ok {
            grid[cy * gw + cx].push((c.0, c.1));
            out.push(c);
        }
    }
    out.par_iter_mut().for_each(|c| {
        let (x, y) = refine_corner(&g, c.0, c.1, 5);
        c.0 = x;
        c.1 = y;
    });
    out
}

/// Sub-pixel corner position as the point that the gradients around it point
/// away from least (Förstner & Gülch 1987): the least-squares solution of
/// `sum(g g^T) q = sum(g g^T p)` over a window, iterated. Input and output in
/// Parallax's pixel convention; the start is kept when the system is singular
/// or the solution leaves the window.
fn refine_corner(g: &GrayImage, x: f32, y: f32, r: isize) -> (f32, f32) {
    let (mut qx, mut qy) = (x - 0.5, y - 0.5);
    let (sx, sy) = (qx, qy);
    for _ in 0..5 {
        let (cx, cy) = (qx.round() as isize, qy.round() as isize);
        if cx - r < 1
            || cy - r < 1
            || cx + r >= g.width as isize - 1
            || cy + r >= g.height as isize - 1
        {
            break;
        }
        let (mut a, mut b, mut c, mut bx, mut by) = (0f64, 0f64, 0f64, 0f64, 0f64);
        for yy in cy - r..=cy + r {
            for xx in cx - r..=cx + r {
                let (xu, yu) = (xx as usize, yy as usize);
                let gx = 0.5 * (g.at(xu + 1, yu) - g.at(xu - 1, yu)) as f64;
                let gy = 0.5 * (g.at(xu, yu + 1) - g.at(xu, yu - 1)) as f64;
                let d2 = ((xx - cx) * (xx - cx) + (yy - cy) * (yy - cy)) as f64;
                let w = (-d2 / (2.0 * (r as f64 * 0.6).powi(2))).exp();
                let (gxx, gyy, gxy) = (w * gx * gx, w * gy * gy, w * gx * gy);
                a += gxx;
                b += gxy;
                c += gyy;
                bx += gxx * xx as f64 + gxy * yy as f64;
                by += gxy * xx as f64 + gyy * yy as f64;
            }
        }
        let det = a * c - b * b;
        if det <= 1e-12 * (a + c).powi(2) {
            break;
        }
        let nx = ((c * bx - b * by) / det) as f32;
        let ny = ((a * by - b * bx) / det) as f32;
        if (nx - sx).abs() > r as f32 || (ny - sy).abs() > r as f32 {
            return (x, y);
        }
        let moved = (nx - qx).abs() + (ny - qy).abs();
        qx = nx;
        qy = ny;
        if moved < 1e-3 {
            break;
        }
    }
    (qx + 0.5, qy + 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_of_a_square_at_subpixel_accuracy() {
        // A bright square with corners at (20.3, 15.7) .. (50.3, 45.7) in pixel units, anti-aliased.
        let (w, h) = (72, 64);
        let mut img = GrayImage::new(w, h);
        let (x0, y0, x1, y1) = (20.3f32, 15.7f32, 50.3f32, 45.7f32);
        for y in 0..h {
            for x in 0..w {
                // Coverage of pixel [x, x+1] x [y, y+1].
                let cx = ((x as f32 + 1.0).min(x1) - (x as f32).max(x0)).clamp(0.0, 1.0);
                let cy = ((y as f32 + 1.0).min(y1) - (y as f32).max(y0)).clamp(0.0, 1.0);
                img.data[y * w + x] = 0.1 + 0.8 * cx * cy;
            }
        }
        let c = harris_corners(&img, &HarrisOptions::default());
        assert!(c.len() >= 4);
        for (tx, ty) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
            let best = c
                .iter()
                .map(|p| ((p.0 - tx).powi(2) + (p.1 - ty).powi(2)).sqrt())
                .fold(f32::INFINITY, f32::min);
            assert!(best < 0.3, "corner ({tx}, {ty}): nearest {best}");
        }
    }
}
