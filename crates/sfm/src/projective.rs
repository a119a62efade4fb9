//! The projective route of uncalibrated reconstruction (seeds 001 "uncalibrated
//! reconstruction", 003 §4.3; Hartley & Zisserman ch. 9, 10, 18, 19; Pollefeys et
//! al., "Visual modeling with a hand-held camera", IJCV 2004): a canonical camera
//! pair from F, projective triangulation and 6-point DLT resection of the other
//! images, projective bundle adjustment, then the upgrade to metric by the
//! absolute dual quadric under the usual constraints (zero skew, unit aspect
//! ratio, principal point near the image centre).
//!
//! Image coordinates are normalised per image, `x̂ = (x - c) / s` with `c` the image
//! centre and `s` its longer side, so that a typical camera has `K̂ ≈ diag(f̂, f̂, 1)`
//! with `f̂` near one and the linear systems are well conditioned.

use crate::mapper::{MapperImage, Point3D, Reconstruction, VerifiedPair};
use crate::tracks::{observations_within, Track};
use crate::two_view::Configuration;
use nalgebra::{
    DMatrix, DVector, Matrix3, Matrix3x4, Matrix4, SMatrix, SVector, Vector2, Vector3, Vector4,
};
use parallax_geometry::{Camera, Rigid3};
use parallax_robust::{
    levenberg_marquardt, ransac, Estimator, FundamentalEstimator, LeastSquares, LmOptions,
    RansacOptions, RefineOptions,
};
use parallax_solvers::dlt_resection;
use parallax_solvers::linalg::sorted_symmetric_eigen;
use rayon::prelude::*;

/// Options of [`projective_reconstruction`]. Defaults: 4 px thresholds, 100 inliers
/// for the initial pair and 30 for a resection, adjustment after every image up
/// to 5 images, then whenever the model has grown by 20 %, and at most 40 images.
#[derive(Clone, Debug)]
pub struct ProjectiveOptions {
    /// Reprojection threshold of resection and triangulation (pixels).
    pub threshold: f64,
    pub init_min_inliers: usize,
    pub min_inliers: usize,
    pub adjust_every_image_up_to: usize,
    /// The most images the projective reconstruction takes in. The upgrade needs
    /// views, not all of them, and the projective adjustment solves its reduced
    /// camera system densely (11 parameters a camera): beyond this the metric
    /// mapper, whose adjustment is sparse, registers the rest. Default 40.
    pub max_images: usize,
    pub seed: u64,
}

impl Default for ProjectiveOptions {
    fn default() -> Self {
        Self {
            threshold: 4.0,
            init_min_inliers: 100,
            min_inliers: 30,
            adjust_every_image_up_to: 5,
            max_images: 40,
            seed: 0,
        }
    }
}

/// A point of a projective reconstruction: homogeneous coordinates (unit norm).
#[derive(Clone, Debug)]
pub struct ProjectivePoint {
    pub x: Vector4<f64>,
    /// `(image, feature)` observations.
    pub observations: Vec<(u32, u32)>,
}

/// A reconstruction up to a projective transformation of space.
#[derive(Clone, Debug)]
pub struct ProjectiveReconstruction {
    /// Per image: pixel → normalised coordinates (`x̂ = T x`).
    pub normalizers: Vec<Matrix3<f64>>,
    /// Per image: the camera (unit Frobenius norm) mapping points to normalised
    /// coordinates; `None` where not registered.
    pub cameras: Vec<Option<Matrix3x4<f64>>>,
    pub points: Vec<ProjectivePoint>,
    /// Images in the order they were registered.
    pub order: Vec<usize>,
    /// Mean reprojection error after the final projective adjustment (pixels).
    pub mean_reprojection_error: f64,
}

/// The camera pair `P1 = [I | 0]`, `P2 = [[e']x F | e']` of a fundamental matrix
/// (H&Z result 9.14), `e'` the epipole of the second image (`F^T e' = 0`);
/// `None` for a non-finite `F`.
pub fn canonical_cameras(f: &Matrix3<f64>) -> Option<(Matrix3x4<f64>, Matrix3x4<f64>)> {
    let (v, _) = sorted_symmetric_eigen(&(f * f.transpose()))?;
    let e2: Vector3<f64> = v.column(0).into_owned();
    let m = parallax_geometry::skew(&e2) * f;
    let mut p2 = Matrix3x4::zeros();
    p2.fixed_view_mut::<3, 3>(0, 0).copy_from(&m);
    p2.set_column(3, &e2);
    Some((Matrix3x4::identity(), p2 / p2.norm()))
}

/// Linear triangulation of a homogeneous point from two or more cameras (H&Z
/// §12.2, the DLT), rows normalised; `None` when the views do not constrain it.
pub fn triangulate_projective(ps: &[Matrix3x4<f64>], xs: &[Vector2<f64>]) -> Option<Vector4<f64>> {
    if ps.len() < 2 || ps.len() != xs.len() {
        return None;
    }
    let mut ata = Matrix4::zeros();
    for (p, x) in ps.iter().zip(xs) {
        for row in [
            p.row(0) * 1.0 - p.row(2) * x.x,
            p.row(1) * 1.0 - p.row(2) * x.y,
        ] {
            let n = row.norm();
            if n == 0.0 || !n.is_finite() {
                return None;
            }
            let r = row.transpose() / n;
            ata += r * r.transpose();
        }
    }
    let (v, vals) = sorted_symmetric_eigen(&ata)?;
    (vals[1] > 1e-14 * vals[3].max(1e-300)).then(|| v.column(0).into_owned())
}

/// Projects a homogeneous point; `None` when it maps to infinity.
fn project(p: &Matrix3x4<f64>, x: &Vector4<f64>) -> Option<Vector2<f64>> {
    let u = p * x;
    (u.z.abs() > 1e-12 * u.xy().norm().max(1e-300)).then(|| Vector2::new(u.x / u.z, u.y / u.z))
}

/// A Householder reflection whose last column is the unit vector `v`; its other
/// columns span the tangent space of the unit sphere at `v`.
fn householder<const N: usize>(v: &SVector<f64, N>) -> SMatrix<f64, N, N> {
    let mut u = *v;
    let last = N - 1;
    // Reflect e_last onto v: u = v - e_last (or v + e_last for stability, sign flipped).
    let sign = if v[last] >= 0.0 { 1.0 } else { -1.0 };
    u[last] += sign;
    let nu = u.norm_squared();
    let mut h = SMatrix::<f64, N, N>::identity();
    if nu > 0.0 {
        h -= u * u.transpose() * (2.0 / nu);
    }
    // H e_last = -sign v; flip that column so it is +v (the others stay orthonormal).
    let c = h.column(last) * -sign;
    h.set_column(last, &c);
    h
}

fn vec12(p: &Matrix3x4<f64>) -> SVector<f64, 12> {
    SVector::<f64, 12>::from_fn(|k, _| p[(k / 4, k % 4)])
}

fn mat34(v: &SVector<f64, 12>) -> Matrix3x4<f64> {
    Matrix3x4::from_fn(|r, c| v[4 * r + c])
}

