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

#[derive(Clone, Debug)]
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

/// Why a COLMAP model could not be read: the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum ModelReadError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}:{line}: {why}")]
    Format {
        path: String,
        line: usize,
        why: String,
    },
}

/// Reads a COLMAP text model (`cameras.txt`, `images.txt`, `points3D.txt`) from `dir`.
pub fn read_text(dir: &Path) -> Result<ColmapModel, ModelReadError> {
    let read = |name: &str| -> Result<(String, String), ModelReadError> {
        let p = dir.join(name);
        let path = p.display().to_string();
        std::fs::read_to_string(&p)
            .map(|s| (path.clone(), s))
            .map_err(|source| ModelReadError::Io { path, source })
    };
    fn bad(path: &str, line: usize, why: impl Into<String>) -> ModelReadError {
        ModelReadError::Format {
            path: path.to_string(),
            line,
            why: why.into(),
        }
    }
    fn num<T: std::str::FromStr>(path: &str, line: usize, s: &str) -> Result<T, ModelReadError> {
        s.parse()
            .map_err(|_| bad(path, line, format!("'{s}' is not a number")))
    }
    // Data lines with their 1-based line numbers.
    fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
        text.lines()
            .enumerate()
            .map(|(k, l)| (k + 1, l.trim()))
            .filter(|(_, l)| !l.starts_with('#'))
    }

    let (path, text) = read("cameras.txt")?;
    let mut cameras = Vec::new();
    for (ln, l) in data_lines(&text).filter(|(_, l)| !l.is_empty()) {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 4 {
            return Err(bad(
                &path,
                ln,
                "expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]",
            ));
        }
        let params = f[4..]
            .iter()
            .map(|s| num::<f64>(&path, ln, s))
            .collect::<Result<Vec<_>, _>>()?;
        let model = parallax_geometry::CameraModel::ALL
            .into_iter()
            .find(|m| m.name() == f[1])
            .ok_or_else(|| bad(&path, ln, format!("unsupported camera model {}", f[1])))?;
        let cam = Camera::new(model, num(&path, ln, f[2])?, num(&path, ln, f[3])?, &params)
            .map_err(|e| bad(&path, ln, e.to_string()))?;
        cameras.push((num(&path, ln, f[0])?, cam));
    }

    let (path, text) = read("images.txt")?;
    let mut images = Vec::new();
    // Two lines per image; the second (points) may be empty.
    let mut lines = data_lines(&text);
    while let Some((ln, l)) = lines.next() {
        if l.is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 10 {
            return Err(bad(
                &path,
                ln,
                "expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME",
            ));
        }
        let v = f[1..8]
            .iter()
            .map(|s| num::<f64>(&path, ln, s))
            .collect::<Result<Vec<_>, _>>()?;
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            v[0], v[1], v[2], v[3],
        ));
        let cam_from_world = Rigid3 {
            rotation: q,
            translation: Vector3::new(v[4], v[5], v[6]),
        };
        let (ln2, pts) = lines.next().unwrap_or((ln + 1, ""));
        let p: Vec<&str> = pts.split_whitespace().collect();
        if !p.len().is_multiple_of(3) {
            return Err(bad(&path, ln2, "POINTS2D must be triples X Y POINT3D_ID"));
        }
        let mut points2d = Vec::with_capacity(p.len() / 3);
        for c in p.chunks(3) {
            let id: i64 = num(&path, ln2, c[2])?;
            points2d.push((
                Vector2::new(num(&path, ln2, c[0])?, num(&path, ln2, c[1])?),
                (id >= 0).then_some(id as u64),
            ));
        }
        images.push(ColmapImage {
            id: num(&path, ln, f[0])?,
            camera_id: num(&path, ln, f[8])?,
            name: f[9..].join(" "),
            cam_from_world,
            points2d,
        });
    }

    let (path, text) = read("points3D.txt")?;
    let mut points = Vec::new();
    for (ln, l) in data_lines(&text).filter(|(_, l)| !l.is_empty()) {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 8 || !(f.len() - 8).is_multiple_of(2) {
            return Err(bad(
                &path,
                ln,
                "expected POINT3D_ID X Y Z R G B ERROR TRACK[] as (IMAGE_ID, POINT2D_IDX)",
            ));
        }
        let track = f[8..]
            .chunks(2)
            .map(|c| Ok((num(&path, ln, c[0])?, num(&path, ln, c[1])?)))
            .collect::<Result<Vec<_>, ModelReadError>>()?;
        points.push(ColmapPoint {
            id: num(&path, ln, f[0])?,
            xyz: Vector3::new(
                num(&path, ln, f[1])?,
                num(&path, ln, f[2])?,
                num(&path, ln, f[3])?,
            ),
            rgb: [
                num(&path, ln, f[4])?,
                num(&path, ln, f[5])?,
                num(&path, ln, f[6])?,
            ],
            error: num(&path, ln, f[7])?,
            track,
        });
    }
    Ok(ColmapModel {
        cameras,
        images,
        points,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_round_trip_and_errors() {
        let cam = Camera::new(
            parallax_geometry::CameraModel::SimpleRadial,
            640,
            480,
            &[500.0, 320.0, 240.0, 0.01],
        )
        .unwrap();
        let pose = Rigid3::from_rt(
            &parallax_geometry::rotation::exp_so3(&Vector3::new(0.1, -0.2, 0.3)),
            &Vector3::new(1.0, 2.0, 3.0),
        );
        let m = ColmapModel {
            cameras: vec![(1, cam)],
            images: vec![ColmapImage {
                id: 7,
                camera_id: 1,
                name: "a b.jpg".into(),
                cam_from_world: pose,
                points2d: vec![
                    (Vector2::new(1.5, 2.5), Some(1)),
                    (Vector2::new(3.0, 4.0), None),
                ],
            }],
            points: vec![ColmapPoint {
                id: 1,
                xyz: Vector3::new(0.5, -0.25, 4.0),
                rgb: [1, 2, 3],
                error: 0.25,
                track: vec![(7, 0)],
            }],
        };
        let dir = tempfile::tempdir().unwrap();
        write_text(dir.path(), &m).unwrap();
        let r = read_text(dir.path()).unwrap();
        assert_eq!(r.cameras[0].1.params(), m.cameras[0].1.params());
        assert_eq!(r.images[0].name, "a b.jpg");
        assert_eq!(r.images[0].points2d[1].1, None);
        assert!((r.images[0].cam_from_world.center() - pose.center()).norm() < 1e-12);
        assert_eq!(r.points[0].track, vec![(7, 0)]);
        assert_eq!(r.points[0].rgb, [1, 2, 3]);
        std::fs::write(dir.path().join("points3D.txt"), "1 0 0 x 1 2 3 0.5\n").unwrap();
        let e = read_text(dir.path()).err().unwrap().to_string();
        assert!(e.contains("points3D.txt:1") && e.contains("'x'"), "{e}");
        std::fs::remove_file(dir.path().join("cameras.txt")).unwrap();
        let e = read_text(dir.path()).err().unwrap().to_string();
        assert!(e.contains("cameras.txt"), "{e}");
    }
}
