//! `parallax reconstruct IMAGE_DIR -o OUT_DIR`: the whole pipeline — features,
//! matching, verification, incremental mapping with bundle adjustment, export.

use crate::db_cmds::{extract_all, match_all};
use crate::extract::ExtractOptions;
use crate::FirstOctave;
use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::Vector2;
use parallax_geometry::{Camera, CameraModel, Rigid3};
use parallax_io::colmap::{ColmapImage, ColmapModel, ColmapPoint};
use parallax_io::Database;
use parallax_sfm::{
    build_tracks, incremental_mapping, same_position_representatives, Configuration, MapperImage,
    MapperOptions, Reconstruction, VerifiedPair,
};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Args)]
pub struct ReconstructArgs {
    pub image_dir: PathBuf,
    /// Output folder: database, sparse/N models, points.ply, summary.json.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Known intrinsics of all images (held fixed): `MODEL:p1,p2,...` in COLMAP's
    /// parameter order (e.g. PINHOLE:fx,fy,cx,cy), or a calibration file: OpenCV's
    /// YAML or XML (`camera_matrix`, `distortion_coefficients`), ROS `camera_info`,
    /// a Kalibr camchain with one camera, a COLMAP `cameras.txt` with one camera, or a
    /// 3x3 matrix. OpenCV's pixel convention is converted; a file's camera is scaled
    /// for a resized copy of the photos it was calibrated on. For a rig whose
    /// cameras each have a subfolder, repeat it as `--camera FOLDER=CAMERA`, one for
    /// each subfolder (e.g. `--camera left=left.yml --camera right=camchain.yaml#cam1`):
    /// each folder is then its own camera, held fixed, and the images in no given
    /// folder get their cameras estimated as without `--camera` (a rig whose other
    /// cameras are not calibrated).
    #[arg(long, value_parser = crate::parse_given_camera)]
    pub camera: Vec<crate::GivenCamera>,
    /// Which images share a camera (one set of intrinsics): `auto` (the default: one
    /// per device, image size and EXIF focal length, so a zoom's settings differ),
    /// `single` (all images, even when their sizes differ), `per-folder` (one per
    /// subfolder and image size, as for the cameras of a rig each in its own folder)
    /// or `per-image` (every image its own, as for photos from many unknown cameras).
    #[arg(long, value_enum, default_value_t = CameraGrouping::Auto)]
    pub cameras: CameraGrouping,
    /// The same as `--cameras single`.
    #[arg(long, conflicts_with = "cameras")]
    pub single_camera: bool,
    #[arg(long, default_value_t = 0)]
    pub max_image_size: usize,
    #[arg(long, default_value_t = 8192)]
    pub max_features: usize,
    /// SIFT's first octave: `auto` (the default: -1, the image upsampled by 2, for
    /// images up to 2000 px on the long side, else 0), or an octave from -1 (finer,
    /// more features, 4x the work) to 3 (coarser).
    #[arg(long, default_value = "auto", value_parser = crate::parse_first_octave)]
    pub first_octave: FirstOctave,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Which image pairs to match: `auto` (every pair up to 100 images; beyond,
    /// each image with its 30 most similar by image retrieval and its 5 successors
    /// by name, then up to 10 per image closing triangles of verified pairs), or a
    /// spec as for `parallax match --pairs`: `exhaustive`, `sequential[:overlap]`,
    /// `retrieval[:neighbours]`, `transitive[:per_image]`, joined by `+`.
    #[arg(long, default_value = "auto")]
    pub pairs: String,
    /// Rounds of guided matching per verified pair (default 0, off: on repeated
    /// texture it adds epipolar-consistent wrong matches that cost accuracy).
    #[arg(long, default_value_t = 0)]
    pub guided_rounds: usize,
    /// Without --camera: keep the principal point at the image centre (`fixed`) or
    /// refine it with a prior that keeps it near the centre unless the views put it
    /// well away, as in a cropped photo (`refined`, the default).
    #[arg(long, value_enum, default_value_t = PrincipalPoint::Refined)]
    pub principal_point: PrincipalPoint,
    /// Without --camera: the camera model to estimate, or `auto` to fit SIMPLE_PINHOLE,
    /// PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, SIMPLE_RADIAL_FISHEYE and RADIAL_FISHEYE
    /// and keep the simplest that explains the data (Bayesian information criterion).
    /// PINHOLE, OPENCV, FULL_OPENCV, OPENCV_FISHEYE and FOV are grown with one focal
    /// (as SIMPLE_PINHOLE, RADIAL, RADIAL, RADIAL_FISHEYE and RADIAL_FISHEYE) and
    /// fitted once the model is finished.
    #[arg(long, default_value = "auto", value_parser = parse_camera_model)]
    pub camera_model: CameraModelChoice,
    /// Without --camera: reconstruct projectively first (canonical cameras from F,
    /// DLT resection, projective bundle adjustment), upgrade to metric by the
    /// absolute dual quadric, then continue with the metric mapper and its
    /// adjustment. Falls back to the metric route when the upgrade fails. Without
    /// this flag the route is still tried when no focal prior is known (no EXIF,
    /// no self-calibration), and kept only where it does better.
    #[arg(long)]
    pub projective: bool,
    /// Without --camera: also measure each focal's and principal point's spread by
    /// a jackknife over the registered images (the model re-adjusted without each
    /// of up to 12 groups of images), an uncertainty that does not take the images'
    /// errors as independent (`focal_jackknife_uncertainty` and
    /// `principal_point_jackknife_px` in summary.json; one adjustment per group, so
    /// mapping takes longer).
    #[arg(long)]
    pub focal_jackknife: bool,
    /// Refine the keypoints of every 3D point by aligning their image patches to
    /// the finest-scale one (Lucas–Kanade under the point's local plane), then
    /// adjust again: `true` or `false` (the default: on the Strecha sets it lowers
    /// the reprojection error by 6 % but leaves the camera errors as they are, at
    /// 1 s more per 8 full-resolution images).
    #[arg(long, default_value_t = false, action = clap::ArgAction::Set)]
    pub refine_keypoints: bool,
    /// The images are the frames of a video, in name order: corners are tracked
    /// from frame to frame (Shi–Tomasi corners followed by pyramidal Lucas–Kanade,
    /// each step checked against the fundamental matrices of nearby frames) instead
    /// of SIFT features matched between pairs, and the pairs of frames up to
    /// --video-max-gap apart that share tracks are verified. Keyframes get SIFT
    /// features too, matched between keyframes: they link frames that no track
    /// joins and close loops. Much faster on video, with longer tracks; the frames
    /// must share one size. Not for photos taken far apart (wide baselines).
    #[arg(long, conflicts_with = "pairs")]
    pub video: bool,
    /// With --video: the most corners tracked at once. Mapping time grows faster
    /// than the corners: 4000 on a rendered 120-frame orbit took 2.3x the time of
    /// 2000 (mapping 2.9x) for centres 8 % closer to the truth.
    #[arg(long, default_value_t = 2000)]
    pub max_tracks: usize,
    /// With --video: frames up to this many apart are paired.
    #[arg(long, default_value_t = 64)]
    pub video_max_gap: usize,
    /// With --video: a frame that keeps fewer than this fraction of the last
    /// keyframe's tracks is a keyframe (the first and last frames are too); 0: no
    /// keyframes, tracks alone (no loop closed).
    #[arg(long, default_value_t = 0.5, value_parser = parse_fraction)]
    pub video_keyframe_overlap: f64,
}

/// A fraction from 0 to 1.
fn parse_fraction(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (0.0..=1.0).contains(&v) => Ok(v),
        _ => Err(format!("'{s}': expected a fraction from 0 to 1")),
    }
}

/// `--camera-model`: chosen from the data, or a COLMAP model name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraModelChoice(pub Option<CameraModel>);

fn parse_camera_model(s: &str) -> Result<CameraModelChoice, String> {
    if s.eq_ignore_ascii_case("auto") {
        return Ok(CameraModelChoice(None));
    }
    s.parse::<CameraModel>()
        .map(|m| CameraModelChoice(Some(m)))
        .map_err(|e| e.to_string())
}

/// Where the focal length a camera starts from came from (`summary.json`'s
/// `focal_priors[].source`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum FocalPrior {
    Given,
    Exif(parallax_io::exif::FocalSource),
    SelfCalibration { pairs: usize },
    Default,
}

impl std::fmt::Display for FocalPrior {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FocalPrior::Given => write!(f, "given (--camera)"),
            FocalPrior::Exif(s) => write!(f, "{}", s.name()),
            FocalPrior::SelfCalibration { pairs } => write!(f, "self_calibration ({pairs} pairs)"),
            FocalPrior::Default => write!(f, "default (1.2 max(w, h))"),
        }
    }
}

/// Which images share a camera, see [`ReconstructArgs::cameras`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CameraGrouping {
    Auto,
    Single,
    PerFolder,
    PerImage,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PrincipalPoint {
    Fixed,
    Refined,
}

