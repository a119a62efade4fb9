//! `parallax report OUT_DIR [--gt GT_DIR]`: (re)builds `OUT_DIR/report.html` from the
//! outputs of a run (summary.json, sparse/0, database.db, the photos for thumbnails),
//! and the exports other tools read: `model.glb` (glTF 2.0) and nerfstudio's
//! `transforms.json`.

use anyhow::{bail, Context, Result};
use clap::Args;
use parallax_geometry::CameraModel;
use parallax_io::colmap::ColmapModel;
use parallax_io::Database;
use parallax_report::{ImageRow, ReportInput};
use rayon::prelude::*;
use serde_json::Value;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Component, Path, PathBuf};

#[derive(Args)]
pub struct ReportArgs {
    /// Output folder of `parallax reconstruct`.
    pub output_dir: PathBuf,
    /// Ground-truth cameras in Strecha's format (`NAME.camera` files).
    #[arg(long)]
    pub gt: Option<PathBuf>,
}

pub fn run(a: ReportArgs) -> Result<()> {
    let path = write_report(&a.output_dir, a.gt.as_deref())?;
    println!("report: {}", path.display());
    Ok(())
}

/// Points beyond this many are subsampled in the viewer (the report stays mailable).
const MAX_VIEWER_POINTS: usize = 120_000;

/// The primary model's noise model in a line: the shape exponent, and the relative
/// noise of the finest and coarsest keypoints.
fn keypoint_noise_line(n: &Value) -> Option<String> {
    let e = n["shape_exponent"].as_f64()?;
    let by_scale = n["relative_noise_by_scale"].as_array()?;
    let at = |v: &Value| Some((v["scale_px"].as_f64()?, v["relative_noise"].as_f64()?));
    let mut line = format!("residuals whitened by the keypoint's DoG Hessian to the power {e:.2}");
    let bins: Vec<(f64, f64)> = by_scale.iter().filter_map(at).collect();
    // The coarsest bins repeat the last one estimated: quote where that run starts.
    let last = bins
        .iter()
        .rposition(|b| b.1 != bins.last().map_or(f64::NAN, |l| l.1))
        .map_or(0, |k| k + 1);
    if let (Some(&(s0, r0)), Some(&(s1, r1))) = (bins.first(), bins.get(last)) {
        line += &format!(
            "; relative noise {r0:.2} at {s0:.1} px detection scale, {r1:.2} at {s1:.0} px and above"
        );
    }
    Some(line)
}

/// `reconstruct --video`'s tracking in a line: frames, tracks and their length,
/// keyframes and the links they found beyond the tracks.
fn video_line(v: &Value) -> Option<String> {
    let frames = v["frames"].as_u64()?;
    let mut line = format!(
        "{frames} frames, {} tracks over {:.1} frames on average, {} pairs of frames matched",
        v["tracks"].as_u64()?,
        v["mean_track_length"].as_f64()?,
        v["pairs"].as_u64()?
    );
    if let Some(k) = v["keyframes"].as_u64().filter(|&k| k > 0) {
        line += &format!(
            "; {k} keyframes with SIFT features, {} keyframe pairs linked beyond the tracks (where loops close)",
            v["keyframe_links_beyond_tracks"].as_u64().unwrap_or(0)
        );
    }
    Some(line)
}

/// Per-camera parts of a line, joined: the first four, then how many more and
/// where they are listed (one camera per photo would make a paragraph per photo).
pub(crate) fn join_cameras(parts: Vec<String>, listed_in: &str) -> Option<String> {
    const LISTED: usize = 4;
    let more = parts.len().saturating_sub(LISTED);
    let mut shown: Vec<String> = parts.into_iter().take(LISTED).collect();
    if more > 0 {
        shown.push(format!("and {more} more cameras ({listed_in})"));
    }
    (!shown.is_empty()).then(|| shown.join("; "))
}

