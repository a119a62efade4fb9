//! nerfstudio's `transforms.json`, written the way `ns-process-data` writes it from a
//! COLMAP model, so NeRF / Gaussian-splatting trainers read Parallax's cameras
//! directly.

use crate::colmap::ColmapModel;
use nalgebra::{Matrix4, Vector3};
use parallax_geometry::{Camera, CameraModel};
use serde_json::{json, Map, Value};

/// The convention, stated in the file itself.
pub const CONVENTION: &str = "transform_matrix is camera-to-world (4x4, row-major) with OpenGL/Blender camera axes (x right, y up, z backwards, looking down -z); the world is the COLMAP model's world with its y and z axes exchanged and the new z negated, as ns-process-data does (applied_transform maps COLMAP world coordinates to this world). Intrinsics are in pixels with the top-left pixel's centre at (0.5, 0.5), as in COLMAP.";

/// nerfstudio's camera model name and intrinsics for one camera.
fn intrinsics(c: &Camera) -> Map<String, Value> {
    let p = c.params();
    let mut m = Map::new();
    let (fx, fy) = (c.fx(), c.fy());
    let pp = c.principal_point();
    m.insert("fl_x".into(), json!(fx));
    m.insert("fl_y".into(), json!(fy));
    m.insert("cx".into(), json!(pp.x));
    m.insert("cy".into(), json!(pp.y));
    m.insert("w".into(), json!(c.width));
    m.insert("h".into(), json!(c.height));
    if c.model == CameraModel::FullOpenCv {
        // nerfstudio's OPENCV radial polynomial takes k3 (r⁶); the rational terms k4..k6
        // have no equivalent (see `lacks_equivalent`).
        m.insert("camera_model".into(), json!("OPENCV"));
        for (k, i) in [("k1", 4), ("k2", 5), ("k3", 8), ("p1", 6), ("p2", 7)] {
            m.insert(k.into(), json!(p[i]));
        }
        return m;
    }
    let (model, ks): (&str, [(&str, f64); 4]) = match c.model {
        CameraModel::SimplePinhole | CameraModel::Pinhole => (
            "OPENCV",
            [("k1", 0.0), ("k2", 0.0), ("p1", 0.0), ("p2", 0.0)],
        ),
        CameraModel::SimpleRadial => (
            "OPENCV",
            [("k1", p[3]), ("k2", 0.0), ("p1", 0.0), ("p2", 0.0)],
        ),
        CameraModel::Radial => (
            "OPENCV",
            [("k1", p[3]), ("k2", p[4]), ("p1", 0.0), ("p2", 0.0)],
        ),
        CameraModel::OpenCv => (
            "OPENCV",
            [("k1", p[4]), ("k2", p[5]), ("p1", p[6]), ("p2", p[7])],
        ),
        CameraModel::OpenCvFisheye => (
            "OPENCV_FISHEYE",
            [("k1", p[4]), ("k2", p[5]), ("k3", p[6]), ("k4", p[7])],
        ),
        CameraModel::SimpleRadialFisheye => (
            "OPENCV_FISHEYE",
            [("k1", p[3]), ("k2", 0.0), ("k3", 0.0), ("k4", 0.0)],
        ),
        CameraModel::RadialFisheye => (
            "OPENCV_FISHEYE",
            [("k1", p[3]), ("k2", p[4]), ("k3", 0.0), ("k4", 0.0)],
        ),
        // No nerfstudio equivalent: the pinhole part only (run `parallax undistort` first).
        CameraModel::Fov | CameraModel::FullOpenCv => (
            "OPENCV",
            [("k1", 0.0), ("k2", 0.0), ("p1", 0.0), ("p2", 0.0)],
        ),
    };
    m.insert("camera_model".into(), json!(model));
    for (k, v) in ks {
        m.insert(k.into(), json!(v));
    }
    m
}

/// True when `transforms.json` cannot hold the camera's distortion exactly: FOV, and
/// FULL_OPENCV with rational terms (k4, k5, k6). Its file then holds the pinhole part
/// (and for FULL_OPENCV the polynomial terms); `parallax undistort` makes a pinhole copy.
pub fn lacks_equivalent(c: &Camera) -> bool {
    match c.model {
        CameraModel::Fov => true,
        CameraModel::FullOpenCv => c.params()[9..12].iter().any(|&k| k != 0.0),
        _ => false,
    }
}

