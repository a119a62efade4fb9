//! Incremental reconstruction (the seeds' sequential SfM, 000 slides 45–52, 001
//! "sequential structure from motion"; the scheme of COLMAP's incremental
//! mapper): an initial pair from its essential matrix, then image after image
//! registered by P3P LO-RANSAC with refinement, new tracks triangulated from all
//! registered views with angle, depth and reprojection checks, bundle adjustment
//! as the model grows, and filtering of bad observations. Disconnected parts give
//! separate models.

use crate::tracks::{observations_within, Track};
use crate::two_view::Configuration;
use nalgebra::{Matrix2, Matrix2x3, Matrix3x4, Vector2, Vector3};
use parallax_bundle::{solve, BundleOptions, BundleProblem, Loss, Observation};
use parallax_geometry::{Camera, Rigid3};
use parallax_robust::{ransac, AbsolutePoseEstimator, RansacOptions};
use parallax_solvers as solvers;

/// An image as the mapper sees it.
#[derive(Clone, Debug)]
pub struct MapperImage {
    pub name: String,
    pub camera: usize,
    /// Keypoints in pixels.
    pub keypoints: Vec<Vector2<f64>>,
    /// Detection scale of each keypoint (pixels; empty when unknown), for the
    /// scale-dependent noise model of bundle adjustment.
    pub scales: Vec<f64>,
    /// Shape of each keypoint (`Keypoint::shape` of the features crate: the DoG
    /// Hessian, positive definite with determinant 1, as `(h11, h12, h22)`; empty when
    /// unknown, taken as isotropic), for the anisotropic noise model of bundle
    /// adjustment.
    pub shapes: Vec<[f64; 3]>,
    /// The keypoints' 8-bit descriptors, `DESCRIPTOR_SIZE` bytes each (empty when
    /// not given: the image takes no part in [`TrackExtension`]).
    pub descriptors: Vec<u8>,
}

impl MapperImage {
    /// An image of camera `camera` with no keypoints yet.
    pub fn new(name: impl Into<String>, camera: usize) -> Self {
        Self {
            name: name.into(),
            camera,
            keypoints: Vec::new(),
            scales: Vec::new(),
            shapes: Vec::new(),
            descriptors: Vec::new(),
        }
    }
}

/// Track extension by guided matching against the model (the guided matching of
/// H&Z alg. 11.4 step (v), with a known 3D point instead of an epipolar line): before the final
/// adjustment, each point is projected into the registered images near those that
/// observe it but that it is not seen in, and takes the unassigned keypoint within
/// `radius_px` whose descriptor is most like one of the point's own — observations
/// that pairwise matching missed (ratio test, mutual check, a failed pair).
/// Measured on the Strecha sets at three resolutions (BENCHMARKS.md): the camera-centre
/// error of five of six falls by 3–9 % (fountain at full resolution: +0.4 %),
/// tracks lengthen by ~4 %.
#[derive(Clone, Debug)]
pub struct TrackExtension {
    /// Largest distance of a keypoint from the projection (pixels). Default 1.5.
    pub radius_px: f64,
    /// Smallest cosine similarity of the descriptors. Default 0.9.
    pub min_similarity: f32,
    /// The runner-up (another keypoint position) must be below this fraction of
    /// the best's similarity. Default 0.95.
    pub max_runner_up: f32,
}

impl Default for TrackExtension {
    fn default() -> Self {
        Self {
            radius_px: 1.5,
            min_similarity: 0.9,
            max_runner_up: 0.95,
        }
    }
}

/// A verified pair: inlier matches and, when known, the relative pose `X_j = R X_i + t`.
#[derive(Clone, Debug)]
pub struct VerifiedPair {
    pub i: usize,
    pub j: usize,
    pub inliers: Vec<[u32; 2]>,
    pub configuration: Configuration,
    pub pose: Option<Rigid3>,
    pub median_triangulation_angle_deg: Option<f64>,
}

/// Options of [`incremental_mapping`]. Defaults follow COLMAP's mapper where they exist.
#[derive(Clone, Debug)]
pub struct MapperOptions {
    /// Inliers an initial pair needs. Default 100.
    pub init_min_inliers: usize,
    /// Median triangulation angle an initial pair needs (degrees). Default 4.
    pub init_min_angle_deg: f64,
    /// While no model exists and no pair qualifies, `init_min_angle_deg` is halved
    /// down to this (degrees). Default 1.
    pub init_min_angle_floor_deg: f64,
    /// Reprojection threshold of image registration (pixels). Default 8.
    pub abs_pose_threshold: f64,
    /// Inliers a registration needs. Default 30.
    pub abs_pose_min_inliers: usize,
    /// Leave an image out while a second pose, found by RANSAC among the first
    /// one's outliers, fits about as many of its correspondences (the first must
    /// lead by three standard deviations): on repeated structure wrong matches to
    /// the model agree with a wrong pose, and an image whose true neighbours are
    /// not yet placed would be put where its look-alike is. The image is tried
    /// again as the model grows. Default true.
    pub reject_ambiguous_registration: bool,
    /// Largest reprojection error of a triangulated or kept observation (pixels). Default 4.
    pub max_reproj_error: f64,
    /// Smallest triangulation angle of a new point (degrees). Default 1.5.
    pub min_tri_angle_deg: f64,
    /// Refine the focal length (and radial distortion) of each camera. Default false.
    pub refine_intrinsics: bool,
    /// Cameras (by index) whose intrinsics are known and held as given even with
    /// `refine_intrinsics`: a rig where some cameras were calibrated and the others
    /// are estimated. Cameras beyond its length are not held. Default empty.
    pub held_cameras: Vec<bool>,
    /// Cameras (by index) whose focal and principal point are held where they are
    /// while their other intrinsics (the distortion) are refined: cameras whose
    /// views leave the focal free, held at its prior. Cameras beyond its length are
    /// not held. Default empty.
    pub focal_held: Vec<bool>,
    /// Also refine the principal point (with `refine_intrinsics`), held near the
    /// image centre by a Gaussian prior, once the model has
    /// `principal_point_min_images` images. Default false.
    pub refine_principal_point: bool,
    /// Standard deviation of the principal-point prior as a fraction of the image's
    /// longer side. Default 0.01 (30 px at 3072 px): weak enough for well-spread
    /// views to move it where the data put it, strong enough to keep it from drifting
    /// when they don't determine it.
    pub principal_point_prior: f64,
    /// The shape of the principal-point prior. Default `Loss::Cauchy(2.0)`: the
    /// Gaussian's pull within two standard deviations of the centre, bounded beyond
    /// it, so that a principal point which the views put far off-centre (a cropped
    /// photo, a shifted lens) is not held back, while one they leave loose stays
    /// near the centre. On quarter-size Herz-Jesus photos cropped to put the
    /// principal point 106 px off-centre, a Gaussian prior left it 32 px from the
    /// truth and the cameras 30 mm off; this one, 1.6 px and 3.9 mm.
    pub principal_point_prior_loss: Loss,
    /// Registered images of a camera before its principal point is freed while the
    /// model grows. Default 5.
    pub principal_point_min_images: usize,
    /// Registered images of a camera from which the final adjustments of a finished
    /// model (and the camera-model fits) free its principal point. Default 3, the fewest
    /// whose poses do not absorb it: under the prior, three or four Strecha photos
    /// without intrinsics come out 1.3–3x more accurate with it freed than held
    /// at the image centre. Freeing it this early during growth too changed the
    /// dinosaur's path, and its camera model, for the worse.
    pub principal_point_final_min_images: usize,
    /// Bundle-adjust all images after each registration while the model has at most
    /// this many images; beyond, a local adjustment after each registration and a
    /// global one whenever the model has grown by `global_ba_growth`. Default 30.
    pub global_ba_every_image_up_to: usize,
    /// Growth factor of the model between global adjustments beyond
    /// `global_ba_every_image_up_to` images (COLMAP's 1.1). Default 1.1.
    pub global_ba_growth: f64,
    /// Images moved with a new one in its local adjustment (COLMAP's 6). Default 6.
    pub local_ba_images: usize,
    /// A local adjustment holds the points seen in more images than this, with
    /// only their observations in the moving images (COLMAP's `kMaxTrackLength`,
    /// 15): so many views fix such a point already, and its observations in the
    /// held images would dominate the adjustment's cost. Video tracks span tens of
    /// frames. Default 15; `usize::MAX` moves every point the moving images see.
    pub local_ba_max_free_track: usize,
    /// Levenberg–Marquardt iterations of the global adjustments while the model
    /// grows (the final ones run to convergence). Default 10: under the robust loss
    /// the cost then still falls by ~1e-4 per iteration, and the final adjustments
    /// undo what stopping early leaves (20 iterations gave the same Strecha models to
    /// 0.004 mm at 1.3–1.5x the mapping time).
    pub growth_ba_iterations: usize,
    /// Smallest model worth reporting (images). Default 2.
    pub min_model_size: usize,
    /// Initial pairs tried for one model while it ends up smaller than 80 % (rounded
    /// up, at most 10) of the images still to be placed that verified pairs connect
    /// to its initial pair, as COLMAP retries its initialisation; the largest trial
    /// is kept. Which of two near-equal pairs starts can decide whether a small set
    /// registers whole (four photos along an arc: the pair at one end may share too
    /// few points with the next image). Default 5; 1 takes the first pair.
    pub init_trials: usize,
    /// Weight observations by the noise of their keypoints' scale, estimated from
    /// the model's own leave-one-out residuals (maximum likelihood under
    /// heteroscedastic noise: coarse-scale keypoints are located less precisely).
    /// Default true.
    pub scale_dependent_noise: bool,
    /// Whiten each observation by its keypoint's shape (the DoG Hessian,
    /// `MapperImage::shapes`), to a power fitted to the model's leave-one-out
    /// residuals: edge-like keypoints count less along their edge. Default true.
    pub anisotropic_noise: bool,
    /// Extend tracks by guided matching before the final adjustment (needs the
    /// images' descriptors). Default on.
    pub track_extension: Option<TrackExtension>,
    pub seed: u64,
    /// Told how many images the models hold after each registration, for a
    /// progress display. Default: none.
    pub progress: MappingProgress,
}

/// An observer of [`incremental_mapping`]'s progress: called with the number of
/// images placed so far (in finished models and the one growing; it falls back
/// when a trial from another initial pair starts). It only observes, so the
/// result does not depend on it.
#[derive(Clone, Default)]
pub struct MappingProgress(Option<std::sync::Arc<dyn Fn(usize) + Send + Sync>>);

impl MappingProgress {
    /// Reports to `f`.
    pub fn new(f: impl Fn(usize) + Send + Sync + 'static) -> Self {
        Self(Some(std::sync::Arc::new(f)))
    }

    fn report(&self, placed: usize) {
        if let Some(f) = &self.0 {
            f(placed);
        }
    }
}

impl std::fmt::Debug for MappingProgress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(if self.0.is_some() {
            "MappingProgress(observed)"
        } else {
            "MappingProgress(none)"
        })
    }
}

impl MapperOptions {
    /// Whether camera `c`'s intrinsics are refined: with `refine_intrinsics`, unless
    /// it is one of `held_cameras`.
    pub fn refines_camera(&self, c: usize) -> bool {
        self.refine_intrinsics && !self.held_cameras.get(c).copied().unwrap_or(false)
    }

    /// Whether camera `c`'s focal and principal point are held (`focal_held`).
    pub fn holds_focal(&self, c: usize) -> bool {
        self.focal_held.get(c).copied().unwrap_or(false)
    }

    /// Whether a local adjustment holds point `p` (`local_ba_max_free_track`).
    fn holds_in_local_adjustment(&self, p: &Point3D) -> bool {
        p.observations.len() > self.local_ba_max_free_track
    }
}

impl Default for MapperOptions {
    fn default() -> Self {
        Self {
            init_min_inliers: 100,
            init_min_angle_deg: 4.0,
            init_min_angle_floor_deg: 1.0,
            abs_pose_threshold: 8.0,
            abs_pose_min_inliers: 30,
            reject_ambiguous_registration: true,
            max_reproj_error: 4.0,
            min_tri_angle_deg: 1.5,
            refine_intrinsics: false,
            held_cameras: Vec::new(),
            focal_held: Vec::new(),
            refine_principal_point: false,
            principal_point_prior: 0.01,
            principal_point_prior_loss: Loss::Cauchy(2.0),
            principal_point_min_images: 5,
            principal_point_final_min_images: 3,
            global_ba_every_image_up_to: 30,
            global_ba_growth: 1.1,
            local_ba_images: 6,
            local_ba_max_free_track: 15,
            growth_ba_iterations: 10,
            min_model_size: 2,
            init_trials: 5,
            scale_dependent_noise: true,
            anisotropic_noise: true,
            track_extension: Some(TrackExtension::default()),
            seed: 0,
            progress: MappingProgress::default(),
        }
    }
}

/// A 3D point with its observations `(image, feature)` and mean reprojection error.
#[derive(Clone, Debug)]
pub struct Point3D {
    pub xyz: Vector3<f64>,
    pub observations: Vec<(u32, u32)>,
    pub error: f64,
}

/// One reconstructed model.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    pub cameras: Vec<Camera>,
    /// `cam_from_world` per input image, `None` where not registered in this model.
    pub poses: Vec<Option<Rigid3>>,
    pub points: Vec<Point3D>,
    /// Images in the order they were registered.
    pub order: Vec<usize>,
}

impl Reconstruction {
    pub fn num_registered(&self) -> usize {
        self.order.len()
    }
    pub fn num_observations(&self) -> usize {
        self.points.iter().map(|p| p.observations.len()).sum()
    }
    pub fn mean_track_length(&self) -> f64 {
        self.num_observations() as f64 / self.points.len().max(1) as f64
    }
    /// Reprojection error (pixels) of feature `f` of image `i` as the point `x`.
    pub fn observation_error(
        &self,
        images: &[MapperImage],
        i: usize,
        f: usize,
        x: &Vector3<f64>,
    ) -> Option<f64> {
        let pose = self.poses[i].as_ref()?;
        let px = self.cameras[images[i].camera].project(&pose.transform_point(x))?;
        Some((px - images[i].keypoints[f]).norm())
    }

