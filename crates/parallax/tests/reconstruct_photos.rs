//! `parallax reconstruct` on real photos (Strecha, quarter resolution), scored
//! against the ground truth; determinism, resumption and bad input.

mod common;

use nalgebra::Vector3;
use serde_json::Value;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Command;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

fn reconstruct(images: &Path, out: &Path, extra: &[&str]) -> (bool, String, String) {
    let head = [
        OsStr::new("reconstruct"),
        images.as_os_str(),
        OsStr::new("-o"),
        out.as_os_str(),
    ];
    common::run_parallax(head.into_iter().chain(extra.iter().map(OsStr::new)))
}

/// The camera spec of a Strecha set's K (pixel centres at integers -> +0.5).
fn camera_of(set: &Path) -> String {
    let k = common::strecha_k(set);
    format!("PINHOLE:{},{},{},{}", k[0], k[4], k[2] + 0.5, k[5] + 0.5)
}

/// Camera centres of a COLMAP text model by image name.
fn centres(model: &Path) -> Vec<(String, Vector3<f64>)> {
    common::model_images(model)
        .into_iter()
        .map(|m| (m.name, m.centre))
        .collect()
}

fn gt_centre(set: &Path, name: &str) -> Vector3<f64> {
    let text = std::fs::read_to_string(set.join("gt").join(format!("{name}.camera"))).unwrap();
    let rows: Vec<Vec<f64>> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    Vector3::new(rows[7][0], rows[7][1], rows[7][2])
}

/// Camera-centre errors (metres) of a model against a Strecha set's ground truth,
/// after a similarity alignment.
fn centre_errors(model: &Path, set: &Path) -> Vec<f64> {
    centre_errors_named(model, set, |n| n.to_string())
}

/// [`centre_errors`] where the model's image `n` is the set's `truth_name(n)`.
fn centre_errors_named(model: &Path, set: &Path, truth_name: impl Fn(&str) -> String) -> Vec<f64> {
    let c = centres(model);
    let est: Vec<Vector3<f64>> = c.iter().map(|x| x.1).collect();
    let gt: Vec<Vector3<f64>> = c
        .iter()
        .map(|x| gt_centre(set, &truth_name(&x.0)))
        .collect();
    common::aligned_centre_errors(&est, &gt)
}

fn mean_centre_error(model: &Path, set: &Path) -> f64 {
    common::mean(&centre_errors(model, set))
}

fn summary(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn fountain_quarter_all_registered_and_accurate() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let cam = camera_of(&set);
    let (ok, stdout, err) = reconstruct(&set.join("images"), &out, &["--camera", &cam]);
    assert!(ok, "{err}");
    assert!(stdout.contains("11 of 11 images registered"), "{stdout}");
    let s = summary(&out);
    assert_eq!(s["num_registered"], 11);
    assert!(
        s["mean_reprojection_error_px"].as_f64().unwrap() < 0.6,
        "{s}"
    );
    assert!(s["num_points"].as_u64().unwrap() > 3000, "{s}");
    // The noise model: edge-like keypoints less precise along the edge, coarse
    // keypoints less precise than fine ones.
    let noise = &s["models"][0]["keypoint_noise"];
    let e = noise["shape_exponent"].as_f64().unwrap();
    assert!(e > 0.2 && e < 1.2, "{noise}");
    let by_scale = noise["relative_noise_by_scale"].as_array().unwrap();
    let rel = |k: usize| by_scale[k]["relative_noise"].as_f64().unwrap();
    assert!(rel(0) < 1.0 && rel(by_scale.len() - 1) > 1.5, "{noise}");
    for f in ["cameras", "images", "points3D"] {
        assert!(out.join("sparse/0").join(format!("{f}.txt")).exists());
        assert!(
            out.join("sparse/0")
                .join(format!("{f}.bin"))
                .metadata()
                .unwrap()
                .len()
                > 8
        );
    }
    assert!(out.join("points.ply").exists());
    // Camera centres against the ground truth after a similarity alignment.
    let errs = centre_errors(&out.join("sparse/0"), &set);
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    eprintln!(
        "fountain quarter: mean centre error {:.2} mm, max {:.2} mm",
        mean * 1e3,
        errs.iter().cloned().fold(0.0, f64::max) * 1e3
    );
    assert!(mean < 0.003, "mean centre error {mean} m");
    // The report, the glTF model and nerfstudio's transforms.json.
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert_eq!(html.matches("<tr id=\"img-").count(), 11);
    assert!(
        html.contains("keypoint noise</th><td>residuals whitened"),
        "report"
    );
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));
    let glb = std::fs::read(out.join("model.glb")).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    assert_eq!(
        u32::from_le_bytes(glb[8..12].try_into().unwrap()) as usize,
        glb.len()
    );
    let t: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("transforms.json")).unwrap())
            .unwrap();
    let frames = t["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 11);
    for f in frames {
        let p = out.join(f["file_path"].as_str().unwrap());
        assert!(p.is_file(), "{}", p.display());
    }
    assert_eq!(t["camera_model"], "OPENCV");
    let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .args(["report", out.to_str().unwrap(), "--gt"])
        .arg(set.join("gt"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("Accuracy against ground truth"));
    assert_eq!(
        html.matches("<td>yes</td>").count(),
        11,
        "every image used in the alignment"
    );
    // A rerun resumes from the database and gives the same model.
    let before = std::fs::read(out.join("sparse/0/points3D.txt")).unwrap();
    let (ok, _, err) = reconstruct(&set.join("images"), &out, &["--camera", &cam]);
    assert!(ok, "{err}");
    assert_eq!(summary(&out)["pairs_verified_this_run"], 0);
    assert_eq!(
        before,
        std::fs::read(out.join("sparse/0/points3D.txt")).unwrap()
    );
    // With multi-view keypoint refinement (the mapping runs again from the database).
    let (ok, _, err) = reconstruct(
        &set.join("images"),
        &out,
        &["--camera", &cam, "--refine-keypoints", "true"],
    );
    assert!(ok, "{err}");
    let s = summary(&out);
    assert_eq!(s["num_registered"], 11);
    let r = &s["keypoint_refinement"]["models"][0];
    let (tried, refined) = (
        r["observations_tried"].as_f64().unwrap(),
        r["observations_refined"].as_f64().unwrap(),
    );
    assert!(tried > 5000.0 && refined > 0.5 * tried, "{r}");
    let (e0, e1) = (
        r["mean_reprojection_error_before_px"].as_f64().unwrap(),
        r["mean_reprojection_error_after_px"].as_f64().unwrap(),
    );
    assert!(e1 < 1.05 * e0, "{r}");
    let mean = mean_centre_error(&out.join("sparse/0"), &set);
    eprintln!(
        "fountain quarter, refined keypoints: mean centre error {:.2} mm",
        mean * 1e3
    );
    assert!(mean < 0.003, "mean centre error {mean} m");
}

#[test]
fn same_output_at_one_and_two_threads_and_unknown_intrinsics() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8/images");
    let tmp = tempfile::tempdir().unwrap();
    let imgs = common::copy_images(
        &set,
        &["0000.jpg", "0001.jpg", "0002.jpg", "0003.jpg"],
        tmp.path(),
    );
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let (ok, _, err) = reconstruct(&imgs, &a, &["--threads", "1"]);
    assert!(ok, "{err}");
    let (ok, _, err) = reconstruct(&imgs, &b, &["--threads", "2"]);
    assert!(ok, "{err}");
    for f in ["cameras.txt", "images.txt", "points3D.txt"] {
        assert_eq!(
            std::fs::read(a.join("sparse/0").join(f)).unwrap(),
            std::fs::read(b.join("sparse/0").join(f)).unwrap(),
            "{f}"
        );
    }
    // The database too: image ids by name, whatever order extractions finished in.
    let rows = |out: &std::path::Path, sql: &str| -> Vec<(i64, String)> {
        let db = rusqlite::Connection::open(out.join("database.db")).unwrap();
        let mut q = db.prepare(sql).unwrap();
        let r = q.query_map([], |r| Ok((r.get(0)?, r.get(1)?)));
        r.unwrap().map(|r| r.unwrap()).collect()
    };
    let images = "SELECT image_id, name FROM images ORDER BY image_id";
    let ids = rows(&a, images);
    assert_eq!(ids, rows(&b, images));
    let by_name: Vec<(i64, String)> = (1..=4).map(|k| (k, format!("{:04}.jpg", k - 1))).collect();
    assert_eq!(ids, by_name);
    let pairs = "SELECT pair_id, hex(data) FROM two_view_geometries ORDER BY pair_id";
    assert_eq!(rows(&a, pairs), rows(&b, pairs));
    let s = summary(&a);
    assert_eq!(s["num_registered"], 4, "{s}");
    // Without --camera the focal starts at 1.2 max(w, h) and is refined towards the truth (690).
    let f = s["models"][0]["cameras"][0]["params"][0].as_f64().unwrap();
    assert!((f - 690.0).abs() < 0.15 * 690.0, "focal {f}");
}

