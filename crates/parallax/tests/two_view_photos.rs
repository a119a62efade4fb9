//! `parallax two-view` on real photos (Strecha, quarter resolution) against the
//! ground truth, and on bad input.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn shared() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data")
}

fn read_cam(path: &Path) -> (Vec<Vec<f64>>, [[f64; 3]; 3], [f64; 3]) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let rows: Vec<Vec<f64>> = text
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect())
        .collect();
    let r = [
        [rows[4][0], rows[4][1], rows[4][2]],
        [rows[5][0], rows[5][1], rows[5][2]],
        [rows[6][0], rows[6][1], rows[6][2]],
    ];
    (rows[0..3].to_vec(), r, [rows[7][0], rows[7][1], rows[7][2]])
}

type M3 = nalgebra::Matrix3<f64>;
type V3 = nalgebra::Vector3<f64>;

fn two_view(
    img1: &Path,
    img2: &Path,
    camera: Option<&str>,
    json: &Path,
) -> (bool, String, Option<Value>) {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_parallax"));
    cmd.arg("two-view")
        .arg(img1)
        .arg(img2)
        .arg("--json")
        .arg(json);
    if let Some(c) = camera {
        cmd.args(["--camera", c]);
    }
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    let j = std::fs::read_to_string(json)
        .ok()
        .map(|t| serde_json::from_str(&t).unwrap());
    (out.status.success(), err, j)
}

/// Consecutive pairs with the ground-truth K: rotation and translation-direction
/// errors against the ground truth, and inlier counts.
fn check_dataset(
    name: &str,
    median_rot: f64,
    median_t: f64,
    max_rot: f64,
    max_t: f64,
    min_inliers: u64,
) {
    let dir = shared().join("strecha-quarter").join(name);
    let mut names: Vec<String> = std::fs::read_dir(dir.join("images"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.ends_with(".jpg"))
        .collect();
    names.sort();
    let tmp = tempfile::tempdir().unwrap();
    let (mut rot, mut tra) = (Vec::new(), Vec::new());
    for w in names.windows(2) {
        let (k, r1, c1) = read_cam(&dir.join("gt").join(format!("{}.camera", w[0])));
        let (_, r2, c2) = read_cam(&dir.join("gt").join(format!("{}.camera", w[1])));
        let (r1, r2) = (M3::from_fn(|i, j| r1[i][j]), M3::from_fn(|i, j| r2[i][j]));
        let (c1, c2) = (V3::from(c1), V3::from(c2));
        let r_true = r2.transpose() * r1;
        let t_true = r2.transpose() * (c1 - c2);
        // Strecha's K has pixel centres at integers; Parallax's at half-integers.
        let cam = format!(
            "PINHOLE:{},{},{},{}",
            k[0][0],
            k[1][1],
            k[0][2] + 0.5,
            k[1][2] + 0.5
        );
        let json = tmp.path().join("o.json");
        let (ok, err, j) = two_view(
            &dir.join("images").join(&w[0]),
            &dir.join("images").join(&w[1]),
            Some(&cam),
            &json,
        );
        assert!(ok, "{err}");
        let j = j.unwrap();
        assert_eq!(j["configuration"], "calibrated", "{}-{}", w[0], w[1]);
        let r = M3::from_fn(|a, b| j["R"][a][b].as_f64().unwrap());
        let t = V3::new(
            j["t"][0].as_f64().unwrap(),
            j["t"][1].as_f64().unwrap(),
            j["t"][2].as_f64().unwrap(),
        );
        let re = parallax_geometry::angle_between_deg(&r, &r_true);
        let te = t.cross(&t_true).norm().atan2(t.dot(&t_true)).to_degrees();
        let inl = j["num_inliers"].as_u64().unwrap();
        eprintln!(
            "{name} {}-{}: rotation {re:.4} deg, translation {te:.4} deg, {inl} inliers",
            w[0], w[1]
        );
        assert!(inl >= min_inliers, "{}-{}: {inl} inliers", w[0], w[1]);
        assert!(
            re <= max_rot && te <= max_t,
            "{}-{}: {re} deg, {te} deg",
            w[0],
            w[1]
        );
        assert!(j["num_points"].as_u64().unwrap() as f64 > 0.9 * inl as f64);
        rot.push(re);
        tra.push(te);
    }
    rot.sort_by(f64::total_cmp);
    tra.sort_by(f64::total_cmp);
    let (mr, mt) = (rot[rot.len() / 2], tra[tra.len() / 2]);
    eprintln!("{name}: median rotation {mr:.4} deg, median translation {mt:.4} deg");
    assert!(
        mr <= median_rot && mt <= median_t,
        "{name}: medians {mr} deg, {mt} deg"
    );
}

// Quarter resolution (768x512): 4x coarser pixels than the full-resolution
// bounds (0.1 / 1 deg median, 0.3 / 2 deg worst), so these are looser.
#[test]
fn fountain_quarter_consecutive_pairs() {
    check_dataset("fountain-P11", 0.15, 0.6, 0.3, 1.5, 1000);
}

#[test]
fn herz_jesus_quarter_consecutive_pairs() {
    check_dataset("Herz-Jesus-P8", 0.15, 0.6, 0.3, 1.5, 1000);
}

#[test]
fn bad_and_degenerate_input() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let img = shared().join("strecha-quarter/fountain-P11/images/0000.jpg");
    let other = shared().join("strecha-quarter/Herz-Jesus-P8/images/0004.jpg");
    let json = d.join("o.json");
    // Missing image.
    let (ok, err, _) = two_view(&img, &d.join("missing.jpg"), None, &json);
    assert!(!ok && err.contains("missing.jpg"), "{err}");
    // Corrupt image.
    let bad = d.join("corrupt.jpg");
    std::fs::write(&bad, b"\xFF\xD8\xFF\xE0 this is not a jpeg").unwrap();
    let (ok, err, _) = two_view(&img, &bad, None, &json);
    assert!(
        !ok && err.contains("corrupt.jpg") && err.lines().count() == 1,
        "{err}"
    );
    // Flat grey image.
    let grey = d.join("grey.png");
    image::GrayImage::from_pixel(320, 240, image::Luma([128u8]))
        .save(&grey)
        .unwrap();
    let (ok, err, _) = two_view(&img, &grey, None, &json);
    assert!(
        !ok && err.contains("grey.png") && err.contains("no texture"),
        "{err}"
    );
    assert!(!json.exists(), "no output for failed runs");
    // Unrelated photos: a result that says so.
    let (ok, err, j) = two_view(&img, &other, None, &json);
    assert!(ok, "{err}");
    let j = j.unwrap();
    let conf = j["configuration"].as_str().unwrap();
    assert!(
        conf == "unrelated" || conf == "degenerate",
        "{conf}: {} inliers",
        j["num_inliers"]
    );
    // Identical images: degenerate, with the reason.
    let (ok, err, j) = two_view(&img, &img, Some("PINHOLE:690,690,384,256"), &json);
    assert!(ok, "{err}");
    let j = j.unwrap();
    assert_eq!(j["configuration"], "degenerate");
    assert!(j["warnings"][0].as_str().unwrap().contains("identical"));
}