    /// Mean reprojection error over all observations (pixels).
    pub fn mean_reprojection_error(&self, images: &[MapperImage]) -> f64 {
        let (mut s, mut n) = (0.0, 0usize);
        for p in &self.points {
            for &(i, f) in &p.observations {
                if let Some(e) = self.observation_error(images, i as usize, f as usize, &p.xyz) {
                    s += e;
                    n += 1;
                }
            }
        }
        s / n.max(1) as f64
    }

    /// The truncated least-squares cost (px²) of the model over every track
    /// observation in its registered images: `min(e², tau²)` for an observation it
    /// explains with reprojection error `e`, `tau²` for one it leaves out. Two
    /// models of the same images and tracks compare by it whatever they kept.
    pub fn truncated_cost(&self, images: &[MapperImage], tracks: &[Track], tau: f64) -> f64 {
        let tau2 = tau * tau;
        let (mut cost, mut explained) = (0.0, 0usize);
        for p in &self.points {
            for &(i, f) in &p.observations {
                let e = self.observation_error(images, i as usize, f as usize, &p.xyz);
                cost += e.map_or(tau2, |e| (e * e).min(tau2));
                explained += 1;
            }
        }
        let seen = (tracks.iter().flatten())
            .filter(|&&(i, _)| self.poses.get(i as usize).is_some_and(|p| p.is_some()))
            .count();
        cost + tau2 * seen.saturating_sub(explained) as f64
    }

    /// Recomputes each point's stored mean reprojection error (after an adjustment).
    pub fn update_point_errors(&mut self, images: &[MapperImage]) {
        for k in 0..self.points.len() {
            let p = &self.points[k];
            let errs: Vec<f64> = p
                .observations
                .iter()
                .filter_map(|&(i, f)| {
                    self.observation_error(images, i as usize, f as usize, &p.xyz)
                })
                .collect();
            if !errs.is_empty() {
                self.points[k].error = errs.iter().sum::<f64>() / errs.len() as f64;
            }
        }
    }
}

/// All models, largest first, and why the other images were not registered.
#[derive(Clone, Debug)]
pub struct MapperReport {
    pub models: Vec<Reconstruction>,
    pub unregistered: Vec<(usize, String)>,
    /// Models given up because they kept too few points (see `unregistered` for
    /// their images): views with too little parallax to triangulate.
    pub collapsed: usize,
}

struct State<'a> {
    images: &'a [MapperImage],
    tracks: &'a [Track],
    opt: &'a MapperOptions,
    cameras: Vec<Camera>,
    poses: Vec<Option<Rigid3>>,
    /// Points of each track. Usually none or one; a track joined through a wrong
    /// match holds observations of several 3D points, and each consistent subset
    /// becomes a point of its own.
    track_points: Vec<Vec<usize>>,
    /// Point that uses each image feature, if any.
    feature_point: Vec<Vec<Option<u32>>>,
    /// Track of each point (the inverse of `track_points`).
    point_track: Vec<usize>,
    points: Vec<Option<Point3D>>,
    order: Vec<usize>,
    /// Tracks of each image feature.
    feature_track: Vec<Vec<Option<u32>>>,
}

impl<'a> State<'a> {
    fn normalized(&self, i: usize, f: usize) -> Option<Vector2<f64>> {
        self.cameras[self.images[i].camera]
            .unproject(&self.images[i].keypoints[f])
            .ok()
    }

    fn reproj_error(&self, i: usize, f: usize, x: &Vector3<f64>) -> Option<f64> {
        let pose = self.poses[i].as_ref()?;
        let xc = pose.transform_point(x);
        if xc.z <= 0.0 {
            return None;
        }
        let px = self.cameras[self.images[i].camera].project(&xc)?;
        Some((px - self.images[i].keypoints[f]).norm())
    }

    /// Whether the rays of some two observations meet at `x` at an angle of at
    /// least `min_deg` degrees ([`rays_span`]).
    fn rays_span(&self, obs: &[(u32, u32)], x: &Vector3<f64>, min_deg: f64) -> bool {
        let centers: Vec<Vector3<f64>> = obs
            .iter()
            .map(|(i, _)| self.poses[*i as usize].unwrap().center())
            .collect();
        rays_span(&centers, x, min_deg)
    }

    /// Triangulates a track from its registered observations, keeping those that
    /// reproject within the threshold; `None` when fewer than two remain or the
    /// triangulation angle is too small.
    fn triangulate_track(&self, mut obs: Vec<(u32, u32)>) -> Option<Point3D> {
        for _ in 0..2 {
            if obs.len() < 2 {
                return None;
            }
            let mut ps: Vec<Matrix3x4<f64>> = Vec::with_capacity(obs.len());
            let mut xs: Vec<Vector2<f64>> = Vec::with_capacity(obs.len());
            for &(i, f) in &obs {
                let n = self.normalized(i as usize, f as usize)?;
                ps.push(self.poses[i as usize].unwrap().matrix3x4());
                xs.push(n);
            }
            let x = solvers::triangulate_dlt(&ps, &xs)?;
            let good = observations_within(&obs, self.opt.max_reproj_error, |i, f| {
                self.reproj_error(i, f, &x)
            });
            if good.len() == obs.len() {
                if !self.rays_span(&obs, &x, self.opt.min_tri_angle_deg) {
                    return None;
                }
                let err = obs
                    .iter()
                    .filter_map(|&(i, f)| self.reproj_error(i as usize, f as usize, &x))
                    .sum::<f64>()
                    / obs.len() as f64;
                return Some(Point3D {
                    xyz: x,
                    observations: obs,
                    error: err,
                });
            }
            obs = good;
        }
        None
    }

    /// Observations of a track in registered images that no point uses yet.
    fn free_observations(&self, t: &Track) -> Vec<(u32, u32)> {
        t.iter()
            .copied()
            .filter(|&(i, f)| {
                self.poses[i as usize].is_some()
                    && self.feature_point[i as usize][f as usize].is_none()
            })
            .collect()
    }

    /// Adds a point made from track `k`'s observations.
    fn new(
        images: &'a [MapperImage],
        tracks: &'a [Track],
        opt: &'a MapperOptions,
        cameras: Vec<Camera>,
        feature_track: Vec<Vec<Option<u32>>>,
    ) -> Self {
        State {
            images,
            tracks,
            opt,
            cameras,
            poses: vec![None; images.len()],
            track_points: vec![Vec::new(); tracks.len()],
            feature_point: images
                .iter()
                .map(|im| vec![None; im.keypoints.len()])
                .collect(),
            point_track: Vec::new(),
            points: Vec::new(),
            order: Vec::new(),
            feature_track,
        }
    }

    /// Takes over a model's cameras, poses and points (each point keeps the
    /// observations of the track of its first one).
    fn seed(&mut self, rec: Reconstruction) {
        self.cameras = rec.cameras;
        self.poses = rec.poses;
        self.order = rec.order;
        for p in rec.points {
            let Some(&(i, f)) = p.observations.first() else {
                continue;
            };
            let Some(k) = self.feature_track[i as usize][f as usize] else {
                continue;
            };
            let obs: Vec<(u32, u32)> = p
                .observations
                .iter()
                .copied()
                .filter(|&(i, f)| self.feature_track[i as usize][f as usize] == Some(k))
                .collect();
            if obs.len() >= 2 {
                self.add_point(
                    k as usize,
                    Point3D {
                        observations: obs,
                        ..p
                    },
                );
            }
        }
    }

    /// The model as it stands.
    fn into_reconstruction(self) -> Reconstruction {
        Reconstruction {
            cameras: self.cameras,
            poses: self.poses,
            points: self.points.into_iter().flatten().collect(),
            order: self.order,
        }
    }

    /// The final global adjustment: adjust, filter, extend tracks by guided
    /// matching, complete them, triangulate what became possible, adjust and filter
    /// again — with the extension, repeated while it finds observations (at most
    /// three rounds: on the Strecha sets the first finds nine tenths of them).
    fn finish(&mut self) {
        self.bundle_adjust_finished(50);
        self.filter();
        let rounds = if self.opt.track_extension.is_some() {
            3
        } else {
            1
        };
        for round in 0..rounds {
            let extended = match &self.opt.track_extension {
                Some(ext) => self.extend_tracks(ext),
                None => 0,
            };
            if round > 0 && extended == 0 {
                break;
            }
            self.complete_tracks();
            self.triangulate_new();
            self.bundle_adjust_finished(50);
            self.filter();
        }
    }

    fn add_point(&mut self, k: usize, p: Point3D) {
        let pid = self.points.len();
        for &(i, f) in &p.observations {
            self.feature_point[i as usize][f as usize] = Some(pid as u32);
        }
        self.track_points[k].push(pid);
        self.point_track.push(k);
        self.points.push(Some(p));
    }

    /// Triangulates, for every track, the observations in registered views that no
    /// point uses yet (all of them for a new track; those a wrong match put in a
    /// triangulated track otherwise).
    fn triangulate_new(&mut self) -> usize {
        let mut added = 0;
        for (k, t) in self.tracks.iter().enumerate() {
            // A second point from one track needs three views: two observations
            // that a wrong match left over agree with almost any point on their rays.
            let min_views = if self.track_points[k].is_empty() {
                2
            } else {
                3
            };
            let free = self.free_observations(t);
            if free.len() < min_views {
                continue;
            }
            if let Some(p) = self
                .triangulate_track(free)
                .filter(|p| p.observations.len() >= min_views)
            {
                self.add_point(k, p);
                added += 1;
            }
        }
        added
    }

    /// Registers image `i` by P3P LO-RANSAC on its 2D–3D correspondences. Keypoints
    /// the camera as it stands cannot unproject (beyond the fold of a strong
    /// distortion estimated from the middle of the images) take no part.
    fn register(&mut self, i: usize) -> Result<usize, String> {
        let cam = self.cameras[self.images[i].camera].clone();
        let mut pts = Vec::new();
        let mut pix = Vec::new();
        let mut which = Vec::new();
        for (f, t) in self.feature_track[i].iter().enumerate() {
            let Some(t) = t else { continue };
            let pids = &self.track_points[*t as usize];
            if pids.is_empty() || cam.unproject(&self.images[i].keypoints[f]).is_err() {
                continue;
            }
            for &pid in pids {
                let Some(p) = &self.points[pid] else { continue };
                pts.push(p.xyz);
                pix.push(self.images[i].keypoints[f]);
                which.push((f, pid));
            }
        }
        if pts.len() < self.opt.abs_pose_min_inliers {
            return Err(format!(
                "sees only {} triangulated points (at least {} needed)",
                pts.len(),
                self.opt.abs_pose_min_inliers
            ));
        }
        let est = AbsolutePoseEstimator::new(pts, pix, cam)
            .map_err(|k| format!("keypoint {k} cannot be unprojected"))?;
        let rep = ransac(
            &est,
            &RansacOptions {
                threshold: self.opt.abs_pose_threshold,
                seed: self.opt.seed ^ i as u64,
                ..Default::default()
            },
        )
        .map_err(|e| format!("PnP failed: {e}"))?;
        if rep.num_inliers < self.opt.abs_pose_min_inliers {
            return Err(format!(
                "PnP found only {} inliers of {} correspondences",
                rep.num_inliers,
                rep.inliers.len()
            ));
        }
        if self.opt.reject_ambiguous_registration {
            self.unambiguous(i, &est, &rep)?;
        }
        self.poses[i] = Some(rep.model);
        // Extend the points with this image's inlier observations (a feature whose
        // track has several points joins the first it agrees with).
        for (k, &(f, pid)) in which.iter().enumerate() {
            if rep.inliers[k] && self.feature_point[i][f].is_none() {
                if let Some(p) = self.points[pid].as_mut() {
                    p.observations.push((i as u32, f as u32));
                    self.feature_point[i][f] = Some(pid as u32);
                }
            }
        }
        self.order.push(i);
        Ok(rep.num_inliers)
    }

    /// Whether image `i`'s pose from RANSAC (`rep`) stands out: no other pose
    /// explains about as many of its correspondences. On repeated structure (rows
    /// of identical windows, alike walls) wrong matches to the model agree with a
    /// wrong pose, and while the image's true neighbours are not yet in the model
    /// they can outnumber the right ones. A second RANSAC over the first one's
    /// outliers finds the rival, and the first must have clearly more inliers
    /// ([`clearly_more`]); else the registration waits until more of the model
    /// tells the two apart.
    fn unambiguous(
        &self,
        i: usize,
        est: &AbsolutePoseEstimator,
        rep: &parallax_robust::RansacReport<Rigid3>,
    ) -> Result<(), String> {
        let rival = tying_rival(
            rep.num_inliers,
            &rep.inliers,
            |rest| {
                AbsolutePoseEstimator::new(
                    rest.iter().map(|&k| est.points[k]).collect(),
                    rest.iter().map(|&k| est.pixels[k]).collect(),
                    est.camera.clone(),
                )
                .ok()
            },
            self.opt.abs_pose_threshold,
            self.opt.seed ^ i as u64 ^ 0x5EED,
        );
        match rival {
            Some(r) => Err(format!(
                "two poses fit its correspondences about equally ({} and {r} inliers): repeated structure may match it to more than one place",
                rep.num_inliers
            )),
            None => Ok(()),
        }
    }

    fn bundle_adjust(&mut self, iterations: usize) {
        self.adjust_all(&Adjustment::global(iterations));
    }

    /// The final adjustments of [`Self::finish`].
    fn bundle_adjust_finished(&mut self, iterations: usize) {
        self.adjust_all(&Adjustment::finished(iterations));
    }

    fn adjust_all(&mut self, run: &Adjustment) {
        if self.order.len() < 2 {
            return;
        }
        adjust_model(
            self.images,
            &mut self.cameras,
            &mut self.poses,
            &self.order,
            self.points.iter_mut().flatten(),
            self.opt,
            run,
        );
    }

