//! RANSAC estimators and their maximum-likelihood refinements:
//! relative pose from the essential matrix and the fundamental matrix by Sampson
//! error, homographies by symmetric transfer error, absolute pose by
//! reprojection error — each refined by Levenberg–Marquardt on the inliers.

use crate::lm::{levenberg_marquardt, LeastSquares, LmOptions};
use crate::{Estimator, RefineOptions};
use nalgebra::{Matrix2x3, Matrix3, SMatrix, SVector, Vector2, Vector3};
use parallax_geometry::{exp_so3, skew, Camera, Rigid3};
use parallax_solvers as solvers;
use solvers::RelativePose;

/// The IRLS weight of the Cauchy loss `rho(s) = c^2 ln(1 + s / c^2)` of a
/// squared residual `s`, its derivative `1 / (1 + s / c^2)`; 1 for `c = inf`
/// (plain least squares).
#[inline]
fn cauchy_weight(s: f64, c: f64) -> f64 {
    if !c.is_finite() {
        1.0
    } else {
        1.0 / (1.0 + s / (c * c))
    }
}

/// The Cauchy loss summed over squared residuals, `sum c^2 ln(1 + s_i / c^2)`
/// (plain `sum s_i` for `c = inf`), with one logarithm per block of terms: `sum
/// ln(1 + u_i) = ln prod (1 + u_i)`, the product moved into the sum before it can
/// overflow. A term with `u < 2^-10` is summed by five terms of the series of
/// `ln_1p` instead (exact to rounding there, where `1 + u` would drop digits of
/// `u`). Refinement costs take a logarithm per residual otherwise, a tenth of a
/// homography's time.
#[derive(Clone, Copy)]
struct CauchySum {
    c2: f64,
    plain: bool,
    sum: f64,
    product: f64,
}

impl CauchySum {
    fn new(c: f64) -> Self {
        Self {
            c2: c * c,
            plain: !c.is_finite(),
            sum: 0.0,
            product: 1.0,
        }
    }

    #[inline]
    fn add(&mut self, s: f64) {
        if self.plain {
            self.sum += s;
            return;
        }
        let u = s / self.c2;
        if u < 1.0 / 1024.0 {
            self.sum += u * (1.0 + u * (-0.5 + u * (1.0 / 3.0 + u * (-0.25 + u * 0.2))));
            return;
        }
        let f = 1.0 + u;
        if f > 1e150 {
            self.sum += u.ln_1p();
            return;
        }
        if self.product > 1e150 {
            self.sum += self.product.ln();
            self.product = 1.0;
        }
        self.product *= f;
    }

    fn total(&self) -> f64 {
        if self.plain {
            self.sum
        } else {
            self.c2 * (self.sum + self.product.ln())
        }
    }
}

fn lm_options(opt: &RefineOptions) -> LmOptions {
    LmOptions {
        max_iterations: opt.max_iterations,
        function_tolerance: 1e-10,
        ..Default::default()
    }
}

/// Correspondences as four coordinate arrays `x1.x, x1.y, x2.x, x2.y`, for
/// scoring blocks of them in straight-line code the compiler vectorises.
struct Columns([Vec<f64>; 4]);

impl Columns {
    fn new(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Self {
        Self([
            x1.iter().map(|p| p.x).collect(),
            x1.iter().map(|p| p.y).collect(),
            x2.iter().map(|p| p.x).collect(),
            x2.iter().map(|p| p.y).collect(),
        ])
    }

    /// The four arrays of the data `start..start + n`.
    #[inline]
    fn block(&self, start: usize, n: usize) -> [&[f64]; 4] {
        let [a, b, c, d] = &self.0;
        let r = start..start + n;
        [&a[r.clone()], &b[r.clone()], &c[r.clone()], &d[r]]
    }
}

/// The squared Sampson error of `x2^T M x1 = 0` over a block of correspondences,
/// without branches, into `out`: the Sampson numerator `c` and the four gradient
/// terms `g.x, g.y` (of `M x1`) and `h.x, h.y` (of `M^T x2`) go to `den`, which
/// weighs them. Below any threshold the values are [`sampson_px_sq`]'s (and
/// `solvers::sampson_error_sq`'s) to the bit, by the same operations in the same
/// order; a zero denominator gives 0 with a zero numerator, else infinity.
#[inline(always)]
fn sampson_block(
    m: &Matrix3<f64>,
    cols: &Columns,
    start: usize,
    out: &mut [f64],
    den: impl Fn(f64, f64, f64, f64) -> f64,
) {
    let [u1, v1, u2, v2] = cols.block(start, out.len());
    for k in 0..out.len() {
        let (x, y, xx, yy) = (u1[k], v1[k], u2[k], v2[k]);
        let gx = m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)];
        let gy = m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)];
        let gz = m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)];
        let hx = m[(0, 0)] * xx + m[(1, 0)] * yy + m[(2, 0)];
        let hy = m[(0, 1)] * xx + m[(1, 1)] * yy + m[(2, 1)];
        let c = xx * gx + yy * gy + gz;
        let d = den(gx, gy, hx, hy);
        let r = c * c / d;
        out[k] = if d > 0.0 {
            r
        } else if c == 0.0 {
            0.0
        } else {
            f64::INFINITY
        };
    }
}

/// Squared Sampson error in pixels of `x2^T E x1 = 0` for normalised points,
/// with `w1 = 1/f1^2` and `w2 = 1/f2^2` converting the gradients to pixels.
#[inline]
pub fn sampson_px_sq(
    e: &Matrix3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
    w1: f64,
    w2: f64,
) -> f64 {
    let p = Vector3::new(x1.x, x1.y, 1.0);
    let q = Vector3::new(x2.x, x2.y, 1.0);
    let g = e * p;
    let h = e.tr_mul(&q);
    let c = q.dot(&g);
    let den = (g.x * g.x + g.y * g.y) * w2 + (h.x * h.x + h.y * h.y) * w1;
    if den <= 0.0 {
        return if c == 0.0 { 0.0 } else { f64::INFINITY };
    }
    c * c / den
}

/// Residual and gradient w.r.t. the 9 entries (row-major) of the matrix of the
/// pixel-weighted Sampson error `C / sqrt(D)`.
#[inline]
fn sampson_residual_grad(
    e: &Matrix3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
    w1: f64,
    w2: f64,
) -> Option<(f64, [f64; 9])> {
    let p = [x1.x, x1.y, 1.0];
    let q = [x2.x, x2.y, 1.0];
    let pv = Vector3::new(p[0], p[1], p[2]);
    let qv = Vector3::new(q[0], q[1], q[2]);
    let g = e * pv;
    let h = e.tr_mul(&qv);
    let c = qv.dot(&g);
    let d = (g.x * g.x + g.y * g.y) * w2 + (h.x * h.x + h.y * h.y) * w1;
    if d <= 1e-300 {
        return None;
    }
    let sd = d.sqrt();
    let r = c / sd;
    let k = 0.5 * c / (d * sd);
    let mut grad = [0.0; 9];
    for a in 0..3 {
        for b in 0..3 {
            let mut dd = 0.0;
            if a < 2 {
                dd += 2.0 * w2 * g[a] * p[b];
            }
            if b < 2 {
                dd += 2.0 * w1 * h[b] * q[a];
            }
            grad[3 * a + b] = q[a] * p[b] / sd - k * dd;
        }
    }
    Some((r, grad))
}