/// Residual (pixels) of one observation with its Jacobians with respect to the
/// camera's 12 entries (row-major) and the point's 4 coordinates.
fn residual_jacobians(
    p: &Matrix3x4<f64>,
    x: &Vector4<f64>,
    obs: &Vector2<f64>,
    scale: f64,
) -> Option<(Vector2<f64>, SMatrix<f64, 2, 12>, SMatrix<f64, 2, 4>)> {
    let u = p * x;
    if u.z.abs() < 1e-12 * u.xy().norm().max(1e-300) {
        return None;
    }
    let iz = 1.0 / u.z;
    let r = Vector2::new(u.x * iz - obs.x, u.y * iz - obs.y) * scale;
    // d(pi)/du, scaled to pixels.
    let d = SMatrix::<f64, 2, 3>::new(iz, 0.0, -u.x * iz * iz, 0.0, iz, -u.y * iz * iz) * scale;
    let mut jp = SMatrix::<f64, 2, 12>::zeros();
    for row in 0..3 {
        for c in 0..4 {
            for k in 0..2 {
                jp[(k, 4 * row + c)] = d[(k, row)] * x[c];
            }
        }
    }
    let jx = d * p;
    Some((r, jp, jx))
}

/// Cauchy weight of a squared residual (pixels²) at scale `c` (pixels).
fn cauchy_weight(r2: f64, c: f64) -> f64 {
    1.0 / (1.0 + r2 / (c * c))
}

fn cauchy_cost(r2: f64, c: f64) -> f64 {
    0.5 * c * c * (1.0 + r2 / (c * c)).ln()
}

/// One observation of a projective bundle adjustment.
#[derive(Clone, Copy, Debug)]
pub struct ProjectiveObservation {
    pub camera: usize,
    pub point: usize,
    /// Normalised image coordinates.
    pub x: Vector2<f64>,
    /// Pixels per normalised unit of its image.
    pub scale: f64,
}

