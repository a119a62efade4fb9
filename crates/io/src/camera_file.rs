//! Known intrinsics from a calibration file, for `--camera FILE`. Read:
//!
//! - OpenCV's `FileStorage`, YAML or XML, as `calibrateCamera`'s samples write it
//!   (`camera_matrix`, `distortion_coefficients`, `image_width`, `image_height`);
//! - ROS `camera_info` YAML (the same keys with `distortion_model`; ROS 2's `k`, `d`,
//!   `width`, `height` too);
//! - a Kalibr camchain with one pinhole camera (`intrinsics`, `distortion_model`,
//!   `distortion_coeffs`, `resolution`);
//! - a COLMAP `cameras.txt` holding one camera;
//! - a bare 3x3 calibration matrix (Strecha's `K.txt`).
//!
//! OpenCV's distortion vector `(k1, k2, p1, p2[, k3[, k4, k5, k6]])` becomes OPENCV or
//! FULL_OPENCV (the model with the fewest terms that holds it exactly, PINHOLE when
//! it is zero), ROS's and Kalibr's `equidistant` OPENCV_FISHEYE. Every format but
//! COLMAP's puts pixel centres at integers, so its principal point gains 0.5 (see
//! `parallax_geometry`'s pixel convention).

use parallax_geometry::{Camera, CameraModel};
use std::path::Path;
use yaml_rust2::{Yaml, YamlLoader};

/// A camera read from a file, and the format it was read as.
#[derive(Clone, Debug)]
pub struct CameraFile {
    pub camera: Camera,
    pub format: &'static str,
}

/// Why a calibration file could not be read: the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {why}")]
pub struct CameraFileError {
    pub path: String,
    pub why: String,
}

/// The formats read, for error messages.
const FORMATS: &str =
    "OpenCV or ROS YAML, OpenCV XML, a Kalibr camchain, a COLMAP cameras.txt or a 3x3 matrix";

/// Why an entry cannot be chosen from a file of one camera.
fn no_entry(entry: &str) -> String {
    format!("holds one camera, so no entry '{entry}' to choose (entries are for Kalibr camchains and COLMAP cameras.txt)")
}

/// Reads the one camera of a calibration file (see the module docs for formats).
pub fn read_camera_file(path: &Path) -> Result<CameraFile, CameraFileError> {
    read_camera_file_entry(path, None)
}

/// [`read_camera_file`], or with `entry` one camera of a file that holds several: a
/// Kalibr camchain's camera by name (`cam1`) or a COLMAP `cameras.txt` line by its
/// camera id (`2`).
pub fn read_camera_file_entry(
    path: &Path,
    entry: Option<&str>,
) -> Result<CameraFile, CameraFileError> {
    let fail = |why: String| CameraFileError {
        path: path.display().to_string(),
        why,
    };
    let bytes = std::fs::read(path).map_err(|e| fail(e.to_string()))?;
    let text = String::from_utf8(bytes).map_err(|_| {
        fail(format!(
            "not a text file (expected a calibration file: {FORMATS})"
        ))
    })?;
    parse_camera_text_entry(&text, entry).map_err(fail)
}

/// [`read_camera_file`] on a file's text; the error says what is wrong.
pub fn parse_camera_text(text: &str) -> Result<CameraFile, String> {
    parse_camera_text_entry(text, None)
}

/// [`read_camera_file_entry`] on a file's text.
pub fn parse_camera_text_entry(text: &str, entry: Option<&str>) -> Result<CameraFile, String> {
    let trimmed = text.trim_start_matches('\u{feff}').trim_start();
    let one_camera = |f: Result<CameraFile, String>| match entry {
        Some(e) => Err(no_entry(e)),
        None => f,
    };
    if trimmed.starts_with('<') {
        return one_camera(opencv_xml(trimmed));
    }
    if let Some(matrix) = bare_matrix(trimmed) {
        let camera = from_opencv(&matrix?, &[], Perspective, None)?;
        return one_camera(Ok(CameraFile {
            camera,
            format: "3x3 calibration matrix",
        }));
    }
    if let Some(cam) = colmap_cameras(trimmed, entry) {
        return Ok(CameraFile {
            camera: cam?,
            format: "COLMAP cameras.txt",
        });
    }
    yaml(trimmed, entry)
}