#[test]
fn bad_input_folders() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let (ok, _, err) = reconstruct(&empty, &tmp.path().join("o1"), &[]);
    assert!(!ok && err.contains("no images"), "{err}");
    // Non-images and broken files are skipped with a warning naming each.
    let mixed = tmp.path().join("mixed");
    std::fs::create_dir(&mixed).unwrap();
    let src = shared().join("strecha-quarter/fountain-P11/images");
    for n in ["0000.jpg", "0001.jpg", "0002.jpg"] {
        std::fs::copy(src.join(n), mixed.join(n)).unwrap();
    }
    std::fs::write(mixed.join("broken.jpg"), b"\xFF\xD8\xFF garbage").unwrap();
    std::fs::write(mixed.join("readme.txt"), b"hello").unwrap();
    std::fs::write(mixed.join("IMG_1.HEIC"), b"\0\0\0\x18ftypheic").unwrap();
    let (ok, stdout, err) = reconstruct(&mixed, &tmp.path().join("o2"), &[]);
    assert!(ok, "{err}");
    assert!(
        err.contains("broken.jpg") && err.contains("readme.txt"),
        "{err}"
    );
    assert!(stdout.contains("3 of 3 images registered"), "{stdout}");
    // summary.json names both: the file that did not decode and the one not read.
    let s = summary(&tmp.path().join("o2"));
    assert_eq!(s["skipped"][0]["name"], "broken.jpg", "{s}");
    assert_eq!(
        s["not_images"],
        serde_json::json!(["IMG_1.HEIC", "readme.txt"]),
        "{s}"
    );
    // The report lists the photo it could not read, and why; not the notes.
    let report = std::fs::read_to_string(tmp.path().join("o2/report.html")).unwrap();
    assert!(
        report.contains("IMG_1.HEIC") && report.contains("not decoded"),
        "report without the HEIC photo"
    );
    assert!(!report.contains("readme.txt"), "report lists the notes");
    // Unrelated scenes: separate models or none, each image accounted for.
    let unrelated = tmp.path().join("unrelated");
    std::fs::create_dir(&unrelated).unwrap();
    std::fs::copy(src.join("0000.jpg"), unrelated.join("a0.jpg")).unwrap();
    std::fs::copy(src.join("0001.jpg"), unrelated.join("a1.jpg")).unwrap();
    let herz = shared().join("strecha-quarter/Herz-Jesus-P8/images");
    std::fs::copy(herz.join("0000.jpg"), unrelated.join("b0.jpg")).unwrap();
    std::fs::copy(herz.join("0001.jpg"), unrelated.join("b1.jpg")).unwrap();
    let out = tmp.path().join("o3");
    let (ok, _, err) = reconstruct(&unrelated, &out, &[]);
    assert!(ok, "{err}");
    let s = summary(&out);
    let in_models: usize = s["models"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["num_registered"].as_u64().unwrap() as usize)
        .sum();
    assert_eq!(
        in_models + s["unregistered"].as_array().unwrap().len(),
        4,
        "{s}"
    );
    assert!(
        s["models"]
            .as_array()
            .unwrap()
            .iter()
            .all(|m| m["num_registered"].as_u64().unwrap() <= 2),
        "no model mixes the scenes: {s}"
    );
}

/// Runs `parallax undistort OUT -o UNDISTORTED`, which must succeed.
fn undistort(out: &Path, undistorted: &Path) {
    let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .arg("undistort")
        .arg(out)
        .arg("-o")
        .arg(undistorted)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Runs `parallax demo -o OUT ARGS...`, which must succeed, and reads its `demo.json`.
fn run_demo(out: &Path, args: &[&str]) -> Value {
    let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .arg("demo")
        .args(args)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&std::fs::read_to_string(out.join("demo.json")).unwrap()).unwrap()
}

#[test]
fn demo_reconstructs_the_synthetic_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let j = run_demo(&out, &[]);
    assert_eq!(j["registered"], 12, "{j}");
    let rel = j["mean_center_error"].as_f64().unwrap() / j["camera_extent"].as_f64().unwrap();
    assert!(rel < 0.002, "{j}");
    assert!(
        j["mean_relative_rotation_error_deg"].as_f64().unwrap() < 0.2,
        "{j}"
    );
    assert!(
        j["mean_reprojection_error_px"].as_f64().unwrap() < 0.5,
        "{j}"
    );
    // The truth in the Strecha format: a camera per image, their K the rendering
    // camera's (PINHOLE 554, 554, 326, 236.5) with pixel centres at integers, and the
    // report scored against it.
    let gt = parallax_io::strecha::read_dir(&out.join("gt")).unwrap();
    let names: Vec<String> = gt.iter().map(|c| c.name.clone()).collect();
    let expected: Vec<String> = (0..12).map(|i| format!("view_{i:02}.png")).collect();
    assert_eq!(names, expected);
    assert!(out.join("images").join(&names[11]).is_file());
    assert_eq!(
        gt[0].k,
        nalgebra::Matrix3::new(554.0, 0.0, 325.5, 0.0, 554.0, 236.0, 0.0, 0.0, 1.0)
    );
    let k = std::fs::read_to_string(out.join("K.txt")).unwrap();
    assert_eq!(k, "554 0 325.5\n0 554 236\n0 0 1\n");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("id=\"accuracy-table\""), "no accuracy table");
    // Again in the same folder with fewer views: other images under the same names
    // (the views' spacing depends on their count), whose stored features must not be
    // reused, and two views too many left from the first run, which must go.
    let j = run_demo(&out, &["--views", "10"]);
    assert_eq!(j["registered"], 10, "{j}");
    let rel = j["mean_center_error"].as_f64().unwrap() / j["camera_extent"].as_f64().unwrap();
    assert!(rel < 0.002, "{j}");
    assert_eq!(std::fs::read_dir(out.join("images")).unwrap().count(), 10);
    assert_eq!(std::fs::read_dir(out.join("gt")).unwrap().count(), 10);
}

/// The synthetic scene without its intrinsics: the principal point is rendered
/// 6.9 px off the image centre, and the run must find it and the focal.
#[test]
fn demo_without_intrinsics_finds_them() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let j = run_demo(&out, &["--uncalibrated"]);
    eprintln!("{j}");
    assert_eq!(j["registered"], 12, "{j}");
    assert_eq!(j["intrinsics"], "estimated", "{j}");
    // Measured: focal 0.13 % low, principal point 2.3 px off; the prior (6.4 px
    // here) pulls it towards the centre, as far as 12 views of 640x480 leave it free.
    assert!(j["max_focal_rel_error"].as_f64().unwrap() < 0.003, "{j}");
    assert!(
        j["max_principal_point_error_px"].as_f64().unwrap() < 4.0,
        "{j}"
    );
    let rel = j["mean_center_error"].as_f64().unwrap() / j["camera_extent"].as_f64().unwrap();
    assert!(rel < 0.0005, "{j}");
}

/// A survey looking straight down on flat ground (`demo --survey`): parallel
/// optical axes over a plane fix neither the focal (it trades with the height) nor
/// the principal point (it trades with the positions). With the camera given the
/// survey reconstructs as any other set; without it the run must report both
/// intrinsics as undetermined rather than hand out a confident principal point.
/// The camera is then held at its prior (the focal 1.2 x 640 = 768 px against the
/// true 554, the principal point at the centre, 6.9 px from the truth) rather than
/// left to drift where the views do not hold it. Measured before the hold: the
/// principal point 7.1 px off with formal deviations of ±0.9 / ±1.5 px, which alone
/// would have counted as determined (the prior's is 6.4 px).
#[test]
fn demo_survey_looking_straight_down_does_not_calibrate_the_camera() {
    let tmp = tempfile::tempdir().unwrap();
    let j = run_demo(&tmp.path().join("given"), &["--survey"]);
    assert_eq!(j["registered"], 12, "{j}");
    assert_eq!(j["path"], "survey", "{j}");
    let rel = j["mean_center_error"].as_f64().unwrap() / j["camera_extent"].as_f64().unwrap();
    assert!(rel < 5e-4, "{j}");
    let out = tmp.path().join("uncalibrated");
    let j = run_demo(&out, &["--survey", "--uncalibrated"]);
    eprintln!("{j}");
    assert_eq!(j["registered"], 12, "{j}");
    assert_eq!(j["focal_determined"], false, "{j}");
    assert_eq!(j["principal_point_determined"], false, "{j}");
    // The formal deviations alone would have said determined: what the rule
    // of the focal adds is what makes it say otherwise.
    let prior = 0.01 * 640.0;
    let sd = &j["principal_point_uncertainty_px"];
    assert!(
        (0..2).all(|k| sd[k].as_f64().unwrap() <= 0.5 * prior),
        "{j}"
    );
    assert_eq!(j["held_at_prior"], true, "{j}");
    let focal_err = j["max_focal_rel_error"].as_f64().unwrap();
    assert!((focal_err - (768.0 / 554.0 - 1.0)).abs() < 1e-9, "{j}");
    let pp_err = j["max_principal_point_error_px"].as_f64().unwrap();
    assert!((pp_err - 6.0f64.hypot(3.5)).abs() < 1e-9, "{j}");
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("NOT determined either"), "no report line");
    assert!(html.contains("held at its prior"), "no report line");
}

/// Runs the demo through a fisheye lens of focal `focal` px without intrinsics and
/// checks what every such run must show; returns `demo.json` and `summary.json`.
fn fisheye_demo(out: &Path, focal: &str) -> (Value, Value) {
    let j = run_demo(out, &["--uncalibrated", "--fisheye", focal]);
    eprintln!("{j}");
    assert_eq!(j["registered"], 12, "{j}");
    assert_eq!(j["lens"], "fisheye", "{j}");
    let model = j["camera_model"].as_str().unwrap();
    assert!(model.ends_with("RADIAL_FISHEYE"), "{j}");
    assert!(j["max_focal_rel_error"].as_f64().unwrap() < 0.001, "{j}");
    let rel = j["mean_center_error"].as_f64().unwrap() / j["camera_extent"].as_f64().unwrap();
    assert!(rel < 6e-5, "{j}");
    assert!(j["mean_rotation_error_deg"].as_f64().unwrap() < 0.06, "{j}");
    (j, summary(out))
}

