//! Triangulation: linear N-view DLT (H&Z §12.2), the midpoint method, and the
//! triangulation angle.

use crate::linalg::sorted_symmetric_eigen;
use nalgebra::{Matrix3x4, SMatrix, Vector2, Vector3, Vector4};

/// Linear N-view triangulation (H&Z §12.2): the point `X` with `x_i ~ P_i X`
/// for two or more views. Points are in the units of the `P_i` (normalised
/// points with `P = [R | t]`, or pixels with `P = K [R | t]`). `None` for a
/// point at infinity or degenerate rays.
pub fn triangulate_dlt(
    projections: &[Matrix3x4<f64>],
    points: &[Vector2<f64>],
) -> Option<Vector3<f64>> {
    if projections.len() < 2 || projections.len() != points.len() {
        return None;
    }
    let mut ata = SMatrix::<f64, 4, 4>::zeros();
    for (p, x) in projections.iter().zip(points) {
        // Normalise each row pair so that every view weighs the same.
        let r3 = p.row(2).into_owned();
        let a = p.row(0) - r3 * x.x;
        let b = p.row(1) - r3 * x.y;
        let s = 1.0 / r3.norm().max(1e-300);
        let (a, b) = (a.transpose() * s, b.transpose() * s);
        ata.syger(1.0, &a, &a, 1.0);
        ata.syger(1.0, &b, &b, 1.0);
    }
    ata.fill_upper_triangle_with_lower_triangle();
    let (vecs, vals) = sorted_symmetric_eigen(&ata)?;
    if vals[1] <= 1e-14 * vals[3] {
        return None;
    }
    let h: Vector4<f64> = vecs.column(0).into_owned();
    if h.w.abs() < 1e-12 * h.xyz().norm() {
        return None;
    }
    let x = h.xyz() / h.w;
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Midpoint triangulation: the midpoint of the shortest segment between the rays
/// `c1 + s d1` and `c2 + u d2` (world frame). `None` for parallel rays.
pub fn triangulate_midpoint(
    c1: &Vector3<f64>,
    d1: &Vector3<f64>,
    c2: &Vector3<f64>,
    d2: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let w = c1 - c2;
    let (a, b, c) = (d1.dot(d1), d1.dot(d2), d2.dot(d2));
    let (d, e) = (d1.dot(&w), d2.dot(&w));
    let den = a * c - b * b;
    if den <= 1e-15 * a * c {
        return None;
    }
    let s = (b * e - c * d) / den;
    let u = (a * e - b * d) / den;
    Some(((c1 + d1 * s) + (c2 + d2 * u)) * 0.5)
}

/// The angle (radians) at `x` between the rays to the camera centres `c1` and `c2`.
pub fn triangulation_angle(c1: &Vector3<f64>, c2: &Vector3<f64>, x: &Vector3<f64>) -> f64 {
    let (a, b) = (c1 - x, c2 - x);
    a.cross(&b).norm().atan2(a.dot(&b))
}
