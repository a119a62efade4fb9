//! The fundamental matrix: normalised 8-point and 7-point algorithms
//! (Hartley & Zisserman, alg. 11.1 and §11.1.2), and the Sampson error.

use crate::linalg::{
    all_finite2, normalizing_transform, null_space9, sorted_symmetric_eigen, transform2,
};
use crate::polynomial::solve_cubic;
use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3};

/// The epipolar constraint `x2^T F x1 = 0` as a row acting on row-major F.
#[inline]
pub(crate) fn epipolar_row(p: &Vector2<f64>, q: &Vector2<f64>) -> SVector<f64, 9> {
    SVector::<f64, 9>::from([
        q.x * p.x,
        q.x * p.y,
        q.x,
        q.y * p.x,
        q.y * p.y,
        q.y,
        p.x,
        p.y,
        1.0,
    ])
}

/// Accumulates `A^T A` of the epipolar constraints (row-major F).
fn epipolar_normal_matrix(
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    t1: &Matrix3<f64>,
    t2: &Matrix3<f64>,
) -> SMatrix<f64, 9, 9> {
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (a, b) in x1.iter().zip(x2) {
        let row = epipolar_row(&transform2(t1, a), &transform2(t2, b));
        ata.syger(1.0, &row, &row, 1.0);
    }
    ata.fill_upper_triangle_with_lower_triangle();
    ata
}

/// Normalised constraint rows for a minimal problem.
fn epipolar_rows<const N: usize>(
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    t1: &Matrix3<f64>,
    t2: &Matrix3<f64>,
) -> [SVector<f64, 9>; N] {
    std::array::from_fn(|i| epipolar_row(&transform2(t1, &x1[i]), &transform2(t2, &x2[i])))
}

fn mat_from_vec(v: &SVector<f64, 9>) -> Matrix3<f64> {
    Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8])
}

fn unit_frobenius(m: Matrix3<f64>) -> Matrix3<f64> {
    let n = m.norm();
    let m = m / n;
    // Fix the sign so that results are comparable: largest |entry| positive.
    let imax = m.iamax_full();
    if m[imax] < 0.0 {
        -m
    } else {
        m
    }
}

/// Normalised 8-point algorithm with rank-2 enforcement (H&Z alg. 11.1), from
/// 8 or more correspondences in pixels. Returns F with unit Frobenius norm.
pub fn fundamental_eight_point(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Option<Matrix3<f64>> {
    if x1.len() < 8 || x1.len() != x2.len() || !all_finite2(x1) || !all_finite2(x2) {
        return None;
    }
    let t1 = normalizing_transform(x1)?;
    let t2 = normalizing_transform(x2)?;
    let f = if x1.len() == 8 {
        let (q, cond) = null_space9(&epipolar_rows::<8>(x1, x2, &t1, &t2));
        if cond < 1e-10 {
            return None; // the points do not determine F
        }
        mat_from_vec(&q.column(8).into_owned())
    } else {
        let ata = epipolar_normal_matrix(x1, x2, &t1, &t2);
        let (vecs, vals) = sorted_symmetric_eigen(&ata)?;
        // A second (near-)zero eigenvalue means the points do not determine F.
        if vals[1] <= 1e-12 * vals[8] {
            return None;
        }
        mat_from_vec(&vecs.column(0).into_owned())
    };
    let svd = crate::linalg::svd3(&f, true, true)?;
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    s[2] = 0.0;
    let f = u * Matrix3::from_diagonal(&s) * vt;
    let f = t2.transpose() * f * t1;
    f.iter().all(|v| v.is_finite()).then(|| unit_frobenius(f))
}

/// 7-point algorithm (H&Z §11.1.2): the one or three real solutions of
/// `det(a F1 + (1 - a) F2) = 0` on the 2D null space, from exactly 7 correspondences.
pub fn fundamental_seven_point(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Vec<Matrix3<f64>> {
    if x1.len() != 7 || x2.len() != 7 || !all_finite2(x1) || !all_finite2(x2) {
        return vec![];
    }
    let (Some(t1), Some(t2)) = (normalizing_transform(x1), normalizing_transform(x2)) else {
        return vec![];
    };
    let (q, cond) = null_space9(&epipolar_rows::<7>(x1, x2, &t1, &t2));
    if cond < 1e-10 {
        return vec![];
    }
    let f1 = mat_from_vec(&q.column(7).into_owned());
    let f2 = mat_from_vec(&q.column(8).into_owned());
    // det(f2 + a (f1 - f2)) as a cubic in a, from four samples.
    let d = f1 - f2;
    let det_at = |a: f64| (f2 + d * a).determinant();
    let (p0, p1, pm1, p2) = (det_at(0.0), det_at(1.0), det_at(-1.0), det_at(2.0));
    let c0 = p0;
    let c2 = 0.5 * (p1 + pm1) - p0;
    let c3 = (p2 - 2.0 * p1 + p0 - 2.0 * c2) / 6.0;
    let c1 = p1 - c0 - c2 - c3;
    solve_cubic(c3, c2, c1, c0)
        .into_iter()
        .map(|mut a| {
            // Newton on the determinant itself: d det(M)/da = tr(adj(M) D).
            for _ in 0..2 {
                let m = f2 + d * a;
                let Some(inv) = m.try_inverse() else { break };
                let det = m.determinant();
                let deriv = det * (inv * d).trace();
                if deriv.abs() > 1e-300 {
                    a -= det / deriv;
                }
            }
            a
        })
        .filter_map(|a| {
            let f = t2.transpose() * (f2 + d * a) * t1;
            f.iter().all(|v| v.is_finite()).then(|| unit_frobenius(f))
        })
        .collect()
}

/// Squared Sampson distance of a correspondence to `x2^T F x1 = 0` (H&Z eq. 11.9),
/// in the units of the points (pixels for F, normalised units for E).
#[inline]
pub fn sampson_error_sq(f: &Matrix3<f64>, x1: &Vector2<f64>, x2: &Vector2<f64>) -> f64 {
    let p = Vector3::new(x1.x, x1.y, 1.0);
    let q = Vector3::new(x2.x, x2.y, 1.0);
    let fp = f * p;
    let ftq = f.tr_mul(&q);
    let c = q.dot(&fp);
    let den = fp.x * fp.x + fp.y * fp.y + ftq.x * ftq.x + ftq.y * ftq.y;
    if den <= 0.0 {
        return if c == 0.0 { 0.0 } else { f64::INFINITY };
    }
    c * c / den
}