fn frob_dot(a: &[f64; 9], m: &Matrix3<f64>) -> f64 {
    let mut s = 0.0;
    for r in 0..3 {
        for c in 0..3 {
            s += a[3 * r + c] * m[(r, c)];
        }
    }
    s
}

use solvers::linalg::tangent_basis;

// ---------------------------------------------------------------------------
// Essential matrix / relative pose

/// Relative pose from normalised correspondences by the 5-point solver, scored
/// and refined by the Sampson error expressed in pixels.
/// A relative pose with its essential matrix `E = [t]x R` (kept for scoring).
#[derive(Clone, Debug)]
pub struct EssentialModel {
    pub pose: RelativePose,
    pub e: Matrix3<f64>,
}

impl EssentialModel {
    pub fn new(pose: RelativePose) -> Self {
        Self {
            e: solvers::essential_from_pose(&pose),
            pose,
        }
    }
}

pub struct EssentialEstimator {
    pub x1: Vec<Vector2<f64>>,
    pub x2: Vec<Vector2<f64>>,
    w1: f64,
    w2: f64,
    columns: Columns,
}

impl EssentialEstimator {
    /// `x1`, `x2`: normalised image points; `f1`, `f2`: focal lengths (pixels)
    /// converting the threshold and residuals to pixels.
    pub fn new(x1: Vec<Vector2<f64>>, x2: Vec<Vector2<f64>>, f1: f64, f2: f64) -> Self {
        let columns = Columns::new(&x1, &x2);
        Self {
            x1,
            x2,
            w1: 1.0 / (f1 * f1),
            w2: 1.0 / (f2 * f2),
            columns,
        }
    }
}

struct RelPoseProblem<'a> {
    loss: f64,
    est: &'a EssentialEstimator,
    inliers: &'a [usize],
}

impl LeastSquares<5> for RelPoseProblem<'_> {
    type State = RelativePose;
    fn linearize(
        &self,
        s: &RelativePose,
        jtj: &mut SMatrix<f64, 5, 5>,
        jtr: &mut SVector<f64, 5>,
    ) -> f64 {
        let r = s.rotation_matrix();
        let t = s.translation;
        let e = skew(&t) * r;
        let (b1, b2) = tangent_basis(&t);
        let de: [Matrix3<f64>; 5] = [
            skew(&t) * r * skew(&Vector3::x()),
            skew(&t) * r * skew(&Vector3::y()),
            skew(&t) * r * skew(&Vector3::z()),
            skew(&b1) * r,
            skew(&b2) * r,
        ];
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            let Some((res, g)) = sampson_residual_grad(
                &e,
                &self.est.x1[i],
                &self.est.x2[i],
                self.est.w1,
                self.est.w2,
            ) else {
                continue;
            };
            let j = SVector::<f64, 5>::from_fn(|k, _| frob_dot(&g, &de[k]));
            let w = cauchy_weight(res * res, self.loss);
            jtj.syger(w, &j, &j, 1.0);
            *jtr += j * (w * res);
            cost.add(res * res);
        }
        jtj.fill_upper_triangle_with_lower_triangle();
        0.5 * cost.total()
    }
    fn cost(&self, s: &RelativePose) -> f64 {
        let e = solvers::essential_from_pose(s);
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            let (x1, x2) = (&self.est.x1[i], &self.est.x2[i]);
            cost.add(sampson_px_sq(&e, x1, x2, self.est.w1, self.est.w2));
        }
        0.5 * cost.total()
    }
    fn retract(&self, s: &RelativePose, d: &SVector<f64, 5>) -> RelativePose {
        let r = s.rotation_matrix() * exp_so3(&Vector3::new(d[0], d[1], d[2]));
        let (b1, b2) = tangent_basis(&s.translation);
        let t = (s.translation + b1 * d[3] + b2 * d[4]).normalize();
        Rigid3::from_rt(&r, &t)
    }
}

impl Estimator for EssentialEstimator {
    type Model = EssentialModel;
    fn sample_size(&self) -> usize {
        5
    }
    fn num_data(&self) -> usize {
        self.x1.len()
    }
    fn minimal_solve(&self, sample: &[usize], models: &mut Vec<EssentialModel>) {
        let a: [Vector2<f64>; 5] = std::array::from_fn(|k| self.x1[sample[k]]);
        let b: [Vector2<f64>; 5] = std::array::from_fn(|k| self.x2[sample[k]]);
        for e in solvers::essential_five_point(&a, &b) {
            // Keep the candidate pose that puts all five points in front (cheirality).
            if let Some((pose, count)) = solvers::pose_from_essential(&e, &a, &b) {
                if count == 5 {
                    models.push(EssentialModel::new(pose));
                }
            }
        }
    }
    fn residual_sq(&self, m: &EssentialModel, i: usize) -> f64 {
        sampson_px_sq(&m.e, &self.x1[i], &self.x2[i], self.w1, self.w2)
    }
    fn residuals_sq_below(&self, m: &EssentialModel, start: usize, _t2: f64, out: &mut [f64]) {
        let (w1, w2) = (self.w1, self.w2);
        sampson_block(&m.e, &self.columns, start, out, |gx, gy, hx, hy| {
            (gx * gx + gy * gy) * w2 + (hx * hx + hy * hy) * w1
        });
    }
    fn refine(
        &self,
        m: &EssentialModel,
        inliers: &[usize],
        opt: &RefineOptions,
    ) -> Option<EssentialModel> {
        if inliers.len() < 5 {
            return None;
        }
        let (s, _) = levenberg_marquardt(
            &RelPoseProblem {
                est: self,
                inliers,
                loss: opt.loss_scale,
            },
            &m.pose,
            &lm_options(opt),
        );
        Some(EssentialModel::new(s))
    }
}

// ---------------------------------------------------------------------------
// Fundamental matrix

/// Hartley normalisation of both point sets, kept for well-conditioned refinement.
struct Normalized {
    n1: Vec<Vector2<f64>>,
    n2: Vec<Vector2<f64>>,
    t1: Matrix3<f64>,
    t2: Matrix3<f64>,
}