/// The primary model's estimated focal lengths in a line, with how firmly its views
/// fix them and the principal point (cameras numbered where there are several);
/// `None` where the intrinsics were given (or older summaries).
fn focal_line(model: &Value) -> Option<String> {
    let cameras = model["cameras"].as_array()?;
    let parts: Vec<String> = cameras
        .iter()
        .enumerate()
        .filter(|(_, c)| c.get("focal_determined").is_some())
        .map(|(k, c)| {
            let f = c["params"][0].as_f64().unwrap_or(f64::NAN);
            let name = c["model"].as_str().unwrap_or("?");
            // Older summaries have no systematic uncertainty: the formal one alone.
            let systematic = c
                .get("focal_systematic_uncertainty")
                .map(|v| v.as_f64());
            let how = |u: f64, digits: usize| match systematic {
                Some(Some(s)) => format!(
                    "uncertainty {:.digits$} % under smooth per-image errors, {:.digits$} % formally",
                    100.0 * u.hypot(s),
                    100.0 * u
                ),
                Some(None) => format!("formal uncertainty {:.digits$} %, unbounded under smooth per-image errors", 100.0 * u),
                None => format!("formal uncertainty {:.digits$} %", 100.0 * u),
            };
            let line = match (c["focal_relative_uncertainty"].as_f64(), c["focal_determined"].as_bool()) {
                (Some(u), Some(true)) => format!("{f:.1} px ({name}), {}", how(u, 3)),
                (Some(u), _) => format!("{f:.1} px ({name}), NOT determined by these views ({})", how(u, 1)),
                (None, _) => format!("{f:.1} px ({name}), NOT determined by these views (any focal fits them)"),
            };
            let line = if c["held_at_prior"] == true {
                format!("{line}, so held at its prior with the principal point at the image centre")
            } else {
                line
            };
            let line = match c["focal_jackknife_uncertainty"].as_f64() {
                Some(j) => format!("{line}, jackknife over the images {:.3} %", 100.0 * j),
                None => line,
            };
            let sd = |k: usize| {
                let u = c["principal_point_uncertainty_px"][k].as_f64();
                let systematic = c
                    .get("principal_point_systematic_uncertainty_px")
                    .map(|v| v[k].as_f64());
                let formal = match (u, systematic) {
                    (Some(u), Some(Some(s))) => {
                        format!("±{u:.2} px (±{:.2} px under smooth per-image errors)", u.hypot(s))
                    }
                    (Some(u), Some(None)) => {
                        format!("±{u:.2} px (unbounded under smooth per-image errors)")
                    }
                    (Some(u), None) => format!("±{u:.2} px"),
                    (None, _) => "any".to_string(),
                };
                match c["principal_point_jackknife_px"][k].as_f64() {
                    Some(j) => format!("{formal} (jackknife {j:.2} px)"),
                    None => formal,
                }
            };
            let line = match c["principal_point_determined"].as_bool() {
                Some(determined) => format!(
                    "{line}; principal point ({:.1}, {:.1}), cx {}, cy {}{}",
                    c["principal_point_px"][0].as_f64().unwrap_or(f64::NAN),
                    c["principal_point_px"][1].as_f64().unwrap_or(f64::NAN),
                    sd(0),
                    sd(1),
                    if determined {
                        ""
                    } else if c["focal_determined"] == false {
                        ", NOT determined either: views that leave the focal free do not calibrate the camera"
                    } else {
                        ", held by its prior more than by these views (the rotations may share a tilt)"
                    }
                ),
                None => line,
            };
            // The distortion's standard deviations, by parameter.
            let line = match c["distortion_uncertainty"].as_object() {
                Some(d) if !d.is_empty() => {
                    let names = c["model"].as_str().and_then(|m| m.parse::<CameraModel>().ok());
                    let value = |n: &str| {
                        let k = names?.param_names().iter().position(|p| *p == n)?;
                        c["params"][k].as_f64()
                    };
                    let parts: Vec<String> = d
                        .iter()
                        .map(|(n, s)| {
                            let at = value(n).map_or(String::new(), |v| format!(" {}", significant(v, 4)));
                            match s.as_f64() {
                                Some(s) => format!("{n}{at} ±{}", significant(s, 2)),
                                None => format!("{n}{at} (any value fits)"),
                            }
                        })
                        .collect();
                    format!("{line}; distortion {}", parts.join(", "))
                }
                _ => line,
            };
            if cameras.len() > 1 {
                format!("camera {}: {line}", k + 1)
            } else {
                line
            }
        })
        .collect();
    join_cameras(parts, "summary.json")
}

