//! `parallax calibrate IMAGES --board COLSxROWS -o CALIB.yml`: the camera's
//! intrinsics and lens distortion from photos of a chessboard (Zhang's method), as
//! an OpenCV calibration file that `reconstruct --camera` (and OpenCV) read.

use anyhow::{bail, Context, Result};
use clap::Args;
use parallax_features::chessboard::{find_chessboard, ChessboardOptions};
use parallax_geometry::CameraModel;
use parallax_sfm::target_calibration::{calibrate_from_targets, TargetCalibrationOptions};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct CalibrateArgs {
    /// Folder of chessboard photos, all from one camera at one image size.
    pub image_dir: PathBuf,
    /// The board's inner corners, COLSxROWS (OpenCV's pattern size: its squares
    /// less one each way), e.g. 9x6.
    #[arg(long, value_parser = parse_board)]
    pub board: (usize, usize),
    /// The side of a square, in the unit the poses should have (e.g. 0.025 for 25 mm
    /// in metres).
    #[arg(long, default_value_t = 1.0)]
    pub square: f64,
    /// Calibration file to write (OpenCV YAML).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// The camera model fitted: FULL_OPENCV (the default: OpenCV's k1, k2, p1, p2,
    /// k3), or OPENCV, RADIAL, SIMPLE_RADIAL, PINHOLE, SIMPLE_PINHOLE, OPENCV_FISHEYE,
    /// RADIAL_FISHEYE, SIMPLE_RADIAL_FISHEYE.
    #[arg(long, default_value = "FULL_OPENCV")]
    pub camera_model: CameraModel,
    /// With FULL_OPENCV, also fit the rational terms k4, k5, k6.
    #[arg(long)]
    pub rational: bool,
    /// Also write the details as JSON: each view's corners (Parallax's pixel
    /// convention, row by row), pose and error, and the photos without the board.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
}

/// The least share of the image the corners should reach ([`image_coverage`]) before
/// a warning: the distortion is fitted where the board was, and extrapolated
/// elsewhere. OpenCV's 13 samples reach 0.59, three of them 0.47.
const MIN_COVERAGE: f64 = 0.5;

/// The share of the cells of a 10x10 grid over the image that hold a corner of some
/// view.
fn image_coverage(views: &[Vec<nalgebra::Vector2<f64>>], w: usize, h: usize) -> f64 {
    let mut cells = [[false; 10]; 10];
    for p in views.iter().flatten() {
        let i = ((p.x / w as f64 * 10.0) as usize).min(9);
        let j = ((p.y / h as f64 * 10.0) as usize).min(9);
        cells[j][i] = true;
    }
    cells.iter().flatten().filter(|&&c| c).count() as f64 / 100.0
}

/// A photo's name, size, and its board's corners or why none were found.
type Detection = (
    String,
    (usize, usize),
    Result<Vec<nalgebra::Vector2<f64>>, String>,
);

fn parse_board(s: &str) -> Result<(usize, usize), String> {
    let (c, r) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("'{s}': expected COLSxROWS, e.g. 9x6"))?;
    match (c.trim().parse::<usize>(), r.trim().parse::<usize>()) {
        (Ok(c), Ok(r)) if c >= 2 && r >= 2 => Ok((c, r)),
        _ => Err(format!(
            "'{s}': expected COLSxROWS with at least 2 inner corners each way, e.g. 9x6"
        )),
    }
}

pub fn run(a: CalibrateArgs) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    pool.install(|| calibrate(&a))
}

