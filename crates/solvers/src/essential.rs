//! The essential matrix: the 5-point solver (Stewénius, Engels & Nistér,
//! "Recent developments on direct relative orientation", ISPRS 2006 — Gröbner
//! basis / action matrix form of Nistér's constraints), its decomposition into
//! the four `(R, t)` candidates (H&Z result 9.19) and the cheirality test.

use crate::fundamental::epipolar_row;
use crate::linalg::{all_finite2, null_space9};
use nalgebra::{Matrix3, SMatrix, SVector, Vector2, Vector3};
use parallax_geometry::{skew, Rigid3};

/// A relative pose `X2 = R X1 + t` with `|t| = 1` (or 0 for a pure rotation).
pub type RelativePose = Rigid3;

/// `E = [t]x R` of a relative pose.
pub fn essential_from_pose(pose: &RelativePose) -> Matrix3<f64> {
    skew(&pose.translation) * pose.rotation_matrix()
}

// Monomials in (x, y, z): degree 3 first, then the 10 of degree <= 2 (the quotient basis).
const E1: [(u8, u8, u8); 4] = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, 0)];
const E2: [(u8, u8, u8); 10] = [
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
];
const E3: [(u8, u8, u8); 20] = [
    (3, 0, 0),
    (2, 1, 0),
    (2, 0, 1),
    (1, 2, 0),
    (1, 1, 1),
    (1, 0, 2),
    (0, 3, 0),
    (0, 2, 1),
    (0, 1, 2),
    (0, 0, 3),
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
];

const fn find(table: &[(u8, u8, u8)], e: (u8, u8, u8)) -> usize {
    let mut i = 0;
    while i < table.len() {
        if table[i].0 == e.0 && table[i].1 == e.1 && table[i].2 == e.2 {
            return i;
        }
        i += 1;
    }
    panic!("monomial not found");
}

const fn product_table<const A: usize, const B: usize>(
    a: &[(u8, u8, u8); A],
    b: &[(u8, u8, u8); B],
    out: &[(u8, u8, u8)],
) -> [[usize; B]; A] {
    let mut t = [[0usize; B]; A];
    let mut i = 0;
    while i < A {
        let mut j = 0;
        while j < B {
            t[i][j] = find(out, (a[i].0 + b[j].0, a[i].1 + b[j].1, a[i].2 + b[j].2));
            j += 1;
        }
        i += 1;
    }
    t
}

const MUL11: [[usize; 4]; 4] = product_table(&E1, &E1, &E2);
const MUL21: [[usize; 4]; 10] = product_table(&E2, &E1, &E3);

type P1 = [f64; 4];
type P2 = [f64; 10];
type P3 = [f64; 20];

#[inline]
fn mul11(a: &P1, b: &P1) -> P2 {
    let mut r = [0.0; 10];
    for i in 0..4 {
        for j in 0..4 {
            r[MUL11[i][j]] += a[i] * b[j];
        }
    }
    r
}

#[inline]
fn mul21(a: &P2, b: &P1) -> P3 {
    let mut r = [0.0; 20];
    for i in 0..10 {
        for j in 0..4 {
            r[MUL21[i][j]] += a[i] * b[j];
        }
    }
    r
}

