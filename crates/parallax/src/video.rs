//! `parallax reconstruct --video`: the frames of a video, in name order, with
//! their corners tracked from frame to frame (`parallax_sfm::video`) instead of
//! SIFT features matched between pairs. The corners are stored as each frame's
//! keypoints (without descriptors) with their tracks, so an interrupted run
//! resumes without tracking again; the pairs of frames that share tracks are then
//! verified like matched pairs. Keyframes (`parallax_sfm::video::keyframes`) get
//! SIFT features too, after their corners, matched between keyframes: they link
//! frames that no track joins and close the loop of a video that comes back.

use crate::db_cmds::{bar, verify_pairs, FeatureRun};
use crate::extract::{
    extract_file, extraction_budget, extraction_peak_bytes, map_within_memory, ExtractOptions,
};
use anyhow::{bail, Context, Result};
use parallax_features::{Features, GrayImage, Keypoint, ISOTROPIC};
use parallax_geometry::Camera;
use parallax_io::Database;
use parallax_sfm::video::{
    frame_pairs, keyframes, shared_tracks, FrameCorners, TrackId, VideoTracker, VideoTrackerOptions,
};
use parallax_sfm::TwoViewOptions;
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Options of the video route. Defaults: frames at their size, the tracker's
/// defaults, pairs up to 64 frames apart, a keyframe where half of the last one's
/// tracks are gone, SIFT's defaults on keyframes.
#[derive(Clone, Debug)]
pub struct VideoOptions {
    /// Frames larger than this on their long side are tracked downscaled (0: never).
    pub max_image_size: usize,
    pub tracker: VideoTrackerOptions,
    pub max_gap: usize,
    /// A frame that keeps fewer than this fraction of the last keyframe's tracks is
    /// a keyframe (`parallax_sfm::video::keyframes`); 0: no keyframes, no SIFT.
    pub keyframe_overlap: f64,
    /// SIFT on the keyframes.
    pub keyframe_features: ExtractOptions,
}

impl Default for VideoOptions {
    fn default() -> Self {
        Self {
            max_image_size: 0,
            tracker: VideoTrackerOptions::default(),
            max_gap: 64,
            keyframe_overlap: 0.5,
            keyframe_features: ExtractOptions::default(),
        }
    }
}

/// What tracking did, for `summary.json`.
pub struct TrackingRun {
    pub features: FeatureRun,
    /// Frame names in order, with each one's tracks (increasing).
    pub frames: Vec<(String, Vec<TrackId>)>,
    /// Tracked in this run (false: every frame's corners reused from the database).
    pub tracked_now: bool,
    /// Over the frames: tracks lost in tracking (flat window, out of the frame,
    /// forward–backward error, not found again from the first window), and dropped
    /// by the epipolar check.
    pub lost: usize,
    pub rejected: usize,
    /// The keyframes, as indices into `frames`, and how many got their SIFT
    /// features in this run.
    pub keyframes: Vec<usize>,
    pub keyframes_described_now: usize,
}

/// What [`verify_frame_pairs`] did.
pub struct FramePairs {
    /// Pairs verified in all (stored before or now), and now.
    pub pairs: usize,
    pub verified_now: usize,
    /// Pairs of keyframes matched by their SIFT features.
    pub keyframe_pairs: usize,
    /// Of these, the pairs that are not frame pairs (farther apart than
    /// `max_gap`, or sharing fewer tracks than verification needs) and were
    /// verified (at least the verification's inliers): the links that close loops.
    pub links_beyond_tracks: usize,
}

impl TrackingRun {
    pub fn num_tracks(&self) -> usize {
        let mut ids: Vec<TrackId> = self
            .frames
            .iter()
            .flat_map(|f| f.1.iter().copied())
            .collect();
        ids.sort_unstable();
        ids.dedup();
        ids.len()
    }