/// Projective bundle adjustment (H&Z §18.1, appendix 6): Levenberg–Marquardt on
/// the cameras (11 parameters each, on the sphere of unit-norm matrices) and
/// points (3 each, on the sphere of unit 4-vectors) with a Cauchy loss of scale
/// 1 px; the Schur complement eliminates the points and the reduced camera system
/// is solved densely. Cameras marked `fixed` stay put (the first one fixes most of
/// the gauge; damping handles the rest). Returns the RMS reprojection error
/// (pixels) before and after.
pub fn projective_bundle_adjustment(
    cameras: &mut [Matrix3x4<f64>],
    fixed: &[bool],
    points: &mut [Vector4<f64>],
    observations: &[ProjectiveObservation],
    iterations: usize,
) -> (f64, f64) {
    const C: usize = 11;
    const LOSS: f64 = 1.0;
    let nc = cameras.len();
    let free: Vec<Option<usize>> = {
        let mut k = 0;
        (0..nc)
            .map(|i| {
                (!fixed[i]).then(|| {
                    k += 1;
                    k - 1
                })
            })
            .collect()
    };
    let nfree = free.iter().flatten().count();
    let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); points.len()];
    for (k, o) in observations.iter().enumerate() {
        by_point[o.point].push(k);
    }
    // Sums in fixed chunks, added in order: the same at any thread count.
    let cost_of = |cams: &[Matrix3x4<f64>], pts: &[Vector4<f64>]| -> (f64, f64) {
        let parts: Vec<(f64, f64)> = observations
            .par_chunks(4096)
            .map(|chunk| {
                let (mut cost, mut sq) = (0.0, 0.0);
                for o in chunk {
                    let r2 = match project(&cams[o.camera], &pts[o.point]) {
                        Some(p) => ((p - o.x) * o.scale).norm_squared(),
                        None => 1e8,
                    };
                    cost += cauchy_cost(r2, LOSS);
                    sq += r2;
                }
                (cost, sq)
            })
            .collect();
        let (cost, sq) = parts
            .iter()
            .fold((0.0, 0.0), |acc, p| (acc.0 + p.0, acc.1 + p.1));
        (cost, (sq / observations.len().max(1) as f64).sqrt())
    };
    let (mut cost, rms0) = cost_of(cameras, points);
    let mut rms = rms0;
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        // Tangent bases at the current estimate.
        let cam_basis: Vec<SMatrix<f64, 12, C>> = cameras
            .iter()
            .map(|p| householder(&vec12(p)).fixed_columns::<C>(0).into_owned())
            .collect();
        let pt_basis: Vec<SMatrix<f64, 4, 3>> = points
            .iter()
            .map(|x| householder(x).fixed_columns::<3>(0).into_owned())
            .collect();
        let mut u = vec![SMatrix::<f64, C, C>::zeros(); nc];
        let mut gc = vec![SVector::<f64, C>::zeros(); nc];
        let mut v = vec![Matrix3::<f64>::zeros(); points.len()];
        let mut gp = vec![Vector3::<f64>::zeros(); points.len()];
        let mut w = vec![SMatrix::<f64, C, 3>::zeros(); observations.len()];
        // Jacobians in parallel (independent per observation), then accumulated in
        // observation order.
        type Linearized = Option<(Vector2<f64>, SMatrix<f64, 2, C>, SMatrix<f64, 2, 3>, f64)>;
        let lin: Vec<Linearized> = observations
            .par_iter()
            .map(|o| {
                let (r, jp, jx) =
                    residual_jacobians(&cameras[o.camera], &points[o.point], &o.x, o.scale)?;
                let wt = cauchy_weight(r.norm_squared(), LOSS);
                Some((r, jp * cam_basis[o.camera], jx * pt_basis[o.point], wt))
            })
            .collect();
        for (k, (o, l)) in observations.iter().zip(&lin).enumerate() {
            let Some((r, jc, jx, wt)) = l else { continue };
            v[o.point] += jx.transpose() * jx * *wt;
            gp[o.point] += jx.transpose() * r * *wt;
            if free[o.camera].is_some() {
                u[o.camera] += jc.transpose() * jc * *wt;
                gc[o.camera] += jc.transpose() * r * *wt;
                w[k] = jc.transpose() * jx * *wt;
            }
        }
        // Levenberg–Marquardt loop: try steps until one lowers the cost.
        let mut accepted = false;
        for _attempt in 0..8 {
            let damp = |m: &Matrix3<f64>| {
                let mut m = *m;
                let s = lambda * (1.0 + m.trace() / 3.0);
                for d in 0..3 {
                    m[(d, d)] += s;
                }
                m
            };
            let vinv: Vec<Matrix3<f64>> = v
                .iter()
                .map(|m| damp(m).try_inverse().unwrap_or_else(Matrix3::zeros))
                .collect();
            let n = nfree * C;
            let mut s = DMatrix::<f64>::zeros(n, n);
            let mut rhs = DVector::<f64>::zeros(n);
            for i in 0..nc {
                let Some(fi) = free[i] else { continue };
                let mut ui = u[i];
                let sc = lambda * (1.0 + ui.trace() / C as f64);
                for d in 0..C {
                    ui[(d, d)] += sc;
                }
                let mut blk = s.fixed_view_mut::<C, C>(fi * C, fi * C);
                blk += ui;
                let g = -gc[i];
                let mut r = rhs.fixed_rows_mut::<C>(fi * C);
                r += g;
            }
            // Schur complement of the points, in fixed chunks of points (partial
            // systems summed in chunk order: the same result at any thread count);
            // only the lower triangle of blocks is formed, then mirrored.
            const POINTS_PER_CHUNK: usize = 1024;
            let partials: Vec<(DMatrix<f64>, DVector<f64>)> = by_point
                .par_chunks(POINTS_PER_CHUNK)
                .enumerate()
                .map(|(c, chunk)| {
                    let mut s = DMatrix::<f64>::zeros(n, n);
                    let mut rhs = DVector::<f64>::zeros(n);
                    // The point's observations in free cameras: (camera, observation).
                    let mut mine: Vec<(usize, usize)> = Vec::new();
                    for (jj, obs_j) in chunk.iter().enumerate() {
                        let j = c * POINTS_PER_CHUNK + jj;
                        let vj = &vinv[j];
                        let gj = -gp[j];
                        mine.clear();
                        mine.extend(
                            obs_j
                                .iter()
                                .filter_map(|&a| free[observations[a].camera].map(|f| (f, a))),
                        );
                        for &(fa, a) in &mine {
                            let wa_v = w[a] * vj;
                            let t = wa_v * gj;
                            let mut r = rhs.fixed_rows_mut::<C>(fa * C);
                            r -= t;
                            for &(fb, b) in &mine {
                                if fb > fa {
                                    continue;
                                }
                                // dst -= wa_v w_b^T, column by column (the sums in the
                                // order of the matrix product).
                                let wb = &w[b];
                                for col in 0..C {
                                    let (b0, b1, b2) = (wb[(col, 0)], wb[(col, 1)], wb[(col, 2)]);
                                    let mut column = s.column_mut(fb * C + col);
                                    let dst = &mut column.as_mut_slice()[fa * C..fa * C + C];
                                    for (row, d) in dst.iter_mut().enumerate() {
                                        *d -= wa_v[(row, 0)] * b0
                                            + wa_v[(row, 1)] * b1
                                            + wa_v[(row, 2)] * b2;
                                    }
                                }
                            }
                        }
                    }
                    (s, rhs)
                })
                .collect();
            for (ps, pr) in partials {
                s += ps;
                rhs += pr;
            }
            // Mirror the strictly lower blocks (the diagonal blocks are complete).
            for fa in 0..nfree {
                for fb in 0..fa {
                    let blk = s.fixed_view::<C, C>(fa * C, fb * C).transpose();
                    s.fixed_view_mut::<C, C>(fb * C, fa * C).copy_from(&blk);
                }
            }
            let dc = match s.clone().cholesky() {
                Some(ch) => ch.solve(&rhs),
                None => {
                    lambda *= 10.0;
                    continue;
                }
            };
            // Back-substitution for the points, then the trial update.
            let mut new_cams = cameras.to_vec();
            for i in 0..nc {
                let Some(fi) = free[i] else { continue };
                let d: SVector<f64, C> = dc.fixed_rows::<C>(fi * C).into_owned();
                let p = vec12(&cameras[i]) + cam_basis[i] * d;
                new_cams[i] = mat34(&(p / p.norm()));
            }
            let mut new_pts = points.to_vec();
            for (j, obs_j) in by_point.iter().enumerate() {
                let mut g = -gp[j];
                for &a in obs_j {
                    if let Some(fa) = free[observations[a].camera] {
                        let d: SVector<f64, C> = dc.fixed_rows::<C>(fa * C).into_owned();
                        g -= w[a].transpose() * d;
                    }
                }
                let d = vinv[j] * g;
                let x = points[j] + pt_basis[j] * d;
                new_pts[j] = x / x.norm();
            }
            let (c, r) = cost_of(&new_cams, &new_pts);
            if c < cost {
                let rel = (cost - c) / cost.max(1e-300);
                cameras.copy_from_slice(&new_cams);
                points.copy_from_slice(&new_pts);
                cost = c;
                rms = r;
                lambda = (lambda * 0.3).max(1e-9);
                // Stop once a step gains less than 1e-6 of the cost (as the metric adjuster).
                accepted = rel > 1e-6;
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    (rms0, rms)
}

/// 6-point DLT camera resection (H&Z alg. 7.1) inside RANSAC, scored by the
/// reprojection error in pixels; points are projective (homogeneous).
struct ResectionEstimator {
    points: Vec<Vector3<f64>>,
    homogeneous: Vec<Vector4<f64>>,
    image: Vec<Vector2<f64>>,
    scale: f64,
}

impl Estimator for ResectionEstimator {
    type Model = Matrix3x4<f64>;
    fn sample_size(&self) -> usize {
        6
    }
    fn num_data(&self) -> usize {
        self.points.len()
    }
    fn minimal_solve(&self, sample: &[usize], models: &mut Vec<Self::Model>) {
        let pts: Vec<Vector3<f64>> = sample.iter().map(|&i| self.points[i]).collect();
        let img: Vec<Vector2<f64>> = sample.iter().map(|&i| self.image[i]).collect();
        if let Some(p) = dlt_resection(&pts, &img) {
            models.push(p);
        }
    }
    fn residual_sq(&self, p: &Self::Model, i: usize) -> f64 {
        match project(p, &self.homogeneous[i]) {
            Some(x) => ((x - self.image[i]) * self.scale).norm_squared(),
            None => f64::INFINITY,
        }
    }
    fn refine(
        &self,
        p: &Self::Model,
        inliers: &[usize],
        _opt: &RefineOptions,
    ) -> Option<Self::Model> {
        let pts: Vec<Vector3<f64>> = inliers.iter().map(|&i| self.points[i]).collect();
        let img: Vec<Vector2<f64>> = inliers.iter().map(|&i| self.image[i]).collect();
        let q = dlt_resection(&pts, &img).unwrap_or(*p);
        let problem = CameraRefinement {
            points: inliers.iter().map(|&i| self.homogeneous[i]).collect(),
            image: img,
            scale: self.scale,
        };
        let (q, _) = levenberg_marquardt(
            &problem,
            &(q / q.norm()),
            &LmOptions {
                max_iterations: 10,
                ..Default::default()
            },
        );
        Some(q)
    }
}

/// Reprojection-error refinement of one projective camera, points held fixed
/// (Cauchy loss of scale 1 px; 11 parameters on the unit sphere).
struct CameraRefinement {
    points: Vec<Vector4<f64>>,
    image: Vec<Vector2<f64>>,
    scale: f64,
}

impl LeastSquares<11> for CameraRefinement {
    type State = Matrix3x4<f64>;
    fn linearize(
        &self,
        p: &Matrix3x4<f64>,
        jtj: &mut SMatrix<f64, 11, 11>,
        jtr: &mut SVector<f64, 11>,
    ) -> f64 {
        let basis: SMatrix<f64, 12, 11> =
            householder(&vec12(p)).fixed_columns::<11>(0).into_owned();
        let mut cost = 0.0;
        for (x, obs) in self.points.iter().zip(&self.image) {
            let Some((r, jp, _)) = residual_jacobians(p, x, obs, self.scale) else {
                cost += cauchy_cost(1e8, 1.0);
                continue;
            };
            let r2 = r.norm_squared();
            let w = cauchy_weight(r2, 1.0);
            let jc = jp * basis;
            *jtj += jc.transpose() * jc * w;
            *jtr += jc.transpose() * r * w;
            cost += cauchy_cost(r2, 1.0);
        }
        cost
    }
    fn cost(&self, p: &Matrix3x4<f64>) -> f64 {
        self.points
            .iter()
            .zip(&self.image)
            .map(|(x, obs)| {
                let r2 = project(p, x).map_or(1e8, |u| ((u - obs) * self.scale).norm_squared());
                cauchy_cost(r2, 1.0)
            })
            .sum()
    }
    fn retract(&self, p: &Matrix3x4<f64>, delta: &SVector<f64, 11>) -> Matrix3x4<f64> {
        let basis: SMatrix<f64, 12, 11> =
            householder(&vec12(p)).fixed_columns::<11>(0).into_owned();
        let v = vec12(p) + basis * delta;
        mat34(&(v / v.norm()))
    }
}

/// The inhomogeneous point of a homogeneous one, if it is finite.
fn dehomogenize(x: &Vector4<f64>) -> Option<Vector3<f64>> {
    (x.w.abs() > 1e-9 * x.xyz().norm()).then(|| x.xyz() / x.w)
}

struct Builder<'a> {
    images: &'a [MapperImage],
    tracks: &'a [Track],
    opt: &'a ProjectiveOptions,
    normalizers: Vec<Matrix3<f64>>,
    normalized: Vec<Vec<Vector2<f64>>>,
    scales: Vec<f64>,
    cameras: Vec<Option<Matrix3x4<f64>>>,
    points: Vec<Option<ProjectivePoint>>,
    track_point: Vec<Option<usize>>,
    feature_track: Vec<Vec<Option<u32>>>,
    order: Vec<usize>,
}