/// The synthetic scene through an equidistant fisheye lens 122° across the width,
/// without its intrinsics. Keypoints near the edges lie beyond the fold of the
/// perspective camera the model grows with; they must not stop an image from
/// registering (two of twelve did not), and once `auto` has chosen a fisheye model
/// the tracks are completed and adjusted through it. Measured: SIMPLE_RADIAL_FISHEYE,
/// focal 0.009 % off, centres 0.003 % of the path, rotations 0.028°; before the
/// readjustment 0.010 % and 0.099°, as when the model is asked for by name
/// (`--camera-model SIMPLE_RADIAL_FISHEYE`: 0.003 %, 0.035°). Every image registered
/// and given a fisheye model, it is not grown again (grown again, it came out as
/// good, and the first was kept).
#[test]
fn demo_through_a_fisheye_lens_without_intrinsics() {
    let tmp = tempfile::tempdir().unwrap();
    let (_, summary) = fisheye_demo(&tmp.path().join("demo"), "300");
    let cm = &summary["camera_model"];
    assert!(cm["fisheye_growth"].is_null(), "{cm}");
    assert_eq!(cm["selection"][0]["readjusted"], true, "{cm}");
}

/// As above, 160° across the width (the demo's default fisheye). The model grown
/// with a perspective camera goes wrong (SIMPLE_RADIAL chosen, its focal 15 % long,
/// rotations 5° off); 38 % or more from a pinhole at the corners, it is grown again
/// as a fisheye, and that model (truncated cost 2943 against 58812 px²) is kept.
/// Measured: focal 0.003 % off, centres 0.002 % of the path, rotations 0.041°.
#[test]
fn demo_through_a_wide_fisheye_lens_is_grown_as_a_fisheye() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let (_, summary) = fisheye_demo(&out, "240");
    let cm = &summary["camera_model"];
    assert_eq!(cm["fisheye_growth"]["kept"], "fisheye", "{cm}");
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        report.contains("grown again as a fisheye (its corners beyond what its first camera unprojects): the fisheye growth kept (12 images"),
        "the second growth is not in the report"
    );
    // Undistorted for pinhole-only tools: the lens's corners lie beyond 90° off the
    // axis, so the pinhole image is cropped (to 3/4 of the focal) instead of failing.
    let und = tmp.path().join("undistorted");
    undistort(&out, &und);
    let cameras = std::fs::read_to_string(und.join("sparse/cameras.txt")).unwrap();
    let line = cameras.lines().find(|l| !l.starts_with('#')).unwrap();
    let p: Vec<f64> = line
        .split_whitespace()
        .skip(4)
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        line.contains("PINHOLE") && (p[0] - 180.0).abs() < 0.5,
        "{line}"
    );
}

#[test]
fn report_without_a_model_or_without_points() {
    let tmp = tempfile::tempdir().unwrap();
    let run = |dir: &Path| {
        Command::new(env!("CARGO_BIN_EXE_parallax"))
            .arg("report")
            .arg(dir)
            .output()
            .unwrap()
    };
    let o = run(tmp.path());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no model"), "{err}");
    // A model whose points were all filtered: the report still opens and says why.
    let m = tmp.path().join("sparse/0");
    std::fs::create_dir_all(&m).unwrap();
    std::fs::write(m.join("cameras.txt"), "1 PINHOLE 100 80 90 90 50 40\n").unwrap();
    std::fs::write(
        m.join("images.txt"),
        "1 1 0 0 0 0 0 0 1 a.jpg\n\n2 1 0 0 0 -1 0 0 1 b.jpg\n\n",
    )
    .unwrap();
    std::fs::write(m.join("points3D.txt"), "").unwrap();
    let o = run(tmp.path());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let html = std::fs::read_to_string(tmp.path().join("report.html")).unwrap();
    assert!(html.contains("The model has no 3D points"), "says why");
    assert_eq!(html.matches("<tr id=\"img-").count(), 2);
    // A broken model file is named with its line.
    std::fs::write(m.join("images.txt"), "1 1 0 0 0 0 0 0\n").unwrap();
    let o = run(tmp.path());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("images.txt:1"), "{err}");
}

#[test]
fn fountain_quarter_without_intrinsics_self_calibrates() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&set.join("images"), &out, &["--focal-jackknife"]);
    assert!(ok, "{err}");
    assert!(stdout.contains("11 of 11 images registered"), "{stdout}");
    let s = summary(&out);
    // No EXIF in these photos: the prior says where it came from, and the
    // self-calibration from F is on record (these views on an arc do not determine it).
    let prior = &s["focal_priors"][0];
    assert!(
        prior["source"].as_str().unwrap().starts_with("default"),
        "{s}"
    );
    assert!(
        s["self_calibration"][0]["pairs"].as_u64().unwrap() >= 40,
        "{s}"
    );
    // The report says so too.
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(
        report.contains("921.6 px, default (1.2 max(w, h)) (self-calibration from F: "),
        "{report}"
    );
    // Focal and principal point against the truth (K scaled to 768 px, +0.5 convention).
    let k = common::strecha_k(&set);
    let p = s["models"][0]["cameras"][0]["params"].as_array().unwrap();
    let (f, cx, cy) = (
        p[0].as_f64().unwrap(),
        p[1].as_f64().unwrap(),
        p[2].as_f64().unwrap(),
    );
    let f_true = 0.5 * (k[0] + k[4]);
    eprintln!(
        "fountain quarter without K: focal {f:.2} (true {f_true:.2}), principal point ({cx:.2}, {cy:.2}) (true ({:.2}, {:.2}))",
        k[2] + 0.5,
        k[5] + 0.5
    );
    assert!((f / f_true - 1.0).abs() < 0.003, "focal {f} vs {f_true}");
    // The model says its views fix the focal (a formal uncertainty: measured
    // 0.011 %, where the reference is 0.08 % away).
    let cam = &s["models"][0]["cameras"][0];
    assert_eq!(cam["focal_determined"], true, "{cam}");
    assert!(
        cam["focal_relative_uncertainty"].as_f64().unwrap() < 0.001,
        "{cam}"
    );
    // The jackknife over the images is the honest error bar: the reference lies
    // within three of its deviations, where it lies seven formal ones away
    // (measured: 0.081 % off, jackknife 0.042 %, formal 0.011 %).
    let formal = cam["focal_relative_uncertainty"].as_f64().unwrap();
    let jack = cam["focal_jackknife_uncertainty"].as_f64().unwrap();
    let off = (f / f_true - 1.0).abs();
    eprintln!(
        "fountain quarter without K: focal {:.3} % off, jackknife {:.3} %, formal {:.3} %",
        100.0 * off,
        100.0 * jack,
        100.0 * formal
    );
    assert!(off < 3.0 * jack && jack > 2.0 * formal, "{cam}");
    // Refined from the image centre (6 px away) towards the truth.
    let pp_err = ((cx - k[2] - 0.5).powi(2) + (cy - k[5] - 0.5).powi(2)).sqrt();
    assert!(pp_err < 2.5, "principal point error {pp_err} px");
    // The principal point's jackknife too: the views fix it, and the truth lies
    // within four of its deviations per coordinate, where it lies up to nine formal
    // ones away (measured: 0.77 / 0.62 px off, jackknife 0.29 / 0.83 px, formal
    // 0.09 / 0.27 px).
    assert_eq!(cam["principal_point_determined"], true, "{cam}");
    for (a, (at, truth)) in [(cx, k[2] + 0.5), (cy, k[5] + 0.5)].into_iter().enumerate() {
        let jack = cam["principal_point_jackknife_px"][a].as_f64().unwrap();
        let formal = cam["principal_point_uncertainty_px"][a].as_f64().unwrap();
        assert!(
            (at - truth).abs() < 4.0 * jack && jack > formal,
            "axis {a}: {at} vs {truth}, {cam}"
        );
    }
    let mean = mean_centre_error(&out.join("sparse/0"), &set);
    eprintln!(
        "fountain quarter without K: mean centre error {:.2} mm",
        mean * 1e3
    );
    assert!(mean < 0.0035, "mean centre error {mean} m");
}