/// `--camera-model auto` on every model of `mapped`: each camera's model chosen and
/// fitted, a model grown as perspective readjusted through a fisheye chosen for it.
/// Returns `summary.json`'s `camera_model.selection` and the lines that say what
/// was chosen for the primary model.
fn select_camera_models(
    mapped: &mut parallax_sfm::MapperReport,
    images: &[MapperImage],
    tracks: &[parallax_sfm::Track],
    mopt: &MapperOptions,
) -> (Vec<serde_json::Value>, Vec<String>) {
    let mut model_selection = Vec::new();
    let mut lines = Vec::new();
    for (k, m) in mapped.models.iter_mut().enumerate() {
        let grown: Vec<CameraModel> = m.cameras.iter().map(|c| c.model).collect();
        let sel =
            parallax_sfm::select_camera_model(m, images, &parallax_sfm::AUTO_CANDIDATES, mopt);
        // A fisheye model chosen for a model grown with a perspective camera: its
        // observations were filtered, and its tracks completed, through a mapping
        // that could not follow the lens towards the edges. Completed, filtered
        // and adjusted again through the chosen one.
        let readjusted =
            (m.cameras.iter().zip(&grown)).any(|(c, g)| c.model.is_fisheye() != g.is_fisheye());
        if readjusted {
            *m = parallax_sfm::readjust(images, tracks, mopt, m.clone());
        }
        let used: Vec<usize> = (0..sel.cameras.len())
            .filter(|&c| sel.cameras[c].observations > 0 && !sel.cameras[c].held)
            .collect();
        let names: Vec<&str> = used.iter().map(|&c| sel.chosen(c).model.name()).collect();
        let uniform = names.windows(2).all(|w| w[0] == w[1]);
        if k == 0 {
            let among = (sel.fits.iter().map(|f| f.model.name()))
                .collect::<Vec<_>>()
                .join(", ");
            for &c in &used {
                let s = &sel.cameras[c];
                let chosen = sel.chosen(c);
                let whose = if used.len() > 1 {
                    format!(" for camera {} ({} observations)", c + 1, s.observations)
                } else {
                    String::new()
                };
                lines.push(format!(
                    "camera model{whose}: {} chosen by BIC among {among} (inlier RMSE {:.4} px)",
                    chosen.model.name(),
                    chosen.inlier_rmse_px
                ));
                for f in &s.fits {
                    if let Some(why) = &f.excluded {
                        lines.push(format!(
                            "camera model{whose}: {} not chosen: {why}",
                            f.model.name()
                        ));
                    }
                }
            }
        }
        let fits_json = |fits: &[parallax_sfm::CameraModelFit]| {
            fits.iter().map(|f| json!({"camera_model": f.model.name(), "parameters": f.parameters, "rmse_px": f.rmse_px, "inlier_rmse_px": f.inlier_rmse_px, "bic": f.bic, "excluded": f.excluded})).collect::<Vec<_>>()
        };
        model_selection.push(json!({
            "model": format!("sparse/{k}"),
            "chosen": if uniform { names.first().copied() } else { Some("mixed") },
            "readjusted": readjusted,
            "fits": fits_json(&sel.fits),
            "cameras": used.iter().map(|&c| json!({
                "camera": c + 1,
                "observations": sel.cameras[c].observations,
                "chosen": sel.chosen(c).model.name(),
                "fits": fits_json(&sel.cameras[c].fits),
            })).collect::<Vec<_>>(),
        }));
    }
    (model_selection, lines)
}

/// The index into `cameras` (the `--camera` values) of each image of `images`
/// (id, name, width, height), by name, each camera checked against the sizes of
/// its images. A camera without a folder stands alone; with folders, each image
/// lies in one folder at most, and those in none get their camera estimated.
fn given_cameras<'a>(
    cameras: &[crate::GivenCamera],
    images: &'a [(i64, String, usize, usize)],
) -> Result<std::collections::HashMap<&'a str, usize>> {
    let mut of = std::collections::HashMap::new();
    if cameras.is_empty() {
        return Ok(of);
    }
    if cameras.len() > 1 && cameras.iter().any(|g| g.folder.is_none()) {
        bail!("--camera without a folder gives the camera of every image: give it once, or one --camera FOLDER=CAMERA for each subfolder");
    }
    for (k, g) in cameras.iter().enumerate() {
        let mine: Vec<&(i64, String, usize, usize)> =
            images.iter().filter(|i| g.covers(&i.1)).collect();
        let flag = match &g.folder {
            Some(f) => format!("--camera {f}="),
            None => "--camera".to_string(),
        };
        if mine.is_empty() {
            bail!(
                "{flag}: no image lies in folder '{}'",
                g.folder.as_deref().unwrap_or("")
            );
        }
        for i in &mine {
            if let Some(&other) = of.get(i.1.as_str()) {
                bail!(
                    "{}: in two folders of --camera ('{}' and '{}')",
                    i.1,
                    cameras[other].folder.as_deref().unwrap_or(""),
                    g.folder.as_deref().unwrap_or("")
                );
            }
            of.insert(i.1.as_str(), k);
        }
        crate::given_camera_for(&g.camera, mine.iter().map(|i| (i.1.as_str(), i.2, i.3)))
            .map_err(|e| anyhow::anyhow!("{}", e.to_string().replacen("--camera", &flag, 1)))?;
    }
    Ok(of)
}

/// A given camera in `summary.json`: as read, its folder, size, and whether it was
/// scaled to its photos.
fn given_camera_json(
    g: &crate::GivenCamera,
    images: &[(i64, String, usize, usize)],
) -> serde_json::Value {
    let c = &g.camera;
    let scaled = images.iter().any(|i| {
        g.covers(&i.1) && c.width > 0 && (i.2, i.3) != (c.width as usize, c.height as usize)
    });
    json!({"folder": g.folder, "model": c.model.name(), "params": c.params(), "size": (c.width > 0).then_some([c.width, c.height]), "scaled_to_the_photos": scaled})
}

/// COLMAP's default for unknown intrinsics: focal 1.2 max(w, h), principal point at
/// the centre, no distortion yet (SIMPLE_RADIAL, refined by bundle adjustment).
fn default_camera(w: usize, h: usize) -> Camera {
    let f = 1.2 * w.max(h) as f64;
    Camera::new(
        CameraModel::SimpleRadial,
        w as u32,
        h as u32,
        &[f, w as f64 / 2.0, h as f64 / 2.0, 0.0],
    )
    .expect("valid default camera")
}

pub fn run(a: ReconstructArgs) -> Result<()> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    pool.install(|| reconstruct(&a)).map(|_| ())
}

/// An estimated focal counts as determined by the model's observations when its
/// relative standard deviation under independent and smooth per-image errors
/// ([`parallax_sfm::IntrinsicsUncertainty::focal_total`]) is at most this.
const MAX_FOCAL_UNCERTAINTY: f64 = 0.01;

/// An estimated principal point counts as determined by the model's observations
/// when both its coordinates' standard deviations under independent and smooth
/// per-image errors ([`parallax_sfm::IntrinsicsUncertainty::principal_point_total`],
/// the prior counted) are at most this fraction of its prior's: the views then
/// carry at least three quarters of the information that fixes it, the prior the
/// rest.
const PRINCIPAL_POINT_DETERMINED: f64 = 0.5;

/// The standard deviation (pixels) of the prior that holds `cam`'s principal point.
fn principal_point_prior_px(cam: &Camera, mopt: &MapperOptions) -> f64 {
    mopt.principal_point_prior * cam.width.max(cam.height) as f64
}

/// Whether principal-point standard deviations `pp` say the views fix it
/// ([`PRINCIPAL_POINT_DETERMINED`]).
fn principal_point_determined(pp: &[f64; 2], cam: &Camera, mopt: &MapperOptions) -> bool {
    let prior = principal_point_prior_px(cam, mopt);
    pp.iter().all(|&s| s <= PRINCIPAL_POINT_DETERMINED * prior)
}

/// Whether the views fix a camera's intrinsics as [`parallax_sfm::intrinsics_uncertainty`]
/// measured them: the focal, and the principal point where it is estimated.
///
/// A principal point counts as fixed only where the focal is. Views that leave the
/// focal free lie in a configuration critical for self-calibration (parallel optical
/// axes, as in a survey looking straight down; Sturm 1997), and over flat ground they
/// leave the principal point free as well: it trades with the positions. What the
/// formal covariance still finds there comes from the points' own depth noise, which
/// it counts as relief (the rendered survey of `parallax demo --survey`: ±0.9 / ±1.5 px
/// for a principal point 7.1 px off).
struct IntrinsicsDetermined {
    focal: bool,
    principal_point: Option<bool>,
}

impl IntrinsicsDetermined {
    fn of(u: &parallax_sfm::IntrinsicsUncertainty, cam: &Camera, mopt: &MapperOptions) -> Self {
        let focal = u.focal_total() <= MAX_FOCAL_UNCERTAINTY;
        Self {
            focal,
            principal_point: u
                .principal_point_total()
                .map(|pp| focal && principal_point_determined(&pp, cam, mopt)),
        }
    }
}

/// A camera whose focal prior is the default (1.2 max(w, h)) is held at it only
/// where its views fix the focal worse than this (relative standard deviation under
/// independent and smooth per-image errors,
/// [`parallax_sfm::IntrinsicsUncertainty::focal_total`]), which is where they leave
/// it unbounded: that prior is typically tens of percent off (a phone's 26 mm
/// equivalent is 0.72 max(w, h), an ultra-wide's half that, a telephoto's several
/// times it), and a focal the views fix to ±30 % is still the better guess. Measured
/// on `bench/plane_survey.py`'s surveys: looking straight down, unbounded (formally
/// ±3.1 %), the focal 115 % off left free and 36.5 % held; through a 3000 px telephoto
/// tilted by up to 0.3°, ±30 % (formally ±2.9 %), 6.1 % off left free and 59 % held.
/// An EXIF or self-calibrated prior, good to a few percent, is held wherever the
/// focal is not determined.
const DEFAULT_PRIOR_HELD_UNCERTAINTY: f64 = 0.5;

