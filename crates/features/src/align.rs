//! Sub-pixel alignment of a reference patch in another image: Lucas–Kanade,
//! inverse compositional (Baker & Matthews, "Lucas–Kanade 20 years on", IJCV 2004,
//! §3.2), on zero-mean unit-variance patches so gain and bias do not matter. The
//! patch is warped by a given linear map (from the local plane of the 3D point) and
//! only its position is estimated: the linear part of a 9x9 patch is poorly
//! determined and, refined too, lets the centre drift. Used to make the keypoints of
//! one 3D point agree across views to a fraction of the detector's own precision.
//!
//! Coordinates are in Parallax's pixel convention (centre of the top-left pixel at
//! (0.5, 0.5)) of the full-resolution image; patches are sampled at the pyramid level
//! where the feature's scale is a couple of pixels.

use crate::GrayImage;
use nalgebra::{Matrix2, Matrix3, Vector2};

/// A Gaussian-free image pyramid: each level is the 2x2 box average of the one
/// below, so level `l` pixel `k` covers full-resolution pixels `[2^l k, 2^l (k+1))`.
#[derive(Clone, Debug)]
pub struct Pyramid {
    levels: Vec<GrayImage>,
}

impl Pyramid {
    /// Levels down to `min_size` pixels on the shorter side (at most `max_levels`).
    pub fn new(image: GrayImage, max_levels: usize, min_size: usize) -> Self {
        let mut levels = vec![image];
        while levels.len() < max_levels.max(1) {
            let last = levels.last().expect("level 0");
            if (last.width / 2).min(last.height / 2) < min_size.max(1) {
                break;
            }
            let next = last.half_box();
            levels.push(next);
        }
        Self { levels }
    }

    pub fn num_levels(&self) -> usize {
        self.levels.len()
    }

    pub fn level(&self, l: usize) -> &GrayImage {
        &self.levels[l]
    }

    /// Array coordinates at level `l` (pixel centres at integers) of a full-resolution pixel.
    #[inline]
    fn to_level(p: &Vector2<f64>, l: usize) -> Vector2<f64> {
        p / f64::from(1u32 << l) - Vector2::new(0.5, 0.5)
    }

    /// The full-resolution pixel of array coordinates `q` at level `l`.
    #[inline]
    fn from_level(q: &Vector2<f64>, l: usize) -> Vector2<f64> {
        (q + Vector2::new(0.5, 0.5)) * f64::from(1u32 << l)
    }

    /// The level at which a feature of Gaussian scale `scale` (full-resolution
    /// pixels) spans about `target` pixels.
    pub fn level_for_scale(&self, scale: f64, target: f64) -> usize {
        let l = (scale / target).log2().floor();
        if l.is_finite() && l > 0.0 {
            (l as usize).min(self.levels.len() - 1)
        } else {
            0
        }
    }
}

/// Options of [`align`]. Defaults: radius 4 (9x9 samples), 12 iterations, stop when
/// the update moves the centre by less than 0.005 level pixels, accept a zero-mean
/// normalised cross-correlation of at least 0.85 and a centre moved by at most 2
/// level pixels.
#[derive(Clone, Copy, Debug)]
pub struct AlignOptions {
    pub radius: usize,
    pub max_iterations: usize,
    pub tolerance: f64,
    pub min_zncc: f64,
    pub max_shift: f64,
}

impl Default for AlignOptions {
    fn default() -> Self {
        Self {
            radius: 4,
            max_iterations: 12,
            tolerance: 0.005,
            min_zncc: 0.85,
            max_shift: 2.0,
        }
    }
}

/// A reference patch prepared for inverse-compositional alignment: its normalised
/// samples, gradients (the steepest-descent images of a translation) and the
/// inverse Gauss–Newton Hessian.
#[derive(Clone, Debug)]
pub struct ReferencePatch {
    level: usize,
    radius: usize,
    /// Normalised samples, row-major over the `(2r+1)^2` grid.
    values: Vec<f32>,
    /// Normalised gradient of each sample.
    sd: Vec<Vector2<f64>>,
    hessian_inv: Matrix2<f64>,
}

