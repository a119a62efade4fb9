//! `parallax features` and `parallax match`: extraction and matching into the
//! SQLite store, resumable (work already in the store is skipped).

use crate::extract::{
    available_memory, extract_file, extraction_peak_bytes, positions, ExtractOptions, MemoryGate,
};
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Matrix3;
use parallax_geometry::Camera;
use parallax_io::{Database, TwoViewRecord};
use parallax_matching::{match_descriptors, MatchOptions};
use parallax_sfm::{estimate_two_view, TwoViewOptions};
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::Mutex;

#[derive(Args)]
pub struct FeaturesArgs {
    /// Folder of images (JPEG, PNG, ...).
    pub image_dir: PathBuf,
    #[arg(long)]
    pub database: PathBuf,
    /// Downscale images whose longer side exceeds this before extraction (0: never).
    #[arg(long, default_value_t = 0)]
    pub max_image_size: usize,
    #[arg(long, default_value_t = 8192)]
    pub max_features: usize,
}

#[derive(Args)]
pub struct MatchArgs {
    #[arg(long)]
    pub database: PathBuf,
    /// Which pairs: `exhaustive`, or `sequential[:overlap]` (each image with the next `overlap`, default 10).
    #[arg(long, default_value = "exhaustive")]
    pub pairs: String,
    /// Shared camera of all images, for calibrated verification (E).
    #[arg(long, value_parser = crate::parse_camera)]
    pub camera: Option<Camera>,
    #[arg(long, default_value_t = 4.0)]
    pub threshold: f64,
    /// Rounds of guided matching (along the epipolar lines of each verified pair,
    /// with a looser ratio test). Off by default: it raises inlier counts, but on
    /// repeated texture it adds matches that are consistent with the epipolar
    /// geometry and still wrong (BENCHMARKS.md, "guided matching").
    #[arg(long, default_value_t = 0)]
    pub guided_rounds: usize,
}

pub(crate) fn bar(len: u64, what: &str) -> ProgressBar {
    // indicatif draws only on a terminal; in pipes the bar stays quiet.
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>10} [{bar:40}] {pos}/{len} {elapsed_precise} (eta {eta}) {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// What a feature extraction run did.
pub struct FeatureRun {
    pub extracted: usize,
    pub reused: usize,
    /// Files that could not be used: (file name, reason).
    pub failures: Vec<(String, String)>,
}

pub fn features(a: FeaturesArgs) -> Result<()> {
    let opt = ExtractOptions {
        max_image_size: a.max_image_size,
        sift: parallax_features::SiftOptions {
            max_features: a.max_features.max(1),
            ..Default::default()
        },
    };
    let r = extract_all(&a.image_dir, &a.database, &opt)?;
    for (_, why) in &r.failures {
        eprintln!("warning: skipped: {why}");
    }
    println!(
        "features: {} images extracted, {} already in {}, {} skipped",
        r.extracted,
        r.reused,
        a.database.display(),
        r.failures.len()
    );
    Ok(())
}

/// Extracts the features of every image of `image_dir` not yet in the database.
pub fn extract_all(
    image_dir: &std::path::Path,
    database: &std::path::Path,
    opt: &ExtractOptions,
) -> Result<FeatureRun> {
    let images = parallax_io::list_images(image_dir)
        .with_context(|| format!("cannot list {}", image_dir.display()))?;
    // Say which files are not read at all (hidden files and folders aside).
    let mut others: Vec<String> = std::fs::read_dir(image_dir)
        .with_context(|| format!("cannot list {}", image_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && !parallax_io::is_image_path(p))
        .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().to_string()))
        .filter(|n| !n.starts_with('.'))
        .collect();
    others.sort();
    if !others.is_empty() {
        eprintln!(
            "warning: skipped {} file(s) that are not images (by extension): {}",
            others.len(),
            others.join(", ")
        );
    }
    if images.is_empty() {
        bail!(
            "{}: no images (JPEG, PNG, TIFF, BMP, PGM/PPM) in this folder",
            image_dir.display()
        );
    }
    let settings = opt.fingerprint();
    let db = Mutex::new(Database::open(database)?);
    let todo: Vec<&PathBuf> = {
        let db = db.lock().unwrap();
        let mut v = Vec::new();
        for p in &images {
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            if db.image_with_features(&name, &settings)?.is_none() {
                v.push(p);
            }
        }
        v
    };
    let skipped = images.len() - todo.len();
    let pb = bar(todo.len() as u64, "features");
    // Extractions run one per thread, each holding its image's scale space: on big
    // photos and many cores, they wait for memory instead (60 % of what is available).
    let gate = MemoryGate::new(available_memory().map_or(usize::MAX, |m| m / 10 * 6));
    let failures: Vec<(String, String)> = todo
        .par_iter()
        .filter_map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().to_string();
            let need =
                parallax_io::image_size(p).map_or(0, |(w, h)| extraction_peak_bytes(w, h, opt));
            let ticket = gate.acquire(need);
            let r = extract_file(p, opt).and_then(|e| {
                let exif = parallax_io::exif::read_exif(p);
                db.lock().unwrap().put_image_features(
                    &name,
                    e.width,
                    e.height,
                    exif.as_ref(),
                    &settings,
                    &e.features,
                )?;
                Ok(e.features.len())
            });
            drop(ticket);
            pb.inc(1);
            match r {
                Ok(_) => None,
                Err(e) => Some((name, format!("{e:#}"))),
            }
        })
        .collect();
    pb.finish_and_clear();
    if failures.len() == images.len() {
        bail!(
            "no image of {} could be read ({})",
            image_dir.display(),
            failures.first().map(|f| f.1.clone()).unwrap_or_default()
        );
    }
    Ok(FeatureRun {
        extracted: todo.len() - failures.len(),
        reused: skipped,
        failures,
    })
}