impl Builder<'_> {
    fn error_px(&self, i: usize, f: usize, x: &Vector4<f64>) -> Option<f64> {
        let p = self.cameras[i].as_ref()?;
        Some((project(p, x)? - self.normalized[i][f]).norm() * self.scales[i])
    }

    /// Triangulates a track from its registered views, keeping the observations
    /// that reproject within the threshold (two rounds).
    fn triangulate(&self, t: &Track) -> Option<ProjectivePoint> {
        let mut obs: Vec<(u32, u32)> = t
            .iter()
            .copied()
            .filter(|(i, _)| self.cameras[*i as usize].is_some())
            .collect();
        for _ in 0..2 {
            if obs.len() < 2 {
                return None;
            }
            let ps: Vec<Matrix3x4<f64>> = obs
                .iter()
                .map(|(i, _)| self.cameras[*i as usize].unwrap())
                .collect();
            let xs: Vec<Vector2<f64>> = obs
                .iter()
                .map(|&(i, f)| self.normalized[i as usize][f as usize])
                .collect();
            let x = triangulate_projective(&ps, &xs)?;
            let good =
                observations_within(&obs, self.opt.threshold, |i, f| self.error_px(i, f, &x));
            if good.len() == obs.len() {
                return Some(ProjectivePoint {
                    x,
                    observations: obs,
                });
            }
            obs = good;
        }
        None
    }

    fn triangulate_new(&mut self) {
        for k in 0..self.tracks.len() {
            if self.track_point[k].is_some() {
                continue;
            }
            let t = &self.tracks[k];
            if t.iter()
                .filter(|(i, _)| self.cameras[*i as usize].is_some())
                .count()
                < 2
            {
                continue;
            }
            if let Some(p) = self.triangulate(t) {
                self.track_point[k] = Some(self.points.len());
                self.points.push(Some(p));
            }
        }
    }

    fn register(&mut self, i: usize) -> Option<usize> {
        let mut pts = Vec::new();
        let mut hom = Vec::new();
        let mut img = Vec::new();
        let mut which = Vec::new();
        for (f, t) in self.feature_track[i].iter().enumerate() {
            let Some(t) = t else { continue };
            let Some(pid) = self.track_point[*t as usize] else {
                continue;
            };
            let Some(p) = &self.points[pid] else { continue };
            let Some(x3) = dehomogenize(&p.x) else {
                continue;
            };
            pts.push(x3);
            hom.push(p.x);
            img.push(self.normalized[i][f]);
            which.push((f, pid));
        }
        if pts.len() < self.opt.min_inliers {
            return None;
        }
        let est = ResectionEstimator {
            points: pts,
            homogeneous: hom,
            image: img,
            scale: self.scales[i],
        };
        let rep = ransac(
            &est,
            &RansacOptions {
                threshold: self.opt.threshold,
                seed: self.opt.seed ^ (i as u64).wrapping_mul(0x9E37_79B9),
                ..Default::default()
            },
        )
        .ok()?;
        if rep.num_inliers < self.opt.min_inliers {
            return None;
        }
        // As the metric mapper does: a resection that a rival camera among the
        // outliers fits about as well waits (repeated structure).
        let rival = crate::mapper::tying_rival(
            rep.num_inliers,
            &rep.inliers,
            |rest| {
                Some(ResectionEstimator {
                    points: rest.iter().map(|&k| est.points[k]).collect(),
                    homogeneous: rest.iter().map(|&k| est.homogeneous[k]).collect(),
                    image: rest.iter().map(|&k| est.image[k]).collect(),
                    scale: est.scale,
                })
            },
            self.opt.threshold,
            self.opt.seed ^ (i as u64).wrapping_mul(0x9E37_79B9) ^ 0x5EED,
        );
        if rival.is_some() {
            return None;
        }
        self.cameras[i] = Some(rep.model);
        for (k, &(f, pid)) in which.iter().enumerate() {
            if rep.inliers[k] {
                if let Some(p) = self.points[pid].as_mut() {
                    p.observations.push((i as u32, f as u32));
                }
            }
        }
        self.order.push(i);
        Some(rep.num_inliers)
    }

    fn adjust(&mut self, iterations: usize) -> f64 {
        let mut index = vec![usize::MAX; self.images.len()];
        for (k, &i) in self.order.iter().enumerate() {
            index[i] = k;
        }
        let mut cams: Vec<Matrix3x4<f64>> = self
            .order
            .iter()
            .map(|&i| self.cameras[i].unwrap())
            .collect();
        let ids: Vec<usize> = (0..self.points.len())
            .filter(|&k| self.points[k].is_some())
            .collect();
        let mut pts: Vec<Vector4<f64>> = ids
            .iter()
            .map(|&k| self.points[k].as_ref().unwrap().x)
            .collect();
        let mut obs = Vec::new();
        for (j, &k) in ids.iter().enumerate() {
            for &(i, f) in &self.points[k].as_ref().unwrap().observations {
                obs.push(ProjectiveObservation {
                    camera: index[i as usize],
                    point: j,
                    x: self.normalized[i as usize][f as usize],
                    scale: self.scales[i as usize],
                });
            }
        }
        let mut fixed = vec![false; cams.len()];
        fixed[0] = true;
        let (_, rms) = projective_bundle_adjustment(&mut cams, &fixed, &mut pts, &obs, iterations);
        for (k, &i) in self.order.iter().enumerate() {
            self.cameras[i] = Some(cams[k]);
        }
        for (j, &k) in ids.iter().enumerate() {
            self.points[k].as_mut().unwrap().x = pts[j];
        }
        rms
    }

    /// Drops observations beyond the threshold and points left with fewer than two.
    fn filter(&mut self) {
        for k in 0..self.points.len() {
            let Some(p) = self.points[k].clone() else {
                continue;
            };
            let keep = observations_within(&p.observations, self.opt.threshold, |i, f| {
                self.error_px(i, f, &p.x)
            });
            if keep.len() < 2 {
                self.points[k] = None;
                if let Some(t) = self.track_of(&p) {
                    self.track_point[t] = None;
                }
            } else {
                self.points[k].as_mut().unwrap().observations = keep;
            }
        }
    }

    fn track_of(&self, p: &ProjectivePoint) -> Option<usize> {
        let &(i, f) = p.observations.first()?;
        self.feature_track[i as usize][f as usize].map(|t| t as usize)
    }

    fn mean_error(&self) -> f64 {
        let (mut s, mut n) = (0.0, 0usize);
        for p in self.points.iter().flatten() {
            for &(i, f) in &p.observations {
                if let Some(e) = self.error_px(i as usize, f as usize, &p.x) {
                    s += e;
                    n += 1;
                }
            }
        }
        s / n.max(1) as f64
    }
}

