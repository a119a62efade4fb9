//! Camera calibration from views of a planar target of known geometry (a
//! chessboard): Zhang's method ("A flexible new technique for camera calibration",
//! PAMI 2000). Each view's homography starts the focal lengths, with the principal
//! point at the image centre, and the view's pose
//! ([`parallax_solvers::plane_calibration`]); then Levenberg–Marquardt minimises the
//! reprojection error over the intrinsics, the lens distortion and every pose, the
//! target's points held (Zhang §3.2–3.3). The formal standard deviations follow from
//! the final normal equations.

use nalgebra::{DMatrix, DVector, Matrix3, Vector2, Vector3};
use parallax_geometry::{exp_so3, skew, Camera, CameraModel, Rigid3};
use parallax_solvers::{
    focals_from_plane_homographies, homography_dlt, plane_pose_from_homography,
};

/// The largest formal standard deviation of the focal, relative to it, that a
/// calibration is returned with (else the views are taken as degenerate): 2 %.
/// A board seen tilted in a dozen views fixes it to about 0.1 %.
pub const MAX_FOCAL_RELATIVE_SD: f64 = 0.02;

/// Settings of [`calibrate_from_targets`].
#[derive(Clone, Debug)]
pub struct TargetCalibrationOptions {
    /// The model fitted. FULL_OPENCV (the default) is fitted as OpenCV's
    /// `calibrateCamera` does by default: k1, k2, p1, p2, k3, the rational terms
    /// k4..k6 held at zero unless `rational`.
    pub model: CameraModel,
    /// Also fit FULL_OPENCV's rational terms k4, k5, k6.
    pub rational: bool,
    pub max_iterations: usize,
}

impl Default for TargetCalibrationOptions {
    fn default() -> Self {
        Self {
            model: CameraModel::FullOpenCv,
            rational: false,
            max_iterations: 100,
        }
    }
}

/// A calibration and how well it fits.
#[derive(Clone, Debug)]
pub struct TargetCalibration {
    pub camera: Camera,
    /// Which parameters were fitted (COLMAP order); the others held (at zero).
    pub free: Vec<bool>,
    /// Formal standard deviation of each parameter (0 for those held).
    pub std_dev: Vec<f64>,
    /// The views fitted (indices into the input; outlying views left out).
    pub views_used: Vec<usize>,
    /// Each fitted view's `cam_from_target` (target coordinates in its plane `z = 0`).
    pub poses: Vec<Rigid3>,
    /// RMS over all corners of the reprojection error's length, in pixels (as
    /// OpenCV's `calibrateCamera` reports it).
    pub rms_px: f64,
    pub per_view_rms_px: Vec<f64>,
    pub iterations: usize,
}

#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TargetCalibrationError {
    #[error("{0} views of the target; calibration needs at least 3")]
    TooFewViews(usize),
    #[error("view {0} does not match the target's {1} points")]
    WrongPointCount(usize, usize),
    #[error("the views do not determine the focal length: the target must be seen tilted, at several different angles (views of it head-on, or all parallel, leave it undetermined)")]
    Degenerate,
    #[error(
        "view {0}'s homography could not be estimated (its corners are collinear or not finite)"
    )]
    BadView(usize),
}

/// Calibrates a camera of `width` x `height` pixels from `views`, each the pixels
/// (Parallax convention) of the target's `target` points (in its plane, any unit).
///
/// A view that fits far worse than the others (RMS above [`OUTLIER_VIEW_RMS_PX`] and
/// [`OUTLIER_VIEW_RATIO`] times the median view's: a board misdetected, or a photo
/// blurred by motion) is left out and the rest fitted again; `views_used` says which.
pub fn calibrate_from_targets(
    target: &[Vector2<f64>],
    views: &[Vec<Vector2<f64>>],
    width: u32,
    height: u32,
    opt: &TargetCalibrationOptions,
) -> Result<TargetCalibration, TargetCalibrationError> {
    let first = fit_views(target, views, width, height, opt)?;
    let mut sorted = first.per_view_rms_px.clone();
    sorted.sort_by(f64::total_cmp);
    let median = sorted[sorted.len() / 2];
    let keep: Vec<usize> = (0..views.len())
        .filter(|&v| {
            let e = first.per_view_rms_px[v];
            e <= OUTLIER_VIEW_RMS_PX || e <= OUTLIER_VIEW_RATIO * median
        })
        .collect();
    if keep.len() == views.len() || keep.len() < 3 {
        return Ok(first);
    }
    let subset: Vec<Vec<Vector2<f64>>> = keep.iter().map(|&v| views[v].clone()).collect();
    let mut refit = fit_views(target, &subset, width, height, opt)?;
    refit.views_used = keep;
    Ok(refit)
}