    /// Local bundle adjustment around a newly registered image (COLMAP's, after
    /// Snavely et al.): the image and the `local_ba_images` images sharing most
    /// points with it move, with the points those images see; every other image
    /// observing these points holds still, and so do the intrinsics.
    fn local_bundle_adjust(&mut self, new_image: usize, iterations: usize) {
        let n = self.images.len();
        let mut shared = vec![0usize; n];
        for pid in self.feature_point[new_image].iter().flatten() {
            if let Some(p) = &self.points[*pid as usize] {
                for &(i, _) in &p.observations {
                    shared[i as usize] += 1;
                }
            }
        }
        shared[new_image] = 0;
        let mut neighbours: Vec<usize> = (0..n).filter(|&i| shared[i] > 0).collect();
        neighbours.sort_by(|&a, &b| shared[b].cmp(&shared[a]).then(a.cmp(&b)));
        neighbours.truncate(self.opt.local_ba_images);
        let mut free = vec![false; n];
        free[new_image] = true;
        for &i in &neighbours {
            free[i] = true;
        }
        // The gauge: the model's first image never moves in a local adjustment.
        free[self.order[0]] = false;
        let selected: Vec<bool> = self
            .points
            .iter()
            .map(|p| {
                p.as_ref()
                    .is_some_and(|p| p.observations.iter().any(|o| free[o.0 as usize]))
            })
            .collect();
        let mut involved = vec![false; n];
        let mut held_points = 0;
        for (p, _) in self.points.iter().zip(&selected).filter(|x| *x.1) {
            let p = p.as_ref().unwrap();
            let held = self.opt.holds_in_local_adjustment(p);
            held_points += usize::from(held);
            for &(i, _) in &p.observations {
                if !held || free[i as usize] {
                    involved[i as usize] = true;
                }
            }
        }
        // Fixed images first (keeps the problem's gauge well defined), in model order.
        let mut order: Vec<usize> = self
            .order
            .iter()
            .copied()
            .filter(|&i| involved[i] && !free[i])
            .collect();
        order.extend(
            self.order
                .iter()
                .copied()
                .filter(|&i| involved[i] && free[i]),
        );
        // The gauge: a held image, or at least three held points (fewer leave a
        // rotation about them free).
        if order.is_empty() || !(held_points >= 3 || order.iter().any(|&i| !free[i])) {
            return;
        }
        adjust_model(
            self.images,
            &mut self.cameras,
            &mut self.poses,
            &order,
            self.points
                .iter_mut()
                .zip(&selected)
                .filter(|x| *x.1)
                .filter_map(|x| x.0.as_mut()),
            self.opt,
            &Adjustment {
                iterations,
                free_poses: Some(&free),
                finished: false,
                noise: None,
            },
        );
    }

    /// [`TrackExtension`]: new observations of existing points, found by projecting
    /// them. Deterministic: images are searched independently and a keypoint
    /// claimed by several points goes to the most similar (then the lowest point).
    fn extend_tracks(&mut self, ext: &TrackExtension) -> usize {
        use parallax_features::DESCRIPTOR_SIZE;
        use rayon::prelude::*;
        let n = self.images.len();
        let has_desc = |i: usize| {
            let im = &self.images[i];
            !im.keypoints.is_empty() && im.descriptors.len() == im.keypoints.len() * DESCRIPTOR_SIZE
        };
        let registered: Vec<usize> = self
            .order
            .iter()
            .copied()
            .filter(|&i| has_desc(i))
            .collect();
        if registered.len() < 2 {
            return 0;
        }
        // Points by image, and images that share a track (the search's neighbours).
        let mut points_in: Vec<Vec<u32>> = vec![Vec::new(); n];
        for (pid, p) in self.points.iter().enumerate() {
            if let Some(p) = p {
                for &(i, _) in &p.observations {
                    points_in[i as usize].push(pid as u32);
                }
            }
        }
        // Within a long track (video) only the NEAR images on either side of an image
        // count, so the work stays linear in the observations.
        const NEAR: usize = 32;
        let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
        let mut mark = vec![usize::MAX; n];
        for &m in &registered {
            for &t in self.feature_track[m].iter().flatten() {
                let t = &self.tracks[t as usize];
                let Ok(k) = t.binary_search_by_key(&(m as u32), |o| o.0) else {
                    continue;
                };
                let (lo, hi) = (k.saturating_sub(NEAR), (k + NEAR + 1).min(t.len()));
                for &(b, _) in &t[lo..hi] {
                    let b = b as usize;
                    if b != m && mark[b] != m {
                        mark[b] = m;
                        neighbours[m].push(b as u32);
                    }
                }
            }
            neighbours[m].sort_unstable();
        }
        let desc = |i: usize, f: usize| {
            &self.images[i].descriptors[f * DESCRIPTOR_SIZE..(f + 1) * DESCRIPTOR_SIZE]
        };
        // 1 / |d| of every keypoint of the registered images, once.
        let mut inv: Vec<Vec<f32>> = vec![Vec::new(); n];
        for &i in &registered {
            inv[i] = self.images[i]
                .descriptors
                .chunks_exact(DESCRIPTOR_SIZE)
                .map(|d| {
                    let s: u32 = d.iter().map(|&v| v as u32 * v as u32).sum();
                    if s == 0 {
                        0.0
                    } else {
                        1.0 / (s as f32).sqrt()
                    }
                })
                .collect();
        }
        // Cosine similarity of keypoints (i, f) and (j, g); 0 where an image has no
        // descriptors.
        let similarity = |i: usize, f: usize, j: usize, g: usize| {
            if inv[i].is_empty() || inv[j].is_empty() {
                return 0.0;
            }
            let dot: u32 = desc(i, f)
                .iter()
                .zip(desc(j, g))
                .map(|(&x, &y)| x as u32 * y as u32)
                .sum();
            dot as f32 * inv[i][f] * inv[j][g]
        };
        let r = ext.radius_px;
        let cell = (2.0 * r).max(1.0);
        // Per image: its (feature, point, similarity) claims.
        type Claims = (usize, Vec<(u32, u32, f32)>);
        let claims: Vec<Claims> = registered
            .par_iter()
            .map(|&m| {
                let im = &self.images[m];
                let (Some(pose), cam) = (self.poses[m], &self.cameras[im.camera]) else {
                    return (m, Vec::new());
                };
                // Unassigned keypoints on a grid.
                let (w, h) = (cam.width as f64, cam.height as f64);
                let (gw, gh) = (
                    (w / cell).ceil() as usize + 1,
                    (h / cell).ceil() as usize + 1,
                );
                let mut grid: Vec<Vec<u32>> = vec![Vec::new(); gw * gh];
                // Positions already used (SIFT gives a keypoint per orientation at one
                // position: none of them may become a second point's observation).
                let key = |v: &Vector2<f64>| (v.x.to_bits(), v.y.to_bits());
                let used: std::collections::HashSet<(u64, u64)> = im
                    .keypoints
                    .iter()
                    .zip(&self.feature_point[m])
                    .filter(|(_, p)| p.is_some())
                    .map(|(kp, _)| key(kp))
                    .collect();
                for (f, kp) in im.keypoints.iter().enumerate() {
                    if self.feature_point[m][f].is_some()
                        || used.contains(&key(kp))
                        || !(kp.x >= 0.0 && kp.y >= 0.0 && kp.x < w && kp.y < h)
                    {
                        continue;
                    }
                    grid[(kp.y / cell) as usize * gw + (kp.x / cell) as usize].push(f as u32);
                }
                // Candidate points: seen in a neighbour, not in this image.
                let mut cand: Vec<u32> = neighbours[m]
                    .iter()
                    .flat_map(|&i| points_in[i as usize].iter().copied())
                    .collect();
                cand.sort_unstable();
                cand.dedup();
                let mut found = Vec::new();
                // The keypoints near one projection (reused from point to point).
                let mut cands: Vec<(f32, u32)> = Vec::new();
                for pid in cand {
                    let p = self.points[pid as usize]
                        .as_ref()
                        .expect("listed points exist");
                    if p.observations.iter().any(|&(i, _)| i as usize == m) {
                        continue;
                    }
                    let xc = pose.transform_point(&p.xyz);
                    if xc.z <= 0.0 {
                        continue;
                    }
                    let Some(u) = cam.project(&xc) else { continue };
                    if !(u.x >= 0.0 && u.y >= 0.0 && u.x < w && u.y < h) {
                        continue;
                    }
                    let (cx0, cx1) = (
                        ((u.x - r) / cell).floor().max(0.0) as usize,
                        (((u.x + r) / cell) as usize).min(gw - 1),
                    );
                    let (cy0, cy1) = (
                        ((u.y - r) / cell).floor().max(0.0) as usize,
                        (((u.y + r) / cell) as usize).min(gh - 1),
                    );
                    // (similarity, feature) of the best, and the best at another position.
                    let mut best: Option<(f32, u32)> = None;
                    cands.clear();
                    for gy in cy0..=cy1 {
                        for gx in cx0..=cx1 {
                            for &f in &grid[gy * gw + gx] {
                                if (im.keypoints[f as usize] - u).norm() > r {
                                    continue;
                                }
                                let sim = p
                                    .observations
                                    .iter()
                                    .map(|&(i, g)| {
                                        similarity(m, f as usize, i as usize, g as usize)
                                    })
                                    .fold(0.0f32, f32::max);
                                cands.push((sim, f));
                                if best.is_none_or(|b| sim > b.0 || (sim == b.0 && f < b.1)) {
                                    best = Some((sim, f));
                                }
                            }
                        }
                    }
                    let Some((sim, f)) = best else { continue };
                    if sim < ext.min_similarity {
                        continue;
                    }
                    let at = im.keypoints[f as usize];
                    let runner_up = cands
                        .iter()
                        .filter(|c| im.keypoints[c.1 as usize] != at)
                        .map(|c| c.0)
                        .fold(0.0f32, f32::max);
                    if runner_up > ext.max_runner_up * sim {
                        continue;
                    }
                    found.push((f, pid, sim));
                }
                // One point per keypoint position: the most similar, then the lowest point.
                found.sort_by(|a, b| {
                    key(&im.keypoints[a.0 as usize])
                        .cmp(&key(&im.keypoints[b.0 as usize]))
                        .then(b.2.total_cmp(&a.2))
                        .then(a.1.cmp(&b.1))
                });
                found.dedup_by_key(|c| key(&im.keypoints[c.0 as usize]));
                (m, found)
            })
            .collect();
        let mut added = 0;
        for (m, found) in claims {
            for (f, pid, _) in found {
                let p = self.points[pid as usize]
                    .as_mut()
                    .expect("claimed points exist");
                p.observations.push((m as u32, f));
                p.observations.sort_unstable();
                self.feature_point[m][f as usize] = Some(pid);
                added += 1;
            }
        }
        added
    }

    /// Track completion: adds to each point the observations of its track in
    /// registered images that it does not use yet and that reproject within the
    /// threshold (they may have been PnP outliers under an earlier, worse pose).
    fn complete_tracks(&mut self) -> usize {
        let mut added = 0;
        for pid in 0..self.points.len() {
            let Some(p) = self.points[pid].as_ref() else {
                continue;
            };
            let t = &self.tracks[self.point_track[pid]];
            let extra: Vec<(u32, u32)> = t
                .iter()
                .copied()
                .filter(|&(i, f)| {
                    self.poses[i as usize].is_some()
                        && self.feature_point[i as usize][f as usize].is_none()
                        && self
                            .reproj_error(i as usize, f as usize, &p.xyz)
                            .is_some_and(|e| e <= self.opt.max_reproj_error)
                })
                .collect();
            if !extra.is_empty() {
                added += extra.len();
                for &(i, f) in &extra {
                    self.feature_point[i as usize][f as usize] = Some(pid as u32);
                }
                let p = self.points[pid].as_mut().unwrap();
                p.observations.extend(extra);
                p.observations.sort_unstable();
            }
        }
        added
    }

    /// Removes observations that reproject badly or lie behind a camera, and points
    /// left with fewer than two observations or too small an angle.
    fn filter(&mut self) -> usize {
        let mut removed = 0;
        for pid in 0..self.points.len() {
            let Some(p) = self.points[pid].clone() else {
                continue;
            };
            let keep = observations_within(&p.observations, self.opt.max_reproj_error, |i, f| {
                self.reproj_error(i, f, &p.xyz)
            });
            removed += p.observations.len() - keep.len();
            for &(i, f) in &p.observations {
                self.feature_point[i as usize][f as usize] = None;
            }
            if keep.len() < 2 || !self.rays_span(&keep, &p.xyz, self.opt.min_tri_angle_deg) {
                self.points[pid] = None;
                // The track may be triangulated again later from better poses.
                self.track_points[self.point_track[pid]].retain(|&q| q != pid);
                continue;
            }
            for &(i, f) in &keep {
                self.feature_point[i as usize][f as usize] = Some(pid as u32);
            }
            let err = keep
                .iter()
                .filter_map(|&(i, f)| self.reproj_error(i as usize, f as usize, &p.xyz))
                .sum::<f64>()
                / keep.len() as f64;
            self.points[pid] = Some(Point3D {
                xyz: p.xyz,
                observations: keep,
                error: err,
            });
        }
        removed
    }
}

/// Whether the rays from some two of `centers` meet at `x` at an angle of at least
/// `min_deg` degrees. The first such pair ends the search, so a long track costs
/// about its length, not its square; the outermost pair is tried first, since
/// along a path it is usually the widest.
fn rays_span(centers: &[Vector3<f64>], x: &Vector3<f64>, min_deg: f64) -> bool {
    let wide = |a: usize, b: usize| {
        solvers::triangulation_angle(&centers[a], &centers[b], x).to_degrees() >= min_deg
    };
    let n = centers.len();
    if n >= 2 && wide(0, n - 1) {
        return true;
    }
    (0..n).any(|a| (a + 1..n).any(|b| wide(a, b)))
}

/// The mapper's robust loss (pixels): Cauchy, scale 1.
const LOSS: Loss = Loss::Cauchy(1.0);