/// `x` in fixed notation to `digits` significant digits (0.000021, -0.08520).
fn significant(x: f64, digits: i32) -> String {
    if x == 0.0 || !x.is_finite() {
        return format!("{x}");
    }
    let decimals = (digits - 1 - x.abs().log10().floor() as i32).max(0) as usize;
    format!("{x:.decimals$}")
}

/// Where each estimated camera's focal started (`focal_priors`), with the
/// self-calibration from F where it was tried and not used; `None` where the
/// intrinsics were given (or older summaries). A rig's given cameras are left out.
fn focal_start_line(summary: &Value) -> Option<String> {
    let priors = summary["focal_priors"].as_array()?;
    let given = |p: &Value| p["source"].as_str().is_some_and(|s| s.starts_with("given"));
    let tried: HashMap<u64, &Value> = summary["self_calibration"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|c| Some((c["camera"].as_u64()?, c)))
        .collect();
    let parts: Vec<String> = priors
        .iter()
        .filter(|p| !given(p))
        .filter_map(|p| {
            let mut line = format!(
                "{:.1} px, {}",
                p["focal_px"].as_f64()?,
                p["source"].as_str()?
            );
            if priors.len() > 1 {
                line = format!("camera {}: {line}", p["camera"].as_u64()?);
            }
            let c = tried.get(&p["camera"].as_u64()?);
            if let Some(c) = c.filter(|c| c["determined"] == false) {
                match (c["focal_px"].as_f64(), c["relative_uncertainty"].as_f64()) {
                    (Some(f), Some(u)) => {
                        line += &format!(
                            " (self-calibration from F: {f:.1} px, not determined, ±{:.0} %)",
                            100.0 * u
                        )
                    }
                    (Some(f), None) => {
                        line += &format!(" (self-calibration from F: {f:.1} px, not determined)")
                    }
                    _ => {}
                }
            }
            Some(line)
        })
        .collect();
    join_cameras(parts, "summary.json")
}

/// The report's line on the camera model: which was chosen for each camera and
/// how well it fits against the simplest, and which growth was kept where the model
/// was grown again as a fisheye; or that it was requested; `None` where the
/// intrinsics were given.
fn camera_model_line(summary: &Value) -> Option<String> {
    let choice = &summary["camera_model"];
    if let Some(name) = choice["requested"].as_str().filter(|n| *n != "auto") {
        return Some(format!("{name} (requested with --camera-model)"));
    }
    let sel = choice["selection"].get(0)?;
    let cameras = sel["cameras"].as_array()?;
    // Numbered where the model has several cameras (a rig's given ones take no
    // part in the choice, so one choice may still be one camera of several).
    let several = cameras.len() > 1
        || summary["models"][0]["cameras"]
            .as_array()
            .is_some_and(|c| c.len() > 1);
    let parts: Vec<String> = cameras
        .iter()
        .filter_map(|c| {
            let chosen = c["chosen"].as_str()?;
            let fits = c["fits"].as_array()?;
            let rmse = |m: &str| {
                fits.iter()
                    .find(|f| f["camera_model"] == m)
                    .and_then(|f| f["inlier_rmse_px"].as_f64())
            };
            let simplest = fits.first()?["camera_model"].as_str()?;
            let mut line = format!("{chosen} chosen among {} fitted", fits.len());
            let index = c["camera"].as_u64()?.checked_sub(1)? as usize;
            let cam = &summary["models"][0]["cameras"][index];
            if let (Ok(model), Some(params)) = (
                cam["model"]
                    .as_str()
                    .unwrap_or("")
                    .parse::<parallax_geometry::CameraModel>(),
                cam["params"].as_array(),
            ) {
                let terms: Vec<String> = (model.param_names().iter().zip(params))
                    .skip(model.extra_start())
                    .map(|(n, v)| format!("{n} = {:.4}", v.as_f64().unwrap_or(f64::NAN)))
                    .collect();
                if !terms.is_empty() {
                    line += &format!(", {}", terms.join(", "));
                }
            }
            if let Some(r) = rmse(chosen) {
                line += &format!(" (inlier RMSE {r:.4} px");
                match rmse(simplest) {
                    Some(r0) if simplest != chosen => line += &format!("; {simplest} {r0:.4} px)"),
                    _ => line += ")",
                }
            }
            Some(if several {
                format!("camera {}: {line}", c["camera"])
            } else {
                line
            })
        })
        .collect();
    let line = join_cameras(parts, "summary.json")?;
    // The second growth as a fisheye, where it ran.
    let growth = &choice["fisheye_growth"];
    let Some(kept) = growth["kept"].as_str() else {
        return Some(line);
    };
    let other = if kept == "fisheye" {
        "first"
    } else {
        "fisheye"
    };
    let how_far = growth["corner_distortion"].as_f64().map_or(
        "its corners beyond what its first camera unprojects".to_string(),
        |d| format!("{:.0} % from a pinhole at the corners", 100.0 * d),
    );
    let score = |g: &Value| {
        format!(
            "{} images, truncated cost {:.0} px²",
            g["registered"],
            g["truncated_cost_px2"].as_f64().unwrap_or(f64::NAN)
        )
    };
    Some(format!(
        "{line}; grown again as a fisheye ({how_far}): the {kept} growth kept ({} against {})",
        score(&growth[kept]),
        score(&growth[other])
    ))
}

