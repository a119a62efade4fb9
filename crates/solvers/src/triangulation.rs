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
/// more views), by maximum likelihood under isotropic noise of the end points:
/// [`triangulate_line`] on the back-projected planes, each scaled so that its
/// residual is an image distance at the segment's middle (two rounds, the depths
/// from the previous line), then Levenberg–Marquardt on the end points' distances
/// from the line's images. `rms` is the RMS of those distances. Units of the
/// `P_i` (pixels with `P = K [R | t]`).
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
                let w = line.point - c;
                let (aa, bb, cc) = (1.0, line.direction.dot(d), d.dot(d));
                let (dd, e) = (line.direction.dot(&w), d.dot(&w));
                let den = aa * cc - bb * bb;
                let s = if den.abs() > 1e-12 * cc {
                    (bb * e - cc * dd) / den
                } else {
                    0.0
                };
                let x = line.point + line.direction * s;
                let depth = row3.dot(&x.push(1.0).transpose()).abs().max(1e-300);
                pl / depth
            })
            .collect();
        line = triangulate_line(&weighted)?;
    }
    Some(refine_line(projections, segments, &line))
}

/// The distances of segments' end points from a 3D line's images (two per
/// view), the line given by two of its points; `None` where a point is at the
/// camera's centre depth.
fn endpoint_residuals(
    projections: &[Matrix3x4<f64>],
    segments: &[[Vector2<f64>; 2]],
    x1: &Vector3<f64>,
    x2: &Vector3<f64>,
    out: &mut Vec<f64>,
) -> Option<()> {
    out.clear();
    for (p, [a, b]) in projections.iter().zip(segments) {
        let l = (p * x1.push(1.0)).cross(&(p * x2.push(1.0)));
        let n = l.xy().norm();
        if n <= 0.0 || !n.is_finite() {
            return None;
        }
        let l = l / n;
        out.push(l.dot(&Vector3::new(a.x, a.y, 1.0)));
        out.push(l.dot(&Vector3::new(b.x, b.y, 1.0)));
    }
    Some(())
}

/// Levenberg–Marquardt on the end points' image distances (the maximum-likelihood
/// line under isotropic noise of the segments' end points): two points of the
/// line moved across it (four parameters), forward-difference Jacobians. Keeps
/// the start where no step lowers the cost.
fn refine_line(
    projections: &[Matrix3x4<f64>],
    segments: &[[Vector2<f64>; 2]],
    start: &crate::Line3,
) -> crate::Line3 {
    let d = start.direction;
    let (u, v) = crate::linalg::tangent_basis(&d);
    // Two points a unit of the line's own scale apart: its distance from the
    // first camera's centre.
    let scale = {
        let m = projections[0].fixed_view::<3, 3>(0, 0).into_owned();
        m.try_inverse()
            .map(|inv| (start.point + inv * projections[0].column(3)).norm())
            .unwrap_or(1.0)
            .max(1e-9)
    };
    let (mut x1, mut x2) = (start.point, start.point + d * scale);
    let step_of = |x1: &Vector3<f64>, x2: &Vector3<f64>, t: &nalgebra::Vector4<f64>| {
        (
            x1 + (u * t[0] + v * t[1]) * scale,
            x2 + (u * t[2] + v * t[3]) * scale,
        )
    };
    let (mut r, mut r2) = (Vec::new(), Vec::new());
    if endpoint_residuals(projections, segments, &x1, &x2, &mut r).is_none() {
        return *start;
    }
    let mut cost: f64 = r.iter().map(|e| e * e).sum();
    let mut lambda = 1e-3;
    let h = 1e-7;
    for _ in 0..20 {
        // Forward-difference Jacobian, 2n x 4.
        let mut jac = vec![[0.0; 4]; r.len()];
        for k in 0..4 {
            let mut t = nalgebra::Vector4::zeros();
            t[k] = h;
            let (y1, y2) = step_of(&x1, &x2, &t);
            if endpoint_residuals(projections, segments, &y1, &y2, &mut r2).is_none() {
                return *start;
            }
            for (row, (e2, e)) in jac.iter_mut().zip(r2.iter().zip(&r)) {
                row[k] = (e2 - e) / h;
            }
        }
        let mut jtj = nalgebra::Matrix4::<f64>::zeros();
        let mut jtr = nalgebra::Vector4::<f64>::zeros();
        for (row, e) in jac.iter().zip(&r) {
            let g = nalgebra::Vector4::from(*row);
            jtj += g * g.transpose();
            jtr += g * *e;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut damped = jtj;
            for k in 0..4 {
                damped[(k, k)] *= 1.0 + lambda;
                damped[(k, k)] += 1e-15;
            }
            let Some(t) = damped.cholesky().map(|c| -c.solve(&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let (y1, y2) = step_of(&x1, &x2, &t);
            if endpoint_residuals(projections, segments, &y1, &y2, &mut r2).is_some() {
                let c2: f64 = r2.iter().map(|e| e * e).sum();
                if c2 < cost {
                    (x1, x2, cost) = (y1, y2, c2);
                    std::mem::swap(&mut r, &mut r2);
                    lambda = (lambda * 0.1).max(1e-9);
                    improved = true;
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved || jtr.norm() < 1e-12 {
            break;
        }
    }
    let direction = (x2 - x1).normalize();
    crate::Line3 {
        point: x1,
        direction,
        rms: (cost / r.len().max(1) as f64).sqrt(),
    }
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