/// One bundle adjustment of the mapper.
pub(crate) struct Adjustment<'a> {
    pub iterations: usize,
    /// Poses free to move, by image: a local adjustment, intrinsics held fixed.
    /// `None`: a global one, all poses but the first of `order` (the gauge) free and
    /// the intrinsics as the options say.
    pub free_poses: Option<&'a [bool]>,
    /// An adjustment of the finished model (the principal point is freed from
    /// `principal_point_final_min_images` instead of `principal_point_min_images`).
    pub finished: bool,
    /// The noise model to weight the observations by; `None`: estimated from the
    /// model as it stands.
    pub noise: Option<&'a NoiseModel>,
}

/// The keypoint noise model the adjustment weights observations by: per detection
/// scale and by keypoint shape ([`estimate_noise`]).
#[derive(Clone, Debug)]
pub(crate) struct NoiseModel {
    scale: NoiseByScale,
    shape: NoiseByShape,
}

impl NoiseModel {
    /// The noise model `rec`'s residuals show.
    pub(crate) fn of(rec: &Reconstruction, images: &[MapperImage], opt: &MapperOptions) -> Self {
        let points: Vec<&Point3D> = rec.points.iter().collect();
        let (scale, shape) = estimate_noise(images, &rec.cameras, &rec.poses, &points, opt);
        Self { scale, shape }
    }
}

impl Adjustment<'_> {
    /// A global adjustment while the model grows.
    pub(crate) fn global(iterations: usize) -> Self {
        Self {
            iterations,
            free_poses: None,
            finished: false,
            noise: None,
        }
    }

    /// A global adjustment of the finished model.
    pub(crate) fn finished(iterations: usize) -> Self {
        Self {
            finished: true,
            ..Self::global(iterations)
        }
    }
}

/// Bundle-adjusts the images `order` (all the `points` observe), the points and,
/// as `opt` and `run` say, the poses and intrinsics (principal point under its
/// prior once enough images are registered); returns the solved problem.
pub(crate) fn adjust_model<'p>(
    images: &[MapperImage],
    cameras: &mut Vec<Camera>,
    poses: &mut [Option<Rigid3>],
    order: &[usize],
    points: impl Iterator<Item = &'p mut Point3D>,
    opt: &MapperOptions,
    run: &Adjustment,
) -> BundleProblem {
    let mut index = vec![usize::MAX; images.len()];
    for (k, &i) in order.iter().enumerate() {
        index[i] = k;
    }
    let mut points: Vec<&mut Point3D> = points.collect();
    let mut observations = Vec::new();
    let (weight, shape) = match run.noise {
        Some(n) => (n.scale.clone(), n.shape.clone()),
        None => estimate_noise(images, cameras, poses, &points, opt),
    };
    // A local adjustment holds its long tracks' points, with their observations
    // in the moving images only (`local_ba_max_free_track`).
    let held: Vec<bool> = points
        .iter()
        .map(|p| run.free_poses.is_some() && opt.holds_in_local_adjustment(p))
        .collect();
    for (k, p) in points.iter().enumerate() {
        for &(i, f) in &p.observations {
            if held[k] && !run.free_poses.is_some_and(|free| free[i as usize]) {
                continue;
            }
            let im = &images[i as usize];
            observations.push(Observation {
                image: index[i as usize],
                point: k,
                pixel: im.keypoints[f as usize],
                weight: weight.of(im.scales.get(f as usize).copied()),
                shape: im
                    .shapes
                    .get(f as usize)
                    .map_or(Matrix2::identity(), |h| shape.whitening(h)),
            });
        }
    }
    let refine_intrinsics = opt.refine_intrinsics && run.free_poses.is_none();
    // Only the cameras of the adjusted images: another model's camera has no
    // observations here, and free parameters without any would make the system
    // singular.
    let mut in_use = vec![false; cameras.len()];
    for &i in order {
        in_use[images[i].camera] = true;
    }
    let free_pp: Vec<bool> = free_principal_points(order, images, cameras.len(), opt, run.finished)
        .into_iter()
        .enumerate()
        .map(|(k, free)| free && refine_intrinsics && !opt.holds_focal(k))
        .collect();
    let camera_free = cameras
        .iter()
        .zip(&in_use)
        .zip(&free_pp)
        .enumerate()
        .map(|(k, ((c, &used), &pp))| {
            if refine_intrinsics && used && opt.refines_camera(k) {
                let mut free = crate::camera_models::free_intrinsics(c, pp);
                if opt.holds_focal(k) {
                    free[..c.model.focal_count()].fill(false);
                }
                free
            } else {
                vec![false; c.model.num_params()]
            }
        })
        .collect();
    let camera_priors = crate::camera_models::principal_point_priors(
        cameras,
        opt.principal_point_prior,
        opt.principal_point_prior_loss,
    )
    .into_iter()
    .filter(|p| free_pp[p.camera])
    .collect();
    let fixed: Vec<bool> = match run.free_poses {
        Some(free) => order.iter().map(|&i| !free[i]).collect(),
        None => (0..order.len()).map(|k| k == 0).collect(),
    };
    let mut problem = BundleProblem {
        cameras: cameras.clone(),
        camera_free,
        poses: order.iter().map(|&i| poses[i].unwrap()).collect(),
        image_camera: order.iter().map(|&i| images[i].camera).collect(),
        fixed_poses: fixed,
        points: points.iter().map(|p| p.xyz).collect(),
        fixed_points: held,
        observations,
        loss: LOSS,
        camera_priors,
    };
    solve(
        &mut problem,
        &BundleOptions {
            max_iterations: run.iterations,
            ..Default::default()
        },
    );
    cameras.clone_from(&problem.cameras);
    for (k, &i) in order.iter().enumerate() {
        poses[i] = Some(problem.poses[k]);
    }
    for (p, x) in points.iter_mut().zip(&problem.points) {
        p.xyz = *x;
    }
    problem
}

/// Noise of keypoint positions by keypoint shape: an extremum of anisotropic
/// curvature is located less precisely along its flat direction. With the shape
/// `H` (the DoG Hessian scaled to determinant 1, eigenvalues `a >= 1` and `1/a`),
/// the model takes the ratio of the error's standard deviations along the flat and
/// the sharp axis as `a^(2e)` and whitens the residual by `H^e`. `e` is fitted to
/// the model's own leave-one-out residuals ([`leave_one_out_noise`]): the `H^-2`
/// covariance of image noise alone (Zeisl et al., BMVC 2009) is `e = 1`; between
/// photos taken from different viewpoints the shared sets measure 0.63–0.72
/// (Strecha), 0.80 (the Middlebury temple) and 0.90 (the dinosaur's video frames).
#[derive(Clone, Debug, Default)]
struct NoiseByShape {
    /// 0 for isotropic noise.
    exponent: f64,
}

impl NoiseByShape {
    const MIN_PER_BIN: usize = 200;
    /// Tracks shorter than this leave too few other views to re-triangulate from.
    const MIN_TRACK: usize = 3;
    /// The largest exponent: image noise alone (the `H^-2` covariance of Zeisl et
    /// al.); the changes of viewpoint between photos add errors of their own, not
    /// aligned with the keypoints' axes.
    const MAX_EXPONENT: f64 = 1.0;
    /// The largest anisotropy a whitening uses.
    const MAX_ANISOTROPY: f64 = 10.0;
    /// Steps of the root search for the exponent at most, and the bracket's width
    /// or step at which it stops.
    const ROOT_STEPS: usize = 8;
    const TOLERANCE: f64 = 0.005;
    /// Rounds of the scale weights' fixed point at most (each stops early once no
    /// weight moves by 2 %).
    const SCALE_ROUNDS: usize = 6;
    /// Leave-one-out residuals used at most (an even subset of the tracks beyond).
    const MAX_SAMPLES: usize = 20_000;
    /// Bins of anisotropy, a quarter of log2 wide (the edge test keeps `a` below
    /// ~3.2, bin 6, for the default edge threshold of 10).
    const BINS: usize = 12;

    /// The residual whitening of a keypoint of shape `h`.
    fn whitening(&self, h: &[f64; 3]) -> Matrix2<f64> {
        match shape_axes(h) {
            Some((a, v)) => self.whitening_on_axes(a, &v),
            None => Matrix2::identity(),
        }
    }

    /// The whitening of a keypoint of anisotropy `a` and sharp axis `v` (unit):
    /// `H^e = a^e v v^T + a^-e (I - v v^T)`.
    fn whitening_on_axes(&self, a: f64, v: &Vector2<f64>) -> Matrix2<f64> {
        if self.exponent == 0.0 {
            return Matrix2::identity();
        }
        // SIFT's edge test keeps `a` below ~3.2; shapes from elsewhere are capped.
        let a = a.min(Self::MAX_ANISOTROPY);
        let (hi, lo) = (a.powf(self.exponent), a.powf(-self.exponent));
        let p = v * v.transpose();
        p * hi + (Matrix2::identity() - p) * lo
    }
}

/// The anisotropy `a >= 1` of a keypoint shape (symmetric positive definite
/// `(h11, h12, h22)`, any determinant) and its sharp axis: the unit eigenvector
/// of the larger eigenvalue. `None` for shapes that are not positive definite.
fn shape_axes(h: &[f64; 3]) -> Option<(f64, Vector2<f64>)> {
    let [a, b, c] = *h;
    let det = a * c - b * b;
    if !(det > 0.0 && a > 0.0 && det.is_finite()) {
        return None;
    }
    let half_tr = 0.5 * (a + c) / det.sqrt();
    let gap = (half_tr * half_tr - 1.0).max(0.0).sqrt();
    let big = half_tr + gap;
    // Eigenvector of the larger eigenvalue of the unit-determinant shape.
    let (a1, b1, c1) = (a / det.sqrt(), b / det.sqrt(), c / det.sqrt());
    let v = if (big - c1).abs() >= (big - a1).abs() {
        Vector2::new(big - c1, b1)
    } else {
        Vector2::new(b1, big - a1)
    };
    let n = v.norm();
    Some(if n > 1e-12 {
        (big, v / n)
    } else {
        (1.0, Vector2::new(1.0, 0.0))
    })
}

/// The noise model an adjustment of `points` weighs by, as `opt` asks: the scale
/// weights from the residuals, then both parts from the leave-one-out residuals.
fn estimate_noise<P: std::borrow::Borrow<Point3D>>(
    images: &[MapperImage],
    cameras: &[Camera],
    poses: &[Option<Rigid3>],
    points: &[P],
    opt: &MapperOptions,
) -> (NoiseByScale, NoiseByShape) {
    let scale = if opt.scale_dependent_noise {
        noise_by_scale(images, cameras, poses, points)
    } else {
        NoiseByScale::default()
    };
    if opt.anisotropic_noise || opt.scale_dependent_noise {
        leave_one_out_noise(images, cameras, poses, points, &scale, opt)
    } else {
        (scale, NoiseByShape::default())
    }
}

/// The middle element of `v` (the upper one of an even count), reordering it.
pub(crate) fn median_in_place(v: &mut [f64]) -> f64 {
    let k = v.len() / 2;
    *v.select_nth_unstable_by(k, f64::total_cmp).1
}

/// One observation as [`leave_one_out_noise`] sees it.
struct NoiseSample {
    residual: Vector2<f64>,
    /// d pixel / d point (world).
    jacobian: Matrix2x3<f64>,
    /// Anisotropy and sharp axis of the keypoint's shape.
    anisotropy: f64,
    axis: Vector2<f64>,
    /// Detection scale of the keypoint, if known.
    scale: Option<f64>,
}