#[derive(Clone, Copy, PartialEq)]
enum Family {
    Perspective,
    Equidistant,
}
use Family::*;

/// The camera of an OpenCV-convention calibration: `k` the row-major 3x3 matrix,
/// `dist` the distortion vector of `family`, `size` the image size where known.
fn from_opencv(
    k: &[f64],
    dist: &[f64],
    family: Family,
    size: Option<(u32, u32)>,
) -> Result<Camera, String> {
    if k.len() != 9 {
        return Err(format!(
            "the camera matrix has {} entries, not 9 (3x3)",
            k.len()
        ));
    }
    let s = k[8];
    if s == 0.0 || !s.is_finite() || k[6] != 0.0 || k[7] != 0.0 || k[3] != 0.0 {
        return Err(format!(
            "the camera matrix {k:?} is not a calibration matrix [fx s cx; 0 fy cy; 0 0 1]"
        ));
    }
    let (fx, skew, cx, fy, cy) = (k[0] / s, k[1] / s, k[2] / s, k[4] / s, k[5] / s);
    if skew.abs() > 1e-9 * fx.abs() {
        return Err(format!(
            "the camera matrix has a skew of {skew} (no camera model here has one)"
        ));
    }
    let (cx, cy) = (cx + 0.5, cy + 0.5);
    let zero = |v: &[f64]| v.iter().all(|&x| x == 0.0);
    let (model, params) = match family {
        Equidistant => {
            if dist.len() > 4 {
                return Err(format!(
                    "an equidistant (fisheye) distortion has 4 coefficients k1..k4, not {}",
                    dist.len()
                ));
            }
            let mut d = [0.0; 4];
            d[..dist.len()].copy_from_slice(dist);
            let mut p = vec![fx, fy, cx, cy];
            p.extend(d);
            (CameraModel::OpenCvFisheye, p)
        }
        Perspective => {
            let n = dist.len();
            if !matches!(n, 0 | 1 | 2 | 4 | 5 | 8 | 12 | 14) {
                return Err(format!(
                    "{n} distortion coefficients: OpenCV's vector has 4, 5, 8, 12 or 14 (k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, taux, tauy]]]])"
                ));
            }
            if n > 8 && !zero(&dist[8..]) {
                return Err(
                    "thin-prism (s1..s4) and tilted-sensor (taux, tauy) distortion terms are not supported"
                        .into(),
                );
            }
            let mut d = [0.0; 8];
            d[..n.min(8)].copy_from_slice(&dist[..n.min(8)]);
            if zero(&d) {
                (CameraModel::Pinhole, vec![fx, fy, cx, cy])
            } else if zero(&d[4..]) {
                (
                    CameraModel::OpenCv,
                    vec![fx, fy, cx, cy, d[0], d[1], d[2], d[3]],
                )
            } else {
                let mut p = vec![fx, fy, cx, cy];
                p.extend(d);
                (CameraModel::FullOpenCv, p)
            }
        }
    };
    let (w, h) = size.unwrap_or((0, 0));
    Camera::new(model, w, h, &params).map_err(|e| e.to_string())
}

/// Nine numbers and nothing else: a 3x3 matrix.
fn bare_matrix(text: &str) -> Option<Result<Vec<f64>, String>> {
    let words: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .flat_map(|l| l.split(|c: char| c.is_whitespace() || c == ',' || c == ';'))
        .filter(|w| !w.is_empty())
        .collect();
    let nums: Option<Vec<f64>> = words.iter().map(|w| w.parse().ok()).collect();
    let nums = nums?;
    Some(if nums.len() == 9 {
        Ok(nums)
    } else {
        Err(format!(
            "{} numbers: a calibration matrix has 9 (3 rows of 3)",
            nums.len()
        ))
    })
}

