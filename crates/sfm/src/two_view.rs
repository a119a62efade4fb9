//! Verified two-view geometry (the first half of the seeds' pipeline, 000 slides
//! 24–43, 003 §5.1): from putative matches estimate E (both cameras known) or F,
//! and H; grow the match set by guided matching along the epipolar lines until it
//! stabilises; classify the pair as COLMAP's two-view geometry does; recover the
//! relative pose and triangulate the inliers.

use nalgebra::{Matrix3, Matrix3x4, Vector2, Vector3};
use parallax_geometry::{Camera, Rigid3};
use parallax_matching::{guided_matches, Candidates};
use parallax_robust::{
    ransac, EssentialEstimator, FundamentalEstimator, HomographyEstimator, RansacOptions,
};
use parallax_solvers as solvers;

/// What kind of geometry relates two images.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Configuration {
    /// Known intrinsics, general motion: E and the relative pose are determined.
    Calibrated,
    /// Unknown intrinsics, general motion: F is determined.
    Uncalibrated,
    /// The inliers lie on (nearly) one plane: H explains them.
    Planar,
    /// Pure rotation (no baseline): H explains the inliers, translation is undetermined.
    Panoramic,
    /// Enough matches but no consistent geometry (or identical images).
    Degenerate,
    /// Too few matches: the images do not overlap.
    Unrelated,
}

impl Configuration {
    pub fn name(self) -> &'static str {
        match self {
            Configuration::Calibrated => "calibrated",
            Configuration::Uncalibrated => "uncalibrated",
            Configuration::Planar => "planar",
            Configuration::Panoramic => "panoramic",
            Configuration::Degenerate => "degenerate",
            Configuration::Unrelated => "unrelated",
        }
    }
}

/// Options of [`estimate_two_view`]. Defaults: 4 px threshold (COLMAP's), at least
/// 15 inliers, E/F ratio 0.95 and H/F ratio 0.8 for the classification (COLMAP's),
/// up to 4 rounds of guided matching with ratio 0.9.
#[derive(Clone, Debug)]
pub struct TwoViewOptions {
    pub threshold: f64,
    pub min_inliers: usize,
    pub min_e_f_inlier_ratio: f64,
    pub max_h_inlier_ratio: f64,
    /// Median triangulation angle (degrees) below which a homography pair is panoramic.
    pub min_triangulation_angle_deg: f64,
    pub guided_rounds: usize,
    pub guided_ratio: f32,
    /// The cameras' focal lengths are known (given), not priors. A homography pair
    /// is then panoramic by its triangulation angle alone; otherwise a pure
    /// rotation is also tried with the focal free ([`rotation_fit`]), since
    /// through a wrong focal a rotation shows parallax. Default false.
    pub focal_known: bool,
    pub seed: u64,
}

impl Default for TwoViewOptions {
    fn default() -> Self {
        Self {
            threshold: 4.0,
            min_inliers: 15,
            min_e_f_inlier_ratio: 0.95,
            max_h_inlier_ratio: 0.8,
            min_triangulation_angle_deg: 1.0,
            guided_rounds: 4,
            guided_ratio: 0.9,
            focal_known: false,
            seed: 0,
        }
    }
}

/// The verified geometry of a pair.
#[derive(Clone, Debug)]
pub struct TwoViewGeometry {
    pub configuration: Configuration,
    pub num_putative: usize,
    /// Inlier matches `(i1, i2)` of the final model.
    pub inliers: Vec<[u32; 2]>,
    /// `x2^T F x1 = 0` in pixels.
    pub f: Option<Matrix3<f64>>,
    pub e: Option<Matrix3<f64>>,
    pub h: Option<Matrix3<f64>>,
    /// `X2 = R X1 + t`, `|t| = 1` (t = 0 for panoramic pairs).
    pub pose: Option<Rigid3>,
    /// Triangulated inliers in the frame of camera 1, with their match index.
    pub points: Vec<(usize, Vector3<f64>)>,
    /// Triangulation angle of each point (degrees).
    pub angles_deg: Vec<f64>,
    pub num_guided_rounds: usize,
    pub warnings: Vec<String>,
}

impl TwoViewGeometry {
    fn empty(config: Configuration, num_putative: usize, why: String) -> Self {
        Self {
            configuration: config,
            num_putative,
            inliers: vec![],
            f: None,
            e: None,
            h: None,
            pose: None,
            points: vec![],
            angles_deg: vec![],
            num_guided_rounds: 0,
            warnings: vec![why],
        }
    }

    pub fn median_triangulation_angle_deg(&self) -> Option<f64> {
        median(&self.angles_deg)
    }
}

/// `ln C(a, b)` by a sum of logarithms.
fn ln_choose(a: usize, b: usize) -> f64 {
    let b = b.min(a - b);
    (0..b)
        .map(|i| ((a - i) as f64).ln() - ((i + 1) as f64).ln())
        .sum()
}

