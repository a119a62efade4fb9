//! Choosing the camera model: the simplest model that explains the data. Each
//! candidate ([`AUTO_CANDIDATES`]) is fitted by a full bundle adjustment of the
//! finished model, all under one noise model, and the Bayesian information
//! criterion `N ln(SSE / N) + k ln N` (N residuals, k intrinsic parameters;
//! Schwarz 1978) weighs the fit against the number of parameters; a model must also
//! lower the inlier RMSE by [`MIN_RMSE_GAIN`] over every simpler one. With several
//! cameras, each is judged on its own photos.

use crate::mapper::{
    adjust_model, median_in_place, Adjustment, MapperImage, MapperOptions, NoiseModel,
    Reconstruction,
};
use nalgebra::{DMatrix, DVector, Vector2};
use parallax_bundle::{LinearSolver, Loss, ParameterPrior};
use parallax_geometry::{Camera, CameraModel};
use rayon::prelude::*;

/// The models `auto` chooses among, simplest first: the perspective models and the
/// equidistant fisheye models with one focal, which a lens whose distortion is a
/// polynomial in the angle (a fisheye or wide-angle lens) fits with fewer terms. A
/// fisheye model must gain [`MIN_RMSE_GAIN`] over every perspective model with as
/// many parameters, too: on a narrow field the two families agree to the noise.
/// (OPENCV_FISHEYE's four terms and FOV: ask for them by name.)
pub const AUTO_CANDIDATES: [CameraModel; 7] = [
    CameraModel::SimplePinhole,
    CameraModel::Pinhole,
    CameraModel::SimpleRadial,
    CameraModel::Radial,
    CameraModel::OpenCv,
    CameraModel::SimpleRadialFisheye,
    CameraModel::RadialFisheye,
];

/// One candidate's fit.
#[derive(Clone, Debug)]
pub struct CameraModelFit {
    pub model: CameraModel,
    /// Intrinsic parameters refined, over all cameras.
    pub parameters: usize,
    pub rmse_px: f64,
    /// RMSE in pixels over the observations within the mapper's reprojection-error
    /// bound in every fit, weighted by the first fit's scale weights (its shape
    /// whitening left out, so that the fits compare in pixels): what
    /// [`MIN_RMSE_GAIN`] compares.
    pub inlier_rmse_px: f64,
    pub bic: f64,
    /// Why the model could not be chosen whatever its BIC (e.g. a second focal length
    /// the data do not determine).
    pub excluded: Option<String>,
}

/// The standard deviation of the aspect ratio `fy / fx` above which models with two
/// focal lengths are not chosen: the data then do not determine the second focal,
/// and fitting it trades the focal against the poses (a ring of cameras around an
/// object: a 17 % error in fx, measured on the Middlebury temple).
pub const MAX_ASPECT_SIGMA: f64 = 0.01;

/// The least relative gain in inlier RMSE a model must show over every simpler
/// candidate (fewer parameters) to be chosen. The BIC takes the tens of thousands of
/// residuals as independent and accepts parameters whose effect is a hundredth of
/// the noise; such terms explain nothing a pose needs and trade against the focal,
/// the principal point and the poses. A 1 % gain is a systematic pattern of about
/// 14 % of the residual RMS (0.05 px at 0.4 px noise); real lens distortion of a
/// pixel or more at the corners gains far more. Measured without K on Herz-Jesus-P8:
/// RADIAL was chosen by the BIC for a 0.09 % gain, centre error 3.96 mm against
/// 3.44 mm with SIMPLE_PINHOLE; on fountain-P11 PINHOLE for a 0.02 % gain with fy
/// 0.4 % short; tangential distortion for a 0.05 % gain moved the principal point 11 px.
/// With the fits under one noise model, such gains on undistorted photos reach
/// 0.42 % on the shared sets (BENCHMARKS.md), as much as a real second radial term
/// gains (k2 = 0.05 on k1 = -0.25): a lower threshold would not separate them.
pub const MIN_RMSE_GAIN: f64 = 0.01;

/// The model a reconstruction is grown with when `model` is asked for: one focal
/// length for the models with two (PINHOLE → SIMPLE_PINHOLE, OPENCV and FULL_OPENCV
/// → RADIAL, OPENCV_FISHEYE and FOV → RADIAL_FISHEYE), which are fitted once the model is
/// finished ([`refit_camera`]). Freed from the first pair on, a second focal trades
/// against the poses while few images fix it: two cameras whose first pair starts
/// one focal 33 % off ended mirrored (rotations 178° off) with PINHOLE, and with
/// OPENCV, in two of three such sets. FOV, a model for wide-angle lenses, is grown
/// as the equidistant fisheye, whose angle polynomial follows a wide field where a
/// perspective polynomial folds over.
pub fn growth_model(model: CameraModel) -> CameraModel {
    match model {
        CameraModel::Pinhole => CameraModel::SimplePinhole,
        CameraModel::OpenCv | CameraModel::FullOpenCv => CameraModel::Radial,
        CameraModel::OpenCvFisheye | CameraModel::Fov => CameraModel::RadialFisheye,
        other => other,
    }
}

/// The family a model's distortion belongs to: terms carry over between models of
/// one family, not between families.
#[derive(Clone, Copy, PartialEq, Eq)]
enum DistortionFamily {
    /// Polynomial in the perspective radius (SIMPLE_PINHOLE … OPENCV).
    Perspective,
    /// Polynomial in the angle from the axis (the fisheye models).
    Equidistant,
    Fov,
}

fn family(model: CameraModel) -> DistortionFamily {
    if model.is_fisheye() {
        DistortionFamily::Equidistant
    } else if model == CameraModel::Fov {
        DistortionFamily::Fov
    } else {
        DistortionFamily::Perspective
    }
}

/// `cam` converted to `model`: focal(s), principal point and the distortion terms
/// the target shares with it (same family, see [`refit_camera`]); the others start
/// at zero (FOV's omega at 1e-3). Across families the distortion is dropped: for a
/// camera whose distortion is not yet known (a start).
pub fn convert_camera(cam: &Camera, model: CameraModel) -> Camera {
    let (fx, fy) = (cam.fx(), cam.fy());
    let pp = cam.principal_point();
    // The family's terms: the angle polynomial's k1..k4, or the perspective radius's
    // k1, k2, k3 with FULL_OPENCV's rational k4, k5, k6; OPENCV's tangential p1, p2.
    let mut k = [0.0; 6];
    let mut tangential = [0.0; 2];
    if family(cam.model) == family(model) {
        let e = cam.extra_params();
        match cam.model {
            CameraModel::OpenCv => {
                k[..2].copy_from_slice(&e[..2]);
                tangential.copy_from_slice(&e[2..4]);
            }
            CameraModel::FullOpenCv => {
                k[..2].copy_from_slice(&e[..2]);
                tangential.copy_from_slice(&e[2..4]);
                k[2..6].copy_from_slice(&e[4..8]);
            }
            _ => k[..e.len()].copy_from_slice(e),
        }
    }
    let [p1, p2] = tangential;
    let f = 0.5 * (fx + fy);
    let params: Vec<f64> = match model {
        CameraModel::SimplePinhole => vec![f, pp.x, pp.y],
        CameraModel::Pinhole => vec![fx, fy, pp.x, pp.y],
        CameraModel::SimpleRadial | CameraModel::SimpleRadialFisheye => {
            vec![f, pp.x, pp.y, k[0]]
        }
        CameraModel::Radial | CameraModel::RadialFisheye => vec![f, pp.x, pp.y, k[0], k[1]],
        CameraModel::OpenCv => vec![fx, fy, pp.x, pp.y, k[0], k[1], p1, p2],
        CameraModel::FullOpenCv => vec![
            fx, fy, pp.x, pp.y, k[0], k[1], p1, p2, k[2], k[3], k[4], k[5],
        ],
        CameraModel::OpenCvFisheye => vec![fx, fy, pp.x, pp.y, k[0], k[1], k[2], k[3]],
        CameraModel::Fov => {
            let w = if cam.model == CameraModel::Fov {
                k[0]
            } else {
                1e-3
            };
            vec![fx, fy, pp.x, pp.y, w]
        }
    };
    Camera::new(model, cam.width, cam.height, &params).expect("parameter count matches the model")
}

