//! Planes in 3D point sets for the RANSAC engine: the plane through three points,
//! the orthogonal distance as residual, and a refinement by iteratively
//! reweighted total least squares under the Cauchy loss. The estimator of
//! sequential plane extraction (Fischler & Bolles 1981; Fitzgibbon & Zisserman,
//! "Automatic 3D model acquisition and generation of new images from video
//! sequences", EUSIPCO 1998, §7).

use crate::{Estimator, RefineOptions};
use nalgebra::Vector3;
use parallax_solvers::{fit_plane_weighted, Plane};

/// Plane estimation over a point set; residuals in the points' own units.
pub struct PlaneEstimator<'a> {
    points: &'a [Vector3<f64>],
}

impl<'a> PlaneEstimator<'a> {
    pub fn new(points: &'a [Vector3<f64>]) -> Self {
        Self { points }
    }
}

/// The plane through three points, `None` when they are (nearly) collinear.
pub fn plane_through(a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>) -> Option<Plane> {
    let (u, v) = (b - a, c - a);
    let n = u.cross(&v);
    let len = n.norm();
    if !len.is_finite() || len <= 1e-12 * u.norm() * v.norm() {
        return None;
    }
    let normal = n / len;
    Some(Plane {
        normal,
        offset: normal.dot(a),
        rms: 0.0,
    })
}

impl Estimator for PlaneEstimator<'_> {
    type Model = Plane;

    fn sample_size(&self) -> usize {
        3
    }

    fn num_data(&self) -> usize {
        self.points.len()
    }

    fn minimal_solve(&self, sample: &[usize], models: &mut Vec<Plane>) {
        let p = |k: usize| &self.points[sample[k]];
        if let Some(plane) = plane_through(p(0), p(1), p(2)) {
            models.push(plane);
        }
    }

    #[inline]
    fn residual_sq(&self, model: &Plane, i: usize) -> f64 {
        model.signed_distance(&self.points[i]).powi(2)
    }

    fn residuals_sq_below(&self, model: &Plane, start: usize, _t2: f64, out: &mut [f64]) {
        let (n, d) = (model.normal, model.offset);
        for (r, p) in out.iter_mut().zip(&self.points[start..]) {
            let s = n.x * p.x + n.y * p.y + n.z * p.z - d;
            *r = s * s;
        }
    }

    /// IRLS: weighted TLS planes with the Cauchy loss's weights, until the plane
    /// stops moving or the iterations run out.
    fn refine(&self, model: &Plane, inliers: &[usize], opt: &RefineOptions) -> Option<Plane> {
        let pts: Vec<Vector3<f64>> = inliers.iter().map(|&i| self.points[i]).collect();
        let c = opt.loss_scale;
        let mut plane = *model;
        let mut weights = vec![1.0; pts.len()];
        for _ in 0..opt.max_iterations.max(1) {
            for (w, p) in weights.iter_mut().zip(&pts) {
                let s = plane.signed_distance(p).powi(2);
                *w = if c.is_finite() {
                    1.0 / (1.0 + s / (c * c))
                } else {
                    1.0
                };
            }
            let next = fit_plane_weighted(&pts, &weights)?;
            let next = if next.normal.dot(&plane.normal) < 0.0 {
                Plane {
                    normal: -next.normal,
                    offset: -next.offset,
                    rms: next.rms,
                }
            } else {
                next
            };
            let moved = (next.normal - plane.normal).norm() + (next.offset - plane.offset).abs();
            plane = next;
            if !c.is_finite() || moved < 1e-12 * (1.0 + plane.offset.abs()) {
                break;
            }
        }
        Some(plane)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ransac, RansacOptions};
    use rand::{Rng, SeedableRng};

    #[test]
    fn a_plane_among_outliers_is_found_and_refined() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let n = Vector3::new(0.2, -0.9, 0.4).normalize();
        let d = 1.7;
        let u = n.cross(&Vector3::x()).normalize();
        let v = n.cross(&u);
        let mut pts = Vec::new();
        for _ in 0..600 {
            let noise = 0.01 * (rng.random::<f64>() - 0.5) * 2.0;
            pts.push(
                n * (d + noise) + u * rng.random_range(-2.0..2.0) + v * rng.random_range(-2.0..2.0),
            );
        }
        for _ in 0..900 {
            pts.push(Vector3::new(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            ));
        }
        let est = PlaneEstimator::new(&pts);
        let r = ransac(
            &est,
            &RansacOptions {
                threshold: 0.02,
                ..Default::default()
            },
        )
        .unwrap();
        let sign = r.model.normal.dot(&n).signum();
        let angle = (r.model.normal * sign).dot(&n).clamp(-1.0, 1.0).acos();
        assert!(angle.to_degrees() < 0.2, "{} deg", angle.to_degrees());
        assert!(
            (r.model.offset * sign - d).abs() < 2e-3,
            "{}",
            r.model.offset
        );
        // Every plane point is found; the outliers within the slab come on top
        // (about 900 * 0.04 / 6 of them).
        assert!(r.inliers[..600].iter().all(|&b| b));
        assert!(r.num_inliers < 600 + 20, "{}", r.num_inliers);
        // Collinear samples give no model.
        let line = [Vector3::zeros(), Vector3::x(), Vector3::x() * 2.0];
        assert!(plane_through(&line[0], &line[1], &line[2]).is_none());
    }
}