impl ReferencePatch {
    /// The patch of `pyramid` at `level` around the full-resolution pixel
    /// `centre`; `None` near the border or where the patch is textureless.
    pub fn new(
        pyramid: &Pyramid,
        centre: &Vector2<f64>,
        level: usize,
        radius: usize,
    ) -> Option<Self> {
        let img = pyramid.level(level);
        let q = Pyramid::to_level(centre, level);
        let r = radius as f64;
        if q.x - r - 1.0 < 0.0
            || q.y - r - 1.0 < 0.0
            || q.x + r + 1.0 > (img.width - 1) as f64
            || q.y + r + 1.0 > (img.height - 1) as f64
        {
            return None;
        }
        let side = 2 * radius + 1;
        let mut values = Vec::with_capacity(side * side);
        let mut grads = Vec::with_capacity(side * side);
        for v in 0..side {
            for u in 0..side {
                let (x, y) = ((q.x + u as f64 - r) as f32, (q.y + v as f64 - r) as f32);
                values.push(img.sample(x, y));
                let gx = 0.5 * (img.sample(x + 1.0, y) - img.sample(x - 1.0, y));
                let gy = 0.5 * (img.sample(x, y + 1.0) - img.sample(x, y - 1.0));
                grads.push((gx as f64, gy as f64));
            }
        }
        let (mean, std) = mean_std(&values);
        if std < 1e-3 {
            return None;
        }
        let inv = 1.0 / std;
        values
            .iter_mut()
            .for_each(|x| *x = ((*x as f64 - mean) * inv) as f32);
        let mut sd = Vec::with_capacity(side * side);
        let mut h = Matrix2::zeros();
        for &(gx, gy) in &grads {
            let s = Vector2::new(gx * inv, gy * inv);
            h += s * s.transpose();
            sd.push(s);
        }
        // A patch with structure in one direction only (an edge) cannot be placed.
        // Eigenvalues of the symmetric 2x2 in closed form.
        let (mid, half) = (
            0.5 * (h[(0, 0)] + h[(1, 1)]),
            (0.25 * (h[(0, 0)] - h[(1, 1)]).powi(2) + h[(0, 1)] * h[(1, 0)]).sqrt(),
        );
        let (lo, hi) = (mid - half, mid + half);
        if !lo.is_finite() || lo < 0.05 * hi {
            return None;
        }
        let hessian_inv = h.try_inverse()?;
        if !hessian_inv.iter().all(|x| x.is_finite()) {
            return None;
        }
        Some(Self {
            level,
            radius,
            values,
            sd,
            hessian_inv,
        })
    }

    pub fn level(&self) -> usize {
        self.level
    }
}

/// Where a reference patch was found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    /// The full-resolution pixel the reference centre maps to.
    pub position: Vector2<f64>,
    /// Zero-mean normalised cross-correlation of the aligned patches.
    pub zncc: f64,
    pub iterations: usize,
}