fn pairs(n: usize, spec: &str) -> Result<Vec<(usize, usize)>> {
    let mut out = Vec::new();
    if spec == "exhaustive" {
        for i in 0..n {
            for j in i + 1..n {
                out.push((i, j));
            }
        }
    } else if let Some(rest) = spec.strip_prefix("sequential") {
        let overlap: usize = match rest.strip_prefix(':') {
            Some(v) => v
                .parse()
                .with_context(|| format!("--pairs {spec}: overlap '{v}' is not a number"))?,
            None if rest.is_empty() => 10,
            None => bail!("--pairs {spec}: expected exhaustive or sequential[:overlap]"),
        };
        for i in 0..n {
            for j in i + 1..(i + 1 + overlap).min(n) {
                out.push((i, j));
            }
        }
    } else {
        bail!("--pairs {spec}: expected exhaustive or sequential[:overlap]");
    }
    Ok(out)
}

fn flat(m: &Matrix3<f64>) -> [f64; 9] {
    std::array::from_fn(|k| m[(k / 3, k % 3)])
}

pub fn matches(a: MatchArgs) -> Result<()> {
    if !a.database.exists() {
        bail!(
            "{}: no such database (run `parallax features` first)",
            a.database.display()
        );
    }
    let camera = a.camera.clone();
    let verify = TwoViewOptions {
        threshold: a.threshold,
        guided_rounds: a.guided_rounds,
        ..Default::default()
    };
    let (done, reused) = match_all(&a.database, &a.pairs, &verify, &|_, _| camera.clone())?;
    println!(
        "match: {done} pairs verified, {reused} already in {}",
        a.database.display()
    );
    Ok(())
}

/// Matches and verifies the pairs of `pairs_spec` not yet in the database;
/// `camera_of(width, height)` gives the camera used for calibrated verification.
/// Returns (pairs verified now, pairs already stored).
pub fn match_all(
    database: &std::path::Path,
    pairs_spec: &str,
    opt: &TwoViewOptions,
    camera_of: &(dyn Fn(usize, usize) -> Option<Camera> + Sync),
) -> Result<(usize, usize)> {
    let db = Mutex::new(Database::open(database)?);
    // By name, not by id: ids follow the (parallel) order of extraction.
    let mut images = db.lock().unwrap().images()?;
    images.sort_by(|a, b| a.1.cmp(&b.1));
    if images.len() < 2 {
        bail!(
            "{}: {} image(s) with features; matching needs at least 2",
            database.display(),
            images.len()
        );
    }
    let all = pairs(images.len(), pairs_spec)?;
    let todo: Vec<(usize, usize)> = {
        let db = db.lock().unwrap();
        let mut v = Vec::new();
        for &(i, j) in &all {
            if !db.has_two_view(images[i].0, images[j].0)? {
                v.push((i, j));
            }
        }
        v
    };
    let pb = bar(todo.len() as u64, "matching");
    let results: Vec<Result<String>> = todo
        .par_iter()
        .map(|&(i, j)| {
            let (id1, id2) = (images[i].0, images[j].0);
            let (f1, f2) = {
                let db = db.lock().unwrap();
                (db.features(id1)?, db.features(id2)?)
            };
            // The ratio test needs two candidates per feature; guided matching more.
            let mopt = MatchOptions {
                candidates: if opt.guided_rounds == 0 {
                    2
                } else {
                    parallax_matching::NUM_CANDIDATES
                },
                ..Default::default()
            };
            let (putative, cands) = match_descriptors(&f1, &f2, &mopt);
            let (c1, c2) = (
                camera_of(images[i].2, images[i].3),
                camera_of(images[j].2, images[j].3),
            );
            let cams = c1.as_ref().zip(c2.as_ref());
            let g = estimate_two_view(
                &positions(&f1),
                &positions(&f2),
                &putative,
                Some(&cands),
                cams,
                opt,
            );
            let rec = TwoViewRecord {
                config: g.configuration.name().to_string(),
                inlier_matches: g.inliers.clone(),
                f: g.f.as_ref().map(flat),
                e: g.e.as_ref().map(flat),
                h: g.h.as_ref().map(flat),
                r: g.pose.map(|p| flat(&p.rotation_matrix())),
                t: g.pose
                    .map(|p| [p.translation.x, p.translation.y, p.translation.z]),
            };
            db.lock().unwrap().put_pair(id1, id2, &putative, &rec)?;
            pb.inc(1);
            Ok(format!(
                "{} - {}: {} inliers ({})",
                images[i].1,
                images[j].1,
                g.inliers.len(),
                g.configuration.name()
            ))
        })
        .collect();
    pb.finish_and_clear();
    let mut ok = 0;
    for r in results {
        match r {
            Ok(_) => ok += 1,
            Err(e) => eprintln!("warning: {e:#}"),
        }
    }
    Ok((ok, all.len() - todo.len()))
}