    pub fn summary_json(&self, pairs: &FramePairs, max_gap: usize) -> serde_json::Value {
        let tracks = self.num_tracks();
        let observations: usize = self.frames.iter().map(|f| f.1.len()).sum();
        serde_json::json!({
            "frames": self.frames.len(),
            "tracks": tracks,
            // Frames per track.
            "mean_track_length": observations as f64 / tracks.max(1) as f64,
            "corners_per_frame": observations as f64 / self.frames.len().max(1) as f64,
            "lost_in_tracking": self.lost,
            "rejected_by_epipolar_check": self.rejected,
            "tracked_this_run": self.tracked_now,
            "pairs": pairs.pairs,
            "max_gap": max_gap,
            "keyframes": self.keyframes.len(),
            "keyframes_described_this_run": self.keyframes_described_now,
            "keyframe_pairs": pairs.keyframe_pairs,
            "keyframe_links_beyond_tracks": pairs.links_beyond_tracks,
        })
    }
}

/// The settings stored with each frame's corners: the tracker's options, and every
/// frame's name and content, since a frame's corners depend on all frames before it.
fn fingerprint(opt: &VideoOptions, frames: &[(String, String)]) -> String {
    // FNV-1a over the frames.
    let mut h: u64 = 0xcbf29ce484222325;
    for (name, source) in frames {
        for b in name.bytes().chain([0]).chain(source.bytes()).chain([0]) {
            h ^= b as u64;
            h = h.wrapping_mul(0x100000001b3);
        }
    }
    let t = &opt.tracker;
    format!(
        "klt-v2 max_image_size={} max_tracks={} min_distance={} levels={} replenish={} epipolar={}:{} window={} fb={} min_eig={} harris={}:{}:{}:{}:{} anchored={}:{}:{} seed={} frames={} keyframes={} {} video={h:016x}",
        opt.max_image_size,
        t.max_tracks,
        t.min_distance,
        t.max_levels,
        t.replenish_below,
        t.epipolar_threshold,
        t.epipolar_gap,
        t.klt.window_radius,
        t.klt.max_forward_backward_error,
        t.klt.min_eigenvalue,
        t.harris.derivative_sigma,
        t.harris.integration_sigma,
        t.harris.k,
        t.harris.relative_threshold,
        t.harris.min_eigenvalue,
        t.anchored,
        t.min_anchor_correlation,
        t.max_anchor_shift,
        t.seed,
        frames.len(),
        opt.keyframe_overlap,
        opt.keyframe_features.fingerprint(),
    )
}

/// Decodes a frame, downscaled to `max_size` on its long side (0: as it is); the
/// factors from its pixels to the file's.
fn load_frame(path: &Path, max_size: usize) -> Result<(GrayImage, usize, usize, f64, f64)> {
    let img = parallax_io::load_gray(path)?;
    let (w, h) = (img.width, img.height);
    let (small, sx, sy) = img.downscale_to(max_size);
    Ok((small, w, h, sx, sy))
}

/// Frames by (name, path).
type Frames = Vec<(String, PathBuf)>;

/// What [`track_sequence`] saw beside the frames: the frames that could not be
/// read (name, why), and the tracks lost in tracking and by the epipolar check.
pub struct SequenceRun {
    pub failures: Vec<(String, String)>,
    pub lost: usize,
    pub rejected: usize,
}

/// The frames of `image_dir` (name, path) in name order, and the files that are
/// not images; fewer than two frames is an error.
fn list_frames(image_dir: &Path) -> Result<(Frames, Vec<String>)> {
    let folder = parallax_io::scan_image_folder(image_dir)
        .with_context(|| format!("cannot list {}", image_dir.display()))?;
    let mut paths: Vec<(String, PathBuf)> = (folder.images.iter())
        .map(|p| (parallax_io::image_name(image_dir, p), p.clone()))
        .collect();
    paths.sort();
    let not_images: Vec<String> = (folder.others.iter())
        .map(|p| parallax_io::image_name(image_dir, p))
        .collect();
    if paths.len() < 2 {
        bail!(
            "{}: {} frame(s) (JPEG, PNG, TIFF, BMP, PGM/PPM, WebP); a video needs at least 2",
            image_dir.display(),
            paths.len()
        );
    }
    Ok((paths, not_images))
}