/// Estimates the noise model ([`NoiseByScale`] and [`NoiseByShape`]) from the
/// model's leave-one-out residuals: each observation of a track of at least
/// [`NoiseByShape::MIN_TRACK`] images against its point re-triangulated (one
/// weighted Gauss-Newton step) from the track's other observations. The residuals
/// of the adjusted model itself would not do: a point seen a few times takes up the
/// error where the weighting lets it, so they show whatever noise model was
/// assumed, and more (a synthetic test: coarse keypoints three times as noisy as fine
/// ones look 5.7 times as noisy in the residuals). A leave-one-out residual's
/// covariance is the observation's plus that of the re-triangulated point (Cook &
/// Weisberg 1982), and each residual is standardised by it:
///
/// - the shape exponent `e` is the one at which the residuals' components along
///   and across their keypoints' sharp axes show no anisotropy (in bins of
///   anisotropy, the log-ratio of their robust spreads fitted through the origin,
///   weighted by count, is zero; false position on `[0, 1]`);
/// - each scale bin's weight is rescaled by the median standardised residual of all
///   bins over its own, to a fixed point, starting from `scale` (the estimate from
///   the adjusted model's residuals).
///
/// `opt.anisotropic_noise` and `opt.scale_dependent_noise` say which parts to fit.
fn leave_one_out_noise<P: std::borrow::Borrow<Point3D>>(
    images: &[MapperImage],
    cameras: &[Camera],
    poses: &[Option<Rigid3>],
    points: &[P],
    scale: &NoiseByScale,
    opt: &MapperOptions,
) -> (NoiseByScale, NoiseByShape) {
    use rayon::prelude::*;
    // Tracks (ranges into one sample list) of observations within the mapper's
    // reprojection-error bound.
    let mut samples: Vec<NoiseSample> = Vec::new();
    let mut tracks: Vec<std::ops::Range<usize>> = Vec::new();
    // An even subset of the points is plenty for a few numbers.
    let observations: usize = points.iter().map(|p| p.borrow().observations.len()).sum();
    let stride = observations.div_ceil(NoiseByShape::MAX_SAMPLES).max(1);
    for p in points.iter().step_by(stride) {
        let p: &Point3D = p.borrow();
        let start = samples.len();
        for &(i, f) in &p.observations {
            let im = &images[i as usize];
            let Some(pose) = poses[i as usize] else {
                continue;
            };
            // Keypoints without a shape count as isotropic.
            let (anisotropy, axis) = im
                .shapes
                .get(f as usize)
                .and_then(shape_axes)
                .unwrap_or((1.0, Vector2::x()));
            let Some(pr) = cameras[im.camera].project_with_jacobians(&pose.transform_point(&p.xyz))
            else {
                continue;
            };
            let residual = pr.pixel - im.keypoints[f as usize];
            if residual.norm() > opt.max_reproj_error {
                continue;
            }
            samples.push(NoiseSample {
                residual,
                jacobian: pr.d_point * pose.rotation_matrix(),
                anisotropy,
                axis,
                scale: im.scales.get(f as usize).copied(),
            });
        }
        if samples.len() - start >= NoiseByShape::MIN_TRACK {
            tracks.push(start..samples.len());
        } else {
            samples.truncate(start);
        }
    }
    if samples.len() < 4 * NoiseByShape::MIN_PER_BIN {
        return (scale.clone(), NoiseByShape::default());
    }
    // The leave-one-out residuals standardised under the model (`scale`, `e`), in
    // track order: (anisotropy bin, |component along the sharp axis|, |across it|,
    // detection scale, Mahalanobis norm).
    let pass = |scale: &NoiseByScale, e: f64| -> Vec<(usize, f64, f64, Option<f64>, f64)> {
        let model = NoiseByShape { exponent: e };
        tracks
            .par_chunks(32)
            .flat_map_iter(|chunk: &[std::ops::Range<usize>]| {
                let mut out = Vec::new();
                let mut info: Vec<Matrix2<f64>> = Vec::new();
                for t in chunk {
                    let obs = &samples[t.clone()];
                    // Information of each observation (inverse covariance, up to the
                    // common noise variance): (w S)^T (w S) with S = H^e.
                    info.clear();
                    info.extend(obs.iter().map(|o| {
                        let w = model.whitening_on_axes(o.anisotropy, &o.axis) * scale.of(o.scale);
                        w.transpose() * w
                    }));
                    let (mut n, mut g) = (nalgebra::Matrix3::zeros(), Vector3::zeros());
                    for (o, m) in obs.iter().zip(&info) {
                        let jt = o.jacobian.transpose() * m;
                        n += jt * o.jacobian;
                        g += jt * o.residual;
                    }
                    for (o, m) in obs.iter().zip(&info) {
                        let jt = o.jacobian.transpose() * m;
                        let (Some(n_other), Some(cov_obs)) =
                            ((n - jt * o.jacobian).try_inverse(), m.try_inverse())
                        else {
                            continue;
                        };
                        // The point without this view: X + d, d = -N_other^-1 (g - J^T M r).
                        let d = -(n_other * (g - jt * o.residual));
                        let r = o.residual + o.jacobian * d;
                        let cov = cov_obs + o.jacobian * n_other * o.jacobian.transpose();
                        let across = Vector2::new(-o.axis.y, o.axis.x);
                        let (vs, vf) = (o.axis.dot(&(cov * o.axis)), across.dot(&(cov * across)));
                        if !(vs > 0.0 && vf > 0.0) {
                            continue;
                        }
                        let bin = ((4.0 * o.anisotropy.log2()).floor() as usize)
                            .min(NoiseByShape::BINS - 1);
                        let Some(ci) = cov.try_inverse() else {
                            continue;
                        };
                        out.push((
                            bin,
                            r.dot(&o.axis).abs() / vs.sqrt(),
                            r.dot(&across).abs() / vf.sqrt(),
                            o.scale,
                            r.dot(&(ci * r)).max(0.0).sqrt(),
                        ));
                    }
                }
                out
            })
            .collect()
    };
    // The anisotropy left in them: the slope of log(spread across / along) on
    // log(anisotropy), through the origin.
    let slope = |scale: &NoiseByScale, e: f64| -> Option<f64> {
        let standardised = pass(scale, e);
        let mut by_bin: Vec<(Vec<f64>, Vec<f64>)> = vec![Default::default(); NoiseByShape::BINS];
        for &(bin, sharp, flat, _, _) in &standardised {
            by_bin[bin].0.push(sharp);
            by_bin[bin].1.push(flat);
        }
        let (mut num, mut den) = (0.0, 0.0);
        for (bin, (sharp, flat)) in by_bin.iter_mut().enumerate() {
            if sharp.len() < NoiseByShape::MIN_PER_BIN {
                continue;
            }
            let (s, f) = (median_in_place(sharp), median_in_place(flat));
            if !(s > 1e-12 && f > 1e-12) {
                continue;
            }
            // The bin's centre anisotropy, as log2.
            let la = (bin as f64 + 0.5) / 4.0;
            let n = sharp.len() as f64;
            num += n * (f / s).log2() * la;
            den += n * la * la;
        }
        (den > 0.0).then(|| num / den)
    };
    // The slope falls as e grows; none left at e = 0 means no anisotropy to model.
    // The root of the slope within [lo, hi] (widened to [0, MAX_EXPONENT] when it lies
    // outside) by false position with the Illinois modification: the slope is
    // smooth and nearly linear in e, so a few evaluations reach the tolerance.
    let exponent = |scale: &NoiseByScale, lo: f64, hi: f64| -> f64 {
        let (mut lo, mut hi) = (lo, hi);
        let (mut s_lo, mut s_hi) = loop {
            match (slope(scale, lo), slope(scale, hi)) {
                (Some(a), Some(b)) if a > 0.0 && b < 0.0 => break (a, b),
                (Some(a), _) if a <= 0.0 && lo == 0.0 => return 0.0,
                (Some(_), Some(b)) if b >= 0.0 && hi == NoiseByShape::MAX_EXPONENT => return hi,
                (Some(_), Some(_)) if lo > 0.0 || hi < NoiseByShape::MAX_EXPONENT => {
                    (lo, hi) = (0.0, NoiseByShape::MAX_EXPONENT)
                }
                _ => return 0.0,
            }
        };
        let mut side = 0;
        let mut last = f64::NAN;
        for _ in 0..NoiseByShape::ROOT_STEPS {
            let mid = (lo * s_hi - hi * s_lo) / (s_hi - s_lo);
            if hi - lo < NoiseByShape::TOLERANCE || (mid - last).abs() < NoiseByShape::TOLERANCE {
                return mid;
            }
            last = mid;
            let Some(s) = slope(scale, mid) else {
                break;
            };
            if s > 0.0 {
                (lo, s_lo) = (mid, s);
                if side == 1 {
                    s_hi *= 0.5;
                }
                side = 1;
            } else {
                (hi, s_hi) = (mid, s);
                if side == -1 {
                    s_lo *= 0.5;
                }
                side = -1;
            }
            if s.abs() < 1e-9 {
                return mid;
            }
        }
        (lo * s_hi - hi * s_lo) / (s_hi - s_lo)
    };
    let fit_exponent = |scale: &NoiseByScale, around: Option<f64>| match around {
        _ if !opt.anisotropic_noise => 0.0,
        None => exponent(scale, 0.0, NoiseByShape::MAX_EXPONENT),
        Some(e) => exponent(
            scale,
            (e - 0.05).max(0.0),
            (e + 0.05).min(NoiseByShape::MAX_EXPONENT),
        ),
    };
    let mut scale = scale.clone();
    let mut e = fit_exponent(&scale, None);
    // Rescale each scale bin's weight by the spread of its standardised residuals
    // against all of them', to a fixed point (the starting weights, from the adjusted
    // model's residuals, overstate the spread between scales), refitting the
    // exponent near where it was after each round.
    for _ in 0..NoiseByShape::SCALE_ROUNDS {
        if !opt.scale_dependent_noise {
            break;
        }
        let z = pass(&scale, e);
        let mut by_bin: std::collections::BTreeMap<i32, Vec<f64>> = Default::default();
        let mut all: Vec<f64> = Vec::with_capacity(z.len());
        for &(_, _, _, sc, m) in &z {
            if let Some(sc) = sc {
                by_bin.entry(NoiseByScale::bin(sc)).or_default().push(m);
            }
            all.push(m);
        }
        if all.len() < 4 * NoiseByScale::MIN_PER_BIN {
            break;
        }
        let global = median_in_place(&mut all).max(1e-12);
        let first = *by_bin.keys().next().unwrap_or(&0);
        let last = *by_bin.keys().last().unwrap_or(&0);
        let mut change = 0.0f64;
        let weights: Vec<Option<f64>> = (first..=last)
            .map(|b| match by_bin.get_mut(&b) {
                Some(v) if v.len() >= NoiseByScale::MIN_PER_BIN => {
                    let old = scale.of_bin(b);
                    let new = (old * global / median_in_place(v).max(1e-12)).clamp(0.25, 4.0);
                    change = change.max((new / old - 1.0).abs());
                    Some(new)
                }
                _ => None,
            })
            .collect();
        if !weights.iter().any(Option::is_some) {
            break;
        }
        scale = NoiseByScale::from_bins(first, weights);
        e = fit_exponent(&scale, Some(e));
        if change < 0.02 {
            break;
        }
    }
    (scale, NoiseByShape { exponent: e })
}

/// The keypoint noise model a finished reconstruction's residuals give (what a
/// further adjustment would weigh its observations by), for reports.
#[derive(Clone, Debug, PartialEq)]
pub struct KeypointNoise {
    /// `e`: residuals are whitened by `H^e`, `H` the keypoint's shape
    /// ([`MapperImage::shapes`]); 0 for isotropic noise.
    pub shape_exponent: f64,
    /// `(lowest detection scale of the half-octave in pixels, noise relative to all
    /// keypoints')`, from the finest half-octave estimated to the coarsest.
    pub relative_noise_by_scale: Vec<(f64, f64)>,
}

/// Estimates the [`KeypointNoise`] of `rec` as its adjustments do (from its
/// leave-one-out residuals, as `opt` asks).
pub fn keypoint_noise(
    images: &[MapperImage],
    rec: &Reconstruction,
    opt: &MapperOptions,
) -> KeypointNoise {
    let (scale, shape) = estimate_noise(images, &rec.cameras, &rec.poses, &rec.points, opt);
    KeypointNoise {
        shape_exponent: shape.exponent,
        relative_noise_by_scale: scale
            .weights
            .iter()
            .enumerate()
            .map(|(k, w)| (2f64.powf((scale.first + k as i32) as f64 / 2.0), 1.0 / w))
            .collect(),
    }
}

/// Noise of keypoint positions by detection scale: a robust standard deviation of
/// the residuals in each half-octave of scale, relative to that of all residuals
/// (from the adjusted model's residuals by [`noise_by_scale`], then from the
/// leave-one-out ones by [`leave_one_out_noise`]). Bins with too few residuals take
/// the weight of the nearest bin that has enough.
#[derive(Clone, Debug, Default)]
struct NoiseByScale {
    /// (first bin, relative weights by bin)
    first: i32,
    weights: Vec<f64>,
}

impl NoiseByScale {
    const MIN_PER_BIN: usize = 200;

    fn bin(scale: f64) -> i32 {
        (2.0 * scale.max(1e-3).log2()).floor().clamp(-8.0, 16.0) as i32
    }

    /// The weight (1 / relative noise) of a keypoint of this scale.
    fn of(&self, scale: Option<f64>) -> f64 {
        match scale {
            Some(s) => self.of_bin(Self::bin(s)),
            None => 1.0,
        }
    }

    /// The weight of a bin (that of the nearest bin estimated outside them; 1 when
    /// none was).
    fn of_bin(&self, bin: i32) -> f64 {
        if self.weights.is_empty() {
            return 1.0;
        }
        let k = (bin - self.first).clamp(0, self.weights.len() as i32 - 1);
        self.weights[k as usize]
    }

    /// The model from the weights of bins `first..`, `None` where a bin has too few
    /// residuals: those take the weight of the nearest bin that has enough (the
    /// lower one on a tie), not the global value — the coarsest keypoints, rare,
    /// are the least precise.
    fn from_bins(first: i32, bins: Vec<Option<f64>>) -> Self {
        let known: Vec<usize> = (0..bins.len()).filter(|&k| bins[k].is_some()).collect();
        if known.is_empty() {
            return Self::default();
        }
        let weights = (0..bins.len())
            .map(|k| {
                let near = *known
                    .iter()
                    .min_by_key(|&&j| (j as i64 - k as i64).abs())
                    .unwrap();
                bins[near].unwrap()
            })
            .collect();
        Self { first, weights }
    }
}

/// Estimates [`NoiseByScale`] from the current residuals of `points`.
fn noise_by_scale<P: std::borrow::Borrow<Point3D>>(
    images: &[MapperImage],
    cameras: &[Camera],
    poses: &[Option<Rigid3>],
    points: &[P],
) -> NoiseByScale {
    let mut by_bin: std::collections::BTreeMap<i32, Vec<f64>> = Default::default();
    let mut all = Vec::new();
    for p in points {
        let p: &Point3D = p.borrow();
        for &(i, f) in &p.observations {
            let im = &images[i as usize];
            let (Some(&s), Some(pose)) = (im.scales.get(f as usize), poses[i as usize]) else {
                continue;
            };
            let Some(px) = cameras[im.camera].project(&pose.transform_point(&p.xyz)) else {
                continue;
            };
            let e = (px - im.keypoints[f as usize]).norm();
            by_bin.entry(NoiseByScale::bin(s)).or_default().push(e);
            all.push(e);
        }
    }
    if all.len() < 4 * NoiseByScale::MIN_PER_BIN {
        return NoiseByScale::default();
    }
    let global = median_in_place(&mut all).max(1e-9);
    let first = *by_bin.keys().next().unwrap_or(&0);
    let last = *by_bin.keys().last().unwrap_or(&0);
    let weights = (first..=last)
        .map(|b| match by_bin.get_mut(&b) {
            Some(v) if v.len() >= NoiseByScale::MIN_PER_BIN => {
                Some((global / median_in_place(v).max(1e-9)).clamp(0.25, 4.0))
            }
            _ => None,
        })
        .collect();
    NoiseByScale::from_bins(first, weights)
}

/// The track of each image feature, if any (the inverse of `tracks`).
pub(crate) fn feature_tracks(images: &[MapperImage], tracks: &[Track]) -> Vec<Vec<Option<u32>>> {
    let mut feature_track: Vec<Vec<Option<u32>>> = images
        .iter()
        .map(|im| vec![None; im.keypoints.len()])
        .collect();
    for (k, t) in tracks.iter().enumerate() {
        for &(i, f) in t {
            feature_track[i as usize][f as usize] = Some(k as u32);
        }
    }
    feature_track
}