fn calibrate(a: &CalibrateArgs) -> Result<()> {
    let model = a.camera_model;
    if model == CameraModel::Fov {
        bail!("--camera-model FOV cannot be written as an OpenCV calibration file; choose another model");
    }
    if !(a.square > 0.0 && a.square.is_finite()) {
        bail!("--square must be a positive length, got {}", a.square);
    }
    let t = Instant::now();
    let folder = parallax_io::scan_image_folder(&a.image_dir)
        .with_context(|| format!("cannot read {}", a.image_dir.display()))?;
    if folder.images.is_empty() {
        bail!(
            "{}: no images (JPEG, PNG, TIFF, BMP, PNM, WebP)",
            a.image_dir.display()
        );
    }
    let (cols, rows) = a.board;
    let opt = ChessboardOptions::default();
    let found: Vec<Detection> = folder
        .images
        .par_iter()
        .map(|path| {
            let name = parallax_io::image_name(&a.image_dir, path);
            match parallax_io::load_gray(path) {
                Ok(img) => {
                    let size = (img.width, img.height);
                    let r = find_chessboard(&img, cols, rows, &opt).map_err(|e| e.to_string());
                    (name, size, r)
                }
                Err(e) => (name, (0, 0), Err(format!("not decoded: {e}"))),
            }
        })
        .collect();
    let mut views = Vec::new();
    let mut names = Vec::new();
    let mut size: Option<(usize, usize, String)> = None;
    for (name, sz, r) in &found {
        match r {
            Ok(corners) => {
                match &size {
                    None => size = Some((sz.0, sz.1, name.clone())),
                    Some((w, h, first)) if (*w, *h) != *sz => bail!(
                        "{name} is {}x{}, {first} {w}x{h}: a calibration is for one image size",
                        sz.0,
                        sz.1
                    ),
                    _ => {}
                }
                views.push(corners.clone());
                names.push(name.clone());
            }
            Err(why) => eprintln!("warning: {name}: {why}"),
        }
    }
    let Some((w, h, _)) = size else {
        bail!(
            "{}: no {cols}x{rows} chessboard found in any of {} images",
            a.image_dir.display(),
            found.len()
        );
    };
    let target: Vec<_> = (0..rows)
        .flat_map(|j| {
            (0..cols).map(move |i| nalgebra::Vector2::new(i as f64 * a.square, j as f64 * a.square))
        })
        .collect();
    let topt = TargetCalibrationOptions {
        model,
        rational: a.rational,
        ..Default::default()
    };
    let c =
        calibrate_from_targets(&target, &views, w as u32, h as u32, &topt).with_context(|| {
            format!(
                "{}: {} images with the board",
                a.image_dir.display(),
                views.len()
            )
        })?;
    // Views left out as outliers are named; the rest carry on in the fit's order.
    let left_out: Vec<String> = (0..views.len())
        .filter(|v| !c.views_used.contains(v))
        .map(|v| names[v].clone())
        .collect();
    for n in &left_out {
        eprintln!(
            "warning: {n}: left out of the calibration: it fits far worse than the other views (a misdetected board, or motion blur?)"
        );
    }
    let views: Vec<_> = c.views_used.iter().map(|&v| views[v].clone()).collect();
    let names: Vec<String> = c.views_used.iter().map(|&v| names[v].clone()).collect();
    let cam = &c.camera;
    let coverage = image_coverage(&views, w, h);
    if coverage < MIN_COVERAGE {
        eprintln!(
            "warning: the board's corners reach only {:.0} % of the image (cells of a 10x10 grid): the lens distortion is extrapolated elsewhere; photograph the board near the edges and corners too",
            100.0 * coverage
        );
    }
    let per_view: Vec<String> = c.per_view_rms_px.iter().map(|e| format!("{e:?}")).collect();
    let extra = vec![
        ("image_coverage".to_string(), format!("{coverage:?}")),
        ("camera_model".to_string(), cam.model.name().to_string()),
        ("nframes".into(), views.len().to_string()),
        ("board_width".into(), cols.to_string()),
        ("board_height".into(), rows.to_string()),
        ("square_size".into(), format!("{:?}", a.square)),
        ("avg_reprojection_error".into(), format!("{:?}", c.rms_px)),
        (
            "per_view_reprojection_errors".into(),
            format!("[ {} ]", per_view.join(", ")),
        ),
        (
            "view_names".into(),
            format!(
                "[ {} ]",
                names
                    .iter()
                    .map(|n| format!("{n:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ),
        (
            "parameter_std_devs".into(),
            format!(
                "[ {} ]",
                c.std_dev
                    .iter()
                    .map(|e| format!("{e:?}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ),
    ];
    let text =
        parallax_io::camera_file::opencv_yaml(cam, &extra).map_err(|e| anyhow::anyhow!(e))?;
    parallax_io::write_atomic(&a.output, text.as_bytes())
        .with_context(|| format!("cannot write {}", a.output.display()))?;
    if let Some(path) = &a.json {
        let views_json: Vec<serde_json::Value> = names
            .iter()
            .zip(&views)
            .zip(c.poses.iter().zip(&c.per_view_rms_px))
            .map(|((name, corners), (pose, rms))| {
                let q = pose.rotation.coords;
                serde_json::json!({
                    "name": name,
                    "rms_px": rms,
                    "cam_from_target": {"qvec_xyzw": [q.x, q.y, q.z, q.w], "tvec": [pose.translation.x, pose.translation.y, pose.translation.z]},
                    "corners": corners.iter().map(|p| [p.x, p.y]).collect::<Vec<_>>(),
                })
            })
            .collect();
        let mut missing: Vec<serde_json::Value> = found
            .iter()
            .filter_map(|(n, _, r)| {
                r.as_ref()
                    .err()
                    .map(|why| serde_json::json!({"name": n, "reason": why}))
            })
            .collect();
        missing.extend(left_out.iter().map(|n| {
            serde_json::json!({"name": n, "reason": "left out: fits far worse than the other views"})
        }));
        let j = serde_json::json!({
            "camera": {"model": cam.model.name(), "width": cam.width, "height": cam.height, "params": cam.params(), "std_devs": c.std_dev, "free": c.free},
            "board": {"cols": cols, "rows": rows, "square": a.square},
            "rms_px": c.rms_px,
            "image_coverage": coverage,
            "iterations": c.iterations,
            "views": views_json,
            "not_found": missing,
        });
        parallax_io::write_atomic(path, serde_json::to_string_pretty(&j)?.as_bytes())
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    let params: Vec<String> = cam
        .model
        .param_names()
        .iter()
        .zip(cam.params())
        .zip(&c.std_dev)
        .map(|((n, v), s)| {
            if *s > 0.0 {
                format!("{n} {v:.6} ± {s:.2e}")
            } else {
                format!("{n} {v}")
            }
        })
        .collect();
    let worst = c
        .per_view_rms_px
        .iter()
        .zip(&names)
        .max_by(|x, y| x.0.total_cmp(y.0))
        .map(|(e, n)| format!("{n} {e:.3} px"))
        .unwrap_or_default();
    println!(
        "calibrate: {} of {} images with the {cols}x{rows} board{}, covering {:.0} % of the image; {} {w}x{h}: {}; RMS reprojection error {:.3} px (worst view {worst}); {} in {:.1} s",
        views.len(),
        found.len(),
        if left_out.is_empty() {
            String::new()
        } else {
            format!(" ({} more left out as outliers)", left_out.len())
        },
        100.0 * coverage,
        cam.model,
        params.join(", "),
        c.rms_px,
        a.output.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