impl Normalized {
    fn new(x1: &[Vector2<f64>], x2: &[Vector2<f64>]) -> Self {
        let t1 = solvers::linalg::normalizing_transform(x1).unwrap_or_else(Matrix3::identity);
        let t2 = solvers::linalg::normalizing_transform(x2).unwrap_or_else(Matrix3::identity);
        let n1 = x1
            .iter()
            .map(|p| solvers::linalg::transform2(&t1, p))
            .collect();
        let n2 = x2
            .iter()
            .map(|p| solvers::linalg::transform2(&t2, p))
            .collect();
        Self { n1, n2, t1, t2 }
    }
    /// Isotropic scales (normalised units per pixel).
    fn scales(&self) -> (f64, f64) {
        (self.t1[(0, 0)], self.t2[(0, 0)])
    }
}

/// Fundamental matrix from pixel correspondences by the 7-point solver, scored by
/// Sampson error and refined over the rank-2 manifold `F = U diag(1, s, 0) V^T`
/// (in Hartley-normalised coordinates, with the error still measured in pixels).
pub struct FundamentalEstimator {
    pub x1: Vec<Vector2<f64>>,
    pub x2: Vec<Vector2<f64>>,
    norm: Normalized,
    columns: Columns,
}

impl FundamentalEstimator {
    pub fn new(x1: Vec<Vector2<f64>>, x2: Vec<Vector2<f64>>) -> Self {
        let norm = Normalized::new(&x1, &x2);
        let columns = Columns::new(&x1, &x2);
        Self {
            x1,
            x2,
            norm,
            columns,
        }
    }
}

#[derive(Clone)]
struct FactorizedF {
    u: Matrix3<f64>,
    v: Matrix3<f64>,
    s: f64,
}

impl FactorizedF {
    fn from_f(f: &Matrix3<f64>) -> Option<Self> {
        let svd = parallax_solvers::linalg::svd3(f, true, true)?;
        let (mut u, vt) = (svd.u?, svd.v_t?);
        let mut v = vt.transpose();
        let sv = svd.singular_values;
        // nalgebra sorts singular values in decreasing order.
        if u.determinant() < 0.0 {
            u.column_mut(2).neg_mut();
        }
        if v.determinant() < 0.0 {
            v.column_mut(2).neg_mut();
        }
        (sv[0] > 0.0).then(|| Self {
            u,
            v,
            s: sv[1] / sv[0],
        })
    }
    fn matrix(&self) -> Matrix3<f64> {
        self.u * Matrix3::from_diagonal(&Vector3::new(1.0, self.s, 0.0)) * self.v.transpose()
    }
}

struct FProblem<'a> {
    loss: f64,
    est: &'a FundamentalEstimator,
    inliers: &'a [usize],
}

impl LeastSquares<7> for FProblem<'_> {
    type State = FactorizedF;
    fn linearize(
        &self,
        st: &FactorizedF,
        jtj: &mut SMatrix<f64, 7, 7>,
        jtr: &mut SVector<f64, 7>,
    ) -> f64 {
        let f = st.matrix();
        let sm = Matrix3::from_diagonal(&Vector3::new(1.0, st.s, 0.0));
        let vt = st.v.transpose();
        let ek = [
            skew(&Vector3::x()),
            skew(&Vector3::y()),
            skew(&Vector3::z()),
        ];
        let df: [Matrix3<f64>; 7] = [
            st.u * ek[0] * sm * vt,
            st.u * ek[1] * sm * vt,
            st.u * ek[2] * sm * vt,
            -(st.u * sm * ek[0] * vt),
            -(st.u * sm * ek[1] * vt),
            -(st.u * sm * ek[2] * vt),
            st.u * Matrix3::from_diagonal(&Vector3::new(0.0, 1.0, 0.0)) * vt,
        ];
        let (s1, s2) = self.est.norm.scales();
        let (w1, w2) = (s1 * s1, s2 * s2);
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            let Some((res, g)) =
                sampson_residual_grad(&f, &self.est.norm.n1[i], &self.est.norm.n2[i], w1, w2)
            else {
                continue;
            };
            let j = SVector::<f64, 7>::from_fn(|k, _| frob_dot(&g, &df[k]));
            let w = cauchy_weight(res * res, self.loss);
            jtj.syger(w, &j, &j, 1.0);
            *jtr += j * (w * res);
            cost.add(res * res);
        }
        jtj.fill_upper_triangle_with_lower_triangle();
        0.5 * cost.total()
    }
    fn cost(&self, st: &FactorizedF) -> f64 {
        let f = st.matrix();
        let (s1, s2) = self.est.norm.scales();
        let (w1, w2) = (s1 * s1, s2 * s2);
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            let (x1, x2) = (&self.est.norm.n1[i], &self.est.norm.n2[i]);
            cost.add(sampson_px_sq(&f, x1, x2, w1, w2));
        }
        0.5 * cost.total()
    }
    fn retract(&self, st: &FactorizedF, d: &SVector<f64, 7>) -> FactorizedF {
        FactorizedF {
            u: st.u * exp_so3(&Vector3::new(d[0], d[1], d[2])),
            v: st.v * exp_so3(&Vector3::new(d[3], d[4], d[5])),
            s: st.s + d[6],
        }
    }
}

impl Estimator for FundamentalEstimator {
    type Model = Matrix3<f64>;
    fn sample_size(&self) -> usize {
        7
    }
    fn num_data(&self) -> usize {
        self.x1.len()
    }
    fn minimal_solve(&self, sample: &[usize], models: &mut Vec<Matrix3<f64>>) {
        let a: [Vector2<f64>; 7] = std::array::from_fn(|k| self.x1[sample[k]]);
        let b: [Vector2<f64>; 7] = std::array::from_fn(|k| self.x2[sample[k]]);
        models.extend(solvers::fundamental_seven_point(&a, &b));
    }
    fn residual_sq(&self, f: &Matrix3<f64>, i: usize) -> f64 {
        solvers::sampson_error_sq(f, &self.x1[i], &self.x2[i])
    }
    fn residuals_sq_below(&self, f: &Matrix3<f64>, start: usize, _t2: f64, out: &mut [f64]) {
        sampson_block(f, &self.columns, start, out, |gx, gy, hx, hy| {
            gx * gx + gy * gy + hx * hx + hy * hy
        });
    }
    fn refine(
        &self,
        f: &Matrix3<f64>,
        inliers: &[usize],
        opt: &RefineOptions,
    ) -> Option<Matrix3<f64>> {
        if inliers.len() < 8 {
            return None;
        }
        let (t1, t2) = (&self.norm.t1, &self.norm.t2);
        let fnorm = t2.try_inverse()?.transpose() * f * t1.try_inverse()?;
        let init = FactorizedF::from_f(&fnorm)?;
        let (s, _) = levenberg_marquardt(
            &FProblem {
                est: self,
                inliers,
                loss: opt.loss_scale,
            },
            &init,
            &lm_options(opt),
        );
        let f = t2.transpose() * s.matrix() * t1;
        Some(f / f.norm())
    }
}

// ---------------------------------------------------------------------------
// Homography

