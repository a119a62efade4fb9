//! `parallax planes OUT [-o DIR]`: the planes of a reconstruction as a textured
//! model — VRML97 (`planes.wrl`, textures beside it), glTF (`planes.glb`, textures
//! embedded) and `planes.json` — as the seeds' system builds its VRML models
//! (Fitzgibbon & Zisserman 1998, §7): planes by sequential RANSAC over the 3D
//! points, each bounded by the outline of its connected patch and textured from
//! the photos that see it best, rectified onto the plane. Each plane's texture is
//! checked against the other photos that see it (photo-consistency, NCC).

use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::{Matrix3, Vector3};
use parallax_features::lines::{detect_line_segments, LineOptions, LineSegment};
use parallax_geometry::Camera;
use parallax_io::gltf::{GltfScene, TexturedMesh};
use parallax_io::vrml::{VrmlFace, VrmlScene, VrmlViewpoint};
use parallax_sfm::lines::{reconstruct_lines, Line3D, LineMatchingOptions, LineView};
use parallax_sfm::planes::{
    default_plane_distance, extract_planes, photo_consistency, rank_texture_views, rectify_texture,
    views_of_region, Photo, PlaneExtractionOptions, PlaneView, SourceVisibility,
};
use rayon::prelude::*;
use serde_json::json;
use std::collections::{BTreeSet, HashMap};
use std::path::PathBuf;

#[derive(Args)]
pub struct PlanesArgs {
    /// Output folder of `parallax reconstruct` (its sparse/N model and summary.json).
    pub reconstruction: PathBuf,
    /// Folder to write planes.wrl, planes.glb, planes.json and textures/ into
    /// (default: RECONSTRUCTION/planes).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Which model of the reconstruction (sparse/N).
    #[arg(long, default_value_t = 0)]
    pub model: usize,
    /// Folder of the original photos (default: the one summary.json names).
    #[arg(long)]
    pub image_dir: Option<PathBuf>,
    /// Largest distance of a point from its plane, in the model's units (default:
    /// 0.5 % of the median distance from a point to its nearest camera).
    #[arg(long)]
    pub distance: Option<f64>,
    /// Most planes.
    #[arg(long, default_value_t = 16)]
    pub max_planes: usize,
    /// Fewest points of a plane (default: 2 % of the model's points, at least 30).
    #[arg(long)]
    pub min_points: Option<usize>,
    /// Longest side of a plane's texture, in texels.
    #[arg(long, default_value_t = 2048)]
    pub max_texture_size: usize,
    /// JPEG quality of the textures.
    #[arg(long, default_value_t = 90)]
    pub jpeg_quality: u8,
    /// Seed of the RANSAC plane searches.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Also 3D lines: line segments detected in the photos (LSD), matched across
    /// views through the cameras and confirmed in a third, triangulated; into the
    /// model files and lines.json.
    #[arg(long)]
    pub lines: bool,
    /// Most line segments per photo, the longest kept (with --lines).
    #[arg(long, default_value_t = 2000)]
    pub max_line_segments: usize,
}

/// Views each photo's segments are matched with and confirmed in (those sharing
/// the most points with it).
const LINE_NEIGHBOURS: usize = 6;

/// A textured plane's mesh, as both model files take it.
struct PlaneMesh {
    name: String,
    vertices: Vec<[f64; 3]>,
    /// Texture coordinates in glTF's convention (`t` down from the top row).
    texcoords: Vec<[f64; 2]>,
    triangles: Vec<[u32; 3]>,
    jpeg: Vec<u8>,
    /// The texture's file, relative to the model files.
    texture_file: String,
}

/// At most this many photos texture one plane (the best first, the others fill in).
const MAX_TEXTURE_VIEWS: usize = 8;
/// At most this many photos check one plane's texture.
const MAX_CHECK_VIEWS: usize = 4;

