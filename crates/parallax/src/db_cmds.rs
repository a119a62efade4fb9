//! `parallax features` and `parallax match`: extraction and matching into the
//! SQLite store, resumable (work already in the store is skipped).

use crate::extract::{
    extract_file, extraction_budget, extraction_peak_bytes, map_within_memory, positions,
    ExtractOptions,
};
use crate::FirstOctave;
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
    /// SIFT's first octave: `auto` (the default: -1, the image upsampled by 2, for
    /// images up to 2000 px on the long side, else 0), or an octave from -1 (finer,
    /// more features, 4x the work) to 3 (coarser).
    #[arg(long, default_value = "auto", value_parser = crate::parse_first_octave)]
    pub first_octave: FirstOctave,
}

#[derive(Args)]
pub struct MatchArgs {
    #[arg(long)]
    pub database: PathBuf,
    /// Which pairs: `exhaustive`; `sequential[:overlap]` (each image with the next
    /// `overlap` by name, default 10); `retrieval[:neighbours]` (each image with its
    /// most similar images by a visual vocabulary of the images' own descriptors,
    /// default 30); `transitive[:per_image]` (after the others: pairs closing
    /// triangles of verified pairs, default 10 per image); or several joined by `+`,
    /// e.g. `retrieval:30+sequential:5+transitive:10`.
    #[arg(long, default_value = "exhaustive")]
    pub pairs: String,
    /// Shared camera of all images, for calibrated verification (E): a calibration
    /// file or MODEL:p1,p2,... (as `reconstruct --camera`).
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

/// A spinner for work whose length is not known in advance (camera-model fits),
/// with the time it has taken; quiet in pipes, as [`bar`] is.
pub(crate) fn spinner(what: &str) -> ProgressBar {
    let pb = ProgressBar::new_spinner();
    pb.set_style(
        ProgressStyle::with_template("{prefix:>10} {spinner} {elapsed_precise} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    pb.set_prefix(what.to_string());
    pb.enable_steady_tick(std::time::Duration::from_millis(250));
    pb
}

/// What a feature extraction run did.
#[derive(Clone, Debug)]
pub struct FeatureRun {
    pub extracted: usize,
    pub reused: usize,
    /// Files that could not be used: (file name, reason).
    pub failures: Vec<(String, String)>,
    /// Files of the folder not read because they are not images by extension
    /// (HEIC, camera raw, notes…), by name.
    pub not_images: Vec<String>,
}

pub fn features(a: FeaturesArgs) -> Result<()> {
    let opt = ExtractOptions {
        max_image_size: a.max_image_size,
        sift: parallax_features::SiftOptions {
            max_features: a.max_features.max(1),
            first_octave: a.first_octave.0,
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

/// What to do with photos [`is_undecoded_photo`] finds, for the warning and the report.
pub const UNDECODED_ADVICE: &str =
    "HEIC/AVIF and camera raw files are not decoded: convert them to JPEG, PNG or TIFF";

/// Whether a file name is a photo in a format Parallax does not decode (HEIC/HEIF,
/// AVIF, camera raw), by its extension.
pub fn is_undecoded_photo(name: &str) -> bool {
    let ext = name.rsplit('.').next().unwrap_or("").to_ascii_lowercase();
    matches!(
        ext.as_str(),
        "heic" | "heif" | "avif" | "dng" | "cr2" | "cr3" | "nef" | "arw" | "orf" | "rw2" | "raf"
    )
}

/// The warning for files of an image folder that are not read: the first ten
/// names, and what to do with photos in formats Parallax does not decode.
fn skipped_files_warning(others: &[String]) -> String {
    const SHOWN: usize = 10;
    let mut w = format!(
        "warning: skipped {} file(s) that are not images (by extension): {}",
        others.len(),
        others[..others.len().min(SHOWN)].join(", ")
    );
    if others.len() > SHOWN {
        w += &format!(" and {} more", others.len() - SHOWN);
    }
    let unread = others.iter().any(|n| is_undecoded_photo(n));
    if unread {
        w += &format!(" ({UNDECODED_ADVICE})");
    }
    w
}

/// Extracts the features of every image of `image_dir` not yet in the database.
pub fn extract_all(
    image_dir: &std::path::Path,
    database: &std::path::Path,
    opt: &ExtractOptions,
) -> Result<FeatureRun> {
    let folder = parallax_io::scan_image_folder(image_dir)
        .with_context(|| format!("cannot list {}", image_dir.display()))?;
    let images = folder.images;
    // Say which files are not read at all (hidden files and folders aside).
    let others: Vec<String> = folder
        .others
        .iter()
        .map(|p| parallax_io::image_name(image_dir, p))
        .collect();
    if !others.is_empty() {
        eprintln!("{}", skipped_files_warning(&others));
    }
    if images.is_empty() {
        bail!(
            "{}: no images (JPEG, PNG, TIFF, BMP, PGM/PPM, WebP) in this folder or its subfolders",
            image_dir.display()
        );
    }
    let settings = opt.fingerprint();
    let db = Mutex::new(Database::open(database)?);
    // Each file's content fingerprint: work stored for a file of that name is reused
    // only while the file is the same. (A file that cannot be read is extracted, which
    // reports why.)
    let sources: Vec<String> = images
        .par_iter()
        .map(|p| parallax_io::file_fingerprint(p).unwrap_or_default())
        .collect();
    let todo: Vec<(&PathBuf, &str)> = {
        let db = db.lock().unwrap();
        let mut v = Vec::new();
        for (p, source) in images.iter().zip(&sources) {
            let name = parallax_io::image_name(image_dir, p);
            match db.image_with_features(&name, &settings, source)? {
                None => v.push((p, source.as_str())),
                // Features are reused, but the EXIF is read again: a photo whose EXIF
                // was mended since (or a database from before a field was stored)
                // gets the focal prior a fresh run would.
                Some(id) => {
                    let exif = parallax_io::exif::read_exif(p).unwrap_or_default();
                    if db.exif(id)? != exif {
                        db.set_exif(id, &exif)?;
                    }
                }
            }
        }
        v
    };
    let skipped = images.len() - todo.len();
    // An image new to the database gets its id by its place in name order, not by
    // when its extraction finishes: the same folder gives the same database.
    let first_id = db.lock().unwrap().next_image_id()?;
    let todo: Vec<(&PathBuf, &str, i64)> = (todo.into_iter().enumerate())
        .map(|(k, (p, source))| (p, source, first_id + k as i64))
        .collect();
    let pb = bar(todo.len() as u64, "features");
    // Extractions run one per thread, each holding its image's scale space: on big
    // photos and many cores, fewer at once (within 60 % of the memory available).
    let budget = extraction_budget();
    let results = map_within_memory(
        &todo,
        budget,
        |&(p, _, _)| {
            parallax_io::image_size(p).map_or(0, |(w, h)| extraction_peak_bytes(w, h, opt))
        },
        |&(p, source, id)| {
            let name = parallax_io::image_name(image_dir, p);
            let r = extract_file(p, opt).and_then(|e| {
                let exif = parallax_io::exif::read_exif(p);
                db.lock().unwrap().put_image_features(
                    Some(id),
                    &name,
                    e.width,
                    e.height,
                    exif.as_ref(),
                    &settings,
                    source,
                    &e.features,
                )?;
                Ok(e.features.len())
            });
            pb.inc(1);
            r.err().map(|e| (name, format!("{e:#}")))
        },
    );
    let failures: Vec<(String, String)> = results.into_iter().flatten().collect();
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
        not_images: others,
    })
}

/// One part of a `--pairs` spec.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum PairChoice {
    /// Every pair.
    Exhaustive,
    /// Each image (in name order) with the next `overlap` ones: video frames.
    Sequential(usize),
    /// Each image with its `neighbours` most similar ones by image retrieval.
    Retrieval(usize),
    /// Once the other parts are matched: pairs `(i, k)` that close a triangle of
    /// verified pairs `i - j - k`, at most this many per image (the strongest
    /// first), matched too (COLMAP's transitive matching). More pairs per track
    /// and links that retrieval missed.
    Transitive(usize),
}

/// The pair choice of [`auto_pairs`] and the help text: exhaustive up to this
/// many images.
pub(crate) const EXHAUSTIVE_UP_TO: usize = 100;

/// `--pairs auto` for `n` images: every pair up to [`EXHAUSTIVE_UP_TO`] images;
/// beyond, each image with its 30 most similar images by retrieval and its 5
/// successors by name (consecutive video frames), then up to 10 more per image
/// that close triangles of verified pairs: the work grows linearly.
pub(crate) fn auto_pairs(n: usize) -> Vec<PairChoice> {
    if n <= EXHAUSTIVE_UP_TO {
        vec![PairChoice::Exhaustive]
    } else {
        vec![
            PairChoice::Retrieval(30),
            PairChoice::Sequential(5),
            PairChoice::Transitive(10),
        ]
    }
}

/// The spec of a pair choice, as [`parse_pairs`] reads it.
pub(crate) fn pairs_spec(choice: &[PairChoice]) -> String {
    choice
        .iter()
        .map(|c| match c {
            PairChoice::Exhaustive => "exhaustive".to_string(),
            PairChoice::Sequential(k) => format!("sequential:{k}"),
            PairChoice::Retrieval(k) => format!("retrieval:{k}"),
            PairChoice::Transitive(k) => format!("transitive:{k}"),
        })
        .collect::<Vec<_>>()
        .join("+")
}

/// Parses a `--pairs` spec: parts joined by `+`, each `exhaustive`,
/// `sequential[:overlap]` (default 10), `retrieval[:neighbours]` (default 30) or
/// `transitive[:per_image]` (default 10).
pub(crate) fn parse_pairs(spec: &str) -> Result<Vec<PairChoice>> {
    const EXPECTED: &str = "expected exhaustive, sequential[:overlap], retrieval[:neighbours] or transitive[:per_image], joined by '+'";
    let number = |part: &str, rest: &str, default: usize| -> Result<usize> {
        let n = match rest.strip_prefix(':') {
            Some(v) => v
                .parse()
                .with_context(|| format!("--pairs {spec}: '{v}' in '{part}' is not a number"))?,
            None if rest.is_empty() => default,
            None => bail!("--pairs {spec}: '{part}': {EXPECTED}"),
        };
        if n == 0 {
            bail!("--pairs {spec}: '{part}' must be at least 1");
        }
        Ok(n)
    };
    spec.split('+')
        .map(|part| {
            if part == "exhaustive" {
                Ok(PairChoice::Exhaustive)
            } else if let Some(rest) = part.strip_prefix("sequential") {
                Ok(PairChoice::Sequential(number(part, rest, 10)?))
            } else if let Some(rest) = part.strip_prefix("retrieval") {
                Ok(PairChoice::Retrieval(number(part, rest, 30)?))
            } else if let Some(rest) = part.strip_prefix("transitive") {
                Ok(PairChoice::Transitive(number(part, rest, 10)?))
            } else {
                bail!("--pairs {spec}: '{part}': {EXPECTED}")
            }
        })
        .collect()
}

/// The pairs `(i, j)`, `i < j`, of images `images` (sorted by name) that `choice`
/// selects, sorted and without repeats; retrieval reads the features from `db`.
pub(crate) fn select_pairs(
    db: &Mutex<Database>,
    images: &[(i64, String, usize, usize)],
    choice: &[PairChoice],
) -> Result<Vec<(usize, usize)>> {
    let n = images.len();
    // Each image with the next `overlap` (all of them: every pair).
    let following = |overlap: usize| {
        (0..n).flat_map(move |i| (i + 1..(i + 1 + overlap).min(n)).map(move |j| (i, j)))
    };
    let mut out = Vec::new();
    for c in choice {
        match *c {
            PairChoice::Exhaustive => out.extend(following(n)),
            PairChoice::Sequential(overlap) => out.extend(following(overlap)),
            // Every image is among every other's nearest: all pairs.
            PairChoice::Retrieval(neighbours) if neighbours + 1 >= n => out.extend(following(n)),
            PairChoice::Retrieval(neighbours) => {
                out.extend(retrieval_pairs(db, images, neighbours)?);
            }
            // Needs the verified pairs: see `transitive_pairs`.
            PairChoice::Transitive(_) => {}
        }
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// Image retrieval over the database's features: a vocabulary learned from a
/// sample of every image's descriptors, then each image's bag of words.
fn retrieval_pairs(
    db: &Mutex<Database>,
    images: &[(i64, String, usize, usize)],
    neighbours: usize,
) -> Result<Vec<(usize, usize)>> {
    use parallax_matching::retrieval::{sample_descriptors, RetrievalIndex, Vocabulary};
    let opt = parallax_matching::RetrievalOptions {
        neighbours,
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let pb = bar(2 * images.len() as u64, "indexing");
    let per = opt.samples_per_image(images.len());
    // Each image's features are read twice (for the sample, then for its words)
    // rather than held: about 1 MB per image.
    let samples = images
        .par_iter()
        .map(|im| {
            let f = db.lock().unwrap().features(im.0)?;
            pb.inc(1);
            Ok(sample_descriptors(&f.described(), per))
        })
        .collect::<Result<Vec<_>>>()?;
    let vocab = Vocabulary::train(samples.concat(), &opt);
    let histograms = images
        .par_iter()
        .map(|im| {
            let f = db.lock().unwrap().features(im.0)?;
            pb.inc(1);
            Ok(vocab.histogram(&f.described()))
        })
        .collect::<Result<Vec<_>>>()?;
    pb.finish_and_clear();
    let pairs = RetrievalIndex::new(&histograms).pairs(neighbours);
    println!(
        "pairs: image retrieval ({} visual words), each image with its {neighbours} most similar: {} of {} pairs ({:.1} s)",
        vocab.len(),
        pairs.len(),
        images.len() * (images.len() - 1) / 2,
        t.elapsed().as_secs_f64()
    );
    Ok(pairs)
}

/// Pairs `(i, k)`, `i < k`, not in `have`, that close a triangle `i - j - k` of
/// verified pairs (`verified[i]`: `(j, inliers)`), at most `per_image` for each
/// image, ranked by the weaker of the two links (ties to the lower index).
fn transitive_pairs(
    verified: &[Vec<(usize, usize)>],
    have: &std::collections::BTreeSet<(usize, usize)>,
    per_image: usize,
) -> Vec<(usize, usize)> {
    let n = verified.len();
    let mut out = Vec::new();
    for i in 0..n {
        let mut best = vec![0usize; n];
        for &(j, nij) in &verified[i] {
            for &(k, njk) in &verified[j] {
                if k != i && !have.contains(&(i.min(k), i.max(k))) {
                    best[k] = best[k].max(nij.min(njk));
                }
            }
        }
        let mut cands: Vec<(usize, usize)> = (0..n)
            .filter(|&k| best[k] > 0)
            .map(|k| (best[k], k))
            .collect();
        cands.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
        out.extend(
            cands
                .into_iter()
                .take(per_image)
                .map(|(_, k)| (i.min(k), i.max(k))),
        );
    }
    out.sort_unstable();
    out.dedup();
    out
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
    if let Some(c) = &camera {
        let images = Database::open(&a.database)?.images()?;
        crate::given_camera_for(c, images.iter().map(|i| (i.1.as_str(), i.2, i.3)))?;
    }
    let verify = TwoViewOptions {
        threshold: a.threshold,
        guided_rounds: a.guided_rounds,
        focal_known: camera.is_some(),
        ..Default::default()
    };
    let choice = parse_pairs(&a.pairs)?;
    let camera_of = |_: &str, w: usize, h: usize| {
        (camera.as_ref()).map(|c| {
            c.for_image_size(w as u32, h as u32)
                .expect("sizes checked above")
        })
    };
    let (done, reused) = match_all(&a.database, &choice, &verify, &camera_of)?;
    println!(
        "match: {done} pairs verified, {reused} already in {}",
        a.database.display()
    );
    Ok(())
}

/// Matches and verifies the pairs of `pairs` not yet in the database;
/// `camera_of(name, width, height)` gives the camera used for calibrated
/// verification.
/// Returns (pairs verified now, pairs already stored).
pub fn match_all(
    database: &std::path::Path,
    pairs: &[PairChoice],
    opt: &TwoViewOptions,
    camera_of: &(dyn Fn(&str, usize, usize) -> Option<Camera> + Sync),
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
    // Corners tracked through a video have no descriptors to match.
    let tracked = db.lock().unwrap().images_without_descriptors()?;
    if let Some(first) = tracked.first() {
        bail!(
            "{}: {first} and {} more image(s) hold corners tracked through a video (`reconstruct --video`), without descriptors to match: run `parallax features` on them first, or `reconstruct --video`",
            database.display(),
            tracked.len() - 1
        );
    }
    let mut all = select_pairs(&db, &images, pairs)?;
    let (mut verified_now, mut reused) = verify_pairs(&db, &images, &all, opt, camera_of, None)?;
    for &c in pairs {
        let PairChoice::Transitive(per_image) = c else {
            continue;
        };
        let index: std::collections::HashMap<i64, usize> =
            images.iter().enumerate().map(|(k, im)| (im.0, k)).collect();
        let have: std::collections::BTreeSet<(usize, usize)> = all.iter().copied().collect();
        let mut verified = vec![Vec::new(); images.len()];
        for (a, b, config, inliers) in db.lock().unwrap().two_view_summaries()? {
            let (Some(&i), Some(&j)) = (index.get(&a), index.get(&b)) else {
                continue;
            };
            let useful = matches!(config.as_str(), "calibrated" | "uncalibrated" | "planar");
            if useful && inliers >= opt.min_inliers && have.contains(&(i.min(j), i.max(j))) {
                verified[i].push((j, inliers));
                verified[j].push((i, inliers));
            }
        }
        let more = transitive_pairs(&verified, &have, per_image);
        println!(
            "pairs: {} more that close triangles of verified pairs (at most {per_image} per image)",
            more.len()
        );
        let (v, r) = verify_pairs(&db, &images, &more, opt, camera_of, None)?;
        verified_now += v;
        reused += r;
        all.extend(more);
    }
    Ok((verified_now, reused))
}

/// The putative matches of a pair `(i, j)` of the image list that are not found
/// from descriptors (corners tracked through a video).
pub(crate) type GivenMatches<'a> = &'a (dyn Fn(usize, usize) -> Vec<[u32; 2]> + Sync);

/// Matches (by descriptors where both images have them, and as `given`) and
/// verifies the pairs of `all` not yet in the database; returns (pairs verified
/// now, pairs already stored).
pub(crate) fn verify_pairs(
    db: &Mutex<Database>,
    images: &[(i64, String, usize, usize)],
    all: &[(usize, usize)],
    opt: &TwoViewOptions,
    camera_of: &(dyn Fn(&str, usize, usize) -> Option<Camera> + Sync),
    given: Option<GivenMatches>,
) -> Result<(usize, usize)> {
    let todo: Vec<(usize, usize)> = {
        let db = db.lock().unwrap();
        let mut v = Vec::new();
        for &(i, j) in all {
            if !db.has_two_view(images[i].0, images[j].0)? {
                v.push((i, j));
            }
        }
        v
    };
    let pb = bar(
        todo.len() as u64,
        if given.is_some() {
            "verifying"
        } else {
            "matching"
        },
    );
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
            let mut putative = given.map_or_else(Vec::new, |g| g(i, j));
            let mut cands = None;
            // A keyframe's descriptors are those of its last keypoints (after its
            // tracked corners): matched, then numbered as its keypoints.
            let (o1, o2) = (f1.described_from(), f2.described_from());
            if o1 < f1.len() && o2 < f2.len() {
                let (m, c) = match_descriptors(&f1.described(), &f2.described(), &mopt);
                if given.is_none() && o1 == 0 && o2 == 0 {
                    cands = Some(c);
                }
                putative.extend(m.iter().map(|&[a, b]| [a + o1 as u32, b + o2 as u32]));
            }
            let (c1, c2) = (
                camera_of(&images[i].1, images[i].2, images[i].3),
                camera_of(&images[j].1, images[j].2, images[j].3),
            );
            let cams = c1.as_ref().zip(c2.as_ref());
            let g = estimate_two_view(
                &positions(&f1),
                &positions(&f2),
                &putative,
                cands.as_ref(),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Long lists are cut after ten names, and photos in formats that are not
    /// decoded get a hint.
    #[test]
    fn skipped_files_are_summarised() {
        let many: Vec<String> = (0..14).map(|i| format!("{i}.xmp")).collect();
        let w = skipped_files_warning(&many);
        assert!(
            w.contains("skipped 14 file(s)") && w.contains("9.xmp and 4 more"),
            "{w}"
        );
        assert!(!w.contains("convert"), "{w}");
        let w = skipped_files_warning(&["a/IMG_1.HEIC".to_string(), "notes.txt".to_string()]);
        assert!(
            w.contains("a/IMG_1.HEIC, notes.txt") && w.contains("convert them"),
            "{w}"
        );
    }

    #[test]
    fn pair_specs() {
        use PairChoice::*;
        assert_eq!(parse_pairs("exhaustive").unwrap(), [Exhaustive]);
        assert_eq!(parse_pairs("sequential").unwrap(), [Sequential(10)]);
        assert_eq!(parse_pairs("retrieval").unwrap(), [Retrieval(30)]);
        assert_eq!(
            parse_pairs("retrieval:30+sequential:5").unwrap(),
            [Retrieval(30), Sequential(5)]
        );
        for bad in [
            "",
            "all",
            "sequential:x",
            "retrieval:0",
            "retrieval5",
            "exhaustive+",
        ] {
            let e = parse_pairs(bad).unwrap_err().to_string();
            assert!(e.starts_with("--pairs"), "{bad}: {e}");
        }
        assert_eq!(parse_pairs("transitive").unwrap(), [Transitive(10)]);
        assert_eq!(auto_pairs(EXHAUSTIVE_UP_TO), [Exhaustive]);
        let beyond = auto_pairs(EXHAUSTIVE_UP_TO + 1);
        assert_eq!(beyond, [Retrieval(30), Sequential(5), Transitive(10)]);
        assert_eq!(parse_pairs(&pairs_spec(&beyond)).unwrap(), beyond);
    }

    #[test]
    fn transitive_pairs_close_triangles() {
        // A chain 0 - 1 - 2 - 3 with inlier counts, and a weak link 3 - 4.
        let mut verified = vec![Vec::new(); 5];
        for (i, j, n) in [(0, 1, 100), (1, 2, 50), (2, 3, 80), (3, 4, 20)] {
            verified[i].push((j, n));
            verified[j].push((i, n));
        }
        let have: std::collections::BTreeSet<(usize, usize)> =
            [(0, 1), (1, 2), (2, 3), (3, 4)].into_iter().collect();
        assert_eq!(
            transitive_pairs(&verified, &have, 5),
            [(0, 2), (1, 3), (2, 4)]
        );
        // One per image: the strongest candidate of each (2 - 4 is 3's weakest,
        // but image 4's only one).
        assert_eq!(
            transitive_pairs(&verified, &have, 1),
            [(0, 2), (1, 3), (2, 4)]
        );
        let all: std::collections::BTreeSet<(usize, usize)> = (0..5)
            .flat_map(|i| (i + 1..5).map(move |j| (i, j)))
            .collect();
        assert!(transitive_pairs(&verified, &all, 5).is_empty());
    }

    #[test]
    fn sequential_and_exhaustive_pairs() {
        let dir = tempfile::tempdir().unwrap();
        let db = Mutex::new(Database::open(&dir.path().join("db.db")).unwrap());
        let images: Vec<(i64, String, usize, usize)> =
            (0..5).map(|i| (i, format!("{i}.jpg"), 10, 10)).collect();
        let seq = select_pairs(&db, &images, &[PairChoice::Sequential(2)]).unwrap();
        assert_eq!(
            seq,
            [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4)]
        );
        let all = select_pairs(&db, &images, &[PairChoice::Exhaustive]).unwrap();
        assert_eq!(all.len(), 10);
        // Retrieval with as many neighbours as images: every pair, no features read.
        let r = select_pairs(
            &db,
            &images,
            &[PairChoice::Retrieval(4), PairChoice::Sequential(1)],
        );
        assert_eq!(r.unwrap(), all);
    }
}