/// The 5-point relative pose problem: up to 10 essential matrices with
/// `x2^T E x1 = 0` for five correspondences of normalised image points.
/// Each E is returned with unit Frobenius norm.
pub fn essential_five_point(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Vec<Matrix3<f64>> {
    if x1.len() != 5 || x2.len() != 5 || !all_finite2(x1) || !all_finite2(x2) {
        return vec![];
    }
    // Null space of the 5x9 constraint matrix.
    let rows: [SVector<f64, 9>; 5] = std::array::from_fn(|i| epipolar_row(&x1[i], &x2[i]));
    let (q, cond) = null_space9(&rows);
    if cond < 1e-10 {
        return vec![]; // the five points do not give five independent constraints
    }
    // E = x X + y Y + z Z + W, each entry a linear polynomial.
    let mut e: [[P1; 3]; 3] = [[[0.0; 4]; 3]; 3];
    for r in 0..3 {
        for c in 0..3 {
            for k in 0..4 {
                e[r][c][k] = q[(3 * r + c, 5 + k)];
            }
        }
    }
    let mut a = SMatrix::<f64, 10, 20>::zeros();
    // det(E) = 0
    let cof = |r1: usize, r2: usize, c1: usize, c2: usize| {
        let mut p = mul11(&e[r1][c1], &e[r2][c2]);
        let q = mul11(&e[r1][c2], &e[r2][c1]);
        for k in 0..10 {
            p[k] -= q[k];
        }
        p
    };
    let d0 = mul21(&cof(1, 2, 1, 2), &e[0][0]);
    let d1 = mul21(&cof(1, 2, 0, 2), &e[0][1]);
    let d2 = mul21(&cof(1, 2, 0, 1), &e[0][2]);
    for k in 0..20 {
        a[(0, k)] = d0[k] - d1[k] + d2[k];
    }
    // 2 E E^T E - tr(E E^T) E = 0
    let mut eet = [[[0.0; 10]; 3]; 3];
    for i in 0..3 {
        for j in i..3 {
            let mut s = [0.0; 10];
            for k in 0..3 {
                let p = mul11(&e[i][k], &e[j][k]);
                for m in 0..10 {
                    s[m] += p[m];
                }
            }
            eet[i][j] = s;
            eet[j][i] = s;
        }
    }
    let mut tr = [0.0; 10];
    for i in 0..3 {
        for m in 0..10 {
            tr[m] += eet[i][i][m];
        }
    }
    for i in 0..3 {
        for j in 0..3 {
            let mut row = mul21(&tr, &e[i][j]);
            for v in row.iter_mut() {
                *v *= -0.5;
            }
            for k in 0..3 {
                let p = mul21(&eet[i][k], &e[k][j]);
                for m in 0..20 {
                    row[m] += p[m];
                }
            }
            for m in 0..20 {
                a[(1 + 3 * i + j, m)] = row[m];
            }
        }
    }
    // Gauss-Jordan on the cubic monomials: cubic_i = -G_i . basis.
    let c = a.fixed_view::<10, 10>(0, 0).into_owned();
    let b = a.fixed_view::<10, 10>(0, 10).into_owned();
    let lu = c.lu();
    let Some(g) = lu.solve(&b) else { return vec![] };
    // Action matrix of multiplication by x on the basis [x^2, xy, xz, y^2, yz, z^2, x, y, z, 1].
    let mut m = SMatrix::<f64, 10, 10>::zeros();
    for r in 0..6 {
        for k in 0..10 {
            m[(r, k)] = -g[(r, k)];
        }
    }
    m[(6, 0)] = 1.0;
    m[(7, 1)] = 1.0;
    m[(8, 2)] = 1.0;
    m[(9, 6)] = 1.0;
    // None for a non-finite action matrix too.
    let Some(eigenvalues) = crate::linalg::complex_eigenvalues(&m) else {
        return vec![];
    };
    let scale = m.norm();
    let mut out = Vec::with_capacity(10);
    for lambda in eigenvalues.iter() {
        if lambda.im.abs() > 1e-8 * (1.0 + lambda.re.abs()) {
            continue;
        }
        let Some(v) = eigenvector_by_inverse_iteration(&m, lambda.re, scale) else {
            continue;
        };
        if v[9].abs() < 1e-12 * v.norm() {
            continue;
        }
        let (x, y, z) = (v[6] / v[9], v[7] / v[9], v[8] / v[9]);
        let mut emat = Matrix3::zeros();
        for r in 0..3 {
            for cc in 0..3 {
                let p = &e[r][cc];
                emat[(r, cc)] = x * p[0] + y * p[1] + z * p[2] + p[3];
            }
        }
        if let Some(e) = polish_essential(&emat, x1, x2) {
            out.push(e);
        }
    }
    out
}

/// Newton's method on the five epipolar equations over the 5-dof manifold of
/// essential matrices (`R <- R exp(w)`, `t` on the unit sphere): removes the
/// round-off of the eigen decomposition. Returns E with unit Frobenius norm.
fn polish_essential(
    e: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
) -> Option<Matrix3<f64>> {
    let n = e.norm();
    if !(n.is_finite() && n > 0.0) {
        return None;
    }
    let e0 = e / n;
    let Some(cands) = decompose_essential(&e0) else {
        return Some(e0);
    };
    let mut r = cands[0].rotation_matrix();
    let mut t = cands[0].translation;
    for _ in 0..4 {
        let (b1, b2) = crate::linalg::tangent_basis(&t);
        let mut jac = nalgebra::Matrix5::<f64>::zeros();
        let mut res = nalgebra::Vector5::<f64>::zeros();
        for i in 0..5 {
            let p = Vector3::new(x1[i].x, x1[i].y, 1.0);
            let q = Vector3::new(x2[i].x, x2[i].y, 1.0);
            let rp = r * p;
            res[i] = q.dot(&t.cross(&rp));
            let w = r.transpose() * q.cross(&t);
            let gr = p.cross(&w);
            let gt = rp.cross(&q);
            jac[(i, 0)] = gr.x;
            jac[(i, 1)] = gr.y;
            jac[(i, 2)] = gr.z;
            jac[(i, 3)] = gt.dot(&b1);
            jac[(i, 4)] = gt.dot(&b2);
        }
        if res.amax() < 1e-16 {
            break;
        }
        let Some(step) = jac.lu().solve(&res) else {
            break;
        };
        if !step.iter().all(|v| v.is_finite()) || step.norm() > 0.1 {
            break;
        }
        r *= parallax_geometry::exp_so3(&Vector3::new(-step[0], -step[1], -step[2]));
        t = (t - b1 * step[3] - b2 * step[4]).normalize();
    }
    let e = skew(&t) * r;
    let n = e.norm();
    // Keep the sign of the unpolished solution.
    let e = if (e / n - e0).norm() > (e / n + e0).norm() {
        -e / n
    } else {
        e / n
    };
    Some(e)
}

fn eigenvector_by_inverse_iteration(
    m: &SMatrix<f64, 10, 10>,
    lambda: f64,
    scale: f64,
) -> Option<SVector<f64, 10>> {
    let shift = lambda + 1e-11 * (scale + lambda.abs());
    let a = m - SMatrix::<f64, 10, 10>::identity() * shift;
    let lu = a.lu();
    let mut v = SVector::<f64, 10>::from_element(1.0);
    v[3] = 0.7;
    v[7] = -0.3;
    for _ in 0..3 {
        let w = lu.solve(&v)?;
        let n = w.norm();
        if !n.is_finite() || n == 0.0 {
            return None;
        }
        v = w / n;
    }
    Some(v)
}

/// The four `(R, t)` candidates of an essential matrix (H&Z result 9.19), `|t| = 1`.
pub fn decompose_essential(e: &Matrix3<f64>) -> Option<[RelativePose; 4]> {
    let svd = crate::linalg::svd3(e, true, true)?;
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if vt.determinant() < 0.0 {
        vt = -vt;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * vt;
    let r2 = u * w.transpose() * vt;
    let t: Vector3<f64> = u.column(2).into_owned();
    Some([
        Rigid3::from_rt(&r1, &t),
        Rigid3::from_rt(&r1, &-t),
        Rigid3::from_rt(&r2, &t),
        Rigid3::from_rt(&r2, &-t),
    ])
}

/// Depths `(z1, z2)` of the point closest to both rays of a correspondence under `pose`,
/// or `None` when the rays are parallel.
#[inline]
pub fn point_in_front(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> Option<(f64, f64)> {
    // lambda2 b2 = lambda1 R b1 + t
    let a = r * Vector3::new(x1.x, x1.y, 1.0);
    let b = Vector3::new(x2.x, x2.y, 1.0);
    let (aa, ab, bb) = (a.dot(&a), a.dot(&b), b.dot(&b));
    let det = aa * bb - ab * ab;
    if det <= 1e-14 * aa * bb {
        return None;
    }
    let (at, bt) = (a.dot(t), b.dot(t));
    let l1 = (-at * bb + ab * bt) / det;
    let l2 = (aa * bt - ab * at) / det;
    Some((l1, l2))
}

/// The relative pose of an essential matrix whose triangulated correspondences
/// lie in front of both cameras most often (the cheirality test), with that count.
pub fn pose_from_essential(
    e: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
) -> Option<(RelativePose, usize)> {
    let cands = decompose_essential(e)?;
    let mut best: Option<(RelativePose, usize)> = None;
    for cand in cands {
        let r = cand.rotation_matrix();
        let count = x1
            .iter()
            .zip(x2)
            .filter(|(p, q)| matches!(point_in_front(&r, &cand.translation, p, q), Some((a, b)) if a > 0.0 && b > 0.0))
            .count();
        if best.as_ref().is_none_or(|b| count > b.1) {
            best = Some((cand, count));
        }
    }
    best
}