/// A COLMAP `cameras.txt`: lines `CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]` with a model
/// name COLMAP knows in the second place (`None` when the text is not one).
fn colmap_cameras(text: &str, entry: Option<&str>) -> Option<Result<Camera, String>> {
    let lines: Vec<(usize, Vec<&str>)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(i, l)| (i + 1, l.split_whitespace().collect()))
        .collect();
    let colmap_model = |w: &[&str]| {
        w.len() >= 4
            && w[0].parse::<u64>().is_ok()
            && (w[1].parse::<CameraModel>().is_ok()
                || w[1].chars().all(|c| c.is_ascii_uppercase() || c == '_'))
    };
    if lines.is_empty() || !lines.iter().all(|(_, w)| colmap_model(w)) {
        return None;
    }
    let ids: Vec<&str> = lines.iter().map(|(_, w)| w[0]).collect();
    let chosen = match entry {
        Some(e) => match lines.iter().find(|(_, w)| w[0] == e) {
            Some(l) => l,
            None => {
                return Some(Err(format!(
                    "has no camera id {e} (ids {})",
                    ids.join(", ")
                )))
            }
        },
        None if lines.len() > 1 => {
            return Some(Err(format!(
                "holds {} cameras (ids {}); --camera takes one: name it as FILE#ID",
                lines.len(),
                ids.join(", ")
            )))
        }
        None => &lines[0],
    };
    let (ln, w) = chosen;
    Some((|| {
        let model: CameraModel = w[1].parse().map_err(|e| format!("line {ln}: {e}"))?;
        let num = |s: &str| -> Result<f64, String> {
            s.parse()
                .map_err(|_| format!("line {ln}: '{s}' is not a number"))
        };
        let size = |s: &str| -> Result<u32, String> {
            s.parse()
                .map_err(|_| format!("line {ln}: '{s}' is not an image size"))
        };
        let params = w[4..]
            .iter()
            .map(|s| num(s))
            .collect::<Result<Vec<_>, _>>()?;
        Camera::new(model, size(w[2])?, size(w[3])?, &params).map_err(|e| format!("line {ln}: {e}"))
    })())
}

fn yaml_f64(y: &Yaml) -> Option<f64> {
    match y {
        Yaml::Real(_) => y.as_f64(),
        Yaml::Integer(i) => Some(*i as f64),
        // OpenCV writes `.Nan` and `.Inf`; as numbers they would be refused later.
        _ => None,
    }
}

/// A matrix or vector: a sequence of numbers, or OpenCV's / ROS's `{rows, cols,
/// data}` mapping (`Err` names the key).
fn yaml_numbers(y: &Yaml, key: &str) -> Result<Vec<f64>, String> {
    let seq = match y {
        Yaml::Array(a) => a,
        Yaml::Hash(_) => match &y["data"] {
            Yaml::Array(a) => a,
            _ => return Err(format!("'{key}' has no 'data' list")),
        },
        _ => return Err(format!("'{key}' is not a list of numbers")),
    };
    seq.iter()
        .map(|v| yaml_f64(v).ok_or_else(|| format!("'{key}' holds {v:?}, not a number")))
        .collect()
}

fn yaml_size(y: &Yaml, key: &str) -> Result<Option<u32>, String> {
    match y {
        Yaml::BadValue => Ok(None),
        Yaml::Integer(i) if *i > 0 && *i <= u32::MAX as i64 => Ok(Some(*i as u32)),
        _ => Err(format!("'{key}' is {y:?}, not an image size")),
    }
}

/// The first of `keys` present in the mapping `m`.
fn first<'a>(m: &'a Yaml, keys: &[&'a str]) -> Option<(&'a str, &'a Yaml)> {
    keys.iter()
        .map(|&k| (k, &m[k]))
        .find(|(_, v)| !v.is_badvalue())
}

fn family_of(model: Option<&str>) -> Result<Family, String> {
    match model.map(|m| m.to_ascii_lowercase()) {
        None => Ok(Perspective),
        Some(m) => match m.as_str() {
            "plumb_bob" | "radtan" | "radial-tangential" | "radial_tangential" | "opencv"
            | "rational_polynomial" | "none" | "pinhole" => Ok(Perspective),
            "equidistant" | "fisheye" | "kannala_brandt" | "kannala-brandt" | "opencv_fisheye" => {
                Ok(Equidistant)
            }
            _ => Err(format!(
                "distortion model '{m}' is not supported (plumb_bob, radtan, rational_polynomial or equidistant)"
            )),
        },
    }
}

