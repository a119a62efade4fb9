//! The report of a reconstruction: one self-contained HTML file (no network, no
//! server) with a WebGL viewer of the points and cameras, SVG plots, the table of
//! every input image with why it did or did not register, the run's settings and
//! timings, and — given ground truth — the accuracy table and a plan view.
//!
//! Everything here is pure: the caller gathers the inputs (model, database counts,
//! thumbnails, summary) and writes the returned text.

pub mod accuracy;
pub mod svg;

use nalgebra::Vector3;
use parallax_geometry::Camera;
use parallax_io::colmap::ColmapModel;
use parallax_io::strecha::GroundTruthCamera;
use serde_json::json;
use std::collections::HashMap;
use std::fmt::Write as _;
use svg::esc;

/// One input image as the table shows it.
#[derive(Clone, Debug, Default)]
pub struct ImageRow {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// Why the image is not in the primary model (None when it is).
    pub reason: Option<String>,
    pub features: Option<usize>,
    /// Pairs with verified geometry (any configuration but unrelated).
    pub verified_pairs: usize,
    /// The pair with the most verified inliers: (other image, inliers).
    pub best_pair: Option<(String, usize)>,
    pub thumbnail_jpeg: Option<Vec<u8>>,
}

/// What the report shows; see [`render_html`].
pub struct ReportInput<'a> {
    pub title: String,
    /// The primary model, if the run produced one.
    pub model: Option<&'a ColmapModel>,
    /// Said above the viewer, e.g. why there is no model or no point.
    pub notes: Vec<String>,
    pub images: Vec<ImageRow>,
    /// Verified pairs as (row, row, inliers).
    pub pairs: Vec<(usize, usize, usize)>,
    /// The run: (label, value) rows, e.g. command line, version, seed, threads.
    pub run: Vec<(String, String)>,
    /// Seconds per stage, in pipeline order.
    pub stage_times: Vec<(String, f64)>,
    pub ground_truth: Option<&'a [GroundTruthCamera]>,
    /// Points beyond this are subsampled (evenly, deterministically) in the viewer.
    pub max_viewer_points: usize,
}

/// Per-image observation count and mean reprojection error of a model.
#[derive(Clone, Copy, Debug, Default)]
pub struct ImageStatistics {
    pub observations: usize,
    pub mean_reprojection_error_px: f64,
}

/// Reprojection errors of every observation, and per-image statistics by name.
pub fn model_statistics(model: &ColmapModel) -> (Vec<f64>, HashMap<String, ImageStatistics>) {
    let point_index: HashMap<u64, usize> = model
        .points
        .iter()
        .enumerate()
        .map(|(k, p)| (p.id, k))
        .collect();
    let cams: HashMap<u32, &Camera> = model.cameras.iter().map(|(id, c)| (*id, c)).collect();
    let mut all = Vec::new();
    let mut per = HashMap::new();
    for im in &model.images {
        let Some(cam) = cams.get(&im.camera_id) else {
            continue;
        };
        let mut s = 0.0;
        let mut n = 0;
        for (xy, pid) in &im.points2d {
            let Some(k) = pid.and_then(|id| point_index.get(&id)) else {
                continue;
            };
            let pc = im.cam_from_world.transform_point(&model.points[*k].xyz);
            if let Some(p) = cam.project(&pc) {
                let e = (p - xy).norm();
                s += e;
                n += 1;
                all.push(e);
            }
        }
        per.insert(
            im.name.clone(),
            ImageStatistics {
                observations: n,
                mean_reprojection_error_px: if n > 0 { s / n as f64 } else { 0.0 },
            },
        );
    }
    (all, per)
}

/// The median (mean of the middle two for an even count; NaN when empty).
pub(crate) fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The coordinate-wise median of points: a centre that outliers do not drag.
fn median_point(points: impl Iterator<Item = Vector3<f64>>) -> Vector3<f64> {
    let (mut xs, mut ys, mut zs) = (Vec::new(), Vec::new(), Vec::new());
    for p in points {
        xs.push(p.x);
        ys.push(p.y);
        zs.push(p.z);
    }
    Vector3::new(median(&mut xs), median(&mut ys), median(&mut zs))
}