/// Herz-Jesus-P8 at quarter resolution without intrinsics: the candidate camera
/// models are fitted under one noise model, so a model that contains another fits
/// at least as well (measured: 0.007 % better or more; when each fit weighted the
/// observations by its own noise estimate, SIMPLE_RADIAL came out 0.55 % worse than
/// SIMPLE_PINHOLE here, and 4.2 % on four full-size photos of the set). No
/// distortion or second focal earns its place in these undistorted photos.
#[test]
fn herz_quarter_without_intrinsics_compares_nested_camera_models() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&set.join("images"), &out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
    let s = summary(&out);
    let sel = &s["camera_model"]["selection"][0];
    let rmse = |m: &str| {
        sel["fits"]
            .as_array()
            .unwrap()
            .iter()
            .find(|f| f["camera_model"] == m)
            .unwrap()["inlier_rmse_px"]
            .as_f64()
            .unwrap()
    };
    // (richer, simpler it contains)
    for (rich, simple) in [
        ("PINHOLE", "SIMPLE_PINHOLE"),
        ("SIMPLE_RADIAL", "SIMPLE_PINHOLE"),
        ("RADIAL", "SIMPLE_RADIAL"),
        ("OPENCV", "RADIAL"),
        ("OPENCV", "PINHOLE"),
    ] {
        let gain = 1.0 - rmse(rich) / rmse(simple);
        eprintln!(
            "Herz-Jesus quarter: {rich} over {simple}: {:.3} %",
            100.0 * gain
        );
        assert!(gain > -0.001, "{rich} fits worse than {simple}: {sel}");
    }
    assert_eq!(sel["chosen"], "SIMPLE_PINHOLE", "{sel}");
    assert_eq!(sel["cameras"][0]["chosen"], "SIMPLE_PINHOLE", "{sel}");
    let mean = mean_centre_error(&out.join("sparse/0"), &set);
    eprintln!(
        "Herz-Jesus quarter without K: mean centre error {:.2} mm",
        mean * 1e3
    );
    // Measured 3.62 mm.
    assert!(mean < 0.0045, "mean centre error {mean} m");
}

/// Writes `alter(photo)` of every photo of `set` as `NNNN.png` into `dir/images`.
fn altered_photos(
    set: &Path,
    dir: &Path,
    alter: impl Fn(image::DynamicImage) -> image::DynamicImage,
) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir(&images).unwrap();
    for e in std::fs::read_dir(set.join("images")).unwrap() {
        let path = e.unwrap().path();
        let name = path.file_stem().unwrap().to_str().unwrap().to_string();
        alter(image::open(&path).unwrap())
            .save(images.join(format!("{name}.png")))
            .unwrap();
    }
    images
}

/// Mean camera-centre error (metres) of a model of `altered_photos` copies against
/// the originals' ground truth.
fn mean_centre_error_of_copies(model: &Path, set: &Path) -> f64 {
    common::mean(&centre_errors_named(model, set, |n| {
        n.replace(".png", ".jpg")
    }))
}

/// The first model's first camera in `summary.json`: its model name and parameters.
fn first_camera(out: &Path) -> (String, Vec<f64>) {
    let cam = summary(out)["models"][0]["cameras"][0].clone();
    let params = cam["params"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    (cam["model"].as_str().unwrap().to_string(), params)
}

/// Herz-Jesus-P8 at quarter resolution, cropped to 576x416 from (0, 96): the
/// principal point lies 92 px right of and 52 px above the crop's centre, as in a
/// cropped photo. Without intrinsics the views put it there; the prior that keeps
/// principal points near the centre gives way (with a Gaussian prior of the same
/// width, measured: 32 px off and the cameras 30 mm off; with this one 1.6 px and
/// 3.9 mm).
#[test]
fn cropped_photos_without_intrinsics_find_the_principal_point() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8");
    let tmp = tempfile::tempdir().unwrap();
    let (x0, y0) = (0, 96);
    let images = altered_photos(&set, tmp.path(), |im| im.crop_imm(x0, y0, 576, 416));
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
    let k = common::strecha_k(&set);
    let (_, p) = first_camera(&out);
    let (cx, cy) = (k[2] + 0.5 - x0 as f64, k[5] + 0.5 - y0 as f64);
    let pp_err = ((p[1] - cx).powi(2) + (p[2] - cy).powi(2)).sqrt();
    let mean = mean_centre_error_of_copies(&out.join("sparse/0"), &set);
    eprintln!(
        "cropped Herz-Jesus without K: principal point ({:.1}, {:.1}), truth ({cx:.1}, {cy:.1}), error {pp_err:.2} px; focal {:.1} (truth {:.1}); mean centre error {:.2} mm",
        p[1],
        p[2],
        p[0],
        0.5 * (k[0] + k[4]),
        mean * 1e3
    );
    assert!(pp_err < 5.0, "principal point error {pp_err} px");
    assert!(mean < 0.007, "mean centre error {mean} m");
}

/// Windows cut from one photo, as if it were turned about its centre between
/// shots (each window an exact homography of the others, without parallax): the
/// run makes no model, and says that the photos were taken from one point.
#[test]
fn photos_from_one_point_are_reported_as_a_panorama() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let photo = image::open(set.join("images/0005.jpg")).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    for (k, (x, y)) in [(0, 0), (96, 48), (192, 96), (256, 128)]
        .into_iter()
        .enumerate()
    {
        photo
            .crop_imm(x, y, 512, 384)
            .save(images.join(format!("window_{k}.png")))
            .unwrap();
    }
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("no model"), "{stdout}");
    assert!(stdout.contains("pure rotation"), "{stdout}");
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(
        s["no_model_reason"]
            .as_str()
            .unwrap()
            .contains("a panorama"),
        "{s}"
    );
}

/// Views that a camera turned about its centre would take (each pixel of a 640x480
/// view, focal 700 px, sampled from fountain-P11's photo through `K_photo R
/// K_view^-1`, the homography of a rotation): through the focal prior (1.2 x 640,
/// 10 % long) the homographies' decompositions read as translations with parallax.
/// The run makes no model, and says that every verified pair is a pure rotation.
/// Before, the run kept a model of two of the views and 9 points.
#[test]
fn photos_turned_about_one_point_are_reported_as_a_panorama() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let k = common::strecha_k(&set);
    let src = image::open(set.join("images/0005.jpg")).unwrap().to_rgb8();
    let (w, h) = src.dimensions();
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir_all(&images).unwrap();
    let photo_k = nalgebra::Matrix3::new(k[0], 0.0, k[2], 0.0, k[4], k[5], 0.0, 0.0, 1.0);
    let view_k = nalgebra::Matrix3::new(700.0, 0.0, 319.5, 0.0, 700.0, 239.5, 0.0, 0.0, 1.0);
    for (n, yaw) in [-0.15f64, -0.075, 0.0, 0.075, 0.15].into_iter().enumerate() {
        let r = nalgebra::Rotation3::from_euler_angles(0.02 * n as f64, yaw, 0.0);
        let map = photo_k * r.matrix() * view_k.try_inverse().unwrap();
        let view = image::RgbImage::from_fn(640, 480, |u, v| {
            let q = map * nalgebra::Vector3::new(u as f64, v as f64, 1.0);
            let (x, y) = (q.x / q.z, q.y / q.z);
            if x < 0.0 || y < 0.0 || x > (w - 1) as f64 || y > (h - 1) as f64 {
                return image::Rgb([0, 0, 0]);
            }
            let (x0, y0) = (x.floor() as u32, y.floor() as u32);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (a, b) = (x - x0 as f64, y - y0 as f64);
            let c = |ch: usize| {
                let p = |xx, yy| src.get_pixel(xx, yy)[ch] as f64;
                let top = p(x0, y0) * (1.0 - a) + p(x1, y0) * a;
                let bottom = p(x0, y1) * (1.0 - a) + p(x1, y1) * a;
                (top * (1.0 - b) + bottom * b).round() as u8
            };
            image::Rgb([c(0), c(1), c(2)])
        });
        view.save(images.join(format!("turn_{n}.png"))).unwrap();
    }
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("no model"), "{stdout}");
    assert!(
        stdout.contains("every verified pair is a pure rotation"),
        "{stdout}"
    );
}

/// Writes every photo of `set` as seen through a lens that puts the point at
/// normalised image position `(xu, yu)` (through the set's K) at `(xd, yd)`:
/// each output pixel samples the photo (bilinear) at `undistort(xd, yd)`.
fn warped_photos(set: &Path, dir: &Path, undistort: impl Fn(f64, f64) -> (f64, f64)) -> PathBuf {
    let k = common::strecha_k(set);
    let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
    altered_photos(set, dir, |im| {
        let src = im.to_rgb8();
        let (w, h) = src.dimensions();
        let sample = |x: f64, y: f64, c: usize| -> u8 {
            if x < 0.0 || y < 0.0 || x > (w - 1) as f64 || y > (h - 1) as f64 {
                return 0;
            }
            let (x0, y0) = (x.floor() as u32, y.floor() as u32);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (a, b) = (x - x0 as f64, y - y0 as f64);
            let v = |xx, yy| src.get_pixel(xx, yy)[c] as f64;
            let top = v(x0, y0) * (1.0 - a) + v(x1, y0) * a;
            let bottom = v(x0, y1) * (1.0 - a) + v(x1, y1) * a;
            (top * (1.0 - b) + bottom * b).round() as u8
        };
        // K as given puts pixel centres at integers.
        image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(w, h, |u, v| {
            let (xu, yu) = undistort((u as f64 - cx) / fx, (v as f64 - cy) / fy);
            let (x, y) = (xu * fx + cx, yu * fy + cy);
            image::Rgb([sample(x, y, 0), sample(x, y, 1), sample(x, y, 2)])
        }))
    })
}