/// One tracked frame, as [`track_sequence`] hands it on.
pub struct TrackedFrame<'a> {
    pub name: &'a str,
    pub path: &'a Path,
    /// The file's size.
    pub size: (usize, usize),
    /// From the tracked (possibly downscaled) frame's pixels to the file's.
    pub scale: (f64, f64),
    pub corners: FrameCorners,
}

/// The frames `paths` (in this order) decoded a batch at a time in parallel and
/// tracked in order, each handed to `visit`. A frame that cannot be read is a gap
/// (tracking goes on from the frame before); a frame of another size is an error
/// naming it.
pub fn track_sequence(
    paths: &[(String, PathBuf)],
    opt: &VideoOptions,
    mut visit: impl FnMut(TrackedFrame) -> Result<()>,
) -> Result<SequenceRun> {
    let mut tracker = VideoTracker::new(opt.tracker.clone());
    let (mut failures, mut lost, mut rejected) = (Vec::new(), 0, 0);
    let pb = bar(paths.len() as u64, "tracking");
    // Two frames per thread, within 512 MiB of decoded frames (4K frames on many
    // cores would take gigabytes).
    let frame_bytes = parallax_io::image_size(&paths[0].1).map_or(0, |(w, h)| 8 * w * h);
    let batch =
        ((512usize << 20) / frame_bytes.max(1)).clamp(1, 2 * rayon::current_num_threads().max(1));
    for chunk in paths.chunks(batch) {
        let decoded: Vec<Result<_>> = (chunk.par_iter())
            .map(|(_, p)| load_frame(p, opt.max_image_size))
            .collect();
        for ((name, path), frame) in chunk.iter().zip(decoded) {
            pb.inc(1);
            let (img, w, h, sx, sy) = match frame {
                Ok(f) => f,
                Err(e) => {
                    failures.push((name.clone(), format!("{e:#}")));
                    continue;
                }
            };
            let corners = tracker
                .push(img)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
            lost += corners.lost;
            rejected += corners.rejected;
            visit(TrackedFrame {
                name,
                path,
                size: (w, h),
                scale: (sx, sy),
                corners,
            })?;
        }
    }
    pb.finish_and_clear();
    Ok(SequenceRun {
        failures,
        lost,
        rejected,
    })
}