/// A homography with its inverse (both needed for the symmetric transfer error).
#[derive(Clone, Debug)]
pub struct HomographyModel {
    pub h: Matrix3<f64>,
    pub h_inv: Matrix3<f64>,
}

impl HomographyModel {
    pub fn new(h: Matrix3<f64>) -> Option<Self> {
        let h = h / h.norm();
        let h_inv = h.try_inverse()?;
        h_inv
            .iter()
            .all(|v| v.is_finite())
            .then_some(Self { h, h_inv })
    }
}

/// Homography from pixel correspondences by the 4-point DLT, scored by half the
/// symmetric transfer error and refined by LM on the full symmetric transfer error
/// (in Hartley-normalised coordinates, with the error still measured in pixels).
pub struct HomographyEstimator {
    pub x1: Vec<Vector2<f64>>,
    pub x2: Vec<Vector2<f64>>,
    norm: Normalized,
    columns: Columns,
}

impl HomographyEstimator {
    pub fn new(x1: Vec<Vector2<f64>>, x2: Vec<Vector2<f64>>) -> Self {
        let norm = Normalized::new(&x1, &x2);
        let columns = Columns::new(&x1, &x2);
        Self {
            x1,
            x2,
            norm,
            columns,
        }
    }
}

struct HProblem<'a> {
    loss: f64,
    est: &'a HomographyEstimator,
    inliers: &'a [usize],
}

/// Orthonormal basis (columns) of the complement of the unit 9-vector `h` (Householder).
fn sphere_tangent9(h: &SVector<f64, 9>) -> SMatrix<f64, 9, 8> {
    let sign = if h[8] >= 0.0 { 1.0 } else { -1.0 };
    let mut w = *h;
    w[8] += sign;
    let q = SMatrix::<f64, 9, 9>::identity() - w * w.transpose() * (2.0 / w.norm_squared());
    q.fixed_view::<9, 8>(0, 0).into_owned()
}

#[inline]
fn proj_jac(p: &Vector3<f64>) -> Matrix2x3<f64> {
    let iz = 1.0 / p.z;
    Matrix2x3::new(iz, 0.0, -p.x * iz * iz, 0.0, iz, -p.y * iz * iz)
}

impl HProblem<'_> {
    /// `J^T J`, `J^T r` and, `with_cost`, the cost (else zero): see `linearize`.
    fn normal_equations(
        &self,
        st: &HomographyModel,
        jtj: &mut SMatrix<f64, 8, 8>,
        jtr: &mut SVector<f64, 8>,
        with_cost: bool,
    ) -> f64 {
        let hv = SVector::<f64, 9>::from_fn(|k, _| st.h[(k / 3, k % 3)]);
        let basis = sphere_tangent9(&hv);
        let g = st.h_inv;
        let (s1, s2) = self.est.norm.scales();
        let (inv1, inv2) = (1.0 / s1, 1.0 / s2);
        // The 9 x 9 sum over H's entries (row-major, k = 3 r + c) by its 3 x 3
        // blocks (r, t), t <= r, in the order of `PAIRS`. Every block is a sum of
        // multiples of the symmetric `a a^T` and `q q^T`, so it is symmetric too and
        // is kept by its six entries (c, d), d <= c, in the same order: the sum is a
        // 6 x 6 table, two rank-one updates per point. The gradient by rows.
        const PAIRS: [(usize, usize); 6] = [(0, 0), (1, 0), (1, 1), (2, 0), (2, 1), (2, 2)];
        // The index into `PAIRS` of (r, t) and of its transpose (t, r).
        const PAIR_OF: [[usize; 3]; 3] = [[0, 1, 3], [1, 2, 4], [3, 4, 5]];
        let mut m6 = [[0.0f64; 6]; 6];
        let mut g9 = [[0.0f64; 3]; 3];
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            let (x1, x2) = (&self.est.norm.n1[i], &self.est.norm.n2[i]);
            let a = Vector3::new(x1.x, x1.y, 1.0);
            let b = Vector3::new(x2.x, x2.y, 1.0);
            let p = st.h * a;
            let q = g * b;
            if p.z.abs() < 1e-300 || q.z.abs() < 1e-300 {
                continue;
            }
            let e1 = Vector2::new(p.x / p.z - b.x, p.y / p.z - b.y);
            let e2 = Vector2::new(q.x / q.z - a.x, q.y / q.z - a.y);
            // Image-2 errors are back in pixels through 1 / s2, image-1 errors
            // through 1 / s1.
            let jp = proj_jac(&p) * inv2;
            let jqg = proj_jac(&q) * g * (-inv1);
            let res = nalgebra::Vector4::new(e1.x * inv2, e1.y * inv2, e2.x * inv1, e2.y * inv1);
            // The loss acts on the scored residual, half the symmetric transfer error,
            // so that its scale means the same as for the threshold.
            let scored = 0.5 * res.norm_squared();
            let w = cauchy_weight(scored, self.loss);
            if with_cost {
                cost.add(scored);
            }
            // w jp^T jp and w (jq G)^T (jq G) by `PAIRS`, a a^T and q q^T by the same
            // pairs of indices, and the gradients per row of H.
            let mut pa = [0.0; 6];
            let mut pq = [0.0; 6];
            let mut aa = [0.0; 6];
            let mut qq = [0.0; 6];
            for (k, &(r, t)) in PAIRS.iter().enumerate() {
                pa[k] = w * (jp[(0, r)] * jp[(0, t)] + jp[(1, r)] * jp[(1, t)]);
                pq[k] = w * (jqg[(0, r)] * jqg[(0, t)] + jqg[(1, r)] * jqg[(1, t)]);
                aa[k] = a[r] * a[t];
                qq[k] = q[r] * q[t];
            }
            for (row, (&u, &v)) in m6.iter_mut().zip(pa.iter().zip(&pq)) {
                for (m, (&x, &y)) in row.iter_mut().zip(aa.iter().zip(&qq)) {
                    *m += u * x + v * y;
                }
            }
            for (r, row) in g9.iter_mut().enumerate() {
                let ua = w * (jp[(0, r)] * res[0] + jp[(1, r)] * res[1]);
                let uq = w * (jqg[(0, r)] * res[2] + jqg[(1, r)] * res[3]);
                for (gc, (&ac, &qc)) in row.iter_mut().zip(a.iter().zip(q.iter())) {
                    *gc += ac * ua + qc * uq;
                }
            }
        }
        let m = SMatrix::<f64, 9, 9>::from_fn(|k, l| {
            let (r, c, t, d) = (k / 3, k % 3, l / 3, l % 3);
            m6[PAIR_OF[r][t]][PAIR_OF[c][d]]
        });
        let gv = SVector::<f64, 9>::from_fn(|k, _| g9[k / 3][k % 3]);
        *jtj += basis.tr_mul(&(m * basis));
        *jtr += basis.tr_mul(&gv);
        cost.total()
    }
}