/// OpenCV / ROS / Kalibr YAML.
fn yaml(text: &str, entry: Option<&str>) -> Result<CameraFile, String> {
    // OpenCV starts its files with `%YAML:1.0`, a directive no YAML parser takes.
    let body: String = text
        .lines()
        .skip_while(|l| l.starts_with("%YAML"))
        .collect::<Vec<_>>()
        .join("\n");
    let docs = YamlLoader::load_from_str(&body)
        .map_err(|e| format!("not a calibration file this program reads ({FORMATS}): {e}"))?;
    let top = docs.first().ok_or("empty file")?;
    if !matches!(top, Yaml::Hash(_)) {
        return Err("not a calibration file: no keys".into());
    }
    let matrix_keys = ["camera_matrix", "cameraMatrix", "K", "k"];
    if first(top, &matrix_keys).is_some() {
        if let Some(e) = entry {
            return Err(no_entry(e));
        }
        let (mk, m) = first(top, &matrix_keys).unwrap();
        let k = yaml_numbers(m, mk)?;
        let dist = match first(
            top,
            &[
                "distortion_coefficients",
                "dist_coeffs",
                "distCoeffs",
                "D",
                "d",
            ],
        ) {
            Some((dk, d)) => yaml_numbers(d, dk)?,
            None => Vec::new(),
        };
        let family = family_of(top["distortion_model"].as_str())?;
        let w = match first(top, &["image_width", "width"]) {
            Some((key, v)) => yaml_size(v, key)?,
            None => None,
        };
        let h = match first(top, &["image_height", "height"]) {
            Some((key, v)) => yaml_size(v, key)?,
            None => None,
        };
        let ros = !top["distortion_model"].is_badvalue();
        let camera = from_opencv(&k, &dist, family, w.zip(h))?;
        return Ok(CameraFile {
            camera,
            format: if ros {
                "ROS camera_info YAML"
            } else {
                "OpenCV YAML"
            },
        });
    }
    // Kalibr: the cameras are the top-level entries with `intrinsics`.
    let Yaml::Hash(h) = top else { unreachable!() };
    let cams: Vec<(String, &Yaml)> = h
        .iter()
        .filter(|(_, v)| !v["intrinsics"].is_badvalue())
        .map(|(k, v)| (k.as_str().unwrap_or("?").to_string(), v))
        .collect();
    let names: Vec<&str> = cams.iter().map(|(k, _)| k.as_str()).collect();
    let cam = match (cams.len(), top["intrinsics"].is_badvalue()) {
        _ if entry.is_some() => {
            let e = entry.unwrap();
            match cams.iter().find(|(k, _)| k == e) {
                Some((_, c)) => *c,
                None => {
                    return Err(format!(
                        "has no camera '{e}' (its cameras: {})",
                        names.join(", ")
                    ))
                }
            }
        }
        (_, false) => top,
        (1, true) => cams[0].1,
        (0, true) => return Err(
            "no camera matrix in the file (looked for camera_matrix, K, k, or Kalibr's intrinsics)"
                .into(),
        ),
        (n, true) => {
            return Err(format!(
                "holds {n} cameras ({}); --camera takes one: name it as FILE#NAME",
                names.join(", ")
            ));
        }
    };
    let projection = cam["camera_model"].as_str().unwrap_or("pinhole");
    if projection != "pinhole" {
        return Err(format!(
            "Kalibr camera model '{projection}' is not supported (pinhole only)"
        ));
    }
    let i = yaml_numbers(&cam["intrinsics"], "intrinsics")?;
    if i.len() != 4 {
        return Err(format!(
            "'intrinsics' has {} entries, not 4 (fu, fv, pu, pv)",
            i.len()
        ));
    }
    let dist = match &cam["distortion_coeffs"] {
        Yaml::BadValue => Vec::new(),
        d => yaml_numbers(d, "distortion_coeffs")?,
    };
    let size = match &cam["resolution"] {
        Yaml::BadValue => None,
        r => {
            let r = yaml_numbers(r, "resolution")?;
            if r.len() != 2 || r.iter().any(|&v| v < 1.0 || v.fract() != 0.0) {
                return Err(format!("'resolution' is {r:?}, not [width, height]"));
            }
            Some((r[0] as u32, r[1] as u32))
        }
    };
    let family = family_of(cam["distortion_model"].as_str())?;
    let k = [i[0], 0.0, i[2], 0.0, i[1], i[3], 0.0, 0.0, 1.0];
    Ok(CameraFile {
        camera: from_opencv(&k, &dist, family, size)?,
        format: "Kalibr camchain",
    })
}