/// Herz-Jesus-P8 at quarter resolution seen through a barrel-distorting lens: each
/// photo resampled (bilinear) so that a point at normalised radius r moves to
/// r (1 + k r^2), k = -0.12 (8 % at the corners, 20 px). Without intrinsics a
/// radial model is chosen, its coefficient found, and the cameras come out as
/// accurate as from the undistorted photos (3.6 mm; measured here 4.3 mm).
#[test]
fn distorted_photos_without_intrinsics_find_the_distortion() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8");
    let k = common::strecha_k(&set);
    let (fx, fy, k1) = (k[0], k[4], -0.12);
    let tmp = tempfile::tempdir().unwrap();
    let images = warped_photos(&set, tmp.path(), |xd, yd| {
        let (mut xu, mut yu) = (xd, yd);
        for _ in 0..20 {
            let s = 1.0 + k1 * (xu * xu + yu * yu);
            (xu, yu) = (xd / s, yd / s);
        }
        (xu, yu)
    });
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
    let (model, p) = first_camera(&out);
    let f_true = 0.5 * (fx + fy);
    let mean = mean_centre_error_of_copies(&out.join("sparse/0"), &set);
    eprintln!(
        "distorted Herz-Jesus without K: {model} {p:?} (truth focal {f_true:.1}, k {k1}); mean centre error {:.2} mm",
        mean * 1e3
    );
    assert!(
        model == "SIMPLE_RADIAL" || model == "RADIAL",
        "{model} {p:?}"
    );
    assert!(
        (p[3] - k1).abs() < 0.01,
        "radial coefficient {} vs {k1}",
        p[3]
    );
    // The report says which model was chosen, with its coefficient.
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    let line = format!(
        "{model} chosen among 7 fitted, {} = {:.4}",
        if model == "RADIAL" { "k1" } else { "k" },
        p[3]
    );
    assert!(report.contains(&line), "{line} not in the report");
    assert!(
        (p[0] / f_true - 1.0).abs() < 0.005,
        "focal {} vs {f_true}",
        p[0]
    );
    assert!(mean < 0.0065, "mean centre error {mean} m");
    // The coefficient's formal uncertainty: determined, far under the coefficient
    // itself, and in the report. Measured: -0.12161 ± 0.00017, the truth 9 formal
    // deviations away (on photos the formal numbers are lower bounds, as the
    // focal's are).
    let s = summary(&out);
    let name = if model == "RADIAL" { "k1" } else { "k" };
    let sd = s["models"][0]["cameras"][0]["distortion_uncertainty"][name]
        .as_f64()
        .unwrap();
    eprintln!("{name} = {:.5} ± {sd:.5}", p[3]);
    assert!(sd > 0.0 && sd < 0.01 * k1.abs(), "{name} ± {sd}");
    assert!(
        report.contains("; distortion "),
        "no distortion in the report"
    );
}

/// OpenCV's calibration YAML (as `calibrateCamera` writes it) of a Strecha K (its
/// entries row by row) and distortion coefficients, for photos of `size`.
fn opencv_yaml(size: (u32, u32), k: &[f64], distortion: &[f64]) -> String {
    let d: Vec<String> = distortion.iter().map(|v| format!("{v:?}")).collect();
    format!(
        "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {:?}, 0., {:?}, 0., {:?}, {:?}, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: {}\n   cols: 1\n   dt: d\n   data: [ {} ]\n",
        size.0,
        size.1,
        k[0],
        k[2],
        k[4],
        k[5],
        d.len(),
        d.join(", ")
    )
}

/// Herz-Jesus-P8 at quarter resolution seen through the lens of OpenCV's chessboard
/// samples (its five-term distortion: k1 -0.266, k2 -0.0386, p1 0.00178, p2
/// -0.00028, k3 0.238, 11 % at the corners), with the lens given as OpenCV's
/// calibration file of the *full-size* photos (`calibrateCamera`'s YAML): the file
/// is read as FULL_OPENCV, scaled to the quarter-size copies, held fixed, and the
/// cameras come out as from the photos before the warp with K given (3.5 mm; measured
/// here 3.44 mm). A calibration of another aspect ratio is refused, naming the photo.
#[test]
fn calibration_file_of_the_full_size_photos_is_scaled_to_their_copies() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8");
    let k = common::strecha_k(&set);
    let (k1, k2, p1, p2, k3) = (-0.266, -0.0386, 0.00178, -0.00028, 0.238);
    let tmp = tempfile::tempdir().unwrap();
    let images = warped_photos(&set, tmp.path(), |xd, yd| {
        let (mut xu, mut yu) = (xd, yd);
        for _ in 0..100 {
            let r2 = xu * xu + yu * yu;
            let s = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            let tx = 2.0 * p1 * xu * yu + p2 * (r2 + 2.0 * xu * xu);
            let ty = p1 * (r2 + 2.0 * yu * yu) + 2.0 * p2 * xu * yu;
            (xu, yu) = ((xd - tx) / s, (yd - ty) / s);
        }
        (xu, yu)
    });
    // The full-size photos' calibration, pixel centres at integers as OpenCV's.
    let full = common::strecha_k(&shared().join("strecha/Herz-Jesus-P8"));
    let calib = tmp.path().join("calib.yml");
    std::fs::write(
        &calib,
        opencv_yaml((3072, 2048), &full, &[k1, k2, p1, p2, k3]),
    )
    .unwrap();
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &["--camera", calib.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
    let (model, p) = first_camera(&out);
    assert_eq!(model, "FULL_OPENCV");
    // The quarter-size K (its published entries are rounded to 3 decimals).
    let quarter = [k[0], k[4], k[2] + 0.5, k[5] + 0.5];
    for (a, b) in p[..4].iter().zip(quarter) {
        assert!((a - b).abs() < 2e-3, "{p:?} vs {quarter:?}");
    }
    assert_eq!(&p[4..], &[k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]);
    // summary.json gives the camera as read, and that it was scaled.
    let given = &summary(&out)["given_camera"];
    assert_eq!(given["model"], "FULL_OPENCV");
    assert_eq!(given["size"], serde_json::json!([3072, 2048]));
    assert_eq!(given["scaled_to_the_photos"], true);
    assert_eq!(given["params"][0].as_f64(), Some(full[0]));
    let mean = mean_centre_error_of_copies(&out.join("sparse/0"), &set);
    eprintln!(
        "Herz-Jesus through the chessboard lens, calibration file given: {:.2} mm",
        mean * 1e3
    );
    assert!(mean < 0.005, "mean centre error {mean} m");
    // The 640x480 chessboard calibration does not fit 768x512 photos.
    let chess = shared().join("opencv-chessboard/left_intrinsics.yml");
    let (ok, _, err) = reconstruct(
        &images,
        &tmp.path().join("out2"),
        &["--camera", chess.to_str().unwrap()],
    );
    assert!(!ok);
    assert!(
        err.contains(
            "--camera does not fit 0000.png: the camera is for 640x480 images, not 768x512"
        ),
        "{err}"
    );
}

/// fountain-P11 at quarter resolution seen through an equidistant fisheye lens
/// (`r_d = atan r`, 12 % at the corners): without intrinsics `auto` gives it a
/// fisheye model with its focal and no further terms, and the cameras come out as
/// accurate as from the undistorted photos (1.86 mm). Measured: SIMPLE_RADIAL_FISHEYE,
/// focal 0.02 % off, k = -0.0002, 1.84 mm. Before the fisheye models were candidates
/// RADIAL was chosen (k1 = -0.33, k2 = 0.14: a perspective polynomial bent to an
/// angle's), at 1.90 mm from bicubic-resampled copies.
#[test]
fn fisheye_photos_without_intrinsics_get_a_fisheye_model() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let k = common::strecha_k(&set);
    let f_true = 0.5 * (k[0] + k[4]);
    let tmp = tempfile::tempdir().unwrap();
    let images = warped_photos(&set, tmp.path(), |xd, yd| {
        let rd = (xd * xd + yd * yd).sqrt().max(1e-12);
        let s = rd.tan() / rd;
        (xd * s, yd * s)
    });
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("11 of 11 images registered"), "{stdout}");
    let (model, p) = first_camera(&out);
    let mean = mean_centre_error_of_copies(&out.join("sparse/0"), &set);
    eprintln!(
        "fisheye fountain without K: {model} {p:?} (truth focal {f_true:.1}, equidistant); mean centre error {:.2} mm",
        mean * 1e3
    );
    assert!(
        model == "SIMPLE_RADIAL_FISHEYE" || model == "RADIAL_FISHEYE",
        "{model} {p:?}"
    );
    assert!(p[3].abs() < 0.01, "k1 = {} (truth 0)", p[3]);
    // Readjusted through the fisheye model; every image registered, so not grown
    // again.
    let cm = &summary(&out)["camera_model"];
    assert_eq!(cm["selection"][0]["readjusted"], true, "{cm}");
    assert!(cm["fisheye_growth"].is_null(), "{cm}");
    assert!(
        (p[0] / f_true - 1.0).abs() < 0.003,
        "focal {} vs {f_true}",
        p[0]
    );
    assert!(mean < 0.003, "mean centre error {mean} m");
}

