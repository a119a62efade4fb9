//! Corner matching by normalised cross-correlation of square neighbourhoods
//! within a disparity window (the seeds' classic path for video frames).

use parallax_features::GrayImage;
use rayon::prelude::*;

/// Options of [`match_by_correlation`]. Defaults: 11x11 patches, 60 px search radius,
/// NCC at least 0.8, mutual best.
#[derive(Clone, Debug)]
pub struct CorrelationOptions {
    pub half_window: usize,
    pub max_disparity: f32,
    pub min_ncc: f32,
}

impl Default for CorrelationOptions {
    fn default() -> Self {
        Self {
            half_window: 5,
            max_disparity: 60.0,
            min_ncc: 0.8,
        }
    }
}

fn patch(img: &GrayImage, x: f32, y: f32, r: usize) -> Option<Vec<f32>> {
    // Corner positions are in Parallax's convention; array indices are one half-pixel less.
    let (cx, cy) = ((x - 0.5).round() as isize, (y - 0.5).round() as isize);
    let r = r as isize;
    if cx < r || cy < r || cx + r >= img.width as isize || cy + r >= img.height as isize {
        return None;
    }
    let mut p = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
    for yy in cy - r..=cy + r {
        for xx in cx - r..=cx + r {
            p.push(img.at(xx as usize, yy as usize));
        }
    }
    let n = p.len() as f32;
    let mean = p.iter().sum::<f32>() / n;
    let norm = p.iter().map(|v| (v - mean).powi(2)).sum::<f32>().sqrt();
    if norm < 1e-6 {
        return None;
    }
    for v in p.iter_mut() {
        *v = (*v - mean) / norm;
    }
    Some(p)
}

/// Matches corners `(x, y)` of two images by NCC within the disparity window;
/// keeps mutual best pairs above `min_ncc`. Returns `(i1, i2, ncc)`.
pub fn match_by_correlation(
    img1: &GrayImage,
    c1: &[(f32, f32)],
    img2: &GrayImage,
    c2: &[(f32, f32)],
    opt: &CorrelationOptions,
) -> Vec<(u32, u32, f32)> {
    let p1: Vec<Option<Vec<f32>>> = c1
        .par_iter()
        .map(|c| patch(img1, c.0, c.1, opt.half_window))
        .collect();
    let p2: Vec<Option<Vec<f32>>> = c2
        .par_iter()
        .map(|c| patch(img2, c.0, c.1, opt.half_window))
        .collect();
    let d2 = opt.max_disparity * opt.max_disparity;
    let score = |i: usize, j: usize| -> Option<f32> {
        let (a, b) = (p1[i].as_ref()?, p2[j].as_ref()?);
        Some(a.iter().zip(b).map(|(x, y)| x * y).sum())
    };
    let near = |a: (f32, f32), b: (f32, f32)| (a.0 - b.0).powi(2) + (a.1 - b.1).powi(2) <= d2;
    let fwd: Vec<Option<(usize, f32)>> = (0..c1.len())
        .into_par_iter()
        .map(|i| {
            (0..c2.len())
                .filter(|&j| near(c1[i], c2[j]))
                .filter_map(|j| score(i, j).map(|s| (j, s)))
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
        })
        .collect();
    let bwd: Vec<Option<(usize, f32)>> = (0..c2.len())
        .into_par_iter()
        .map(|j| {
            (0..c1.len())
                .filter(|&i| near(c1[i], c2[j]))
                .filter_map(|i| score(i, j).map(|s| (i, s)))
                .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
        })
        .collect();
    fwd.iter()
        .enumerate()
        .filter_map(|(i, f)| {
            let (j, s) = (*f)?;
            (s >= opt.min_ncc && bwd[j].map(|b| b.0) == Some(i)).then_some((i as u32, j as u32, s))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_features::{harris_corners, HarrisOptions};

    #[test]
    fn shifted_texture_matches_with_the_shift() {
        let (w, h) = (160, 120);
        let tex = |x: f32, y: f32| {
            0.5 + 0.25 * (x * 0.31).sin() * (y * 0.17).cos()
                + 0.2 * ((x * 0.05 + y * 0.11).sin() * 7.0).sin()
        };
        let mut a = GrayImage::new(w, h);
        let mut b = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                a.data[y * w + x] = tex(x as f32, y as f32);
                b.data[y * w + x] = tex(x as f32 + 7.0, y as f32 - 3.0);
            }
        }
        let ca: Vec<(f32, f32)> = harris_corners(&a, &HarrisOptions::default())
            .into_iter()
            .map(|c| (c.0, c.1))
            .collect();
        let cb: Vec<(f32, f32)> = harris_corners(&b, &HarrisOptions::default())
            .into_iter()
            .map(|c| (c.0, c.1))
            .collect();
        let m = match_by_correlation(&a, &ca, &b, &cb, &CorrelationOptions::default());
        assert!(m.len() > 20, "{}", m.len());
        let good = m.iter().filter(|(i, j, _)| {
            let (p, q) = (ca[*i as usize], cb[*j as usize]);
            ((p.0 - 7.0 - q.0).powi(2) + (p.1 + 3.0 - q.1).powi(2)).sqrt() < 1.0
        });
        assert!(good.count() as f32 >= 0.9 * m.len() as f32);
    }
}