/// Median triangulation angle (degrees) of a pair's inliers under its relative pose.
fn pair_median_angle(p: &VerifiedPair, images: &[MapperImage], cams: &[Camera]) -> f64 {
    let Some(pose) = p.pose else { return 0.0 };
    let (c1, c2) = (&cams[images[p.i].camera], &cams[images[p.j].camera]);
    let (p1, p2) = (Matrix3x4::identity(), pose.matrix3x4());
    let center = pose.center();
    let mut angles: Vec<f64> = p
        .inliers
        .iter()
        .filter_map(|m| {
            let a = c1.unproject(&images[p.i].keypoints[m[0] as usize]).ok()?;
            let b = c2.unproject(&images[p.j].keypoints[m[1] as usize]).ok()?;
            let x = solvers::triangulate_dlt(&[p1, p2], &[a, b])?;
            Some(solvers::triangulation_angle(&Vector3::zeros(), &center, &x).to_degrees())
        })
        .collect();
    if angles.is_empty() {
        return 0.0;
    }
    angles.sort_by(f64::total_cmp);
    angles[angles.len() / 2]
}

/// Reconstructs the images from their verified pairs and tracks. `cameras` are the
/// initial (or known) intrinsics.
pub fn incremental_mapping(
    images: &[MapperImage],
    cameras: &[Camera],
    pairs: &[VerifiedPair],
    tracks: &[Track],
    opt: &MapperOptions,
) -> MapperReport {
    mapping(images, cameras, pairs, tracks, opt, None)
}

/// Like [`incremental_mapping`], but the first model grows from `initial` (e.g. the
/// metric upgrade of a projective reconstruction) instead of an initial pair: it is
/// adjusted, its tracks completed, and the remaining images registered into it.
pub fn continue_mapping(
    images: &[MapperImage],
    pairs: &[VerifiedPair],
    tracks: &[Track],
    opt: &MapperOptions,
    initial: Reconstruction,
) -> MapperReport {
    let cameras = initial.cameras.clone();
    mapping(images, &cameras, pairs, tracks, opt, Some(initial))
}

/// Adjusts a finished model again after its keypoints changed (e.g. refined by
/// [`crate::refine_keypoints`]): the final global adjustment of the mapper, with
/// filtering, track completion and re-triangulation. No image is added.
pub fn readjust(
    images: &[MapperImage],
    tracks: &[Track],
    opt: &MapperOptions,
    model: Reconstruction,
) -> Reconstruction {
    let feature_track = feature_tracks(images, tracks);
    let mut st = State::new(images, tracks, opt, model.cameras.clone(), feature_track);
    st.seed(model);
    st.finish();
    st.into_reconstruction()
}

fn mapping(
    images: &[MapperImage],
    cameras: &[Camera],
    pairs: &[VerifiedPair],
    tracks: &[Track],
    opt: &MapperOptions,
    mut initial: Option<Reconstruction>,
) -> MapperReport {
    let n = images.len();
    let feature_track = feature_tracks(images, tracks);
    let mut used = vec![false; n];
    let mut reasons: Vec<Option<String>> = vec![None; n];
    let mut models = Vec::new();
    // Models given up as collapsed: their images stay used, so that no other
    // model tries them again, and are reported unregistered.
    let mut collapsed_models = 0;
    let mut cams = cameras.to_vec();
    // Initial pairs tried for the model being built, and its largest trial so far.
    let mut tried: Vec<(usize, usize)> = Vec::new();
    let mut best_trial: Option<Reconstruction> = None;
    loop {
        let mut failed: Vec<Option<usize>> = vec![None; n];
        let mut st = State::new(images, tracks, opt, cams.clone(), feature_track.clone());
        let mut init_pair = None;
        if let Some(rec) = initial.take() {
            st.seed(rec);
            st.bundle_adjust(30);
            st.filter();
            st.complete_tracks();
            st.triangulate_new();
        } else {
            // Initial pair: many inliers, enough parallax, a relative pose. While no
            // model exists, the angle it needs is halved until one qualifies
            // (down to `init_min_angle_floor_deg`), as COLMAP relaxes its
            // initialisation: forward motion (a car, a corridor) has small angles.
            let choose = |min_angle: f64, planar: bool| {
                let mut best: Option<(f64, &VerifiedPair)> = None;
                for p in pairs {
                    let usable = p.configuration == Configuration::Calibrated
                        || (planar && p.configuration == Configuration::Planar);
                    if used[p.i]
                        || used[p.j]
                        || p.pose.is_none()
                        || !usable
                        || tried.contains(&(p.i, p.j))
                    {
                        continue;
                    }
                    let angle = p
                        .median_triangulation_angle_deg
                        .unwrap_or_else(|| pair_median_angle(p, images, &cams));
                    if p.inliers.len() < opt.init_min_inliers || angle < min_angle {
                        continue;
                    }
                    let score = p.inliers.len() as f64 * (angle / 16.0).min(1.0);
                    if best.is_none_or(|b| score > b.0) {
                        best = Some((score, p));
                    }
                }
                best
            };
            // A planar scene (a facade, flat ground from above) has only planar pairs,
            // whose pose comes from the homography: they start a model when no
            // calibrated pair can.
            let mut best = None;
            for planar in [false, true] {
                let mut min_angle = opt.init_min_angle_deg;
                best = choose(min_angle, planar);
                while best.is_none()
                    && models.is_empty()
                    && min_angle > opt.init_min_angle_floor_deg
                {
                    min_angle = (min_angle / 2.0).max(opt.init_min_angle_floor_deg);
                    best = choose(min_angle, planar);
                }
                if best.is_some() || !models.is_empty() {
                    break;
                }
            }
            let Some((_, init)) = best else {
                // No pair left to try: the largest trial, if any, is the model.
                match best_trial.take() {
                    Some(rec) => {
                        accept(&rec.order, &mut used, &mut reasons);
                        if let Some(why) = collapsed(&rec, opt) {
                            give_up(&rec.order, &why, &mut reasons);
                            collapsed_models += 1;
                        } else {
                            cams = rec.cameras.clone();
                            models.push(rec);
                        }
                        tried.clear();
                        continue;
                    }
                    None => break,
                }
            };
            init_pair = Some((init.i, init.j));
            st.order = vec![init.i, init.j];
            st.poses[init.i] = Some(Rigid3::identity());
            st.poses[init.j] = init.pose;
            st.triangulate_new();
            st.bundle_adjust(30);
            st.filter();
        }
        let mut last_global = st.order.len();
        // Images of the finished models (`used` changes only between models).
        let placed_before = used.iter().filter(|&&u| u).count();
        opt.progress.report(placed_before + st.order.len());
        loop {
            // Next image: the unregistered one that sees the most triangulated points.
            let mut cands: Vec<(usize, usize)> = (0..n)
                .filter(|&i| st.poses[i].is_none() && !used[i])
                .map(|i| {
                    let c = st.feature_track[i]
                        .iter()
                        .filter(|t| t.is_some_and(|t| !st.track_points[t as usize].is_empty()))
                        .count();
                    (c, i)
                })
                .filter(|&(c, i)| c > 0 && failed[i] != Some(c))
                .collect();
            cands.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
            let mut registered = false;
            for &(c, i) in &cands {
                match st.register(i) {
                    Ok(_) => {
                        registered = true;
                        reasons[i] = None;
                        break;
                    }
                    Err(e) => {
                        failed[i] = Some(c);
                        reasons[i] = Some(e);
                    }
                }
            }
            if !registered {
                break;
            }
            opt.progress.report(placed_before + st.order.len());
            st.triangulate_new();
            let nreg = st.order.len();
            if nreg <= opt.global_ba_every_image_up_to
                || nreg as f64 >= opt.global_ba_growth * last_global as f64
            {
                st.bundle_adjust(opt.growth_ba_iterations);
                last_global = nreg;
            } else {
                let new_image = *st.order.last().expect("just registered");
                st.local_bundle_adjust(new_image, 10);
            }
            st.filter();
            st.complete_tracks();
            st.triangulate_new();
        }
        // Final global adjustment with track completion and re-triangulation.
        st.finish();
        let trial = st.into_reconstruction();
        // A trial that kept too few points loses to any that did not.
        let rank = |r: &Reconstruction| (collapsed(r, opt).is_none(), r.num_registered());
        let best = match best_trial.take() {
            Some(b) if rank(&b) >= rank(&trial) => b,
            _ => trial,
        };
        if let Some(pair) = init_pair {
            let placeable = placeable_images(pairs, &used, opt.abs_pose_min_inliers, pair.0);
            let wanted = ((0.8 * placeable as f64).ceil() as usize).min(10);
            if best.num_registered() < wanted && tried.len() + 1 < opt.init_trials {
                tried.push(pair);
                best_trial = Some(best);
                continue;
            }
        }
        tried.clear();
        accept(&best.order, &mut used, &mut reasons);
        if let Some(why) = collapsed(&best, opt) {
            give_up(&best.order, &why, &mut reasons);
            collapsed_models += 1;
        } else if best.num_registered() >= opt.min_model_size {
            cams = best.cameras.clone();
            models.push(best);
        } else {
            break;
        }
    }
    models.sort_by_key(|m| std::cmp::Reverse(m.num_registered()));
    let mut unregistered = Vec::new();
    let has_pair: Vec<bool> = (0..n)
        .map(|i| {
            pairs
                .iter()
                .any(|p| (p.i == i || p.j == i) && p.inliers.len() >= 15)
        })
        .collect();
    // Registered: in a model kept (a used image may be in one given up).
    let mut placed = vec![false; n];
    for m in &models {
        for &i in &m.order {
            placed[i] = true;
        }
    }
    for i in 0..n {
        if !placed[i] {
            let why = if images[i].keypoints.is_empty() {
                "no features".to_string()
            } else if !has_pair[i] {
                "no verified pair with another image".to_string()
            } else {
                reasons[i]
                    .clone()
                    .unwrap_or_else(|| "not connected to a reconstructed model".to_string())
            };
            unregistered.push((i, why));
        }
    }
    MapperReport {
        models,
        unregistered,
        collapsed: collapsed_models,
    }
}

/// Whether `a` exceeds `b` by more than chance: by three standard deviations of
/// the difference were each count as likely to be the other's (`a - b >= 3
/// sqrt(a + b)`, and `a > b`). Three, not two: a model tries tens to hundreds
/// of registrations, and a 2.3 % chance of a wrong lead per try is too much
/// (a courtyard of 48 alike views placed one wrong at two, none at three).
fn clearly_more(a: usize, b: usize) -> bool {
    let (a, b) = (a as f64, b as f64);
    a > b && a - b >= 3.0 * (a + b).sqrt()
}

/// The inliers of a rival model among a RANSAC result's outliers (the model
/// `rival` builds from their indices, searched with `threshold` and `seed`) when
/// the result's `best` of its `inliers` are not [`clearly_more`] than the
/// rival's; `None` when the result stands out, or when even all the outliers
/// could not rival it.
pub(crate) fn tying_rival<E: parallax_robust::Estimator>(
    best: usize,
    inliers: &[bool],
    rival: impl FnOnce(&[usize]) -> Option<E>,
    threshold: f64,
    seed: u64,
) -> Option<usize> {
    if clearly_more(best, inliers.len() - best) {
        return None;
    }
    let rest: Vec<usize> = (0..inliers.len()).filter(|&k| !inliers[k]).collect();
    let est = rival(&rest)?;
    if rest.len() < est.sample_size() {
        return None;
    }
    let r = ransac(
        &est,
        &RansacOptions {
            threshold,
            seed,
            // A weaker rival could not make the result ambiguous.
            min_useful_inliers: least_rival(best),
            ..Default::default()
        },
    )
    .ok()?;
    (!clearly_more(best, r.num_inliers)).then_some(r.num_inliers)
}

/// The fewest inliers with which a rival keeps `a` from being
/// [`clearly_more`]: the smallest `b` with `a - b < 3 sqrt(a + b)`, i.e.
/// `b > (sqrt(9/4 + 2a) - 3/2)^2 - a`.
fn least_rival(a: usize) -> usize {
    let bound = ((2.25 + 2.0 * a as f64).sqrt() - 1.5).powi(2) - a as f64;
    // The closed form, made exact against rounding.
    let mut b = (bound.floor().max(-1.0) as i64 + 1) as usize;
    while b > 0 && !clearly_more(a, b - 1) {
        b -= 1;
    }
    while clearly_more(a, b) {
        b += 1;
    }
    b
}

/// Why a finished model is no reconstruction, if it is not: it kept fewer points
/// than one registration needs (`abs_pose_min_inliers`). Views with no parallax
/// between them (a rotation about one point, a panorama) can be registered from
/// points triangulated under a wrong focal, and the adjustment then finds the pure
/// rotation, leaves every point without parallax, and the filter removes them.
fn collapsed(rec: &Reconstruction, opt: &MapperOptions) -> Option<String> {
    (rec.points.len() < opt.abs_pose_min_inliers).then(|| {
        format!(
            "its model of {} images kept only {} points (at least {} needed): the views have too little parallax to triangulate, as in photos turned about one point (a panorama)",
            rec.num_registered(),
            rec.points.len(),
            opt.abs_pose_min_inliers
        )
    })
}

/// Records why the images of a model given up as [`collapsed`] are not registered.
fn give_up(order: &[usize], why: &str, reasons: &mut [Option<String>]) {
    for &i in order {
        reasons[i] = Some(why.to_string());
    }
}

/// Marks a model's images as placed; their reasons for not registering, left by
/// earlier trials, no longer apply.
fn accept(order: &[usize], used: &mut [bool], reasons: &mut [Option<String>]) {
    for &i in order {
        used[i] = true;
        reasons[i] = None;
    }
}