/// The pixel → normalised-coordinates transform of an image of `cam`'s size.
pub fn normalizer(cam: &Camera) -> Matrix3<f64> {
    let s = cam.width.max(cam.height).max(1) as f64;
    Matrix3::new(
        1.0 / s,
        0.0,
        -(cam.width as f64) / (2.0 * s),
        0.0,
        1.0 / s,
        -(cam.height as f64) / (2.0 * s),
        0.0,
        0.0,
        1.0,
    )
}

/// Reconstructs the images up to a projective transformation: the initial pair
/// (most inliers, weighted by parallax where known, not homography-dominated) by
/// its canonical cameras, the others by resection, with projective bundle
/// adjustment as the model grows. `cameras` give only the image sizes. `None` when
/// no pair can start a reconstruction.
pub fn projective_reconstruction(
    images: &[MapperImage],
    cameras: &[Camera],
    pairs: &[VerifiedPair],
    tracks: &[Track],
    opt: &ProjectiveOptions,
) -> Option<ProjectiveReconstruction> {
    let n = images.len();
    let normalizers: Vec<Matrix3<f64>> = images
        .iter()
        .map(|im| normalizer(&cameras[im.camera]))
        .collect();
    let normalized: Vec<Vec<Vector2<f64>>> = images
        .iter()
        .zip(&normalizers)
        .map(|(im, t)| {
            im.keypoints
                .iter()
                .map(|p| parallax_solvers::linalg::transform2(t, p))
                .collect()
        })
        .collect();
    let scales: Vec<f64> = normalizers.iter().map(|t| 1.0 / t[(0, 0)]).collect();
    let feature_track = crate::mapper::feature_tracks(images, tracks);
    // Initial pair.
    let init = pairs
        .iter()
        .filter(|p| {
            matches!(
                p.configuration,
                Configuration::Calibrated | Configuration::Uncalibrated
            ) && p.inliers.len() >= opt.init_min_inliers
        })
        .max_by(|a, b| {
            let score = |p: &VerifiedPair| {
                p.inliers.len() as f64
                    * p.median_triangulation_angle_deg
                        .map_or(1.0, |a| (a / 16.0).min(1.0))
            };
            score(a)
                .total_cmp(&score(b))
                .then(b.i.cmp(&a.i))
                .then(b.j.cmp(&a.j))
        })?;
    let (x1, x2): (Vec<Vector2<f64>>, Vec<Vector2<f64>>) = init
        .inliers
        .iter()
        .map(|m| {
            (
                normalized[init.i][m[0] as usize],
                normalized[init.j][m[1] as usize],
            )
        })
        .unzip();
    let frep = ransac(
        &FundamentalEstimator::new(x1, x2),
        &RansacOptions {
            threshold: opt.threshold / scales[init.i].max(scales[init.j]),
            seed: opt.seed,
            ..Default::default()
        },
    )
    .ok()?;
    let (p1, p2) = canonical_cameras(&frep.model)?;
    let mut b = Builder {
        images,
        tracks,
        opt,
        normalizers,
        normalized,
        scales,
        cameras: vec![None; n],
        points: Vec::new(),
        track_point: vec![None; tracks.len()],
        feature_track,
        order: vec![init.i, init.j],
    };
    b.cameras[init.i] = Some(p1);
    b.cameras[init.j] = Some(p2);
    b.triangulate_new();
    // Condition the projective frame: centre and scale the first points.
    let xs: Vec<Vector3<f64>> = b
        .points
        .iter()
        .flatten()
        .filter_map(|p| dehomogenize(&p.x))
        .collect();
    if xs.len() < opt.init_min_inliers / 2 {
        return None;
    }
    let mut sorted: Vec<[f64; 3]> = xs.iter().map(|x| [x.x, x.y, x.z]).collect();
    let c = Vector3::from_fn(|k, _| {
        sorted.sort_by(|a, b| a[k].total_cmp(&b[k]));
        sorted[sorted.len() / 2][k]
    });
    let mut d: Vec<f64> = xs.iter().map(|x| (x - c).norm()).collect();
    d.sort_by(f64::total_cmp);
    let r = d[d.len() / 2].max(1e-12);
    let mut h0 = Matrix4::identity() / r;
    h0[(3, 3)] = 1.0;
    for k in 0..3 {
        h0[(k, 3)] = -c[k] / r;
    }
    let h0inv = h0.try_inverse()?;
    for i in [init.i, init.j] {
        let p = b.cameras[i].unwrap() * h0inv;
        b.cameras[i] = Some(p / p.norm());
    }
    for p in b.points.iter_mut().flatten() {
        let x = h0 * p.x;
        p.x = x / x.norm();
    }
    b.adjust(30);
    b.filter();
    let mut failed = vec![usize::MAX; n];
    let mut last_adjusted = b.order.len();
    while b.order.len() < opt.max_images {
        let mut cands: Vec<(usize, usize)> = (0..n)
            .filter(|&i| b.cameras[i].is_none())
            .map(|i| {
                let c = b.feature_track[i]
                    .iter()
                    .filter(|t| t.is_some_and(|t| b.track_point[t as usize].is_some()))
                    .count();
                (c, i)
            })
            .filter(|&(c, i)| c >= opt.min_inliers && failed[i] != c)
            .collect();
        cands.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        let mut registered = false;
        for &(c, i) in &cands {
            if b.register(i).is_some() {
                registered = true;
                break;
            }
            failed[i] = c;
        }
        if !registered {
            break;
        }
        b.triangulate_new();
        let k = b.order.len();
        if k <= opt.adjust_every_image_up_to || k as f64 >= 1.2 * last_adjusted as f64 {
            b.adjust(15);
            b.filter();
            b.triangulate_new();
            last_adjusted = k;
        }
    }
    b.adjust(50);
    b.filter();
    b.adjust(20);
    let mean = b.mean_error();
    Some(ProjectiveReconstruction {
        normalizers: b.normalizers,
        cameras: b.cameras,
        points: b.points.into_iter().flatten().collect(),
        order: b.order,
        mean_reprojection_error: mean,
    })
}