/// `log10` of the number of false alarms of a consensus (Moisan & Stival, "A
/// probabilistic criterion to detect rigid point matches between two images",
/// IJCV 2004): `(n - s) C(n, k) C(k, s) p^(k - s)` for `k` inliers among `n`
/// matches of a model fitted to samples of `s`, where a wrong match fits a given
/// model with probability `p`. Below 0, fewer than one such consensus is expected
/// by chance among all the models a search could try.
pub fn log10_nfa(n: usize, k: usize, s: usize, p: f64) -> f64 {
    if k <= s || n <= s {
        return f64::INFINITY;
    }
    let ln = ((n - s) as f64).ln()
        + ln_choose(n, k)
        + ln_choose(k, s)
        + (k - s) as f64 * p.clamp(1e-300, 1.0).ln();
    ln / std::f64::consts::LN_10
}

/// The most significant consensus among the inliers of a model (ORSA's adaptive
/// threshold): with the residuals sorted, the `k` best make a consensus at the
/// threshold of the `k`-th, whose chance probability `probability(threshold)`
/// gives its NFA; returns the smallest `log10` NFA. Residuals below 0.5 px count
/// as 0.5 px (keypoints are not located better).
fn best_log10_nfa(
    mut residuals: Vec<f64>,
    n: usize,
    s: usize,
    probability: impl Fn(f64) -> f64,
) -> f64 {
    residuals.sort_by(f64::total_cmp);
    let k_max = residuals.len().min(n);
    if k_max <= s || n <= s {
        return f64::INFINITY;
    }
    // ln C(n, k) and ln C(k, s), updated as k grows: linear in the inliers.
    let mut ln_nk = ln_choose(n, s + 1);
    let mut ln_ks = ((s + 1) as f64).ln(); // C(s + 1, s)
    let ln_tests = ((n - s) as f64).ln();
    let mut best = f64::INFINITY;
    for k in s + 1..=k_max {
        if k > s + 1 {
            ln_nk += ((n - k + 1) as f64).ln() - (k as f64).ln();
            ln_ks += (k as f64).ln() - ((k - s) as f64).ln();
        }
        let p = probability(residuals[k - 1].max(0.5)).clamp(1e-300, 1.0);
        let ln = ln_tests + ln_nk + ln_ks + (k - s) as f64 * p.ln();
        best = best.min(ln / std::f64::consts::LN_10);
    }
    best
}

/// Probability that a wrong match lies within `threshold` pixels of the epipolar
/// line of its partner, the features spread over `extent` (width, height): the
/// band's area over the extent's, the line as long as the diagonal (an upper
/// bound: chance consensus gathers where lines are long, and near the epipoles
/// where all lines meet).
fn line_probability(extent: (f64, f64), threshold: f64) -> f64 {
    let (w, h) = (extent.0.max(1.0), extent.1.max(1.0));
    (2.0 * threshold * w.hypot(h) / (w * h)).min(1.0)
}

/// Probability that a wrong match lies within `threshold` pixels of where a
/// homography maps its partner.
fn disc_probability(extent: (f64, f64), threshold: f64) -> f64 {
    let (w, h) = (extent.0.max(1.0), extent.1.max(1.0));
    (std::f64::consts::PI * threshold * threshold / (w * h)).min(1.0)
}

/// Width and height of the box holding the finite points.
fn extent(points: &[Vector2<f64>]) -> (f64, f64) {
    let (mut lo, mut hi) = (
        Vector2::repeat(f64::INFINITY),
        Vector2::repeat(f64::NEG_INFINITY),
    );
    for p in points.iter().filter(|p| p.x.is_finite() && p.y.is_finite()) {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    if lo.x > hi.x {
        return (1.0, 1.0);
    }
    (hi.x - lo.x, hi.y - lo.y)
}

fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    Some(s[s.len() / 2])
}

fn pick(
    m: &[[u32; 2]],
    p1: &[Vector2<f64>],
    p2: &[Vector2<f64>],
) -> (Vec<Vector2<f64>>, Vec<Vector2<f64>>) {
    m.iter()
        .map(|x| (p1[x[0] as usize], p2[x[1] as usize]))
        .unzip()
}

fn select(m: &[[u32; 2]], mask: &[bool]) -> Vec<[u32; 2]> {
    m.iter()
        .zip(mask)
        .filter(|(_, &b)| b)
        .map(|(x, _)| *x)
        .collect()
}

/// Triangulates inliers under `pose` (normalised points), keeping those in front of
/// both cameras with reprojection error below `max_err_px`.
fn triangulate(
    pose: &Rigid3,
    n1: &[Vector2<f64>],
    n2: &[Vector2<f64>],
    m: &[[u32; 2]],
    f1: f64,
    f2: f64,
    max_err_px: f64,
) -> (Vec<(usize, Vector3<f64>)>, Vec<f64>) {
    let p1 = Matrix3x4::identity();
    let p2 = pose.matrix3x4();
    let c2 = pose.center();
    let mut pts = Vec::new();
    let mut angles = Vec::new();
    for (k, x) in m.iter().enumerate() {
        let (a, b) = (n1[x[0] as usize], n2[x[1] as usize]);
        let Some(xw) = solvers::triangulate_dlt(&[p1, p2], &[a, b]) else {
            continue;
        };
        let x2 = pose.transform_point(&xw);
        if xw.z <= 0.0 || x2.z <= 0.0 {
            continue;
        }
        let e1 = (Vector2::new(xw.x / xw.z, xw.y / xw.z) - a).norm() * f1;
        let e2 = (Vector2::new(x2.x / x2.z, x2.y / x2.z) - b).norm() * f2;
        if e1 > max_err_px || e2 > max_err_px {
            continue;
        }
        pts.push((k, xw));
        angles.push(solvers::triangulation_angle(&Vector3::zeros(), &c2, &xw).to_degrees());
    }
    (pts, angles)
}