/// `transforms.json` of a model; `file_path` gives each image's path as the trainer
/// should open it (relative to the folder of `transforms.json`, or absolute).
pub fn transforms_json(model: &ColmapModel, file_path: impl Fn(&str) -> String) -> Value {
    let mut top = Map::new();
    let shared = model.cameras.len() == 1;
    if shared {
        top.extend(intrinsics(&model.cameras[0].1));
    }
    let mut images: Vec<_> = model.images.iter().collect();
    images.sort_by(|a, b| a.name.cmp(&b.name));
    let frames: Vec<Value> = images
        .iter()
        .map(|im| {
            let w2c = im.cam_from_world.inverse();
            let r = w2c.rotation_matrix();
            let t: Vector3<f64> = w2c.translation;
            let mut c2w = Matrix4::identity();
            c2w.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
            c2w.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
            // OpenCV camera axes (y down, z forward) -> OpenGL (y up, z backward).
            for i in 0..3 {
                c2w[(i, 1)] = -c2w[(i, 1)];
                c2w[(i, 2)] = -c2w[(i, 2)];
            }
            // World: rows (x, z, -y), as ns-process-data.
            let c2w = Matrix4::from_rows(&[
                c2w.row(0).into_owned(),
                c2w.row(2).into_owned(),
                -c2w.row(1).into_owned(),
                c2w.row(3).into_owned(),
            ]);
            let rows: Vec<Vec<f64>> = (0..4)
                .map(|i| (0..4).map(|j| c2w[(i, j)]).collect())
                .collect();
            let mut f = Map::new();
            f.insert("file_path".into(), json!(file_path(&im.name)));
            f.insert("transform_matrix".into(), json!(rows));
            f.insert("colmap_im_id".into(), json!(im.id));
            if !shared {
                if let Some((_, c)) = model.cameras.iter().find(|(id, _)| *id == im.camera_id) {
                    f.extend(intrinsics(c));
                }
            }
            Value::Object(f)
        })
        .collect();
    top.insert("frames".into(), json!(frames));
    top.insert(
        "applied_transform".into(),
        json!([
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0, 0.0]
        ]),
    );
    top.insert("convention".into(), json!(CONVENTION));
    top.insert("generator".into(), json!("parallax"));
    Value::Object(top)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::colmap::ColmapImage;
    use nalgebra::Vector4;
    use parallax_geometry::Rigid3;

    /// OpenCV's five-term distortion goes into nerfstudio's OPENCV (its radial
    /// polynomial takes k3); the rational terms have no place there.
    #[test]
    fn full_opencv_is_opencv_with_k3() {
        let mut p = [
            536.0, 537.0, 342.8, 236.1, -0.266, -0.0386, 0.0018, -0.0003, 0.238, 0.0, 0.0, 0.0,
        ];
        let cam = Camera::new(CameraModel::FullOpenCv, 640, 480, &p).unwrap();
        let m = intrinsics(&cam);
        assert_eq!(m["camera_model"], "OPENCV");
        for (k, v) in [
            ("k1", -0.266),
            ("k2", -0.0386),
            ("k3", 0.238),
            ("p1", 0.0018),
            ("p2", -0.0003),
        ] {
            assert_eq!(m[k], v, "{k}");
        }
        assert!(!lacks_equivalent(&cam));
        p[9] = 0.01;
        let rational = Camera::new(CameraModel::FullOpenCv, 640, 480, &p).unwrap();
        assert!(lacks_equivalent(&rational));
    }

    #[test]
    fn camera_centre_and_viewing_direction() {
        let pose = Rigid3::from_rt(
            &parallax_geometry::exp_so3(&Vector3::new(0.2, 0.1, -0.3)),
            &Vector3::new(0.5, -1.0, 2.0),
        );
        let m = ColmapModel {
            cameras: vec![(1, Camera::pinhole(500.0, 510.0, 320.0, 240.0))],
            images: vec![ColmapImage {
                id: 3,
                camera_id: 1,
                name: "x.jpg".into(),
                cam_from_world: pose,
                points2d: vec![],
            }],
            points: vec![],
        };
        let v = transforms_json(&m, |n| format!("images/{n}"));
        assert_eq!(v["fl_y"], 510.0);
        assert_eq!(v["frames"][0]["file_path"], "images/x.jpg");
        let t = &v["frames"][0]["transform_matrix"];
        let c2w = Matrix4::from_fn(|i, j| t[i][j].as_f64().unwrap());
        let applied = |p: Vector3<f64>| Vector3::new(p.x, p.z, -p.y);
        // Translation column is the camera centre in the applied world.
        let c = applied(pose.center());
        assert!((c2w.fixed_view::<3, 1>(0, 3) - c).norm() < 1e-12);
        // The camera looks down its -z: the optical axis in the world.
        let axis = pose.inverse().rotation * Vector3::z();
        let minus_z = c2w * Vector4::new(0.0, 0.0, -1.0, 0.0);
        assert!((minus_z.xyz() - applied(axis)).norm() < 1e-12);
    }
}
