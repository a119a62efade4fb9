//! Camera resection: P3P from three bearings (in the form of Persson & Nordberg's
//! Lambda Twist, ECCV 2018: a degenerate conic of the pencil of the three
//! distance constraints splits into two lines, followed by Gauss–Newton on the
//! depths) and the DLT from six or more points (H&Z alg. 7.1).

use crate::linalg::{nearest_rotation, normalizing_transform, sorted_symmetric_eigen};
use crate::polynomial::{solve_cubic, solve_quadratic};
use nalgebra::{Matrix3, Matrix3x4, SMatrix, SVector, Vector2, Vector3};
use parallax_geometry::Rigid3;

/// P3P: the up to four `cam_from_world` poses under which the three world points
/// lie along the three (not necessarily unit) bearings.
pub fn p3p(bearings: &[Vector3<f64>; 3], points: &[Vector3<f64>; 3]) -> Vec<Rigid3> {
    let y: [Vector3<f64>; 3] = std::array::from_fn(|i| bearings[i].normalize());
    let x = points;
    if y.iter()
        .chain(x.iter())
        .any(|v| !v.iter().all(|c| c.is_finite()))
    {
        return vec![];
    }
    let b12 = -2.0 * y[0].dot(&y[1]);
    let b13 = -2.0 * y[0].dot(&y[2]);
    let b23 = -2.0 * y[1].dot(&y[2]);
    let a12 = (x[0] - x[1]).norm_squared();
    let a13 = (x[0] - x[2]).norm_squared();
    let a23 = (x[1] - x[2]).norm_squared();
    let asum = a12 + a13 + a23;
    if a12 <= 1e-18 * asum || a13 <= 1e-18 * asum || a23 <= 1e-18 * asum {
        return vec![];
    }
    let m12 = Matrix3::new(1.0, b12 / 2.0, 0.0, b12 / 2.0, 1.0, 0.0, 0.0, 0.0, 0.0);
    let m13 = Matrix3::new(1.0, 0.0, b13 / 2.0, 0.0, 0.0, 0.0, b13 / 2.0, 0.0, 1.0);
    let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, b23 / 2.0, 0.0, b23 / 2.0, 1.0);
    let msum = m12 + m13 + m23;
    let d1 = m12 * a23 - m23 * a12;
    let d2 = m13 * a23 - m23 * a13;
    // det(d1 + g d2) as a cubic in g.
    let det_at = |g: f64| (d1 + d2 * g).determinant();
    let (p0, p1, pm1, p2) = (det_at(0.0), det_at(1.0), det_at(-1.0), det_at(2.0));
    let c2 = 0.5 * (p1 + pm1) - p0;
    let c3 = (p2 - 2.0 * p1 + p0 - 2.0 * c2) / 6.0;
    let c1 = p1 - p0 - c2 - c3;
    // Pick the root whose conic is most clearly rank 2.
    let mut best: Option<(f64, Matrix3<f64>, Vector3<f64>, f64)> = None;
    for g in solve_cubic(c3, c2, c1, p0) {
        let d0 = d1 + d2 * g;
        let eig = d0.symmetric_eigen();
        let mut idx = [0usize, 1, 2];
        idx.sort_by(|&i, &j| {
            eig.eigenvalues[j]
                .abs()
                .total_cmp(&eig.eigenvalues[i].abs())
        });
        let (l0, l1, l2) = (
            eig.eigenvalues[idx[0]],
            eig.eigenvalues[idx[1]],
            eig.eigenvalues[idx[2]],
        );
        if l0 == 0.0 {
            continue;
        }
        let quality = l2.abs() / l1.abs();
        if l0 * l1 < 0.0 && best.as_ref().is_none_or(|b| quality < b.3) {
            let e = Matrix3::from_columns(&[
                eig.eigenvectors.column(idx[0]).into_owned(),
                eig.eigenvectors.column(idx[1]).into_owned(),
                eig.eigenvectors.column(idx[2]).into_owned(),
            ]);
            best = Some((g, e, Vector3::new(l0, l1, l2), quality));
        }
    }
    let Some((g, e, sig, _)) = best else {
        return vec![];
    };
    let dq = if g.abs() < 1.0 { d2 } else { d1 };
    let s = (-sig[1] / sig[0]).sqrt();
    let (e1, e2) = (e.column(0).into_owned(), e.column(1).into_owned());
    let mut lambdas: Vec<Vector3<f64>> = Vec::with_capacity(4);
    for sign in [1.0, -1.0] {
        let n = e1 + e2 * (sign * s);
        // Orthonormal basis of the plane n . lambda = 0.
        let nn = n.normalize();
        let helper = if nn.x.abs() < 0.8 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let p = nn.cross(&helper).normalize();
        let q = nn.cross(&p);
        let (qa, qb, qc) = (p.dot(&(dq * p)), p.dot(&(dq * q)), q.dot(&(dq * q)));
        let dirs: Vec<Vector3<f64>> = if qa.abs() >= qc.abs() {
            solve_quadratic(qa, 2.0 * qb, qc)
                .into_iter()
                .map(|r| p * r + q)
                .collect()
        } else {
            solve_quadratic(qc, 2.0 * qb, qa)
                .into_iter()
                .map(|r| q * r + p)
                .collect()
        };
        for d in dirs {
            let den = d.dot(&(msum * d));
            if den <= 0.0 {
                continue;
            }
            let mut l = d * (asum / den).sqrt();
            if l.sum() < 0.0 {
                l = -l;
            }
            if l.iter().any(|&v| v <= 0.0) {
                continue;
            }
            refine_depths(&mut l, b12, b13, b23, a12, a13, a23);
            if l.iter().all(|&v| v > 0.0 && v.is_finite())
                && !lambdas
                    .iter()
                    .any(|o: &Vector3<f64>| (o - l).norm() < 1e-9 * l.norm())
            {
                lambdas.push(l);
            }
        }
    }
    let xm = Matrix3::from_columns(&[
        x[0] - x[1],
        x[0] - x[2],
        (x[0] - x[1]).cross(&(x[0] - x[2])),
    ]);
    let Some(xinv) = xm.try_inverse() else {
        return vec![];
    };
    lambdas
        .into_iter()
        .filter_map(|l| {
            let yy: [Vector3<f64>; 3] = std::array::from_fn(|i| y[i] * l[i]);
            let ym = Matrix3::from_columns(&[
                yy[0] - yy[1],
                yy[0] - yy[2],
                (yy[0] - yy[1]).cross(&(yy[0] - yy[2])),
            ]);
            let r = nearest_rotation(&(ym * xinv))?;
            let t = yy[0] - r * x[0];
            Some(Rigid3::from_rt(&r, &t))
        })
        .collect()
}

