//! `parallax planes`: the planar model of a reconstruction — on the rendered demo
//! scene against its true planes and texture, on real photos (Strecha Herz-Jesus,
//! quarter size) by how well each plane's texture predicts the other photos, and
//! bad input.

mod common;

use common::{model_images, run_parallax};
use nalgebra::Vector3;
use serde_json::Value;
use std::path::{Path, PathBuf};

fn shared() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared")
}

fn planes_json(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("planes/planes.json")).unwrap()).unwrap()
}

fn vec3(v: &Value) -> Vector3<f64> {
    Vector3::new(
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

/// The files every run writes: VRML with one textured face set per textured
/// plane and one viewpoint per image, glTF with the textures embedded, and the
/// textures themselves.
fn check_files(dir: &Path, j: &Value, images: usize) {
    let textured: Vec<&Value> = j["planes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|p| p["texture"].is_string())
        .collect();
    let wrl = std::fs::read_to_string(dir.join("planes.wrl")).unwrap();
    assert!(wrl.starts_with("#VRML V2.0 utf8"));
    assert_eq!(wrl.matches("IndexedFaceSet").count(), textured.len());
    assert_eq!(wrl.matches("Viewpoint {").count(), images);
    let glb = std::fs::read(dir.join("planes.glb")).unwrap();
    assert_eq!(&glb[..4], b"glTF");
    let jl = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let g: Value = serde_json::from_slice(&glb[20..20 + jl]).unwrap();
    assert_eq!(g["images"].as_array().unwrap().len(), textured.len());
    for p in textured {
        let file = dir.join(p["texture"].as_str().unwrap());
        let tex = parallax_io::load_rgb(&file).unwrap();
        assert_eq!(
            [tex.width as u64, tex.height as u64],
            [
                p["texture_size"][0].as_u64().unwrap(),
                p["texture_size"][1].as_u64().unwrap()
            ]
        );
    }
}

/// The demo's scene is a ground plane, a back wall and two boxes. Its two large
/// planes must be found where they are (after aligning the model to the truth
/// by its cameras), and their textures must predict the other views.
#[test]
fn the_demo_scene_gives_its_wall_and_ground_textured() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("demo");
    let (ok, _, err) = run_parallax(["demo", "-o", out.to_str().unwrap()]);
    assert!(ok, "{err}");
    let (ok, stdout, err) = run_parallax(["planes", out.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert!(stdout.contains("planes: "), "{stdout}");
    let j = planes_json(&out);
    let planes = j["planes"].as_array().unwrap();
    assert!(planes.len() >= 2, "{j}");
    // The model's frame against the truth's, by the camera centres.
    let est = model_images(&out.join("sparse/0"));
    let gt = parallax_io::strecha::read_dir(&out.join("gt")).unwrap();
    let truth: Vec<Vector3<f64>> = est
        .iter()
        .map(|im| gt.iter().find(|g| g.name == im.name).unwrap().centre)
        .collect();
    let centres: Vec<Vector3<f64>> = est.iter().map(|im| im.centre).collect();
    let sim = parallax_solvers::umeyama(&centres, &truth, true).unwrap();
    // The truth (scene units; the camera path is 10.3 long): the wall z = 4 and
    // the ground y = 1.5, normals towards the cameras.
    let expected = [
        (Vector3::new(0.0, 0.0, -1.0), 4.0, "wall"),
        (Vector3::new(0.0, -1.0, 0.0), 1.5, "ground"),
    ];
    for (k, (normal, offset, what)) in expected.iter().enumerate() {
        let p = &planes[k];
        let n = sim.rotation * vec3(&p["normal"]);
        let on_plane = vec3(&p["normal"]) * p["offset"].as_f64().unwrap();
        let d = n.dot(&sim.transform_point(&on_plane));
        let angle = n.dot(normal).clamp(-1.0, 1.0).acos().to_degrees();
        assert!(angle < 0.3, "{what}: normal {angle} deg off: {p}");
        assert!((-d - offset).abs() < 0.01, "{what}: at {} not {offset}", -d);
        // Textured from several photos, and predicting the others well.
        let ncc = p["photo_consistency"]["mean_ncc"].as_f64().unwrap();
        assert!(ncc > 0.85, "{what}: photo-consistency {ncc}");
        assert!(p["texture_images"].as_array().unwrap().len() >= 2);
    }
    // Most points lie on the two.
    let on_two =
        planes[0]["num_points"].as_u64().unwrap() + planes[1]["num_points"].as_u64().unwrap();
    assert!(
        on_two as f64 > 0.8 * j["num_points"].as_f64().unwrap(),
        "{j}"
    );
    check_files(&out.join("planes"), &j, 12);
    // The same model on a second run.
    let first = std::fs::read(out.join("planes/planes.json")).unwrap();
    let (ok, _, err) = run_parallax(["planes", out.to_str().unwrap()]);
    assert!(ok, "{err}");
    assert_eq!(
        std::fs::read(out.join("planes/planes.json")).unwrap(),
        first
    );
}

/// Real photos: the Herz-Jesus facade and its neighbours, each plane's texture
/// checked against photos that did not give its texels, and the 3D lines.
#[test]
fn herz_jesus_quarter_gives_textured_planes_that_predict_the_photos() {
    let set = shared().join("data/strecha-quarter/Herz-Jesus-P8");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let k = set.join("K.txt");
    let (ok, _, err) = run_parallax([
        "reconstruct",
        set.join("images").to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--camera",
        k.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let planes_out = tmp.path().join("model");
    let (ok, _, err) = run_parallax([
        "planes",
        out.to_str().unwrap(),
        "-o",
        planes_out.to_str().unwrap(),
        "--max-texture-size",
        "512",
        "--lines",
    ]);
    assert!(ok, "{err}");
    let j: Value =
        serde_json::from_str(&std::fs::read_to_string(planes_out.join("planes.json")).unwrap())
            .unwrap();
    let planes = j["planes"].as_array().unwrap();
    assert!(planes.len() >= 3, "{j}");
    // The facade holds most of the points.
    let facade = planes[0]["num_points"].as_f64().unwrap();
    assert!(facade > 0.4 * j["num_points"].as_f64().unwrap(), "{j}");
    let ncc = planes[0]["photo_consistency"]["mean_ncc"].as_f64().unwrap();
    assert!(ncc > 0.95, "facade: photo-consistency {ncc}");
    for p in planes {
        let ncc = p["photo_consistency"]["mean_ncc"].as_f64().unwrap();
        assert!(ncc > 0.8, "plane {}: photo-consistency {ncc}", p["id"]);
        let size = &p["texture_size"];
        assert!(size[0].as_u64().unwrap().max(size[1].as_u64().unwrap()) <= 512);
    }
    // 3D lines, confirmed in a third view, fitting their segments; many lie in
    // the facade found from the points, along it.
    let l: Value =
        serde_json::from_str(&std::fs::read_to_string(planes_out.join("lines.json")).unwrap())
            .unwrap();
    let lines = l["lines"].as_array().unwrap();
    assert!(lines.len() >= 100, "{} lines", lines.len());
    let mut rms: Vec<f64> = lines
        .iter()
        .map(|x| x["rms_px"].as_f64().unwrap())
        .collect();
    rms.sort_by(f64::total_cmp);
    assert!(rms[rms.len() / 2] < 0.3, "median {} px", rms[rms.len() / 2]);
    assert!(lines
        .iter()
        .all(|x| x["images"].as_array().unwrap().len() >= 3));
    let n = vec3(&planes[0]["normal"]);
    let offset = planes[0]["offset"].as_f64().unwrap();
    let t = j["distance"].as_f64().unwrap();
    let on_facade: Vec<(Vector3<f64>, Vector3<f64>)> = lines
        .iter()
        .map(|x| (vec3(&x["start"]), vec3(&x["end"])))
        .filter(|(a, b)| (n.dot(a) - offset).abs() < 3.0 * t && (n.dot(b) - offset).abs() < 3.0 * t)
        .collect();
    let along = on_facade
        .iter()
        .filter(|(a, b)| (b - a).normalize().dot(&n).abs() < 3f64.to_radians().sin())
        .count();
    assert!(
        on_facade.len() * 10 >= lines.len() * 3,
        "{} of {} on the facade",
        on_facade.len(),
        lines.len()
    );
    assert!(
        along * 2 >= on_facade.len(),
        "{along} of {} along it",
        on_facade.len()
    );
    let wrl = std::fs::read_to_string(planes_out.join("planes.wrl")).unwrap();
    assert!(wrl.contains("IndexedLineSet"));
    // Written where -o says, not into the reconstruction.
    assert!(!out.join("planes").exists());
    check_files(&planes_out, &j, 8);
}

#[test]
fn bad_input_is_refused_with_its_reason() {
    let tmp = tempfile::tempdir().unwrap();
    let (ok, _, err) = run_parallax(["planes", tmp.path().to_str().unwrap()]);
    assert!(!ok);
    assert!(err.contains("no model here"), "{err}");
    let (ok, _, err) = run_parallax(["planes", tmp.path().to_str().unwrap(), "--distance=-1"]);
    assert!(!ok);
    assert!(err.contains("--distance -1"), "{err}");
    let (ok, _, err) = run_parallax([
        "planes",
        tmp.path().to_str().unwrap(),
        "--max-texture-size",
        "4",
    ]);
    assert!(!ok);
    assert!(err.contains("--max-texture-size 4"), "{err}");
}