/// Finds `patch` in `pyramid`, starting from the full-resolution pixel `start` and
/// the linear map `affine` from reference to target full-resolution pixels (e.g.
/// from the local plane of the 3D point). The target level is the one where the
/// map is closest to a unit scale. `None` if it does not converge or fails the
/// acceptance tests of `opt`.
pub fn align(
    patch: &ReferencePatch,
    pyramid: &Pyramid,
    start: &Vector2<f64>,
    affine: &Matrix2<f64>,
    opt: &AlignOptions,
) -> Option<Alignment> {
    let det = affine.determinant();
    if !(det.is_finite() && det > 0.0) {
        return None;
    }
    // Target level: the full map scaled by 2^(reference level - target level).
    let scale = det.sqrt() * f64::from(1u32 << patch.level);
    let lt = scale
        .log2()
        .round()
        .clamp(0.0, (pyramid.num_levels() - 1) as f64) as usize;
    let img = pyramid.level(lt);
    let a0 = affine * (f64::from(1u32 << patch.level) / f64::from(1u32 << lt));
    let q0 = Pyramid::to_level(start, lt);
    // Warp as a 3x3 matrix acting on (u, 1): [A t; 0 1].
    let mut m = Matrix3::identity();
    m.fixed_view_mut::<2, 2>(0, 0).copy_from(&a0);
    m[(0, 2)] = q0.x;
    m[(1, 2)] = q0.y;
    let side = 2 * patch.radius + 1;
    let r = patch.radius as f64;
    let mut samples = vec![0f32; side * side];
    let reach = 1.5 * r * a0.norm() + 2.0;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < opt.max_iterations {
        iterations += 1;
        if m[(0, 2)] - reach < 0.0
            || m[(1, 2)] - reach < 0.0
            || m[(0, 2)] + reach > (img.width - 1) as f64
            || m[(1, 2)] + reach > (img.height - 1) as f64
        {
            return None;
        }
        sample_warped(img, &m, side, r, &mut samples);
        let (mean, std) = mean_std(&samples);
        if std < 1e-6 {
            return None;
        }
        let inv = 1.0 / std;
        let mut b = Vector2::zeros();
        for ((t, rv), s) in samples.iter().zip(&patch.values).zip(&patch.sd) {
            let e = (*t as f64 - mean) * inv - *rv as f64;
            b += s * e;
        }
        let dp = patch.hessian_inv * b;
        // W <- W o W(dp)^-1: the centre moves by -A dp.
        let step = a0 * dp;
        m[(0, 2)] -= step.x;
        m[(1, 2)] -= step.y;
        if !(m[(0, 2)].is_finite() && m[(1, 2)].is_finite()) {
            return None;
        }
        if step.norm() < opt.tolerance {
            converged = true;
            break;
        }
    }
    if !converged {
        return None;
    }
    sample_warped(img, &m, side, r, &mut samples);
    let (mean, std) = mean_std(&samples);
    if std < 1e-6 {
        return None;
    }
    let zncc = samples
        .iter()
        .zip(&patch.values)
        .map(|(t, rv)| (*t as f64 - mean) / std * *rv as f64)
        .sum::<f64>()
        / samples.len() as f64;
    let q = Vector2::new(m[(0, 2)], m[(1, 2)]);
    if zncc < opt.min_zncc || (q - q0).norm() > opt.max_shift {
        return None;
    }
    Some(Alignment {
        position: Pyramid::from_level(&q, lt),
        zncc,
        iterations,
    })
}

/// Samples `img` at `M (u, 1)` over the patch grid.
#[inline]
fn sample_warped(img: &GrayImage, m: &Matrix3<f64>, side: usize, r: f64, out: &mut [f32]) {
    for v in 0..side {
        let uy = v as f64 - r;
        for u in 0..side {
            let ux = u as f64 - r;
            let x = m[(0, 0)] * ux + m[(0, 1)] * uy + m[(0, 2)];
            let y = m[(1, 0)] * ux + m[(1, 1)] * uy + m[(1, 2)];
            out[v * side + u] = img.sample(x as f32, y as f32);
        }
    }
}

