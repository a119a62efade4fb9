//! `parallax geometry ...`: robust estimation of E, F, H and absolute pose from
//! correspondence files, like OpenCV's findEssentialMat / solvePnPRansac.

use crate::textio::{read_rows, write_atomic};
use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use nalgebra::{Matrix3, Vector2, Vector3};
use parallax_geometry::Camera;
use parallax_robust::{
    ransac, AbsolutePoseEstimator, EssentialEstimator, FundamentalEstimator, HomographyEstimator,
    RansacOptions, RansacReport,
};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Subcommand)]
pub enum GeometryCommand {
    /// Relative pose from the essential matrix (5-point LO-RANSAC + Sampson refinement).
    Essential {
        /// Correspondences: one `x1 y1 x2 y2` (pixels) per line.
        #[arg(long)]
        matches: PathBuf,
        /// Camera of image 1 (and of image 2 unless --camera2), e.g. PINHOLE:fx,fy,cx,cy,
        /// or a calibration file (as `reconstruct --camera`).
        #[arg(long, value_parser = crate::parse_camera)]
        camera: Camera,
        /// Camera of image 2.
        #[arg(long, value_parser = crate::parse_camera)]
        camera2: Option<Camera>,
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Fundamental matrix (7-point LO-RANSAC + Sampson refinement).
    Fundamental {
        #[arg(long)]
        matches: PathBuf,
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Homography `x2 ~ H x1` (4-point LO-RANSAC + symmetric transfer refinement).
    Homography {
        #[arg(long)]
        matches: PathBuf,
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Absolute pose (P3P LO-RANSAC + reprojection refinement).
    Pnp {
        /// 2D-3D correspondences: one `X Y Z x y` per line.
        #[arg(long)]
        correspondences: PathBuf,
        #[arg(long, value_parser = crate::parse_camera)]
        camera: Camera,
        #[command(flatten)]
        common: CommonArgs,
    },
}

#[derive(Args)]
pub struct CommonArgs {
    /// Inlier threshold in pixels.
    #[arg(long, default_value_t = 4.0)]
    threshold: f64,
    /// Seed of the random sampler.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// RANSAC confidence.
    #[arg(long, default_value_t = 0.9999)]
    confidence: f64,
    /// Upper bound on RANSAC iterations.
    #[arg(long, default_value_t = 10_000)]
    max_iterations: usize,
    /// Runs the estimation this many times and reports the median time (the
    /// result is the same each time: the sampler is seeded). For benchmarks.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Output JSON file.
    #[arg(long)]
    json: PathBuf,
}

/// Runs `estimate` `repeat` times (at least once) and returns its last result with
/// the median time in milliseconds.
fn timed<T>(repeat: usize, mut estimate: impl FnMut() -> Result<T>) -> Result<(T, f64)> {
    let mut times = Vec::with_capacity(repeat.max(1));
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let t0 = Instant::now();
        last = Some(estimate()?);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let n = times.len();
    let median = if n % 2 == 1 {
        times[n / 2]
    } else {
        0.5 * (times[n / 2 - 1] + times[n / 2])
    };
    Ok((last.expect("at least one run"), median))
}

impl CommonArgs {
    fn options(&self) -> Result<RansacOptions> {
        if !(self.threshold > 0.0 && self.threshold.is_finite()) {
            bail!(
                "--threshold must be a positive number of pixels, got {}",
                self.threshold
            );
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            bail!("--confidence must be in (0, 1), got {}", self.confidence);
        }
        Ok(RansacOptions {
            threshold: self.threshold,
            seed: self.seed,
            confidence: self.confidence,
            max_iterations: self.max_iterations.max(1),
            min_iterations: 100.min(self.max_iterations.max(1)),
            ..Default::default()
        })
    }
}

fn mat_json(m: &Matrix3<f64>) -> Value {
    json!([
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]]
    ])
}

fn vec_json(v: &Vector3<f64>) -> Value {
    json!([v.x, v.y, v.z])
}

/// Points of image 1 and image 2, in pixels.
type Matches = (Vec<Vector2<f64>>, Vec<Vector2<f64>>);

fn read_matches(path: &Path) -> Result<Matches> {
    let rows = read_rows(path, 4, "x1 y1 x2 y2")?;
    Ok(rows
        .iter()
        .map(|r| (Vector2::new(r[0], r[1]), Vector2::new(r[2], r[3])))
        .unzip())
}

fn base_json<M>(rep: &RansacReport<M>, time_ms: f64) -> serde_json::Map<String, Value> {
    let mut o = serde_json::Map::new();
    o.insert("inliers".into(), json!(rep.inlier_indices()));
    o.insert("num_inliers".into(), json!(rep.num_inliers));
    o.insert("num_correspondences".into(), json!(rep.inliers.len()));
    o.insert("iterations".into(), json!(rep.iterations));
    o.insert("time_ms".into(), json!(time_ms));
    o
}

fn finish(path: &Path, mut o: serde_json::Map<String, Value>, warnings: Vec<String>) -> Result<()> {
    for w in &warnings {
        eprintln!("warning: {w}");
    }
    o.insert("degenerate".into(), json!(!warnings.is_empty()));
    o.insert("warnings".into(), json!(warnings));
    let text = serde_json::to_string_pretty(&Value::Object(o))?;
    write_atomic(path, text.as_bytes())
}

fn describe(e: parallax_robust::RansacError, what: &str) -> anyhow::Error {
    anyhow::anyhow!("cannot estimate {what}: {e}")
}

pub fn run(cmd: GeometryCommand) -> Result<()> {
    match cmd {
        GeometryCommand::Essential {
            matches,
            camera,
            camera2,
            common,
        } => {
            let opt = common.options()?;
            let camera2 = camera2.unwrap_or_else(|| camera.clone());
            let (p1, p2) = read_matches(&matches)?;
            let mut x1 = Vec::with_capacity(p1.len());
            let mut x2 = Vec::with_capacity(p2.len());
            for (i, (a, b)) in p1.iter().zip(&p2).enumerate() {
                let na = camera.unproject(a).with_context(|| {
                    format!(
                        "{}: correspondence {} (0-based): image 1 point",
                        matches.display(),
                        i
                    )
                })?;
                let nb = camera2.unproject(b).with_context(|| {
                    format!(
                        "{}: correspondence {} (0-based): image 2 point",
                        matches.display(),
                        i
                    )
                })?;
                x1.push(na);
                x2.push(nb);
            }
            let ((est, rep), time_ms) = timed(common.repeat, || {
                let est = EssentialEstimator::new(
                    x1.clone(),
                    x2.clone(),
                    camera.mean_focal(),
                    camera2.mean_focal(),
                );
                let rep = ransac(&est, &opt).map_err(|e| describe(e, "the essential matrix"))?;
                Ok((est, rep))
            })?;
            let pose = &rep.model.pose;
            let r = pose.rotation_matrix();
            let mut warnings = Vec::new();
            // Zero baseline: the inliers are explained by the rotation alone and t is undetermined.
            let inl = rep.inlier_indices();
            let rot_only = inl
                .iter()
                .filter(|&&i| {
                    let q = r * Vector3::new(est.x1[i].x, est.x1[i].y, 1.0);
                    if q.z <= 0.0 {
                        return false;
                    }
                    let d = Vector2::new(q.x / q.z, q.y / q.z) - est.x2[i];
                    d.norm() * camera2.mean_focal() < opt.threshold
                })
                .count();
            if !inl.is_empty() && rot_only * 10 >= inl.len() * 9 {
                warnings.push(format!(
                    "pure rotation: {rot_only} of {} inliers are explained by the rotation alone, so the translation direction is not determined",
                    inl.len()
                ));
            }
            let mut o = base_json(&rep, time_ms);
            o.insert("E".into(), mat_json(&rep.model.e));
            o.insert("R".into(), mat_json(&r));
            o.insert("t".into(), vec_json(&pose.translation));
            finish(&common.json, o, warnings)
        }
        GeometryCommand::Fundamental { matches, common } => {
            let opt = common.options()?;
            let (x1, x2) = read_matches(&matches)?;
            let ((est, rep), time_ms) = timed(common.repeat, || {
                let est = FundamentalEstimator::new(x1.clone(), x2.clone());
                let rep = ransac(&est, &opt).map_err(|e| describe(e, "the fundamental matrix"))?;
                Ok((est, rep))
            })?;
            let mut warnings = Vec::new();
            // Degenerate for F: the inliers are (nearly) all explained by one homography
            // (a planar scene or a rotating camera), which leaves a family of F's.
            let inl = rep.inlier_indices();
            if inl.len() >= 8 {
                let h = HomographyEstimator::new(
                    inl.iter().map(|&i| est.x1[i]).collect(),
                    inl.iter().map(|&i| est.x2[i]).collect(),
                );
                if let Ok(hr) = ransac(
                    &h,
                    &RansacOptions {
                        max_iterations: 2000,
                        ..opt.clone()
                    },
                ) {
                    if hr.num_inliers * 10 >= inl.len() * 9 {
                        warnings.push(format!(
                            "planar or rotation-only: {} of {} inliers fit one homography, so F is not uniquely determined",
                            hr.num_inliers,
                            inl.len()
                        ));
                    }
                }
            }
            let mut o = base_json(&rep, time_ms);
            o.insert("F".into(), mat_json(&rep.model));
            finish(&common.json, o, warnings)
        }
        GeometryCommand::Homography { matches, common } => {
            let opt = common.options()?;
            let (x1, x2) = read_matches(&matches)?;
            let (rep, time_ms) = timed(common.repeat, || {
                let est = HomographyEstimator::new(x1.clone(), x2.clone());
                ransac(&est, &opt)
                    .map_err(|e| describe(e, "a homography (are the points collinear?)"))
            })?;
            let mut o = base_json(&rep, time_ms);
            o.insert("H".into(), mat_json(&rep.model.h));
            finish(&common.json, o, Vec::new())
        }
        GeometryCommand::Pnp {
            correspondences,
            camera,
            common,
        } => {
            let opt = common.options()?;
            let rows = read_rows(&correspondences, 5, "X Y Z x y")?;
            let points: Vec<Vector3<f64>> = rows
                .iter()
                .map(|r| Vector3::new(r[0], r[1], r[2]))
                .collect();
            let pixels: Vec<Vector2<f64>> = rows.iter().map(|r| Vector2::new(r[3], r[4])).collect();
            let (rep, time_ms) = timed(common.repeat, || {
                let est = AbsolutePoseEstimator::new(points.clone(), pixels.clone(), camera.clone())
                    .map_err(|i| {
                        anyhow::anyhow!("{}: correspondence {i} (0-based): the pixel cannot be unprojected by the camera", correspondences.display())
                    })?;
                ransac(&est, &opt)
                    .map_err(|e| describe(e, "the camera pose (are the 3D points collinear?)"))
            })?;
            let mut o = base_json(&rep, time_ms);
            o.insert("R".into(), mat_json(&rep.model.rotation_matrix()));
            o.insert("t".into(), vec_json(&rep.model.translation));
            o.insert("center".into(), vec_json(&rep.model.center()));
            finish(&common.json, o, Vec::new())
        }
    }
}