impl LeastSquares<8> for HProblem<'_> {
    type State = HomographyModel;
    /// The normal equations are summed over the nine entries of H and projected
    /// onto the sphere's tangent once: with `d e1 / d H_rc = jp[:, r] a_c` and
    /// `d e2 / d H_rc = (jq G)[:, r] q_c` (up to sign), a point's `J^T J` over the
    /// entries is `jp^T jp ⊗ a a^T + (jq G)^T (jq G) ⊗ q q^T`: two rank-one
    /// updates of a 6 x 6 table of symmetric 3 x 3 blocks (`normal_equations`),
    /// where forming its 4 x 8 tangent Jacobian first took ten times the work.
    fn linearize(
        &self,
        st: &HomographyModel,
        jtj: &mut SMatrix<f64, 8, 8>,
        jtr: &mut SVector<f64, 8>,
    ) -> f64 {
        self.normal_equations(st, jtj, jtr, true)
    }
    fn linearize_known_cost(
        &self,
        st: &HomographyModel,
        jtj: &mut SMatrix<f64, 8, 8>,
        jtr: &mut SVector<f64, 8>,
    ) -> Option<f64> {
        self.normal_equations(st, jtj, jtr, false);
        None
    }

    fn cost(&self, st: &HomographyModel) -> f64 {
        let (s1, s2) = self.est.norm.scales();
        let (inv1, inv2) = (1.0 / s1, 1.0 / s2);
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            let (a, b) = (&self.est.norm.n1[i], &self.est.norm.n2[i]);
            let p = st.h * Vector3::new(a.x, a.y, 1.0);
            let q = st.h_inv * Vector3::new(b.x, b.y, 1.0);
            let e1 = (Vector2::new(p.x / p.z, p.y / p.z) - b) * inv2;
            let e2 = (Vector2::new(q.x / q.z, q.y / q.z) - a) * inv1;
            cost.add(0.5 * (e1.norm_squared() + e2.norm_squared()));
        }
        cost.total()
    }
    fn retract(&self, st: &HomographyModel, d: &SVector<f64, 8>) -> HomographyModel {
        let hv = SVector::<f64, 9>::from_fn(|k, _| st.h[(k / 3, k % 3)]);
        let n = hv + sphere_tangent9(&hv) * d;
        let h = Matrix3::from_fn(|r, c| n[3 * r + c]);
        HomographyModel::new(h).unwrap_or_else(|| st.clone())
    }
}

impl HomographyEstimator {
    fn collinear(a: &Vector2<f64>, b: &Vector2<f64>, c: &Vector2<f64>) -> bool {
        let (u, v) = (b - a, c - a);
        let cross = (u.x * v.y - u.y * v.x).abs();
        cross <= 1e-6 * u.norm() * v.norm() + 1e-12
    }
}

impl Estimator for HomographyEstimator {
    type Model = HomographyModel;
    fn sample_size(&self) -> usize {
        4
    }
    fn num_data(&self) -> usize {
        self.x1.len()
    }
    fn is_degenerate(&self, s: &[usize]) -> bool {
        const TRIPLES: [[usize; 3]; 4] = [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]];
        [&self.x1, &self.x2].iter().any(|pts| {
            TRIPLES
                .iter()
                .any(|t| Self::collinear(&pts[s[t[0]]], &pts[s[t[1]]], &pts[s[t[2]]]))
        })
    }
    fn minimal_solve(&self, sample: &[usize], models: &mut Vec<HomographyModel>) {
        let a: [Vector2<f64>; 4] = std::array::from_fn(|k| self.x1[sample[k]]);
        let b: [Vector2<f64>; 4] = std::array::from_fn(|k| self.x2[sample[k]]);
        if let Some(m) = solvers::homography_dlt(&a, &b).and_then(HomographyModel::new) {
            models.push(m);
        }
    }
    fn residual_sq(&self, m: &HomographyModel, i: usize) -> f64 {
        0.5 * solvers::symmetric_transfer_error_sq(&m.h, &m.h_inv, &self.x1[i], &self.x2[i])
    }
    /// Both transfers of every point, without branches: below `t2` the values
    /// are [`Self::residual_sq`]'s to the bit; an outlier gets its full symmetric
    /// error, or NaN or infinity where a transfer has no finite image.
    fn residuals_sq_below(&self, m: &HomographyModel, start: usize, _t2: f64, out: &mut [f64]) {
        let [u1, v1, u2, v2] = self.columns.block(start, out.len());
        let (h, g) = (&m.h, &m.h_inv);
        for k in 0..out.len() {
            let (x, y, xx, yy) = (u1[k], v1[k], u2[k], v2[k]);
            let px = h[(0, 0)] * x + h[(0, 1)] * y + h[(0, 2)];
            let py = h[(1, 0)] * x + h[(1, 1)] * y + h[(1, 2)];
            let pz = h[(2, 0)] * x + h[(2, 1)] * y + h[(2, 2)];
            let qx = g[(0, 0)] * xx + g[(0, 1)] * yy + g[(0, 2)];
            let qy = g[(1, 0)] * xx + g[(1, 1)] * yy + g[(1, 2)];
            let qz = g[(2, 0)] * xx + g[(2, 1)] * yy + g[(2, 2)];
            let (ex, ey) = (px / pz - xx, py / pz - yy);
            let (fx, fy) = (qx / qz - x, qy / qz - y);
            out[k] = 0.5 * ((ex * ex + ey * ey) + (fx * fx + fy * fy));
        }
    }
    fn refine(
        &self,
        m: &HomographyModel,
        inliers: &[usize],
        opt: &RefineOptions,
    ) -> Option<HomographyModel> {
        if inliers.len() < 4 {
            return None;
        }
        let (t1, t2) = (&self.norm.t1, &self.norm.t2);
        let hn = HomographyModel::new(t2 * m.h * t1.try_inverse()?)?;
        let (s, _) = levenberg_marquardt(
            &HProblem {
                est: self,
                inliers,
                loss: opt.loss_scale,
            },
            &hn,
            &lm_options(opt),
        );
        HomographyModel::new(t2.try_inverse()? * s.h * t1)
    }
}

// ---------------------------------------------------------------------------
// Absolute pose

/// `cam_from_world` pose from 2D–3D correspondences by P3P, scored and refined by
/// reprojection error in pixels through the camera model.
pub struct AbsolutePoseEstimator {
    pub points: Vec<Vector3<f64>>,
    pub pixels: Vec<Vector2<f64>>,
    bearings: Vec<Vector3<f64>>,
    pub camera: Camera,
    /// The points' coordinates as three arrays, for rotating blocks of them in
    /// vectorised straight-line code.
    point_columns: [Vec<f64>; 3],
}

