//! `parallax demo`: renders a textured synthetic scene from a dozen viewpoints,
//! reconstructs it with the real pipeline and prints the errors against the known
//! truth — a self-contained check that an installation works, with no data to download.

use crate::reconstruct_cmd::{reconstruct, ReconstructArgs};
use anyhow::{bail, Result};
use clap::Args;
use parallax_geometry::{angle_between_deg, Camera, CameraModel};
use parallax_io::strecha::GroundTruthCamera;
use parallax_synthetic::render::{
    courtyard_cameras, demo_cameras, orbit_cameras, survey_cameras, Scene,
};
use rayon::prelude::*;
use serde_json::json;
use std::path::PathBuf;

#[derive(Args)]
pub struct DemoArgs {
    /// Output folder (rendered images, database, model, summary).
    #[arg(short = 'o', long = "output", default_value = "parallax-demo")]
    pub output: PathBuf,
    /// Number of rendered views.
    #[arg(long, default_value_t = 12)]
    pub views: usize,
    /// Reconstruct without the camera's intrinsics (as `reconstruct` without
    /// `--camera`: focal prior, self-calibration, principal point and camera model
    /// estimated) and report the focal and principal-point errors too.
    #[arg(long)]
    pub uncalibrated: bool,
    /// Render through an equidistant fisheye lens (SIMPLE_RADIAL_FISHEYE) of this
    /// focal length in pixels instead of a pinhole one: 240 (the default) sees 160°
    /// across the 640-pixel width, its corners beyond 90° off the axis left black;
    /// 300 sees 122°.
    #[arg(long, value_name = "FOCAL_PX", num_args = 0..=1, default_missing_value = "240")]
    pub fisheye: Option<f64>,
    /// Take the views as the frames of a video (`reconstruct --video`: corners
    /// tracked from view to view); with `--views 60` or more, they are close
    /// enough to track.
    #[arg(long)]
    pub video: bool,
    /// Views on a full circle around the scene's boxes (the back wall removed)
    /// instead of an 80° arc: a path that comes back to its start, whose loop the
    /// reconstruction must close.
    #[arg(long, conflicts_with = "survey")]
    pub orbit: bool,
    /// Views straight down on flat ground from one height, in rows flown back and
    /// forth, as a drone surveys: parallel optical axes over a plane, which fix
    /// neither the focal length nor the principal point, so that with
    /// `--uncalibrated` the run must report them as undetermined.
    #[arg(long, conflicts_with = "orbit")]
    pub survey: bool,
    /// Views from within a courtyard whose four walls repeat one pattern (rows of
    /// identical windows), each looking out at the walls, on a circle walked once:
    /// repeated structure, where descriptors match the wrong repeat or the wrong
    /// wall, as in the Strecha castle sets. Use `--views 36` or more: 12 views,
    /// 30° apart, overlap too little.
    #[arg(long, conflicts_with_all = ["orbit", "survey"])]
    pub courtyard: bool,
}