/// Gauss–Newton on the three distance equations `l_i^2 + l_j^2 + b_ij l_i l_j = a_ij`.
fn refine_depths(l: &mut Vector3<f64>, b12: f64, b13: f64, b23: f64, a12: f64, a13: f64, a23: f64) {
    for _ in 0..8 {
        let (l1, l2, l3) = (l[0], l[1], l[2]);
        let r = Vector3::new(
            l1 * l1 + l2 * l2 + b12 * l1 * l2 - a12,
            l1 * l1 + l3 * l3 + b13 * l1 * l3 - a13,
            l2 * l2 + l3 * l3 + b23 * l2 * l3 - a23,
        );
        if r.amax() < 1e-15 * (a12 + a13 + a23) {
            break;
        }
        let j = Matrix3::new(
            2.0 * l1 + b12 * l2,
            2.0 * l2 + b12 * l1,
            0.0,
            2.0 * l1 + b13 * l3,
            0.0,
            2.0 * l3 + b13 * l1,
            0.0,
            2.0 * l2 + b23 * l3,
            2.0 * l3 + b23 * l2,
        );
        let Some(step) = j.lu().solve(&r) else { break };
        *l -= step;
    }
}

/// DLT camera resection (H&Z alg. 7.1) from 6 or more world points and their
/// image points, with Hartley normalisation of both. Returns `P` (3x4, unit
/// Frobenius norm) with `x ~ P X`; `None` for degenerate (e.g. coplanar) points.
pub fn dlt_resection(points: &[Vector3<f64>], image: &[Vector2<f64>]) -> Option<Matrix3x4<f64>> {
    if points.len() < 6 || points.len() != image.len() {
        return None;
    }
    if points.iter().any(|p| !p.iter().all(|v| v.is_finite()))
        || image.iter().any(|p| !p.x.is_finite() || !p.y.is_finite())
    {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector3::zeros(), |a, p| a + p) / n;
    let md = points.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    if md <= 0.0 {
        return None;
    }
    let s3 = 3f64.sqrt() / md;
    let t2 = normalizing_transform(image)?;
    let mut ata = SMatrix::<f64, 12, 12>::zeros();
    for (p, q) in points.iter().zip(image) {
        let x = (p - c) * s3;
        let xh = [x.x, x.y, x.z, 1.0];
        let qn = t2 * q.push(1.0);
        let (u, v) = (qn.x, qn.y);
        let mut r1 = SVector::<f64, 12>::zeros();
        let mut r2 = SVector::<f64, 12>::zeros();
        for k in 0..4 {
            r1[k] = xh[k];
            r1[8 + k] = -u * xh[k];
            r2[4 + k] = xh[k];
            r2[8 + k] = -v * xh[k];
        }
        ata.syger(1.0, &r1, &r1, 1.0);
        ata.syger(1.0, &r2, &r2, 1.0);
    }
    ata.fill_upper_triangle_with_lower_triangle();
    let (vecs, vals) = sorted_symmetric_eigen(&ata)?;
    if vals[1] <= 1e-12 * vals[11] {
        return None;
    }
    let v = vecs.column(0);
    let pn = Matrix3x4::from_fn(|r, k| v[4 * r + k]);
    let mut u3 = SMatrix::<f64, 4, 4>::identity() * s3;
    u3[(3, 3)] = 1.0;
    for k in 0..3 {
        u3[(k, 3)] = -s3 * c[k];
    }
    let p = t2.try_inverse()? * pn * u3;
    let nrm = p.norm();
    (nrm > 0.0 && nrm.is_finite()).then(|| p / nrm)
}

/// The `cam_from_world` pose of a projection matrix `P ~ K [R | t]` with known `K`.
pub fn pose_from_projection(p: &Matrix3x4<f64>, k: &Matrix3<f64>) -> Option<Rigid3> {
    let mut m = k.try_inverse()? * p;
    let a = m.fixed_view::<3, 3>(0, 0).into_owned();
    if a.determinant() < 0.0 {
        m = -m;
    }
    let a = m.fixed_view::<3, 3>(0, 0).into_owned();
    let scale = crate::linalg::svd3(&a, false, false)?.singular_values.sum() / 3.0;
    if !(scale > 0.0 && scale.is_finite()) {
        return None;
    }
    let r = nearest_rotation(&a)?;
    let t: Vector3<f64> = m.column(3) / scale;
    Some(Rigid3::from_rt(&r, &t))
}

/// Calibrated DLT pose from 6 or more world points and normalised image points.
pub fn pnp_dlt(points: &[Vector3<f64>], normalized: &[Vector2<f64>]) -> Option<Rigid3> {
    let p = dlt_resection(points, normalized)?;
    pose_from_projection(&p, &Matrix3::identity())
}