impl AbsolutePoseEstimator {
    /// Fails with the index of the first pixel that the camera cannot unproject.
    pub fn new(
        points: Vec<Vector3<f64>>,
        pixels: Vec<Vector2<f64>>,
        camera: Camera,
    ) -> Result<Self, usize> {
        let bearings = pixels
            .iter()
            .enumerate()
            .map(|(i, p)| camera.unproject_bearing(p).map_err(|_| i))
            .collect::<Result<Vec<_>, _>>()?;
        let point_columns = [
            points.iter().map(|p| p.x).collect(),
            points.iter().map(|p| p.y).collect(),
            points.iter().map(|p| p.z).collect(),
        ];
        Ok(Self {
            points,
            pixels,
            bearings,
            camera,
            point_columns,
        })
    }
}

struct PnpProblem<'a> {
    loss: f64,
    est: &'a AbsolutePoseEstimator,
    inliers: &'a [usize],
}

impl PnpProblem<'_> {
    /// `J^T J`, `J^T r` and, `with_cost`, the cost (else zero).
    fn normal_equations(
        &self,
        s: &Rigid3,
        jtj: &mut SMatrix<f64, 6, 6>,
        jtr: &mut SVector<f64, 6>,
        with_cost: bool,
    ) -> f64 {
        let r = s.rotation_matrix();
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            let rx = r * self.est.points[i];
            let xc = rx + s.translation;
            let Some(p) = self.est.camera.project_with_jacobians(&xc) else {
                continue;
            };
            let res = p.pixel - self.est.pixels[i];
            let mut dxc = SMatrix::<f64, 3, 6>::zeros();
            dxc.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&rx)));
            dxc.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&Matrix3::identity());
            let j = p.d_point * dxc;
            let w = cauchy_weight(res.norm_squared(), self.loss);
            *jtj += j.transpose() * j * w;
            *jtr += j.transpose() * res * w;
            if with_cost {
                cost.add(res.norm_squared());
            }
        }
        0.5 * cost.total()
    }
}

impl LeastSquares<6> for PnpProblem<'_> {
    type State = Rigid3;
    fn linearize(
        &self,
        s: &Rigid3,
        jtj: &mut SMatrix<f64, 6, 6>,
        jtr: &mut SVector<f64, 6>,
    ) -> f64 {
        self.normal_equations(s, jtj, jtr, true)
    }
    fn linearize_known_cost(
        &self,
        s: &Rigid3,
        jtj: &mut SMatrix<f64, 6, 6>,
        jtr: &mut SVector<f64, 6>,
    ) -> Option<f64> {
        self.normal_equations(s, jtj, jtr, false);
        None
    }
    fn cost(&self, s: &Rigid3) -> f64 {
        let mut cost = CauchySum::new(self.loss);
        for &i in self.inliers {
            cost.add(self.est.residual_sq(s, i).min(1e30));
        }
        0.5 * cost.total()
    }
    fn retract(&self, s: &Rigid3, d: &SVector<f64, 6>) -> Rigid3 {
        let r = exp_so3(&Vector3::new(d[0], d[1], d[2])) * s.rotation_matrix();
        Rigid3::from_rt(&r, &(s.translation + Vector3::new(d[3], d[4], d[5])))
    }
}

