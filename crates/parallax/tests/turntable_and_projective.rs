//! Unknown cameras on real photos: the Oxford dinosaur turntable (loop closure,
//! camera centres on a circle, the given tracks through our cameras), the
//! projective route on strecha-quarter, and the undistorted export.

mod common;
use nalgebra::{Vector2, Vector3};
use parallax_io::colmap::{read_text, ColmapModel};
use std::path::{Path, PathBuf};

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

fn parallax(args: &[&std::ffi::OsStr]) -> (bool, String, String) {
    common::run_parallax(args)
}

fn summary(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

/// The dinosaur's given 2D tracks (72 x 319 measurement matrix, 0 = missing).
fn given_tracks(path: &Path) -> Vec<Vec<(usize, Vector2<f64>)>> {
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    let ntracks = rows[0].len();
    (0..ntracks)
        .map(|t| {
            (0..rows.len() / 2)
                .filter(|&k| rows[2 * k][t] != 0.0 || rows[2 * k + 1][t] != 0.0)
                .map(|k| (k, Vector2::new(rows[2 * k][t], rows[2 * k + 1][t])))
                .collect()
        })
        .collect()
}

/// Mean reprojection error of tracks triangulated (DLT) through a model's cameras,
/// frame k being `viff.%03d.png`; `offset` is added to the given coordinates.
fn track_reprojection(
    model: &ColmapModel,
    tracks: &[Vec<(usize, Vector2<f64>)>],
    offset: f64,
) -> f64 {
    let cam = &model.cameras[0].1;
    let mut pose = vec![None; 36];
    for im in &model.images {
        let k: usize = im.name[5..8].parse().unwrap();
        pose[k] = Some(im.cam_from_world);
    }
    let (mut sum, mut n) = (0.0, 0usize);
    for t in tracks {
        let obs: Vec<(usize, Vector2<f64>)> = t
            .iter()
            .filter(|(k, _)| pose[*k].is_some())
            .map(|(k, p)| (*k, p + Vector2::new(offset, offset)))
            .collect();
        if obs.len() < 2 {
            continue;
        }
        let ps: Vec<_> = obs
            .iter()
            .map(|(k, _)| pose[*k].unwrap().matrix3x4())
            .collect();
        let xs: Vec<Vector2<f64>> = obs.iter().map(|(_, p)| cam.unproject(p).unwrap()).collect();
        let Some(x) = parallax_solvers::triangulate_dlt(&ps, &xs) else {
            continue;
        };
        for (k, p) in &obs {
            if let Some(q) = cam.project(&pose[*k].unwrap().transform_point(&x)) {
                sum += (q - p).norm();
                n += 1;
            }
        }
    }
    sum / n.max(1) as f64
}

#[test]
fn dinosaur_turntable_closes_the_loop_on_a_circle() {
    let set = shared().join("oxford-dinosaur");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (ok, stdout, err) = parallax(&[
        "reconstruct".as_ref(),
        set.join("images").as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("36 of 36 images registered"), "{stdout}");
    let model = read_text(&out.join("sparse/0")).unwrap();
    assert_eq!(model.images.len(), 36);
    // The loop is closed: points seen in both the last and the first frame.
    let id_of = |name: &str| model.images.iter().find(|im| im.name == name).unwrap().id;
    let (first, last) = (id_of("viff.000.png"), id_of("viff.035.png"));
    let shared_points = model
        .points
        .iter()
        .filter(|p| p.track.iter().any(|o| o.0 == first) && p.track.iter().any(|o| o.0 == last))
        .count();
    assert!(
        shared_points >= 50,
        "{shared_points} points seen in frames 35 and 0"
    );
    // Camera centres on a circle (seed 003's check); COLMAP 4.2 gets 0.07 % / 0.06 %.
    let centres: Vec<Vector3<f64>> = model
        .images
        .iter()
        .map(|im| im.cam_from_world.center())
        .collect();
    let (plane, circle) = common::circle_fit(&centres);
    // The given tracks through our cameras (P.txt's cameras give 0.53 px).
    let tracks = given_tracks(&set.join("tracks/rotdino.M_inliers.txt"));
    let e0 = track_reprojection(&model, &tracks, 0.0);
    let e5 = track_reprojection(&model, &tracks, 0.5);
    eprintln!(
        "dinosaur: plane RMS {:.4} %, circle RMS {:.4} % of the radius; given tracks reproject at {e0:.3} px (as given) / {e5:.3} px (+0.5 px convention)",
        plane * 100.0,
        circle * 100.0
    );
    assert!(
        plane < 0.001 && circle < 0.001,
        "plane {plane}, circle {circle}"
    );
    assert!(e0.min(e5) < 1.0, "tracks reproject at {e0} / {e5} px");
    // One axis of rotation leaves the principal point's offset along it to trade
    // with a common tilt: the model says its prior holds it, and warns (measured:
    // cx ±3.9 px, cy ±6.5 px against the prior's 7.2 px).
    let cam = &summary(&out)["models"][0]["cameras"][0];
    assert_eq!(cam["principal_point_determined"], false, "{cam}");
    let cy_sd = cam["principal_point_uncertainty_px"][1].as_f64().unwrap();
    assert!(cy_sd > 0.5 * 0.01 * 720.0, "{cam}");
    assert!(
        err.contains("the principal point of camera 1 is held by its prior"),
        "{err}"
    );
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        report.contains("held by its prior more than by these views"),
        "the report does not say the principal point is held by its prior"
    );
    // The projective route on a turntable: the projective reconstruction holds all
    // frames, but single-axis rotation is critical for the upgrade, which says so
    // and leaves the model to the metric route (rerun: features and matches reused).
    let (ok, stdout, err) = parallax(&[
        "reconstruct".as_ref(),
        set.join("images").as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--projective".as_ref(),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("36 of 36 images registered"), "{stdout}");
    let p = &summary(&out)["projective"];
    assert_eq!(p["registered"], 36, "{p}");
    assert!(
        p["mean_reprojection_error_px"].as_f64().unwrap() < 0.5,
        "{p}"
    );
    assert_eq!(p["upgrade"]["determined"], false, "{p}");
    assert_eq!(p["used"], false, "{p}");
}

#[test]
fn fountain_quarter_projective_route_then_undistort() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (ok, stdout, err) = parallax(&[
        "reconstruct".as_ref(),
        set.join("images").as_os_str(),
        "-o".as_ref(),
        out.as_os_str(),
        "--projective".as_ref(),
        "--camera-model".as_ref(),
        "SIMPLE_RADIAL".as_ref(),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("11 of 11 images registered"), "{stdout}");
    let s = summary(&out);
    let p = &s["projective"];
    assert_eq!(p["registered"], 11, "{p}");
    assert_eq!(p["used"], true, "{p}");
    assert!(
        p["mean_reprojection_error_px"].as_f64().unwrap() < 0.5,
        "{p}"
    );
    let k = common::strecha_k(&set);
    let f_true = 0.5 * (k[0] + k[4]);
    // The linear upgrade (with its soft focal prior) lands within a few percent;
    // the metric adjustment then finishes the job.
    let f_up = p["upgrade"]["focal_px"].as_f64().unwrap();
    assert!(
        (f_up / f_true - 1.0).abs() < 0.05,
        "upgrade focal {f_up} vs {f_true}"
    );
    let model = read_text(&out.join("sparse/0")).unwrap();
    let cam = &model.cameras[0].1;
    let f = cam.mean_focal();
    eprintln!("projective route: upgrade focal {f_up:.1}, final {f:.2}, true {f_true:.2}");
    assert!(
        (f / f_true - 1.0).abs() < 0.005,
        "final focal {f} vs {f_true}"
    );

    // Undistorted export: PINHOLE model, same-size images, consistent 2D points.
    let und = tmp.path().join("undistorted");
    let (ok, stdout, err) = parallax(&[
        "undistort".as_ref(),
        out.as_os_str(),
        "-o".as_ref(),
        und.as_os_str(),
    ]);
    assert!(ok, "{err}");
    assert!(stdout.contains("PINHOLE"), "{stdout}");
    let um = read_text(&und.join("sparse")).unwrap();
    assert!(und.join("sparse/cameras.bin").is_file());
    assert_eq!(um.cameras.len(), 1);
    assert_eq!(um.cameras[0].1.model.name(), "PINHOLE");
    assert_eq!(um.images.len(), 11);
    for im in &um.images {
        let img = image::open(und.join("images").join(&im.name)).unwrap();
        assert_eq!((img.width(), img.height()), (768, 512), "{}", im.name);
    }
    // Points reproject through the pinhole camera onto the moved keypoints as well
    // as they did through the distorted one.
    let mean_error = |m: &ColmapModel| {
        let (mut s, mut n) = (0.0, 0usize);
        let by_id: std::collections::HashMap<u64, Vector3<f64>> =
            m.points.iter().map(|p| (p.id, p.xyz)).collect();
        for im in &m.images {
            let c = &m.cameras.iter().find(|c| c.0 == im.camera_id).unwrap().1;
            for (px, id) in &im.points2d {
                if let Some(id) = id {
                    let q = c
                        .project(&im.cam_from_world.transform_point(&by_id[id]))
                        .unwrap();
                    s += (q - px).norm();
                    n += 1;
                }
            }
        }
        s / n as f64
    };
    let (before, after) = (mean_error(&model), mean_error(&um));
    assert!(
        (before - after).abs() < 0.02,
        "reprojection {before} -> {after}"
    );
    // Bad input: a folder without a model.
    let (ok, _, err) = parallax(&[
        "undistort".as_ref(),
        tmp.path().as_os_str(),
        "-o".as_ref(),
        und.as_os_str(),
    ]);
    assert!(!ok && err.contains("no model here"), "{err}");
}