fn mean_std(v: &[f32]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
    let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth random texture, as a function of continuous full-resolution
    /// coordinates (so warped copies can be rendered exactly).
    fn texture(x: f64, y: f64) -> f64 {
        let mut v = 0.5;
        for k in 0..16 {
            let kf = k as f64;
            let (dir, freq) = (2.4 * kf, 0.25 + 0.05 * kf);
            v += 0.03 * (freq * (dir.cos() * x + dir.sin() * y) + 1.7 * kf).sin();
        }
        v
    }

    /// Renders `texture(H (x, y))` with 4x4 supersampling per pixel.
    fn render(w: usize, h: usize, warp: &Matrix3<f64>) -> GrayImage {
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let p = warp
                            * nalgebra::Vector3::new(
                                x as f64 + (sx as f64 + 0.5) / 4.0,
                                y as f64 + (sy as f64 + 0.5) / 4.0,
                                1.0,
                            );
                        s += texture(p.x / p.z, p.y / p.z);
                    }
                }
                img.data[y * w + x] = (s / 16.0) as f32;
            }
        }
        img
    }

    #[test]
    fn finds_a_patch_under_a_known_affine_map_to_a_twentieth_of_a_pixel() {
        // Target pixel p shows the texture at reference position B p + c.
        let b = Matrix2::new(0.9, 0.15, -0.1, 1.05) * 1.0;
        let c = Vector2::new(7.3, -4.6);
        let mut warp = Matrix3::identity();
        warp.fixed_view_mut::<2, 2>(0, 0).copy_from(&b);
        warp[(0, 2)] = c.x;
        warp[(1, 2)] = c.y;
        let reference = Pyramid::new(render(160, 120, &Matrix3::identity()), 3, 16);
        let target = Pyramid::new(render(160, 120, &warp), 3, 16);
        let binv = b.try_inverse().unwrap();
        let opt = AlignOptions::default();
        let mut worst: f64 = 0.0;
        for &(x, y) in &[(60.0, 50.0), (80.5, 61.25), (95.0, 70.0), (70.0, 40.0)] {
            let centre = Vector2::new(x, y);
            let patch = ReferencePatch::new(&reference, &centre, 0, 4).unwrap();
            let truth = binv * (centre - c);
            // Start 1.2 px off; the linear map is known.
            let start = truth + Vector2::new(0.8, -0.9);
            let guess = binv;
            let a = align(&patch, &target, &start, &guess, &opt).expect("aligned");
            worst = worst.max((a.position - truth).norm());
            assert!(a.zncc > 0.99, "zncc {}", a.zncc);
        }
        // Bilinear interpolation and the pixel footprints (box-filtered through
        // different maps) leave a few hundredths of a pixel.
        assert!(worst < 0.05, "worst position error {worst} px");
    }

    #[test]
    fn works_across_pyramid_levels_and_rejects_wrong_places() {
        // The target is the reference at half scale: the patch at level 1 of the
        // reference matches level 0 of the target.
        let mut warp = Matrix3::identity();
        warp[(0, 0)] = 2.0;
        warp[(1, 1)] = 2.0;
        let reference = Pyramid::new(render(200, 160, &Matrix3::identity()), 3, 16);
        let target = Pyramid::new(render(100, 80, &warp), 3, 16);
        let centre = Vector2::new(101.0, 77.0);
        let patch = ReferencePatch::new(&reference, &centre, 1, 4).unwrap();
        let half = Matrix2::identity() * 0.5;
        let truth = centre * 0.5;
        let a = align(
            &patch,
            &target,
            &(truth + Vector2::new(0.4, 0.3)),
            &half,
            &AlignOptions::default(),
        )
        .expect("aligned");
        assert!(
            (a.position - truth).norm() < 0.03,
            "{:?} vs {truth:?}",
            a.position
        );
        // Started far from the truth (10 px), it must not report a match.
        let far = align(
            &patch,
            &target,
            &(truth + Vector2::new(10.0, -8.0)),
            &half,
            &AlignOptions::default(),
        );
        assert!(far.is_none() || (far.unwrap().position - truth).norm() < 0.1);
        // A flat patch is no reference.
        let flat = Pyramid::new(
            GrayImage::from_data(64, 64, vec![0.5; 64 * 64]).unwrap(),
            2,
            8,
        );
        assert!(ReferencePatch::new(&flat, &Vector2::new(32.0, 32.0), 0, 4).is_none());
        // Near the border neither.
        assert!(ReferencePatch::new(&reference, &Vector2::new(3.0, 50.0), 0, 4).is_none());
    }

    #[test]
    fn pyramid_levels_average_blocks() {
        let img = GrayImage::from_data(4, 2, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]).unwrap();
        let p = Pyramid::new(img, 4, 1);
        assert_eq!(p.num_levels(), 2);
        assert_eq!(p.level(1).data, vec![2.5, 4.5]);
        // Full-resolution pixel (2, 1) (a corner) is level-1 array coordinate (0.5, 0).
        let q = Pyramid::to_level(&Vector2::new(2.0, 1.0), 1);
        assert_eq!(q, Vector2::new(0.5, 0.0));
        assert_eq!(Pyramid::from_level(&q, 1), Vector2::new(2.0, 1.0));
        assert_eq!(p.level_for_scale(1.0, 2.0), 0);
        assert_eq!(p.level_for_scale(9.0, 2.0), 1);
    }
}