/// Tracks corners of every frame of `image_dir` (in name order) into the
/// database, or reuses what it holds for these frames and options; then gives the
/// keyframes that lack them their SIFT features.
pub fn track_frames(image_dir: &Path, database: &Path, opt: &VideoOptions) -> Result<TrackingRun> {
    let (paths, not_images) = list_frames(image_dir)?;
    let sources: Vec<(String, String)> = paths
        .par_iter()
        .map(|(n, p)| {
            (
                n.clone(),
                parallax_io::file_fingerprint(p).unwrap_or_default(),
            )
        })
        .collect();
    let settings = fingerprint(opt, &sources);
    let mut db = Database::open(database)?;
    // Every frame stored with these settings: nothing to track.
    let mut stored = Vec::new();
    let mut missing = Vec::new();
    for ((name, source), (_, path)) in sources.iter().zip(&paths) {
        let tracks = match db.image_with_features(name, &settings, source)? {
            Some(id) => db.frame_tracks(id)?,
            None => None,
        };
        match tracks {
            Some(t) => stored.push((name.clone(), t)),
            None => missing.push((name.clone(), path.clone())),
        }
    }
    // A frame that is not stored because it cannot be read was a gap when the
    // frames were tracked, and is one again: the rest resume.
    // (The first frame that reads means tracking again: the search stops there.)
    let resumable =
        stored.len() >= 2 && !(missing.par_iter()).any(|(_, p)| parallax_io::load_gray(p).is_ok());
    let gaps: Vec<(String, String)> = if resumable {
        (missing.iter())
            .filter_map(|(n, p)| {
                (parallax_io::load_gray(p).err()).map(|e| (n.clone(), format!("{e:#}")))
            })
            .collect()
    } else {
        Vec::new()
    };
    let mut run = TrackingRun {
        features: FeatureRun {
            extracted: 0,
            reused: 0,
            failures: Vec::new(),
            not_images,
        },
        frames: Vec::new(),
        tracked_now: !resumable,
        lost: 0,
        rejected: 0,
        keyframes: Vec::new(),
        keyframes_described_now: 0,
    };
    let source_of: HashMap<&str, &str> = sources
        .iter()
        .map(|(n, s)| (n.as_str(), s.as_str()))
        .collect();
    if !run.tracked_now {
        run.features.reused = stored.len();
        run.features.failures = gaps;
        run.frames = stored;
    } else {
        let seq = track_sequence(&paths, opt, |frame| {
            let keypoints = (frame.corners.positions.iter())
                .map(|&(x, y)| Keypoint {
                    x: (x as f64 * frame.scale.0) as f32,
                    y: (y as f64 * frame.scale.1) as f32,
                    // Harris's integration scale, in the file's pixels.
                    scale: (opt.tracker.harris.integration_sigma as f64
                        * frame.scale.0.max(frame.scale.1)) as f32,
                    orientation: 0.0,
                    response: 0.0,
                    shape: ISOTROPIC,
                })
                .collect();
            let features = Features {
                keypoints,
                descriptors: Vec::new(),
            };
            let exif = parallax_io::exif::read_exif(frame.path);
            let (w, h) = frame.size;
            let source = source_of[frame.name];
            let id = db.put_image_features(
                None,
                frame.name,
                w,
                h,
                exif.as_ref(),
                &settings,
                source,
                &features,
            )?;
            db.put_frame_tracks(id, &frame.corners.tracks)?;
            run.features.extracted += 1;
            run.frames
                .push((frame.name.to_string(), frame.corners.tracks));
            Ok(())
        })?;
        run.features.failures = seq.failures;
        run.lost = seq.lost;
        run.rejected = seq.rejected;
        if run.frames.len() < 2 {
            bail!(
                "{}: {} frame(s) could be read; a video needs at least 2 ({})",
                image_dir.display(),
                run.frames.len(),
                run.features
                    .failures
                    .first()
                    .map(|f| f.1.clone())
                    .unwrap_or_default()
            );
        }
    }
    drop(db);
    if opt.keyframe_overlap > 0.0 {
        let tracks: Vec<Vec<TrackId>> = run.frames.iter().map(|f| f.1.clone()).collect();
        run.keyframes = keyframes(&tracks, opt.keyframe_overlap);
        let path_of: HashMap<&str, &Path> = paths
            .iter()
            .map(|(n, p)| (n.as_str(), p.as_path()))
            .collect();
        let todo: Vec<(&str, &Path)> = (run.keyframes.iter())
            .map(|&k| {
                let name = run.frames[k].0.as_str();
                (name, path_of[name])
            })
            .collect();
        run.keyframes_described_now = describe_keyframes(database, &todo, opt)?;
    }
    Ok(run)
}