/// The metric upgrade of a projective reconstruction by the absolute dual quadric.
#[derive(Clone, Debug)]
pub struct MetricUpgrade {
    /// The rectifying homography: metric cameras `P H`, metric points `H^-1 X`.
    pub h: Matrix4<f64>,
    /// The absolute dual quadric found (rank 3, unit norm).
    pub quadric: Matrix4<f64>,
    /// Per registered image: its calibration in pixels from `P H = K [R | t]`.
    pub calibrations: Vec<(usize, Matrix3<f64>)>,
    /// Median focal length over the images (pixels).
    pub focal_px: f64,
    /// Relative spread of the per-image focal lengths (median absolute deviation /
    /// median): the images share their intrinsics when the upgrade is right.
    pub focal_spread: f64,
    /// Ratio of the second-smallest to the smallest singular value of the
    /// constraints without the focal prior (zero skew, unit aspect ratio, centred
    /// principal point): large when they single out one quadric, near one for a
    /// critical motion (e.g. a turntable seen from its own plane, pure forward
    /// motion), where the focal length comes from the prior alone.
    pub separation: f64,
    /// The data determine the focal length: separation and focal agreement hold.
    pub determined: bool,
}

/// Entry index of the symmetric 4x4 matrix's (a, b) in the 10-vector of its upper triangle.
fn sym_index(a: usize, b: usize) -> usize {
    let (a, b) = if a <= b { (a, b) } else { (b, a) };
    const START: [usize; 4] = [0, 4, 7, 9];
    START[a] + (b - a)
}

fn sym_from(q: &SVector<f64, 10>) -> Matrix4<f64> {
    Matrix4::from_fn(|a, b| q[sym_index(a, b)])
}

/// Coefficients of `p_j^T Q p_k` in the entries of the symmetric `Q`.
fn quadric_row(pj: &Vector4<f64>, pk: &Vector4<f64>) -> SVector<f64, 10> {
    let mut c = SVector::<f64, 10>::zeros();
    for a in 0..4 {
        for b in 0..4 {
            c[sym_index(a, b)] += pj[a] * pk[b];
        }
    }
    c
}

/// The unit vector minimising `|A q|`, the two smallest singular values and the largest.
fn smallest_singular(rows: &[SVector<f64, 10>]) -> Option<(SVector<f64, 10>, f64, f64, f64)> {
    let mut ata = SMatrix::<f64, 10, 10>::zeros();
    for r in rows {
        ata += r * r.transpose();
    }
    let (v, vals) = sorted_symmetric_eigen(&ata)?;
    let q: SVector<f64, 10> = v.column(0).into_owned();
    q.iter().all(|x| x.is_finite()).then(|| {
        (
            q,
            vals[0].max(0.0).sqrt(),
            vals[1].max(0.0).sqrt(),
            vals[9].max(0.0).sqrt(),
        )
    })
}

/// `M = K R` with `K` upper triangular with a positive diagonal and `R` orthogonal
/// (RQ decomposition through the QR of the flipped transpose).
pub fn rq3(m: &Matrix3<f64>) -> (Matrix3<f64>, Matrix3<f64>) {
    let flip = Matrix3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let qr = (flip * m).transpose().qr();
    let (q, r) = (qr.q(), qr.r());
    let mut k = flip * r.transpose() * flip;
    let mut rot = flip * q.transpose();
    for d in 0..3 {
        if k[(d, d)] < 0.0 {
            // K D and D R with D = diag(.., -1, ..): the product is unchanged.
            for row in 0..3 {
                k[(row, d)] = -k[(row, d)];
            }
            for col in 0..3 {
                rot[(d, col)] = -rot[(d, col)];
            }
        }
    }
    (k, rot)
}