/// Depth of the drawn camera frusta: a small fraction of the typical camera–scene
/// distance, so they are visible without hiding the points.
pub fn frustum_depth(model: &ColmapModel) -> f64 {
    let centres: Vec<Vector3<f64>> = model
        .images
        .iter()
        .map(|i| i.cam_from_world.center())
        .collect();
    if centres.is_empty() {
        return 1.0;
    }
    if !model.points.is_empty() {
        let m = median_point(model.points.iter().map(|p| p.xyz));
        let mut d: Vec<f64> = centres.iter().map(|c| (c - m).norm()).collect();
        let d = median(&mut d);
        if d > 0.0 && d.is_finite() {
            return 0.08 * d;
        }
    }
    let mean = centres.iter().sum::<Vector3<f64>>() / centres.len() as f64;
    let mut d: Vec<f64> = centres.iter().map(|c| (c - mean).norm()).collect();
    let d = median(&mut d);
    if d > 0.0 && d.is_finite() {
        0.2 * d
    } else {
        1.0
    }
}

/// The six points of a camera's drawn frustum in the world: the centre, the image
/// corners (top-left, top-right, bottom-right, bottom-left) at `depth`, and the tip
/// of an "up" marker above the top edge.
pub fn frustum_points(
    camera: &Camera,
    pose: &parallax_geometry::Rigid3,
    depth: f64,
) -> [Vector3<f64>; 6] {
    let (w, h) = (camera.width as f64, camera.height as f64);
    let (fx, fy) = (camera.fx(), camera.fy());
    let pp = camera.principal_point();
    let world_from_cam = pose.inverse();
    let at = |u: f64, v: f64| {
        world_from_cam.transform_point(&Vector3::new(
            (u - pp.x) / fx * depth,
            (v - pp.y) / fy * depth,
            depth,
        ))
    };
    [
        pose.center(),
        at(0.0, 0.0),
        at(w, 0.0),
        at(w, h),
        at(0.0, h),
        at(w / 2.0, -0.25 * h),
    ]
}

/// Frusta of all images of a model as line segments (for the glTF export).
pub fn frustum_segments(model: &ColmapModel) -> Vec<[[f32; 3]; 2]> {
    let depth = frustum_depth(model);
    let cams: HashMap<u32, &Camera> = model.cameras.iter().map(|(id, c)| (*id, c)).collect();
    let f32s = |v: &Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    let mut out = Vec::new();
    for im in &model.images {
        let Some(cam) = cams.get(&im.camera_id) else {
            continue;
        };
        let f = frustum_points(cam, &im.cam_from_world, depth);
        for (a, b) in [
            (0, 1),
            (0, 2),
            (0, 3),
            (0, 4),
            (1, 2),
            (2, 3),
            (3, 4),
            (4, 1),
            (1, 5),
            (2, 5),
        ] {
            out.push([f32s(&f[a]), f32s(&f[b])]);
        }
    }
    out
}

/// Indices of at most `max` of `n` items, evenly spread and deterministic.
pub fn subsample(n: usize, max: usize) -> Vec<usize> {
    if n <= max {
        return (0..n).collect();
    }
    (0..max).map(|k| k * n / max).collect()
}

