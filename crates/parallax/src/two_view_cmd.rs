//! `parallax two-view IMG1 IMG2`: features, matching, verified geometry and
//! relative pose of one image pair.

use crate::extract::{extract_file, positions, ExtractOptions};
use anyhow::{Context, Result};
use clap::Args;
use nalgebra::Matrix3;
use parallax_geometry::Camera;
use parallax_matching::{match_descriptors, MatchOptions};
use parallax_sfm::{estimate_two_view, Configuration, TwoViewOptions};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct TwoViewArgs {
    pub image1: PathBuf,
    pub image2: PathBuf,
    /// Camera of image 1 (and of image 2 unless --camera2), e.g. PINHOLE:fx,fy,cx,cy,
    /// or a calibration file (as `reconstruct --camera`).
    #[arg(long, value_parser = crate::parse_camera)]
    pub camera: Option<Camera>,
    #[arg(long, value_parser = crate::parse_camera)]
    pub camera2: Option<Camera>,
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Triangulated inliers, coloured from image 1.
    #[arg(long)]
    pub ply: Option<PathBuf>,
    /// Downscale images whose longer side exceeds this (0: never).
    #[arg(long, default_value_t = 0)]
    pub max_image_size: usize,
    #[arg(long, default_value_t = 8192)]
    pub max_features: usize,
    /// Inlier threshold in pixels.
    #[arg(long, default_value_t = 4.0)]
    pub threshold: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

fn mat(m: &Matrix3<f64>) -> serde_json::Value {
    json!([
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]]
    ])
}

pub fn run(a: TwoViewArgs) -> Result<()> {
    let t_all = Instant::now();
    let opt = ExtractOptions {
        max_image_size: a.max_image_size,
        sift: parallax_features::SiftOptions {
            max_features: a.max_features.max(1),
            ..Default::default()
        },
    };
    let (r1, r2) = rayon::join(
        || extract_file(&a.image1, &opt),
        || extract_file(&a.image2, &opt),
    );
    let (e1, e2) = (r1?, r2?);
    let t_match = Instant::now();
    let (putative, cands) = match_descriptors(&e1.features, &e2.features, &MatchOptions::default());
    let match_ms = t_match.elapsed().as_secs_f64() * 1e3;
    let cameras = match a.camera.as_ref() {
        Some(c1) => {
            let c2 = a.camera2.as_ref().unwrap_or(c1);
            let fit = |c: &Camera, e: &crate::extract::Extracted, path: &std::path::Path| {
                c.for_image_size(e.width as u32, e.height as u32)
                    .with_context(|| format!("the camera does not fit {}", path.display()))
            };
            Some((fit(c1, &e1, &a.image1)?, fit(c2, &e2, &a.image2)?))
        }
        None => None,
    };
    let t_geom = Instant::now();
    let (p1, p2) = (positions(&e1.features), positions(&e2.features));
    let topt = TwoViewOptions {
        threshold: a.threshold,
        seed: a.seed,
        focal_known: cameras.is_some(),
        ..Default::default()
    };
    let g = estimate_two_view(
        &p1,
        &p2,
        &putative,
        Some(&cands),
        cameras.as_ref().map(|(x, y)| (x, y)),
        &topt,
    );
    let geom_ms = t_geom.elapsed().as_secs_f64() * 1e3;
    let total_ms = t_all.elapsed().as_secs_f64() * 1e3;

    let mut out = serde_json::Map::new();
    out.insert("image1".into(), json!(a.image1.display().to_string()));
    out.insert("image2".into(), json!(a.image2.display().to_string()));
    out.insert(
        "num_features".into(),
        json!([e1.features.len(), e2.features.len()]),
    );
    out.insert("num_putative_matches".into(), json!(g.num_putative));
    out.insert("num_inliers".into(), json!(g.inliers.len()));
    out.insert("configuration".into(), json!(g.configuration.name()));
    if let Some(f) = &g.f {
        out.insert("F".into(), mat(f));
    }
    if let Some(h) = &g.h {
        out.insert("H".into(), mat(h));
    }
    if let (Some(e), Some(p)) = (&g.e, &g.pose) {
        if matches!(
            g.configuration,
            Configuration::Calibrated | Configuration::Planar | Configuration::Panoramic
        ) {
            out.insert("E".into(), mat(e));
            out.insert("R".into(), mat(&p.rotation_matrix()));
            out.insert(
                "t".into(),
                json!([p.translation.x, p.translation.y, p.translation.z]),
            );
        }
    }
    out.insert("num_points".into(), json!(g.points.len()));
    out.insert(
        "median_triangulation_angle_deg".into(),
        json!(g.median_triangulation_angle_deg()),
    );
    out.insert("guided_matching_rounds".into(), json!(g.num_guided_rounds));
    out.insert("warnings".into(), json!(g.warnings));
    out.insert(
        "timings_ms".into(),
        json!({
            "decode": [e1.decode_ms, e2.decode_ms],
            "features": [e1.extract_ms, e2.extract_ms],
            "matching": match_ms,
            "geometry": geom_ms,
            "total": total_ms,
        }),
    );
    if let Some(path) = &a.json {
        parallax_io::write_atomic(
            path,
            serde_json::to_string_pretty(&serde_json::Value::Object(out))?.as_bytes(),
        )
        .with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(path) = &a.ply {
        let rgb = parallax_io::load_rgb(&a.image1)?;
        let pts: Vec<[f64; 3]> = g.points.iter().map(|(_, x)| [x.x, x.y, x.z]).collect();
        let cols: Vec<[u8; 3]> = g
            .points
            .iter()
            .map(|(k, _)| {
                let p = p1[g.inliers[*k][0] as usize];
                rgb.color_at(p.x, p.y)
            })
            .collect();
        parallax_io::ply::write_ply(path, &pts, &cols)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    for w in &g.warnings {
        eprintln!("warning: {w}");
    }
    println!(
        "{} features / {} features, {} putative matches, {} inliers: {}{}, {} points (median triangulation angle {}), {:.0} ms",
        e1.features.len(),
        e2.features.len(),
        g.num_putative,
        g.inliers.len(),
        g.configuration.name(),
        if cameras.is_some() { "" } else { " (no --camera: uncalibrated)" },
        g.points.len(),
        g.median_triangulation_angle_deg().map_or("-".into(), |v| format!("{v:.2} deg")),
        total_ms
    );
    Ok(())
}
