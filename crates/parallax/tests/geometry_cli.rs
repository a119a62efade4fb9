//! `parallax geometry ...` end to end: synthetic correspondence files in, JSON out,
//! checked against the truth; bad input gives a one-line error and a non-zero exit.

use nalgebra::{Matrix3, Vector3};
use parallax_geometry::angle_between_deg;
use parallax_synthetic as synth;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use synth::{Layout, TwoViewOptions};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_parallax"))
}

fn write_matches(dir: &Path, name: &str, s: &synth::TwoViewScene) -> PathBuf {
    let mut text = String::from("# x1 y1 x2 y2\n");
    for (a, b) in s.x1.iter().zip(&s.x2) {
        text += &format!("{} {} {} {}\n", a.x, a.y, b.x, b.y);
    }
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn run_ok(args: &[&str]) -> Value {
    let out = bin().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = args
        .iter()
        .position(|a| *a == "--json")
        .map(|i| args[i + 1])
        .unwrap();
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

fn run_err(args: &[&str]) -> String {
    let out = bin().args(args).output().unwrap();
    assert!(!out.status.success(), "expected failure for {args:?}");
    let err = String::from_utf8_lossy(&out.stderr).trim().to_string();
    assert_eq!(
        err.lines().count(),
        1,
        "one-line message expected, got: {err}"
    );
    err
}

fn mat(v: &Value) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| v[r][c].as_f64().unwrap())
}

