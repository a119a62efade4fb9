//! Total-least-squares fitting of lines and planes: the principal axes of the
//! centred scatter matrix (orthogonal regression, H&Z §A5.5).

use crate::linalg::sorted_symmetric_eigen;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// A 2D line through `point` along the unit `direction`; `rms` is the RMS orthogonal distance.
#[derive(Clone, Copy, Debug)]
pub struct Line2 {
    pub point: Vector2<f64>,
    pub direction: Vector2<f64>,
    pub rms: f64,
}

/// A 3D line through `point` along the unit `direction`.
#[derive(Clone, Copy, Debug)]
pub struct Line3 {
    pub point: Vector3<f64>,
    pub direction: Vector3<f64>,
    pub rms: f64,
}

/// A plane `normal . x = offset` with a unit normal.
#[derive(Clone, Copy, Debug)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
    pub rms: f64,
}

impl Plane {
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(p) - self.offset
    }
}

/// TLS line through 2 or more distinct 2D points.
pub fn fit_line_2d(points: &[Vector2<f64>]) -> Option<Line2> {
    if points.len() < 2 {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mut s = Matrix2::zeros();
    for p in points {
        let d = p - c;
        s += d * d.transpose();
    }
    let (v, l) = sorted_symmetric_eigen(&s)?;
    if !(l[1] > 0.0 && l[1].is_finite()) {
        return None;
    }
    let direction: Vector2<f64> = v.column(1).into_owned();
    let normal = Vector2::new(-direction.y, direction.x);
    let rms = (points
        .iter()
        .map(|p| (p - c).dot(&normal).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Some(Line2 {
        point: c,
        direction,
        rms,
    })
}

/// TLS line through 2 or more distinct 3D points.
pub fn fit_line_3d(points: &[Vector3<f64>]) -> Option<Line3> {
    let (c, v, l, n) = scatter(points, 2)?;
    if l[2].partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
        return None;
    }
    let direction: Vector3<f64> = v.column(2).into_owned();
    let rms = (points
        .iter()
        .map(|p| (p - c).cross(&direction).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    Some(Line3 {
        point: c,
        direction,
        rms,
    })
}

/// TLS plane through 3 or more non-collinear points.
pub fn fit_plane(points: &[Vector3<f64>]) -> Option<Plane> {
    let (c, v, l, n) = scatter(points, 3)?;
    if l[1] <= 1e-12 * l[2] {
        return None; // collinear
    }
    let normal: Vector3<f64> = v.column(0).into_owned();
    let rms = (points
        .iter()
        .map(|p| (p - c).dot(&normal).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Some(Plane {
        normal,
        offset: normal.dot(&c),
        rms,
    })
}

/// Weighted TLS plane: the plane minimising `Σ w_i d_i²` (weights `>= 0`, at least
/// three non-collinear points of positive weight); `rms` is the weighted RMS
/// distance. The step of iteratively reweighted robust plane fits.
pub fn fit_plane_weighted(points: &[Vector3<f64>], weights: &[f64]) -> Option<Plane> {
    if points.len() != weights.len()
        || points.len() < 3
        || weights.iter().any(|w| !(w.is_finite() && *w >= 0.0))
        || points.iter().any(|p| !p.iter().all(|v| v.is_finite()))
    {
        return None;
    }
    let sw: f64 = weights.iter().sum();
    if sw <= 0.0 {
        return None;
    }
    let c = points
        .iter()
        .zip(weights)
        .fold(Vector3::zeros(), |a, (p, w)| a + p * *w)
        / sw;
    let mut s = Matrix3::zeros();
    for (p, w) in points.iter().zip(weights) {
        let d = p - c;
        s += d * d.transpose() * *w;
    }
    let (v, l) = sorted_symmetric_eigen(&s)?;
    if l[1] <= 1e-12 * l[2] {
        return None; // the weighted points are collinear
    }
    let normal: Vector3<f64> = v.column(0).into_owned();
    let rms = (points
        .iter()
        .zip(weights)
        .map(|(p, w)| w * (p - c).dot(&normal).powi(2))
        .sum::<f64>()
        / sw)
        .sqrt();
    Some(Plane {
        normal,
        offset: normal.dot(&c),
        rms,
    })
}

type Scatter = (Vector3<f64>, Matrix3<f64>, Vector3<f64>, f64);

fn scatter(points: &[Vector3<f64>], min: usize) -> Option<Scatter> {
    if points.len() < min || points.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let mut s = Matrix3::zeros();
    for p in points {
        let d = p - c;
        s += d * d.transpose();
    }
    let (v, l) = sorted_symmetric_eigen(&s)?;
    Some((c, v, l, n))
}