/// `to` relative to the folder `from` when both resolve, else `to` as it is.
fn relative_path(from: &Path, to: &Path) -> PathBuf {
    let (Ok(from), Ok(to)) = (from.canonicalize(), to.canonicalize()) else {
        return to.to_path_buf();
    };
    let a: Vec<Component> = from.components().collect();
    let b: Vec<Component> = to.components().collect();
    let common = a.iter().zip(&b).take_while(|(x, y)| x == y).count();
    let mut p = PathBuf::new();
    for _ in common..a.len() {
        p.push("..");
    }
    for c in &b[common..] {
        p.push(c.as_os_str());
    }
    p
}

/// Writes `model.glb` and `transforms.json` of a model into `out`.
pub fn write_exports(out: &Path, model: &ColmapModel, image_dir: &Path) -> Result<()> {
    let points: Vec<[f32; 3]> = model
        .points
        .iter()
        .map(|p| [p.xyz.x as f32, p.xyz.y as f32, p.xyz.z as f32])
        .collect();
    let colors: Vec<[u8; 3]> = model.points.iter().map(|p| p.rgb).collect();
    let lines = parallax_report::frustum_segments(model);
    let glb = out.join("model.glb");
    parallax_io::gltf::write_glb(
        &glb,
        &parallax_io::gltf::GltfScene {
            points: &points,
            colors: &colors,
            lines: &lines,
            line_color: [1.0, 0.55, 0.0],
            textured: &[],
            edges: &[],
            edge_color: [0.0, 0.0, 0.0],
        },
    )
    .with_context(|| format!("cannot write {}", glb.display()))?;
    for (id, cam) in &model.cameras {
        if parallax_io::nerfstudio::lacks_equivalent(cam) {
            eprintln!(
                "warning: camera {id} ({}) has distortion terms that nerfstudio's transforms.json cannot hold; it holds the others (run `parallax undistort` for a pinhole copy)",
                cam.model
            );
        }
    }
    let rel = relative_path(out, image_dir);
    let t = parallax_io::nerfstudio::transforms_json(model, |name| {
        rel.join(name).to_string_lossy().replace('\\', "/")
    });
    let tj = out.join("transforms.json");
    parallax_io::write_atomic(&tj, serde_json::to_string_pretty(&t)?.as_bytes())
        .with_context(|| format!("cannot write {}", tj.display()))?;
    Ok(())
}

fn thumbnail(path: &Path, max_side: usize) -> Option<Vec<u8>> {
    Some(thumbnail_jpeg(&parallax_io::load_rgb(path).ok()?, max_side))
}

/// The report's thumbnail of a decoded photo: at most `max_side` pixels, JPEG.
pub fn thumbnail_jpeg(img: &parallax_io::RgbImage, max_side: usize) -> Vec<u8> {
    img.thumbnail(max_side).to_jpeg(80)
}