/// `cam` as `model`, mapping rays to the same pixels as closely as the model can:
/// [`convert_camera`] within a family (exact where the target has every term of
/// `cam`), and across families (a perspective fit to a fisheye, say) the target's
/// focal(s) and distortion fitted by Levenberg–Marquardt to where `cam` puts a grid of
/// rays over its image, the principal point kept.
pub fn refit_camera(cam: &Camera, model: CameraModel) -> Camera {
    let start = convert_camera(cam, model);
    if family(cam.model) == family(model) {
        return start;
    }
    let pp = cam.principal_point();
    let (w, h) = if cam.width > 0 && cam.height > 0 {
        (cam.width as f64, cam.height as f64)
    } else {
        (2.0 * pp.x.abs().max(1.0), 2.0 * pp.y.abs().max(1.0))
    };
    const GRID: usize = 16;
    let samples: Vec<(nalgebra::Vector3<f64>, nalgebra::Vector2<f64>)> = (0..=GRID)
        .flat_map(|i| (0..=GRID).map(move |j| (i, j)))
        .filter_map(|(i, j)| {
            let px = nalgebra::Vector2::new(
                w * i as f64 / GRID as f64 - 0.5,
                h * j as f64 / GRID as f64 - 0.5,
            );
            let ray = cam.unproject(&px).ok()?;
            Some((nalgebra::Vector3::new(ray.x, ray.y, 1.0), px))
        })
        .collect();
    // Focal(s) and distortion are fitted; the principal point is where both models
    // put the axis.
    let free: Vec<usize> = (0..model.num_params())
        .filter(|&i| !matches!(model.param_names()[i], "cx" | "cy"))
        .collect();
    let cost = |c: &Camera| -> f64 {
        samples
            .iter()
            .map(|(x, px)| c.project(x).map_or(1e12, |p| (p - px).norm_squared()))
            .sum()
    };
    let mut best = start;
    let mut best_cost = cost(&best);
    let mut lambda = 1e-6;
    for _ in 0..50 {
        let n = free.len();
        let mut jtj = nalgebra::DMatrix::<f64>::zeros(n, n);
        let mut jtr = nalgebra::DVector::<f64>::zeros(n);
        for (x, px) in &samples {
            let Some(pr) = best.project_with_jacobians(x) else {
                continue;
            };
            let r = pr.pixel - px;
            for (a, &ia) in free.iter().enumerate() {
                let ja = pr.d_params.column(ia);
                jtr[a] += ja.dot(&r);
                for (b, &ib) in free.iter().enumerate() {
                    jtj[(a, b)] += ja.dot(&pr.d_params.column(ib));
                }
            }
        }
        let mut improved = false;
        while lambda < 1e6 {
            let mut damped = jtj.clone();
            for a in 0..n {
                damped[(a, a)] += lambda * jtj[(a, a)].max(1e-12);
            }
            let Some(step) = damped.lu().solve(&(-&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let mut params = best.params().to_vec();
            for (a, &i) in free.iter().enumerate() {
                params[i] += step[a];
            }
            if let Ok(c) = Camera::new(model, cam.width, cam.height, &params) {
                let c_cost = cost(&c);
                if c_cost < best_cost {
                    let small = best_cost - c_cost < 1e-12 * (1.0 + best_cost);
                    best = c;
                    best_cost = c_cost;
                    lambda = (lambda * 0.1).max(1e-9);
                    improved = !small;
                    break;
                }
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    best
}

/// How far `cam` is from a pinhole camera at the corners of its image: the largest
/// `|r_d / r_u - 1|` over the four corners, `r_d` the corner's distance from the
/// principal point in focal units and `r_u` that of its undistorted ray (infinite
/// where a corner cannot be unprojected). Zero for a pinhole; the equidistant
/// fisheye of `parallax demo --fisheye 300` (122° across) gives 0.70.
pub fn corner_distortion(cam: &Camera) -> f64 {
    let pp = cam.principal_point();
    let (w, h) = (cam.width as f64, cam.height as f64);
    [(0.0, 0.0), (w, 0.0), (0.0, h), (w, h)]
        .into_iter()
        .map(|(x, y)| {
            let px = nalgebra::Vector2::new(x, y);
            let d = nalgebra::Vector2::new((x - pp.x) / cam.fx(), (y - pp.y) / cam.fy());
            match cam.unproject(&px) {
                Ok(u) if u.norm() > 1e-12 => (d.norm() / u.norm() - 1.0).abs(),
                Ok(_) => 0.0,
                Err(_) => f64::INFINITY,
            }
        })
        .fold(0.0, f64::max)
}

/// The [`corner_distortion`] of a camera chosen by `auto` from which a model grown
/// with a perspective camera is grown again as a fisheye ([`growth_model`]'s
/// RADIAL_FISHEYE counterpart, SIMPLE_RADIAL_FISHEYE), and the better kept: beyond
/// it, the perspective camera that grew the model may not have followed the lens
/// (rendered fisheyes 160° and 183° across came out with focals 13–15 % off and
/// rotations 2–5° off). Perspective lenses below it (barrel distortion of 5–10 % at the corners) are
/// grown once.
pub const FISHEYE_TRIAL_MIN_DISTORTION: f64 = 0.1;

/// Which parameters of `cam` bundle adjustment refines: all but the principal
/// point, which is refined (under the prior) only when `principal_point` is set.
pub fn free_intrinsics(cam: &Camera, principal_point: bool) -> Vec<bool> {
    cam.model
        .param_names()
        .iter()
        .map(|n| principal_point || !matches!(*n, "cx" | "cy"))
        .collect()
}

/// Priors holding each principal point near its image centre, with standard
/// deviation `sigma_fraction` of the image's longer side and shape `loss`.
pub fn principal_point_priors(
    cameras: &[Camera],
    sigma_fraction: f64,
    loss: Loss,
) -> Vec<ParameterPrior> {
    let mut v = Vec::new();
    for (c, cam) in cameras.iter().enumerate() {
        let sigma = sigma_fraction * cam.width.max(cam.height) as f64;
        for (k, n) in cam.model.param_names().iter().enumerate() {
            let mean = match *n {
                "cx" => cam.width as f64 / 2.0,
                "cy" => cam.height as f64 / 2.0,
                _ => continue,
            };
            v.push(ParameterPrior {
                camera: c,
                parameter: k,
                mean,
                sigma,
                loss,
            });
        }
    }
    v
}

/// The final adjustment of a finished model, in place (intrinsics refined as `opt`
/// says); returns the solved problem.
fn adjust_finished(
    rec: &mut Reconstruction,
    images: &[MapperImage],
    opt: &MapperOptions,
    noise: Option<&NoiseModel>,
) -> parallax_bundle::BundleProblem {
    adjust_model(
        images,
        &mut rec.cameras,
        &mut rec.poses,
        &rec.order,
        rec.points.iter_mut(),
        opt,
        &Adjustment {
            noise,
            ..Adjustment::finished(50)
        },
    )
}

/// Bundle-adjusts a finished model (intrinsics refined as `opt` says); returns, per
/// observation (in the model's point and observation order, which adjustment keeps),
/// its squared residual, the adjustment's weight and its camera.
fn adjust(
    rec: &mut Reconstruction,
    images: &[MapperImage],
    opt: &MapperOptions,
    noise: Option<&NoiseModel>,
) -> Residuals {
    let problem = adjust_finished(rec, images, opt, noise);
    let mut out = Residuals::default();
    for o in &problem.observations {
        let c = problem.image_camera[o.image];
        let xc = problem.poses[o.image].transform_point(&problem.points[o.point]);
        let r2 = problem.cameras[c]
            .project(&xc)
            .map_or(1e6, |p| (p - o.pixel).norm_squared().min(1e6));
        out.squared.push(r2);
        out.weight.push(o.weight * o.weight);
        out.camera.push(c);
    }
    out
}

/// Per-observation results of one adjustment.
#[derive(Default)]
struct Residuals {
    squared: Vec<f64>,
    weight: Vec<f64>,
    camera: Vec<usize>,
}

/// The outcome of [`select_camera_model`].
#[derive(Clone, Debug)]
pub struct CameraModelSelection {
    /// Each candidate fitted to every camera at once, judged over all observations
    /// (candidate order).
    pub fits: Vec<CameraModelFit>,
    /// Per camera (the model's camera order): each candidate judged over that
    /// camera's own observations, and the one chosen for it.
    pub cameras: Vec<CameraSelection>,
}

/// One camera's choice: the candidates judged over its observations.
#[derive(Clone, Debug)]
pub struct CameraSelection {
    /// Each candidate (candidate order), over this camera's observations: refitted
    /// for it alone where the cameras are judged apart.
    pub fits: Vec<CameraModelFit>,
    /// Index into `fits` of the model the camera gets.
    pub chosen: usize,
    /// Observations of the camera in the model (none: the model does not use it,
    /// and it takes the model chosen for all).
    pub observations: usize,
    /// The camera's intrinsics are held as given ([`MapperOptions::held_cameras`]):
    /// it keeps its model, and `fits` and `chosen` do not apply to it.
    pub held: bool,
}

impl CameraModelSelection {
    /// The fit chosen for camera `c`.
    pub fn chosen(&self, c: usize) -> &CameraModelFit {
        let s = &self.cameras[c];
        &s.fits[s.chosen]
    }
}

/// The most cameras in use for which [`select_camera_model`] judges each camera
/// apart (a refit per camera and candidate); beyond that, one model for all.
pub const MAX_CAMERAS_JUDGED_APART: usize = 4;

/// Observations up to which [`select_camera_model`] fits its candidates side by
/// side; beyond, one after the other, since each fit holds its own copy of the
/// model and its Jacobians.
pub const PARALLEL_FITS_MAX_OBSERVATIONS: usize = 1_000_000;

/// Fits every candidate model to `rec` and chooses the one with the lowest BIC
/// among those the data determine and that gain [`MIN_RMSE_GAIN`] over every
/// simpler one; `rec` becomes the chosen fit.
///
/// Where several cameras take part (up to [`MAX_CAMERAS_JUDGED_APART`]), each is
/// then judged on its own observations: every candidate is refitted for that
/// camera alone, the others keeping the model chosen for all, so that one lens's
/// distortion neither earns parameters for a camera whose photos do not need them
/// nor is diluted by the other cameras' photos. The cameras' choices are then
/// adjusted together. Cameras held as given ([`MapperOptions::held_cameras`]) keep
/// their model and take no part in the choice.
///
/// A second focal length must be determined: with SIMPLE_PINHOLE and PINHOLE among
/// the candidates, the profile of the cost along the aspect ratio `a = fy / fx`
/// between the two fits (quadratic: `chi2(1) - chi2(a*) = (a* - 1)^2 / sigma_a^2`,
/// residuals scaled by the PINHOLE fit's noise) gives `sigma_a`; above
/// [`MAX_ASPECT_SIGMA`] the models with two focals are excluded.
pub fn select_camera_model(
    rec: &mut Reconstruction,
    images: &[MapperImage],
    candidates: &[CameraModel],
    opt: &MapperOptions,
) -> CameraModelSelection {
    let pp = crate::mapper::free_principal_points(&rec.order, images, rec.cameras.len(), opt, true);
    // One noise model for every fit, so that each fit minimises the same cost of the
    // same observations and their costs compare (a nested model cannot fit worse).
    let noise = NoiseModel::of(rec, images, opt);
    // The fits side by side where their memory allows: each adjustment is
    // deterministic on its own, so this changes nothing but the time (one
    // adjustment alone does not keep every core busy).
    let fit = |&model: &CameraModel| {
        let mut r = rec.clone();
        r.cameras = (r.cameras.iter().enumerate())
            .map(|(c, cam)| {
                if opt.refines_camera(c) {
                    refit_camera(cam, model)
                } else {
                    cam.clone()
                }
            })
            .collect();
        let res = adjust(&mut r, images, opt, Some(&noise));
        (r, res)
    };
    let side_by_side = rec.num_observations() <= PARALLEL_FITS_MAX_OBSERVATIONS;
    let (adjusted, residuals): (Vec<Reconstruction>, Vec<Residuals>) = if side_by_side {
        candidates.par_iter().map(fit).unzip()
    } else {
        candidates.iter().map(fit).unzip()
    };
    if residuals.is_empty() {
        return CameraModelSelection {
            fits: Vec::new(),
            cameras: Vec::new(),
        };
    }
    // Every fit is judged under the same weights (the first fit's).
    let weight = residuals[0].weight.clone();
    let camera = residuals[0].camera.clone();
    let bound = opt.max_reproj_error * opt.max_reproj_error;
    let observations: Vec<usize> = (0..rec.cameras.len())
        .map(|c| camera.iter().filter(|&&k| k == c).count())
        .collect();
    // A camera held as given in the model anchors the aspect ratio: see `choose`.
    let aspect_anchored =
        (0..rec.cameras.len()).any(|c| !opt.refines_camera(c) && observations[c] > 0);
    let judge = |fits: &[(&Reconstruction, &Residuals)], cams: &[usize]| {
        let mine: Vec<usize> = (0..camera.len())
            .filter(|&o| cams.contains(&camera[o]))
            .collect();
        // The observations within the bound in every fit, so that the fits compare.
        let common: Vec<bool> = (mine.iter())
            .map(|&o| fits.iter().all(|(_, r)| r.squared[o] <= bound))
            .collect();
        let evidence: Vec<Evidence> = fits
            .iter()
            .map(|(a, r)| {
                let (mut sse, mut n, mut inlier, mut total) = (0.0, 0usize, 0.0, 0.0);
                for (&o, &common) in mine.iter().zip(&common) {
                    sse += r.squared[o];
                    n += 2;
                    if common {
                        inlier += weight[o] * r.squared[o];
                        total += weight[o];
                    }
                }
                Evidence {
                    model: a.cameras[cams[0]].model,
                    parameters: (cams.iter())
                        .map(|&c| {
                            free_intrinsics(&a.cameras[c], pp[c])
                                .iter()
                                .filter(|&&b| b)
                                .count()
                        })
                        .sum(),
                    sse,
                    n,
                    inlier_rmse_px: (inlier / total.max(1e-300)).sqrt(),
                    aspect_deviation: (cams.iter())
                        .map(|&c| (a.cameras[c].fy() / a.cameras[c].fx() - 1.0).abs())
                        .fold(0.0, f64::max),
                }
            })
            .collect();
        choose(&evidence, aspect_anchored)
    };
    let used: Vec<usize> = (0..rec.cameras.len())
        .filter(|&c| observations[c] > 0 && opt.refines_camera(c))
        .collect();
    if used.is_empty() {
        return CameraModelSelection {
            fits: Vec::new(),
            cameras: Vec::new(),
        };
    }
    let all: Vec<(&Reconstruction, &Residuals)> = adjusted.iter().zip(&residuals).collect();
    let (fits, uniform) = judge(&all, &used);
    let apart = used.len() > 1 && used.len() <= MAX_CAMERAS_JUDGED_APART;
    let mut cameras: Vec<CameraSelection> = (0..rec.cameras.len())
        .map(|c| {
            let fits = if opt.refines_camera(c) {
                judge(&all, &[c]).0
            } else {
                Vec::new()
            };
            CameraSelection {
                fits,
                chosen: uniform,
                observations: observations[c],
                held: !opt.refines_camera(c),
            }
        })
        .collect();
    let mut best = adjusted[uniform].clone();
    if apart {
        let base = &adjusted[uniform];
        let mut chosen_cameras = base.cameras.clone();
        for &c in &used {
            // Camera `c` refitted as each candidate, the others as chosen for all.
            // (The fit for all is converged under the same noise model: it stands.)
            let refit = |k: usize| {
                (k != uniform).then(|| {
                    let mut r = base.clone();
                    r.cameras[c] = convert_camera(&adjusted[k].cameras[c], candidates[k]);
                    let res = adjust(&mut r, images, opt, Some(&noise));
                    (r, res)
                })
            };
            let refits: Vec<Option<(Reconstruction, Residuals)>> = if side_by_side {
                (0..candidates.len()).into_par_iter().map(refit).collect()
            } else {
                (0..candidates.len()).map(refit).collect()
            };
            let fits_c: Vec<(&Reconstruction, &Residuals)> = (refits.iter().enumerate())
                .map(|(k, f)| match f {
                    Some((r, res)) => (r, res),
                    None => (base, &residuals[k]),
                })
                .collect();
            let (fits, chosen) = judge(&fits_c, &[c]);
            chosen_cameras[c] = fits_c[chosen].0.cameras[c].clone();
            cameras[c].fits = fits;
            cameras[c].chosen = chosen;
        }
        if cameras.iter().any(|s| s.chosen != uniform) {
            best.cameras = chosen_cameras;
            adjust_finished(&mut best, images, opt, Some(&noise));
        }
    }
    *rec = best;
    rec.update_point_errors(images);
    CameraModelSelection { fits, cameras }
}

/// What one candidate's fit shows over a set of observations.
struct Evidence {
    model: CameraModel,
    parameters: usize,
    /// Sum of squared residuals (px²) and number of residuals (2 per observation).
    sse: f64,
    n: usize,
    /// See [`CameraModelFit::inlier_rmse_px`].
    inlier_rmse_px: f64,
    /// Largest |fy / fx - 1| over the cameras.
    aspect_deviation: f64,
}

/// The rule of [`select_camera_model`] over one set of observations: returns the
/// fits (in candidate order) and the index of the chosen one.
///
/// `aspect_anchored`: a camera held as given takes part in the model. A common
/// stretch of every image along y then no longer trades against the poses (the
/// held camera's aspect ratio pins it), so a second focal need not gain
/// [`MIN_RMSE_GAIN`] over SIMPLE_PINHOLE: a determined aspect ratio and the BIC
/// decide. On quarter-size Herz-Jesus-P8 as a rig (K given to half the photos, the
/// other half at half size and estimated), SIMPLE_PINHOLE lost about 0.6 % of inlier
/// RMSE to PINHOLE and left the cameras 19.7 mm off against 4.3 mm with PINHOLE.
fn choose(evidence: &[Evidence], aspect_anchored: bool) -> (Vec<CameraModelFit>, usize) {
    let mut fits: Vec<CameraModelFit> = evidence
        .iter()
        .map(|e| {
            let n = e.n.max(1) as f64;
            CameraModelFit {
                model: e.model,
                parameters: e.parameters,
                rmse_px: (e.sse / (n / 2.0)).sqrt(),
                inlier_rmse_px: e.inlier_rmse_px,
                bic: n * (e.sse / n).max(1e-300).ln() + e.parameters as f64 * n.ln(),
                excluded: None,
            }
        })
        .collect();
    let position = |m: CameraModel| evidence.iter().position(|e| e.model == m);
    if let (Some(s1), Some(s2)) = (
        position(CameraModel::SimplePinhole),
        position(CameraModel::Pinhole),
    ) {
        let (e1, e2) = (&evidence[s1], &evidence[s2]);
        let sigma2 = e2.sse / e2.n.max(1) as f64;
        let chi2 = (e1.sse - e2.sse) / sigma2.max(1e-300);
        // No evidence for a second focal at all counts as undetermined too.
        let sigma_a = if chi2 > 1.0 {
            e2.aspect_deviation / chi2.sqrt()
        } else {
            f64::INFINITY
        };
        if sigma_a.is_nan() || sigma_a > MAX_ASPECT_SIGMA {
            let why = if sigma_a.is_finite() {
                format!(
                    "the aspect ratio fy/fx is not determined (its standard deviation is {:.2} %, above {:.0} %)",
                    100.0 * sigma_a,
                    100.0 * MAX_ASPECT_SIGMA
                )
            } else {
                format!(
                    "the aspect ratio fy/fx is not determined: a second focal length does not lower the cost by one noise variance (|fy/fx - 1| = {:.3} % in PINHOLE's fit)",
                    100.0 * e2.aspect_deviation
                )
            };
            for f in fits.iter_mut().filter(|f| !f.model.single_focal()) {
                f.excluded = Some(why.clone());
            }
        }
    }
    // Every parameter beyond the simplest model must earn its place, and a fisheye
    // model its family over the perspective models with as many parameters.
    let mut by_size: Vec<usize> = (0..fits.len()).collect();
    by_size.sort_by_key(|&k| (fits[k].parameters, fits[k].model.is_fisheye()));
    for &k in &by_size {
        if fits[k].excluded.is_some() {
            continue;
        }
        let simpler_than_k = |j: usize| {
            fits[j].parameters < fits[k].parameters
                || (fits[k].model.is_fisheye()
                    && !fits[j].model.is_fisheye()
                    && fits[j].parameters == fits[k].parameters)
        };
        let Some(simpler) = (0..fits.len())
            .filter(|&j| fits[j].excluded.is_none() && simpler_than_k(j))
            .min_by(|&a, &b| fits[a].inlier_rmse_px.total_cmp(&fits[b].inlier_rmse_px))
        else {
            continue;
        };
        let gain = 1.0 - fits[k].inlier_rmse_px / fits[simpler].inlier_rmse_px;
        let aspect_only = aspect_anchored
            && fits[k].model == CameraModel::Pinhole
            && fits[simpler].model == CameraModel::SimplePinhole;
        if gain.is_nan() || gain <= 0.0 || (gain < MIN_RMSE_GAIN && !aspect_only) {
            let name = fits[simpler].model.name();
            fits[k].excluded = Some(if gain > 0.0 {
                format!(
                    "it lowers the inlier RMSE by only {:.2} % from {name}'s (at least {:.0} % needed: smaller gains trade against the poses)",
                    100.0 * gain,
                    100.0 * MIN_RMSE_GAIN
                )
            } else {
                format!("it does not lower the inlier RMSE below {name}'s")
            });
        }
    }
    let chosen = (0..fits.len())
        .filter(|&k| fits[k].excluded.is_none())
        .min_by(|&a, &b| fits[a].bic.total_cmp(&fits[b].bic))
        .unwrap_or(0);
    (fits, chosen)
}

/// Standard deviations of one camera's intrinsics: formal
/// ([`intrinsics_uncertainty`]) or over the images ([`intrinsics_jackknife`]).
#[derive(Clone, Debug, PartialEq)]
pub struct IntrinsicsUncertainty {
    /// Of the focal length, relative to it; `f64::INFINITY` where the views do not
    /// determine it (two views with coplanar optical axes, forward motion).
    pub focal: f64,
    /// Of the principal point `(cx, cy)`, in pixels; `None` where the adjustment
    /// holds it. The formal one counts the prior, and comes near the prior's own
    /// where the views do not fix a coordinate: cameras that all turn about one axis
    /// (an orbit at one height) leave the principal point's offset along it to trade
    /// with a common tilt.
    pub principal_point: Option<[f64; 2]>,
    /// Of each free distortion parameter (the model's other intrinsics: `k`,
    /// `k1`, `p1`, `omega`, ...), by its COLMAP name, in the model's order;
    /// `f64::INFINITY` where the views do not determine it. Empty for a pinhole.
    pub distortion: Vec<(&'static str, f64)>,
    /// Of the focal length, relative to it, under smooth errors of each image's
    /// keypoints of [`SYSTEMATIC_FIELD_PX`] RMS ([`SmoothErrorFields`]):
    /// what a configuration near a critical one (axes nearly parallel, nearly
    /// meeting) turns a twentieth of a pixel into; `f64::INFINITY` beyond 50 %.
    /// `None` for the jackknife.
    pub focal_systematic: Option<f64>,
    /// Of the principal point, in pixels, under the same smooth errors; `None` where
    /// the adjustment holds it, and for the jackknife.
    pub principal_point_systematic: Option<[f64; 2]>,
}

impl IntrinsicsUncertainty {
    /// The focal's relative standard deviation under both independent and smooth
    /// per-image errors: `hypot(focal, focal_systematic)`, the formal one alone where
    /// there is no systematic one (the jackknife's).
    pub fn focal_total(&self) -> f64 {
        self.focal_systematic
            .map_or(self.focal, |s| self.focal.hypot(s))
    }

    /// The principal point's standard deviations (pixels) under both kinds of
    /// error, `hypot` per coordinate as [`Self::focal_total`]; `None` where the
    /// adjustment holds it.
    pub fn principal_point_total(&self) -> Option<[f64; 2]> {
        self.principal_point
            .map(|pp| match self.principal_point_systematic {
                Some(s) => [pp[0].hypot(s[0]), pp[1].hypot(s[1])],
                None => pp,
            })
    }
}

/// The size (RMS over an image's keypoints, pixels) of the smooth per-image errors
/// that [`IntrinsicsUncertainty::focal_systematic`] assumes: what real lenses and
/// features leave beside independent noise. Session 9 measured the smooth part of
/// each Strecha photo's residuals against its reference at 0.11–0.13 px over 16 x
/// 12 cells (the noise alone 0.05); the quadratic fields here, fitted to our own
/// residuals, 0.01–0.03 px beyond the noise. A renderer's aliasing left less than
/// 0.005 px visible and moved a telephoto survey's focal by 35 %.
pub const SYSTEMATIC_FIELD_PX: f64 = 0.05;

/// How firmly a finished model's observations fix each camera's intrinsics: the
/// Gauss–Newton covariance of the adjusted model (H&Z §5.2.3, A6.4;
/// [`parallax_bundle::intrinsics_covariance`]) scaled by `σ²`, the variance of the
/// whitened residuals per coordinate (a robust estimate), with the principal
/// point's prior taken at its stated strength: a Gaussian of
/// `opt.principal_point_prior` of the longer side, against residuals of variance
/// `σ²`. (The adjustment weighs the prior against residuals of unit variance, which
/// holds it harder where keypoints are more precise than a pixel: on an orbit at
/// one height it held the principal point at the image centre, and a profile of
/// the cost under that prior reported the focal determined to 0.015 % when it was
/// 0.21 % off.) A principal point whose standard deviation comes near its prior's is held
/// by the prior, not by the views: cameras that all turn about one axis leave its
/// offset along it to trade with a common tilt. A focal whose relative standard
/// deviation exceeds 50 % is not determined (`f64::INFINITY`: two views with
/// coplanar optical axes, forward motion). `None` where the focal is held (given
/// intrinsics). These are formal, for independent errors. Beside them
/// (`focal_systematic`, `principal_point_systematic`), the same adjustment's
/// response to smooth per-image errors ([`SmoothErrorFields`] of
/// [`SYSTEMATIC_FIELD_PX`]): what near-critical views make of errors too consistent
/// to show in the residuals. Neither covers every systematic error (the reference's
/// disagreement on the Strecha photos lies 4–12 of the two together away,
/// BENCHMARKS.md).
pub fn intrinsics_uncertainty(
    rec: &Reconstruction,
    images: &[MapperImage],
    opt: &MapperOptions,
) -> Vec<Option<IntrinsicsUncertainty>> {
    let mut base = adjust_finished(&mut rec.clone(), images, opt, None);
    let mut s2: Vec<f64> = base
        .observations
        .iter()
        .map(|o| base.whitened_squared_residual(o))
        .collect();
    // The median of a chi-square with 2 degrees of freedom is 1.386 variances.
    let sigma2 = median_in_place(&mut s2) / 1.386;
    if !(sigma2.is_finite() && sigma2 > 0.0) {
        return vec![None; base.cameras.len()];
    }
    for pr in &mut base.camera_priors {
        pr.sigma /= sigma2.sqrt();
        pr.loss = Loss::Trivial;
    }
    let fields = SmoothErrorFields::new(&base);
    let reduce = |g: &[Vector2<f64>]| fields.responses(g);
    let sensitivity = parallax_bundle::intrinsics_sensitivity(&base, LinearSolver::Auto, &reduce);
    (0..base.cameras.len())
        .map(|c| {
            let cam = &base.cameras[c];
            let names = cam.model.param_names();
            // Free parameters in the covariance's order.
            let free: Vec<usize> = (0..names.len())
                .filter(|&k| base.camera_free[c][k])
                .collect();
            let focal: Vec<usize> = (0..free.len())
                .filter(|&i| free[i] < cam.model.focal_count())
                .collect();
            if focal.is_empty() || !base.image_camera.contains(&c) {
                return None;
            }
            let pp_free = free.iter().any(|&k| matches!(names[k], "cx" | "cy"));
            let distortion_free: Vec<&'static str> = free
                .iter()
                .filter(|&&k| k >= cam.model.extra_start())
                .map(|&k| names[k])
                .collect();
            let Some(sens) = &sensitivity[c] else {
                return Some(IntrinsicsUncertainty {
                    focal: f64::INFINITY,
                    principal_point: pp_free.then_some([f64::INFINITY; 2]),
                    distortion: distortion_free
                        .iter()
                        .map(|&n| (n, f64::INFINITY))
                        .collect(),
                    focal_systematic: Some(f64::INFINITY),
                    principal_point_systematic: pp_free.then_some([f64::INFINITY; 2]),
                });
            };
            let cov = &sens.covariance;
            // The mean focal's variance: the mean of the focal block.
            let n = focal.len() as f64;
            let var: f64 = focal
                .iter()
                .flat_map(|&i| focal.iter().map(move |&j| cov[(i, j)]))
                .sum::<f64>()
                / (n * n);
            let rel = (sigma2 * var).sqrt() / cam.mean_focal();
            // A free parameter's index in the covariance, by name.
            let index = |name: &str| (0..free.len()).find(|&i| names[free[i]] == name);
            let sd = |name: &str| {
                index(name).map_or(f64::INFINITY, |i| {
                    let s = (sigma2 * cov[(i, i)]).sqrt();
                    if s.is_finite() {
                        s
                    } else {
                        f64::INFINITY
                    }
                })
            };
            // A spread under the fields: the norm of the responses to them.
            let spread =
                |r: &[f64]| SYSTEMATIC_FIELD_PX * r.iter().map(|r| r * r).sum::<f64>().sqrt();
            let systematic_sd =
                |name: &str| index(name).map_or(f64::INFINITY, |i| spread(&sens.influence[i]));
            // The mean focal's responses to the fields.
            let responses = focal.iter().fold(vec![0.0; fields.len()], |mut acc, &i| {
                acc.iter_mut()
                    .zip(&sens.influence[i])
                    .for_each(|(a, r)| *a += r / n);
                acc
            });
            let systematic = spread(&responses) / cam.mean_focal();
            Some(IntrinsicsUncertainty {
                focal: if rel <= 0.5 { rel } else { f64::INFINITY },
                principal_point: pp_free.then(|| [sd("cx"), sd("cy")]),
                distortion: distortion_free.iter().map(|&n| (n, sd(n))).collect(),
                focal_systematic: Some(if systematic <= 0.5 {
                    systematic
                } else {
                    f64::INFINITY
                }),
                principal_point_systematic: pp_free
                    .then(|| [systematic_sd("cx"), systematic_sd("cy")]),
            })
        })
        .collect()
}

/// Smooth error fields on each image's keypoints, of unit RMS over its observations
/// and drawn independently per image: a quadratic in the image coordinates for each
/// axis (12 terms: the offset; the linear terms, which a rotation and the depth take
/// up; and the quadratic ones, of which a tilt's keystone is made), each with
/// variance 1/12 over an orthonormal basis of the image's observations. A parameter's
/// responses to the basis fields ([`SmoothErrorFields::responses`], from its
/// influence, [`parallax_bundle::intrinsics_sensitivity`]) give its standard
/// deviation under such errors: their norm. Förstner's (1987) sensitivity to
/// undetected model errors, for one family of them: the formal covariance assumes
/// each keypoint's error independent, which near a critical configuration hides how
/// far a consistent pattern too small to see in the residuals moves the intrinsics.
pub struct SmoothErrorFields {
    /// Per image with enough observations: their indices in the problem, and the
    /// basis fields over them (rows: x then y of each; columns: the fields, each
    /// scaled to its share of the variance).
    images: Vec<(Vec<usize>, DMatrix<f64>)>,
}

impl SmoothErrorFields {
    const TERMS: usize = 12;

    /// The fields over the observations of `p`, each image's coordinates centred and
    /// scaled by half its diagonal.
    pub fn new(p: &parallax_bundle::BundleProblem) -> Self {
        let mut by_image: Vec<Vec<usize>> = vec![Vec::new(); p.poses.len()];
        for (k, o) in p.observations.iter().enumerate() {
            by_image[o.image].push(k);
        }
        let images = (by_image.into_iter().enumerate())
            .filter(|(_, obs)| obs.len() >= Self::TERMS)
            .map(|(i, obs)| {
                let cam = &p.cameras[p.image_camera[i]];
                let (w, h) = (cam.width as f64, cam.height as f64);
                let scale = 0.5 * w.hypot(h);
                let mut basis = DMatrix::<f64>::zeros(2 * obs.len(), Self::TERMS);
                for (r, &k) in obs.iter().enumerate() {
                    let px = p.observations[k].pixel;
                    let (u, v) = ((px.x - 0.5 * w) / scale, (px.y - 0.5 * h) / scale);
                    for (m, x) in [1.0, u, v, u * u, u * v, v * v].into_iter().enumerate() {
                        basis[(2 * r, m)] = x;
                        basis[(2 * r + 1, 6 + m)] = x;
                    }
                }
                // An orthonormal basis of the fields over these observations: a field
                // of unit RMS per observation is sqrt(N) times a unit vector of it,
                // and each of the 12 carries a twelfth of the variance.
                let q = basis.qr().q() * (obs.len() as f64 / Self::TERMS as f64).sqrt();
                (obs, q)
            })
            .collect();
        Self { images }
    }

    /// How many basis fields there are (12 per image).
    pub fn len(&self) -> usize {
        Self::TERMS * self.images.len()
    }

    /// Whether no image has enough observations for its fields.
    pub fn is_empty(&self) -> bool {
        self.images.is_empty()
    }

    /// A parameter's first-order responses to each basis field, from each
    /// observation's influence on it (indexed like the problem's observations).
    /// Linear in the influence; their norm is the parameter's standard deviation
    /// under the fields.
    pub fn responses(&self, influence: &[Vector2<f64>]) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.len());
        for (obs, q) in &self.images {
            let g = DVector::from_iterator(
                2 * obs.len(),
                obs.iter().flat_map(|&k| [influence[k].x, influence[k].y]),
            );
            out.extend(q.tr_mul(&g).iter());
        }
        out
    }
}

/// The jackknife standard deviations of each camera's mean focal length (relative
/// to it) and principal point (pixels) over the registered images (Quenouille 1956,
/// Tukey 1958): the model re-adjusted without each group of images in turn (at most
/// `max_groups` groups, images dealt round robin in registration order),
/// `sqrt((g - 1) / g * sum (x_i - x_mean)^2)`. Unlike [`intrinsics_uncertainty`], it
/// does not assume the images' errors independent: structure one image's photo
/// carries and the others do not shows as spread. `None` where the focal is held,
/// or a camera has fewer than three groups; the principal point `None` where the
/// adjustments hold it.
pub fn intrinsics_jackknife(
    rec: &Reconstruction,
    images: &[MapperImage],
    opt: &MapperOptions,
    max_groups: usize,
) -> Vec<Option<IntrinsicsUncertainty>> {
    let noise = NoiseModel::of(rec, images, opt);
    let g = rec.order.len().min(max_groups);
    // Per camera and group: the mean focal, where it is free the principal point,
    // and the free distortion parameters.
    type Sample = (f64, Option<[f64; 2]>, Vec<(&'static str, f64)>);
    let mut samples: Vec<Vec<Sample>> = vec![Vec::new(); rec.cameras.len()];
    if g >= 3 && opt.refine_intrinsics {
        for k in 0..g {
            let mut left_out = vec![false; images.len()];
            for (_, &i) in (rec.order.iter().enumerate()).filter(|(j, _)| j % g == k) {
                left_out[i] = true;
            }
            let mut r = rec.clone();
            for (pose, _) in r.poses.iter_mut().zip(&left_out).filter(|(_, &l)| l) {
                *pose = None;
            }
            r.order.retain(|&i| !left_out[i]);
            for p in &mut r.points {
                p.observations.retain(|&(i, _)| !left_out[i as usize]);
            }
            r.points.retain(|p| p.observations.len() >= 2);
            let solved = adjust_finished(&mut r, images, opt, Some(&noise));
            for (c, cam) in r.cameras.iter().enumerate() {
                if opt.refines_camera(c) && r.order.iter().any(|&i| images[i].camera == c) {
                    let names = cam.model.param_names();
                    let pp_free = (0..names.len())
                        .any(|q| matches!(names[q], "cx" | "cy") && solved.camera_free[c][q]);
                    let pp = cam.principal_point();
                    let distortion = (cam.model.extra_start()..names.len())
                        .filter(|&q| solved.camera_free[c][q])
                        .map(|q| (names[q], cam.params()[q]))
                        .collect();
                    samples[c].push((
                        cam.mean_focal(),
                        pp_free.then_some([pp.x, pp.y]),
                        distortion,
                    ));
                }
            }
        }
    }
    // The jackknife standard deviation of values `x`.
    let spread = |x: &[f64]| {
        let n = x.len() as f64;
        let mean = x.iter().sum::<f64>() / n;
        let ss: f64 = x.iter().map(|v| (v - mean) * (v - mean)).sum();
        ((n - 1.0) / n * ss).sqrt()
    };
    samples
        .iter()
        .zip(&rec.cameras)
        .map(|(v, cam)| {
            if v.len() < 3 {
                return None;
            }
            let focals: Vec<f64> = v.iter().map(|s| s.0).collect();
            let pps: Option<Vec<[f64; 2]>> = v.iter().map(|s| s.1).collect();
            // The distortion parameters every group freed.
            let distortion = v[0]
                .2
                .iter()
                .enumerate()
                .filter(|(q, (n, _))| v.iter().all(|s| s.2.get(*q).is_some_and(|d| d.0 == *n)))
                .map(|(q, (n, _))| (*n, spread(&v.iter().map(|s| s.2[q].1).collect::<Vec<_>>())))
                .collect();
            Some(IntrinsicsUncertainty {
                focal_systematic: None,
                principal_point_systematic: None,
                focal: spread(&focals) / cam.mean_focal(),
                principal_point: pps
                    .map(|p| [0, 1].map(|a| spread(&p.iter().map(|q| q[a]).collect::<Vec<_>>()))),
                distortion,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapper::Point3D;
    use nalgebra::{Vector2, Vector3};
    use parallax_synthetic as synth;

    /// A finished model of a synthetic scene seen through `truth` with 0.3 px noise,
    /// its camera starting as a SIMPLE_RADIAL with k = 0.
    fn model(truth: &Camera, seed: u64) -> (Reconstruction, Vec<MapperImage>) {
        model_of(std::slice::from_ref(truth), 8, seed)
    }

    /// As [`model`], with `views` views on a 60° arc, view `i` taken by camera
    /// `i % truths.len()`, each camera starting from its truth's focal 2 % long.
    fn model_of(truths: &[Camera], views: usize, seed: u64) -> (Reconstruction, Vec<MapperImage>) {
        let mut rng = synth::rng(seed);
        let s = synth::multi_view(&mut rng, views, 400, 0.0, 60.0);
        let mut images: Vec<MapperImage> = (0..views)
            .map(|i| MapperImage::new(format!("{i}"), i % truths.len()))
            .collect();
        let mut points = Vec::new();
        for x in &s.points {
            let mut obs = Vec::new();
            for (i, pose) in s.cam_from_world.iter().enumerate() {
                if let Some(px) = truths[i % truths.len()].project(&pose.transform_point(x)) {
                    let n = Vector3::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng), 0.0)
                        * 0.3;
                    obs.push((i as u32, images[i].keypoints.len() as u32));
                    images[i].keypoints.push(px + n.xy());
                }
            }
            points.push(Point3D {
                xyz: *x,
                observations: obs,
                error: 0.0,
            });
        }
        let cameras = truths
            .iter()
            .map(|truth| {
                let start = convert_camera(truth, CameraModel::SimpleRadial);
                let mut start = convert_camera(&start, CameraModel::SimplePinhole);
                start.params_mut()[0] *= 1.02;
                convert_camera(&start, CameraModel::SimpleRadial)
            })
            .collect();
        let rec = Reconstruction {
            cameras,
            poses: s.cam_from_world.iter().map(|p| Some(*p)).collect(),
            points,
            order: (0..views).collect(),
        };
        (rec, images)
    }

    /// Mapper options that refine the intrinsics.
    fn refining() -> MapperOptions {
        MapperOptions {
            refine_intrinsics: true,
            ..Default::default()
        }
    }

    /// Over 8 noise draws (seeds from `seed`) of [`model`] through `pinhole`, each
    /// adjusted as a SIMPLE_PINHOLE: the RMS relative focal error, and `measure` of
    /// each adjusted draw.
    fn spread_over_draws(
        pinhole: &Camera,
        seed: u64,
        opt: &MapperOptions,
        measure: impl Fn(&Reconstruction, &[MapperImage]) -> f64,
    ) -> (f64, Vec<f64>) {
        let (mut sq, mut measured) = (0.0, Vec::new());
        for k in 0..8 {
            let (mut rec, images) = model(pinhole, seed + k);
            rec.cameras = vec![convert_camera(&rec.cameras[0], CameraModel::SimplePinhole)];
            adjust(&mut rec, &images, opt, None);
            let err = rec.cameras[0].mean_focal() / pinhole.mean_focal() - 1.0;
            sq += err * err;
            measured.push(measure(&rec, &images));
        }
        ((sq / 8.0).sqrt(), measured)
    }

    /// The radial distortion's formal uncertainty matches its spread over noise
    /// draws, and grows where the views leave it free: keypoints only near the
    /// image centre, where a radial term of the third order has nothing to act on.
    #[test]
    fn distortion_uncertainty_matches_the_spread_and_grows_near_the_centre() {
        let truth = Camera::new(
            CameraModel::SimpleRadial,
            640,
            480,
            &[554.0, 320.0, 240.0, -0.1],
        )
        .unwrap();
        let opt = refining();
        let k_sigma = |rec: &Reconstruction, images: &[MapperImage]| {
            let u = intrinsics_uncertainty(rec, images, &opt)[0]
                .clone()
                .unwrap();
            assert_eq!(u.distortion.len(), 1, "{u:?}");
            assert_eq!(u.distortion[0].0, "k");
            u.distortion[0].1
        };
        let (mut sq, mut sigmas) = (0.0, Vec::new());
        for seed in 0..8 {
            let (mut rec, images) = model(&truth, 40 + seed);
            adjust(&mut rec, &images, &opt, None);
            sq += (rec.cameras[0].params()[3] + 0.1).powi(2);
            sigmas.push(k_sigma(&rec, &images));
        }
        let spread = (sq / 8.0).sqrt();
        let sigma = sigmas.iter().sum::<f64>() / 8.0;
        eprintln!("k: spread over draws {spread:.2e}, formal {sigma:.2e}");
        assert!(
            spread > 0.5 * sigma && spread < 2.0 * sigma,
            "spread {spread} vs formal {sigma} ({sigmas:?})"
        );
        // Only the keypoints within 60 px of the centre (a tenth of the focal).
        let (mut rec, images) = model(&truth, 40);
        let centre = Vector2::new(320.0, 240.0);
        for p in &mut rec.points {
            p.observations.retain(|&(i, f)| {
                (images[i as usize].keypoints[f as usize] - centre).norm() < 60.0
            });
        }
        rec.points.retain(|p| p.observations.len() >= 2);
        adjust(&mut rec, &images, &opt, None);
        let near = k_sigma(&rec, &images);
        eprintln!("k near the centre only: formal {near:.2e}");
        // Measured: ±0.10, as large as k itself, against ±0.0056 over the whole
        // image: the views do not tell this lens from a pinhole, and the
        // uncertainty says so.
        assert!(
            near > 10.0 * sigma && near > 0.05,
            "near the centre {near} vs {sigma}"
        );
    }

    /// A camera whose focal is held (`focal_held`, a camera held at its focal prior)
    /// keeps its focal and principal point exactly while its distortion is refined;
    /// without it the focal moves.
    #[test]
    fn a_held_focal_keeps_the_principal_point_and_refines_the_distortion() {
        let truth = Camera::new(
            CameraModel::SimpleRadial,
            640,
            480,
            &[554.0, 326.0, 236.5, -0.1],
        )
        .unwrap();
        let opt = MapperOptions {
            refine_principal_point: true,
            focal_held: vec![true],
            ..refining()
        };
        // Started with k = 0 and the focal 2 % long; the principal point at the truth.
        let (mut rec, images) = model(&truth, 7);
        let start = rec.cameras[0].params().to_vec();
        adjust(&mut rec, &images, &opt, None);
        let p = rec.cameras[0].params();
        assert_eq!(p[0], start[0], "{p:?}");
        assert_eq!((p[1], p[2]), (326.0, 236.5), "{p:?}");
        // The same pixels at the held focal: k times 1.02 squared.
        let k = -0.1 * 1.02f64.powi(2);
        assert!((p[3] - k).abs() < 0.01, "k {} against {k}", p[3]);

        let (mut free, images) = model(&truth, 7);
        adjust(&mut free, &images, &refining(), None);
        let f = free.cameras[0].params()[0];
        assert!((f / 554.0 - 1.0).abs() < 0.005, "free focal {f}");
    }

    /// The focal's formal uncertainty matches the spread of the focal over noise
    /// draws (8 views on a 60° arc, 0.3 px), and two views whose optical axes meet
    /// (coplanar: the focal is not determined by them, Sturm 1997) say so.
    #[test]
    fn focal_uncertainty_matches_the_spread_and_flags_two_views() {
        let opt = MapperOptions {
            refine_principal_point: true,
            ..refining()
        };
        let pinhole =
            Camera::new(CameraModel::SimplePinhole, 640, 480, &[554.0, 320.0, 240.0]).unwrap();
        let (spread, sigmas) = spread_over_draws(&pinhole, 100, &opt, |rec, images| {
            intrinsics_uncertainty(rec, images, &opt)[0]
                .clone()
                .unwrap()
                .focal
        });
        let sigma = sigmas.iter().sum::<f64>() / 8.0;
        eprintln!("focal: spread over draws {spread:.2e}, formal uncertainty {sigma:.2e}");
        // Eight draws estimate a spread to about ±25 %.
        assert!(
            spread > 0.5 * sigma && spread < 2.0 * sigma,
            "spread {spread} vs formal {sigma} ({sigmas:?})"
        );
        assert!(sigma < 0.01, "{sigma}");

        // Two views at one height, both looking at the scene's centre.
        let (rec, images) = looking_model(
            &pinhole,
            &[Vector3::new(-4.0, 0.0, -9.0), Vector3::new(4.0, 0.0, -9.0)],
            9,
        );
        let two = intrinsics_uncertainty(&rec, &images, &refining())[0]
            .clone()
            .unwrap()
            .focal;
        eprintln!("two views with meeting axes: formal uncertainty {two:.3}");
        assert!(two > 0.05, "two views with meeting axes: {two}");
    }

    /// A finished model of cameras at `centres`, all looking at the origin (upright:
    /// their x axes horizontal), around 400 points near it, each seen by at least two,
    /// through `truth` with 0.3 px noise.
    fn looking_model(
        truth: &Camera,
        centres: &[Vector3<f64>],
        seed: u64,
    ) -> (Reconstruction, Vec<MapperImage>) {
        let mut rng = synth::rng(seed);
        let look = |c: &Vector3<f64>| {
            let z = -c.normalize();
            let x = Vector3::new(0.0, 1.0, 0.0).cross(&z).normalize();
            let y = z.cross(&x);
            let r = nalgebra::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
            parallax_geometry::Rigid3::from_rt(&r, &(-(r * c)))
        };
        let poses: Vec<_> = centres.iter().map(look).collect();
        posed_model(truth, &poses, 1.0, &mut rng)
    }

    /// A finished model of cameras at `poses` and around 400 points near the origin
    /// (a Gaussian of 1.5, times `relief` along z), each seen by at least two,
    /// through `truth` with 0.3 px noise.
    fn posed_model(
        truth: &Camera,
        poses: &[parallax_geometry::Rigid3],
        relief: f64,
        rng: &mut synth::SceneRng,
    ) -> (Reconstruction, Vec<MapperImage>) {
        let mut images: Vec<MapperImage> = (0..poses.len())
            .map(|i| MapperImage::new(format!("{i}"), 0))
            .collect();
        let mut points = Vec::new();
        while points.len() < 400 {
            let x = Vector3::new(
                synth::gaussian(rng),
                synth::gaussian(rng),
                relief * synth::gaussian(rng),
            ) * 1.5;
            let px: Vec<(usize, Vector2<f64>)> = (poses.iter().enumerate())
                .filter_map(|(i, p)| Some((i, truth.project(&p.transform_point(&x))?)))
                .collect();
            if px.len() < 2 {
                continue;
            }
            let mut obs = Vec::new();
            for (i, u) in px {
                let n = Vector2::new(synth::gaussian(rng), synth::gaussian(rng));
                obs.push((i as u32, images[i].keypoints.len() as u32));
                images[i].keypoints.push(u + 0.3 * n);
            }
            points.push(Point3D {
                xyz: x,
                observations: obs,
                error: 0.0,
            });
        }
        let rec = Reconstruction {
            cameras: vec![truth.clone()],
            poses: poses.iter().map(|p| Some(*p)).collect(),
            points,
            order: (0..poses.len()).collect(),
        };
        (rec, images)
    }

    /// `images` with a smooth error field added to each image's keypoints that `rec`
    /// observes, of `rms` pixels RMS over them, drawn as
    /// [`SmoothErrorFields`] assumes: 12 coefficients of variance 1/12 over
    /// an orthonormal basis of the offset, linear and quadratic fields of each axis.
    fn with_smooth_errors(
        rec: &Reconstruction,
        images: &[MapperImage],
        rms: f64,
        rng: &mut synth::SceneRng,
    ) -> Vec<MapperImage> {
        let mut moved = images.to_vec();
        for (i, im) in moved.iter_mut().enumerate() {
            let seen: Vec<usize> = (rec.points.iter())
                .flat_map(|p| p.observations.iter())
                .filter(|o| o.0 as usize == i)
                .map(|o| o.1 as usize)
                .collect();
            let mut basis = DMatrix::<f64>::zeros(2 * seen.len(), 12);
            for (r, &k) in seen.iter().enumerate() {
                let (x, y) = (
                    (im.keypoints[k].x - 320.0) / 400.0,
                    (im.keypoints[k].y - 240.0) / 400.0,
                );
                for (m, v) in [1.0, x, y, x * x, x * y, y * y].into_iter().enumerate() {
                    basis[(2 * r, m)] = v;
                    basis[(2 * r + 1, 6 + m)] = v;
                }
            }
            let a = DVector::from_fn(12, |_, _| synth::gaussian(rng) * rms / 12f64.sqrt());
            let field = basis.qr().q() * a * (seen.len() as f64).sqrt();
            for (r, &k) in seen.iter().enumerate() {
                im.keypoints[k] += Vector2::new(field[2 * r], field[2 * r + 1]);
            }
        }
        moved
    }

    /// The focal's and the principal point's uncertainties under smooth per-image
    /// errors match their spread over such fields (a ring of 12 views at heights ±3),
    /// and near a critical
    /// configuration it says by itself that the views do not fix the focal: nine views
    /// straight down on flat ground, whose keypoints carry smooth errors of 0.1 px.
    #[test]
    fn systematic_uncertainties_match_smooth_errors_and_flag_parallel_axes() {
        let opt = MapperOptions {
            refine_principal_point: true,
            ..refining()
        };
        let truth =
            Camera::new(CameraModel::SimplePinhole, 640, 480, &[554.0, 326.0, 236.5]).unwrap();
        let (mut rec, images) = ring_model(&truth, 12, 3.0, 900);
        adjust(&mut rec, &images, &opt, None);
        let u = intrinsics_uncertainty(&rec, &images, &opt)[0]
            .clone()
            .unwrap();
        let predicted = u.focal_systematic.unwrap() / SYSTEMATIC_FIELD_PX;
        let (rms, mut rng) = (0.5, synth::rng(901));
        const DRAWS: usize = 24;
        let (f0, pp0) = (
            rec.cameras[0].mean_focal(),
            rec.cameras[0].principal_point(),
        );
        let (mut sq, mut sq_pp) = (0.0, [0.0; 2]);
        for _ in 0..DRAWS {
            let moved = with_smooth_errors(&rec, &images, rms, &mut rng);
            let mut r = rec.clone();
            adjust(&mut r, &moved, &opt, None);
            sq += (r.cameras[0].mean_focal() / f0 - 1.0).powi(2) / DRAWS as f64;
            let d = r.cameras[0].principal_point() - pp0;
            for a in 0..2 {
                sq_pp[a] += d[a] * d[a] / DRAWS as f64;
            }
        }
        let spread = sq.sqrt() / rms;
        let pp_predicted = u.principal_point_systematic.unwrap();
        for a in 0..2 {
            let (spread, predicted) =
                (sq_pp[a].sqrt() / rms, pp_predicted[a] / SYSTEMATIC_FIELD_PX);
            eprintln!("principal point {a} per px of smooth error: spread {spread:.3}, predicted {predicted:.3}");
            assert!(
                spread > 0.65 * predicted && spread < 1.5 * predicted,
                "principal point {a}: spread {spread} vs predicted {predicted}"
            );
        }
        eprintln!(
            "focal per px of smooth error: spread {spread:.3e}, predicted {predicted:.3e}; formal {:.3e}",
            u.focal
        );
        // 24 draws estimate a spread to about ±15 %.
        assert!(
            spread > 0.65 * predicted && spread < 1.5 * predicted,
            "spread {spread} vs predicted {predicted}"
        );
        assert!(u.focal_total() < 0.01, "{u:?}");

        let down = nalgebra::Matrix3::identity();
        let poses: Vec<_> = (0..9)
            .map(|i| {
                let c = Vector3::new(1.5 * (i % 3) as f64 - 1.5, 1.5 * (i / 3) as f64 - 1.5, -9.0);
                parallax_geometry::Rigid3::from_rt(&down, &(-(down * c)))
            })
            .collect();
        let (rec, images) = posed_model(&truth, &poses, 0.01, &mut synth::rng(902));
        let images = with_smooth_errors(&rec, &images, 0.1, &mut synth::rng(903));
        let mut rec = rec;
        adjust(&mut rec, &images, &opt, None);
        let u = intrinsics_uncertainty(&rec, &images, &opt)[0]
            .clone()
            .unwrap();
        eprintln!("parallel axes: {u:?}");
        // Tens of percent under smooth errors of a twentieth of a pixel alone (16–35 %
        // over eight draws), and beyond the bound at which a default prior is held.
        assert!(u.focal_systematic.unwrap() > 0.1, "{u:?}");
        assert!(u.focal_total() > 0.5, "{u:?}");
    }

    /// [`looking_model`] of `views` cameras on a circle of radius 9, at heights spread
    /// uniformly over `±height` (0: an orbit at one height).
    fn ring_model(
        truth: &Camera,
        views: usize,
        height: f64,
        seed: u64,
    ) -> (Reconstruction, Vec<MapperImage>) {
        let centres: Vec<_> = (0..views)
            .map(|i| {
                let a = std::f64::consts::TAU * i as f64 / views as f64;
                let h = if views > 1 {
                    height * (2.0 * i as f64 / (views - 1) as f64 - 1.0)
                } else {
                    0.0
                };
                Vector3::new(9.0 * a.sin(), h, -9.0 * a.cos())
            })
            .collect();
        looking_model(truth, &centres, seed)
    }

    /// The principal point's formal uncertainty matches its spread over noise draws
    /// where the views fix it (a ring of 12 views at heights ±3 around the points), as
    /// its jackknife over the views does, and is the prior's where they do not (the
    /// same ring at one height: the height of the principal point trades with a
    /// common tilt); `cx` stays determined.
    #[test]
    fn principal_point_uncertainty_flags_an_orbit_at_one_height() {
        let opt = MapperOptions {
            refine_principal_point: true,
            ..refining()
        };
        let truth =
            Camera::new(CameraModel::SimplePinhole, 640, 480, &[554.0, 326.0, 236.5]).unwrap();
        let prior = opt.principal_point_prior * 640.0;
        let run = |height: f64, seed: u64| {
            let (mut rec, images) = ring_model(&truth, 12, height, seed);
            // Start from the image centre, as the mapper does.
            rec.cameras[0].params_mut()[1] = 320.0;
            rec.cameras[0].params_mut()[2] = 240.0;
            adjust(&mut rec, &images, &opt, None);
            let u = intrinsics_uncertainty(&rec, &images, &opt)[0]
                .clone()
                .unwrap();
            (rec, images, u)
        };
        // 24 draws estimate a spread to about ±15 %; the jackknife over the 12 views
        // of 8 of them, to about ±25 %.
        const DRAWS: usize = 24;
        let (mut sq, mut sigmas, mut jacks) = ([0.0; 2], Vec::new(), Vec::new());
        for k in 0..DRAWS {
            let (rec, images, u) = run(3.0, 400 + k as u64);
            let p = rec.cameras[0].params();
            sq[0] += (p[1] - 326.0).powi(2) / DRAWS as f64;
            sq[1] += (p[2] - 236.5).powi(2) / DRAWS as f64;
            sigmas.push(u.principal_point.unwrap());
            if k < 8 {
                let jack = intrinsics_jackknife(&rec, &images, &opt, 12)[0]
                    .clone()
                    .unwrap();
                jacks.push(jack.principal_point.unwrap());
            }
        }
        for axis in 0..2 {
            let spread = sq[axis].sqrt();
            let sigma = sigmas.iter().map(|s| s[axis]).sum::<f64>() / DRAWS as f64;
            let jack = jacks.iter().map(|s| s[axis]).sum::<f64>() / jacks.len() as f64;
            eprintln!(
                "heights ±3, axis {axis}: spread {spread:.3} px, formal {sigma:.3} px, jackknife {jack:.3} px"
            );
            assert!(
                spread > 0.65 * sigma && spread < 1.5 * sigma,
                "axis {axis}: spread {spread} vs formal {sigma} ({sigmas:?})"
            );
            assert!(
                spread > 0.5 * jack && spread < 2.0 * jack,
                "axis {axis}: spread {spread} vs jackknife {jack} ({jacks:?})"
            );
            assert!(sigma < 0.25 * prior, "axis {axis}: {sigma} px");
        }
        let (rec, _, level) = run(0.0, 500);
        let p = rec.cameras[0].params();
        let pp = level.principal_point.unwrap();
        eprintln!(
            "one height: cx ±{:.3} px, cy ±{:.3} px (prior {prior:.1} px), cy {:.2} (truth 236.5)",
            pp[0], pp[1], p[2]
        );
        assert!(pp[1] > 0.9 * prior && pp[1] <= prior, "{pp:?}");
        assert!(pp[0] < 0.25 * prior, "{pp:?}");
        // What holds it there is the prior: the truth is within its reach.
        assert!((p[2] - 236.5).abs() < pp[1], "{p:?}");
    }

    /// Under independent noise the jackknife over images agrees with the spread of
    /// the focal over noise draws (8 views on a 60° arc, 0.3 px), as the formal
    /// uncertainty does.
    #[test]
    fn focal_jackknife_matches_the_spread_under_independent_noise() {
        let opt = MapperOptions {
            refine_principal_point: true,
            ..refining()
        };
        let pinhole =
            Camera::new(CameraModel::SimplePinhole, 640, 480, &[554.0, 320.0, 240.0]).unwrap();
        let (spread, jacks) = spread_over_draws(&pinhole, 200, &opt, |rec, images| {
            intrinsics_jackknife(rec, images, &opt, 12)[0]
                .clone()
                .unwrap()
                .focal
        });
        let jack = jacks.iter().sum::<f64>() / 8.0;
        eprintln!("focal: spread over draws {spread:.2e}, jackknife {jack:.2e}");
        assert!(
            spread > 0.5 * jack && spread < 2.0 * jack,
            "spread {spread} vs jackknife {jack} ({jacks:?})"
        );
        // Given intrinsics: nothing to measure.
        let (rec, images) = model(&pinhole, 300);
        assert_eq!(
            intrinsics_jackknife(&rec, &images, &MapperOptions::default(), 12),
            vec![None]
        );
    }

    /// A principal point 72 px from the image centre (a cropped photo; 11 standard
    /// deviations of the prior), seen by views that fix it to a few pixels, with
    /// 1 px noise: the heavy-tailed prior lets the adjustment put it where the
    /// views do, where a Gaussian prior of the same width holds it back. A
    /// principal point at the centre stays there under both.
    #[test]
    fn off_centre_principal_point_is_not_held_back() {
        let opt = |loss| MapperOptions {
            refine_principal_point: true,
            principal_point_prior_loss: loss,
            ..refining()
        };
        let pp_error = |truth: [f64; 2], loss| {
            let cam = Camera::new(
                CameraModel::SimplePinhole,
                640,
                480,
                &[554.0, truth[0], truth[1]],
            )
            .unwrap();
            let (mut rec, mut images) = model(&cam, 31);
            // Noise of 1 px in all (0.3 px from `model`, 0.95 px more here).
            let mut rng = synth::rng(32);
            for im in &mut images {
                for k in &mut im.keypoints {
                    *k += nalgebra::Vector2::new(
                        synth::gaussian(&mut rng),
                        synth::gaussian(&mut rng),
                    ) * 0.95;
                }
            }
            let mut start = convert_camera(&rec.cameras[0], CameraModel::SimplePinhole);
            start.params_mut()[1] = 320.0;
            start.params_mut()[2] = 240.0;
            rec.cameras = vec![start];
            adjust(&mut rec, &images, &opt(loss), None);
            let p = rec.cameras[0].params();
            ((p[1] - truth[0]).powi(2) + (p[2] - truth[1]).powi(2)).sqrt()
        };
        let off = [384.0, 208.0];
        let (heavy, gaussian) = (
            pp_error(off, MapperOptions::default().principal_point_prior_loss),
            pp_error(off, Loss::Trivial),
        );
        let (heavy0, gaussian0) = (
            pp_error(
                [320.0, 240.0],
                MapperOptions::default().principal_point_prior_loss,
            ),
            pp_error([320.0, 240.0], Loss::Trivial),
        );
        eprintln!(
            "principal point 72 px off-centre: error {heavy:.2} px (Gaussian prior {gaussian:.2}); at the centre: {heavy0:.2} px ({gaussian0:.2})"
        );
        assert!(heavy < 0.35 * gaussian, "{heavy} vs Gaussian {gaussian}");
        assert!(heavy < 2.0, "{heavy}");
        assert!(
            heavy0 < 3.0 && (heavy0 - gaussian0).abs() < 1.0,
            "{heavy0} vs {gaussian0}"
        );
    }

    /// Worst distance, over a grid of pixels of `a`'s image, between where `a`
    /// and `b` put the same rays.
    fn worst_mapping_gap(a: &Camera, b: &Camera) -> f64 {
        let mut worst = 0f64;
        for i in 0..=20 {
            for j in 0..=20 {
                let px = Vector2::new(
                    a.width as f64 * i as f64 / 20.0,
                    a.height as f64 * j as f64 / 20.0,
                );
                let ray = a.unproject(&px).unwrap();
                worst = worst.max((b.image_from_normalized(&ray) - px).norm());
            }
        }
        worst
    }

    /// A camera refitted to a model of another distortion family maps the rays of
    /// its image to nearly the same pixels (where dropping the distortion is off
    /// by tens of pixels), and within a family the terms carry over exactly.
    #[test]
    fn refit_camera_reproduces_the_mapping_across_families() {
        let barrel = Camera::new(
            CameraModel::Radial,
            640,
            480,
            &[400.0, 322.0, 238.0, -0.2, 0.03],
        )
        .unwrap();
        let equidistant = Camera::new(
            CameraModel::SimpleRadialFisheye,
            640,
            480,
            &[350.0, 320.0, 240.0, 0.02],
        )
        .unwrap();
        let fov = Camera::new(
            CameraModel::Fov,
            640,
            480,
            &[380.0, 380.0, 320.0, 240.0, 0.8],
        )
        .unwrap();
        for (cam, target, within) in [
            (&barrel, CameraModel::RadialFisheye, 1.5),
            (&barrel, CameraModel::Fov, 4.0),
            (&equidistant, CameraModel::Radial, 10.0),
            (&equidistant, CameraModel::OpenCv, 10.0),
            (&equidistant, CameraModel::Fov, 0.6),
            (&fov, CameraModel::RadialFisheye, 0.1),
        ] {
            let refit = refit_camera(cam, target);
            let dropped = convert_camera(cam, target);
            let (gap, dropped_gap) = (
                worst_mapping_gap(cam, &refit),
                worst_mapping_gap(cam, &dropped),
            );
            eprintln!(
                "{} -> {}: {gap:.3} px (distortion dropped: {dropped_gap:.1} px) {refit:?}",
                cam.model, target
            );
            assert!(gap < within, "{} -> {target}: {gap} px", cam.model);
            assert!(dropped_gap > 10.0 * gap, "{dropped_gap} vs {gap}");
            assert_eq!(refit.principal_point(), cam.principal_point());
        }
        let four = Camera::new(
            CameraModel::OpenCvFisheye,
            640,
            480,
            &[350.0, 350.0, 320.0, 240.0, 0.02, -0.01, 0.0, 0.0],
        )
        .unwrap();
        let two = refit_camera(&four, CameraModel::RadialFisheye);
        assert_eq!(two.params(), &[350.0, 320.0, 240.0, 0.02, -0.01]);
        assert!(worst_mapping_gap(&four, &two) < 1e-9);
        assert_eq!(refit_camera(&two, CameraModel::OpenCvFisheye), four);
    }

    /// A scene that fills a wide field: 6 views a metre apart, turned by up to 10°,
    /// among 600 points up to 70° off their axis, seen through `truth` with 0.3 px
    /// noise; the cameras start as in [`model`].
    fn wide_model(truth: &Camera, seed: u64) -> (Reconstruction, Vec<MapperImage>) {
        use rand::Rng;
        let mut rng = synth::rng(seed);
        let views = 6;
        let poses: Vec<parallax_geometry::Rigid3> = (0..views)
            .map(|i| {
                let axis = Vector3::new(
                    rng.random_range(-0.17..0.17),
                    rng.random_range(-0.17..0.17),
                    rng.random_range(-0.05..0.05),
                );
                let r = *nalgebra::Rotation3::from_scaled_axis(axis).matrix();
                let c = Vector3::new(i as f64 - 2.5, rng.random_range(-0.3..0.3), 0.0);
                parallax_geometry::Rigid3::from_rt(&r, &(-(r * c)))
            })
            .collect();
        let mut images: Vec<MapperImage> = (0..views)
            .map(|i| MapperImage::new(format!("{i}"), 0))
            .collect();
        let mut points = Vec::new();
        while points.len() < 600 {
            let (theta, phi) = (
                rng.random_range(0.0f64..70f64.to_radians()),
                rng.random_range(0.0..std::f64::consts::TAU),
            );
            let depth = rng.random_range(4.0..12.0);
            let x = Vector3::new(
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ) * depth;
            let seen: Vec<(usize, Vector2<f64>)> = (poses.iter().enumerate())
                .filter_map(|(i, p)| {
                    let px = truth.project(&p.transform_point(&x))?;
                    let inside = (0.0..truth.width as f64).contains(&px.x)
                        && (0.0..truth.height as f64).contains(&px.y);
                    inside.then_some((i, px))
                })
                .collect();
            if seen.len() < 3 {
                continue;
            }
            let mut obs = Vec::new();
            for (i, px) in seen {
                let n = Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng)) * 0.3;
                obs.push((i as u32, images[i].keypoints.len() as u32));
                images[i].keypoints.push(px + n);
            }
            points.push(Point3D {
                xyz: x,
                observations: obs,
                error: 0.0,
            });
        }
        let mut start = convert_camera(truth, CameraModel::SimpleRadial);
        start.params_mut()[0] *= 1.02;
        let rec = Reconstruction {
            cameras: vec![start],
            poses: poses.into_iter().map(Some).collect(),
            points,
            order: (0..views).collect(),
        };
        (rec, images)
    }

    /// An equidistant lens with a wide field is given a fisheye model by `auto`,
    /// with its focal; photos through a perspective lens keep a perspective model
    /// (`picks_the_simplest_model_that_explains_the_data`).
    #[test]
    fn auto_gives_a_fisheye_lens_a_fisheye_model() {
        let opt = refining();
        let fisheye = Camera::new(
            CameraModel::SimpleRadialFisheye,
            640,
            480,
            &[330.0, 320.0, 240.0, 0.03],
        )
        .unwrap();
        let (mut rec, images) = wide_model(&fisheye, 2);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
        assert_eq!(fits[k].model, CameraModel::SimpleRadialFisheye, "{fits:?}");
        let c = &rec.cameras[0];
        assert!((c.fx() / 330.0 - 1.0).abs() < 0.005, "{c:?}");
        assert!((c.extra_params()[0] - 0.03).abs() < 0.01, "{c:?}");
        assert!(worst_mapping_gap(&fisheye, c) < 1.0, "{c:?}");
        // A wide perspective lens on the same scene keeps a perspective model.
        let wide = Camera::new(
            CameraModel::SimpleRadial,
            640,
            480,
            &[330.0, 320.0, 240.0, -0.04],
        )
        .unwrap();
        let (mut rec, images) = wide_model(&wide, 2);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
        assert_eq!(fits[k].model, CameraModel::SimpleRadial, "{fits:?}");
        assert!(worst_mapping_gap(&wide, &rec.cameras[0]) < 1.0);
    }

    /// Real decentering distortion (several pixels at the corners) is kept.
    #[test]
    fn keeps_tangential_distortion_the_data_show() {
        let opt = refining();
        let decentred = Camera::new(
            CameraModel::OpenCv,
            640,
            480,
            &[554.0, 554.0, 320.0, 240.0, 0.0, 0.0, 0.006, -0.004],
        )
        .unwrap();
        let (mut rec, images) = model(&decentred, 5);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
        assert_eq!(fits[k].model, CameraModel::OpenCv, "{fits:?}");
        let p = rec.cameras[0].params();
        assert!(
            (p[6] - 0.006).abs() < 0.001 && (p[7] + 0.004).abs() < 0.001,
            "{p:?}"
        );
    }

    #[test]
    fn picks_the_simplest_model_that_explains_the_data() {
        let opt = refining();
        let pinhole =
            Camera::new(CameraModel::SimplePinhole, 640, 480, &[554.0, 320.0, 240.0]).unwrap();
        let (mut rec, images) = model(&pinhole, 1);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
        assert_eq!(fits[k].model, CameraModel::SimplePinhole, "{fits:?}");
        let c = &rec.cameras[0];
        assert!((c.mean_focal() / 554.0 - 1.0).abs() < 0.003, "{c:?}");
        // Non-square pixels (fy/fx = 0.97) are determined by these views: PINHOLE
        // is eligible and chosen, with both focals right.
        let aspect = Camera::new(
            CameraModel::Pinhole,
            640,
            480,
            &[560.0, 543.2, 320.0, 240.0],
        )
        .unwrap();
        let (mut rec, images) = model(&aspect, 4);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
        // The second focal is determined and earns its place; distortion, absent
        // here, gains nothing and is excluded.
        for f in fits {
            assert_eq!(
                f.excluded.is_some(),
                !matches!(f.model, CameraModel::SimplePinhole | CameraModel::Pinhole),
                "{fits:?}"
            );
        }
        assert_eq!(fits[k].model, CameraModel::Pinhole, "{fits:?}");
        let c = &rec.cameras[0];
        assert!(
            (c.fx() / 560.0 - 1.0).abs() < 0.003 && (c.fy() / 543.2 - 1.0).abs() < 0.003,
            "{c:?}"
        );
        // Barrel distortion: a radial model is needed and found.
        let radial = Camera::new(
            CameraModel::SimpleRadial,
            640,
            480,
            &[554.0, 320.0, 240.0, -0.3],
        )
        .unwrap();
        let (mut rec, images) = model(&radial, 2);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
        assert!(
            matches!(
                fits[k].model,
                CameraModel::SimpleRadial | CameraModel::Radial
            ),
            "{fits:?}"
        );
        assert!(fits[0].rmse_px > 1.1 * fits[k].rmse_px, "{fits:?}");
        let c = convert_camera(&rec.cameras[0], CameraModel::Radial);
        assert!((c.params()[3] + 0.3).abs() < 0.02, "{c:?}");
    }

    /// Distortion that a pinhole explains to within 0.15 px over the observed rays
    /// (k = -0.012, the focal absorbing most of it; 0.3 px noise), which the BIC
    /// alone would model, is left out.
    #[test]
    fn leaves_out_distortion_below_the_noise() {
        let opt = refining();
        let faint = Camera::new(
            CameraModel::SimpleRadial,
            640,
            480,
            &[554.0, 320.0, 240.0, -0.012],
        )
        .unwrap();
        let (mut rec, images) = model(&faint, 6);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
        let bic_best = (0..fits.len())
            .min_by(|&a, &b| fits[a].bic.total_cmp(&fits[b].bic))
            .unwrap();
        assert_ne!(fits[bic_best].model, CameraModel::SimplePinhole, "{fits:?}");
        assert_eq!(fits[k].model, CameraModel::SimplePinhole, "{fits:?}");
        // What the pinhole leaves unexplained, over the observed rays.
        let c = &rec.cameras[0];
        let mut worst = 0f64;
        for px in images.iter().flat_map(|im| &im.keypoints) {
            let ray = faint.unproject(px).unwrap();
            worst = worst.max((c.image_from_normalized(&ray) - px).norm());
        }
        assert!(worst < 0.15, "{worst} px ({c:?})");
    }

    /// Two cameras in one model, one with barrel distortion and one without: each
    /// is judged on its own photos and gets its own model, the distortion found
    /// where it is.
    #[test]
    fn each_camera_gets_the_model_its_photos_need() {
        let opt = refining();
        let truths = [
            Camera::new(
                CameraModel::SimpleRadial,
                640,
                480,
                &[554.0, 320.0, 240.0, -0.25],
            )
            .unwrap(),
            Camera::new(CameraModel::SimplePinhole, 800, 600, &[700.0, 400.0, 300.0]).unwrap(),
        ];
        let (mut rec, images) = model_of(&truths, 12, 7);
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        let chosen: Vec<CameraModel> = (0..2).map(|c| sel.chosen(c).model).collect();
        eprintln!("two cameras: {chosen:?}, {:?}", rec.cameras);
        assert!(
            matches!(chosen[0], CameraModel::SimpleRadial | CameraModel::Radial),
            "{sel:?}"
        );
        assert_eq!(chosen[1], CameraModel::SimplePinhole, "{sel:?}");
        assert_eq!(rec.cameras[0].model, chosen[0]);
        assert_eq!(rec.cameras[1].model, chosen[1]);
        let k = convert_camera(&rec.cameras[0], CameraModel::Radial).params()[3];
        assert!((k + 0.25).abs() < 0.02, "{:?}", rec.cameras[0]);
        for (c, t) in rec.cameras.iter().zip(&truths) {
            assert!(
                (c.mean_focal() / t.mean_focal() - 1.0).abs() < 0.005,
                "{c:?}"
            );
        }
    }

    /// A rig with one camera given and held (`held_cameras`), the other estimated:
    /// the held one comes out exactly as given and takes no part in the choice; the
    /// estimated one, whose pixels are 0.2 % taller than wide, gets a second focal
    /// even where it gains less than `MIN_RMSE_GAIN`, since the held camera pins the
    /// aspect ratio that the poses would otherwise absorb.
    #[test]
    fn a_held_camera_stays_as_given_and_anchors_the_aspect_ratio() {
        let truths = [
            Camera::new(
                CameraModel::Pinhole,
                640,
                480,
                &[554.0, 555.1, 320.0, 240.0],
            )
            .unwrap(),
            Camera::new(
                CameraModel::Pinhole,
                800,
                600,
                &[700.0, 701.4, 400.0, 300.0],
            )
            .unwrap(),
        ];
        let (mut rec, images) = model_of(&truths, 12, 11);
        rec.cameras[0] = truths[0].clone();
        let opt = MapperOptions {
            held_cameras: vec![true, false],
            ..refining()
        };
        let sel = select_camera_model(&mut rec, &images, &AUTO_CANDIDATES, &opt);
        eprintln!("held and estimated: {:?}", rec.cameras);
        assert_eq!(rec.cameras[0], truths[0]);
        assert!(
            sel.cameras[0].held && sel.cameras[0].fits.is_empty(),
            "{sel:?}"
        );
        assert!(!sel.cameras[1].held);
        assert_eq!(sel.chosen(1).model, CameraModel::Pinhole, "{sel:?}");
        let c = &rec.cameras[1];
        assert_eq!(c.model, CameraModel::Pinhole);
        assert!(
            (c.mean_focal() / truths[1].mean_focal() - 1.0).abs() < 0.002,
            "{c:?}"
        );
        let aspect = |c: &Camera| c.fy() / c.fx();
        assert!((aspect(c) / aspect(&truths[1]) - 1.0).abs() < 3e-4, "{c:?}");
        // The rule itself: a 0.5 % gain in inlier RMSE for a determined aspect
        // ratio earns the second focal only where a held camera anchors it.
        let evidence = |aspect_sse: f64| {
            let n = 20_000;
            let e = |model, parameters, sse: f64, aspect_deviation| Evidence {
                model,
                parameters,
                sse,
                n,
                inlier_rmse_px: (sse / (n / 2) as f64).sqrt(),
                aspect_deviation,
            };
            vec![
                e(CameraModel::SimplePinhole, 3, 1600.0, 0.0),
                e(CameraModel::Pinhole, 4, aspect_sse, 0.002),
                e(CameraModel::SimpleRadial, 4, 1599.9, 0.0),
            ]
        };
        let determined = 1600.0 * 0.995 * 0.995;
        assert_eq!(choose(&evidence(determined), false).1, 0);
        assert_eq!(choose(&evidence(determined), true).1, 1);
        // Not determined (no cost gain worth a noise variance): excluded either way.
        let (fits, chosen) = choose(&evidence(1599.99), true);
        assert_eq!(chosen, 0);
        assert!(fits[1]
            .excluded
            .as_ref()
            .unwrap()
            .contains("not determined"));
    }

    /// Each distortion model is refined from k = 0 to its truth: OPENCV (radial and
    /// tangential) and OPENCV_FISHEYE (equidistant, four terms), reaching the noise
    /// level. The terms trade off against each other (and the focal against the
    /// poses) over a limited field, so the camera is compared by where it maps the
    /// observed rays: within a pixel everywhere (a wrong model is off by tens).
    #[test]
    fn refines_opencv_and_fisheye_distortion() {
        let opt = refining();
        for truth in [
            Camera::new(
                CameraModel::OpenCv,
                640,
                480,
                &[560.0, 548.0, 320.0, 240.0, -0.25, 0.08, 0.002, -0.001],
            )
            .unwrap(),
            Camera::new(
                CameraModel::OpenCvFisheye,
                640,
                480,
                &[400.0, 400.0, 320.0, 240.0, 0.1, -0.05, 0.01, 0.0],
            )
            .unwrap(),
        ] {
            let (mut rec, images) = model(&truth, 3);
            let sel = select_camera_model(&mut rec, &images, &[truth.model], &opt);
            let (fits, k) = (&sel.cameras[0].fits, sel.cameras[0].chosen);
            let c = &rec.cameras[0];
            // 0.3 px per coordinate: RMSE per observation near 0.3 * sqrt(2).
            assert!(fits[k].rmse_px < 0.5, "{}: {fits:?}", truth.model.name());
            let (mut worst, mut sum, mut n) = (0f64, 0.0, 0usize);
            for px in images.iter().flat_map(|im| &im.keypoints) {
                let ray = truth.unproject(px).unwrap();
                let e = (c.image_from_normalized(&ray) - px).norm();
                worst = worst.max(e);
                sum += e;
                n += 1;
            }
            assert!(
                sum / (n as f64) < 0.6,
                "{}: mean {} px ({c:?})",
                truth.model.name(),
                sum / n as f64
            );
            assert!(
                worst < 1.5,
                "{}: {worst} px off ({c:?})",
                truth.model.name()
            );
            assert!((c.fx() / truth.fx() - 1.0).abs() < 0.01, "{c:?}");
        }
    }
}