/// The text inside the first `<tag ...>…</tag>` of `xml`.
fn xml_element<'a>(xml: &'a str, tag: &str) -> Option<&'a str> {
    let mut from = 0;
    while let Some(i) = xml[from..].find(&format!("<{tag}")) {
        let start = from + i + tag.len() + 1;
        let rest = &xml[start..];
        // `<tag>` or `<tag attr…>`, not `<tagname>`.
        if rest.starts_with('>') || rest.starts_with(char::is_whitespace) {
            let open_end = start + rest.find('>')?;
            let close = xml[open_end..].find(&format!("</{tag}>"))?;
            return Some(&xml[open_end + 1..open_end + close]);
        }
        from = start;
    }
    None
}

/// OpenCV's `FileStorage` XML.
fn opencv_xml(xml: &str) -> Result<CameraFile, String> {
    let storage = xml_element(xml, "opencv_storage")
        .ok_or("an XML file without <opencv_storage>: not an OpenCV calibration file")?;
    let numbers = |tag: &str| -> Result<Option<Vec<f64>>, String> {
        let Some(el) = xml_element(storage, tag) else {
            return Ok(None);
        };
        let data = xml_element(el, "data").unwrap_or(el);
        data.split_whitespace()
            .map(|w| {
                w.parse::<f64>()
                    .map_err(|_| format!("<{tag}> holds '{w}', not a number"))
            })
            .collect::<Result<Vec<_>, _>>()
            .map(Some)
    };
    let k = ["camera_matrix", "cameraMatrix", "K"]
        .iter()
        .find_map(|t| numbers(t).transpose())
        .ok_or("no <camera_matrix> in the file")??;
    let dist = ["distortion_coefficients", "dist_coeffs", "distCoeffs", "D"]
        .iter()
        .find_map(|t| numbers(t).transpose())
        .transpose()?
        .unwrap_or_default();
    let size = |tag: &str| -> Result<Option<u32>, String> {
        xml_element(storage, tag)
            .map(|s| {
                s.trim()
                    .parse::<u32>()
                    .map_err(|_| format!("<{tag}> is '{}', not an image size", s.trim()))
            })
            .transpose()
    };
    let (w, h) = (size("image_width")?, size("image_height")?);
    Ok(CameraFile {
        camera: from_opencv(&k, &dist, Perspective, w.zip(h))?,
        format: "OpenCV XML",
    })
}