pub fn run(a: PlanesArgs) -> Result<()> {
    if let Some(d) = a.distance {
        if !(d > 0.0 && d.is_finite()) {
            bail!("--distance {d}: must be a positive distance in the model's units");
        }
    }
    if !(16..=16384).contains(&a.max_texture_size) {
        bail!(
            "--max-texture-size {}: must be 16 to 16384 texels",
            a.max_texture_size
        );
    }
    if !(1..=100).contains(&a.jpeg_quality) {
        bail!("--jpeg-quality {}: must be 1 to 100", a.jpeg_quality);
    }
    let t0 = std::time::Instant::now();
    let (model_dir, model, image_dir) = crate::undistort_cmd::read_reconstruction(
        &a.reconstruction,
        a.model,
        a.image_dir.as_deref(),
    )?;
    let out = a
        .output
        .clone()
        .unwrap_or_else(|| a.reconstruction.join("planes"));
    let points: Vec<Vector3<f64>> = model.points.iter().map(|p| p.xyz).collect();
    if points.len() < 3 {
        bail!(
            "{}: {} points; planes need a model with points",
            model_dir.display(),
            points.len()
        );
    }
    let centres: Vec<Vector3<f64>> = model
        .images
        .iter()
        .map(|im| im.cam_from_world.center())
        .collect();
    let (distance, distance_source) = match a.distance {
        Some(d) => (d, "given (--distance)"),
        None => (
            default_plane_distance(&points, &centres)
                .context("no camera or point to scale the inlier distance by")?,
            "0.5 % of the median distance from a point to its nearest camera",
        ),
    };
    let mut opt = PlaneExtractionOptions::new(distance, points.len());
    opt.max_planes = a.max_planes;
    opt.seed = a.seed;
    // Up is the cameras' mean up axis (their -y) in the model's frame.
    let up: Vector3<f64> = model
        .images
        .iter()
        .map(|im| {
            -(im.cam_from_world
                .inverse()
                .rotation_matrix()
                .column(1)
                .into_owned())
        })
        .sum();
    opt.up = (up.norm() > 0.0).then_some(up);
    if let Some(m) = a.min_points {
        opt.min_points = m;
    }
    let ex = extract_planes(&points, &centres, &opt);

    // The views and, per plane, how many of its points each one observed.
    let cameras: HashMap<u32, &Camera> = model.cameras.iter().map(|(id, c)| (*id, c)).collect();
    let mut views = Vec::with_capacity(model.images.len());
    for im in &model.images {
        let camera = cameras.get(&im.camera_id).with_context(|| {
            format!(
                "{}: image {} names camera {}, which cameras.txt lacks",
                model_dir.display(),
                im.name,
                im.camera_id
            )
        })?;
        views.push(PlaneView {
            camera,
            cam_from_world: &im.cam_from_world,
        });
    }
    // Each point's views (indices into the model's images), sorted.
    let index_of: HashMap<u32, usize> = model
        .images
        .iter()
        .enumerate()
        .map(|(k, im)| (im.id, k))
        .collect();
    let point_views: Vec<Vec<usize>> = model
        .points
        .iter()
        .map(|p| {
            let seen: BTreeSet<usize> = p
                .track
                .iter()
                .filter_map(|(img, _)| index_of.get(img).copied())
                .collect();
            seen.into_iter().collect()
        })
        .collect();
    struct Plan {
        sources: Vec<(usize, f64)>,
        checks: Vec<usize>,
    }
    let plans: Vec<Plan> = ex
        .regions
        .iter()
        .map(|r| {
            let mut observed = vec![0usize; views.len()];
            for &i in &r.points {
                for &k in &point_views[i] {
                    observed[k] += 1;
                }
            }
            let seen = views_of_region(r, &views, &observed);
            let ranked = rank_texture_views(&seen, MAX_TEXTURE_VIEWS);
            let mut checks: Vec<_> = seen.iter().filter(|s| s.coverage >= 0.5).collect();
            checks.sort_by(|x, y| y.observed.total_cmp(&x.observed).then(x.view.cmp(&y.view)));
            Plan {
                sources: ranked.iter().map(|s| (s.view, s.pixels_per_unit)).collect(),
                checks: checks
                    .iter()
                    .take(MAX_CHECK_VIEWS)
                    .map(|s| s.view)
                    .collect(),
            }
        })
        .collect();
    // The photos, decoded as the planes need them and kept while they fit in
    // PHOTO_CACHE_BYTES (a plane's own photos always stay while it is made).
    let mut cache: HashMap<usize, parallax_io::RgbImage> = HashMap::new();
    std::fs::create_dir_all(out.join("textures"))
        .with_context(|| format!("cannot create {}", out.join("textures").display()))?;
    let mut faces_json = Vec::new();
    let mut meshes: Vec<PlaneMesh> = Vec::new();
    let mut consistency_all = Vec::new();
    let pb = crate::db_cmds::bar(ex.regions.len() as u64, "textures");
    for (i, (r, plan)) in ex.regions.iter().zip(&plans).enumerate() {
        pb.inc(1);
        let need: BTreeSet<usize> = plan
            .sources
            .iter()
            .map(|s| s.0)
            .chain(plan.checks.iter().copied())
            .collect();
        load_photos(&mut cache, &need, &model, &views, &image_dir)?;
        let photo = |k: usize| {
            let p = &cache[&k];
            Photo {
                width: p.width,
                height: p.height,
                data: &p.data,
            }
        };
        let name = format!("plane_{i:03}");
        let corners = r.outline_3d();
        let mut entry = json!({
            "id": i,
            "normal": [r.plane.normal.x, r.plane.normal.y, r.plane.normal.z],
            "offset": r.plane.offset,
            "num_points": r.points.len(),
            "rms_distance": r.plane.rms,
            "area": r.area,
            "convex_outline": corners.iter().map(|c| [c.x, c.y, c.z]).collect::<Vec<_>>(),
            "cell_size": r.cell_size,
            "num_cells": r.cells.len(),
            "texture": null,
        });
        let sources: Vec<(PlaneView, Photo)> = plan
            .sources
            .iter()
            .map(|&(k, _)| (views[k], photo(k)))
            .collect();
        // Which of the sources, then of the checking views, saw each of the
        // plane's points (numbered in that order).
        let mut numbered: Vec<usize> = plan.sources.iter().map(|s| s.0).collect();
        for &k in &plan.checks {
            if !numbered.contains(&k) {
                numbered.push(k);
            }
        }
        let observers: Vec<Vec<usize>> = r
            .points
            .iter()
            .map(|&i| {
                numbered
                    .iter()
                    .enumerate()
                    .filter(|(_, v)| point_views[i].binary_search(v).is_ok())
                    .map(|(n, _)| n)
                    .collect()
            })
            .collect();
        let region_points: Vec<Vector3<f64>> = r.points.iter().map(|&i| points[i]).collect();
        let visibility = SourceVisibility::new(r, &region_points, &observers);
        let texture = plan.sources.first().and_then(|&(_, ppu)| {
            rectify_texture(r, &sources, Some(&visibility), ppu, a.max_texture_size)
        });
        if let Some(mut tex) = texture {
            let file = format!("textures/{name}.jpg");
            let checks: Vec<serde_json::Value> = plan
                .checks
                .iter()
                .filter_map(|&k| {
                    let own = plan.sources.iter().position(|s| s.0 == k).map(|p| p as u16);
                    let number = numbered.iter().position(|&v| v == k)?;
                    let ncc = photo_consistency(
                        r,
                        &tex,
                        &views[k],
                        &photo(k),
                        own,
                        Some((&visibility, number)),
                    )?;
                    Some(json!({"image": model.images[k].name, "ncc": ncc}))
                })
                .collect();
            let nccs: Vec<f64> = checks.iter().filter_map(|c| c["ncc"].as_f64()).collect();
            let mean = (!nccs.is_empty()).then(|| nccs.iter().sum::<f64>() / nccs.len() as f64);
            consistency_all.extend(mean);
            entry["texture"] = json!(file);
            entry["texture_size"] = json!([tex.width, tex.height]);
            entry["texels_per_unit"] = json!(tex.width as f64 / (tex.u_range[1] - tex.u_range[0]));
            entry["texture_images"] = json!(plan
                .sources
                .iter()
                .map(|s| model.images[s.0].name.clone())
                .collect::<Vec<_>>());
            entry["photo_consistency"] = json!({"mean_ncc": mean, "views": checks});
            // The texture is done with: encoded, it leaves its texels.
            let jpeg = parallax_io::RgbImage {
                width: tex.width,
                height: tex.height,
                data: std::mem::take(&mut tex.data),
            }
            .to_jpeg(a.jpeg_quality);
            let path = out.join(&file);
            parallax_io::write_atomic(&path, &jpeg)
                .with_context(|| format!("cannot write {}", path.display()))?;
            // The plane's cells as a mesh, textured in place.
            let (uv, triangles) = r.mesh();
            let vertices: Vec<Vector3<f64>> = uv.iter().map(|p| r.point_at(p)).collect();
            meshes.push(PlaneMesh {
                name,
                vertices: vertices.iter().map(|c| [c.x, c.y, c.z]).collect(),
                texcoords: uv.iter().map(|p| tex.texcoord(p)).collect(),
                triangles,
                jpeg,
                texture_file: file,
            });
        }
        faces_json.push(entry);
    }
    pb.finish_and_clear();

    let lines = if a.lines {
        Some(lines_of(
            &model,
            &views,
            &point_views,
            &image_dir,
            a.max_line_segments,
        )?)
    } else {
        None
    };

    // The model files.
    let pts32: Vec<[f32; 3]> = points
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let colors: Vec<[u8; 3]> = model.points.iter().map(|p| p.rgb).collect();
    let positions: Vec<Vec<[f32; 3]>> = meshes
        .iter()
        .map(|m| {
            m.vertices
                .iter()
                .map(|c| [c[0] as f32, c[1] as f32, c[2] as f32])
                .collect()
        })
        .collect();
    let uvs: Vec<Vec<[f32; 2]>> = meshes
        .iter()
        .map(|m| {
            m.texcoords
                .iter()
                .map(|t| [t[0] as f32, t[1] as f32])
                .collect()
        })
        .collect();
    let textured: Vec<TexturedMesh> = meshes
        .iter()
        .zip(positions.iter().zip(&uvs))
        .map(|(m, (p, t))| TexturedMesh {
            name: &m.name,
            positions: p,
            texcoords: t,
            triangles: &m.triangles,
            jpeg: &m.jpeg,
        })
        .collect();
    let frusta = parallax_report::frustum_segments(&model);
    let edges: Vec<[[f64; 3]; 2]> = lines
        .as_ref()
        .map(|l| {
            l.lines
                .iter()
                .map(|x| {
                    [
                        [x.start.x, x.start.y, x.start.z],
                        [x.end.x, x.end.y, x.end.z],
                    ]
                })
                .collect()
        })
        .unwrap_or_default();
    let edges32: Vec<[[f32; 3]; 2]> = edges
        .iter()
        .map(|e| e.map(|p| p.map(|v| v as f32)))
        .collect();
    let glb = out.join("planes.glb");
    parallax_io::gltf::write_glb(
        &glb,
        &GltfScene {
            points: &pts32,
            colors: &colors,
            lines: &frusta,
            line_color: [1.0, 0.55, 0.0],
            textured: &textured,
            edges: &edges32,
            edge_color: LINE_COLOR,
        },
    )
    .with_context(|| format!("cannot write {}", glb.display()))?;
    // VRML's texture coordinates count `t` up from the bottom row.
    let vrml_uv: Vec<Vec<[f64; 2]>> = meshes
        .iter()
        .map(|m| m.texcoords.iter().map(|t| [t[0], 1.0 - t[1]]).collect())
        .collect();
    let faces: Vec<VrmlFace> = meshes
        .iter()
        .zip(&vrml_uv)
        .map(|(m, uv)| VrmlFace {
            name: &m.name,
            vertices: &m.vertices,
            texcoords: uv,
            triangles: &m.triangles,
            texture_url: &m.texture_file,
        })
        .collect();
    let viewpoints: Vec<VrmlViewpoint> = model
        .images
        .iter()
        .zip(&views)
        .map(|(im, v)| viewpoint(&im.name, v))
        .collect();
    let wrl = out.join("planes.wrl");
    parallax_io::vrml::write_vrml(
        &wrl,
        &VrmlScene {
            faces: &faces,
            points: &pts32,
            colors: &colors,
            viewpoints: &viewpoints,
            lines: &edges,
            line_color: LINE_COLOR.map(|c| c as f64),
        },
    )
    .with_context(|| format!("cannot write {}", wrl.display()))?;
    let on_planes: usize = ex.regions.iter().map(|r| r.points.len()).sum();
    let mean_consistency = (!consistency_all.is_empty())
        .then(|| consistency_all.iter().sum::<f64>() / consistency_all.len() as f64);
    let summary = json!({
        "model": model_dir.display().to_string(),
        "image_dir": image_dir.display().to_string(),
        "num_points": points.len(),
        "points_on_planes": on_planes,
        "distance": distance,
        "distance_source": distance_source,
        "min_points": opt.min_points,
        "max_planes": opt.max_planes,
        "min_contrast": opt.min_contrast,
        "seed": opt.seed,
        "stop_reason": ex.stop_reason,
        "refused_patches": ex.refused,
        "mean_photo_consistency_ncc": mean_consistency,
        "planes": faces_json,
    });
    let js = out.join("planes.json");
    parallax_io::write_atomic(&js, serde_json::to_string_pretty(&summary)?.as_bytes())
        .with_context(|| format!("cannot write {}", js.display()))?;
    if let Some(l) = &lines {
        let lj = out.join("lines.json");
        let body = json!({
            "model": model_dir.display().to_string(),
            "num_lines": l.lines.len(),
            "segments_per_image": model.images.iter().zip(&l.segments).map(|(im, s)| json!({"image": im.name, "segments": s.len()})).collect::<Vec<_>>(),
            "lines": l.lines.iter().map(|x| json!({
                "start": [x.start.x, x.start.y, x.start.z],
                "end": [x.end.x, x.end.y, x.end.z],
                "images": x.observations.iter().map(|(v, _)| model.images[*v].name.clone()).collect::<Vec<_>>(),
                "rms_px": x.rms_px,
            })).collect::<Vec<_>>(),
        });
        parallax_io::write_atomic(&lj, serde_json::to_string_pretty(&body)?.as_bytes())
            .with_context(|| format!("cannot write {}", lj.display()))?;
        let segments: usize = l.segments.iter().map(|s| s.len()).sum();
        let views: usize = l.lines.iter().map(|x| x.observations.len()).sum();
        println!(
            "lines: {} 3D lines from {} segments in {} photos ({:.1} views a line); {}",
            l.lines.len(),
            segments,
            l.segments.len(),
            views as f64 / l.lines.len().max(1) as f64,
            lj.display()
        );
    }
    if ex.regions.is_empty() {
        println!(
            "planes: no plane found among {} points ({}; inlier distance {distance:.4}); {} holds the points and cameras only",
            points.len(),
            ex.stop_reason,
            wrl.display()
        );
    } else {
        println!(
            "planes: {} planes hold {:.0} % of the {} points (inlier distance {distance:.4}; stopped: {}), {} textured, photo-consistency {}; {}, {}, {} ({:.1} s)",
            ex.regions.len(),
            100.0 * on_planes as f64 / points.len() as f64,
            points.len(),
            ex.stop_reason,
            meshes.len(),
            mean_consistency.map_or("not measured (no second view)".into(), |c| format!(
                "{c:.2} (NCC against photos not used for the texel)"
            )),
            wrl.display(),
            glb.display(),
            js.display(),
            t0.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// The most bytes of decoded photos `planes` keeps at once (beyond one plane's).
const PHOTO_CACHE_BYTES: usize = 2 << 30;

/// Decodes the photos `need` into `cache`, first dropping photos it does not
/// need (lowest index first) while the cache would pass PHOTO_CACHE_BYTES.
fn load_photos(
    cache: &mut HashMap<usize, parallax_io::RgbImage>,
    need: &BTreeSet<usize>,
    model: &parallax_io::colmap::ColmapModel,
    views: &[PlaneView],
    image_dir: &std::path::Path,
) -> Result<()> {
    let size = |k: usize| 3 * views[k].camera.width as usize * views[k].camera.height as usize;
    let missing: Vec<usize> = need
        .iter()
        .copied()
        .filter(|k| !cache.contains_key(k))
        .collect();
    let incoming: usize = missing.iter().map(|&k| size(k)).sum();
    let mut held: usize = cache.keys().map(|&k| size(k)).sum();
    let mut spare: Vec<usize> = cache
        .keys()
        .copied()
        .filter(|k| !need.contains(k))
        .collect();
    spare.sort_unstable();
    for k in spare {
        if held + incoming <= PHOTO_CACHE_BYTES {
            break;
        }
        cache.remove(&k);
        held -= size(k);
    }
    let decoded: Vec<(usize, parallax_io::RgbImage)> = missing
        .par_iter()
        .map(|&k| {
            let path = image_dir.join(&model.images[k].name);
            crate::undistort_cmd::load_photo(&path, views[k].camera).map(|p| (k, p))
        })
        .collect::<Result<_>>()?;
    cache.extend(decoded);
    Ok(())
}

/// The colour of 3D lines in the model files.
const LINE_COLOR: [f32; 3] = [0.1, 0.85, 0.25];

/// The 3D lines of a model and the segments they came from.
struct ModelLines {
    segments: Vec<Vec<LineSegment>>,
    lines: Vec<Line3D>,
}

/// Segments detected in every registered photo, matched through the cameras and
/// triangulated (`parallax_sfm::lines`).
fn lines_of(
    model: &parallax_io::colmap::ColmapModel,
    views: &[PlaneView],
    point_views: &[Vec<usize>],
    image_dir: &std::path::Path,
    max_segments: usize,
) -> Result<ModelLines> {
    let pb = crate::db_cmds::bar(model.images.len() as u64, "segments");
    let segments: Vec<Vec<LineSegment>> = model
        .images
        .par_iter()
        .zip(views)
        .map(|(im, v)| {
            let path = image_dir.join(&im.name);
            let grey = parallax_io::load_gray(&path)?;
            crate::undistort_cmd::check_photo_size(&path, grey.width, grey.height, v.camera)?;
            let opt = LineOptions {
                min_length: min_segment_length(v.camera),
                max_segments,
                ..Default::default()
            };
            let found = detect_line_segments(&grey, &opt);
            pb.inc(1);
            Ok(found)
        })
        .collect::<Result<_>>()?;
    pb.finish_and_clear();
    // Each photo's neighbours: the photos sharing the most points with it.
    let n = model.images.len();
    let mut shared = vec![0usize; n * n];
    for seen in point_views {
        for (x, &i) in seen.iter().enumerate() {
            for &j in &seen[x + 1..] {
                shared[i * n + j] += 1;
                shared[j * n + i] += 1;
            }
        }
    }
    let neighbours: Vec<Vec<usize>> = (0..n)
        .map(|i| {
            let mut others: Vec<usize> = (0..n)
                .filter(|&j| j != i && shared[i * n + j] > 0)
                .collect();
            others.sort_by(|&a, &b| shared[i * n + b].cmp(&shared[i * n + a]).then(a.cmp(&b)));
            others.truncate(LINE_NEIGHBOURS);
            others
        })
        .collect();
    let line_views: Vec<LineView> = views
        .iter()
        .zip(&segments)
        .map(|(v, s)| LineView {
            camera: v.camera,
            cam_from_world: v.cam_from_world,
            segments: s,
        })
        .collect();
    let min_length = views
        .iter()
        .map(|v| min_segment_length(v.camera))
        .fold(f64::INFINITY, f64::min);
    let opt = LineMatchingOptions {
        min_length_px: min_length,
        ..Default::default()
    };
    let lines = reconstruct_lines(&line_views, &neighbours, &opt);
    Ok(ModelLines { segments, lines })
}

/// The shortest segment used: 1 % of the photo's longer side, at least 15 pixels.
fn min_segment_length(camera: &Camera) -> f64 {
    (0.01 * camera.width.max(camera.height) as f64).max(15.0)
}

/// A VRML viewpoint of a view: VRML looks down its `-z` with `y` up, the camera
/// down its `+z` with `y` down, so the viewpoint's frame is the camera's turned
/// 180° about its `x` axis.
fn viewpoint(name: &str, v: &PlaneView) -> VrmlViewpoint {
    let world_from_cam = v.cam_from_world.inverse();
    let o: Matrix3<f64> =
        world_from_cam.rotation_matrix() * Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    let r = nalgebra::Rotation3::from_matrix(&o);
    let orientation = match r.axis_angle() {
        Some((axis, angle)) => [axis.x, axis.y, axis.z, angle],
        None => [0.0, 0.0, 1.0, 0.0],
    };
    let c = world_from_cam.translation;
    let short = v.camera.width.min(v.camera.height).max(1) as f64;
    VrmlViewpoint {
        position: [c.x, c.y, c.z],
        orientation,
        field_of_view: 2.0 * (short / 2.0 / v.camera.mean_focal()).atan(),
        description: name.to_string(),
    }
}