/// Gives each keyframe (name, path) whose stored keypoints have no descriptors yet
/// its SIFT features, after its corners; returns how many got them. A keyframe
/// whose extraction fails keeps its corners alone, with a warning.
fn describe_keyframes(
    database: &Path,
    keyframes: &[(&str, &Path)],
    opt: &VideoOptions,
) -> Result<usize> {
    let db = Mutex::new(Database::open(database)?);
    let ids: HashMap<String, i64> = (db.lock().unwrap().images()?.into_iter())
        .map(|(id, n, _, _)| (n, id))
        .collect();
    let mut todo = Vec::new();
    {
        let db = db.lock().unwrap();
        for &k in keyframes {
            let id = *ids
                .get(k.0)
                .with_context(|| format!("{}: frame {} is not stored", database.display(), k.0))?;
            if db.descriptor_count(id)? == 0 {
                todo.push((id, k));
            }
        }
    }
    let sift = &opt.keyframe_features;
    let pb = bar(todo.len() as u64, "keyframes");
    // As `features`: one extraction per thread, within 60 % of the memory.
    let budget = extraction_budget();
    let done: Vec<Result<()>> = map_within_memory(
        &todo,
        budget,
        |&(_, (_, path))| {
            parallax_io::image_size(path).map_or(0, |(w, h)| extraction_peak_bytes(w, h, sift))
        },
        |&(id, (_, path))| {
            let e = extract_file(path, sift);
            pb.inc(1);
            let e = e?;
            let mut db = db.lock().unwrap();
            db.add_described_keypoints(id, &e.features)?;
            Ok(())
        },
    );
    pb.finish_and_clear();
    let mut ok = 0;
    for (r, (_, k)) in done.into_iter().zip(&todo) {
        match r {
            Ok(()) => ok += 1,
            Err(e) => eprintln!("warning: keyframe {} keeps its corners alone: {e:#}", k.0),
        }
    }
    Ok(ok)
}

/// Verifies the pairs of frames up to `max_gap` apart that share enough tracks
/// (`parallax_sfm::video::frame_pairs`), with the shared tracks as their putative
/// matches, and the pairs of keyframes (all of them up to
/// [`crate::db_cmds::EXHAUSTIVE_UP_TO`] keyframes, else by image retrieval), with
/// their SIFT matches added; pairs already verified are kept.
pub fn verify_frame_pairs(
    database: &Path,
    run: &TrackingRun,
    max_gap: usize,
    verify: &TwoViewOptions,
    camera_of: &(dyn Fn(&str, usize, usize) -> Option<Camera> + Sync),
) -> Result<FramePairs> {
    let db = Database::open(database)?;
    let by_name: HashMap<String, (i64, usize, usize)> = (db.images()?.into_iter())
        .map(|(id, n, w, h)| (n, (id, w, h)))
        .collect();
    let mut images = Vec::with_capacity(run.frames.len());
    for (name, _) in &run.frames {
        let &(id, w, h) = by_name
            .get(name)
            .with_context(|| format!("{}: frame {name} is not stored", database.display()))?;
        images.push((id, name.clone(), w, h));
    }
    let tracks: Vec<Vec<TrackId>> = run.frames.iter().map(|f| f.1.clone()).collect();
    let mut list = frame_pairs(&tracks, max_gap, verify.min_inliers);
    let along: std::collections::HashSet<(usize, usize)> = list.iter().copied().collect();
    // The keyframes with SIFT features, and their pairs.
    let mut described = Vec::new();
    for &k in &run.keyframes {
        if db.descriptor_count(images[k].0)? > 0 {
            described.push(k);
        }
    }
    let key_images: Vec<_> = described.iter().map(|&k| images[k].clone()).collect();
    let db = Mutex::new(db);
    let key_pairs: Vec<(usize, usize)> = crate::db_cmds::select_pairs(
        &db,
        &key_images,
        &crate::db_cmds::auto_pairs(key_images.len()),
    )?
    .into_iter()
    .map(|(a, b)| (described[a], described[b]))
    .collect();
    list.extend(&key_pairs);
    list.sort_unstable();
    list.dedup();
    // Each pair's matches are made as it is verified, not held for all pairs.
    let given = |i: usize, j: usize| shared_tracks(&tracks[i], &tracks[j]);
    let (now, _) = verify_pairs(&db, &images, &list, verify, camera_of, Some(&given))?;
    let db = db.into_inner().unwrap();
    let mut beyond = 0;
    for &(i, j) in key_pairs.iter().filter(|p| !along.contains(p)) {
        if let Some(r) = db.two_view(images[i].0, images[j].0)? {
            let useful = matches!(r.config.as_str(), "calibrated" | "uncalibrated" | "planar");
            if useful && r.inlier_matches.len() >= verify.min_inliers {
                beyond += 1;
            }
        }
    }
    Ok(FramePairs {
        pairs: list.len(),
        verified_now: now,
        keyframe_pairs: key_pairs.len(),
        links_beyond_tracks: beyond,
    })
}

