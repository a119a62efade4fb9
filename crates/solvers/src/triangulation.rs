//! Triangulation: linear N-view DLT (H&Z §12.2), the midpoint method, the
//! triangulation angle, and 3D lines from the planes that image lines back-project
//! to.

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

/// The 3D line in which planes `π_i` (homogeneous, `π · (X, 1) = 0`) meet: the
/// two-dimensional null space of the stacked planes, by the eigenvectors of `Σ π
/// πᵀ` (H&Z §8.2.1: an image line `l` back-projects to the plane `Pᵀ l`).
/// Two planes give their intersection, more the least-squares line; each plane
/// weighs by its norm. `rms` is the planes' RMS algebraic residual. `None` where
/// the planes are (nearly) one, or the line lies at infinity.
pub fn triangulate_line(planes: &[Vector4<f64>]) -> Option<crate::Line3> {
    if planes.len() < 2 || planes.iter().any(|p| !p.iter().all(|v| v.is_finite())) {
        return None;
    }
    let mut a = SMatrix::<f64, 4, 4>::zeros();
    for p in planes {
        a.syger(1.0, p, p, 1.0);
    }
    a.fill_upper_triangle_with_lower_triangle();
    let (vecs, vals) = sorted_symmetric_eigen(&a)?;
    if vals[2] <= 1e-12 * vals[3] {
        return None; // the planes do not meet in one line
    }
    let (x0, x1): (Vector4<f64>, Vector4<f64>) =
        (vecs.column(0).into_owned(), vecs.column(1).into_owned());
    // The point at infinity of the line, and its finite point of the two.
    let d = (x0 * x1.w - x1 * x0.w).xyz();
    let far = if x0.w.abs() >= x1.w.abs() { x0 } else { x1 };
    let scale = far.xyz().norm().max(far.w.abs());
    if d.norm() <= 1e-12 || far.w.abs() <= 1e-12 * scale {
        return None;
    }
    let point = far.xyz() / far.w;
    let direction = d.normalize();
    let rms = ((vals[0].max(0.0) + vals[1].max(0.0)) / planes.len() as f64).sqrt();
    point.iter().all(|v| v.is_finite()).then_some(crate::Line3 {
        point,
        direction,
        rms,
    })
}

/// The 3D line seen as image segments `[a, b]` through cameras `P_i` (two or
/// more views), linearly: [`triangulate_line`] on the back-projected planes, each
/// scaled so that its residual is an image distance at the segment's middle (two
/// rounds, the depths from the previous line), where the plain planes weigh views
/// by depth. The start of the maximum-likelihood line
/// (`parallax_robust::line::refine_line_to_segments`). `rms` is the planes'
/// algebraic residual. Units of the `P_i` (pixels with `P = K [R | t]`).
pub fn triangulate_line_from_segments(
    projections: &[Matrix3x4<f64>],
    segments: &[[Vector2<f64>; 2]],
) -> Option<crate::Line3> {
    if projections.len() < 2 || projections.len() != segments.len() {
        return None;
    }
    let mut planes = Vec::with_capacity(segments.len());
    let mut rays = Vec::with_capacity(segments.len());
    for (p, [a, b]) in projections.iter().zip(segments) {
        let l = Vector3::new(a.x, a.y, 1.0).cross(&Vector3::new(b.x, b.y, 1.0));
        let n = l.xy().norm();
        if n <= 0.0 || !n.is_finite() {
            return None;
        }
        planes.push(p.transpose() * (l / n));
        // The ray through the segment's middle: from the centre, along M^-1 m.
        let m = p.fixed_view::<3, 3>(0, 0).into_owned();
        let inv = m.try_inverse()?;
        let centre = -(inv * p.column(3));
        let mid = (a + b) / 2.0;
        rays.push((
            centre,
            inv * Vector3::new(mid.x, mid.y, 1.0),
            p.row(2).into_owned(),
        ));
    }
    let mut line = triangulate_line(&planes)?;
    for _ in 0..2 {
        let weighted: Vec<Vector4<f64>> = planes
            .iter()
            .zip(&rays)
            .map(|(pl, (c, d, row3))| {
                // The line's point nearest the ray, and its depth in the view.
                let s = closest_points(&line.point, &line.direction, c, d).map_or(0.0, |st| st.0);
                let x = line.point + line.direction * s;
                let depth = row3.dot(&x.push(1.0).transpose()).abs().max(1e-300);
                pl / depth
            })
            .collect();
        line = triangulate_line(&weighted)?;
    }
    Some(line)
}

/// The parameters `(s, u)` of the closest points `c1 + s d1` and `c2 + u d2` of
/// two lines (or rays). `None` for parallel ones.
pub fn closest_points(
    c1: &Vector3<f64>,
    d1: &Vector3<f64>,
    c2: &Vector3<f64>,
    d2: &Vector3<f64>,
) -> Option<(f64, f64)> {
    let w = c1 - c2;
    let (a, b, c) = (d1.dot(d1), d1.dot(d2), d2.dot(d2));
    let (d, e) = (d1.dot(&w), d2.dot(&w));
    let den = a * c - b * b;
    if den <= 1e-15 * a * c {
        return None;
    }
    Some(((b * e - c * d) / den, (a * e - b * d) / den))
}

/// Midpoint triangulation: the midpoint of the shortest segment between the rays
/// `c1 + s d1` and `c2 + u d2` (world frame). `None` for parallel rays.
pub fn triangulate_midpoint(
    c1: &Vector3<f64>,
    d1: &Vector3<f64>,
    c2: &Vector3<f64>,
    d2: &Vector3<f64>,
) -> Option<Vector3<f64>> {
    let (s, u) = closest_points(c1, d1, c2, d2)?;
    Some(((c1 + d1 * s) + (c2 + d2 * u)) * 0.5)
}

/// The angle (radians) at `x` between the rays to the camera centres `c1` and `c2`.
pub fn triangulation_angle(c1: &Vector3<f64>, c2: &Vector3<f64>, x: &Vector3<f64>) -> f64 {
    let (a, b) = (c1 - x, c2 - x);
    a.cross(&b).norm().atan2(a.dot(&b))
}