/// Holds at its prior each camera of `model` whose focal its views leave free
/// (`sigmas`, [`IntrinsicsDetermined`]; for the default prior, beyond
/// [`DEFAULT_PRIOR_HELD_UNCERTAINTY`]): the focal at the prior's value, the
/// principal point at the image centre; then adjusts the model again with those
/// held ([`MapperOptions::focal_held`]) and the distortion refined. Returns which
/// cameras were held.
///
/// Such views lie in a configuration critical for self-calibration, where the
/// estimate drifts along the valley the views leave flat, pulled by whatever
/// their small systematic errors favour, while the formal uncertainty, taken at
/// the drifted estimate, is a lower bound (the survey of `bench/plane_survey.py`
/// looking straight down: 115 % off for ±3.1 %, unbounded under smooth per-image
/// errors). The prior is at least as good a guess and, held, leaves the poses and
/// points consistent with it: on that survey the centres come 25.7 → 9.1 mm from the
/// truth with the default prior; with an EXIF one, 5.9 → 2.8 mm (session 26's
/// aliased renders).
fn hold_uncalibrated_cameras(
    model: &mut Reconstruction,
    sigmas: &[Option<parallax_sfm::IntrinsicsUncertainty>],
    priors: &[(f64, FocalPrior)],
    images: &[MapperImage],
    tracks: &[parallax_sfm::Track],
    mopt: &MapperOptions,
) -> Vec<bool> {
    let held: Vec<bool> = (model.cameras.iter().zip(sigmas).enumerate())
        .map(|(c, (cam, u))| {
            mopt.refines_camera(c)
                && u.as_ref().is_some_and(|u| {
                    !IntrinsicsDetermined::of(u, cam, mopt).focal
                        && (priors[c].1 != FocalPrior::Default
                            || u.focal_total().is_nan()
                            || u.focal_total() > DEFAULT_PRIOR_HELD_UNCERTAINTY)
                })
        })
        .collect();
    if !held.contains(&true) {
        return held;
    }
    let mut start = model.clone();
    for (c, cam) in start.cameras.iter_mut().enumerate() {
        if !held[c] {
            continue;
        }
        cam.set_focal(priors[c].0);
        cam.set_principal_point(Vector2::new(cam.width as f64, cam.height as f64) / 2.0);
    }
    let hopt = MapperOptions {
        focal_held: held.clone(),
        ..mopt.clone()
    };
    *model = parallax_sfm::readjust(images, tracks, &hopt, start);
    held
}

/// Standard deviations of distortion parameters as a JSON object by name, null
/// where the views do not determine one.
fn distortion_json(sigmas: &[(&str, f64)]) -> serde_json::Value {
    serde_json::Value::Object(
        sigmas
            .iter()
            .map(|&(n, s)| (n.to_string(), json!(s.is_finite().then_some(s))))
            .collect(),
    )
}

/// Groups of images `--focal-jackknife` leaves out in turn (images dealt round
/// robin): one adjustment each.
const JACKKNIFE_GROUPS: usize = 12;

/// The primary model of a run: registered images by name with their poses and
/// cameras (as estimated, or as given).
pub struct PrimaryModel {
    pub poses: Vec<(String, Rigid3)>,
    pub cameras: Vec<(String, Camera)>,
    pub num_points: usize,
    pub mean_reprojection_error_px: f64,
}