/// Estimates and classifies the geometry of an image pair.
///
/// `p1`, `p2`: keypoints in pixels; `putative`: descriptor matches; `cands`: the
/// descriptor candidates of image 1's features for guided matching (optional);
/// `cameras`: both cameras when the intrinsics are known.
pub fn estimate_two_view(
    p1: &[Vector2<f64>],
    p2: &[Vector2<f64>],
    putative: &[[u32; 2]],
    cands: Option<&Candidates>,
    cameras: Option<(&Camera, &Camera)>,
    opt: &TwoViewOptions,
) -> TwoViewGeometry {
    let n_put = putative.len();
    if n_put < opt.min_inliers {
        return TwoViewGeometry::empty(
            Configuration::Unrelated,
            n_put,
            format!("only {n_put} putative matches (at least {} needed): the images do not seem to overlap", opt.min_inliers),
        );
    }
    let ropt = RansacOptions {
        threshold: opt.threshold,
        seed: opt.seed,
        min_useful_inliers: opt.min_inliers,
        ..Default::default()
    };
    // Identical images: every match has (almost) no displacement.
    let disp: Vec<f64> = putative
        .iter()
        .map(|m| (p1[m[0] as usize] - p2[m[1] as usize]).norm())
        .collect();
    let still = disp.iter().filter(|&&d| d < 0.5).count();
    if still * 10 >= n_put * 9 {
        return TwoViewGeometry::empty(
            Configuration::Degenerate,
            n_put,
            format!(
                "{still} of {n_put} matches do not move: the images are identical (no parallax)"
            ),
        );
    }
    // Normalised coordinates when the cameras are known.
    let normalized = cameras.map(|(c1, c2)| {
        let n1: Vec<Vector2<f64>> = p1
            .iter()
            .map(|p| c1.unproject(p).unwrap_or(Vector2::new(f64::NAN, f64::NAN)))
            .collect();
        let n2: Vec<Vector2<f64>> = p2
            .iter()
            .map(|p| c2.unproject(p).unwrap_or(Vector2::new(f64::NAN, f64::NAN)))
            .collect();
        (n1, n2, c1.mean_focal(), c2.mean_focal())
    });
    let mut matches: Vec<[u32; 2]> = putative.to_vec();
    let mut rounds = 0;
    let estimate_f = |m: &[[u32; 2]]| {
        let (a, b) = pick(m, p1, p2);
        ransac(&FundamentalEstimator::new(a, b), &ropt)
            .ok()
            .map(|r| (r.model, select(m, &r.inliers)))
    };
    let estimate_e = |m: &[[u32; 2]]| {
        let (n1, n2, f1, f2) = normalized.as_ref()?;
        let (a, b) = pick(m, n1, n2);
        let valid: Vec<bool> = a
            .iter()
            .zip(&b)
            .map(|(x, y)| x.x.is_finite() && y.x.is_finite())
            .collect();
        let sel = select(m, &valid);
        let (a, b) = pick(&sel, n1, n2);
        ransac(&EssentialEstimator::new(a, b, *f1, *f2), &ropt)
            .ok()
            .map(|r| (r.model.clone(), select(&sel, &r.inliers)))
    };
    // E when calibrated, else F, on the current match set; guided matching grows the
    // set until it stabilises (F of a calibrated pair, for its classification, is
    // estimated once at the end).
    let calibrated = normalized.is_some();
    let mut e_best = if calibrated {
        estimate_e(&matches)
    } else {
        None
    };
    let mut f_best = if calibrated {
        None
    } else {
        estimate_f(&matches)
    };
    while let Some(cands) = cands {
        let count = if calibrated {
            e_best.as_ref().map_or(0, |e| e.1.len())
        } else {
            f_best.as_ref().map_or(0, |f| f.1.len())
        };
        if rounds >= opt.guided_rounds || count < opt.min_inliers {
            break;
        }
        // Guided matching along the epipolar lines of the current geometry, with a
        // looser ratio test among the geometrically consistent candidates.
        let t2 = opt.threshold * opt.threshold;
        let grown = match (&e_best, &normalized) {
            (Some((e, _)), Some((n1, n2, f1, f2))) => {
                let (w1, w2) = (1.0 / (f1 * f1), 1.0 / (f2 * f2));
                guided_matches(cands, opt.guided_ratio, 0.7, |i, j| {
                    let (x, y) = (&n1[i as usize], &n2[j as usize]);
                    x.x.is_finite()
                        && y.x.is_finite()
                        && parallax_robust::sampson_px_sq(&e.e, x, y, w1, w2) < t2
                })
            }
            _ => {
                let Some(f) = f_best.as_ref().map(|f| f.0) else {
                    break;
                };
                guided_matches(cands, opt.guided_ratio, 0.7, |i, j| {
                    solvers::sampson_error_sq(&f, &p1[i as usize], &p2[j as usize]) < t2
                })
            }
        };
        rounds += 1;
        // Stop after this round when guided matching no longer adds matches (within 1 %).
        let stable = rounds > 1 && grown.len() as f64 <= count as f64 * 1.01;
        matches = grown;
        if calibrated {
            e_best = estimate_e(&matches);
        } else {
            f_best = estimate_f(&matches);
        }
        if stable {
            break;
        }
    }
    if calibrated {
        f_best = estimate_f(&matches);
    }
    // A consensus that chance alone would give is no geometry: between images of
    // different scenes, a few percent of random matches fit some F.
    let (e1, e2) = (extent(p1), extent(p2));
    let n_all = matches.len();
    let mut chance = Vec::new();
    let mut significant = |what: &str, residuals: Vec<f64>, s: usize, disc: bool| -> usize {
        let k = residuals.len();
        let nfa = best_log10_nfa(residuals, n_all, s, |r| {
            let (a, b) = if disc {
                (disc_probability(e1, r), disc_probability(e2, r))
            } else {
                (line_probability(e1, r), line_probability(e2, r))
            };
            a.max(b)
        });
        if k >= opt.min_inliers && nfa >= 0.0 {
            chance.push(format!(
                "{what}: {k} inliers of {n_all} matches, as many as chance gives (NFA 10^{nfa:.1})"
            ));
            0
        } else {
            k
        }
    };
    let f_res: Vec<f64> = f_best.as_ref().map_or(vec![], |(f, inl)| {
        inl.iter()
            .map(|m| solvers::sampson_error_sq(f, &p1[m[0] as usize], &p2[m[1] as usize]).sqrt())
            .collect()
    });
    let e_res: Vec<f64> = match (&e_best, &normalized) {
        (Some((e, inl)), Some((n1, n2, f1, f2))) => {
            let (w1, w2) = (1.0 / (f1 * f1), 1.0 / (f2 * f2));
            inl.iter()
                .map(|m| {
                    parallax_robust::sampson_px_sq(
                        &e.e,
                        &n1[m[0] as usize],
                        &n2[m[1] as usize],
                        w1,
                        w2,
                    )
                    .sqrt()
                })
                .collect()
        }
        _ => vec![],
    };
    let nf = significant("F", f_res, 7, false);
    let ne = significant("E", e_res, 5, false);
    if nf == 0 {
        f_best = None;
    }
    if ne == 0 {
        e_best = None;
    }
    let h_rep = {
        let base: &[[u32; 2]] = f_best.as_ref().map(|f| f.1.as_slice()).unwrap_or(&matches);
        let (a, b) = pick(base, p1, p2);
        ransac(&HomographyEstimator::new(a, b), &ropt)
            .ok()
            .map(|r| (r.model.h, select(base, &r.inliers)))
    };
    let h_res: Vec<f64> = h_rep.as_ref().map_or(vec![], |(h, inl)| {
        inl.iter()
            .map(|m| {
                let q = h * p1[m[0] as usize].push(1.0);
                (q.xy() / q.z - p2[m[1] as usize]).norm()
            })
            .collect()
    });
    let nh = significant("H", h_res, 4, true);
    let h_rep = h_rep.filter(|_| nh > 0);
    let mut g = TwoViewGeometry {
        configuration: Configuration::Degenerate,
        num_putative: n_put,
        inliers: vec![],
        f: f_best.as_ref().map(|f| f.0),
        e: e_best.as_ref().map(|e| e.0.e),
        h: h_rep.as_ref().map(|h| h.0),
        pose: None,
        points: vec![],
        angles_deg: vec![],
        num_guided_rounds: rounds,
        warnings: vec![],
    };
    let h_dominant = nf > 0 && nh as f64 >= opt.max_h_inlier_ratio * nf as f64;
    let max_err = opt.threshold * 2.0;
    if ne >= opt.min_inliers && ne as f64 >= opt.min_e_f_inlier_ratio * nf as f64 {
        let (e, inl) = e_best.unwrap();
        let (n1, n2, f1, f2) = normalized.as_ref().unwrap();
        let (pts, angles) = triangulate(&e.pose, n1, n2, &inl, *f1, *f2, max_err);
        g.configuration = Configuration::Calibrated;
        if h_dominant {
            let med = median(&angles).unwrap_or(0.0);
            g.configuration = if med < opt.min_triangulation_angle_deg {
                Configuration::Panoramic
            } else {
                Configuration::Planar
            };
        }
        g.pose = Some(e.pose);
        g.inliers = inl;
        g.points = pts;
        g.angles_deg = angles;
        if g.configuration == Configuration::Panoramic {
            g.warnings.push("the inliers fit one homography with almost no parallax: the motion is (nearly) a pure rotation and the translation is not determined".into());
        }
    } else if nf >= opt.min_inliers {
        g.inliers = f_best.unwrap().1;
        g.configuration = if h_dominant {
            Configuration::Planar
        } else {
            Configuration::Uncalibrated
        };
        if normalized.is_some() {
            g.warnings.push(format!("only {ne} of {nf} fundamental-matrix inliers fit an essential matrix: check the camera intrinsics"));
        }
        if h_dominant {
            // Pose from the homography when calibrated; planar or panoramic by the parallax.
            if let (Some((n1, n2, f1, f2)), Some((h, hinl))) = (&normalized, &h_rep) {
                let (c1, c2) = cameras.unwrap();
                let hn = c2
                    .calibration_matrix()
                    .try_inverse()
                    .unwrap_or_else(Matrix3::identity)
                    * h
                    * c1.calibration_matrix();
                let (a, b) = pick(hinl, n1, n2);
                if let Some((hp, _)) = solvers::pose_from_homography(&hn, &a, &b) {
                    let t = if hp.translation.norm() > 0.0 {
                        hp.translation.normalize()
                    } else {
                        hp.translation
                    };
                    let pose = Rigid3::from_rt(&hp.rotation, &t);
                    let (pts, angles) = triangulate(&pose, n1, n2, hinl, *f1, *f2, max_err);
                    let med = median(&angles).unwrap_or(0.0);
                    if hp.translation.norm() == 0.0 || med < opt.min_triangulation_angle_deg {
                        g.configuration = Configuration::Panoramic;
                        g.pose = Some(Rigid3::from_rt(&hp.rotation, &Vector3::zeros()));
                    } else {
                        g.pose = Some(pose);
                        g.points = pts;
                        g.angles_deg = angles;
                    }
                    g.inliers = hinl.clone();
                }
            }
        }
    } else if nh >= opt.min_inliers {
        g.inliers = h_rep.as_ref().expect("H is significant").1.clone();
        g.configuration = Configuration::Planar;
    } else {
        g.configuration = if nf == 0 && nh == 0 {
            Configuration::Unrelated
        } else {
            Configuration::Degenerate
        };
        g.warnings.push(format!(
            "no geometry with at least {} inliers (F: {nf}, E: {ne}, H: {nh} of {n_put} putative matches)",
            opt.min_inliers
        ));
    }
    // Through a prior focal that is off, a pure rotation decomposes into a motion
    // with translation and apparent parallax: test the rotation itself, with the
    // focal free. A pair found panoramic takes the fit's rotation too, which does
    // not depend on the focal being right.
    let homography_pair = matches!(
        g.configuration,
        Configuration::Planar | Configuration::Panoramic
    );
    let focal_free = homography_pair && !opt.focal_known;
    // A rotation maps every match by one homography, whatever its depth: the
    // homography must hold (nearly) all the epipolar inliers too. A wall seen
    // across a short baseline fits a rotation as well as its translation, but the
    // points off the wall (the ground) do not.
    let on_h = h_rep
        .as_ref()
        .is_some_and(|(_, hinl)| hinl.len() as f64 >= opt.min_e_f_inlier_ratio * nf.max(ne) as f64);
    if let (true, Some((h, hinl)), Some((c1, c2))) = (focal_free && on_h, &h_rep, cameras) {
        let (a, b) = pick(hinl, p1, p2);
        let k = (c1.calibration_matrix(), c2.calibration_matrix());
        if let Some(fit) = rotation_fit(h, &a, &b, &k.0, &k.1, opt.threshold) {
            let fitted = fit.inliers as f64 >= opt.min_e_f_inlier_ratio * hinl.len() as f64;
            // The rotation's 4 parameters fit nearly as well as the homography's 8:
            // the lens's distortion, which neither models, costs a real panorama's
            // rotation up to 1.5 times the homography's error (fountain-P11 turned
            // in place); a survey's translation across the ground, 3.4 to 5.8 times.
            if fitted && fit.rms_px <= 1.6 * fit.homography_rms_px + 0.05 {
                if g.configuration == Configuration::Planar {
                    g.configuration = Configuration::Panoramic;
                    g.inliers = hinl.clone();
                    g.points = vec![];
                    g.angles_deg = vec![];
                    g.warnings.push(format!(
                        "a pure rotation explains the homography's inliers (with the focal length {:.2} times the camera's): the motion is (nearly) a pure rotation and the translation is not determined",
                        fit.focal_scale
                    ));
                }
                g.pose = Some(Rigid3::from_rt(&fit.rotation, &Vector3::zeros()));
            }
        }
    }
    g.warnings.extend(chance);
    g
}

