//! Point-set alignment: Umeyama's similarity (PAMI 1991), Kabsch/Procrustes
//! rigid alignment, and point-to-point ICP (Besl & McKay, PAMI 1992).

use nalgebra::{Matrix3, Vector3};
use parallax_geometry::Rigid3;

/// A similarity `x -> s R x + t`.
#[derive(Clone, Copy, Debug)]
pub struct Similarity3 {
    pub scale: f64,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Similarity3 {
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p * self.scale + self.translation
    }
}

/// Least-squares similarity (or rigid transform when `with_scale` is false)
/// with `dst ≈ s R src + t` (Umeyama 1991). Needs 3 non-collinear points.
pub fn umeyama(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    with_scale: bool,
) -> Option<Similarity3> {
    if src.len() < 3 || src.len() != dst.len() {
        return None;
    }
    let n = src.len() as f64;
    let ms = src.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let md = dst.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let (a, b) = (s - ms, d - md);
        cov += b * a.transpose();
        var_s += a.norm_squared();
    }
    cov /= n;
    var_s /= n;
    if !(var_s > 0.0 && var_s.is_finite()) {
        return None;
    }
    let svd = crate::linalg::svd3(&cov, true, true)?;
    let (u, vt) = (svd.u?, svd.v_t?);
    let sv = svd.singular_values;
    // Rank < 2 means collinear points: the rotation about the line is free.
    let smax = sv.max();
    let mut sorted = [sv[0], sv[1], sv[2]];
    sorted.sort_by(|a, b| b.total_cmp(a));
    if sorted[1] <= 1e-12 * smax {
        return None;
    }
    let mut d = Matrix3::identity();
    if u.determinant() * vt.determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = u * d * vt;
    let scale = if with_scale {
        (Matrix3::from_diagonal(&sv) * d).trace() / var_s
    } else {
        1.0
    };
    let t = md - r * ms * scale;
    Some(Similarity3 {
        scale,
        rotation: r,
        translation: t,
    })
}

/// Kabsch / orthogonal Procrustes: the rigid transform with `dst ≈ R src + t`.
pub fn kabsch(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Option<Rigid3> {
    let s = umeyama(src, dst, false)?;
    Some(Rigid3::from_rt(&s.rotation, &s.translation))
}

/// Options of [`icp`]. Defaults: 50 iterations, stop when the RMS changes by less than 1e-10 (relative),
/// no distance cut-off.
#[derive(Clone, Debug)]
pub struct IcpOptions {
    pub max_iterations: usize,
    pub tolerance: f64,
    /// Pairs farther apart than this are ignored (robustness to partial overlap).
    pub max_distance: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            tolerance: 1e-10,
            max_distance: f64::INFINITY,
        }
    }
}

#[derive(Clone, Debug)]
pub struct IcpResult {
    /// `dst_from_src`.
    pub transform: Rigid3,
    pub rms: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// Point-to-point ICP: alternately pairs each source point with its nearest
/// destination point and solves Kabsch, from `initial`. Nearest neighbours are
/// found by brute force (O(n m) per iteration), suitable for up to a few
/// thousand points.
pub fn icp(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    initial: &Rigid3,
    opt: &IcpOptions,
) -> Option<IcpResult> {
    if src.len() < 3 || dst.is_empty() {
        return None;
    }
    let mut tf = *initial;
    let mut prev = f64::INFINITY;
    let extent = dst.iter().map(|p| p.norm()).sum::<f64>() / dst.len() as f64;
    let mut a = Vec::with_capacity(src.len());
    let mut b = Vec::with_capacity(src.len());
    for it in 1..=opt.max_iterations {
        a.clear();
        b.clear();
        let mut sse = 0.0;
        for s in src {
            let p = tf.transform_point(s);
            let (mut best, mut bd) = (0, f64::INFINITY);
            for (j, d) in dst.iter().enumerate() {
                let dd = (d - p).norm_squared();
                if dd < bd {
                    bd = dd;
                    best = j;
                }
            }
            if bd <= opt.max_distance * opt.max_distance {
                a.push(*s);
                b.push(dst[best]);
                sse += bd;
            }
        }
        if a.len() < 3 {
            return None;
        }
        let rms = (sse / a.len() as f64).sqrt();
        tf = kabsch(&a, &b)?;
        let settled = prev.is_finite() && (prev - rms).abs() <= opt.tolerance * prev;
        if settled || rms <= 1e-14 * extent.max(1e-300) {
            return Some(IcpResult {
                transform: tf,
                rms,
                iterations: it,
                converged: true,
            });
        }
        prev = rms;
    }
    Some(IcpResult {
        transform: tf,
        rms: prev,
        iterations: opt.max_iterations,
        converged: false,
    })
}