/// Photos in subfolders are found and named by their relative paths (COLMAP's
/// convention); an output folder inside the image folder is not read as photos on
/// a rerun, and `undistort` keeps the subfolders.
#[test]
fn photos_in_subfolders() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8/images");
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    for (sub, names) in [
        ("a", ["0001.jpg", "0003.jpg"]),
        ("b/c", ["0005.jpg", "0007.jpg"]),
    ] {
        std::fs::create_dir_all(images.join(sub)).unwrap();
        for n in names {
            std::fs::copy(set.join(n), images.join(sub).join(n)).unwrap();
        }
    }
    let out = images.join("out");
    for _ in 0..2 {
        let (ok, stdout, err) = reconstruct(&images, &out, &[]);
        assert!(ok, "{err}");
        assert!(stdout.contains("4 of 4 images registered"), "{stdout}");
        assert!(!err.contains("skipped"), "{err}");
    }
    let mut names: Vec<String> = common::model_images(&out.join("sparse/0"))
        .into_iter()
        .map(|m| m.name)
        .collect();
    names.sort();
    assert_eq!(
        names,
        ["a/0001.jpg", "a/0003.jpg", "b/c/0005.jpg", "b/c/0007.jpg"]
    );
    let und = images.join("undistorted");
    undistort(&out, &und);
    for n in &names {
        assert!(und.join("images").join(n).is_file(), "{n}");
    }
    // Neither output folder is taken for more photos.
    let (ok, stdout, err) = reconstruct(&images, &out, &[]);
    assert!(
        ok && stdout.contains("4 of 4 images registered"),
        "{stdout}{err}"
    );
}

/// The first `count` photos of a Strecha quarter-size set as PNG, the odd ones cut
/// to their central `zoom` (a fraction of each side) and enlarged back: one size,
/// two focal lengths (the second about 1 / `zoom` times the first), no EXIF.
fn zoomed_photos(set: &Path, count: usize, zoom: f64, dir: &Path) -> PathBuf {
    let images = dir.join("images");
    std::fs::create_dir(&images).unwrap();
    for k in 0..count {
        let photo = image::open(set.join(format!("images/{k:04}.jpg"))).unwrap();
        let (w, h) = (photo.width(), photo.height());
        let photo = if k % 2 == 1 {
            let (cw, ch) = (
                (w as f64 * zoom).round() as u32,
                (h as f64 * zoom).round() as u32,
            );
            let crop = photo.crop_imm((w - cw) / 2, (h - ch) / 2, cw, ch);
            crop.resize_exact(w, h, image::imageops::FilterType::CatmullRom)
        } else {
            photo
        };
        photo.save(images.join(format!("{k:04}.png"))).unwrap();
    }
    images
}

/// The camera id of each registered image of a COLMAP text model, by name.
fn camera_of_image(model: &Path) -> Vec<(String, String)> {
    let text = std::fs::read_to_string(model.join("images.txt")).unwrap();
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    let mut v: Vec<(String, String)> = (lines.chunks(2))
        .map(|c| {
            let f: Vec<&str> = c[0].split_whitespace().collect();
            (f[9].to_string(), f[8].to_string())
        })
        .collect();
    v.sort();
    v
}

/// Photos of one size without EXIF taken at two zoom settings.
/// - Seven fountain photos, the odd ones zoomed 1.25 times: they would share a
///   camera; their fundamental matrices say they were taken at two focals, and each
///   focal gets its camera. Measured 2.6 mm, the focals within 0.3 % (the seven
///   photos as they are: 1.7 mm; kept as one camera: about 820 mm and 20°).
/// - Herz-Jesus-P8, the odd photos zoomed 1.064 times: the view graph's per-photo
///   focals scatter as much, and its split leaves the last photo with the even
///   ones; the model's points put that photo's own focal 2.4 % (some 40
///   deviations) off its camera's, and it moves. Measured 9.4 mm (on
///   `bench/altered_photos.py`'s qh-zoom-0.94: 5.4 mm, without the move 123, as
///   one camera 397). Four photos a camera fix its principal point less well.
#[test]
fn photos_at_two_zoom_settings_get_a_camera_each() {
    let tmp = tempfile::tempdir().unwrap();
    let fountain = shared().join("strecha-quarter/fountain-P11");
    let herz = shared().join("strecha-quarter/Herz-Jesus-P8");
    for (set, count, zoom, bound) in [(&fountain, 7, 0.8, 0.008), (&herz, 8, 0.94, 0.016)] {
        let dir = tmp.path().join(format!("{count}"));
        std::fs::create_dir(&dir).unwrap();
        let images = zoomed_photos(set, count, zoom, &dir);
        let out = dir.join("out");
        let (ok, stdout, err) = reconstruct(&images, &out, &[]);
        assert!(ok, "{err}");
        assert!(
            stdout.contains(&format!("{count} of {count} images registered")),
            "{stdout}"
        );
        assert!(stdout.contains("taken at 2 focal lengths"), "{stdout}");
        // Even photos on one camera, odd ones on another.
        let ids = camera_of_image(&out.join("sparse/0"));
        let even = &ids[0].1;
        let odd = &ids[1].1;
        assert_ne!(even, odd, "{ids:?}");
        for (k, (_, c)) in ids.iter().enumerate() {
            assert_eq!(c, if k % 2 == 0 { even } else { odd }, "{ids:?}\n{stdout}");
        }
        // The adjusted focal of each camera against the truth (and 1 / zoom times it).
        let truth = common::strecha_k(set)[0];
        let cameras = std::fs::read_to_string(out.join("sparse/0/cameras.txt")).unwrap();
        for line in cameras.lines().filter(|l| !l.starts_with('#')) {
            let f: Vec<&str> = line.split_whitespace().collect();
            let scale = if f[0] == odd { 1.0 / zoom } else { 1.0 };
            let focal: f64 = f[4].parse().unwrap();
            assert!((focal / (truth * scale) - 1.0).abs() < 0.01, "{line}");
        }
        let mean = common::mean(&centre_errors_named(&out.join("sparse/0"), set, |n| {
            n.replace(".png", ".jpg")
        }));
        let said: Vec<&str> = stdout
            .lines()
            .filter(|l| l.starts_with("cameras:"))
            .collect();
        eprintln!(
            "zoom {zoom}: mean centre error {:.2} mm; {said:?}",
            mean * 1e3
        );
        assert!(mean < bound, "zoom {zoom}: {mean} m");
        if count == 7 {
            // Told that the photos share a camera, they keep one.
            let single = dir.join("single");
            let (ok, stdout, err) = reconstruct(&images, &single, &["--cameras", "single"]);
            assert!(ok && !stdout.contains("focal lengths"), "{stdout}{err}");
            assert_eq!(summary(&single)["camera_splits"], serde_json::json!([]));
        }
    }
}

/// `--cameras per-folder` gives each subfolder its own camera (a rig's cameras), and
/// `per-image` each photo; `auto` shares one among photos of one size and device.
#[test]
fn cameras_per_folder_and_per_image() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8");
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    for (sub, names) in [
        ("left", ["0000.jpg", "0002.jpg", "0004.jpg", "0006.jpg"]),
        ("right", ["0001.jpg", "0003.jpg", "0005.jpg", "0007.jpg"]),
    ] {
        std::fs::create_dir_all(images.join(sub)).unwrap();
        for n in names {
            std::fs::copy(set.join("images").join(n), images.join(sub).join(n)).unwrap();
        }
    }
    for (grouping, cameras) in [("auto", 1), ("per-folder", 2), ("per-image", 8)] {
        let out = tmp.path().join(format!("out-{grouping}"));
        let (ok, stdout, err) = reconstruct(&images, &out, &["--cameras", grouping]);
        assert!(ok, "{err}");
        assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
        let ids = camera_of_image(&out.join("sparse/0"));
        let mut distinct: Vec<&String> = ids.iter().map(|(_, c)| c).collect();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), cameras, "{grouping}: {ids:?}");
        if grouping == "per-folder" {
            for (name, camera) in &ids {
                let folder = name.split('/').next().unwrap();
                let first = ids.iter().find(|(n, _)| n.starts_with(folder)).unwrap();
                assert_eq!(camera, &first.1, "{name} and {} share a folder", first.0);
            }
        }
        let s = summary(&out);
        assert_eq!(s["focal_priors"].as_array().unwrap().len(), cameras, "{s}");
        // The report lists four cameras by name and counts the rest.
        let report = std::fs::read_to_string(out.join("report.html")).unwrap();
        assert_eq!(
            report.contains("and 4 more cameras (summary.json)"),
            cameras == 8,
            "{grouping}"
        );
        let errors = centre_errors_named(&out.join("sparse/0"), &set, |n| {
            n.rsplit('/').next().unwrap().to_string()
        });
        let mean = common::mean(&errors);
        eprintln!(
            "--cameras {grouping}: mean centre error {:.2} mm",
            mean * 1e3
        );
        // Measured: auto 3.5, per-folder 4.8, per-image 8.9 mm (each photo's own
        // focal is fixed by fewer points). Per image, with each principal point
        // freed as a shared one is, 28.5 mm: a camera's principal point is held at
        // the centre until the camera has three images.
        let bound = if cameras == 8 { 0.015 } else { 0.0065 };
        assert!(mean < bound, "--cameras {grouping}: {mean} m");
    }
    // --single-camera is `--cameras single`, and the two do not combine.
    let (ok, _, err) = reconstruct(
        &images,
        &tmp.path().join("out-both"),
        &["--cameras", "per-image", "--single-camera"],
    );
    assert!(!ok && err.contains("cannot be used with"), "{err}");
}