/// `camera` as OpenCV's `FileStorage` YAML (what `calibrateCamera`'s samples write,
/// and [`read_camera_file`] and OpenCV read back): `image_width`, `image_height`,
/// `camera_matrix` (pixel centres at integers), `distortion_coefficients` (5:
/// `k1, k2, p1, p2, k3`; 8 where FULL_OPENCV's rational terms are not zero; 4 with
/// `distortion_model: equidistant` for the fisheye models), then `extra` lines as
/// given (`key: value`). FOV has no OpenCV equivalent: an error.
pub fn opencv_yaml(camera: &Camera, extra: &[(String, String)]) -> Result<String, String> {
    let p = camera.params();
    let num = |v: f64| format!("{v:?}");
    let list = |v: &[f64]| v.iter().map(|&x| num(x)).collect::<Vec<_>>().join(", ");
    let e = camera.extra_params();
    let (dist, fisheye): (Vec<f64>, bool) = match camera.model {
        CameraModel::SimplePinhole | CameraModel::Pinhole => (vec![0.0; 5], false),
        CameraModel::SimpleRadial => (vec![e[0], 0.0, 0.0, 0.0, 0.0], false),
        CameraModel::Radial => (vec![e[0], e[1], 0.0, 0.0, 0.0], false),
        CameraModel::OpenCv => (vec![e[0], e[1], e[2], e[3], 0.0], false),
        CameraModel::FullOpenCv if p[9..].iter().all(|&k| k == 0.0) => (e[..5].to_vec(), false),
        CameraModel::FullOpenCv => (e.to_vec(), false),
        CameraModel::OpenCvFisheye
        | CameraModel::SimpleRadialFisheye
        | CameraModel::RadialFisheye => {
            let mut d = e.to_vec();
            d.resize(4, 0.0);
            (d, true)
        }
        CameraModel::Fov => {
            return Err(
                "the FOV model has no OpenCV equivalent (undistort the photos first)".into(),
            )
        }
    };
    let km = camera.calibration_matrix_integer_centres();
    let k: Vec<f64> = (0..9).map(|i| km[(i / 3, i % 3)]).collect();
    let mut t = String::from("%YAML:1.0\n---\n");
    t += &format!(
        "image_width: {}\nimage_height: {}\n",
        camera.width, camera.height
    );
    t += &format!(
        "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {} ]\n",
        list(&k)
    );
    if fisheye {
        t += "distortion_model: equidistant\n";
    }
    t += &format!(
        "distortion_coefficients: !!opencv-matrix\n   rows: {}\n   cols: 1\n   dt: d\n   data: [ {} ]\n",
        dist.len(),
        list(&dist)
    );
    for (key, value) in extra {
        t += &format!("{key}: {value}\n");
    }
    Ok(t)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(text: &str) -> Camera {
        parse_camera_text(text)
            .unwrap_or_else(|e| panic!("{e}\n{text}"))
            .camera
    }

    /// OpenCV's own calibration file of its chessboard samples, as shipped.
    #[test]
    #[allow(clippy::excessive_precision)] // the file's own digits
    fn opencv_yaml_with_five_coefficients_is_full_opencv() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/data/opencv-chessboard/left_intrinsics.yml");
        let f = read_camera_file(&path).unwrap();
        assert_eq!(f.format, "OpenCV YAML");
        let c = &f.camera;
        assert_eq!(c.model, CameraModel::FullOpenCv);
        assert_eq!((c.width, c.height), (640, 480));
        let p = c.params();
        assert_eq!(p[0], 5.3591573396163199e+02);
        assert_eq!(p[1], 5.3591573396163199e+02);
        assert_eq!(p[2], 3.4228315473308373e+02 + 0.5);
        assert_eq!(p[3], 2.3557082909788173e+02 + 0.5);
        assert_eq!(
            &p[4..],
            &[
                -2.6637260909660682e-01,
                -3.8588898922304653e-02,
                1.7831947042852964e-03,
                -2.8122100441115472e-04,
                2.3839153080878486e-01,
                0.0,
                0.0,
                0.0
            ]
        );
    }

    #[test]
    fn formats_agree_on_one_camera() {
        let want = Camera::new(
            CameraModel::OpenCv,
            640,
            480,
            &[500.0, 501.0, 320.5, 240.5, -0.1, 0.01, 0.001, -0.002],
        )
        .unwrap();
        let opencv_yaml = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 320., 0., 501.,\n       240., 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n   data: [ -0.1, 0.01, 0.001, -0.002, 0. ]\n";
        let xml = "<?xml version=\"1.0\"?>\n<opencv_storage>\n<image_width>640</image_width>\n<image_height>480</image_height>\n<camera_matrix type_id=\"opencv-matrix\">\n  <rows>3</rows>\n  <cols>3</cols>\n  <dt>d</dt>\n  <data>\n    500. 0. 320. 0. 501. 240. 0. 0. 1.</data></camera_matrix>\n<distortion_coefficients type_id=\"opencv-matrix\">\n  <rows>4</rows>\n  <cols>1</cols>\n  <dt>d</dt>\n  <data>\n    -0.1 0.01 0.001 -0.002</data></distortion_coefficients>\n</opencv_storage>\n";
        let ros = "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 320, 0, 501, 240, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.1, 0.01, 0.001, -0.002, 0]\nrectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n";
        let ros2 = "width: 640\nheight: 480\ndistortion_model: plumb_bob\nd: [-0.1, 0.01, 0.001, -0.002, 0.0]\nk: [500.0, 0.0, 320.0, 0.0, 501.0, 240.0, 0.0, 0.0, 1.0]\n";
        let kalibr = "cam0:\n  camera_model: pinhole\n  intrinsics: [500.0, 501.0, 320.0, 240.0]\n  distortion_model: radtan\n  distortion_coeffs: [-0.1, 0.01, 0.001, -0.002]\n  resolution: [640, 480]\n  rostopic: /cam0/image_raw\n";
        let colmap = "# Camera list with one line of data per camera:\n1 OPENCV 640 480 500 501 320.5 240.5 -0.1 0.01 0.001 -0.002\n";
        for (text, format) in [
            (opencv_yaml, "OpenCV YAML"),
            (xml, "OpenCV XML"),
            (ros, "ROS camera_info YAML"),
            (ros2, "ROS camera_info YAML"),
            (kalibr, "Kalibr camchain"),
            (colmap, "COLMAP cameras.txt"),
        ] {
            let f = parse_camera_text(text).unwrap_or_else(|e| panic!("{format}: {e}"));
            assert_eq!(f.format, format);
            assert_eq!(f.camera, want, "{format}");
        }
        // Strecha's K.txt: a pinhole camera of unknown size.
        let k = read("2759.48 0 1520.69\n0 2764.16 1006.81\n0 0 1\n");
        assert_eq!(k.model, CameraModel::Pinhole);
        assert_eq!(k.params(), &[2759.48, 2764.16, 1521.19, 1007.31]);
        assert_eq!((k.width, k.height), (0, 0));
        // Fisheye and rational models.
        let fish = read("camera_matrix: [300, 0, 319.5, 0, 300, 239.5, 0, 0, 1]\ndistortion_model: equidistant\ndistortion_coefficients: [0.01, -0.002, 0.0003, 0]\n");
        assert_eq!(fish.model, CameraModel::OpenCvFisheye);
        assert_eq!(
            fish.params(),
            &[300.0, 300.0, 320.0, 240.0, 0.01, -0.002, 0.0003, 0.0]
        );
        let rational = read("camera_matrix: [300, 0, 319.5, 0, 300, 239.5, 0, 0, 1]\ndistortion_model: rational_polynomial\ndistortion_coefficients: [0.5, 0.1, 0, 0, 0.01, 0.6, 0.1, 0.02]\n");
        assert_eq!(rational.model, CameraModel::FullOpenCv);
        assert_eq!(&rational.params()[8..], &[0.01, 0.6, 0.1, 0.02]);
        let pinhole = read("camera_matrix: [300, 0, 319.5, 0, 300, 239.5, 0, 0, 1]\ndistortion_coefficients: [0, 0, 0, 0, 0]\n");
        assert_eq!(pinhole.model, CameraModel::Pinhole);
    }

    /// What [`opencv_yaml`] writes reads back as the same camera (the fisheye models
    /// as OPENCV_FISHEYE, the perspective ones as the OpenCV model holding them).
    #[test]
    fn written_yaml_reads_back() {
        let cams = [
            Camera::new(
                CameraModel::FullOpenCv,
                640,
                480,
                &[
                    536.1, 535.9, 342.8, 236.1, -0.266, -0.0386, 0.0018, -0.0003, 0.238, 0.0, 0.0,
                    0.0,
                ],
            )
            .unwrap(),
            Camera::new(
                CameraModel::FullOpenCv,
                640,
                480,
                &[
                    536.1, 535.9, 342.8, 236.1, 0.4, -0.0386, 0.0018, -0.0003, 0.238, 0.5, 0.01,
                    0.002,
                ],
            )
            .unwrap(),
            Camera::new(
                CameraModel::OpenCv,
                800,
                600,
                &[700.0, 701.0, 400.5, 300.5, -0.1, 0.01, 0.001, 0.0],
            )
            .unwrap(),
            Camera::new(
                CameraModel::OpenCvFisheye,
                800,
                600,
                &[300.0, 301.0, 400.5, 300.5, 0.01, -0.002, 0.0003, 0.0],
            )
            .unwrap(),
            Camera::new(
                CameraModel::Pinhole,
                800,
                600,
                &[700.0, 701.0, 400.5, 300.5],
            )
            .unwrap(),
        ];
        for cam in cams {
            let text =
                opencv_yaml(&cam, &[("avg_reprojection_error".into(), "0.25".into())]).unwrap();
            let back = read(&text);
            assert_eq!(back, cam, "{text}");
        }
        let fov = Camera::new(
            CameraModel::Fov,
            800,
            600,
            &[300.0, 301.0, 400.5, 300.5, 0.9],
        )
        .unwrap();
        assert!(opencv_yaml(&fov, &[]).is_err());
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let err = |text: &str| {
            parse_camera_text(text)
                .err()
                .unwrap_or_else(|| panic!("accepted {text}"))
        };
        for (text, says) in [
            ("1 2 3\n4 5 6\n", "6 numbers"),
            ("camera_matrix: [1, 0, 0, 0, 1, 0, 0, 0]\n", "8 entries"),
            ("camera_matrix: [500, 2, 320, 0, 500, 240, 0, 0, 1]\n", "skew"),
            ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_coefficients: [0.1, 0.2, 0.3]\n", "3 distortion coefficients"),
            ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_coefficients: [0.1, 0, 0, 0, 0, 0, 0, 0, 0.01, 0, 0, 0]\n", "thin-prism"),
            ("camera_matrix: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: mei\n", "'mei' is not supported"),
            ("camera_matrix: [-500, 0, 320, 0, 500, 240, 0, 0, 1]\n", "focal length must be positive"),
            ("camera_matrix: [500, 0, 320, 0, 500, x, 0, 0, 1]\n", "not a number"),
            ("cam0:\n  intrinsics: [1, 1, 1, 1]\ncam1:\n  intrinsics: [1, 1, 1, 1]\n", "holds 2 cameras (cam0, cam1); --camera takes one: name it as FILE#NAME"),
            ("cam0:\n  camera_model: omni\n  intrinsics: [1, 1, 1, 1, 1]\n", "'omni' is not supported"),
            ("1 PINHOLE 640 480 500 500 320 240\n2 PINHOLE 640 480 500 500 320 240\n", "holds 2 cameras (ids 1, 2); --camera takes one: name it as FILE#ID"),
            ("1 PINHOLE 640 480 500 500 320\n", "takes 4 parameters"),
            ("1 THIN_PRISM_FISHEYE 640 480 1 2 3\n", "unknown camera model"),
            ("<?xml version=\"1.0\"?>\n<root/>\n", "without <opencv_storage>"),
            ("title: holiday\n", "no camera matrix"),
            ("[1, 2", "not a calibration file"),
        ] {
            let e = err(text);
            assert!(e.contains(says), "'{e}' does not say '{says}'");
        }
        // One camera of several, by name or id.
        let rig = "cam0:\n  camera_model: pinhole\n  intrinsics: [500.0, 501.0, 320.0, 240.0]\n  distortion_model: radtan\n  distortion_coeffs: [-0.1, 0.01, 0.0, 0.0]\n  resolution: [640, 480]\ncam1:\n  camera_model: pinhole\n  intrinsics: [600.0, 601.0, 330.0, 250.0]\n  distortion_model: equidistant\n  distortion_coeffs: [0.01, 0.0, 0.0, 0.0]\n  resolution: [640, 480]\n";
        let c1 = parse_camera_text_entry(rig, Some("cam1")).unwrap().camera;
        assert_eq!(c1.model, CameraModel::OpenCvFisheye);
        assert_eq!(c1.params()[0], 600.0);
        let e = parse_camera_text_entry(rig, Some("cam2")).unwrap_err();
        assert!(
            e.contains("has no camera 'cam2' (its cameras: cam0, cam1)"),
            "{e}"
        );
        let colmap =
            "1 PINHOLE 640 480 500 500 320 240\n2 SIMPLE_RADIAL 800 600 700 400 300 -0.1\n";
        let c2 = parse_camera_text_entry(colmap, Some("2")).unwrap().camera;
        assert_eq!((c2.model, c2.width), (CameraModel::SimpleRadial, 800));
        assert!(parse_camera_text_entry(colmap, Some("3"))
            .unwrap_err()
            .contains("has no camera id 3 (ids 1, 2)"));
        let e = parse_camera_text_entry(
            "2759.48 0 1520.69\n0 2764.16 1006.81\n0 0 1\n",
            Some("cam0"),
        )
        .unwrap_err();
        assert!(e.contains("holds one camera"), "{e}");
        let missing = read_camera_file(Path::new("/nonexistent/calib.yaml")).unwrap_err();
        assert!(
            missing.to_string().starts_with("/nonexistent/calib.yaml: "),
            "{missing}"
        );
    }
}