/// Images not yet in a model that verified pairs of at least `min_inliers` connect
/// (through other such images) to `start`: what a model grown from it could take in.
fn placeable_images(
    pairs: &[VerifiedPair],
    used: &[bool],
    min_inliers: usize,
    start: usize,
) -> usize {
    let mut reached = vec![false; used.len()];
    reached[start] = true;
    let mut stack = vec![start];
    let mut count = 1;
    while let Some(a) = stack.pop() {
        for p in pairs {
            if p.inliers.len() < min_inliers || used[p.i] || used[p.j] {
                continue;
            }
            let b = if p.i == a {
                p.j
            } else if p.j == a {
                p.i
            } else {
                continue;
            };
            if !reached[b] {
                reached[b] = true;
                count += 1;
                stack.push(b);
            }
        }
    }
    count
}

/// Which cameras' principal points an adjustment of the images `order` frees (with
/// `opt.refine_principal_point`): those with at least `principal_point_min_images`
/// of them while a model grows, `principal_point_final_min_images` once it is
/// finished. Seen from fewer images, a principal point trades against their poses:
/// with one camera per photo, Herz-Jesus quarter's cameras came out 23 mm off with
/// each principal point free, 8.6 mm with them held at the centre.
pub(crate) fn free_principal_points(
    order: &[usize],
    images: &[MapperImage],
    cameras: usize,
    opt: &MapperOptions,
    finished: bool,
) -> Vec<bool> {
    let mut images_of = vec![0usize; cameras];
    for &i in order {
        images_of[images[i].camera] += 1;
    }
    let min = if finished {
        opt.principal_point_final_min_images
    } else {
        opt.principal_point_min_images
    };
    (images_of.iter().enumerate())
        .map(|(c, &n)| opt.refine_principal_point && opt.refines_camera(c) && n > 0 && n >= min)
        .collect()
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use parallax_synthetic as synth;

    /// A synthetic sequence of `n` views on an arc of `arc_deg` (`synth::multi_view`,
    /// seeded), its images, and tracks in which point `j` is seen by the `window`
    /// consecutive views from `j % (n - window + 1)`.
    pub(crate) fn windowed_sequence(
        seed: u64,
        n: usize,
        points: usize,
        noise_px: f64,
        arc_deg: f64,
        window: usize,
    ) -> (synth::MultiViewScene, Vec<MapperImage>, Vec<Track>) {
        let mut rng = synth::rng(seed);
        let s = synth::multi_view(&mut rng, n, points, noise_px, arc_deg);
        let images: Vec<MapperImage> = (0..n)
            .map(|i| MapperImage {
                name: format!("{i:03}"),
                camera: 0,
                keypoints: s.observations.iter().map(|o| o[i]).collect(),
                scales: vec![1.6; s.observations.len()],
                shapes: Vec::new(),
                descriptors: Vec::new(),
            })
            .collect();
        let tracks: Vec<Track> = (0..s.points.len())
            .map(|j| {
                let first = j % (n - window + 1);
                (first..first + window)
                    .map(|i| (i as u32, j as u32))
                    .collect()
            })
            .collect();
        (s, images, tracks)
    }

    /// Mean distance of the model's camera centres from the truth's after a
    /// similarity alignment.
    fn mean_centre_error(m: &Reconstruction, truth: &[Rigid3]) -> f64 {
        let est: Vec<Vector3<f64>> = (0..truth.len())
            .map(|i| m.poses[i].unwrap().center())
            .collect();
        let gt: Vec<Vector3<f64>> = truth.iter().map(|p| p.center()).collect();
        let sim = parallax_solvers::umeyama(&est, &gt, true).unwrap();
        est.iter()
            .zip(&gt)
            .map(|(a, b)| (sim.transform_point(a) - b).norm())
            .sum::<f64>()
            / truth.len() as f64
    }

    /// Images of `n` views whose feature `j` is point `j`'s observation
    /// `obs[j][i]`, and the tracks of points seen in every view.
    fn seen_in_every_view(obs: &[Vec<Vector2<f64>>], n: usize) -> (Vec<MapperImage>, Vec<Track>) {
        let images = (0..n)
            .map(|i| MapperImage {
                name: format!("{i}"),
                camera: 0,
                keypoints: obs.iter().map(|o| o[i]).collect(),
                scales: vec![1.6; obs.len()],
                shapes: Vec::new(),
                descriptors: Vec::new(),
            })
            .collect();
        let tracks = (0..obs.len())
            .map(|j| (0..n).map(|i| (i as u32, j as u32)).collect())
            .collect();
        (images, tracks)
    }

    /// Point `j` seen as feature `j` in the `len` views `j, j + 1, ...` (mod `n`).
    fn wrapping_tracks(points: usize, n: usize, len: usize) -> Vec<Track> {
        (0..points)
            .map(|j| {
                let mut t: Vec<(u32, u32)> =
                    (0..len).map(|k| (((j + k) % n) as u32, j as u32)).collect();
                t.sort_unstable();
                t
            })
            .collect()
    }

    /// The mapping of a scene that must give one model.
    fn single_model(
        images: &[MapperImage],
        camera: &Camera,
        pairs: &[VerifiedPair],
        tracks: &[Track],
        opt: &MapperOptions,
    ) -> Reconstruction {
        let rep = incremental_mapping(images, std::slice::from_ref(camera), pairs, tracks, opt);
        assert_eq!(rep.models.len(), 1, "{:?}", rep.unregistered);
        rep.models.into_iter().next().unwrap()
    }

    /// Verified pairs made from the tracks (their common points as inliers) and the
    /// true relative poses, for the pairs given that share at least `min_inliers`.
    fn pairs_from_tracks(
        tracks: &[Track],
        truth: &[Rigid3],
        pairs: impl Iterator<Item = (usize, usize)>,
        min_inliers: usize,
    ) -> Vec<VerifiedPair> {
        pairs
            .filter_map(|(i, k)| {
                let inliers: Vec<[u32; 2]> = tracks
                    .iter()
                    .enumerate()
                    .filter(|(_, t)| {
                        t.iter().any(|o| o.0 as usize == i) && t.iter().any(|o| o.0 as usize == k)
                    })
                    .map(|(j, _)| [j as u32, j as u32])
                    .collect();
                if inliers.len() < min_inliers {
                    return None;
                }
                let rel = truth[k].compose(&truth[i].inverse());
                let pose = Rigid3::from_rt(&rel.rotation_matrix(), &rel.translation.normalize());
                Some(VerifiedPair {
                    i,
                    j: k,
                    inliers,
                    configuration: Configuration::Calibrated,
                    pose: Some(pose),
                    median_triangulation_angle_deg: None,
                })
            })
            .collect()
    }

    /// A long synthetic sequence (local adjustments beyond the first images, global
    /// ones as the model grows) is reconstructed whole and accurately.
    #[test]
    fn long_sequence_with_local_adjustments() {
        let n = 40;
        // Each point is seen by a window of 8 consecutive views.
        let (s, images, tracks) = windowed_sequence(17, n, 1500, 0.5, 150.0, 8);
        let near = (0..n).flat_map(|i| (i + 1..(i + 4).min(n)).map(move |k| (i, k)));
        let pairs = pairs_from_tracks(&tracks, &s.cam_from_world, near, 0);
        let opt = MapperOptions {
            global_ba_every_image_up_to: 10,
            ..Default::default()
        };
        let m = &single_model(&images, &s.camera, &pairs, &tracks, &opt);
        assert_eq!(m.num_registered(), n);
        let err = mean_centre_error(m, &s.cam_from_world);
        // Views on an arc of radius 10: centimetre-level with 0.5 px noise.
        assert!(err < 0.05, "mean centre error {err}");
        assert!(m.mean_reprojection_error(&images) < 0.8);
    }

    /// The progress observer hears of every registration (the count of placed
    /// images, ending at all of them) and changes nothing in the result.
    #[test]
    fn progress_is_reported_and_changes_nothing() {
        let n = 12;
        let (s, images, tracks) = windowed_sequence(3, n, 600, 0.5, 60.0, 6);
        let near = (0..n).flat_map(|i| (i + 1..(i + 4).min(n)).map(move |k| (i, k)));
        let pairs = pairs_from_tracks(&tracks, &s.cam_from_world, near, 0);
        let heard = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let log = heard.clone();
        let observed = MapperOptions {
            progress: MappingProgress::new(move |k| log.lock().unwrap().push(k)),
            ..Default::default()
        };
        assert!(format!("{observed:?}").contains("MappingProgress(observed)"));
        let a = single_model(&images, &s.camera, &pairs, &tracks, &observed);
        let b = single_model(
            &images,
            &s.camera,
            &pairs,
            &tracks,
            &MapperOptions::default(),
        );
        let heard = heard.lock().unwrap().clone();
        // The initial pair, then one report per registered image.
        assert_eq!(heard, (2..=n).collect::<Vec<_>>());
        assert_eq!(a.num_registered(), n);
        assert_eq!(a.poses, b.poses);
        assert_eq!(a.cameras, b.cameras);
    }

    /// Four views where the pair with the most inliers is a dead end: from views 0
    /// and 1, view 2 sees only 20 of their points and view 3 none. Taking the first
    /// pair leaves half the set out; trying further initial pairs registers all four.
    #[test]
    fn another_initial_pair_when_the_first_is_a_dead_end() {
        let mut rng = synth::rng(23);
        let n = 4;
        let s = synth::multi_view(&mut rng, n, 900, 0.5, 60.0);
        let images: Vec<MapperImage> = (0..n)
            .map(|i| MapperImage {
                keypoints: s.observations.iter().map(|o| o[i]).collect(),
                scales: vec![1.6; s.observations.len()],
                ..MapperImage::new(format!("{i}"), 0)
            })
            .collect();
        // Points 0..420 in views 0 and 1 (400 of them only there, 20 also in 2),
        // 420..770 in views 1, 2 and 3, 770..810 in views 0, 2 and 3.
        let tracks: Vec<Track> = (0..810u32)
            .map(|j| {
                let views: &[u32] = match j {
                    0..400 => &[0, 1],
                    400..420 => &[0, 1, 2],
                    420..770 => &[1, 2, 3],
                    _ => &[0, 2, 3],
                };
                views.iter().map(|&i| (i, j)).collect()
            })
            .collect();
        let all = (0..n).flat_map(|i| (i + 1..n).map(move |k| (i, k)));
        let pairs = pairs_from_tracks(&tracks, &s.cam_from_world, all, 15);
        let first = MapperOptions {
            init_trials: 1,
            ..Default::default()
        };
        let rep = incremental_mapping(
            &images,
            std::slice::from_ref(&s.camera),
            &pairs,
            &tracks,
            &first,
        );
        assert_eq!(
            rep.models[0].num_registered(),
            2,
            "the first pair is not a dead end"
        );
        let m = &single_model(
            &images,
            &s.camera,
            &pairs,
            &tracks,
            &MapperOptions::default(),
        );
        assert_eq!(m.num_registered(), n);
        let err = mean_centre_error(m, &s.cam_from_world);
        assert!(err < 0.05, "mean centre error {err}");
    }

    /// Keypoint noise whose spread along the flat axis of each keypoint's shape is
    /// `a^(2e)` times that along its sharp axis (anisotropy `a` up to 3, random
    /// axes, e = 0.5): the exponent is recovered from the model's leave-one-out
    /// residuals, whether the model was adjusted with isotropic or anisotropic
    /// weights, and whitening by it makes the poses more accurate.
    #[test]
    fn noise_by_shape_recovers_the_exponent_and_helps() {
        let mut rng = synth::rng(23);
        let n = 8;
        let s = synth::multi_view(&mut rng, n, 1500, 0.0, 60.0);
        let e_true = 0.5;
        let mut images: Vec<MapperImage> = (0..n)
            .map(|i| MapperImage {
                name: format!("{i}"),
                camera: 0,
                keypoints: Vec::new(),
                scales: vec![1.6; s.points.len()],
                shapes: Vec::new(),
                descriptors: Vec::new(),
            })
            .collect();
        // Anisotropies and axes spread evenly (Weyl sequences).
        let mut k = 0.0;
        for obs in &s.observations {
            for (i, px) in obs.iter().enumerate() {
                k += 1.0;
                let a = 1.0 + 2.0 * (k * 0.618_034f64).fract();
                let t = std::f64::consts::PI * (k * 0.414_214f64).fract();
                let (sharp, flat) = (
                    Vector2::new(t.cos(), t.sin()),
                    Vector2::new(-t.sin(), t.cos()),
                );
                let noise = sharp * (0.4 * a.powf(-e_true) * synth::gaussian(&mut rng))
                    + flat * (0.4 * a.powf(e_true) * synth::gaussian(&mut rng));
                images[i].keypoints.push(px + noise);
                // H = a v v^T + (1/a) w w^T, scaled by 3 (any determinant will do).
                let h = (sharp * sharp.transpose() * a + flat * flat.transpose() / a) * 3.0;
                images[i].shapes.push([h[(0, 0)], h[(0, 1)], h[(1, 1)]]);
            }
        }
        let tracks: Vec<Track> = (0..s.points.len())
            .map(|j| (0..n as u32).map(|i| (i, j as u32)).collect())
            .collect();
        let all = (0..n).flat_map(|i| (i + 1..n).map(move |k| (i, k)));
        let pairs = pairs_from_tracks(&tracks, &s.cam_from_world, all, 50);
        let run = |anisotropic_noise: bool| {
            let opt = MapperOptions {
                anisotropic_noise,
                ..Default::default()
            };
            let mut m = single_model(&images, &s.camera, &pairs, &tracks, &opt);
            assert_eq!(m.num_registered(), n);
            let points: Vec<&mut Point3D> = m.points.iter_mut().collect();
            let e = leave_one_out_noise(
                &images,
                &m.cameras,
                &m.poses,
                &points,
                &Default::default(),
                &MapperOptions::default(),
            )
            .1
            .exponent;
            (mean_centre_error(&m, &s.cam_from_world), e)
        };
        let (iso_err, iso_e) = run(false);
        let (aniso_err, aniso_e) = run(true);
        for e in [iso_e, aniso_e] {
            assert!(
                (e - e_true).abs() < 0.05,
                "exponent {e} (iso {iso_e}, aniso {aniso_e})"
            );
        }
        assert!(
            aniso_err < 0.9 * iso_err,
            "centre error {aniso_err} with shapes, {iso_err} without"
        );
    }

    /// Keypoints at two scales, the coarse ones three times as noisy, on tracks of
    /// four views: the leave-one-out estimate gives them a third of the fine ones'
    /// weight, where the residuals of the adjusted model alone overstate the ratio
    /// (a point seen a few times sits nearer its more trusted observations).
    #[test]
    fn scale_noise_from_leave_one_out_residuals() {
        let mut rng = synth::rng(29);
        let n = 8;
        let s = synth::multi_view(&mut rng, n, 2000, 0.0, 60.0);
        let mut images: Vec<MapperImage> = (0..n)
            .map(|i| MapperImage::new(format!("{i}"), 0))
            .collect();
        for (j, obs) in s.observations.iter().enumerate() {
            for (i, px) in obs.iter().enumerate() {
                let (scale, sigma) = if (i + j) % 2 == 0 {
                    (1.6, 0.2)
                } else {
                    (6.4, 0.6)
                };
                let noise = Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng));
                images[i].keypoints.push(px + noise * sigma);
                images[i].scales.push(scale);
            }
        }
        let tracks = wrapping_tracks(s.points.len(), n, 4);
        let all = (0..n).flat_map(|i| (i + 1..n).map(move |k| (i, k)));
        let pairs = pairs_from_tracks(&tracks, &s.cam_from_world, all, 50);
        let mut m = single_model(
            &images,
            &s.camera,
            &pairs,
            &tracks,
            &MapperOptions::default(),
        );
        let points: Vec<&mut Point3D> = m.points.iter_mut().collect();
        let raw = noise_by_scale(&images, &m.cameras, &m.poses, &points);
        let (loo, _) = leave_one_out_noise(
            &images,
            &m.cameras,
            &m.poses,
            &points,
            &raw,
            &MapperOptions::default(),
        );
        let ratio = |w: &NoiseByScale| w.of(Some(1.6)) / w.of(Some(6.4));
        assert!(
            (ratio(&loo) - 3.0).abs() < 0.3,
            "leave-one-out weight ratio {} (residuals {})",
            ratio(&loo),
            ratio(&raw)
        );
        assert!(
            (ratio(&loo) - 3.0).abs() < (ratio(&raw) - 3.0).abs(),
            "leave-one-out {} vs residuals {}",
            ratio(&loo),
            ratio(&raw)
        );
    }

    /// `least_rival` is the boundary of `clearly_more`, and a pose leads a rival
    /// clearly only by a margin that grows as the square root of their counts.
    #[test]
    fn a_rival_needs_as_many_inliers_as_chance_allows() {
        for a in 0..2000 {
            let b = least_rival(a);
            assert!(!clearly_more(a, b), "{a} {b}");
            assert!(b == 0 || clearly_more(a, b - 1), "{a} {b}");
        }
        assert!(clearly_more(30, 10) && !clearly_more(30, 11));
        assert!(clearly_more(118, 76) && !clearly_more(118, 77));
        assert!(!clearly_more(32, 32) && !clearly_more(0, 0));
    }

    /// The early-stopping check decides as the largest angle over all pairs does,
    /// on tracks whose widest pair is anywhere, and at the threshold's edge.
    #[test]
    fn rays_span_decides_as_the_largest_angle() {
        let mut rng = synth::rng(5);
        for trial in 0..400 {
            let n = 2 + trial % 10;
            let spread = [0.005, 0.02, 0.15][trial % 3];
            let centers: Vec<Vector3<f64>> = (0..n)
                .map(|_| {
                    let (u, v) = (synth::gaussian(&mut rng), synth::gaussian(&mut rng));
                    Vector3::new(spread * u, spread * v, 0.0)
                })
                .collect();
            let x = Vector3::new(0.0, 0.0, 1.0);
            let mut largest = 0f64;
            for a in 0..n {
                for b in a + 1..n {
                    largest = largest.max(
                        solvers::triangulation_angle(&centers[a], &centers[b], &x).to_degrees(),
                    );
                }
            }
            for min_deg in [1.5, largest, largest * (1.0 + 1e-12)] {
                assert_eq!(
                    rays_span(&centers, &x, min_deg),
                    largest >= min_deg,
                    "{trial}"
                );
            }
        }
    }

    /// The sharp axis and anisotropy of a keypoint shape.
    #[test]
    fn shape_axes_of_a_known_shape() {
        let t: f64 = 0.3;
        let (v, w) = (
            Vector2::new(t.cos(), t.sin()),
            Vector2::new(-t.sin(), t.cos()),
        );
        let h = (v * v.transpose() * 2.5 + w * w.transpose() / 2.5) * 0.7;
        let (a, axis) = shape_axes(&[h[(0, 0)], h[(0, 1)], h[(1, 1)]]).unwrap();
        assert!((a - 2.5).abs() < 1e-9, "{a}");
        assert!(axis.dot(&v).abs() > 1.0 - 1e-9, "{axis:?}");
        let (a, _) = shape_axes(&[2.0, 0.0, 2.0]).unwrap();
        assert!((a - 1.0).abs() < 1e-12);
        assert!(shape_axes(&[1.0, 2.0, 1.0]).is_none());
        assert!(shape_axes(&[-1.0, 0.0, -1.0]).is_none());
        // Whitening by H^e, e = 0.5: det 1, eigenvalues a^(1/2) on the sharp axis.
        let wgt = NoiseByShape { exponent: 0.5 }.whitening(&[h[(0, 0)], h[(0, 1)], h[(1, 1)]]);
        assert!((wgt.determinant() - 1.0).abs() < 1e-9);
        assert!(((wgt * v).norm() - 2.5f64.sqrt()).abs() < 1e-9);
    }

    /// Track extension: points whose tracks hold only some of the views that see
    /// them get the others back by guided matching, and never a distractor (a
    /// keypoint next to the projection with an unrelated descriptor).
    #[test]
    fn track_extension_recovers_missed_observations() {
        use parallax_features::DESCRIPTOR_SIZE;
        let mut rng = synth::rng(31);
        let n = 8;
        let s = synth::multi_view(&mut rng, n, 600, 0.3, 60.0);
        let np = s.points.len();
        let mut next = {
            let mut state = 99u64;
            move || {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (state >> 33) as u32
            }
        };
        let point_desc: Vec<Vec<u8>> = (0..np)
            .map(|_| (0..DESCRIPTOR_SIZE).map(|_| (next() % 200) as u8).collect())
            .collect();
        let images: Vec<MapperImage> = (0..n)
            .map(|i| {
                let mut keypoints: Vec<Vector2<f64>> =
                    s.observations.iter().map(|o| o[i]).collect();
                let mut descriptors = Vec::new();
                for d in &point_desc {
                    descriptors.extend(d.iter().map(|&v| v.saturating_add((next() % 8) as u8)));
                }
                // Distractors 0.7 px from every fifth point's keypoint.
                for j in (0..np).step_by(5) {
                    keypoints.push(s.observations[j][i] + Vector2::new(0.5, -0.5));
                    descriptors.extend((0..DESCRIPTOR_SIZE).map(|_| (next() % 200) as u8));
                }
                MapperImage {
                    name: format!("{i}"),
                    camera: 0,
                    scales: vec![1.6; keypoints.len()],
                    shapes: Vec::new(),
                    keypoints,
                    descriptors,
                }
            })
            .collect();
        let tracks = wrapping_tracks(np, n, 4);
        let all = (0..n).flat_map(|i| (i + 1..n).map(move |k| (i, k)));
        let pairs = pairs_from_tracks(&tracks, &s.cam_from_world, all, 50);
        let run = |ext: Option<TrackExtension>| {
            let opt = MapperOptions {
                track_extension: ext,
                ..Default::default()
            };
            single_model(&images, &s.camera, &pairs, &tracks, &opt)
        };
        let plain = run(None);
        let extended = run(Some(TrackExtension::default()));
        let mean_len = |m: &Reconstruction| m.num_observations() as f64 / m.points.len() as f64;
        assert!(mean_len(&plain) <= 4.0 + 1e-9, "{}", mean_len(&plain));
        assert!(
            mean_len(&extended) > 7.5,
            "mean track length {}",
            mean_len(&extended)
        );
        for p in &extended.points {
            let f = p.observations[0].1;
            assert!((f as usize) < np, "a distractor joined a point");
            assert!(
                p.observations.iter().all(|o| o.1 == f),
                "observations of different points: {:?}",
                p.observations
            );
        }
        assert!(
            mean_centre_error(&extended, &s.cam_from_world)
                <= mean_centre_error(&plain, &s.cam_from_world) * 1.05
        );
    }

    /// Views turned about one centre, with pairs that claim a translation (as the
    /// decomposition of a rotation's homography gives through a wrong focal):
    /// the adjustment finds the rotation, no point keeps its parallax, and the
    /// mapper gives the model up and says why, instead of reporting views placed
    /// from a handful of points.
    #[test]
    fn a_model_without_parallax_is_given_up() {
        let mut rng = synth::rng(31);
        let n = 5;
        let camera = synth::default_camera();
        let poses: Vec<Rigid3> = (0..n)
            .map(|i| {
                let r = nalgebra::Rotation3::from_euler_angles(0.0, 0.06 * i as f64, 0.0);
                Rigid3::from_rt(r.matrix(), &Vector3::zeros())
            })
            .collect();
        let mut obs: Vec<Vec<Vector2<f64>>> = Vec::new();
        while obs.len() < 800 {
            let x = Vector3::new(
                6.0 * (synth::gaussian(&mut rng) * 0.5).clamp(-1.0, 1.0),
                4.0 * (synth::gaussian(&mut rng) * 0.5).clamp(-1.0, 1.0),
                4.0 + 8.0 * synth::gaussian(&mut rng).abs().min(1.0),
            );
            let px: Option<Vec<Vector2<f64>>> = poses
                .iter()
                .map(|p| {
                    camera.project(&p.transform_point(&x)).map(|q| {
                        q + Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng)) * 0.3
                    })
                })
                .collect();
            if let Some(px) = px.filter(|v| {
                v.iter()
                    .all(|q| q.x > 0.0 && q.y > 0.0 && q.x < 640.0 && q.y < 480.0)
            }) {
                obs.push(px);
            }
        }
        let (images, tracks) = seen_in_every_view(&obs, n);
        // Each pair: its true rotation and a sideways translation it does not have.
        let mut pairs = Vec::new();
        for i in 0..n {
            for k in i + 1..n {
                let rel = poses[k].compose(&poses[i].inverse());
                pairs.push(VerifiedPair {
                    i,
                    j: k,
                    inliers: (0..obs.len() as u32).map(|j| [j, j]).collect(),
                    configuration: Configuration::Calibrated,
                    pose: Some(Rigid3::from_rt(
                        &rel.rotation_matrix(),
                        &Vector3::new(1.0, 0.0, 0.0),
                    )),
                    median_triangulation_angle_deg: Some(5.0),
                });
            }
        }
        let rep = incremental_mapping(
            &images,
            std::slice::from_ref(&camera),
            &pairs,
            &tracks,
            &MapperOptions::default(),
        );
        assert!(rep.models.is_empty(), "{} models", rep.models.len());
        assert!(rep.collapsed >= 1);
        let given_up = rep
            .unregistered
            .iter()
            .filter(|(_, why)| why.contains("too little parallax"))
            .count();
        assert!(given_up >= 2, "{:?}", rep.unregistered);
    }

    /// A planar scene (a wall seen from 8 views): every verified pair is planar, so
    /// the initial pair must come from one (COLMAP starts from such pairs too).
    #[test]
    fn planar_scene_starts_from_a_planar_pair() {
        let mut rng = synth::rng(23);
        let n = 8;
        let s = synth::multi_view(&mut rng, n, 10, 0.0, 50.0);
        // 600 points on the plane z = 0, projected with 0.3 px noise.
        let mut points = Vec::new();
        let mut obs: Vec<Vec<Vector2<f64>>> = Vec::new();
        while points.len() < 600 {
            let x = Vector3::new(
                4.0 * synth::gaussian(&mut rng).clamp(-1.0, 1.0),
                4.0 * synth::gaussian(&mut rng).clamp(-1.0, 1.0),
                0.0,
            );
            let px: Option<Vec<Vector2<f64>>> = s
                .cam_from_world
                .iter()
                .map(|p| {
                    s.camera.project(&p.transform_point(&x)).map(|q| {
                        q + Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng)) * 0.3
                    })
                })
                .collect();
            if let Some(px) = px {
                points.push(x);
                obs.push(px);
            }
        }
        let (images, tracks) = seen_in_every_view(&obs, n);
        let mut pairs = Vec::new();
        for i in 0..n {
            for k in i + 1..n {
                let m: Vec<[u32; 2]> = (0..points.len() as u32).map(|j| [j, j]).collect();
                let g = crate::estimate_two_view(
                    &images[i].keypoints,
                    &images[k].keypoints,
                    &m,
                    None,
                    Some((&s.camera, &s.camera)),
                    &crate::TwoViewOptions::default(),
                );
                if g.inliers.is_empty() {
                    continue;
                }
                assert_ne!(g.configuration, Configuration::Calibrated, "{i}-{k}");
                pairs.push(VerifiedPair {
                    i,
                    j: k,
                    inliers: g.inliers,
                    configuration: g.configuration,
                    pose: g.pose,
                    median_triangulation_angle_deg: None,
                });
            }
        }
        assert!(pairs
            .iter()
            .any(|p| p.configuration == Configuration::Planar));
        let rep = incremental_mapping(
            &images,
            std::slice::from_ref(&s.camera),
            &pairs,
            &tracks,
            &MapperOptions::default(),
        );
        assert_eq!(rep.models.len(), 1, "{:?}", rep.unregistered);
        let m = &rep.models[0];
        assert_eq!(m.num_registered(), n);
        let err = mean_centre_error(m, &s.cam_from_world);
        assert!(err < 0.05, "mean centre error {err}");
    }
}