/// A rig of two calibrated cameras, each in its own folder: `--camera FOLDER=CAMERA`
/// for each. Herz-Jesus-P8 at quarter resolution, the even photos in `left` as they
/// are (their K as a spec), the odd ones in `right` at half that size (a 2x2 box
/// filter) with OpenCV's YAML of the quarter-size photos, scaled to them. Each
/// folder keeps its own camera, held fixed; measured 3.65 mm (K given to all the
/// quarter-size photos: 3.5 mm). A folder left out gets its camera estimated, the
/// given one held: measured 4.31 mm, focal 0.02 % off (SIMPLE_PINHOLE for it, as
/// the camera-model rule chose before the held camera anchored the aspect ratio:
/// 19.7 mm, focal 0.18 % off). A camera for
/// every image given beside folder cameras, or a folder without images, is refused
/// with what to do.
#[test]
fn rig_cameras_given_per_folder() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8");
    let k = common::strecha_k(&set);
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    for sub in ["left", "right"] {
        std::fs::create_dir_all(images.join(sub)).unwrap();
    }
    for i in 0..8 {
        let name = format!("{i:04}.jpg");
        let src = set.join("images").join(&name);
        if i % 2 == 0 {
            std::fs::copy(&src, images.join("left").join(&name)).unwrap();
        } else {
            let im = image::open(&src).unwrap().to_rgb8();
            let (w, h) = (im.width() / 2, im.height() / 2);
            let half = image::RgbImage::from_fn(w, h, |x, y| {
                let px = |dx, dy| im.get_pixel(2 * x + dx, 2 * y + dy).0;
                let q = [px(0, 0), px(1, 0), px(0, 1), px(1, 1)];
                image::Rgb(std::array::from_fn(|c| {
                    ((q.iter().map(|p| p[c] as u32).sum::<u32>() + 2) / 4) as u8
                }))
            });
            half.save(images.join("right").join(format!("{i:04}.png")))
                .unwrap();
        }
    }
    let calib = tmp.path().join("right.yml");
    std::fs::write(&calib, opencv_yaml((768, 512), &k, &[0.0; 4])).unwrap();
    let left = format!("left={}", camera_of(&set));
    let right = format!("right={}", calib.display());
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &["--camera", &left, "--camera", &right]);
    assert!(ok, "{err}");
    assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
    // Two cameras, each the one given to its folder.
    let cameras = std::fs::read_to_string(out.join("sparse/0/cameras.txt")).unwrap();
    let cams: Vec<Vec<&str>> = (cameras.lines())
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().collect())
        .collect();
    assert_eq!(cams.len(), 2, "{cameras}");
    let params = |w: &str| -> Vec<f64> {
        let c = cams.iter().find(|c| c[2] == w).expect(w);
        c[4..].iter().map(|v| v.parse().unwrap()).collect()
    };
    let (quarter, half) = (params("768"), params("384"));
    assert_eq!(quarter, [k[0], k[4], k[2] + 0.5, k[5] + 0.5]);
    // OpenCV's pixel convention (+0.5), then halved.
    let expect = [
        k[0] / 2.0,
        k[4] / 2.0,
        (k[2] + 0.5) / 2.0,
        (k[5] + 0.5) / 2.0,
    ];
    for (a, b) in half[..4].iter().zip(expect) {
        assert!((a - b).abs() < 1e-9, "{half:?} vs {expect:?}");
    }
    let s = summary(&out);
    assert!(s["given_camera"].is_null(), "{s}");
    let given = s["given_cameras"].as_array().unwrap();
    assert_eq!(given.len(), 2);
    assert_eq!(given[0]["folder"], "left");
    assert_eq!(given[1]["folder"], "right");
    assert_eq!(given[1]["size"], serde_json::json!([768, 512]));
    assert_eq!(given[1]["scaled_to_the_photos"], true);
    assert_eq!(s["intrinsics"], "given (held fixed)");
    // The mean camera-centre error of a rig's model (photos named as in the set).
    let rig_error = |out: &Path, what: &str| {
        let errors = centre_errors_named(&out.join("sparse/0"), &set, |n| {
            n.rsplit('/').next().unwrap().replace(".png", ".jpg")
        });
        let mean = common::mean(&errors);
        eprintln!("{what}: mean centre error {:.2} mm", mean * 1e3);
        mean
    };
    let mean = rig_error(&out, "rig of two given cameras");
    assert!(mean < 0.005, "mean centre error {mean} m");
    // One calibration file for photos of both sizes: scaled to each, one camera
    // per size (before, every photo took the camera scaled to the first).
    let out5 = tmp.path().join("out5");
    let (ok, stdout, err) = reconstruct(&images, &out5, &["--camera", calib.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
    let cameras = std::fs::read_to_string(out5.join("sparse/0/cameras.txt")).unwrap();
    assert_eq!(
        cameras.lines().filter(|l| !l.starts_with('#')).count(),
        2,
        "{cameras}"
    );
    let mean = rig_error(&out5, "one calibration file, photos of two sizes");
    assert!(mean < 0.005, "mean centre error {mean} m");
    // A folder without a camera: its camera estimated, the other held as given.
    let out2 = tmp.path().join("out2");
    let (ok, stdout, err) = reconstruct(&images, &out2, &["--camera", &left]);
    assert!(ok, "{err}");
    assert!(stdout.contains("8 of 8 images registered"), "{stdout}");
    assert!(
        stdout.contains("cameras: given for 1 folder(s); estimated for the images in 'right'"),
        "{stdout}"
    );
    let s = summary(&out2);
    assert_eq!(s["estimated_camera_folders"], serde_json::json!(["right"]));
    assert!(
        (s["intrinsics"].as_str().unwrap()).starts_with("given (held fixed) for the cameras"),
        "{s}"
    );
    let cams = &s["models"][0]["cameras"];
    let values = |c: &serde_json::Value| -> Vec<f64> {
        (c["params"].as_array().unwrap().iter())
            .map(|v| v.as_f64().unwrap())
            .collect()
    };
    let (held, estimated) = (values(&cams[0]), values(&cams[1]));
    assert_eq!(held, [k[0], k[4], k[2] + 0.5, k[5] + 0.5]);
    assert!(cams[0]["focal_relative_uncertainty"].is_null(), "{s}");
    assert_eq!(cams[1]["focal_determined"], true, "{s}");
    // Against the truth at half size (OpenCV's convention as above).
    let two_focals =
        !cams[1]["model"].as_str().unwrap().starts_with("SIMPLE") && cams[1]["model"] != "RADIAL";
    let focal = if two_focals {
        (estimated[0] + estimated[1]) / 2.0
    } else {
        estimated[0]
    };
    let truth = (k[0] + k[4]) / 4.0;
    eprintln!(
        "rig with one camera estimated: {} {estimated:?}, focal {:.3} % off",
        cams[1]["model"],
        100.0 * (focal / truth - 1.0)
    );
    assert!((focal / truth - 1.0).abs() < 0.003, "{estimated:?}");
    let mean = rig_error(&out2, "rig with one camera estimated");
    assert!(mean < 0.008, "mean centre error {mean} m");
    // The report speaks of the estimated camera only, by its number.
    let report = std::fs::read_to_string(out2.join("report.html")).unwrap();
    for line in [
        "focal start</th><td>camera 2: 460.8 px, default",
        "camera model</th><td>camera 2: PINHOLE chosen",
        "focal length</th><td>camera 2: ",
    ] {
        assert!(report.contains(line), "{line}");
    }
    // A camera for all beside folder cameras.
    let all = camera_of(&set);
    let (ok, _, err) = reconstruct(
        &images,
        &tmp.path().join("out3"),
        &["--camera", &all, "--camera", &right],
    );
    assert!(!ok);
    assert!(
        err.contains("give it once, or one --camera FOLDER=CAMERA"),
        "{err}"
    );
    let (ok, _, err) = reconstruct(
        &images,
        &tmp.path().join("out4"),
        &[
            "--camera",
            &left,
            "--camera",
            &right,
            "--camera",
            "top=PINHOLE:1,1,1,1",
        ],
    );
    assert!(!ok);
    assert!(
        err.contains("--camera top=: no image lies in folder 'top'"),
        "{err}"
    );
}

/// Four photos along the arc (every third of fountain-P11 at quarter resolution),
/// no intrinsics. The pair with the most inliers is a dead end: from 0001 and 0004,
/// 0007 sees too few points. A later initial pair registers all four, and the
/// principal point is refined although the model has only four images.
#[test]
fn four_photos_without_intrinsics() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let tmp = tempfile::tempdir().unwrap();
    let images = common::copy_images(
        &set.join("images"),
        &["0001.jpg", "0004.jpg", "0007.jpg", "0010.jpg"],
        tmp.path(),
    );
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &[]);
    assert!(ok, "{err}");
    assert!(stdout.contains("4 of 4 images registered"), "{stdout}");
    let k = common::strecha_k(&set);
    let (_, p) = first_camera(&out);
    let f_true = 0.5 * (k[0] + k[4]);
    let pp_err = ((p[1] - k[2] - 0.5).powi(2) + (p[2] - k[5] - 0.5).powi(2)).sqrt();
    let mean = mean_centre_error(&out.join("sparse/0"), &set);
    eprintln!(
        "four fountain photos without K: focal {:.2} (true {f_true:.2}), principal point error {pp_err:.2} px, mean centre error {:.2} mm",
        p[0],
        mean * 1e3
    );
    assert!(
        (p[0] / f_true - 1.0).abs() < 0.005,
        "focal {} vs {f_true}",
        p[0]
    );
    // The image centre is 5.6 px from the truth; measured 0.9 px.
    assert!(pp_err < 3.0, "principal point error {pp_err} px");
    // Measured 1.9 mm here (eval_sfm: 1.5 mm; with the principal point held at the
    // image centre, as it was below five images, 5.6 mm).
    assert!(mean < 0.003, "mean centre error {mean} m");
}