fn parallax(args: &[&str]) -> (bool, String, String) {
    common::run_parallax(args)
}

#[test]
fn features_and_match_into_the_database_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let imgs = tmp.path().join("images");
    std::fs::create_dir(&imgs).unwrap();
    let src = shared().join("strecha-quarter/Herz-Jesus-P8/images");
    for n in ["0000.jpg", "0001.jpg", "0002.jpg"] {
        std::fs::copy(src.join(n), imgs.join(n)).unwrap();
    }
    std::fs::write(imgs.join("broken.jpg"), b"\xFF\xD8 not really").unwrap();
    std::fs::write(imgs.join("notes.txt"), b"not an image").unwrap();
    let db = tmp.path().join("db.sqlite");
    let (d, db_s) = (imgs.to_str().unwrap(), db.to_str().unwrap());
    let (ok, out, err) = parallax(&["features", d, "--database", db_s]);
    assert!(ok, "{err}");
    assert!(
        out.contains("3 images extracted") && out.contains("1 skipped"),
        "{out}"
    );
    assert!(err.contains("broken.jpg"), "{err}");
    // A rerun skips the work already stored.
    let (ok, out, _) = parallax(&["features", d, "--database", db_s]);
    assert!(ok && out.contains("0 images extracted, 3 already"), "{out}");
    let (ok, out, err) = parallax(&[
        "match",
        "--database",
        db_s,
        "--pairs",
        "sequential:1",
        "--camera",
        "PINHOLE:690.5,690.7,384.5,256.5",
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("2 pairs verified"), "{out}");
    let (ok, out, _) = parallax(&["match", "--database", db_s, "--pairs", "exhaustive"]);
    assert!(ok && out.contains("1 pairs verified, 2 already"), "{out}");
    let store = parallax_io::Database::open(&db).unwrap();
    // Image ids follow the parallel extraction order: look them up by name.
    let id = |n: &str| store.images().unwrap().iter().find(|i| i.1 == n).unwrap().0;
    let g = store
        .two_view(id("0000.jpg"), id("0001.jpg"))
        .unwrap()
        .unwrap();
    assert_eq!(g.config, "calibrated");
    assert!(g.inlier_matches.len() > 1000, "{}", g.inlier_matches.len());
    drop(store);
    // A photo replaced under the same name is extracted again, and its pairs matched
    // again; the others' work stands. (A copied folder keeps all of it: the
    // fingerprint is of the content, not of the time stamps.)
    std::fs::copy(src.join("0003.jpg"), imgs.join("0001.jpg")).unwrap();
    let (ok, out, _) = parallax(&["features", d, "--database", db_s]);
    assert!(ok && out.contains("1 images extracted, 2 already"), "{out}");
    let (ok, out, _) = parallax(&["match", "--database", db_s, "--pairs", "exhaustive"]);
    assert!(ok && out.contains("2 pairs verified, 1 already"), "{out}");
    // Bad arguments.
    let (ok, _, err) = parallax(&["match", "--database", db_s, "--pairs", "sequential:x"]);
    assert!(!ok && err.contains("sequential:x"), "{err}");
    let (ok, _, err) = parallax(&[
        "features",
        tmp.path().join("nothing").to_str().unwrap(),
        "--database",
        db_s,
    ]);
    assert!(!ok && err.contains("nothing"), "{err}");
}