/// A view's RMS error above which it may be an outlier (see
/// [`calibrate_from_targets`]), in pixels.
pub const OUTLIER_VIEW_RMS_PX: f64 = 1.0;
/// How many times the median view's RMS error an outlying view's must exceed.
pub const OUTLIER_VIEW_RATIO: f64 = 5.0;

/// [`calibrate_from_targets`] with every view.
fn fit_views(
    target: &[Vector2<f64>],
    views: &[Vec<Vector2<f64>>],
    width: u32,
    height: u32,
    opt: &TargetCalibrationOptions,
) -> Result<TargetCalibration, TargetCalibrationError> {
    if views.len() < 3 {
        return Err(TargetCalibrationError::TooFewViews(views.len()));
    }
    for (i, v) in views.iter().enumerate() {
        if v.len() != target.len() {
            return Err(TargetCalibrationError::WrongPointCount(i, target.len()));
        }
    }
    let hs = views
        .iter()
        .enumerate()
        .map(|(i, v)| homography_dlt(target, v).ok_or(TargetCalibrationError::BadView(i)))
        .collect::<Result<Vec<_>, _>>()?;
    let pp = Vector2::new(width as f64 / 2.0, height as f64 / 2.0);
    let (fx, fy) = focals_from_plane_homographies(&hs, pp, opt.model.single_focal())
        .ok_or(TargetCalibrationError::Degenerate)?;
    let k = Matrix3::new(fx, 0.0, pp.x, 0.0, fy, pp.y, 0.0, 0.0, 1.0);
    let mut poses = hs
        .iter()
        .enumerate()
        .map(|(i, h)| {
            let (r, t) =
                plane_pose_from_homography(&k, h).ok_or(TargetCalibrationError::BadView(i))?;
            Ok(Rigid3::from_rt(&r, &t))
        })
        .collect::<Result<Vec<_>, TargetCalibrationError>>()?;
    let pinhole = Camera::new(CameraModel::Pinhole, width, height, &[fx, fy, pp.x, pp.y])
        .map_err(|_| TargetCalibrationError::Degenerate)?;
    let start = crate::convert_camera(&pinhole, opt.model);
    let free: Vec<bool> = (0..opt.model.num_params())
        .map(|i| opt.rational || opt.model != CameraModel::FullOpenCv || i < 9)
        .collect();
    let points: Vec<Vector3<f64>> = target.iter().map(|p| Vector3::new(p.x, p.y, 0.0)).collect();
    let mut camera = start;
    let (mut cost, _) = residuals(&camera, &poses, &points, views);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let intr: Vec<usize> = (0..free.len()).filter(|&i| free[i]).collect();
    let n = intr.len() + 6 * views.len();
    while iterations < opt.max_iterations {
        iterations += 1;
        let (jtj, jtr) = &normal_equations(&camera, &poses, &points, views, &intr);
        let mut improved = false;
        while lambda < 1e10 {
            let mut a = jtj.clone();
            for d in 0..n {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let mut cam = camera.clone();
            for (s, &i) in intr.iter().enumerate() {
                cam.params_mut()[i] += step[s];
            }
            let valid = Camera::new(cam.model, width, height, cam.params()).is_ok();
            let moved: Vec<Rigid3> = poses
                .iter()
                .enumerate()
                .map(|(v, p)| {
                    let o = intr.len() + 6 * v;
                    let w = Vector3::new(step[o], step[o + 1], step[o + 2]);
                    let dt = Vector3::new(step[o + 3], step[o + 4], step[o + 5]);
                    Rigid3::from_rt(&(exp_so3(&w) * p.rotation_matrix()), &(p.translation + dt))
                })
                .collect();
            let (c, _) = if valid {
                residuals(&cam, &moved, &points, views)
            } else {
                (f64::INFINITY, Vec::new())
            };
            if c < cost {
                let small = cost - c < 1e-12 * cost;
                camera = cam;
                poses = moved;
                cost = c;
                lambda = (lambda / 10.0).max(1e-12);
                improved = !small;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    let (_, per_view) = residuals(&camera, &poses, &points, views);
    let corners = (views.len() * target.len()) as f64;
    let rms_px = (cost / corners).sqrt();
    let per_view_rms_px = per_view
        .iter()
        .map(|&c| (c / target.len() as f64).sqrt())
        .collect();
    // Formal standard deviations at the solution: sigma² (JᵀJ)⁻¹, sigma² the
    // residual variance per coordinate.
    let dof = (2.0 * corners - n as f64).max(1.0);
    let sigma2 = cost / dof;
    let mut std_dev = vec![0.0; free.len()];
    let inv = normal_equations(&camera, &poses, &points, views, &intr)
        .0
        .try_inverse();
    for (s, &i) in intr.iter().enumerate() {
        // A singular system leaves the parameters undetermined.
        std_dev[i] = inv
            .as_ref()
            .map_or(f64::INFINITY, |m| (sigma2 * m[(s, s)]).max(0.0).sqrt());
    }
    // Views that leave the focal undetermined can still reach a low error (at a
    // focal anywhere): the formal deviation says so.
    let focal_sd = std_dev[0] / camera.params()[0];
    if focal_sd.is_nan() || focal_sd >= MAX_FOCAL_RELATIVE_SD {
        return Err(TargetCalibrationError::Degenerate);
    }
    Ok(TargetCalibration {
        camera,
        views_used: (0..views.len()).collect(),
        free,
        std_dev,
        poses,
        rms_px,
        per_view_rms_px,
        iterations,
    })
}

/// Total squared reprojection error, and per view.
fn residuals(
    cam: &Camera,
    poses: &[Rigid3],
    points: &[Vector3<f64>],
    views: &[Vec<Vector2<f64>>],
) -> (f64, Vec<f64>) {
    let per: Vec<f64> = poses
        .iter()
        .zip(views)
        .map(|(pose, obs)| {
            points
                .iter()
                .zip(obs)
                .map(|(x, px)| match cam.project(&pose.transform_point(x)) {
                    Some(q) => (q - px).norm_squared(),
                    None => 1e12,
                })
                .sum()
        })
        .collect();
    (per.iter().sum(), per)
}

/// `JᵀJ` and `Jᵀr` over the free intrinsics `intr` and every pose (rotation as a
/// left increment, then translation).
fn normal_equations(
    cam: &Camera,
    poses: &[Rigid3],
    points: &[Vector3<f64>],
    views: &[Vec<Vector2<f64>>],
    intr: &[usize],
) -> (DMatrix<f64>, DVector<f64>) {
    let ni = intr.len();
    let n = ni + 6 * poses.len();
    let mut jtj = DMatrix::<f64>::zeros(n, n);
    let mut jtr = DVector::<f64>::zeros(n);
    let mut row = vec![0.0; ni + 6];
    for (v, (pose, obs)) in poses.iter().zip(views).enumerate() {
        let rot = pose.rotation_matrix();
        let o = ni + 6 * v;
        for (x, px) in points.iter().zip(obs) {
            let rx = rot * x;
            let Some(pr) = cam.project_with_jacobians_any_depth(&(rx + pose.translation)) else {
                continue;
            };
            let r = pr.pixel - px;
            let d_rot = pr.d_point * (-skew(&rx));
            for axis in 0..2 {
                for (s, &i) in intr.iter().enumerate() {
                    row[s] = pr.d_params[(axis, i)];
                }
                for c in 0..3 {
                    row[ni + c] = d_rot[(axis, c)];
                    row[ni + 3 + c] = pr.d_point[(axis, c)];
                }
                // Indices of the row's entries in the full vector.
                let index = |k: usize| if k < ni { k } else { o + k - ni };
                for a in 0..ni + 6 {
                    let ia = index(a);
                    jtr[ia] += row[a] * r[axis];
                    for b in 0..=a {
                        let v = row[a] * row[b];
                        let ib = index(b);
                        jtj[(ia, ib)] += v;
                        if ia != ib {
                            jtj[(ib, ia)] += v;
                        }
                    }
                }
            }
        }
    }
    (jtj, jtr)
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_synthetic as synth;

    fn board() -> Vec<Vector2<f64>> {
        (0..6)
            .flat_map(|j| (0..9).map(move |i| Vector2::new(i as f64 * 0.025, j as f64 * 0.025)))
            .collect()
    }

    /// Views of the board at several tilts through `truth`, with Gaussian noise.
    fn views(truth: &Camera, noise: f64, tilt: f64, seed: u64) -> Vec<Vec<Vector2<f64>>> {
        let mut rng = synth::rng(seed);
        let centre = Vector3::new(0.1, 0.0625, 0.0);
        // 12 views moved over the field (as one calibrates: the board into every
        // part of the image), tilted each its own way.
        (0..12)
            .map(|k| {
                let a = k as f64 * std::f64::consts::FRAC_PI_6;
                let w = Vector3::new(a.cos(), a.sin(), 0.0) * tilt
                    + Vector3::new(0.0, 0.0, 0.3 * a.sin());
                let r = exp_so3(&w);
                let (rx, ry) = if k % 3 == 0 {
                    (0.0, 0.0)
                } else {
                    (0.11, 0.075)
                };
                let t = Vector3::new(
                    rx * (2.0 * a).cos(),
                    ry * (2.0 * a).sin(),
                    0.38 + 0.04 * (k % 2) as f64,
                ) - r * centre;
                let pose = Rigid3::from_rt(&r, &t);
                board()
                    .iter()
                    .map(|p| {
                        let q = truth
                            .project(&pose.transform_point(&Vector3::new(p.x, p.y, 0.0)))
                            .unwrap();
                        q + Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng))
                            * noise
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn recovers_the_lens_of_opencvs_samples() {
        let truth = Camera::new(
            CameraModel::FullOpenCv,
            640,
            480,
            &[
                536.0, 536.0, 342.8, 236.1, -0.266, -0.0386, 0.0018, -0.0003, 0.238, 0.0, 0.0, 0.0,
            ],
        )
        .unwrap();
        let v = views(&truth, 0.1, 0.5, 3);
        let c =
            calibrate_from_targets(&board(), &v, 640, 480, &TargetCalibrationOptions::default())
                .unwrap();
        let p = c.camera.params();
        eprintln!("{:?}\nrms {} px, sd {:?}", c.camera, c.rms_px, c.std_dev);
        // 0.1 px per coordinate: 0.14 px per corner.
        assert!(c.rms_px > 0.1 && c.rms_px < 0.16, "{}", c.rms_px);
        for i in 0..4 {
            let err = (p[i] - truth.params()[i]).abs();
            assert!(
                err < 4.0 * c.std_dev[i],
                "param {i}: {} vs {} (sd {})",
                p[i],
                truth.params()[i],
                c.std_dev[i]
            );
        }
        assert!((p[4] - -0.266).abs() < 0.01, "k1 {}", p[4]);
        assert_eq!(&p[9..], &[0.0, 0.0, 0.0]);
        assert!(!c.free[9] && c.std_dev[9] == 0.0);
        // The mapping of rays to pixels over the image less a 10 % margin, against
        // the truth's.
        let mut sum = 0.0;
        for i in 0..=16 {
            for j in 0..=12 {
                let px = Vector2::new(64.0 + 32.0 * i as f64, 48.0 + 32.0 * j as f64);
                let n = truth.unproject(&px).unwrap();
                sum += (c.camera.image_from_normalized(&n) - px).norm_squared();
            }
        }
        let gap = (sum / (17.0 * 13.0)).sqrt();
        eprintln!("RMS mapping gap {gap:.3} px");
        // The principal point's formal deviation is 0.5–0.7 px here: the mapping is
        // as close as the views fix it.
        assert!(gap < 1.0, "RMS mapping gap {gap} px");
    }

    /// A board detected with its corners in the wrong order (one row swapped with
    /// the next: a grid grown astray) is left out, and the rest fitted as before.
    #[test]
    fn an_outlying_view_is_left_out() {
        let truth = Camera::new(
            CameraModel::OpenCv,
            640,
            480,
            &[536.0, 536.0, 342.8, 236.1, -0.266, -0.0386, 0.0018, -0.0003],
        )
        .unwrap();
        let mut v = views(&truth, 0.1, 0.5, 5);
        v[4].swap(0, 9);
        v[4].swap(1, 10);
        let opt = TargetCalibrationOptions {
            model: CameraModel::OpenCv,
            ..Default::default()
        };
        let c = calibrate_from_targets(&board(), &v, 640, 480, &opt).unwrap();
        assert_eq!(c.views_used, vec![0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11]);
        assert_eq!(c.poses.len(), 11);
        assert!(c.rms_px < 0.16, "{}", c.rms_px);
        assert!((c.camera.params()[0] - 536.0).abs() < 4.0 * c.std_dev[0]);
    }

    #[test]
    fn head_on_views_are_degenerate() {
        let truth = Camera::pinhole(600.0, 600.0, 320.0, 240.0);
        let v = views(&truth, 0.1, 0.0, 4);
        let e =
            calibrate_from_targets(&board(), &v, 640, 480, &TargetCalibrationOptions::default())
                .unwrap_err();
        assert_eq!(e, TargetCalibrationError::Degenerate);
        assert_eq!(
            calibrate_from_targets(
                &board(),
                &v[..2],
                640,
                480,
                &TargetCalibrationOptions::default()
            )
            .unwrap_err(),
            TargetCalibrationError::TooFewViews(2)
        );
    }
}