#[test]
fn killed_run_resumes_to_the_same_result() {
    let set = shared().join("strecha-quarter/Herz-Jesus-P8/images");
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    let (ok, _, err) = reconstruct(&set, &a, &["--threads", "2"]);
    assert!(ok, "{err}");
    // Kill a second run once its database holds some work, then run it again.
    let mut child = Command::new(env!("CARGO_BIN_EXE_parallax"))
        .arg("reconstruct")
        .arg(&set)
        .arg("-o")
        .arg(&b)
        .args(["--threads", "2"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    while !b.join("database.db").exists() && start.elapsed().as_secs() < 30 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    std::thread::sleep(std::time::Duration::from_millis(1500));
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(
        !b.join("summary.json").exists() && !b.join("sparse/0/points3D.txt").exists(),
        "the run finished before it was killed: the test must kill it earlier"
    );
    let (ok, _, err) = reconstruct(&set, &b, &["--threads", "2"]);
    assert!(ok, "{err}");
    for f in ["cameras.txt", "images.txt", "points3D.txt", "points3D.bin"] {
        assert_eq!(
            std::fs::read(a.join("sparse/0").join(f)).unwrap(),
            std::fs::read(b.join("sparse/0").join(f)).unwrap(),
            "{f} differs after resuming"
        );
    }
    // No temporary files left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&b)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty());
}

/// Fountain quarter in `dir/images`: the even photos with an EXIF focal (35 mm
/// equivalent 32, the truth being 32.4), the odd ones as `odd(from, to)` writes them.
fn fountain_with_exif_on_even(dir: &Path, odd: impl Fn(&Path, &Path)) -> PathBuf {
    let set = shared().join("strecha-quarter/fountain-P11/images");
    let images = dir.join("images");
    std::fs::create_dir(&images).unwrap();
    for k in 0..11 {
        let name = format!("{k:04}.jpg");
        if k % 2 == 0 {
            let jpeg = std::fs::read(set.join(&name)).unwrap();
            std::fs::write(images.join(&name), common::with_exif_35mm(&jpeg, 32)).unwrap();
        } else {
            odd(&set.join(&name), &images.join(&name));
        }
    }
    images
}

/// A camera per photo, half of them with an EXIF focal (35 mm equivalent 32, the
/// truth is 32.4) and half without: each photo without is self-calibrated from
/// its pairs with the others, the EXIF cameras held as anchors.
#[test]
fn a_camera_per_photo_is_self_calibrated_from_pairs_with_other_cameras() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let tmp = tempfile::tempdir().unwrap();
    let images = fountain_with_exif_on_even(tmp.path(), |from, to| {
        std::fs::copy(from, to).unwrap();
    });
    let out = tmp.path().join("out");
    let (ok, stdout, err) = reconstruct(&images, &out, &["--cameras", "per-image"]);
    assert!(ok, "{err}");
    assert!(stdout.contains("11 of 11 images registered"), "{stdout}");
    let s = summary(&out);
    let k = common::strecha_k(&set);
    let f_true = 0.5 * (k[0] + k[4]);
    let calibrated = s["self_calibration"].as_array().unwrap();
    assert_eq!(calibrated.len(), 5, "{s}");
    let mut determined = 0;
    for c in calibrated {
        // A photo of its own: every pair is with another camera.
        assert_eq!(c["pairs"], c["pairs_with_other_cameras"], "{c}");
        assert!(c["pairs"].as_u64().unwrap() >= 4, "{c}");
        let f = c["focal_px"].as_f64().unwrap();
        eprintln!(
            "camera {}: focal {f:.1} ({:+.2} % from the truth), relative uncertainty {}",
            c["camera"],
            100.0 * (f / f_true - 1.0),
            c["relative_uncertainty"]
        );
        // The EXIF anchors are 1.2 % short; the default prior would be 33 % long.
        assert!((f / f_true - 1.0).abs() < 0.03, "{c}");
        let prior = &s["focal_priors"][c["camera"].as_u64().unwrap() as usize - 1];
        let used = prior["source"]
            .as_str()
            .unwrap()
            .starts_with("self_calibration");
        assert_eq!(used, c["determined"] == true, "{prior} {c}");
        determined += used as usize;
    }
    // Measured: all five determined (relative uncertainty 0.07–0.08, at most 0.1).
    assert!(determined >= 3, "{s}");
    // The report says where each focal started.
    let report = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(report.contains("focal start"), "{report}");
    assert!(
        report.contains("camera 1: 682.7 px, exif_35mm_equivalent; camera 2: "),
        "{report}"
    );
    let mean = mean_centre_error(&out.join("sparse/0"), &set);
    eprintln!(
        "a camera per photo, half with EXIF: mean centre error {:.2} mm",
        mean * 1e3
    );
    // Measured 9.5 mm: each photo's own focal is fixed by fewer points.
    assert!(mean < 0.015, "{mean} m");
}

/// Two cameras, one with an EXIF focal (the even photos) and one without (the odd
/// photos, resized to 0.8: its default prior is 33 % long), with a model of two
/// focals asked for. The model is grown with one focal and fitted at the end:
/// grown with two from the first pair, it came out mirrored (rotations 178° off,
/// 1.9 m centre error) although every image registered.
#[test]
fn two_focal_models_asked_for_are_fitted_once_the_model_is_grown() {
    let set = shared().join("strecha-quarter/fountain-P11");
    let tmp = tempfile::tempdir().unwrap();
    let images = fountain_with_exif_on_even(tmp.path(), |from, to| {
        (image::open(from).unwrap())
            .resize_exact(614, 410, image::imageops::FilterType::Triangle)
            .save(to)
            .unwrap();
    });
    for model in ["PINHOLE", "OPENCV"] {
        let out = tmp.path().join(model);
        let (ok, stdout, err) = reconstruct(&images, &out, &["--camera-model", model]);
        assert!(ok, "{err}");
        assert!(stdout.contains("11 of 11 images registered"), "{stdout}");
        let text = std::fs::read_to_string(out.join("sparse/0/cameras.txt")).unwrap();
        let models: Vec<&str> = (text.lines())
            .filter(|l| !l.starts_with('#'))
            .filter_map(|l| l.split_whitespace().nth(1))
            .collect();
        assert_eq!(models, vec![model; 2], "{text}");
        let mean = mean_centre_error(&out.join("sparse/0"), &set);
        eprintln!(
            "{model} asked for, two cameras: mean centre error {:.2} mm",
            mean * 1e3
        );
        // Measured 2.3 (PINHOLE) and 2.4 mm (OPENCV) on the Python-resized set.
        assert!(mean < 0.006, "{model}: {mean} m");
    }
}

/// A photo whose EXIF is mended after its features were extracted keeps its
/// features, and its new EXIF is stored, so the focal prior is what a fresh run
/// would take.
#[test]
fn exif_mended_after_extraction_is_read_again() {
    let set = shared().join("strecha-quarter/fountain-P11/images");
    let tmp = tempfile::tempdir().unwrap();
    let images = tmp.path().join("images");
    std::fs::create_dir(&images).unwrap();
    let photo = images.join("0000.jpg");
    let jpeg = std::fs::read(set.join("0000.jpg")).unwrap();
    std::fs::write(&photo, &jpeg).unwrap();
    let db = tmp.path().join("database.db");
    let features = || {
        let o = Command::new(env!("CARGO_BIN_EXE_parallax"))
            .arg("features")
            .arg(&images)
            .arg("--database")
            .arg(&db)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let db = parallax_io::Database::open(&db).unwrap();
        let (id, ..) = db.images().unwrap()[0].clone();
        (
            String::from_utf8_lossy(&o.stdout).to_string(),
            db.exif(id).unwrap(),
        )
    };
    let (stdout, exif) = features();
    assert!(stdout.contains("1 images extracted"), "{stdout}");
    assert_eq!(exif, parallax_io::ExifInfo::default());
    // The same pixels with an EXIF block.
    std::fs::write(&photo, common::with_exif_35mm(&jpeg, 24)).unwrap();
    let (stdout, exif) = features();
    assert!(
        stdout.contains("1 already in"),
        "the features are reused: {stdout}"
    );
    assert_eq!(exif.focal_length_35mm, Some(24.0), "{exif:?}");
}

/// Repeated structure: the courtyard's four walls repeat one pattern, so that
/// about half of the verified pairs join views of different walls, with as many
/// inliers as true neighbours have, and wrong matches to the model can agree with
/// a wrong pose. No view may be placed there: before registrations had to stand
/// out from a rival pose, the primary model held 31 of the 36 views, half of
/// them turned 140° from the truth (mean centre error 2.0 for a path 5.0 long).
#[test]
fn demo_courtyard_of_alike_walls_places_no_view_wrong() {
    let tmp = tempfile::tempdir().unwrap();
    let j = run_demo(
        &tmp.path().join("courtyard"),
        &["--courtyard", "--views", "36"],
    );
    eprintln!("{j}");
    assert_eq!(j["path"], "courtyard", "{j}");
    let extent = j["camera_extent"].as_f64().unwrap();
    assert!(
        j["max_center_error"].as_f64().unwrap() < 0.01 * extent,
        "{j}"
    );
    assert!(j["registered"].as_u64().unwrap() >= 12, "{j}");
}