/// The longer side of the report's thumbnails (pixels) for `num_images` rows.
pub fn thumbnail_side(num_images: usize) -> usize {
    if num_images <= 100 {
        320
    } else {
        160
    }
}

/// Builds the report of `out` and writes `out/report.html` atomically.
pub fn write_report(out: &Path, gt_dir: Option<&Path>) -> Result<PathBuf> {
    write_report_with(out, gt_dir, &BTreeMap::new())
}

/// [`write_report`] with thumbnails already made (JPEG by image name, as
/// `reconstruct` makes them while it decodes the photos for the points' colours);
/// the photos of the others are decoded here.
pub fn write_report_with(
    out: &Path,
    gt_dir: Option<&Path>,
    thumbnails: &BTreeMap<String, Vec<u8>>,
) -> Result<PathBuf> {
    let summary_path = out.join("summary.json");
    let model_dir = out.join("sparse").join("0");
    let has_model = model_dir.join("images.txt").is_file();
    if !summary_path.is_file() && !has_model {
        bail!(
            "{}: no model here (no sparse/0/images.txt and no summary.json); run `parallax reconstruct IMAGES -o {}` first",
            out.display(),
            out.display()
        );
    }
    let summary: Value = if summary_path.is_file() {
        let text = std::fs::read_to_string(&summary_path)
            .with_context(|| format!("cannot read {}", summary_path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{}: not valid JSON", summary_path.display()))?
    } else {
        Value::Null
    };
    let model = if has_model {
        Some(parallax_io::colmap::read_text(&model_dir)?)
    } else {
        None
    };
    let gt = match gt_dir {
        Some(d) => Some(parallax_io::strecha::read_dir(d).map_err(anyhow::Error::msg)?),
        None => None,
    };
    let image_dir = summary["image_dir"].as_str().map(PathBuf::from);

    // Rows: every input image (summary's list, else the database's, else the model's),
    // by name.
    let row = |name: &str, width: u32, height: u32| ImageRow {
        name: name.to_string(),
        width,
        height,
        ..Default::default()
    };
    let mut by_name: BTreeMap<String, ImageRow> = BTreeMap::new();
    if let Some(list) = summary["images"].as_array() {
        for im in list {
            let name = im["name"].as_str().unwrap_or_default();
            let (w, h) = (im["width"].as_u64(), im["height"].as_u64());
            by_name.insert(
                name.to_string(),
                row(name, w.unwrap_or(0) as u32, h.unwrap_or(0) as u32),
            );
        }
    }
    let db_path = out.join("database.db");
    let db = if db_path.is_file() {
        Some(Database::open(&db_path)?)
    } else {
        None
    };
    let mut db_names: HashMap<i64, String> = HashMap::new();
    if let Some(db) = &db {
        for (id, name, w, h) in db.images()? {
            if !summary["images"].is_array() {
                by_name
                    .entry(name.clone())
                    .or_insert_with(|| row(&name, w as u32, h as u32));
            }
            db_names.insert(id, name);
        }
    }
    if let Some(m) = &model {
        for im in &m.images {
            let cam = m.cameras.iter().find(|(id, _)| *id == im.camera_id);
            by_name.entry(im.name.clone()).or_insert_with(|| {
                row(
                    &im.name,
                    cam.map_or(0, |c| c.1.width),
                    cam.map_or(0, |c| c.1.height),
                )
            });
        }
    }
    // Files that could not be read at all.
    for s in summary["skipped"].as_array().into_iter().flatten() {
        let name = s["name"].as_str().unwrap_or_default();
        by_name.entry(name.to_string()).or_insert_with(|| ImageRow {
            reason: Some(format!(
                "skipped: {}",
                s["reason"].as_str().unwrap_or("unreadable")
            )),
            ..row(name, 0, 0)
        });
    }
    // Photos in formats that are not decoded (the folder's other files are not
    // photos and are left out).
    for name in summary["not_images"].as_array().into_iter().flatten() {
        let Some(name) = name
            .as_str()
            .filter(|n| crate::db_cmds::is_undecoded_photo(n))
        else {
            continue;
        };
        by_name.entry(name.to_string()).or_insert_with(|| ImageRow {
            reason: Some(format!("not read: {}", crate::db_cmds::UNDECODED_ADVICE)),
            ..row(name, 0, 0)
        });
    }
    let mut rows: Vec<ImageRow> = by_name.into_values().collect();
    let row_of: HashMap<String, usize> = rows
        .iter()
        .enumerate()
        .map(|(k, r)| (r.name.clone(), k))
        .collect();
    let registered: HashSet<&str> = model
        .as_ref()
        .map(|m| m.images.iter().map(|i| i.name.as_str()).collect())
        .unwrap_or_default();
    let reasons: HashMap<String, String> = summary["unregistered"]
        .as_array()
        .map(|v| {
            v.iter()
                .map(|u| {
                    (
                        u["name"].as_str().unwrap_or_default().to_string(),
                        u["reason"].as_str().unwrap_or_default().to_string(),
                    )
                })
                .collect()
        })
        .unwrap_or_default();
    for r in rows.iter_mut() {
        if r.reason.is_some() {
            continue;
        }
        if !registered.contains(r.name.as_str()) {
            r.reason = Some(
                reasons
                    .get(&r.name)
                    .cloned()
                    .unwrap_or_else(|| "not in the primary model".to_string()),
            );
        }
    }
    // Database: features and verified pairs.
    let mut pairs = Vec::new();
    if let Some(db) = &db {
        let counts: HashMap<i64, usize> = db.keypoint_counts()?.into_iter().collect();
        for (id, name) in &db_names {
            if let Some(&k) = row_of.get(name) {
                rows[k].features = counts.get(id).copied();
            }
        }
        for (a, b, config, inliers) in db.two_view_summaries()? {
            if config == "unrelated" || inliers == 0 {
                continue;
            }
            let (Some(na), Some(nb)) = (db_names.get(&a), db_names.get(&b)) else {
                continue;
            };
            let (Some(&ra), Some(&rb)) = (row_of.get(na), row_of.get(nb)) else {
                continue;
            };
            pairs.push((ra.min(rb), ra.max(rb), inliers));
            for (r, other) in [(ra, nb), (rb, na)] {
                rows[r].verified_pairs += 1;
                if rows[r].best_pair.as_ref().is_none_or(|b| inliers > b.1) {
                    rows[r].best_pair = Some((other.clone(), inliers));
                }
            }
        }
        pairs.sort();
    }
    // Thumbnails, in parallel.
    if let Some(dir) = &image_dir {
        let side = thumbnail_side(rows.len());
        let thumbs: Vec<Option<Vec<u8>>> = rows
            .par_iter()
            .map(|r| match thumbnails.get(&r.name) {
                Some(t) => Some(t.clone()),
                None => thumbnail(&dir.join(&r.name), side),
            })
            .collect();
        for (r, t) in rows.iter_mut().zip(thumbs) {
            r.thumbnail_jpeg = t;
        }
    }
    // Notes: why there is no model, or no point.
    let mut notes = Vec::new();
    match &model {
        None => notes.push(format!(
            "No model: {}",
            summary["no_model_reason"]
                .as_str()
                .unwrap_or("no image pair had enough verified inliers and parallax to start from")
        )),
        Some(m) if m.points.is_empty() => notes.push(
            "The model has no 3D points: every triangulated point was removed by the reprojection-error and triangulation-angle filters (too little parallax or too few consistent matches).".to_string(),
        ),
        _ => {}
    }
    if let Some(n) = summary["models"]
        .as_array()
        .map(|v| v.len())
        .filter(|&n| n > 1)
    {
        notes.push(format!(
            "The images form {n} separate models; this report shows the primary one (sparse/0), the others are in sparse/1…"
        ));
    }
    // The run.
    let mut run = Vec::new();
    let s = |k: &str| -> Option<String> {
        match &summary[k] {
            Value::Null => None,
            Value::String(s) => Some(s.clone()),
            v => Some(v.to_string()),
        }
    };
    for (label, key) in [
        ("command line", "command_line"),
        ("version", "version"),
        ("images", "image_dir"),
        ("seed", "seed"),
        ("threads", "threads"),
        ("intrinsics", "intrinsics"),
    ] {
        if let Some(v) = s(key) {
            run.push((label.to_string(), v));
        }
    }
    if let Some(line) = video_line(&summary["video_tracking"]) {
        run.push(("video tracking".to_string(), line));
    }
    if let Some(line) = keypoint_noise_line(&summary["models"][0]["keypoint_noise"]) {
        run.push(("keypoint noise".to_string(), line));
    }
    if let Some(line) = focal_start_line(&summary) {
        run.push(("focal start".to_string(), line));
    }
    if let Some(line) = camera_model_line(&summary) {
        run.push(("camera model".to_string(), line));
    }
    if let Some(line) = focal_line(&summary["models"][0]) {
        run.push(("focal length".to_string(), line));
    }
    let mut stage_times = Vec::new();
    if let Some(t) = summary["time_s"].as_object() {
        for k in ["features", "matching", "mapping", "export", "total"] {
            if let Some(v) = t.get(k).and_then(|v| v.as_f64()) {
                stage_times.push((k.to_string(), v));
            }
        }
    }
    let title = format!(
        "Parallax report — {}",
        image_dir
            .as_ref()
            .map(|d| {
                // The last two folder names: `fountain-P11/images` says more than `images`.
                let parts: Vec<String> = d
                    .components()
                    .filter_map(|c| match c {
                        Component::Normal(n) => Some(n.to_string_lossy().to_string()),
                        _ => None,
                    })
                    .collect();
                parts[parts.len().saturating_sub(2)..].join("/")
            })
            .unwrap_or_else(|| out.display().to_string())
    );
    let html = parallax_report::render_html(&ReportInput {
        title,
        model: model.as_ref(),
        notes,
        images: rows,
        pairs,
        run,
        stage_times,
        ground_truth: gt.as_deref(),
        max_viewer_points: MAX_VIEWER_POINTS,
    });
    let path = out.join("report.html");
    parallax_io::write_atomic(&path, html.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))?;
    if let (Some(m), Some(dir)) = (&model, &image_dir) {
        write_exports(out, m, dir)?;
    }
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// The focal line gives both uncertainties where the summary has them, says
    /// where smooth errors leave the focal unbounded, and reads older summaries.
    #[test]
    fn focal_line_gives_the_formal_and_the_systematic_uncertainty() {
        let model = |c: Value| json!({"cameras": [c]});
        let line = focal_line(&model(json!({
            "model": "SIMPLE_PINHOLE", "params": [2758.0, 1536.0, 1024.0],
            "focal_relative_uncertainty": 3e-5, "focal_systematic_uncertainty": 1e-4,
            "focal_determined": true
        })))
        .unwrap();
        assert!(
            line.contains("uncertainty 0.010 % under smooth per-image errors, 0.003 % formally"),
            "{line}"
        );
        let line = focal_line(&model(json!({
            "model": "SIMPLE_PINHOLE", "params": [690.0, 381.7, 251.2],
            "focal_relative_uncertainty": 2.4e-4, "focal_systematic_uncertainty": 1.1e-3,
            "focal_determined": true, "principal_point_px": [381.7, 251.2],
            "principal_point_uncertainty_px": [0.22, 0.20],
            "principal_point_systematic_uncertainty_px": [1.08, 1.05],
            "principal_point_determined": true
        })))
        .unwrap();
        assert!(
            line.contains(
                "cx ±0.22 px (±1.10 px under smooth per-image errors), cy ±0.20 px (±1.07 px"
            ),
            "{line}"
        );
        let line = focal_line(&model(json!({
            "model": "SIMPLE_PINHOLE", "params": [1936.0, 519.0, 382.0],
            "focal_relative_uncertainty": 0.031, "focal_systematic_uncertainty": null,
            "focal_determined": false
        })))
        .unwrap();
        assert!(
            line.contains("NOT determined by these views (formal uncertainty 3.1 %, unbounded under smooth per-image errors)"),
            "{line}"
        );
        let line = focal_line(&model(json!({
            "model": "SIMPLE_PINHOLE", "params": [700.0, 320.0, 240.0],
            "focal_relative_uncertainty": 0.02, "focal_determined": false
        })))
        .unwrap();
        assert!(line.contains("(formal uncertainty 2.0 %)"), "{line}");
    }
}