pub fn run(a: DemoArgs) -> Result<()> {
    if a.views < 3 {
        bail!("--views {}: the demo needs at least 3 views", a.views);
    }
    // The principal point off the image centre, as in real cameras, so that an
    // uncalibrated run has to find it.
    let camera = if let Some(f) = a.fisheye {
        if !(f.is_finite() && f >= 100.0) {
            bail!("--fisheye {f}: the focal length must be at least 100 px");
        }
        Camera::new(
            CameraModel::SimpleRadialFisheye,
            640,
            480,
            &[f, 326.0, 236.5, 0.0],
        )?
    } else {
        Camera::new(
            CameraModel::Pinhole,
            640,
            480,
            &[554.0, 554.0, 326.0, 236.5],
        )?
    };
    let (scene, truth) = if a.orbit {
        (Scene::without_wall(), orbit_cameras(a.views, 7.0))
    } else if a.survey {
        (Scene::ground_only(), survey_cameras(a.views, 12.0))
    } else if a.courtyard {
        (Scene::courtyard(), courtyard_cameras(a.views, 2.5))
    } else {
        (Scene::default(), demo_cameras(a.views, 80.0))
    };
    let images = a.output.join("images");
    std::fs::create_dir_all(&images)?;
    let t = std::time::Instant::now();
    // Names padded to the count's width, so that they sort in path order.
    let width = (a.views - 1).to_string().len().max(2);
    let name = |i: usize| format!("view_{i:0width$}.png");
    // Views and truth an earlier demo with another count left in this folder would
    // join this run's: they go.
    let keep: std::collections::HashSet<String> = (0..a.views).map(name).collect();
    for (dir, ext) in [
        (images.clone(), ".png"),
        (a.output.join("gt"), ".png.camera"),
    ] {
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        for e in entries.flatten() {
            let file = e.file_name().to_string_lossy().to_string();
            let Some(view) = file.strip_suffix(ext).map(|v| format!("{v}.png")) else {
                continue;
            };
            if view.starts_with("view_") && !keep.contains(&view) {
                std::fs::remove_file(e.path())?;
            }
        }
    }
    truth.par_iter().enumerate().try_for_each(|(i, pose)| {
        let px = scene.render(&camera, pose);
        parallax_io::save_gray_png(&images.join(name(i)), 640, 480, &px)
    })?;
    // The truth in the Strecha format, so that `eval_sfm.py`, `parallax report --gt`
    // and the bench scripts score the demo as they score the Strecha sets. Its K puts
    // pixel centres at integer coordinates, half a pixel from ours (the bench scripts
    // add 0.5 to cx and cy).
    let k = camera.calibration_matrix_integer_centres();
    let gt: Vec<GroundTruthCamera> = (truth.iter().enumerate())
        .map(|(i, pose)| GroundTruthCamera {
            name: name(i),
            k,
            world_from_cam_rotation: pose.rotation_matrix().transpose(),
            centre: pose.center(),
            width: 640,
            height: 480,
        })
        .collect();
    let gt_dir = a.output.join("gt");
    parallax_io::strecha::write_dir(&gt_dir, &gt).map_err(anyhow::Error::msg)?;
    println!(
        "demo: rendered {} views of a textured synthetic scene in {:.1} s",
        a.views,
        t.elapsed().as_secs_f64()
    );
    let args = ReconstructArgs {
        image_dir: images,
        output: a.output.clone(),
        camera: (!a.uncalibrated)
            .then(|| crate::GivenCamera {
                folder: None,
                camera: camera.clone(),
            })
            .into_iter()
            .collect(),
        cameras: crate::reconstruct_cmd::CameraGrouping::Single,
        single_camera: false,
        max_image_size: 0,
        max_features: 8192,
        first_octave: crate::FirstOctave(None),
        threads: None,
        seed: 0,
        pairs: "auto".to_string(),
        guided_rounds: 0,
        principal_point: crate::reconstruct_cmd::PrincipalPoint::Refined,
        camera_model: crate::reconstruct_cmd::CameraModelChoice(None),
        projective: false,
        focal_jackknife: false,
        refine_keypoints: false,
        video: a.video,
        max_tracks: 2000,
        video_max_gap: 64,
        video_keyframe_overlap: 0.5,
    };
    let Some(model) = reconstruct(&args)? else {
        bail!("demo: no model was reconstructed — the installation does not work as expected")
    };
    // Errors after a similarity alignment of the camera centres onto the truth.
    let mut est = Vec::new();
    let mut gt = Vec::new();
    let mut pairs = Vec::new();
    for (name, pose) in &model.poses {
        let i: usize = name
            .trim_start_matches("view_")
            .trim_end_matches(".png")
            .parse()?;
        if i >= truth.len() {
            bail!(
                "demo: {name} is not one of this run's {} views",
                truth.len()
            );
        }
        est.push(pose.center());
        gt.push(truth[i].center());
        pairs.push((*pose, truth[i]));
    }
    if est.len() < 3 {
        bail!(
            "demo: only {} of the {} views registered, too few to compare with the truth (see {})",
            est.len(),
            a.views,
            a.output.join("summary.json").display()
        );
    }
    let sim = parallax_solvers::umeyama(&est, &gt, true)
        .ok_or_else(|| anyhow::anyhow!("demo: degenerate camera layout"))?;
    let errs: Vec<f64> = est
        .iter()
        .zip(&gt)
        .map(|(a, b)| (sim.transform_point(a) - b).norm())
        .collect();
    let rot: Vec<f64> = pairs
        .iter()
        .map(|(e, t)| {
            angle_between_deg(
                &(e.rotation_matrix() * sim.rotation.transpose()),
                &t.rotation_matrix(),
            )
        })
        .collect();
    // Alignment-free: relative rotations between all pairs of registered views.
    let mut rel = Vec::new();
    for a in 0..pairs.len() {
        for b in a + 1..pairs.len() {
            let e = pairs[a].0.rotation_matrix() * pairs[b].0.rotation_matrix().transpose();
            let t = pairs[a].1.rotation_matrix() * pairs[b].1.rotation_matrix().transpose();
            rel.push(angle_between_deg(&e, &t));
        }
    }
    let mean_rel = rel.iter().sum::<f64>() / rel.len().max(1) as f64;
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let max = errs.iter().cloned().fold(0.0, f64::max);
    let mean_rot = rot.iter().sum::<f64>() / rot.len() as f64;
    // The camera path's length: the largest distance between two true centres (not
    // from the first registered one, which depends on the registration order).
    let extent = gt
        .iter()
        .flat_map(|a| gt.iter().map(move |b| (a - b).norm()))
        .fold(0.0, f64::max);
    // Intrinsics against the rendering camera's (zero where they were given).
    let (mut focal_err, mut pp_err) = (0.0f64, 0.0f64);
    for (_, c) in &model.cameras {
        let f = 0.5 * (c.fx() + c.fy());
        focal_err = focal_err.max((f / camera.fx() - 1.0).abs());
        pp_err = pp_err.max((c.principal_point() - camera.principal_point()).norm());
    }
    let mut report = json!({
        "views": a.views,
        "registered": model.poses.len(),
        "mean_center_error": mean,
        "max_center_error": max,
        "camera_extent": extent,
        "mean_rotation_error_deg": mean_rot,
        "mean_relative_rotation_error_deg": mean_rel,
        "num_points": model.num_points,
        "mean_reprojection_error_px": model.mean_reprojection_error_px,
        "intrinsics": if a.uncalibrated { "estimated" } else { "given" },
        "lens": if a.fisheye.is_some() { "fisheye" } else { "pinhole" },
        "path": if a.orbit {
            "orbit"
        } else if a.survey {
            "survey"
        } else if a.courtyard {
            "courtyard"
        } else {
            "arc"
        },
        "camera_model": model.cameras.first().map(|(_, c)| c.model.to_string()),
        "max_focal_rel_error": focal_err,
        "max_principal_point_error_px": pp_err,
    });
    if a.uncalibrated {
        // The model's own formal uncertainties (summary.json), to set the errors against.
        let summary: serde_json::Value = std::fs::read_to_string(a.output.join("summary.json"))
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok())
            .unwrap_or_default();
        let cam = &summary["models"][0]["cameras"][0];
        for key in [
            "focal_relative_uncertainty",
            "focal_systematic_uncertainty",
            "focal_determined",
            "held_at_prior",
            "principal_point_uncertainty_px",
            "principal_point_determined",
        ] {
            report[key] = cam[key].clone();
        }
    }
    parallax_io::write_atomic(
        &a.output.join("demo.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    // The report again, now with the accuracy table and plan view against the truth.
    let report_path = crate::report_cmd::write_report(&a.output, Some(&gt_dir))?;
    println!(
        "demo: truth in {} (Strecha format, for eval_sfm.py); report with its accuracy table: {}",
        gt_dir.display(),
        report_path.display()
    );
    println!(
        "demo: {}/{} views registered; camera centres within {:.4} (mean) / {:.4} (max) of the truth for a camera path {:.1} long ({:.3} %); rotations within {:.4} deg ({:.4} deg between views); {} points, {:.3} px mean reprojection error.",
        model.poses.len(),
        a.views,
        mean,
        max,
        extent,
        100.0 * mean / extent,
                mean_rot,
        mean_rel,
        model.num_points,
        model.mean_reprojection_error_px
    );
    if a.uncalibrated {
        let formal = match (
            report["focal_relative_uncertainty"].as_f64(),
            report["principal_point_uncertainty_px"][0].as_f64(),
            report["principal_point_uncertainty_px"][1].as_f64(),
        ) {
            (Some(f), Some(x), Some(y)) => format!(
                " (the model's own standard deviations: focal {:.3} %, principal point cx {x:.2} px, cy {y:.2} px{})",
                100.0 * f,
                if report["principal_point_determined"] == false {
                    ", held by its prior"
                } else {
                    ""
                }
            ),
            _ => String::new(),
        };
        println!(
            "demo: intrinsics estimated ({}): focal within {:.3} % of the truth, principal point within {:.2} px{formal}.",
            model.cameras.first().map_or("-".to_string(), |(_, c)| c.model.to_string()),
            100.0 * focal_err,
            pp_err
        );
    }
    // The survey does not calibrate the camera: without it, the run must say so
    // rather than meet the truth.
    let undetermined = a.survey && a.uncalibrated;
    if undetermined {
        let told =
            report["focal_determined"] == false && report["principal_point_determined"] == false;
        println!(
            "demo: the survey's views leave the focal length and the principal point free (parallel optical axes over flat ground): {}",
            if told {
                "the run reports both as not determined, as it should"
            } else {
                "the run reports them as determined, which they are not"
            }
        );
        if !told {
            bail!(
                "demo: the intrinsics of a survey looking straight down were reported as determined (see {})",
                a.output.join("demo.json").display()
            );
        }
    }
    // Gross failures only: 1 % of the camera path, 1 % of the focal, 10 px. In
    // the courtyard, whose alike walls can make a view's place ambiguous, a view
    // may be left out (the mapper waits rather than guesses), but none may be
    // placed wrong: its check is on the largest error, not the mean.
    let missing = model.poses.len() < a.views && !a.courtyard;
    let wrong = if a.courtyard {
        max > 0.01 * extent
    } else {
        mean > 0.01 * extent
    };
    if missing || (!undetermined && (wrong || focal_err > 0.01 || pp_err > 10.0)) {
        bail!(
            "demo: the reconstruction is worse than expected (see {})",
            a.output.join("demo.json").display()
        );
    }
    Ok(())
}