fn base64(bytes: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let v = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        for k in 0..4 {
            if k <= c.len() {
                s.push(T[(v >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// The viewer's data: points relative to a centre (f32 keeps precision there),
/// colours, cameras with frusta, the up direction and the scene radius.
fn viewer_data(
    input: &ReportInput,
    stats: &HashMap<String, ImageStatistics>,
) -> (serde_json::Value, usize) {
    let Some(model) = input.model else {
        return (
            json!({"points": "", "colors": "", "centre": [0, 0, 0], "up": [0, -1, 0], "radius": 1.0, "cameras": []}),
            0,
        );
    };
    let keep = subsample(model.points.len(), input.max_viewer_points);
    let centres: Vec<Vector3<f64>> = model
        .images
        .iter()
        .map(|i| i.cam_from_world.center())
        .collect();
    let centre = if keep.is_empty() {
        centres.iter().sum::<Vector3<f64>>() / centres.len().max(1) as f64
    } else {
        median_point(keep.iter().map(|&k| model.points[k].xyz))
    };
    // Radius: what holds most points and all cameras.
    let mut d: Vec<f64> = keep
        .iter()
        .map(|&k| (model.points[k].xyz - centre).norm())
        .collect();
    d.sort_by(|a, b| a.total_cmp(b));
    let mut radius = d.get(d.len() * 9 / 10).copied().unwrap_or(0.0);
    for c in &centres {
        radius = radius.max((c - centre).norm());
    }
    if !(radius > 0.0 && radius.is_finite()) {
        radius = 1.0;
    }
    let mut pos = Vec::with_capacity(keep.len() * 12);
    let mut col = Vec::with_capacity(keep.len() * 3);
    for &k in &keep {
        let p = model.points[k].xyz - centre;
        for v in [p.x, p.y, p.z] {
            pos.extend((v as f32).to_le_bytes());
        }
        col.extend(model.points[k].rgb);
    }
    // Up: the mean of the cameras' image-up directions (−y of the camera).
    let mut up = Vector3::zeros();
    for im in &model.images {
        up += im.cam_from_world.rotation.inverse() * Vector3::new(0.0, -1.0, 0.0);
    }
    if up.norm() < 1e-9 {
        up = Vector3::new(0.0, -1.0, 0.0);
    }
    let depth = frustum_depth(model);
    let cams: HashMap<u32, &Camera> = model.cameras.iter().map(|(id, c)| (*id, c)).collect();
    let row_of: HashMap<&str, usize> = input
        .images
        .iter()
        .enumerate()
        .map(|(k, r)| (r.name.as_str(), k))
        .collect();
    let cameras: Vec<serde_json::Value> = model
        .images
        .iter()
        .filter_map(|im| {
            let cam = cams.get(&im.camera_id)?;
            let f = frustum_points(cam, &im.cam_from_world, depth);
            let q = im.cam_from_world.rotation.quaternion();
            let st = stats.get(&im.name).copied().unwrap_or_default();
            let params: Vec<String> = cam.params().iter().map(|p| format!("{p:.6}")).collect();
            Some(json!({
                "name": im.name,
                "row": row_of.get(im.name.as_str()),
                "centre": [f[0].x, f[0].y, f[0].z],
                "frustum": f.iter().map(|p| [p.x, p.y, p.z]).collect::<Vec<_>>(),
                "q": [q.w, q.i, q.j, q.k],
                "t": [im.cam_from_world.translation.x, im.cam_from_world.translation.y, im.cam_from_world.translation.z],
                "camera": format!("{} {}x{} {}", cam.model.name(), cam.width, cam.height, params.join(", ")),
                "observations": st.observations,
                "error": st.mean_reprojection_error_px,
            }))
        })
        .collect();
    (
        json!({
            "points": base64(&pos),
            "colors": base64(&col),
            "centre": [centre.x, centre.y, centre.z],
            "up": [up.x, up.y, up.z],
            "radius": radius,
            "cameras": cameras,
        }),
        keep.len(),
    )
}

fn fmt_opt<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or("–".to_string(), |v| v.to_string())
}

/// The whole report as one HTML document.
pub fn render_html(input: &ReportInput) -> String {
    let (errors, stats) = input.model.map(model_statistics).unwrap_or_default();
    let (data, shown) = viewer_data(input, &stats);
    let model = input.model;
    let n_points = model.map_or(0, |m| m.points.len());
    let mut h = String::new();
    let _ = write!(
        h,
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{t}</title><style>{css}</style></head><body><header><h1>{t}</h1><p>{sub}</p></header><main>",
        t = esc(&input.title),
        css = include_str!("../assets/report.css"),
        sub = esc(&format!(
            "{} of {} images registered · {} points · generated by parallax {}",
            model.map_or(0, |m| m.images.len()),
            input.images.len(),
            n_points,
            env!("CARGO_PKG_VERSION")
        )),
    );
    // Viewer.
    h.push_str("<section><h2>3D view</h2>");
    for n in &input.notes {
        let _ = write!(h, "<p class=\"note\">{}</p>", esc(n));
    }
    if n_points > shown {
        let _ = write!(
            h,
            "<p>Showing {shown} of {n_points} points (evenly subsampled for the viewer; all are in the model files).</p>"
        );
    } else {
        let _ = write!(h, "<p>{n_points} points, {} cameras. Drag to orbit, shift-drag or right-drag to pan, wheel to zoom, click a camera.</p>", model.map_or(0, |m| m.images.len()));
    }
    h.push_str("<div class=\"viewer-wrap\"><canvas id=\"viewer\"></canvas><div id=\"camera-info\"></div></div></section>");

    // Summary and run.
    h.push_str("<section><h2>Run</h2><table class=\"kv\">");
    for (k, v) in &input.run {
        let _ = write!(h, "<tr><th>{}</th><td>{}</td></tr>", esc(k), esc(v));
    }
    if let Some(m) = model {
        let obs: usize = m.points.iter().map(|p| p.track.len()).sum();
        let mean_err = if errors.is_empty() {
            0.0
        } else {
            errors.iter().sum::<f64>() / errors.len() as f64
        };
        for (k, v) in [
            (
                "registered images",
                format!("{} of {}", m.images.len(), input.images.len()),
            ),
            ("points", m.points.len().to_string()),
            ("observations", obs.to_string()),
            (
                "mean track length",
                format!("{:.2}", obs as f64 / m.points.len().max(1) as f64),
            ),
            ("mean reprojection error", format!("{mean_err:.3} px")),
        ] {
            let _ = write!(h, "<tr><th>{k}</th><td>{}</td></tr>", esc(&v));
        }
        for (id, c) in &m.cameras {
            let params: Vec<String> = c.params().iter().map(|p| format!("{p:.4}")).collect();
            let _ = write!(
                h,
                "<tr><th>camera {id}</th><td>{} {}x{}: {}</td></tr>",
                c.model.name(),
                c.width,
                c.height,
                esc(&params.join(", "))
            );
        }
    }
    if !input.stage_times.is_empty() {
        let s: Vec<String> = input
            .stage_times
            .iter()
            .map(|(k, t)| format!("{k} {t:.2} s"))
            .collect();
        let _ = write!(
            h,
            "<tr><th>time per stage</th><td>{}</td></tr>",
            esc(&s.join(" · "))
        );
    }
    h.push_str("</table></section>");

    // Accuracy.
    if let (Some(m), Some(gt)) = (model, input.ground_truth) {
        h.push_str("<section><h2>Accuracy against ground truth</h2>");
        match accuracy::evaluate(m, gt) {
            None => h.push_str("<p class=\"note\">Fewer than 3 registered images have ground truth: no alignment possible.</p>"),
            Some(acc) => {
                let _ = write!(
                    h,
                    "<p>Similarity alignment of the camera centres (least median of squares, then least squares on the inliers), scale {:.6}. Centre error mean {:.4}, median {:.4}, max {:.4} (ground-truth units); mean rotation error {:.4}°.{}</p>",
                    acc.alignment.scale,
                    acc.mean_centre_error,
                    acc.median_centre_error,
                    acc.max_centre_error,
                    acc.mean_rotation_error_deg,
                    if acc.missing.is_empty() { String::new() } else { format!(" Not registered: {}.", esc(&acc.missing.join(", "))) }
                );
                h.push_str("<div class=\"plots\"><table class=\"data\" id=\"accuracy-table\" style=\"width:auto\"><tr><th>image</th><th>centre error</th><th>rotation error (°)</th><th>used in the fit</th></tr>");
                for a in &acc.images {
                    let _ = write!(
                        h,
                        "<tr><td class=\"name\">{}</td><td>{:.5}</td><td>{:.4}</td><td>{}</td></tr>",
                        esc(&a.name),
                        a.centre_error,
                        a.rotation_error_deg,
                        if a.inlier { "yes" } else { "no" }
                    );
                }
                h.push_str("</table>");
                let tru: Vec<Vector3<f64>> = acc.images.iter().map(|a| a.true_centre).collect();
                let (mean, axes) = accuracy::plan_axes(&tru);
                let proj = |p: &Vector3<f64>| [(p - mean).dot(&axes[0]), (p - mean).dot(&axes[1])];
                // Errors are tiny next to the camera spread: magnify them to a visible
                // length (a power of ten) and say so.
                let spread = tru.iter().map(|p| (p - mean).norm()).fold(0.0, f64::max);
                let want = 0.06 * spread / acc.mean_centre_error.max(1e-300);
                let mut k: f64 = 1.0;
                for step in [2.0, 2.5, 2.0].iter().cycle().take(18) {
                    if k * step > want {
                        break;
                    }
                    k *= step;
                }
                let items: Vec<(String, [f64; 2], [f64; 2])> = acc
                    .images
                    .iter()
                    .map(|a| {
                        let shown = a.true_centre + (a.estimated_centre - a.true_centre) * k;
                        (a.name.clone(), proj(&shown), proj(&a.true_centre))
                    })
                    .collect();
                let title = if k > 1.0 {
                    format!("Plan view of camera centres, errors ×{k}")
                } else {
                    "Plan view of camera centres".to_string()
                };
                h.push_str(&svg::plan_view(&title, &items));
                h.push_str("</div>");
            }
        }
        h.push_str("</section>");
    }

    // Image table.
    let _ = write!(h, "<section><h2>Images ({})</h2><table class=\"data\" id=\"image-table\"><thead><tr><th>image</th><th></th><th>size</th><th>status</th><th>features</th><th>verified pairs</th><th>best pair (inliers)</th><th>observations</th><th>mean reprojection error (px)</th></tr></thead><tbody>", input.images.len());
    let cam_index: HashMap<&str, usize> = model
        .map(|m| {
            m.images
                .iter()
                .enumerate()
                .map(|(k, im)| (im.name.as_str(), k))
                .collect()
        })
        .unwrap_or_default();
    for (k, r) in input.images.iter().enumerate() {
        let st = stats.get(&r.name);
        let registered = r.reason.is_none() && st.is_some();
        let cam_attr = cam_index
            .get(r.name.as_str())
            .map_or(String::new(), |c| format!(" data-camera=\"{c}\""));
        let thumb = r.thumbnail_jpeg.as_ref().map_or(String::new(), |j| {
            format!(
                "<img alt=\"\" loading=\"lazy\" src=\"data:image/jpeg;base64,{}\">",
                base64(j)
            )
        });
        let _ = write!(
            h,
            "<tr id=\"img-{k}\" class=\"{}\"{cam_attr}><td class=\"name\">{}</td><td>{thumb}</td><td>{}x{}</td><td class=\"why\">{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            if registered { "reg" } else { "unreg" },
            esc(&r.name),
            r.width,
            r.height,
            if registered { "registered".to_string() } else { esc(&format!("not registered: {}", r.reason.as_deref().unwrap_or("not in the model"))) },
            fmt_opt(r.features),
            r.verified_pairs,
            r.best_pair.as_ref().map_or("–".to_string(), |(n, c)| format!("{} ({c})", esc(n))),
            st.map_or("–".to_string(), |s| s.observations.to_string()),
            st.map_or("–".to_string(), |s| format!("{:.3}", s.mean_reprojection_error_px)),
        );
    }
    h.push_str("</tbody></table></section>");

    // Plots.
    h.push_str("<section><h2>Plots</h2><div class=\"plots\">");
    if let Some(m) = model {
        let mut sorted = errors.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let p99 = sorted.get(sorted.len() * 99 / 100).copied().unwrap_or(1.0);
        let max = if p99 > 0.0 {
            (p99 * 1.1 * 10.0).ceil() / 10.0
        } else {
            1.0
        };
        h.push_str(&svg::histogram(
            "Reprojection error",
            "pixels",
            &errors,
            max,
            40,
        ));
        let tl: Vec<f64> = m.points.iter().map(|p| p.track.len() as f64).collect();
        let tmax = tl.iter().copied().fold(2.0, f64::max).min(60.0);
        let bins = (tmax as usize).max(2);
        let shifted: Vec<f64> = tl.iter().map(|t| t - 0.5).collect();
        h.push_str(&svg::histogram(
            "Track length",
            "images per point",
            &shifted,
            bins as f64,
            bins,
        ));
        let obs: Vec<(String, f64)> = input
            .images
            .iter()
            .map(|r| {
                (
                    r.name.clone(),
                    stats.get(&r.name).map_or(0.0, |s| s.observations as f64),
                )
            })
            .collect();
        h.push_str(&svg::bars("Observations per image", "observations", &obs));
    }
    let names: Vec<String> = input.images.iter().map(|r| r.name.clone()).collect();
    h.push_str(&svg::pair_matrix(
        "View graph: verified pairs",
        &names,
        &input.pairs,
    ));
    h.push_str("</div></section>");

    let _ = writeln!(
        h,
        "</main><footer>Parallax report · self-contained (no network access needed) · {} points in the viewer</footer><script type=\"application/json\" id=\"parallax-data\">{}</script><script>{}</script></body></html>",
        shown,
        data.to_string().replace("</", "<\\/"),
        include_str!("../assets/viewer.js")
    );
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn subsample_is_even_and_bounded() {
        assert_eq!(subsample(5, 10), vec![0, 1, 2, 3, 4]);
        let s = subsample(1000, 10);
        assert_eq!(s.len(), 10);
        assert_eq!(s[1], 100);
    }

    #[test]
    fn report_without_model_says_why() {
        let input = ReportInput {
            title: "t".into(),
            model: None,
            notes: vec!["no model: no pair had enough inliers".into()],
            images: vec![ImageRow {
                name: "a<b>.jpg".into(),
                reason: Some("no verified pair".into()),
                ..Default::default()
            }],
            pairs: vec![],
            run: vec![("seed".into(), "0".into())],
            stage_times: vec![],
            ground_truth: None,
            max_viewer_points: 10,
        };
        let h = render_html(&input);
        assert!(h.contains("no model: no pair had enough inliers"));
        assert!(h.contains("a&lt;b&gt;.jpg") && h.contains("not registered: no verified pair"));
        // No external resources.
        assert!(!h.contains("src=\"http") && !h.contains("href=\"http"));
    }
}