/// A pure rotation fitted to a homography's inliers.
#[derive(Clone, Debug)]
pub struct RotationFit {
    /// `cam2_from_cam1` rotation matrix.
    pub rotation: Matrix3<f64>,
    /// The factor on both cameras' focal lengths under which the rotation fits.
    pub focal_scale: f64,
    /// Matches within the threshold of the rotation's homography.
    pub inliers: usize,
    /// RMS transfer error (pixels) of the rotation's homography over the matches
    /// within the threshold of either.
    pub rms_px: f64,
    /// The same of the homography `h`.
    pub homography_rms_px: f64,
}

/// The pure rotation that best explains the matches `x1 -> x2` (pixels) of a
/// homography `h`, with the focal lengths of both calibration matrices scaled by
/// one free factor in [1/3, 3]: a rotation about the camera centre induces `H =
/// K2 R K1^-1` (Hartley & Zisserman §8.4.2), which under a wrong focal is no
/// rotation. For each factor the rotation is the least-squares alignment of the
/// bearings (Kabsch); the factor minimises the truncated squared transfer error
/// (a grid in log scale, then golden-section search). `None` without matches, or
/// where the best factor lies on the border of the range.
pub fn rotation_fit(
    h: &Matrix3<f64>,
    x1: &[Vector2<f64>],
    x2: &[Vector2<f64>],
    k1: &Matrix3<f64>,
    k2: &Matrix3<f64>,
    threshold: f64,
) -> Option<RotationFit> {
    if x1.is_empty() || x1.len() != x2.len() {
        return None;
    }
    let scaled = |k: &Matrix3<f64>, s: f64| {
        let mut k = *k;
        k[(0, 0)] *= s;
        k[(0, 1)] *= s;
        k[(1, 1)] *= s;
        k
    };
    let t2 = threshold * threshold;
    // The rotation under focal factor s, and its homography.
    let solve = |s: f64| -> Option<(Matrix3<f64>, Matrix3<f64>)> {
        let (k1s, k2s) = (scaled(k1, s), scaled(k2, s));
        let (i1, i2) = (k1s.try_inverse()?, k2s.try_inverse()?);
        let mut m = Matrix3::zeros();
        for (a, b) in x1.iter().zip(x2) {
            let b1 = (i1 * a.push(1.0)).normalize();
            let b2 = (i2 * b.push(1.0)).normalize();
            m += b2 * b1.transpose();
        }
        let r = solvers::linalg::nearest_rotation(&m)?;
        Some((r, k2s * r * i1))
    };
    // Squared transfer errors of a homography, match by match.
    let errors = move |hm: Matrix3<f64>| {
        x1.iter().zip(x2).map(move |(a, b)| {
            let q = hm * a.push(1.0);
            if q.z.abs() < 1e-12 {
                f64::INFINITY
            } else {
                (q.xy() / q.z - b).norm_squared()
            }
        })
    };
    let cost = |s: f64| {
        solve(s).map_or(f64::INFINITY, |(_, hr)| {
            errors(hr).map(|e| e.min(t2)).sum::<f64>()
        })
    };
    // An optimum on the border is no estimate: a translation across a plane seen
    // straight on (a survey) is a rotation with an ever longer focal.
    let (log_scale, inside) =
        crate::calibration::line_search((1.0f64 / 3.0).ln(), 3f64.ln(), 40, 40, |t| cost(t.exp()));
    if !inside {
        return None;
    }
    let focal_scale = log_scale.exp();
    let (r, hr) = solve(focal_scale)?;
    // Both RMS over the matches within the threshold of either, so neither
    // model's own outliers decide.
    let (mut sr, mut sh, mut n, mut inliers) = (0.0, 0.0, 0usize, 0usize);
    for (e, eh) in errors(hr).zip(errors(*h)) {
        inliers += (e <= t2) as usize;
        if e <= t2 || eh <= t2 {
            sr += e.min(t2);
            sh += eh.min(t2);
            n += 1;
        }
    }
    let n = n.max(1) as f64;
    Some(RotationFit {
        rotation: r,
        focal_scale,
        inliers,
        rms_px: (sr / n).sqrt(),
        homography_rms_px: (sh / n).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_geometry::angle_between_deg;
    use parallax_synthetic as synth;

    /// 800 points seen from two views (0.5 px noise, 30 % outliers), and their
    /// matches.
    fn scene(
        seed: u64,
        layout: synth::Layout,
        baseline: f64,
    ) -> (synth::TwoViewScene, Vec<[u32; 2]>) {
        let s = synth::two_view(
            &mut synth::rng(seed),
            &synth::TwoViewOptions {
                num_points: 800,
                noise_px: 0.5,
                outlier_ratio: 0.3,
                layout,
                baseline,
                ..Default::default()
            },
        );
        let m: Vec<[u32; 2]> = (0..s.x1.len() as u32).map(|i| [i, i]).collect();
        (s, m)
    }

    fn run(
        layout: synth::Layout,
        baseline: f64,
        calibrated: bool,
    ) -> (TwoViewGeometry, synth::TwoViewScene) {
        let (s, m) = scene(9, layout, baseline);
        let cams = (&s.camera1, &s.camera2);
        let g = estimate_two_view(
            &s.x1,
            &s.x2,
            &m,
            None,
            calibrated.then_some(cams),
            &TwoViewOptions::default(),
        );
        (g, s)
    }

    #[test]
    fn classifies_synthetic_pairs() {
        let (g, s) = run(synth::Layout::General, 1.0, true);
        assert_eq!(g.configuration, Configuration::Calibrated);
        let pose = g.pose.unwrap();
        assert!(
            angle_between_deg(&pose.rotation_matrix(), &s.cam2_from_cam1.rotation_matrix()) < 0.1
        );
        assert!(g.points.len() > 500 && g.median_triangulation_angle_deg().unwrap() > 1.0);
        let (g, _) = run(synth::Layout::General, 1.0, false);
        assert_eq!(g.configuration, Configuration::Uncalibrated);
        let (g, _) = run(synth::Layout::Planar, 1.0, false);
        assert_eq!(g.configuration, Configuration::Planar);
        let (g, _) = run(synth::Layout::General, 0.0, true);
        assert_eq!(g.configuration, Configuration::Panoramic);
        let (g, _) = run(synth::Layout::General, 0.0, false);
        assert_eq!(
            g.configuration,
            Configuration::Planar,
            "uncalibrated pure rotation fits one homography"
        );
        // Unrelated: random matches.
        let s = synth::two_view(
            &mut synth::rng(3),
            &synth::TwoViewOptions {
                num_points: 300,
                outlier_ratio: 1.0,
                ..Default::default()
            },
        );
        let m: Vec<[u32; 2]> = (0..300).map(|i| [i, i]).collect();
        let g = estimate_two_view(&s.x1, &s.x2, &m, None, None, &TwoViewOptions::default());
        assert!(
            matches!(
                g.configuration,
                Configuration::Degenerate | Configuration::Unrelated
            ),
            "{:?}",
            g.configuration
        );
        assert!(g.inliers.is_empty(), "{}", g.inliers.len());
    }

    /// A pure rotation seen through a focal 30 % off (a prior, not the truth) still
    /// reads as a rotation, though the homography's decomposition through that
    /// focal gives it a translation and parallax; planes seen from two places stay
    /// planar.
    #[test]
    fn pure_rotation_reads_as_panoramic_under_a_wrong_focal() {
        let wrong = Camera::pinhole(554.0 * 1.3, 554.0 * 1.3, 320.0, 240.0);
        for seed in [9, 10, 11] {
            for (layout, baseline, expected) in [
                (synth::Layout::General, 0.0, Configuration::Panoramic),
                (synth::Layout::Planar, 0.0, Configuration::Panoramic),
                (synth::Layout::Planar, 1.0, Configuration::Planar),
                (synth::Layout::Planar, 0.3, Configuration::Planar),
            ] {
                let (s, m) = scene(seed, layout, baseline);
                let g = estimate_two_view(
                    &s.x1,
                    &s.x2,
                    &m,
                    None,
                    Some((&wrong, &wrong)),
                    &TwoViewOptions::default(),
                );
                let case = format!("seed {seed}, {layout:?}, baseline {baseline}");
                assert_eq!(g.configuration, expected, "{case}: {:?}", g.warnings);
                if expected == Configuration::Panoramic {
                    let r = g.pose.unwrap().rotation_matrix();
                    let err = angle_between_deg(&r, &s.cam2_from_cam1.rotation_matrix());
                    assert!(err < 0.1, "{case}: rotation {err} deg off");
                }
            }
        }
        // The fit itself finds the focal's factor.
        let s = synth::two_view(
            &mut synth::rng(9),
            &synth::TwoViewOptions {
                num_points: 400,
                noise_px: 0.3,
                baseline: 0.0,
                ..Default::default()
            },
        );
        let k = wrong.calibration_matrix();
        let h = s.camera2.calibration_matrix()
            * s.cam2_from_cam1.rotation_matrix()
            * s.camera1.calibration_matrix().try_inverse().unwrap();
        let fit = rotation_fit(&h, &s.x1, &s.x2, &k, &k, 4.0).unwrap();
        assert!(
            (fit.focal_scale * 1.3 - 1.0).abs() < 0.03,
            "{}",
            fit.focal_scale
        );
        assert_eq!(fit.inliers, 400);
        // Transfer errors of 0.3 px noise in both images.
        assert!(fit.rms_px < 0.8 && fit.homography_rms_px < 0.8, "{fit:?}");
    }

    /// A view turned 6° on a circle of radius 2.5 looking out (the courtyard's
    /// walk): a wall 8 ahead fills most of the image, and the ground the rest. A
    /// rotation explains the wall's homography as well as the short translation
    /// does, under a focal prior 30 % off; the ground's points do not fit that
    /// homography, so the pair is no panorama. Before the ground was counted, such
    /// pairs went panoramic and the 60-view courtyard without intrinsics lost 8
    /// views.
    #[test]
    fn a_wall_and_the_ground_across_a_short_baseline_is_no_panorama() {
        let truth = Camera::pinhole(554.0, 554.0, 320.0, 240.0);
        let wrong = Camera::pinhole(554.0 * 1.3, 554.0 * 1.3, 320.0, 240.0);
        let angle = 6f64.to_radians();
        // Camera 2 on the circle: turned about the vertical, moved along the tangent.
        let r = *nalgebra::Rotation3::from_euler_angles(0.0, -angle, 0.0).matrix();
        let centre = Vector3::new(2.5 * angle.sin(), 0.0, 2.5 * (angle.cos() - 1.0));
        let cam2 = Rigid3::from_rt(&r, &(-(r * centre)));
        let mut rng = synth::rng(4);
        let (mut x1, mut x2) = (Vec::new(), Vec::new());
        while x1.len() < 600 {
            let u = |rng: &mut synth::SceneRng| synth::gaussian(rng);
            let p = if x1.len() % 4 == 3 {
                // The ground, 1.6 below the eye.
                Vector3::new(u(&mut rng) * 2.0, 1.6, 3.0 + (u(&mut rng).abs() * 3.0))
            } else {
                Vector3::new(u(&mut rng) * 3.0, u(&mut rng) * 1.5 - 1.0, 8.0)
            };
            let (Some(a), Some(b)) = (truth.project(&p), truth.project(&cam2.transform_point(&p)))
            else {
                continue;
            };
            let inside = |q: &Vector2<f64>| q.x > 0.0 && q.x < 640.0 && q.y > 0.0 && q.y < 480.0;
            if inside(&a) && inside(&b) {
                let n = |rng: &mut synth::SceneRng| Vector2::new(u(rng), u(rng)) * 0.5;
                x1.push(a + n(&mut rng));
                x2.push(b + n(&mut rng));
            }
        }
        let m: Vec<[u32; 2]> = (0..x1.len() as u32).map(|i| [i, i]).collect();
        let g = estimate_two_view(
            &x1,
            &x2,
            &m,
            None,
            Some((&wrong, &wrong)),
            &TwoViewOptions::default(),
        );
        assert_ne!(
            g.configuration,
            Configuration::Panoramic,
            "{:?}",
            g.warnings
        );
        assert!(g.inliers.len() > 500, "{}", g.inliers.len());
    }

    /// Random matches between unrelated images: some F always collects a few
    /// percent of them; the a-contrario test must call that chance, at any seed,
    /// while a real geometry with as few inliers among as many outliers passes.
    #[test]
    fn chance_consensus_is_no_geometry() {
        let mut chance_seen = 0;
        for seed in 0..6 {
            let s = synth::two_view(
                &mut synth::rng(100 + seed),
                &synth::TwoViewOptions {
                    num_points: 400,
                    outlier_ratio: 1.0,
                    ..Default::default()
                },
            );
            let m: Vec<[u32; 2]> = (0..400).map(|i| [i, i]).collect();
            let g = estimate_two_view(&s.x1, &s.x2, &m, None, None, &TwoViewOptions::default());
            assert!(
                g.inliers.is_empty(),
                "seed {seed}: {:?} {}",
                g.configuration,
                g.inliers.len()
            );
            chance_seen += g
                .warnings
                .iter()
                .any(|w| w.contains("as many as chance gives")) as usize;
        }
        // The consensus reached the inlier count on some seeds, and was refused.
        assert!(chance_seen > 0);
        // Real geometries with few inliers among many wrong matches still pass:
        // E with a quarter of 400 matches right, F with 40 % of 100 (0.5 px noise).
        for (n, outliers, calibrated) in [(400, 0.75, true), (100, 0.6, false)] {
            let s = synth::two_view(
                &mut synth::rng(7),
                &synth::TwoViewOptions {
                    num_points: n,
                    noise_px: 0.5,
                    outlier_ratio: outliers,
                    ..Default::default()
                },
            );
            let truth = s.is_inlier.iter().filter(|&&t| t).count();
            let m: Vec<[u32; 2]> = (0..n as u32).map(|i| [i, i]).collect();
            let cams = calibrated.then_some((&s.camera1, &s.camera2));
            let g = estimate_two_view(&s.x1, &s.x2, &m, None, cams, &TwoViewOptions::default());
            let expected = if calibrated {
                Configuration::Calibrated
            } else {
                Configuration::Uncalibrated
            };
            assert_eq!(g.configuration, expected, "{truth}: {:?}", g.warnings);
            assert!(
                g.inliers.len() + 2 >= truth,
                "{} of {truth}",
                g.inliers.len()
            );
        }
    }

    #[test]
    fn number_of_false_alarms() {
        // Fewer inliers, or likelier chance fits, mean more false alarms.
        assert!(log10_nfa(100, 20, 7, 0.02) > log10_nfa(100, 30, 7, 0.02));
        assert!(log10_nfa(100, 20, 7, 0.05) > log10_nfa(100, 20, 7, 0.02));
        // (n - s) C(n, k) C(k, s) p^(k - s) by hand: n 10, k 9, s 7, p 0.1:
        // 3 * 10 * 36 * 0.01 = 10.8.
        assert!((log10_nfa(10, 9, 7, 0.1) - 10.8f64.log10()).abs() < 1e-12);
        assert_eq!(log10_nfa(10, 7, 7, 0.1), f64::INFINITY);
        // The adaptive search updates the same quantity incrementally.
        let residuals: Vec<f64> = (0..200).map(|i| 0.5 + 0.02 * i as f64).collect();
        let p = |r: f64| 0.004 * r;
        let direct = (8..=200)
            .map(|k| log10_nfa(500, k, 7, p(residuals[k - 1])))
            .fold(f64::INFINITY, f64::min);
        let fast = best_log10_nfa(residuals.iter().rev().copied().collect(), 500, 7, p);
        assert!((direct - fast).abs() < 1e-9, "{direct} vs {fast}");
    }
}