/// `parallax track FRAMES -o TRACKS.csv`: the 2D tracks alone, for tools that take
/// them (match-moving, optical-flow checks).
#[derive(clap::Args)]
pub struct TrackArgs {
    /// Folder of frames, tracked in name order.
    pub image_dir: PathBuf,
    /// The tracks: a CSV file with one line per corner per frame,
    /// `frame,track,x,y`, in the file's pixels (centre of the top-left pixel at
    /// (0.5, 0.5); subtract 0.5 for OpenCV's convention).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// The most corners tracked at once.
    #[arg(long, default_value_t = 4000)]
    pub max_tracks: usize,
    /// Frames larger than this on their long side are tracked downscaled (0: never).
    #[arg(long, default_value_t = 0)]
    pub max_image_size: usize,
    /// Follow the tracks from frame to frame only, without aligning them again to
    /// their first window (faster; the tracks drift).
    #[arg(long)]
    pub no_anchor: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run_track(a: TrackArgs) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    pool.install(|| track(&a))
}

fn track(a: &TrackArgs) -> Result<()> {
    use std::io::Write;
    let t = std::time::Instant::now();
    let (paths, _) = list_frames(&a.image_dir)?;
    let opt = VideoOptions {
        max_image_size: a.max_image_size,
        tracker: VideoTrackerOptions {
            max_tracks: a.max_tracks.max(1),
            anchored: !a.no_anchor,
            seed: a.seed,
            ..Default::default()
        },
        ..Default::default()
    };
    // Written beside the output and renamed once complete.
    let tmp = parallax_io::temporary_path(&a.output)?;
    let file =
        std::fs::File::create(&tmp).with_context(|| format!("cannot write {}", tmp.display()))?;
    let mut w = std::io::BufWriter::new(file);
    writeln!(w, "frame,track,x,y")?;
    let (mut frames, mut observations) = (0usize, 0usize);
    let mut tracks = std::collections::HashSet::new();
    let result = track_sequence(&paths, &opt, |frame| {
        for (&(x, y), &id) in frame.corners.positions.iter().zip(&frame.corners.tracks) {
            let (x, y) = (x as f64 * frame.scale.0, y as f64 * frame.scale.1);
            writeln!(w, "{},{id},{x:.4},{y:.4}", frame.name)?;
            tracks.insert(id);
        }
        frames += 1;
        observations += frame.corners.positions.len();
        Ok(())
    })
    .and_then(|r| {
        w.flush()?;
        Ok(r)
    });
    let SequenceRun {
        failures,
        lost,
        rejected,
    } = match result {
        Ok(r) => r,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    drop(w);
    std::fs::rename(&tmp, &a.output)
        .with_context(|| format!("cannot write {}", a.output.display()))?;
    for (name, why) in &failures {
        eprintln!("warning: skipped {name}: {why}");
    }
    println!(
        "track: {frames} frames, {} tracks, {observations} observations ({:.1} frames per track); lost {lost} in tracking (flat, out of the frame, forward–backward or first-window mismatch), {rejected} by the epipolar check; {:.1} s; {}",
        tracks.len(),
        observations as f64 / tracks.len().max(1) as f64,
        t.elapsed().as_secs_f64(),
        a.output.display()
    );
    Ok(())
}