impl Estimator for AbsolutePoseEstimator {
    type Model = Rigid3;
    fn sample_size(&self) -> usize {
        3
    }
    fn num_data(&self) -> usize {
        self.points.len()
    }
    fn is_degenerate(&self, s: &[usize]) -> bool {
        let (a, b, c) = (self.points[s[0]], self.points[s[1]], self.points[s[2]]);
        let (u, v) = (b - a, c - a);
        u.cross(&v).norm() <= 1e-9 * u.norm() * v.norm()
    }
    fn minimal_solve(&self, sample: &[usize], models: &mut Vec<Rigid3>) {
        let b: [Vector3<f64>; 3] = std::array::from_fn(|k| self.bearings[sample[k]]);
        let x: [Vector3<f64>; 3] = std::array::from_fn(|k| self.points[sample[k]]);
        models.extend(solvers::p3p(&b, &x));
    }
    fn residual_sq(&self, m: &Rigid3, i: usize) -> f64 {
        match self.camera.project(&m.transform_point(&self.points[i])) {
            Some(p) => (p - self.pixels[i]).norm_squared(),
            None => f64::INFINITY,
        }
    }
    /// The points of a block are moved into the camera together, by the same
    /// operations as `Rigid3::transform_point` (the quaternion's `2 v x p`
    /// formula), then projected one by one: the values are `residual_sq`'s to
    /// the bit.
    fn residuals_sq_below(&self, m: &Rigid3, start: usize, _t2: f64, out: &mut [f64]) {
        let n = out.len();
        let [px, py, pz] = &self.point_columns;
        let (px, py, pz) = (
            &px[start..start + n],
            &py[start..start + n],
            &pz[start..start + n],
        );
        let q = m.rotation.as_ref();
        let (w, v) = (q.scalar(), q.vector());
        let (vx, vy, vz) = (v.x, v.y, v.z);
        let t = &m.translation;
        let mut cam = [[0.0; 3]; crate::SCORE_BLOCK];
        for k in 0..n {
            let (x, y, z) = (px[k], py[k], pz[k]);
            // t = (v x p) * 2; c = v x t; v * w + c + p, + translation.
            let (tx, ty, tz) = (
                (vy * z - vz * y) * 2.0,
                (vz * x - vx * z) * 2.0,
                (vx * y - vy * x) * 2.0,
            );
            let (cx, cy, cz) = (vy * tz - vz * ty, vz * tx - vx * tz, vx * ty - vy * tx);
            cam[k] = [
                tx * w + cx + x + t.x,
                ty * w + cy + y + t.y,
                tz * w + cz + z + t.z,
            ];
        }
        for (k, (r, c)) in out.iter_mut().zip(&cam).enumerate() {
            *r = match self.camera.project(&Vector3::new(c[0], c[1], c[2])) {
                Some(p) => (p - self.pixels[start + k]).norm_squared(),
                None => f64::INFINITY,
            };
        }
    }
    fn refine(&self, m: &Rigid3, inliers: &[usize], opt: &RefineOptions) -> Option<Rigid3> {
        if inliers.len() < 3 {
            return None;
        }
        let (s, _) = levenberg_marquardt(
            &PnpProblem {
                est: self,
                inliers,
                loss: opt.loss_scale,
            },
            m,
            &lm_options(opt),
        );
        Some(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_synthetic as synth;

    /// The blocked Cauchy sum agrees with one `ln_1p` per term to 1e-13, over
    /// residuals from 1e-12 to 1e200 times the scale, in sets large enough to flush
    /// the product; infinite and NaN residuals carry through, and `c = inf` sums.
    #[test]
    fn cauchy_sum_matches_the_sum_of_logarithms() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for c in [0.5, 2.0, 100.0] {
            for spread in [1e-12, 1e-3, 1.0, 1e4, 1e200] {
                let s: Vec<f64> = (0..5000)
                    .map(|_| c * c * spread * rng.random::<f64>().powi(3))
                    .collect();
                let mut sum = CauchySum::new(c);
                s.iter().for_each(|&v| sum.add(v));
                let direct: f64 = s.iter().map(|&v| c * c * (v / (c * c)).ln_1p()).sum();
                let rel = (sum.total() - direct).abs() / direct;
                assert!(rel < 1e-13, "c {c} spread {spread}: {rel:e}");
            }
        }
        let mut sum = CauchySum::new(1.0);
        sum.add(1.0);
        sum.add(f64::INFINITY);
        assert_eq!(sum.total(), f64::INFINITY);
        sum.add(f64::NAN);
        assert!(sum.total().is_nan());
        let mut plain = CauchySum::new(f64::INFINITY);
        [1.0, 2.5, 1e300].iter().for_each(|&v| plain.add(v));
        assert_eq!(plain.total(), 1.0 + 2.5 + 1e300);
    }

    /// The gradient `J^T r` of every refinement problem matches central
    /// differences of its cost along each local parameter.
    fn check_gradient<const P: usize, L: LeastSquares<P>>(
        problem: &L,
        state: &L::State,
        name: &str,
    ) {
        let mut jtj = SMatrix::<f64, P, P>::zeros();
        let mut jtr = SVector::<f64, P>::zeros();
        let c0 = problem.linearize(state, &mut jtj, &mut jtr);
        assert!(
            (c0 - problem.cost(state)).abs() < 1e-9 * (1.0 + c0),
            "{name}: cost mismatch"
        );
        for k in 0..P {
            let h = 1e-6;
            let mut d = SVector::<f64, P>::zeros();
            d[k] = h;
            let cp = problem.cost(&problem.retract(state, &d));
            d[k] = -h;
            let cm = problem.cost(&problem.retract(state, &d));
            let fd = (cp - cm) / (2.0 * h);
            assert!(
                (fd - jtr[k]).abs() < 1e-4 * (1.0 + fd.abs()),
                "{name} param {k}: fd {fd} vs analytic {} (cost {c0}, {cp}, {cm})",
                jtr[k]
            );
        }
    }

    /// The homography's `J^T J`, summed over H's entries and projected once, is
    /// that of the tangent Jacobian of its residuals (central differences).
    /// Scores `model` in blocks, at thresholds from tight to loose, and asserts
    /// that every point is classified as `residual_sq` classifies it, with its
    /// bits below the threshold. Returns the number of (outlier, inlier) verdicts
    /// checked.
    fn assert_scoring_blocks_agree<E: Estimator>(est: &E, model: &E::Model) -> [usize; 2] {
        let mut checked = [0usize; 2];
        for t2 in [1.0, 16.0, 1e4] {
            let n = est.num_data();
            let mut block = vec![0.0; n];
            for start in (0..n).step_by(crate::SCORE_BLOCK) {
                let len = crate::SCORE_BLOCK.min(n - start);
                est.residuals_sq_below(model, start, t2, &mut block[start..start + len]);
            }
            for (i, &v) in block.iter().enumerate() {
                let full = est.residual_sq(model, i);
                assert_eq!(v < t2, full < t2, "point {i}, t2 {t2}: {v} vs {full}");
                if full < t2 {
                    assert_eq!(v.to_bits(), full.to_bits(), "point {i}");
                }
                checked[usize::from(full < t2)] += 1;
            }
        }
        checked
    }

    /// The homography's branch-free block scoring agrees with its symmetric
    /// transfer error, also for a point on the line H sends to infinity.
    #[test]
    fn homography_scoring_blocks_agree_with_the_residual() {
        let mut rng = synth::rng(9);
        let p = synth::two_view(
            &mut rng,
            &synth::TwoViewOptions {
                num_points: 203,
                noise_px: 2.0,
                outlier_ratio: 0.5,
                layout: synth::Layout::Planar,
                ..Default::default()
            },
        );
        let mut x1 = p.x1.clone();
        let est0 = HomographyEstimator::new(p.x1.clone(), p.x2.clone());
        let inl: Vec<usize> = (0..p.x1.len()).filter(|&i| p.is_inlier[i]).collect();
        let pick = |x: &[Vector2<f64>]| inl.iter().map(|&i| x[i]).collect::<Vec<_>>();
        let h = solvers::homography_dlt(&pick(&p.x1), &pick(&p.x2)).unwrap();
        let line = h.row(2);
        x1[7] = Vector2::new(x1[7].x, -(line[0] * x1[7].x + line[2]) / line[1]);
        let est = HomographyEstimator::new(x1, p.x2.clone());
        let model = HomographyModel::new(h).unwrap();
        let checked = assert_scoring_blocks_agree(&est, &model);
        assert!(checked[0] > 100 && checked[1] > 100, "{checked:?}");
        assert!(est0.residual_sq(&model, 7).is_finite());
        assert!(!est.residual_sq(&model, 7).is_finite() || est.residual_sq(&model, 7) > 1e20);
    }

    /// The essential and fundamental matrices' block scoring agrees with their
    /// Sampson errors, also at the epipoles (where the gradient vanishes).
    #[test]
    fn epipolar_scoring_blocks_agree_with_the_residual() {
        let mut rng = synth::rng(10);
        let mut s = synth::two_view(
            &mut rng,
            &synth::TwoViewOptions {
                num_points: 205,
                noise_px: 2.0,
                outlier_ratio: 0.5,
                ..Default::default()
            },
        );
        let pose = Rigid3::from_rt(
            &s.cam2_from_cam1.rotation_matrix(),
            &s.cam2_from_cam1.translation.normalize(),
        );
        let e = EssentialModel::new(pose);
        let (k1, k2) = (
            s.camera1.calibration_matrix(),
            s.camera2.calibration_matrix(),
        );
        let f = k2.try_inverse().unwrap().transpose() * e.e * k1.try_inverse().unwrap();
        // Point 5 at both epipoles: F x1 = 0 and F^T x2 = 0.
        let svd = f.svd(true, true);
        let (e1, e2) = (
            svd.v_t.unwrap().row(2).transpose(),
            svd.u.unwrap().column(2).into_owned(),
        );
        s.x1[5] = Vector2::new(e1.x / e1.z, e1.y / e1.z);
        s.x2[5] = Vector2::new(e2.x / e2.z, e2.y / e2.z);
        let fe = FundamentalEstimator::new(s.x1.clone(), s.x2.clone());
        let checked = assert_scoring_blocks_agree(&fe, &f);
        assert!(checked[0] > 100 && checked[1] > 100, "F: {checked:?}");
        let unproject = |c: &Camera, x: &[Vector2<f64>]| -> Vec<Vector2<f64>> {
            x.iter().map(|p| c.unproject(p).unwrap()).collect()
        };
        let ee = EssentialEstimator::new(
            unproject(&s.camera1, &s.x1),
            unproject(&s.camera2, &s.x2),
            s.camera1.mean_focal(),
            s.camera2.mean_focal(),
        );
        let checked = assert_scoring_blocks_agree(&ee, &e);
        assert!(checked[0] > 100 && checked[1] > 100, "E: {checked:?}");
        assert!(fe.residual_sq(&f, 5) < 1e-6, "{}", fe.residual_sq(&f, 5));
    }

    /// The absolute pose's block scoring agrees with its reprojection error,
    /// through a distorting camera too, also for points behind the camera.
    #[test]
    fn absolute_pose_scoring_blocks_agree_with_the_residual() {
        let mut rng = synth::rng(11);
        let radial = Camera::new(
            parallax_geometry::CameraModel::OpenCv,
            640,
            480,
            &[554.0, 550.0, 321.0, 239.0, -0.12, 0.03, 1e-3, -5e-4],
        )
        .unwrap();
        for camera in [synth::default_camera(), radial] {
            let mut sc = synth::absolute_pose(
                &mut rng,
                &synth::AbsolutePoseOptions {
                    num_points: 203,
                    noise_px: 2.0,
                    outlier_ratio: 0.5,
                    camera: camera.clone(),
                    ..Default::default()
                },
            );
            // Point 3 behind the camera.
            let back = sc.cam_from_world.inverse();
            let behind = sc
                .cam_from_world
                .transform_point(&sc.points[3])
                .component_mul(&Vector3::new(1.0, 1.0, -1.0));
            sc.points[3] = back.transform_point(&behind);
            let est =
                AbsolutePoseEstimator::new(sc.points.clone(), sc.pixels.clone(), camera).unwrap();
            let checked = assert_scoring_blocks_agree(&est, &sc.cam_from_world);
            assert!(checked[0] > 100 && checked[1] > 100, "{checked:?}");
            assert_eq!(est.residual_sq(&sc.cam_from_world, 3), f64::INFINITY);
        }
    }

    #[test]
    fn homography_normal_equations_match_finite_differences() {
        let mut rng = synth::rng(8);
        let p = synth::two_view(
            &mut rng,
            &synth::TwoViewOptions {
                num_points: 40,
                noise_px: 1.0,
                layout: synth::Layout::Planar,
                ..Default::default()
            },
        );
        let est = HomographyEstimator::new(p.x1.clone(), p.x2.clone());
        let h = HomographyModel::new(solvers::homography_dlt(&est.norm.n1, &est.norm.n2).unwrap())
            .unwrap();
        let idx: Vec<usize> = (0..40).collect();
        let problem = HProblem {
            est: &est,
            inliers: &idx,
            loss: f64::INFINITY,
        };
        let (s1, s2) = est.norm.scales();
        let residuals = |m: &HomographyModel| -> Vec<f64> {
            let mut r = Vec::new();
            for &i in &idx {
                let (a, b) = (&est.norm.n1[i], &est.norm.n2[i]);
                let p = m.h * Vector3::new(a.x, a.y, 1.0);
                let q = m.h_inv * Vector3::new(b.x, b.y, 1.0);
                r.extend([
                    (p.x / p.z - b.x) / s2,
                    (p.y / p.z - b.y) / s2,
                    (q.x / q.z - a.x) / s1,
                    (q.y / q.z - a.y) / s1,
                ]);
            }
            r
        };
        let n = 4 * idx.len();
        let mut jac = nalgebra::DMatrix::<f64>::zeros(n, 8);
        for k in 0..8 {
            let step = 1e-6;
            let mut d = SVector::<f64, 8>::zeros();
            d[k] = step;
            let plus = residuals(&problem.retract(&h, &d));
            d[k] = -step;
            let minus = residuals(&problem.retract(&h, &d));
            for row in 0..n {
                jac[(row, k)] = (plus[row] - minus[row]) / (2.0 * step);
            }
        }
        let numeric = jac.transpose() * &jac;
        let mut jtj = SMatrix::<f64, 8, 8>::zeros();
        let mut jtr = SVector::<f64, 8>::zeros();
        problem.linearize(&h, &mut jtj, &mut jtr);
        let scale = numeric.amax();
        for a in 0..8 {
            for b in 0..8 {
                assert!(
                    (jtj[(a, b)] - numeric[(a, b)]).abs() < 1e-6 * scale,
                    "({a}, {b}): {} vs {}",
                    jtj[(a, b)],
                    numeric[(a, b)]
                );
            }
        }
    }

    #[test]
    fn refinement_gradients_match_finite_differences() {
        let mut rng = synth::rng(5);
        let s = synth::two_view(
            &mut rng,
            &synth::TwoViewOptions {
                num_points: 50,
                noise_px: 2.0,
                ..Default::default()
            },
        );
        let n1: Vec<_> =
            s.x1.iter()
                .map(|p| s.camera1.unproject(p).unwrap())
                .collect();
        let n2: Vec<_> =
            s.x2.iter()
                .map(|p| s.camera2.unproject(p).unwrap())
                .collect();
        let idx: Vec<usize> = (0..50).collect();
        let est = EssentialEstimator::new(n1, n2, 554.0, 554.0);
        let pose = Rigid3::from_rt(
            &s.cam2_from_cam1.rotation_matrix(),
            &s.cam2_from_cam1.translation.normalize(),
        );
        check_gradient(
            &RelPoseProblem {
                est: &est,
                inliers: &idx,
                loss: 3.0,
            },
            &pose,
            "relative pose",
        );

        let fe = FundamentalEstimator::new(s.x1.clone(), s.x2.clone());
        let f = solvers::fundamental_eight_point(&fe.norm.n1, &fe.norm.n2).unwrap();
        check_gradient(
            &FProblem {
                est: &fe,
                inliers: &idx,
                loss: 3.0,
            },
            &FactorizedF::from_f(&f).unwrap(),
            "fundamental",
        );

        let p = synth::two_view(
            &mut rng,
            &synth::TwoViewOptions {
                num_points: 50,
                noise_px: 2.0,
                layout: synth::Layout::Planar,
                ..Default::default()
            },
        );
        let he = HomographyEstimator::new(p.x1.clone(), p.x2.clone());
        let h = HomographyModel::new(solvers::homography_dlt(&he.norm.n1, &he.norm.n2).unwrap())
            .unwrap();
        check_gradient(
            &HProblem {
                est: &he,
                inliers: &idx,
                loss: 3.0,
            },
            &h,
            "homography",
        );

        let a = synth::absolute_pose(
            &mut rng,
            &synth::AbsolutePoseOptions {
                num_points: 50,
                noise_px: 2.0,
                ..Default::default()
            },
        );
        let ae = AbsolutePoseEstimator::new(a.points.clone(), a.pixels.clone(), a.camera.clone())
            .unwrap();
        check_gradient(
            &PnpProblem {
                est: &ae,
                inliers: &idx,
                loss: 3.0,
            },
            &a.cam_from_world,
            "absolute pose",
        );
    }
}