/// Runs the pipeline and writes the outputs; returns the primary model, if any.
pub fn reconstruct(a: &ReconstructArgs) -> Result<Option<PrimaryModel>> {
    let t_all = Instant::now();
    // A bad pair spec is reported before any work.
    let requested_pairs = if a.pairs == "auto" {
        None
    } else {
        Some(crate::db_cmds::parse_pairs(&a.pairs)?)
    };
    std::fs::create_dir_all(&a.output)
        .with_context(|| format!("cannot create {}", a.output.display()))?;
    let db_path = a.output.join("database.db");
    let opt = ExtractOptions {
        max_image_size: a.max_image_size,
        sift: parallax_features::SiftOptions {
            max_features: a.max_features.max(1),
            first_octave: a.first_octave.0,
            ..Default::default()
        },
    };
    let video_opt = crate::video::VideoOptions {
        max_image_size: a.max_image_size,
        tracker: parallax_sfm::video::VideoTrackerOptions {
            max_tracks: a.max_tracks.max(1),
            seed: a.seed,
            ..Default::default()
        },
        max_gap: a.video_max_gap.max(1),
        keyframe_overlap: a.video_keyframe_overlap,
        keyframe_features: opt.clone(),
    };
    // 1. Features: SIFT, or corners tracked through the frames of a video.
    let t = Instant::now();
    let tracking = if a.video {
        Some(crate::video::track_frames(
            &a.image_dir,
            &db_path,
            &video_opt,
        )?)
    } else {
        None
    };
    let fr = match &tracking {
        Some(run) => run.features.clone(),
        None => extract_all(&a.image_dir, &db_path, &opt)?,
    };
    for (_, why) in &fr.failures {
        eprintln!("warning: skipped: {why}");
    }
    let t_features = t.elapsed().as_secs_f64();
    // 2. Matching and verification.
    let t = Instant::now();
    let db = Database::open(&db_path)?;
    let listed: Vec<String> = parallax_io::list_images(&a.image_dir)?
        .iter()
        .map(|p| parallax_io::image_name(&a.image_dir, p))
        .collect();
    let stored = db.images()?;
    // By name, not by id: ids follow the (parallel) order of extraction.
    let mut images_db: Vec<(i64, String, usize, usize)> = stored
        .into_iter()
        .filter(|i| listed.contains(&i.1))
        .collect();
    images_db.sort_by(|a, b| a.1.cmp(&b.1));
    if images_db.len() < 2 {
        bail!(
            "{}: {} usable image(s); a reconstruction needs at least 2",
            a.image_dir.display(),
            images_db.len()
        );
    }
    // The given camera of each image (by name), checked against its size.
    let given = given_cameras(&a.camera, &images_db)?;
    // Every camera given, or some: a rig whose other cameras are estimated.
    let known = !a.camera.is_empty() && given.len() == images_db.len();
    let some_given = !given.is_empty();
    let mut estimated_folders: Vec<&str> = (images_db.iter())
        .filter(|i| some_given && !given.contains_key(i.1.as_str()))
        .map(|i| i.1.rsplit_once('/').map_or(".", |(f, _)| f))
        .collect();
    estimated_folders.dedup();
    if !estimated_folders.is_empty() {
        println!(
            "cameras: given for {} folder(s); estimated for the images in {}",
            a.camera.len(),
            estimated_folders
                .iter()
                .map(|f| format!("'{f}'"))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let cam_of = |name: &str, w: usize, h: usize| -> Option<Camera> {
        Some(
            given
                .get(name)
                .map(|&g| {
                    (a.camera[g].camera)
                        .for_image_size(w as u32, h as u32)
                        .expect("sizes checked above")
                })
                .unwrap_or_else(|| match a.camera_model.0 {
                    Some(m) => parallax_sfm::convert_camera(
                        &default_camera(w, h),
                        parallax_sfm::growth_model(m),
                    ),
                    None => default_camera(w, h),
                }),
        )
    };
    drop(db);
    let pair_choice =
        requested_pairs.unwrap_or_else(|| crate::db_cmds::auto_pairs(images_db.len()));
    let verify = parallax_sfm::TwoViewOptions {
        guided_rounds: a.guided_rounds,
        focal_known: known,
        ..Default::default()
    };
    let (verified_now, video_pairs) = match &tracking {
        Some(run) => {
            let pairs = crate::video::verify_frame_pairs(
                &db_path,
                run,
                video_opt.max_gap,
                &verify,
                &cam_of,
            )?;
            (pairs.verified_now, Some(pairs))
        }
        None => (match_all(&db_path, &pair_choice, &verify, &cam_of)?.0, None),
    };
    let t_matching = t.elapsed().as_secs_f64();
    // 3. Mapping.
    let t = Instant::now();
    let db = Database::open(&db_path)?;
    let mut images = Vec::with_capacity(images_db.len());
    let mut cameras: Vec<Camera> = Vec::new();
    // One camera per device, image size and focal length (zooms differ), unless told:
    // the sixth field is the folder or the image of `--cameras per-folder|per-image`.
    // Given cameras are grouped by their `--camera` (the last field) and image size.
    type DeviceKey = (
        usize,
        usize,
        Option<String>,
        Option<String>,
        Option<u64>,
        Option<String>,
        Option<usize>,
    );
    let grouping = if a.single_camera {
        CameraGrouping::Single
    } else {
        a.cameras
    };
    let mut camera_of_key: Vec<(DeviceKey, usize)> = Vec::new();
    // With `--single-camera`: the one camera of the images whose camera is estimated.
    let mut single_camera: Option<usize> = None;
    // Per camera: the focal prior and where it came from.
    let mut priors: Vec<(f64, FocalPrior)> = Vec::new();
    // The mapper's track extension compares descriptors: they stay in memory (128
    // bytes per keypoint) unless they would take more than a quarter of it.
    let mut descriptor_bytes = 0usize;
    let descriptor_budget = crate::extract::available_memory().map_or(usize::MAX, |m| m / 4);
    let mut descriptors_dropped = false;
    for (id, name, w, h) in &images_db {
        let f = db.features(*id)?;
        // A video keyframe's descriptors cover its SIFT features alone: the
        // track extension needs one per keypoint, so they are not kept.
        let kept = f.fully_described();
        if kept {
            descriptor_bytes += f.descriptors.len();
        }
        let descriptors = if !kept {
            Vec::new()
        } else if descriptor_bytes <= descriptor_budget {
            f.descriptors
        } else {
            if !descriptors_dropped {
                eprintln!(
                    "warning: the descriptors of {} images would take more than a quarter of the memory: tracks are not extended by guided matching",
                    images_db.len()
                );
                descriptors_dropped = true;
                images
                    .iter_mut()
                    .for_each(|im: &mut MapperImage| im.descriptors = Vec::new());
            }
            Vec::new()
        };
        let exif = db.exif(*id)?;
        let given_camera = given.get(name.as_str()).copied();
        let key: DeviceKey = if given_camera.is_some() {
            (*w, *h, None, None, None, None, given_camera)
        } else {
            (
                *w,
                *h,
                exif.make.clone(),
                exif.model.clone(),
                exif.focal_length_mm.map(|f| (f * 100.0).round() as u64),
                match grouping {
                    CameraGrouping::PerFolder => Some(
                        name.rsplit_once('/')
                            .map_or("", |(folder, _)| folder)
                            .to_string(),
                    ),
                    CameraGrouping::PerImage => Some(name.clone()),
                    CameraGrouping::Auto | CameraGrouping::Single => None,
                },
                None,
            )
        };
        let found = camera_of_key.iter().find(|(k, _)| *k == key).map(|e| e.1);
        let is_given = given_camera.is_some();
        let single = (grouping == CameraGrouping::Single && !is_given)
            .then_some(single_camera)
            .flatten();
        let cam_index = if let Some(c) = single {
            c
        } else if let Some(c) = found {
            c
        } else {
            let mut cam = cam_of(name, *w, *h).unwrap();
            if !is_given {
                single_camera = Some(cameras.len());
            }
            let source = if is_given {
                FocalPrior::Given
            } else if let Some((fp, src)) = parallax_io::exif::focal_prior_px(&exif, *w, *h) {
                cam.set_focal(fp);
                FocalPrior::Exif(src)
            } else {
                FocalPrior::Default
            };
            priors.push((cam.mean_focal(), source));
            cameras.push(cam);
            camera_of_key.push((key, cameras.len() - 1));
            cameras.len() - 1
        };
        images.push(MapperImage {
            name: name.clone(),
            camera: cam_index,
            scales: f.keypoints.iter().map(|k| k.scale as f64).collect(),
            shapes: f
                .keypoints
                .iter()
                .map(|k| k.shape.map(|v| v as f64))
                .collect(),
            keypoints: f
                .keypoints
                .iter()
                .map(|k| Vector2::new(k.x as f64, k.y as f64))
                .collect(),
            descriptors,
        });
    }
    let mut pairs = Vec::new();
    let mut pairs_f = Vec::new();
    for i in 0..images_db.len() {
        for j in i + 1..images_db.len() {
            let Some(r) = db.two_view(images_db[i].0, images_db[j].0)? else {
                continue;
            };
            let configuration = match r.config.as_str() {
                "calibrated" => Configuration::Calibrated,
                "uncalibrated" => Configuration::Uncalibrated,
                "planar" => Configuration::Planar,
                "panoramic" => Configuration::Panoramic,
                "degenerate" => Configuration::Degenerate,
                _ => Configuration::Unrelated,
            };
            let pose = r.r.zip(r.t).map(|(rm, t)| {
                Rigid3::from_rt(
                    &nalgebra::Matrix3::from_row_slice(&rm),
                    &nalgebra::Vector3::new(t[0], t[1], t[2]),
                )
            });
            if let Some(f) = r.f.filter(|_| {
                matches!(
                    configuration,
                    Configuration::Calibrated | Configuration::Uncalibrated
                ) && r.inlier_matches.len() >= 50
            }) {
                pairs_f.push((i, j, nalgebra::Matrix3::from_row_slice(&f)));
            }
            pairs.push(VerifiedPair {
                i,
                j,
                inliers: r.inlier_matches,
                configuration,
                pose,
                median_triangulation_angle_deg: None,
            });
        }
    }
    // Photos of one size and device without an EXIF focal share a camera; where
    // their fundamental matrices say a zoom was turned between them, each focal
    // gets a camera of its own (not for video frames, nor with `--cameras single`).
    let mut camera_splits = Vec::new();
    let splittable = !known
        && tracking.is_none()
        && matches!(grouping, CameraGrouping::Auto | CameraGrouping::PerFolder);
    for c in 0..if splittable { cameras.len() } else { 0 } {
        if priors[c].1 != FocalPrior::Default {
            continue;
        }
        let members: Vec<usize> = (0..images.len())
            .filter(|&k| images[k].camera == c)
            .collect();
        let mut local = vec![usize::MAX; images.len()];
        members.iter().enumerate().for_each(|(l, &k)| local[k] = l);
        let within: Vec<(usize, usize, nalgebra::Matrix3<f64>)> = (pairs_f.iter())
            .filter(|(i, j, _)| local[*i] != usize::MAX && local[*j] != usize::MAX)
            .map(|(i, j, f)| (local[*i], local[*j], *f))
            .collect();
        let cam = cameras[c].clone();
        let calibration_camera = parallax_sfm::CalibrationCamera {
            principal_point: cam.principal_point(),
            long_side: cam.width.max(cam.height) as f64,
            known_focal: None,
        };
        let groups = parallax_sfm::split_by_focal(
            &calibration_camera,
            members.len(),
            &within,
            &Default::default(),
        );
        if groups.len() < 2 {
            continue;
        }
        let mut described = Vec::new();
        for (g, group) in groups.iter().enumerate() {
            let index = if g == 0 {
                c
            } else {
                cameras.push(cam.clone());
                priors.push(priors[c]);
                cameras.len() - 1
            };
            for &l in &group.images {
                images[members[l]].camera = index;
            }
            described.push(format!(
                "camera {}: {} photo(s){}",
                index + 1,
                group.images.len(),
                group
                    .focal
                    .map_or(String::new(), |f| format!(" near {f:.0} px"))
            ));
            camera_splits.push(json!({
                "from_camera": c + 1,
                "camera": index + 1,
                "images": group.images.iter().map(|&l| images[members[l]].name.clone()).collect::<Vec<_>>(),
                "focal_px": group.focal,
                "cost_shared": group.cost_shared,
                "cost_split": group.cost_split,
            }));
        }
        println!(
            "cameras: the {} photos of camera {} ({}x{}, no EXIF focal) were taken at {} focal lengths, by their fundamental matrices: {} (--cameras single keeps one camera)",
            members.len(),
            c + 1,
            cam.width,
            cam.height,
            groups.len(),
            described.join("; ")
        );
    }
    // Self-calibration of the focal from the view graph where EXIF gave none: all
    // such cameras at once, from the pairs within each and between them, with the
    // cameras of known focal (EXIF) held as anchors.
    let mut self_calibration = Vec::new();
    if !known {
        let calibration_cameras: Vec<parallax_sfm::CalibrationCamera> = cameras
            .iter()
            .zip(&priors)
            .map(|(cam, (focal, source))| parallax_sfm::CalibrationCamera {
                principal_point: cam.principal_point(),
                long_side: cam.width.max(cam.height) as f64,
                known_focal: (*source != FocalPrior::Default).then_some(*focal),
            })
            .collect();
        // x_jᵀ F x_i = 0 for the pair (i, j) of images in name order.
        let calibration_pairs: Vec<parallax_sfm::CameraPairFundamental> = pairs_f
            .iter()
            .map(|(i, j, f)| parallax_sfm::CameraPairFundamental {
                first: images[*i].camera,
                second: images[*j].camera,
                f: *f,
            })
            .collect();
        let estimates = parallax_sfm::focals_from_view_graph(
            &calibration_cameras,
            &calibration_pairs,
            &Default::default(),
        );
        for (c, (cam, est)) in cameras.iter_mut().zip(estimates).enumerate() {
            if priors[c].1 != FocalPrior::Default {
                continue;
            }
            let touching = |p: &&parallax_sfm::CameraPairFundamental| p.first == c || p.second == c;
            let within = calibration_pairs
                .iter()
                .filter(touching)
                .filter(|p| p.first == p.second)
                .count();
            let between = calibration_pairs.iter().filter(touching).count() - within;
            if let Some(e) = &est {
                if e.determined {
                    cam.set_focal(e.focal);
                    priors[c] = (e.focal, FocalPrior::SelfCalibration { pairs: e.pairs });
                }
            }
            self_calibration.push(json!({
                "camera": c + 1,
                "pairs": within + between,
                "pairs_with_other_cameras": between,
                "focal_px": est.as_ref().map(|e| e.focal),
                "cost": est.as_ref().map(|e| e.cost),
                "contrast": est.as_ref().map(|e| e.contrast),
                "relative_uncertainty": est.as_ref().map(|e| e.relative_uncertainty).filter(|u| u.is_finite()),
                "determined": est.as_ref().is_some_and(|e| e.determined),
            }));
        }
    }
    let camera_priors: Vec<serde_json::Value> = priors
        .iter()
        .enumerate()
        .map(|(c, (f, src))| {
            json!({
                "camera": c + 1,
                "focal_px": f,
                "source": src.to_string(),
                "images": images.iter().filter(|im| im.camera == c).map(|im| im.name.clone()).collect::<Vec<_>>(),
            })
        })
        .collect();
    let track_pairs: Vec<(usize, usize, Vec<[u32; 2]>)> = pairs
        .iter()
        .filter(|p| {
            matches!(
                p.configuration,
                Configuration::Calibrated | Configuration::Uncalibrated | Configuration::Planar
            )
        })
        .map(|p| (p.i, p.j, p.inliers.clone()))
        .collect();
    let kps: Vec<Vec<Vector2<f64>>> = images.iter().map(|im| im.keypoints.clone()).collect();
    let tracks = build_tracks(&same_position_representatives(&kps), &track_pairs);
    // Progress: one bar per growth of a model (the metric and projective routes run
    // side by side), images placed out of all.
    let bars = indicatif::MultiProgress::new();
    let num_images = images.len() as u64;
    let growth = |what: &str| {
        let pb = bars.add(crate::db_cmds::bar(num_images, what));
        let observer = pb.clone();
        (
            pb,
            parallax_sfm::MappingProgress::new(move |n| observer.set_position(n as u64)),
        )
    };
    let (metric_bar, metric_progress) = growth("mapping");
    let mopt = MapperOptions {
        progress: metric_progress,
        refine_intrinsics: !known,
        held_cameras: priors.iter().map(|p| p.1 == FocalPrior::Given).collect(),
        refine_principal_point: a.principal_point == PrincipalPoint::Refined,
        seed: a.seed,
        ..Default::default()
    };
    // The projective route: asked for with --projective, or tried where every focal
    // prior is the default (no EXIF, the view graph does not determine the focal)
    // and then kept only if it does better than the metric route (more images
    // registered, or as many at a lower mean reprojection error).
    let mut projective = json!(null);
    let no_prior = priors.iter().all(|p| p.1 == FocalPrior::Default);
    let mut mapped = None;
    if !some_given && (a.projective || no_prior) {
        // Both routes at once when they are to be compared: each is deterministic on
        // its own, so running them side by side changes nothing but the time.
        let ((mut report, from_projective), metric) = rayon::join(
            || {
                let (report, initial) =
                    projective_route(&images, &cameras, &pairs, &tracks, a.seed);
                let continued = initial.map(|initial| {
                    let (bar, progress) = growth("projective");
                    let popt = MapperOptions {
                        progress,
                        ..mopt.clone()
                    };
                    let continued =
                        parallax_sfm::continue_mapping(&images, &pairs, &tracks, &popt, initial);
                    bar.finish_and_clear();
                    continued
                });
                (report, continued)
            },
            || {
                (!a.projective)
                    .then(|| incremental_mapping(&images, &cameras, &pairs, &tracks, &mopt))
            },
        );
        if let Some(from_projective) = from_projective {
            if a.projective {
                mapped = Some(from_projective);
            } else {
                let metric = metric.expect("the metric route ran");
                let score = |r: &parallax_sfm::MapperReport| {
                    r.models.first().map_or((0, f64::INFINITY), |m| {
                        (m.num_registered(), m.mean_reprojection_error(&images))
                    })
                };
                let (sp, sm) = (score(&from_projective), score(&metric));
                let better = sp.0 > sm.0 || (sp.0 == sm.0 && sp.1 < sm.1);
                report["compared"] = json!({
                    "projective": {"registered": sp.0, "mean_reprojection_error_px": sp.1},
                    "metric": {"registered": sm.0, "mean_reprojection_error_px": sm.1},
                });
                report["used"] = json!(better);
                let verdict = if better {
                    "the model continued from it does better and is kept"
                } else {
                    "the metric route does as well or better and is kept"
                };
                report["summary"] = json!(format!(
                    "{}; {verdict}",
                    report["summary"].as_str().unwrap_or_default()
                ));
                mapped = Some(if better { from_projective } else { metric });
            }
        } else {
            // The projective route failed: the metric route's model, already made.
            mapped = metric;
        }
        bars.suspend(|| {
            println!(
                "projective: {}",
                report["summary"].as_str().unwrap_or_default()
            )
        });
        projective = report;
    } else if a.projective {
        eprintln!("warning: --projective is ignored with --camera (intrinsics are known)");
    }
    let mut mapped =
        mapped.unwrap_or_else(|| incremental_mapping(&images, &cameras, &pairs, &tracks, &mopt));
    metric_bar.finish_and_clear();
    let camera_reassignments = reassign_zoomed_images(&mut mapped, &mut images, &tracks, &mopt);
    // A requested model with two focals was grown with one: now fitted, with the
    // mapper's final adjustment.
    if let Some(m) = a
        .camera_model
        .0
        .filter(|&m| !known && parallax_sfm::growth_model(m) != m)
    {
        for model in mapped.models.iter_mut() {
            let mut converted = model.clone();
            converted.cameras = (converted.cameras.iter().enumerate())
                .map(|(k, c)| {
                    if mopt.refines_camera(k) {
                        parallax_sfm::refit_camera(c, m)
                    } else {
                        c.clone()
                    }
                })
                .collect();
            *model = parallax_sfm::readjust(&images, &tracks, &mopt, converted);
        }
    }
    // Multi-view keypoint refinement, then the final adjustment again.
    let mut refinement = json!(null);
    if a.refine_keypoints {
        let t_r = Instant::now();
        let ropt = parallax_sfm::KeypointRefinementOptions::default();
        let names: Vec<String> = images.iter().map(|im| im.name.clone()).collect();
        let load = |i: usize| -> Result<parallax_features::GrayImage> {
            let path = a.image_dir.join(&names[i]);
            parallax_io::load_gray(&path).with_context(|| format!("cannot read {}", path.display()))
        };
        let mut per_model = Vec::new();
        for m in mapped.models.iter_mut() {
            let before = m.mean_reprojection_error(&images);
            let r = parallax_sfm::refine_keypoints(m, &mut images, load, &ropt)?;
            *m = parallax_sfm::readjust(&images, &tracks, &mopt, m.clone());
            per_model.push(json!({
                "points": r.points,
                "observations_tried": r.tried,
                "observations_refined": r.refined,
                "median_shift_px": r.median_shift_px,
                "mean_reprojection_error_before_px": before,
                "mean_reprojection_error_after_px": m.mean_reprojection_error(&images),
            }));
        }
        if let Some(first) = per_model.first() {
            println!(
                "keypoint refinement: {} of {} observations aligned (median shift {:.3} px), reprojection error {:.3} -> {:.3} px",
                first["observations_refined"], first["observations_tried"],
                first["median_shift_px"].as_f64().unwrap_or(0.0),
                first["mean_reprojection_error_before_px"].as_f64().unwrap_or(0.0),
                first["mean_reprojection_error_after_px"].as_f64().unwrap_or(0.0),
            );
        }
        refinement = json!({"models": per_model, "time_s": t_r.elapsed().as_secs_f64()});
    }
    // Camera model selection (`--camera-model auto`, the default without --camera).
    let mut model_selection = Vec::new();
    let mut fisheye_growth = json!(null);
    if !known && a.camera_model.0.is_none() {
        let fitting = crate::db_cmds::spinner("camera");
        fitting.set_message("fitting the candidate camera models");
        let (mut selection, mut lines) = select_camera_models(&mut mapped, &images, &tracks, &mopt);
        fitting.finish_and_clear();
        // A lens far from a pinhole: grown again as a fisheye, the better model kept.
        // Not where every image is registered and every camera already got a fisheye
        // model (the model was readjusted through it).
        let primary = mapped.models.first();
        let distortion = primary.map_or(0.0, |m| {
            (m.cameras.iter().enumerate())
                .filter(|(k, _)| mopt.refines_camera(*k))
                .map(|(_, c)| parallax_sfm::corner_distortion(c))
                .fold(0.0, f64::max)
        });
        let settled = primary.is_some_and(|m| {
            m.num_registered() == images.len()
                && (m.cameras.iter().enumerate())
                    .all(|(k, c)| c.model.is_fisheye() || !mopt.refines_camera(k))
        });
        if distortion >= parallax_sfm::FISHEYE_TRIAL_MIN_DISTORTION && !settled {
            let fisheye: Vec<Camera> = (cameras.iter().enumerate())
                .map(|(k, c)| {
                    if mopt.refines_camera(k) {
                        parallax_sfm::convert_camera(c, CameraModel::SimpleRadialFisheye)
                    } else {
                        c.clone()
                    }
                })
                .collect();
            let (bar, progress) = growth("fisheye");
            let fopt = MapperOptions {
                progress,
                ..mopt.clone()
            };
            let mut trial = incremental_mapping(&images, &fisheye, &pairs, &tracks, &fopt);
            bar.finish_and_clear();
            let fitting = crate::db_cmds::spinner("camera");
            fitting.set_message("fitting the candidate camera models to the fisheye growth");
            let (trial_selection, trial_lines) =
                select_camera_models(&mut trial, &images, &tracks, &mopt);
            fitting.finish_and_clear();
            let score = |r: &parallax_sfm::MapperReport| {
                r.models.first().map_or((0, f64::INFINITY), |m| {
                    (
                        m.num_registered(),
                        m.truncated_cost(&images, &tracks, mopt.max_reproj_error),
                    )
                })
            };
            let (sp, sf) = (score(&mapped), score(&trial));
            let better = sf.0 > sp.0 || (sf.0 == sp.0 && sf.1 < sp.1);
            let how_far = if distortion.is_finite() {
                format!("{:.0} % from a pinhole at the corners", 100.0 * distortion)
            } else {
                "its corners beyond what it unprojects".to_string()
            };
            println!(
                "camera model: {how_far}, grown again as a fisheye: {} registered, truncated cost {:.0} px² against {} and {:.0} px²; the {} growth is kept",
                sf.0,
                sf.1,
                sp.0,
                sp.1,
                if better { "fisheye" } else { "first" }
            );
            fisheye_growth = json!({
                "corner_distortion": distortion,
                "first": {"registered": sp.0, "truncated_cost_px2": sp.1},
                "fisheye": {"registered": sf.0, "truncated_cost_px2": sf.1},
                "kept": if better { "fisheye" } else { "first" },
            });
            if better {
                mapped = trial;
                selection = trial_selection;
                lines = trial_lines;
            }
        }
        for l in lines {
            println!("{l}");
        }
        model_selection = selection;
    }
    // How firmly each model fixes its estimated focals: adjustments too, so mapping time.
    let profiling = (!known).then(|| crate::db_cmds::spinner("intrinsics"));
    if let Some(p) = &profiling {
        p.set_message("the covariance of each model's estimated intrinsics");
    }
    let intrinsics_sigmas: Vec<Vec<Option<parallax_sfm::IntrinsicsUncertainty>>> = mapped
        .models
        .iter()
        .map(|m| {
            if !known {
                parallax_sfm::intrinsics_uncertainty(m, &images, &mopt)
            } else {
                vec![None; m.cameras.len()]
            }
        })
        .collect();
    if let Some(p) = profiling {
        p.finish_and_clear();
    }
    // Cameras whose focal the views leave free: held at their prior, the principal
    // point at the image centre, and the model adjusted again around them.
    let held_at_prior: Vec<Vec<bool>> = mapped
        .models
        .iter_mut()
        .zip(&intrinsics_sigmas)
        .map(|(m, sigmas)| hold_uncalibrated_cameras(m, sigmas, &priors, &images, &tracks, &mopt))
        .collect();
    // The intrinsics' spread over the images, on request; not of a camera held at
    // its prior, whose focal every group would leave where it starts, in a valley
    // its views leave flat.
    let intrinsics_spread: Vec<Vec<Option<parallax_sfm::IntrinsicsUncertainty>>> = mapped
        .models
        .iter()
        .zip(&held_at_prior)
        .zip(&intrinsics_sigmas)
        .map(|((m, held), sigmas)| {
            // Only where some estimated camera is left free.
            let free = sigmas.iter().zip(held).any(|(s, &h)| s.is_some() && !h);
            if a.focal_jackknife && !known && free {
                let mut spread =
                    parallax_sfm::intrinsics_jackknife(m, &images, &mopt, JACKKNIFE_GROUPS);
                for (s, &h) in spread.iter_mut().zip(held) {
                    if h {
                        *s = None;
                    }
                }
                spread
            } else {
                vec![None; m.cameras.len()]
            }
        })
        .collect();
    let t_mapping = t.elapsed().as_secs_f64();
    // 4. Export.
    let t = Instant::now();
    let photos = sample_photos(
        &mapped.models,
        &images,
        &a.image_dir,
        crate::report_cmd::thumbnail_side(images.len() + fr.failures.len()),
    );
    for (k, m) in mapped.models.iter().enumerate() {
        let dir = a.output.join("sparse").join(k.to_string());
        let model = colmap_model(m, &images, &photos.colors[k]);
        parallax_io::colmap::write_text(&dir, &model)
            .with_context(|| format!("cannot write {}", dir.display()))?;
        parallax_io::colmap::write_binary(&dir, &model)
            .with_context(|| format!("cannot write {}", dir.display()))?;
        if k == 0 {
            let pts: Vec<[f64; 3]> = model
                .points
                .iter()
                .map(|p| [p.xyz.x, p.xyz.y, p.xyz.z])
                .collect();
            let cols: Vec<[u8; 3]> = model.points.iter().map(|p| p.rgb).collect();
            parallax_io::ply::write_ply(&a.output.join("points.ply"), &pts, &cols)?;
        }
    }
    let t_export = t.elapsed().as_secs_f64();
    let total = t_all.elapsed().as_secs_f64();
    let models: Vec<serde_json::Value> = mapped
        .models
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let cameras: Vec<serde_json::Value> = m
                .cameras
                .iter()
                .zip(&intrinsics_sigmas[k])
                .zip(&intrinsics_spread[k])
                .zip(&held_at_prior[k])
                .map(|(((c, sigma), jack), &held)| {
                    let mut j = json!({"model": c.model.name(), "params": c.params()});
                    if held {
                        // The uncertainties below are those of the views, before
                        // the camera was held.
                        j["held_at_prior"] = json!(true);
                    }
                    if let Some(u) = sigma {
                        let determined = IntrinsicsDetermined::of(u, c, &mopt);
                        j["focal_relative_uncertainty"] = json!(u.focal.is_finite().then_some(u.focal));
                        j["focal_determined"] = json!(determined.focal);
                        if let Some(sys) = u.focal_systematic {
                            j["focal_systematic_uncertainty"] =
                                json!(sys.is_finite().then_some(sys));
                        }
                        if let (Some(pp), Some(pp_determined)) =
                            (u.principal_point, determined.principal_point)
                        {
                            let at = c.principal_point();
                            j["principal_point_px"] = json!([at.x, at.y]);
                            j["principal_point_uncertainty_px"] =
                                json!(pp.map(|s| s.is_finite().then_some(s)));
                            j["principal_point_determined"] = json!(pp_determined);
                            if let Some(sys) = u.principal_point_systematic {
                                j["principal_point_systematic_uncertainty_px"] =
                                    json!(sys.map(|s| s.is_finite().then_some(s)));
                            }
                        }
                        if !u.distortion.is_empty() {
                            j["distortion_uncertainty"] = distortion_json(&u.distortion);
                        }
                    }
                    if let Some(jack) = jack {
                        j["focal_jackknife_uncertainty"] =
                            json!(jack.focal.is_finite().then_some(jack.focal));
                        if let Some(pp) = jack.principal_point {
                            j["principal_point_jackknife_px"] =
                                json!(pp.map(|s| s.is_finite().then_some(s)));
                        }
                        if !jack.distortion.is_empty() {
                            j["distortion_jackknife"] = distortion_json(&jack.distortion);
                        }
                    }
                    j
                })
                .collect();
            json!({
                "path": format!("sparse/{k}"),
                "num_registered": m.num_registered(),
                "registered": m.order.iter().map(|&i| images[i].name.clone()).collect::<Vec<_>>(),
                "num_points": m.points.len(),
                "num_observations": m.num_observations(),
                "mean_track_length": m.mean_track_length(),
                "mean_reprojection_error_px": m.mean_reprojection_error(&images),
                "cameras": cameras,
                "keypoint_noise": keypoint_noise_json(&parallax_sfm::keypoint_noise(&images, m, &mopt)),
            })
        })
        .collect();
    let primary = mapped.models.first();
    // Without a model and without intrinsics, where the projective route found the
    // focal length undetermined (forward motion, a turntable seen from its plane),
    // the parallax measured through the prior focal is what failed: say so.
    let critical = !some_given
        && projective["upgrade"]["determined"] == json!(false)
        && priors.iter().all(|p| p.1 == FocalPrior::Default);
    let verified: Vec<&VerifiedPair> = pairs
        .iter()
        .filter(|p| {
            !matches!(
                p.configuration,
                Configuration::Unrelated | Configuration::Degenerate
            )
        })
        .collect();
    // Without a model where every verified pair is a pure rotation: a panorama.
    let rotation_only = primary.is_none()
        && !verified.is_empty()
        && verified
            .iter()
            .all(|p| p.configuration == Configuration::Panoramic);
    // Models that did start but kept too few points once adjusted.
    let collapsed_only = !rotation_only && primary.is_none() && mapped.collapsed > 0;
    let no_model = if collapsed_only {
        format!(
            "{} model(s) started, but none kept enough points to triangulate once adjusted",
            mapped.collapsed
        )
    } else {
        "no image pair had enough verified inliers and triangulation angle to start from".into()
    };
    let hint = if rotation_only || collapsed_only {
        format!(
            "; {}, as when photos are taken from one point (a panorama): there is no parallax to triangulate, and structure from motion needs the camera to move between photos",
            if rotation_only {
                "every verified pair is a pure rotation"
            } else {
                "the views have too little parallax"
            }
        )
    } else if critical {
        format!(
            "; these views do not determine the focal length (forward motion or another critical motion), so their parallax is measured through the prior focal ({:.0} px), which may be far off: give the intrinsics with --camera",
            priors[0].0
        )
    } else {
        String::new()
    };
    // The photos' folder as an absolute path, so that `undistort` and `planes`
    // find it from any working directory.
    let image_dir = std::fs::canonicalize(&a.image_dir).unwrap_or_else(|_| a.image_dir.clone());
    let summary = json!({
        "image_dir": image_dir.display().to_string(),
        "num_images": images.len(),
        "num_registered": primary.map_or(0, |m| m.num_registered()),
        "registered": primary.map(|m| m.order.iter().map(|&i| images[i].name.clone()).collect::<Vec<_>>()).unwrap_or_default(),
        "unregistered": mapped.unregistered.iter().map(|(i, why)| json!({"name": images[*i].name, "reason": why})).collect::<Vec<_>>(),
        "skipped_files": fr.failures.iter().map(|f| f.1.clone()).collect::<Vec<_>>(),
        "skipped": fr.failures.iter().map(|(n, why)| json!({"name": n, "reason": why})).collect::<Vec<_>>(),
        "not_images": fr.not_images,
        "images": images_db.iter().map(|(_, n, w, h)| json!({"name": n, "width": w, "height": h})).collect::<Vec<_>>(),
        "no_model_reason": if primary.is_none() { json!(format!("{no_model} ({} images, {} verified pairs){hint}", images.len(), verified.len())) } else { json!(null) },
        "command_line": command_line(),
        "version": env!("CARGO_PKG_VERSION"),
        "threads": rayon::current_num_threads(),
        "num_points": primary.map_or(0, |m| m.points.len()),
        "num_observations": primary.map_or(0, |m| m.num_observations()),
        "mean_track_length": primary.map_or(0.0, |m| m.mean_track_length()),
        "mean_reprojection_error_px": primary.map_or(0.0, |m| m.mean_reprojection_error(&images)),
        "primary_model": if primary.is_some() { json!("sparse/0") } else { json!(null) },
        "models": models,
        "given_camera": a.camera.iter().find(|g| g.folder.is_none()).map(|g| given_camera_json(g, &images_db)),
        "given_cameras": (a.camera.iter().any(|g| g.folder.is_some())).then(|| a.camera.iter().map(|g| given_camera_json(g, &images_db)).collect::<Vec<_>>()),
        "intrinsics": if known { "given (held fixed)".to_string() } else { format!("{}estimated: focal from the prior below, refined; principal point {}", if some_given { "given (held fixed) for the cameras of the folders named by --camera, the others " } else { "" }, if a.principal_point == PrincipalPoint::Refined { "refined with a prior at the image centre, for each camera with at least three registered images (held there for the others)" } else { "fixed at the image centre" }) },
        "estimated_camera_folders": estimated_folders,
        "focal_priors": camera_priors,
        "camera_model": if known { json!("given") } else { match a.camera_model.0 { Some(m) => json!({"requested": m.name()}), None => json!({"requested": "auto", "selection": model_selection, "fisheye_growth": fisheye_growth}) } },
        "self_calibration": self_calibration,
        "camera_splits": camera_splits,
        "camera_reassignments": camera_reassignments,
        "projective": projective,
        "keypoint_refinement": refinement,
        "seed": a.seed,
        "time_s": {"features": t_features, "matching": t_matching, "mapping": t_mapping, "export": t_export, "total": total},
        "pairs_verified_this_run": verified_now,
        "pair_selection": match &video_pairs {
            Some(p) => json!({"requested": "video", "used": format!("frames sharing tracks, up to {} apart, and keyframes", video_opt.max_gap), "pairs_matched": p.pairs}),
            None => json!({"requested": a.pairs, "used": crate::db_cmds::pairs_spec(&pair_choice), "pairs_matched": pairs.len()}),
        },
        "video_tracking": tracking.as_ref().zip(video_pairs.as_ref()).map(|(run, p)| run.summary_json(p, video_opt.max_gap)),
    });
    parallax_io::write_atomic(
        &a.output.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    let t = Instant::now();
    let report = crate::report_cmd::write_report_with(&a.output, None, &photos.thumbnails)?;
    let t_report = t.elapsed().as_secs_f64();
    match primary {
        Some(m) => println!(
            "reconstruct: {} of {} images registered in the primary model (sparse/0){}, {} points, {} observations, mean track length {:.2}, mean reprojection error {:.3} px; {} unregistered; {:.1} s (features {:.1}, matching {:.1}, mapping {:.1}).",
            m.num_registered(),
            images.len(),
            if mapped.models.len() > 1 { format!(" and {} more model(s)", mapped.models.len() - 1) } else { String::new() },
            m.points.len(),
            m.num_observations(),
            m.mean_track_length(),
            m.mean_reprojection_error(&images),
            mapped.unregistered.len(),
            total,
            t_features,
            t_matching,
            t_mapping
        ),
        None => println!(
            "reconstruct: no model — {no_model} ({} images){hint}; see {} for the reasons.",
            images.len(),
            a.output.join("summary.json").display()
        ),
    }
    if let (Some(m), Some(sigmas)) = (primary, intrinsics_sigmas.first()) {
        for (c, (cam, u)) in m.cameras.iter().zip(sigmas).enumerate() {
            let Some(u) = u else { continue };
            let determined = IntrinsicsDetermined::of(u, cam, &mopt);
            if let Some(pp) = u.principal_point_total() {
                // With the focal free the warning below covers the principal point.
                if determined.focal && determined.principal_point == Some(false) {
                    let prior = principal_point_prior_px(cam, &mopt);
                    let px = |s: f64| {
                        if s.is_finite() {
                            format!("±{s:.1} px")
                        } else {
                            "unbounded".to_string()
                        }
                    };
                    let worst = pp[0].max(pp[1]);
                    eprintln!(
                        "warning: the principal point of camera {} is held by its prior more than by these views (standard deviations cx {}, cy {} under independent and smooth per-image errors, against the prior's {prior:.1} px), so the rotations may share a common tilt (about {} for one standard deviation); give the intrinsics with --camera if they are known",
                        c + 1,
                        px(pp[0]),
                        px(pp[1]),
                        if worst.is_finite() {
                            format!("{:.2}°", (worst.min(prior) / cam.mean_focal()).atan().to_degrees())
                        } else {
                            "what the prior allows".to_string()
                        }
                    );
                }
            }
            if determined.focal {
                continue;
            }
            let how = if u.focal_total().is_finite() {
                format!(
                    "uncertainty {:.1} % under smooth errors of {} px per image, {:.1} % formally",
                    100.0 * u.focal_total(),
                    parallax_sfm::SYSTEMATIC_FIELD_PX,
                    100.0 * u.focal
                )
            } else if u.focal.is_finite() {
                format!(
                    "unbounded under smooth errors of {} px per image, {:.1} % formally",
                    parallax_sfm::SYSTEMATIC_FIELD_PX,
                    100.0 * u.focal
                )
            } else {
                "any focal fits them".to_string()
            };
            let held = held_at_prior.first().is_some_and(|h| h[c]);
            let what = if held {
                format!(
                    "; it is held at its prior ({:.1} px, {}){}",
                    cam.params()[0],
                    priors[c].1,
                    if u.principal_point.is_some() {
                        " and the principal point at the image centre"
                    } else {
                        ""
                    }
                )
            } else {
                String::new()
            };
            eprintln!(
                "warning: the focal length of camera {} is not determined by these views ({how}){what}: views that leave the focal free (a configuration critical for self-calibration: parallel optical axes, as in a survey looking straight down, two views whose axes meet, forward motion) do not calibrate the camera, and the poses and points follow the focal; give the intrinsics with --camera if they are known",
                c + 1,
            );
        }
    }
    if let (Some(m), Some(jacks)) = (primary, intrinsics_spread.first()) {
        for (c, (cam, jack)) in m.cameras.iter().zip(jacks).enumerate() {
            if let Some(jack) = jack {
                let pp = jack.principal_point.map_or(String::new(), |s| {
                    let at = cam.principal_point();
                    format!(
                        "; principal point ({:.1}, {:.1}), jackknife cx {:.2} px, cy {:.2} px",
                        at.x, at.y, s[0], s[1]
                    )
                });
                println!(
                    "focal: camera {} {:.1} px, jackknife over the images {:.3} %{pp}",
                    c + 1,
                    cam.mean_focal(),
                    100.0 * jack.focal
                );
            }
        }
    }
    for (i, why) in &mapped.unregistered {
        eprintln!("warning: {} not registered: {why}", images[*i].name);
    }
    if let Some(w) = spaced_names_warning(images.iter().map(|im| im.name.as_str())) {
        eprintln!("{w}");
    }
    println!("report: {} ({t_report:.1} s)", report.display());
    Ok(primary.map(|m| PrimaryModel {
        poses: m
            .order
            .iter()
            .map(|&i| (images[i].name.clone(), m.poses[i].unwrap()))
            .collect(),
        cameras: m
            .order
            .iter()
            .map(|&i| (images[i].name.clone(), m.cameras[images[i].camera].clone()))
            .collect(),
        num_points: m.points.len(),
        mean_reprojection_error_px: m.mean_reprojection_error(&images),
    }))
}

/// What the exports need from the photos, each decoded once and in parallel: the
/// colour of every point of every model (at its first observation) and the report's
/// thumbnails.
struct PhotoSamples {
    /// By model, by point; grey where the photo could not be read.
    colors: Vec<Vec<[u8; 3]>>,
    /// JPEG thumbnails by image name.
    thumbnails: std::collections::BTreeMap<String, Vec<u8>>,
}

fn sample_photos(
    models: &[Reconstruction],
    images: &[MapperImage],
    image_dir: &Path,
    thumbnail_side: usize,
) -> PhotoSamples {
    use rayon::prelude::*;
    // (model, point, keypoint) to colour, by image.
    let mut wanted: Vec<Vec<(usize, usize, Vector2<f64>)>> = vec![Vec::new(); images.len()];
    for (k, m) in models.iter().enumerate() {
        for (pid, p) in m.points.iter().enumerate() {
            if let Some(&(i, f)) = p.observations.first() {
                let kp = images[i as usize].keypoints[f as usize];
                wanted[i as usize].push((k, pid, kp));
            }
        }
    }
    // Per image: the colours it was asked for, and its thumbnail.
    type Sampled = (Vec<[u8; 3]>, Option<Vec<u8>>);
    let sampled: Vec<Sampled> = images
        .par_iter()
        .zip(&wanted)
        .map(
            |(im, want)| match parallax_io::load_rgb(&image_dir.join(&im.name)) {
                Ok(img) => (
                    want.iter()
                        .map(|(_, _, kp)| img.color_at(kp.x, kp.y))
                        .collect(),
                    Some(crate::report_cmd::thumbnail_jpeg(&img, thumbnail_side)),
                ),
                Err(_) => (vec![[200, 200, 200]; want.len()], None),
            },
        )
        .collect();
    let mut colors: Vec<Vec<[u8; 3]>> = models
        .iter()
        .map(|m| vec![[200, 200, 200]; m.points.len()])
        .collect();
    let mut thumbnails = std::collections::BTreeMap::new();
    for ((im, want), (rgb, thumb)) in images.iter().zip(&wanted).zip(sampled) {
        for (&(k, pid, _), c) in want.iter().zip(rgb) {
            colors[k][pid] = c;
        }
        if let Some(t) = thumb {
            thumbnails.insert(im.name.clone(), t);
        }
    }
    PhotoSamples { colors, thumbnails }
}

fn colmap_model(m: &Reconstruction, images: &[MapperImage], rgb: &[[u8; 3]]) -> ColmapModel {
    let mut point_of: Vec<Vec<Option<u64>>> = images
        .iter()
        .map(|im| vec![None; im.keypoints.len()])
        .collect();
    for (k, p) in m.points.iter().enumerate() {
        for &(i, f) in &p.observations {
            point_of[i as usize][f as usize] = Some(k as u64 + 1);
        }
    }
    ColmapModel {
        cameras: m
            .cameras
            .iter()
            .enumerate()
            .map(|(k, c)| (k as u32 + 1, c.clone()))
            .collect(),
        images: m
            .order
            .iter()
            .map(|&i| ColmapImage {
                id: i as u32 + 1,
                camera_id: images[i].camera as u32 + 1,
                name: images[i].name.clone(),
                cam_from_world: m.poses[i].unwrap(),
                points2d: images[i]
                    .keypoints
                    .iter()
                    .zip(&point_of[i])
                    .map(|(p, id)| (*p, *id))
                    .collect(),
            })
            .collect(),
        points: m
            .points
            .iter()
            .enumerate()
            .map(|(k, p)| ColmapPoint {
                id: k as u64 + 1,
                xyz: p.xyz,
                rgb: rgb[k],
                error: p.error,
                track: p.observations.iter().map(|&(i, f)| (i + 1, f)).collect(),
            })
            .collect(),
    }
}

/// `summary.json`'s account of a model's keypoint noise.
fn keypoint_noise_json(n: &parallax_sfm::KeypointNoise) -> serde_json::Value {
    json!({
        "shape_exponent": n.shape_exponent,
        "relative_noise_by_scale": n
            .relative_noise_by_scale
            .iter()
            .map(|(s, r)| json!({"scale_px": s, "relative_noise": r}))
            .collect::<Vec<_>>(),
    })
}

/// The command line as typed (arguments with spaces quoted), for the summary and report.
fn command_line() -> String {
    std::env::args()
        .map(|a| {
            if a.contains(char::is_whitespace) || a.is_empty() {
                format!("'{a}'")
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// The projective route: projective reconstruction, metric upgrade and the metric
/// model to continue from, with its report for `summary.json` (`projective`).
fn projective_route(
    images: &[MapperImage],
    cameras: &[Camera],
    pairs: &[parallax_sfm::VerifiedPair],
    tracks: &[parallax_sfm::Track],
    seed: u64,
) -> (serde_json::Value, Option<parallax_sfm::Reconstruction>) {
    use parallax_sfm::projective::{
        metric_reconstruction, projective_reconstruction, upgrade_to_metric, ProjectiveOptions,
    };
    let popt = ProjectiveOptions {
        seed,
        ..Default::default()
    };
    let Some(rec) = projective_reconstruction(images, cameras, pairs, tracks, &popt) else {
        let why = "no pair could start a projective reconstruction; using the metric route";
        return (json!({"summary": why, "registered": 0}), None);
    };
    let registered = rec.order.len();
    let base = json!({
        "registered": registered,
        "points": rec.points.len(),
        "mean_reprojection_error_px": rec.mean_reprojection_error,
    });
    let Some(up) = upgrade_to_metric(&rec) else {
        let why = format!("{registered} images, {} points, {:.3} px; no metric upgrade (the absolute dual quadric is not positive semi-definite); using the metric route", rec.points.len(), rec.mean_reprojection_error);
        let mut r = base;
        r["summary"] = json!(why);
        return (r, None);
    };
    let mut r = base;
    r["upgrade"] = json!({
        "focal_px": up.focal_px,
        "focal_spread": up.focal_spread,
        "separation": up.separation,
        "determined": up.determined,
    });
    let metric = metric_reconstruction(&rec, &up, images, cameras);
    let used = up.determined && metric.is_some();
    r["used"] = json!(used);
    let limit = if registered >= popt.max_images {
        " (its limit: the metric mapper registers the rest)"
    } else {
        ""
    };
    r["max_images"] = json!(popt.max_images);
    r["summary"] = json!(format!(
        "{registered} images{limit}, {} points, {:.3} px; absolute dual quadric: focal {:.1} px (spread {:.2} %, separation {:.1}){}",
        rec.points.len(),
        rec.mean_reprojection_error,
        up.focal_px,
        100.0 * up.focal_spread,
        up.separation,
        if used { "; the upgrade is determined and the metric mapper continues from it" } else { "; not determined by the data (a critical motion such as a turntable or forward motion?), the metric route is used" }
    ));
    (r, if used { metric } else { None })
}

/// The warning for image names with whitespace: the binary model keeps them, but
/// COLMAP's text reader and most tools that read `images.txt` split at spaces.
fn spaced_names_warning<'a>(names: impl Iterator<Item = &'a str>) -> Option<String> {
    let spaced: Vec<&str> = names
        .filter(|n| n.chars().any(char::is_whitespace))
        .collect();
    if spaced.is_empty() {
        return None;
    }
    const SHOWN: usize = 3;
    let mut list = spaced[..spaced.len().min(SHOWN)].join("\", \"");
    if spaced.len() > SHOWN {
        list += &format!("\" and {} more", spaced.len() - SHOWN);
    } else {
        list.push('"');
    }
    Some(format!(
        "warning: {} image name(s) contain spaces (\"{list}): sparse/*/images.bin keeps \
         them, but COLMAP's own text reader and most tools that read images.txt cut a \
         name at its first space; rename the photos if such a tool will read the model",
        spaced.len()
    ))
}

/// Photos that share a camera but whose own focal, from the model's points, is at
/// least 1 % and ten standard deviations from their camera's
/// ([`parallax_sfm::image_focal_factors`]; on photos of one focal the largest seen
/// was 4.3 deviations): a zoom setting that the view graph's split
/// ([`parallax_sfm::split_by_focal`]) put on the wrong side. Such a photo is tried
/// on the other estimated camera of its size in the model whose focal lies on the
/// same side and nearest to its own (the model, adjusted with the wrong focal,
/// shows only part of the difference); the moves are kept if the adjusted model's
/// mean reprojection error drops by at least 2 %. A photo with no such camera, or
/// whose move does not pay, gets a warning. Returns the photos found, for
/// `summary.json`.
fn reassign_zoomed_images(
    mapped: &mut parallax_sfm::MapperReport,
    images: &mut [MapperImage],
    tracks: &[parallax_sfm::Track],
    mopt: &MapperOptions,
) -> Vec<serde_json::Value> {
    const MIN_OFFSET: f64 = 0.01;
    const MIN_DEVIATIONS: f64 = 10.0;
    const MIN_GAIN: f64 = 0.02;
    let mut record = Vec::new();
    for model in mapped.models.iter_mut() {
        let fits = parallax_sfm::image_focal_factors(model, images);
        let in_model = |c: usize, images: &[MapperImage]| {
            (model.order.iter())
                .filter(|&&k| images[k].camera == c)
                .count()
        };
        let mut moves = Vec::new();
        let mut found = Vec::new();
        for (i, fit) in fits.iter().enumerate() {
            let c = images[i].camera;
            let Some(fit) = fit.as_ref().filter(|_| mopt.refines_camera(c)) else {
                continue;
            };
            let offset = fit.factor.ln();
            if in_model(c, images) < 2 || offset.abs() < MIN_OFFSET.max(MIN_DEVIATIONS * fit.sigma)
            {
                continue;
            }
            let cam = &model.cameras[c];
            let target = cam.mean_focal() * fit.factor;
            let toward =
                |d: usize| (model.cameras[d].mean_focal() / cam.mean_focal()).ln() * offset > 0.0;
            let off_target = |d: usize| (model.cameras[d].mean_focal() / target).ln().abs();
            let other = (0..model.cameras.len())
                .filter(|&d| d != c && mopt.refines_camera(d) && in_model(d, images) > 0)
                .filter(|&d| {
                    let o = &model.cameras[d];
                    o.width == cam.width && o.height == cam.height && toward(d)
                })
                .min_by(|&a, &b| off_target(a).total_cmp(&off_target(b)));
            if let Some(d) = other {
                moves.push((i, c, d));
            }
            found.push((i, c, fit.clone(), other));
        }
        let mut kept = false;
        if !moves.is_empty() {
            let before = model.mean_reprojection_error(images);
            for &(i, _, d) in &moves {
                images[i].camera = d;
            }
            let trial = parallax_sfm::readjust(images, tracks, mopt, model.clone());
            let after = trial.mean_reprojection_error(images);
            kept = after <= (1.0 - MIN_GAIN) * before;
            if kept {
                *model = trial;
            } else {
                for &(i, c, _) in &moves {
                    images[i].camera = c;
                }
            }
        }
        for (i, c, fit, other) in found {
            let moved = other.filter(|_| kept);
            let percent = 100.0 * (fit.factor - 1.0);
            let sigma = 100.0 * fit.sigma;
            match moved {
                Some(d) => println!(
                    "cameras: {}'s own focal is {percent:+.1} % from camera {}'s (±{sigma:.2} %): it was taken at camera {}'s zoom setting and moves there",
                    images[i].name,
                    c + 1,
                    d + 1
                ),
                None => eprintln!(
                    "warning: {}'s own focal is {percent:+.1} % from camera {}'s (±{sigma:.2} %): it may have been taken at another zoom setting (--cameras per-image gives each photo its own camera)",
                    images[i].name,
                    c + 1
                ),
            }
            record.push(json!({
                "image": images[i].name,
                "camera": c + 1,
                "focal_factor": fit.factor,
                "focal_factor_sigma": fit.sigma,
                "moved_to_camera": moved.map(|d| d + 1),
            }));
        }
    }
    record
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_principal_point_counts_as_determined_by_both_kinds_of_error() {
        // 768 px wide: the prior's deviation is 7.68 px, so at most 3.84 px counts.
        let cam =
            Camera::new(CameraModel::SimplePinhole, 768, 512, &[900.0, 384.0, 256.0]).unwrap();
        let mopt = MapperOptions::default();
        let u = |pp: [f64; 2], sys: Option<[f64; 2]>| parallax_sfm::IntrinsicsUncertainty {
            focal: 1e-4,
            principal_point: Some(pp),
            distortion: vec![],
            focal_systematic: Some(3e-4),
            principal_point_systematic: sys,
        };
        let of = |pp, sys| IntrinsicsDetermined::of(&u(pp, sys), &cam, &mopt).principal_point;
        assert_eq!(of([0.3, 1.0], Some([1.0, 3.0])), Some(true));
        // Formally fixed, but smooth errors move it as far as the prior allows.
        assert_eq!(of([0.3, 1.0], Some([1.0, 3.8])), Some(false));
        assert_eq!(of([0.3, 1.0], None), Some(true));
        assert_eq!(of([0.3, 3.9], None), Some(false));
        let total = u([3.0, 1.0], Some([4.0, 0.0])).principal_point_total();
        assert_eq!(total, Some([5.0, 1.0]));
    }

    #[test]
    fn names_with_spaces_are_warned_about() {
        assert_eq!(
            spaced_names_warning(["a.jpg", "sub/b.jpg"].into_iter()),
            None
        );
        let w = spaced_names_warning(["a.jpg", "IMG 1.jpg", "x\ty.png"].into_iter()).unwrap();
        assert!(w.starts_with("warning: 2 image name(s)"), "{w}");
        assert!(w.contains("\"IMG 1.jpg\", \"x\ty.png\")"), "{w}");
        let many = ["a 1", "a 2", "a 3", "a 4", "a 5"];
        let w = spaced_names_warning(many.into_iter()).unwrap();
        assert!(w.contains("\"a 1\", \"a 2\", \"a 3\" and 2 more)"), "{w}");
    }
}