/// Upgrades a projective reconstruction to metric (Pollefeys et al. 2002, the
/// linear method with its weights; H&Z §19.3): the absolute dual quadric `Q` from
/// `ω*_i = P_i Q P_i^T ∝ K_i K_i^T` under zero skew (weight 1/0.01), unit aspect
/// ratio (1/0.2), principal point at the centre (1/0.1) and, softly, a focal length
/// near the longer image side (1/9), each camera reweighted by its `ω*_33` over four
/// rounds; rank 3 enforced; then `Q = H diag(1,1,1,0) H^T`. `None` when `Q` is not
/// positive semi-definite (no metric frame fits the constraints). The soft focal
/// prior biases narrow fields of view towards shorter focal lengths; the metric
/// adjustment that follows removes the bias when the upgrade is otherwise right,
/// and `focal_spread` exposes it when it is not.
pub fn upgrade_to_metric(rec: &ProjectiveReconstruction) -> Option<MetricUpgrade> {
    let cams: Vec<(usize, Matrix3x4<f64>)> = rec
        .order
        .iter()
        .filter_map(|&i| rec.cameras[i].map(|p| (i, p / p.norm())))
        .collect();
    if cams.len() < 3 {
        return None;
    }
    let rows_of = |p: &Matrix3x4<f64>| -> [Vector4<f64>; 3] {
        std::array::from_fn(|r| p.row(r).transpose().into_owned())
    };
    let hard = |p: &[Vector4<f64>; 3], nu: f64| -> [SVector<f64, 10>; 4] {
        [
            (quadric_row(&p[0], &p[0]) - quadric_row(&p[1], &p[1])) / (0.2 * nu),
            quadric_row(&p[0], &p[1]) / (0.01 * nu),
            quadric_row(&p[0], &p[2]) / (0.1 * nu),
            quadric_row(&p[1], &p[2]) / (0.1 * nu),
        ]
    };
    let mut nu = vec![1.0; cams.len()];
    let mut q = SVector::<f64, 10>::zeros();
    let mut separation = 0.0;
    for _round in 0..4 {
        let mut rows = Vec::with_capacity(cams.len() * 6);
        let mut hard_rows = Vec::with_capacity(cams.len() * 4);
        for ((_, p), &n) in cams.iter().zip(&nu) {
            let r = rows_of(p);
            let h = hard(&r, n);
            hard_rows.extend_from_slice(&h);
            rows.extend_from_slice(&h);
            let w = 1.0 / (9.0 * n);
            rows.push((quadric_row(&r[0], &r[0]) - quadric_row(&r[2], &r[2])) * w);
            rows.push((quadric_row(&r[1], &r[1]) - quadric_row(&r[2], &r[2])) * w);
        }
        let (sol, ..) = smallest_singular(&rows)?;
        q = sol;
        // Exact data leave s0 at rounding level (1e-8 of the largest: the values come
        // from the eigenvalues of A^T A): floor it there, so that a second null
        // direction (s1 at rounding level too) still shows.
        let (_, s0, s1, smax) = smallest_singular(&hard_rows)?;
        separation = s1 / s0.max(1e-7 * smax).max(1e-300);
        let qm = sym_from(&q);
        // Make Q positive (its trace), then reweight each camera by its ω*_33.
        let sign = if qm.trace() < 0.0 { -1.0 } else { 1.0 };
        for (k, (_, p)) in cams.iter().enumerate() {
            let w = p * qm * p.transpose() * sign;
            if w[(2, 2)] > 0.0 {
                nu[k] = w[(2, 2)];
            }
        }
    }
    // Rank 3, positive semi-definite.
    let mut qm = sym_from(&q);
    if qm.trace() < 0.0 {
        qm = -qm;
    }
    let (v, vals) = sorted_symmetric_eigen(&qm)?;
    if vals[1] <= 0.0 {
        return None;
    }
    let mut h = Matrix4::zeros();
    for k in 0..3 {
        h.set_column(k, &(v.column(k + 1) * vals[k + 1].sqrt()));
    }
    h.set_column(3, &v.column(0));
    let quadric = {
        let mut d = Matrix4::identity();
        d[(3, 3)] = 0.0;
        let q = h * d * h.transpose();
        q / q.norm()
    };
    let mut calibrations = Vec::new();
    let mut focals = Vec::new();
    for (i, p) in &cams {
        let pm = p * h;
        let m: Matrix3<f64> = pm.fixed_view::<3, 3>(0, 0).into_owned();
        let (k, _) = rq3(&m);
        if k[(2, 2)].abs() < 1e-300 {
            continue;
        }
        let k = k / k[(2, 2)];
        // Back to pixels: K_px = T^-1 K̂.
        let kpx = rec.normalizers[*i].try_inverse()? * k;
        focals.push(0.5 * (kpx[(0, 0)] + kpx[(1, 1)]));
        calibrations.push((*i, kpx));
    }
    if focals.is_empty() {
        return None;
    }
    let mut sorted = focals.clone();
    sorted.sort_by(f64::total_cmp);
    let focal_px = sorted[sorted.len() / 2];
    let mut dev: Vec<f64> = focals.iter().map(|f| (f - focal_px).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let focal_spread = dev[dev.len() / 2] / focal_px.abs().max(1e-300);
    Some(MetricUpgrade {
        h,
        quadric,
        calibrations,
        focal_px,
        focal_spread,
        separation,
        determined: separation > 3.0 && focal_spread < 0.05 && focal_px > 0.0,
    })
}

/// A metric [`Reconstruction`] from an upgraded projective one: each camera of
/// `cameras` (one per group of images) gets the median focal length of its
/// images, principal point and distortion as given; poses from `P H` with that
/// calibration (H&Z §6.2.4 with a known K); points `H^-1 X`; the whole scene
/// reflected if that puts it in front of the cameras.
pub fn metric_reconstruction(
    rec: &ProjectiveReconstruction,
    up: &MetricUpgrade,
    images: &[MapperImage],
    cameras: &[Camera],
) -> Option<Reconstruction> {
    let mut cams = cameras.to_vec();
    for (c, cam) in cams.iter_mut().enumerate() {
        let mut f: Vec<f64> = up
            .calibrations
            .iter()
            .filter(|(i, _)| images[*i].camera == c)
            .map(|(_, k)| 0.5 * (k[(0, 0)] + k[(1, 1)]))
            .collect();
        if f.is_empty() {
            continue;
        }
        f.sort_by(f64::total_cmp);
        cam.set_focal(f[f.len() / 2]);
    }
    let hinv = up.h.try_inverse()?;
    let mut poses: Vec<Option<Rigid3>> = vec![None; images.len()];
    for &i in &rec.order {
        let p = rec.cameras[i]?;
        let ppx = rec.normalizers[i].try_inverse()? * p * up.h;
        let k = cams[images[i].camera].calibration_matrix();
        poses[i] = parallax_solvers::pose_from_projection(&ppx, &k);
    }
    let mut points: Vec<Point3D> = rec
        .points
        .iter()
        .filter_map(|p| {
            let x = dehomogenize(&(hinv * p.x))?;
            Some(Point3D {
                xyz: x,
                observations: p
                    .observations
                    .iter()
                    .copied()
                    .filter(|(i, _)| poses[*i as usize].is_some())
                    .collect(),
                error: 0.0,
            })
        })
        .filter(|p| p.observations.len() >= 2)
        .collect();
    // Cheirality: the metric frame is fixed up to a reflection through the origin.
    let (mut front, mut behind) = (0usize, 0usize);
    for p in &points {
        for &(i, _) in &p.observations {
            if poses[i as usize]?.transform_point(&p.xyz).z > 0.0 {
                front += 1;
            } else {
                behind += 1;
            }
        }
    }
    if behind > front {
        for pose in poses.iter_mut().flatten() {
            *pose = Rigid3::from_rt(&pose.rotation_matrix(), &(-pose.translation));
        }
        for p in &mut points {
            p.xyz = -p.xyz;
        }
    }
    let order: Vec<usize> = rec
        .order
        .iter()
        .copied()
        .filter(|&i| poses[i].is_some())
        .collect();
    let mut r = Reconstruction {
        cameras: cams,
        poses,
        points,
        order,
    };
    r.update_point_errors(images);
    Some(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_synthetic as synth;

    /// A projective reconstruction of a metric scene: cameras `T K [R | t] H`,
    /// points `H^-1 X`, for a random `H`.
    fn projective_scene(
        cam: &Camera,
        poses: &[Rigid3],
        points: &[Vector3<f64>],
        seed: u64,
    ) -> (ProjectiveReconstruction, Matrix4<f64>) {
        let mut rng = synth::rng(seed);
        let h = Matrix4::from_fn(|r, c| {
            (if r == c { 1.0 } else { 0.0 }) + 0.3 * synth::gaussian(&mut rng)
        });
        let hinv = h.try_inverse().unwrap();
        let t = normalizer(cam);
        let k = cam.calibration_matrix();
        let cameras = poses
            .iter()
            .map(|p| {
                let m = t * k * p.matrix3x4() * h;
                Some(m / m.norm())
            })
            .collect();
        let pts = points
            .iter()
            .map(|x| {
                let y = hinv * x.push(1.0);
                ProjectivePoint {
                    x: y / y.norm(),
                    observations: (0..poses.len() as u32).map(|i| (i, 0)).collect(),
                }
            })
            .collect();
        (
            ProjectiveReconstruction {
                normalizers: vec![t; poses.len()],
                cameras,
                points: pts,
                order: (0..poses.len()).collect(),
                mean_reprojection_error: 0.0,
            },
            h,
        )
    }

    #[test]
    fn canonical_cameras_reproduce_the_correspondences() {
        let mut rng = synth::rng(3);
        let s = synth::multi_view(&mut rng, 2, 60, 0.0, 30.0);
        let t = normalizer(&s.camera);
        let xs: Vec<[Vector2<f64>; 2]> = s
            .observations
            .iter()
            .map(|o| {
                [
                    parallax_solvers::linalg::transform2(&t, &o[0]),
                    parallax_solvers::linalg::transform2(&t, &o[1]),
                ]
            })
            .collect();
        let (a, b): (Vec<_>, Vec<_>) = xs.iter().map(|x| (x[0], x[1])).unzip();
        let f = parallax_solvers::fundamental_eight_point(&a, &b).unwrap();
        let (p1, p2) = canonical_cameras(&f).unwrap();
        for x in &xs {
            let xh = triangulate_projective(&[p1, p2], x).unwrap();
            for (p, obs) in [(p1, x[0]), (p2, x[1])] {
                assert!((project(&p, &xh).unwrap() - obs).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn upgrade_recovers_the_calibration_of_a_general_motion() {
        let mut rng = synth::rng(11);
        let s = synth::multi_view(&mut rng, 8, 50, 0.0, 70.0);
        let (rec, _) = projective_scene(&s.camera, &s.cam_from_world, &s.points, 5);
        let up = upgrade_to_metric(&rec).expect("an upgrade");
        let f = s.camera.mean_focal();
        assert!(
            (up.focal_px - f).abs() / f < 0.01,
            "focal {} vs {f}",
            up.focal_px
        );
        assert!(up.determined, "{up:?}");
    }

    /// Cameras on a circle around the origin looking at it, with elevation `elev`
    /// (radians) of the optical axes above the circle's plane.
    fn turntable(n: usize, elev: f64) -> Vec<Rigid3> {
        (0..n)
            .map(|k| {
                let a = k as f64 / n as f64 * std::f64::consts::TAU * 0.5;
                let c = Vector3::new(
                    10.0 * a.sin() * elev.cos(),
                    -10.0 * elev.sin(),
                    -10.0 * a.cos() * elev.cos(),
                );
                let z = (-c).normalize();
                let x = Vector3::y().cross(&z).normalize();
                let y = z.cross(&x);
                let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
                Rigid3::from_rt(&r, &(-(r * c)))
            })
            .collect()
    }

    fn scene_points(seed: u64) -> Vec<Vector3<f64>> {
        let mut rng = synth::rng(seed);
        (0..60)
            .map(|_| {
                Vector3::new(
                    synth::gaussian(&mut rng),
                    synth::gaussian(&mut rng),
                    synth::gaussian(&mut rng),
                )
            })
            .collect()
    }

    #[test]
    fn turntable_motion_is_reported_undetermined() {
        // Rotation about one axis (a turntable, seen from above or from its own
        // plane) is a critical motion for the linear constraints: they leave a
        // family of quadrics and the focal length comes from the prior alone
        // (Sturm 1997), which must be reported as such.
        let cam = synth::default_camera();
        let pts = scene_points(2);
        for elevation in [0.0, 0.5] {
            let (rec, _) = projective_scene(&cam, &turntable(12, elevation), &pts, 4);
            if let Some(up) = upgrade_to_metric(&rec) {
                assert!(!up.determined, "elevation {elevation}: {up:?}");
            }
        }
    }

    #[test]
    fn pure_forward_motion_is_reported_undetermined() {
        let cam = synth::default_camera();
        let pts: Vec<Vector3<f64>> = scene_points(6)
            .into_iter()
            .map(|p| p + Vector3::new(0.0, 0.0, 12.0))
            .collect();
        let poses: Vec<Rigid3> = (0..6)
            .map(|k| Rigid3::from_rt(&Matrix3::identity(), &Vector3::new(0.0, 0.0, -(k as f64))))
            .collect();
        let (rec, _) = projective_scene(&cam, &poses, &pts, 8);
        if let Some(up) = upgrade_to_metric(&rec) {
            assert!(!up.determined, "{up:?}");
        }
    }

    /// The projective reconstruction takes in at most `max_images` views, and the
    /// metric mapper, continuing from its upgrade, registers the rest: a synthetic
    /// sequence of 14 views (0.3 px noise, unknown focal 20 % off the prior) whose
    /// points are each seen by 6 consecutive views.
    #[test]
    fn image_limit_leaves_the_rest_to_the_metric_mapper() {
        let (n, window) = (14, 6);
        let (s, images, tracks) =
            crate::mapper::tests::windowed_sequence(23, n, 1200, 0.3, 90.0, window);
        let pairs: Vec<VerifiedPair> = (0..n)
            .flat_map(|i| (i + 1..(i + window).min(n)).map(move |k| (i, k)))
            .map(|(i, k)| VerifiedPair {
                i,
                j: k,
                inliers: (tracks.iter().enumerate())
                    .filter(|(_, t)| {
                        t.iter().any(|o| o.0 as usize == i) && t.iter().any(|o| o.0 as usize == k)
                    })
                    .map(|(j, _)| [j as u32, j as u32])
                    .collect(),
                configuration: Configuration::Uncalibrated,
                pose: None,
                median_triangulation_angle_deg: None,
            })
            .collect();
        let truth = s.camera.mean_focal();
        let mut prior = s.camera.clone();
        prior.set_focal(1.2 * truth);
        let cameras = vec![prior];
        let opt = ProjectiveOptions {
            max_images: 6,
            ..Default::default()
        };
        let rec = projective_reconstruction(&images, &cameras, &pairs, &tracks, &opt).unwrap();
        assert_eq!(rec.order.len(), 6, "{:?}", rec.order);
        assert_eq!(rec.cameras.iter().flatten().count(), 6);
        let up = upgrade_to_metric(&rec).expect("an upgrade");
        let initial = metric_reconstruction(&rec, &up, &images, &cameras).expect("a metric model");
        let mopt = crate::mapper::MapperOptions {
            refine_intrinsics: true,
            ..Default::default()
        };
        let rep = crate::mapper::continue_mapping(&images, &pairs, &tracks, &mopt, initial);
        let m = &rep.models[0];
        assert_eq!(m.num_registered(), n);
        let f = m.cameras[0].mean_focal();
        assert!((f - truth).abs() / truth < 0.01, "focal {f} vs {truth}");
        assert!(m.mean_reprojection_error(&images) < 0.6);
    }

    #[test]
    fn projective_adjustment_reaches_the_noise_level() {
        let mut rng = synth::rng(21);
        let s = synth::multi_view(&mut rng, 6, 80, 0.5, 60.0);
        let (rec, _) = projective_scene(&s.camera, &s.cam_from_world, &s.points, 9);
        let t = normalizer(&s.camera);
        let scale = 1.0 / t[(0, 0)];
        let mut cams: Vec<Matrix3x4<f64>> = rec.cameras.iter().map(|c| c.unwrap()).collect();
        // Perturb all cameras but the first, and the points.
        for c in cams.iter_mut().skip(1) {
            *c += Matrix3x4::from_fn(|_, _| 2e-3 * synth::gaussian(&mut rng));
        }
        let mut pts: Vec<Vector4<f64>> = rec
            .points
            .iter()
            .map(|p| (p.x + Vector4::from_fn(|_, _| 1e-3 * synth::gaussian(&mut rng))).normalize())
            .collect();
        let mut obs = Vec::new();
        for (j, o) in s.observations.iter().enumerate() {
            for (i, px) in o.iter().enumerate() {
                obs.push(ProjectiveObservation {
                    camera: i,
                    point: j,
                    x: parallax_solvers::linalg::transform2(&t, px),
                    scale,
                });
            }
        }
        let mut fixed = vec![false; cams.len()];
        fixed[0] = true;
        let (before, after) = projective_bundle_adjustment(&mut cams, &fixed, &mut pts, &obs, 50);
        assert!(before > 3.0, "perturbed start {before}");
        // 0.5 px noise per coordinate: RMS per observation below 0.5 * sqrt(2).
        assert!(after < 0.7 && after > 0.3, "rms {after}");
    }
}