fn vec3(v: &Value) -> Vector3<f64> {
    Vector3::new(
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

const CAM: &str = "PINHOLE:554,554,320,240";

fn scene(seed: u64, layout: Layout, baseline: f64) -> synth::TwoViewScene {
    synth::two_view(
        &mut synth::rng(seed),
        &TwoViewOptions {
            num_points: 1000,
            noise_px: 1.0,
            outlier_ratio: 0.5,
            layout,
            baseline,
            ..Default::default()
        },
    )
}

#[test]
fn essential_fundamental_homography_pnp() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let s = scene(1, Layout::General, 1.0);
    let m = write_matches(d, "m.txt", &s);
    let out = d.join("e.json");
    let j = run_ok(&[
        "geometry",
        "essential",
        "--matches",
        m.to_str().unwrap(),
        "--camera",
        CAM,
        "--json",
        out.to_str().unwrap(),
    ]);
    let r = mat(&j["R"]);
    let t = vec3(&j["t"]);
    assert!(angle_between_deg(&r, &s.cam2_from_cam1.rotation_matrix()) < 0.2);
    assert!((t.norm() - 1.0).abs() < 1e-9);
    assert!(t.dot(&s.cam2_from_cam1.translation.normalize()) > 0.999);
    let e = mat(&j["E"]);
    assert!((e.normalize() - (parallax_geometry::skew(&t) * r).normalize()).norm() < 1e-9);
    let n = j["num_inliers"].as_u64().unwrap() as usize;
    assert_eq!(j["inliers"].as_array().unwrap().len(), n);
    assert!(
        n as f64 > 0.45 * 1000.0 && (n as f64) < 0.55 * 1000.0,
        "{n}"
    );
    assert!(j["iterations"].as_u64().unwrap() >= 100);
    assert!(j["time_ms"].as_f64().unwrap() > 0.0);
    assert_eq!(j["degenerate"], Value::Bool(false));

    let out = d.join("f.json");
    let j = run_ok(&[
        "geometry",
        "fundamental",
        "--matches",
        m.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
    ]);
    let f = mat(&j["F"]);
    let inl: Vec<usize> = j["inliers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let mean: f64 = inl
        .iter()
        .map(|&i| parallax_solvers::sampson_error_sq(&f, &s.x1[i], &s.x2[i]).sqrt())
        .sum::<f64>()
        / inl.len() as f64;
    assert!(mean < 1.5, "{mean}");
    assert_eq!(j["degenerate"], Value::Bool(false));

    let p = scene(2, Layout::Planar, 1.0);
    let mp = write_matches(d, "p.txt", &p);
    let out = d.join("h.json");
    let j = run_ok(&[
        "geometry",
        "homography",
        "--matches",
        mp.to_str().unwrap(),
        "--threshold",
        "4",
        "--json",
        out.to_str().unwrap(),
    ]);
    let h = mat(&j["H"]);
    for i in (0..1000).filter(|&i| p.is_inlier[i]).take(50) {
        let q = h * Vector3::new(p.x1[i].x, p.x1[i].y, 1.0);
        assert!(((q.xy() / q.z) - p.x2[i]).norm() < 5.0);
    }
    // F on the planar scene is flagged as degenerate.
    let out = d.join("fp.json");
    let j = run_ok(&[
        "geometry",
        "fundamental",
        "--matches",
        mp.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
    ]);
    assert_eq!(j["degenerate"], Value::Bool(true));
    // E with zero baseline is flagged.
    let z = scene(3, Layout::General, 0.0);
    let mz = write_matches(d, "z.txt", &z);
    let out = d.join("ez.json");
    let j = run_ok(&[
        "geometry",
        "essential",
        "--matches",
        mz.to_str().unwrap(),
        "--camera",
        CAM,
        "--json",
        out.to_str().unwrap(),
    ]);
    assert_eq!(j["degenerate"], Value::Bool(true));
    assert!(j["warnings"][0].as_str().unwrap().contains("pure rotation"));

    // PnP with a distorted camera.
    let cam = parallax_geometry::Camera::parse_spec("SIMPLE_RADIAL:600,320,240,-0.05").unwrap();
    let cam = parallax_geometry::Camera::new(cam.model, 640, 480, cam.params()).unwrap();
    let a = synth::absolute_pose(
        &mut synth::rng(4),
        &synth::AbsolutePoseOptions {
            num_points: 1000,
            noise_px: 1.0,
            outlier_ratio: 0.5,
            layout: Layout::General,
            camera: cam,
        },
    );
    let mut text = String::new();
    for (x, q) in a.points.iter().zip(&a.pixels) {
        text += &format!("{} {} {} {} {}\n", x.x, x.y, x.z, q.x, q.y);
    }
    let c = d.join("c.txt");
    std::fs::write(&c, text).unwrap();
    let out = d.join("pnp.json");
    let j = run_ok(&[
        "geometry",
        "pnp",
        "--correspondences",
        c.to_str().unwrap(),
        "--camera",
        "SIMPLE_RADIAL:600,320,240,-0.05",
        "--json",
        out.to_str().unwrap(),
    ]);
    assert!(angle_between_deg(&mat(&j["R"]), &a.cam_from_world.rotation_matrix()) < 0.1);
    assert!(
        (vec3(&j["t"]) - a.cam_from_world.translation).norm()
            < 0.05 * (1.0 + a.cam_from_world.translation.norm())
    );
}

#[test]
fn bad_input_is_reported_on_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("o.json");
    let o = out.to_str().unwrap();
    let e = run_err(&[
        "geometry",
        "fundamental",
        "--matches",
        "/nonexistent/m.txt",
        "--json",
        o,
    ]);
    assert!(e.contains("/nonexistent/m.txt"), "{e}");
    let bad = d.join("bad.txt");
    std::fs::write(&bad, "# header\n1 2 3 4\n\n5 6 7\n").unwrap();
    let e = run_err(&[
        "geometry",
        "homography",
        "--matches",
        bad.to_str().unwrap(),
        "--json",
        o,
    ]);
    assert!(e.contains("bad.txt:4") && e.contains("found 3"), "{e}");
    std::fs::write(&bad, "1 2 3 x\n").unwrap();
    let e = run_err(&[
        "geometry",
        "homography",
        "--matches",
        bad.to_str().unwrap(),
        "--json",
        o,
    ]);
    assert!(e.contains("bad.txt:1") && e.contains("'x'"), "{e}");
    std::fs::write(&bad, "1 2 3 nan\n").unwrap();
    let e = run_err(&[
        "geometry",
        "homography",
        "--matches",
        bad.to_str().unwrap(),
        "--json",
        o,
    ]);
    assert!(e.contains("not a finite number"), "{e}");
    std::fs::write(&bad, "1 2 3 4\n5 6 7 8\n").unwrap();
    let e = run_err(&[
        "geometry",
        "essential",
        "--matches",
        bad.to_str().unwrap(),
        "--camera",
        CAM,
        "--json",
        o,
    ]);
    assert!(e.contains("need at least 5"), "{e}");
    for spec in [
        "PINHOLE:1,2",
        "FISHY:1,2,3",
        "PINHOLE",
        "PINHOLE:a,b,c,d",
        "PINHOLE:-5,5,1,1",
    ] {
        let e = run_err(&[
            "geometry",
            "essential",
            "--matches",
            bad.to_str().unwrap(),
            "--camera",
            spec,
            "--json",
            o,
        ]);
        assert!(e.contains("camera"), "{spec}: {e}");
    }
    // Collinear points: no homography, and no output written.
    let line: String = (0..30)
        .map(|i| format!("{i} {} {} {}\n", 2 * i, i + 5, 3 * i))
        .collect();
    std::fs::write(&bad, line).unwrap();
    let e = run_err(&[
        "geometry",
        "homography",
        "--matches",
        bad.to_str().unwrap(),
        "--json",
        o,
    ]);
    assert!(e.contains("homography"), "{e}");
    assert!(!out.exists());
}
