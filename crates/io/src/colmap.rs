//! COLMAP sparse models, text and binary (`cameras`, `images`, `points3D`), as
//! COLMAP and its readers (pycolmap) load them. Files are written atomically.

use nalgebra::{Vector2, Vector3};
use parallax_geometry::{Camera, Rigid3};
use std::fmt::Write as _;
use std::path::Path;

pub struct ColmapImage {
    pub id: u32,
    pub camera_id: u32,
    pub name: String,
    pub cam_from_world: Rigid3,
    /// Every keypoint of the image with the id of its 3D point, if any.
    pub points2d: Vec<(Vector2<f64>, Option<u64>)>,
}

pub struct ColmapPoint {
    pub id: u64,
    pub xyz: Vector3<f64>,
    pub rgb: [u8; 3],
    pub error: f64,
    /// `(image id, index into that image's points2d)`.
    pub track: Vec<(u32, u32)>,
}

pub struct ColmapModel {
    pub cameras: Vec<(u32, Camera)>,
    pub images: Vec<ColmapImage>,
    pub points: Vec<ColmapPoint>,
}

fn quat(p: &Rigid3) -> [f64; 4] {
    let q = p.rotation.quaternion();
    [q.w, q.i, q.j, q.k]
}

/// Writes `cameras.txt`, `images.txt`, `points3D.txt` into `dir`.
pub fn write_text(dir: &Path, m: &ColmapModel) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut s = String::from("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
    let _ = writeln!(s, "# Number of cameras: {}", m.cameras.len());
    for (id, c) in &m.cameras {
        let _ = write!(s, "{id} {} {} {}", c.model.name(), c.width, c.height);
        for p in c.params() {
            let _ = write!(s, " {p:.17}");
        }
        s.push('\n');
    }
    crate::write_atomic(&dir.join("cameras.txt"), s.as_bytes())?;
    let mut s = String::from("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
    let _ = writeln!(s, "# Number of images: {}", m.images.len());
    for im in &m.images {
        let q = quat(&im.cam_from_world);
        let t = im.cam_from_world.translation;
        let _ = writeln!(
            s,
            "{} {:.17} {:.17} {:.17} {:.17} {:.17} {:.17} {:.17} {} {}",
            im.id, q[0], q[1], q[2], q[3], t.x, t.y, t.z, im.camera_id, im.name
        );
        let mut line = String::new();
        for (k, (p, pid)) in im.points2d.iter().enumerate() {
            if k > 0 {
                line.push(' ');
            }
            let _ = write!(
                line,
                "{:.6} {:.6} {}",
                p.x,
                p.y,
                pid.map_or(-1, |v| v as i64)
            );
        }
        s.push_str(&line);
        s.push('\n');
    }
    crate::write_atomic(&dir.join("images.txt"), s.as_bytes())?;
    let mut s = String::from("# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
    let _ = writeln!(s, "# Number of points: {}", m.points.len());
    for p in &m.points {
        let _ = write!(
            s,
            "{} {:.17} {:.17} {:.17} {} {} {} {:.6}",
            p.id, p.xyz.x, p.xyz.y, p.xyz.z, p.rgb[0], p.rgb[1], p.rgb[2], p.error
        );
        for (i, k) in &p.track {
            let _ = write!(s, " {i} {k}");
        }
        s.push('\n');
    }
    crate::write_atomic(&dir.join("points3D.txt"), s.as_bytes())
}

/// Writes `cameras.bin`, `images.bin`, `points3D.bin` into `dir` (COLMAP's binary layout).
pub fn write_binary(dir: &Path, m: &ColmapModel) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    let mut b: Vec<u8> = Vec::new();
    b.extend((m.cameras.len() as u64).to_le_bytes());
    for (id, c) in &m.cameras {
        b.extend(id.to_le_bytes());
        b.extend(c.model.id().to_le_bytes());
        b.extend((c.width as u64).to_le_bytes());
        b.extend((c.height as u64).to_le_bytes());
        for p in c.params() {
            b.extend(p.to_le_bytes());
        }
    }
    crate::write_atomic(&dir.join("cameras.bin"), &b)?;
    let mut b: Vec<u8> = Vec::new();
    b.extend((m.images.len() as u64).to_le_bytes());
    for im in &m.images {
        b.extend(im.id.to_le_bytes());
        for v in quat(&im.cam_from_world) {
            b.extend(v.to_le_bytes());
        }
        for v in im.cam_from_world.translation.iter() {
            b.extend(v.to_le_bytes());
        }
        b.extend(im.camera_id.to_le_bytes());
        b.extend(im.name.as_bytes());
        b.push(0);
        b.extend((im.points2d.len() as u64).to_le_bytes());
        for (p, pid) in &im.points2d {
            b.extend(p.x.to_le_bytes());
            b.extend(p.y.to_le_bytes());
            b.extend(pid.unwrap_or(u64::MAX).to_le_bytes());
        }
    }
    crate::write_atomic(&dir.join("images.bin"), &b)?;
    let mut b: Vec<u8> = Vec::new();
    b.extend((m.points.len() as u64).to_le_bytes());
    for p in &m.points {
        b.extend(p.id.to_le_bytes());
        for v in p.xyz.iter() {
            b.extend(v.to_le_bytes());
        }
        b.extend(p.rgb);
        b.extend(p.error.to_le_bytes());
        b.extend((p.track.len() as u64).to_le_bytes());
        for (i, k) in &p.track {
            b.extend(i.to_le_bytes());
            b.extend(k.to_le_bytes());
        }
    }
    crate::write_atomic(&dir.join("points3D.bin"), &b)
}
