//! Corners tracked through a video, as in the seeds' system (Fitzgibbon &
//! Zisserman, "Automatic 3D model acquisition and generation of new images from
//! video sequences", 1998, §3 and §5): corners of each frame (ranked by the least
//! eigenvalue of the structure tensor, Shi & Tomasi 1994), followed into the next
//! by pyramidal Lucas–Kanade ([`parallax_features::klt`]) and aligned again to
//! their first window so that they do not drift, each step checked against the
//! fundamental matrices of the two frames and of frames a few apart by RANSAC, so
//! that a point on a moving object, or one that slid along an edge, ends its track
//! instead of corrupting it. New corners are taken where the frame has too few
//! tracks. Every frame's corners are its keypoints; a track is one scene point,
//! seen in consecutive frames.

use parallax_features::{
    harris_corners, track_points, AnchorAlignment, AnchorPatch, GrayImage, HarrisOptions,
    KltOptions, Pyramid,
};
use parallax_robust::{ransac, FundamentalEstimator, RansacOptions};
use rayon::prelude::*;

/// Identity of a track, unique over the video; tracks born later have larger ids.
pub type TrackId = u32;

/// Options of [`VideoTracker`]. Defaults: up to 4000 tracks, at least `0.5 sqrt(area
/// / max_tracks)` pixels apart (`min_distance` 0), a pyramid down to 32 pixels on the
/// short side (at most 8 levels), corners taken again when fewer than 95 % of the
/// tracks remain, and 1 px of Sampson error against the fundamental matrices of
/// consecutive frames and of frames 4 apart; corners ranked by the least
/// eigenvalue of the structure tensor (Shi & Tomasi); tracks anchored to their
/// first window, ended below a correlation of 0.8 or beyond a shift of 1 px. The
/// corner options' `max_corners` and `min_distance` are set from these.
#[derive(Clone, Debug)]
pub struct VideoTrackerOptions {
    pub klt: KltOptions,
    pub harris: HarrisOptions,
    pub max_tracks: usize,
    /// Smallest distance between corners (pixels); 0: from the frame's area.
    pub min_distance: f32,
    pub max_levels: usize,
    /// Fraction of `max_tracks` below which new corners are taken.
    pub replenish_below: f32,
    /// Sampson error (pixels) beyond which a step is inconsistent with the rigid
    /// motion between the frames.
    pub epipolar_threshold: f64,
    /// Frames back to the one the steps are also checked against: a point that
    /// drifts, or moves with an object, by less than the threshold from one frame
    /// to the next is caught over several. 1: consecutive frames only.
    pub epipolar_gap: usize,
    /// Align each track again, every frame, to its window in the frame where it
    /// was found (affine, [`AnchorPatch`]), so that its errors do not add up from
    /// frame to frame; the track ends where the aligned windows correlate less
    /// than `min_anchor_correlation` or the alignment moves the point more than
    /// `max_anchor_shift` pixels from where Lucas–Kanade put it.
    pub anchored: bool,
    pub min_anchor_correlation: f32,
    pub max_anchor_shift: f32,
    pub seed: u64,
}

impl Default for VideoTrackerOptions {
    fn default() -> Self {
        Self {
            klt: KltOptions::default(),
            harris: HarrisOptions {
                min_eigenvalue: true,
                ..Default::default()
            },
            max_tracks: 4000,
            min_distance: 0.0,
            max_levels: 8,
            replenish_below: 0.95,
            epipolar_threshold: 1.0,
            epipolar_gap: 4,
            anchored: true,
            min_anchor_correlation: 0.8,
            max_anchor_shift: 1.0,
            seed: 0,
        }
    }
}

/// The corners of one frame: positions (Parallax's pixel convention) and their
/// tracks, in increasing track order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameCorners {
    pub positions: Vec<(f32, f32)>,
    pub tracks: Vec<TrackId>,
    /// Of the previous frame's tracks: lost in tracking (flat window, out of the
    /// frame, forward–backward error, or not found again from the first window),
    /// and dropped by the epipolar check.
    pub lost: usize,
    pub rejected: usize,
}

/// Why a frame cannot be tracked.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VideoError {
    #[error("the frame is {got_w}x{got_h}, the video's first frame {w}x{h}: frames of one video share a size")]
    SizeChanged {
        w: usize,
        h: usize,
        got_w: usize,
        got_h: usize,
    },
    #[error("the frame is {w}x{h}: too small to track (at least 32x32)")]
    TooSmall { w: usize, h: usize },
}

/// Tracks corners frame by frame ([`VideoTracker::push`]); deterministic for any
/// thread count.
pub struct VideoTracker {
    opt: VideoTrackerOptions,
    previous: Option<(Pyramid, FrameCorners)>,
    /// With `anchored`: each of the previous frame's tracks' first window and its
    /// affine map to that frame.
    anchors: Vec<(AnchorPatch, [f32; 4])>,
    /// The corners of the last `epipolar_gap` frames, oldest first.
    history: std::collections::VecDeque<FrameCorners>,
    size: Option<(usize, usize)>,
    next_track: TrackId,
}

impl VideoTracker {
    pub fn new(opt: VideoTrackerOptions) -> Self {
        Self {
            opt,
            previous: None,
            anchors: Vec::new(),
            history: Default::default(),
            size: None,
            next_track: 0,
        }
    }

    /// The corners' smallest distance for frames of `w` x `h`.
    pub fn min_distance(&self, w: usize, h: usize) -> f32 {
        if self.opt.min_distance > 0.0 {
            self.opt.min_distance
        } else {
            (0.5 * ((w * h) as f32 / self.opt.max_tracks.max(1) as f32).sqrt()).max(3.0)
        }
    }

    /// The next frame's corners: the previous frame's tracks followed into it, and
    /// new corners where they are too few.
    pub fn push(&mut self, frame: GrayImage) -> Result<FrameCorners, VideoError> {
        let (w, h) = (frame.width, frame.height);
        if w < 32 || h < 32 {
            return Err(VideoError::TooSmall { w, h });
        }
        match self.size {
            Some((sw, sh)) if (sw, sh) != (w, h) => {
                return Err(VideoError::SizeChanged {
                    w: sw,
                    h: sh,
                    got_w: w,
                    got_h: h,
                })
            }
            _ => self.size = Some((w, h)),
        }
        let pyramid = Pyramid::new(frame, self.opt.max_levels.max(1), 32);
        let mut out = FrameCorners::default();
        if let Some((prev_pyr, prev)) = &self.previous {
            let mut moved: Vec<Option<(f32, f32)>> =
                track_points(prev_pyr, &pyramid, &prev.positions, &self.opt.klt)
                    .into_iter()
                    .map(|t| t.map(|t| (t.x, t.y)))
                    .collect();
            if self.opt.anchored {
                let frame = pyramid.level(0);
                let (o, anchors) = (&self.opt, &self.anchors);
                let aligned: Vec<Option<AnchorAlignment>> = (moved.par_iter().enumerate())
                    .map(|(k, m)| {
                        let q = (*m)?;
                        let (anchor, affine) = &anchors[k];
                        let r =
                            anchor.align(frame, q, *affine, o.klt.max_iterations, o.klt.epsilon)?;
                        let shift = ((r.x - q.0).powi(2) + (r.y - q.1).powi(2)).sqrt();
                        (r.correlation >= o.min_anchor_correlation && shift <= o.max_anchor_shift)
                            .then_some(r)
                    })
                    .collect();
                for (k, a) in aligned.into_iter().enumerate() {
                    moved[k] = a.map(|a| (a.x, a.y));
                    if let Some(a) = a {
                        self.anchors[k].1 = a.affine;
                    }
                }
            }
            let kept: Vec<usize> = (0..moved.len()).filter(|&k| moved[k].is_some()).collect();
            out.lost = moved.len() - kept.len();
            let now = |k: usize| moved[k].expect("kept");
            let mut ok = self.epipolar_inliers(
                kept.iter().map(|&k| prev.positions[k]),
                kept.iter().map(|&k| now(k)),
            );
            // Against the frame `epipolar_gap` back, for the tracks it has.
            if self.opt.epipolar_gap > 1 && self.history.len() >= self.opt.epipolar_gap {
                let old = &self.history[0];
                let ids: Vec<TrackId> = kept.iter().map(|&k| prev.tracks[k]).collect();
                let shared = shared_tracks(&old.tracks, &ids);
                let far = self.epipolar_inliers(
                    shared.iter().map(|m| old.positions[m[0] as usize]),
                    shared.iter().map(|m| now(kept[m[1] as usize])),
                );
                for (m, good) in shared.iter().zip(far) {
                    ok[m[1] as usize] &= good;
                }
            }
            let mut survives = vec![false; moved.len()];
            for (&k, good) in kept.iter().zip(ok) {
                if good {
                    out.positions.push(now(k));
                    out.tracks.push(prev.tracks[k]);
                    survives[k] = true;
                } else {
                    out.rejected += 1;
                }
            }
            if self.opt.anchored {
                let all = std::mem::take(&mut self.anchors);
                self.anchors = (all.into_iter().zip(survives))
                    .filter_map(|(a, s)| s.then_some(a))
                    .collect();
            }
        }
        let target = self.opt.max_tracks;
        if (out.positions.len() as f32) < self.opt.replenish_below * target as f32 {
            self.replenish(pyramid.level(0), &mut out);
        }
        if self.opt.epipolar_gap > 1 {
            if self.history.len() >= self.opt.epipolar_gap {
                self.history.pop_front();
            }
            self.history.push_back(out.clone());
        }
        self.previous = Some((pyramid, out.clone()));
        Ok(out)
    }

    /// Which steps agree with one fundamental matrix (all of them when too few to
    /// tell, or when RANSAC finds none: a frame that did not move).
    fn epipolar_inliers(
        &self,
        from: impl Iterator<Item = (f32, f32)>,
        to: impl Iterator<Item = (f32, f32)>,
    ) -> Vec<bool> {
        let v = |p: (f32, f32)| nalgebra::Vector2::new(p.0 as f64, p.1 as f64);
        let x1: Vec<_> = from.map(v).collect();
        let x2: Vec<_> = to.map(v).collect();
        let n = x1.len();
        if n < 15 {
            return vec![true; n];
        }
        let est = FundamentalEstimator::new(x1, x2);
        // A check, not an estimate: plain RANSAC, without local optimisation or a
        // final refinement (3x less time, the same tracks but a handful).
        let opt = RansacOptions {
            threshold: self.opt.epipolar_threshold,
            seed: self.opt.seed,
            final_refinement: false,
            local_optimization: false,
            ..Default::default()
        };
        match ransac(&est, &opt) {
            Ok(r) => r.inliers,
            Err(_) => vec![true; n],
        }
    }

    /// New corners at least the smallest distance from every corner of the frame,
    /// strongest first, up to `max_tracks` in all.
    fn replenish(&mut self, frame: &GrayImage, out: &mut FrameCorners) {
        let (w, h) = (frame.width, frame.height);
        let d = self.min_distance(w, h);
        // Twice the budget: the strongest corners are often those tracked already.
        let harris = HarrisOptions {
            max_corners: 2 * self.opt.max_tracks,
            min_distance: d,
            ..self.opt.harris.clone()
        };
        let corners = harris_corners(frame, &harris);
        let cell = d.max(1.0);
        let gw = (w as f32 / cell).ceil() as usize + 1;
        let gh = (h as f32 / cell).ceil() as usize + 1;
        let mut grid: Vec<Vec<(f32, f32)>> = vec![Vec::new(); gw * gh];
        let at = |p: (f32, f32)| {
            ((p.0 / cell) as usize).min(gw - 1) + gw * ((p.1 / cell) as usize).min(gh - 1)
        };
        for &p in &out.positions {
            grid[at(p)].push(p);
        }
        // The window must fit in the frame for the point to be tracked.
        let margin = self.opt.klt.window_radius as f32 + 1.0;
        for (x, y, _) in corners {
            if out.positions.len() >= self.opt.max_tracks {
                break;
            }
            if x < margin || y < margin || x > w as f32 - margin || y > h as f32 - margin {
                continue;
            }
            let (cx, cy) = ((x / cell) as usize, (y / cell) as usize);
            let near = (cy.saturating_sub(1)..=(cy + 1).min(gh - 1)).any(|yy| {
                (cx.saturating_sub(1)..=(cx + 1).min(gw - 1)).any(|xx| {
                    grid[yy * gw + xx]
                        .iter()
                        .any(|q| (q.0 - x).powi(2) + (q.1 - y).powi(2) < d * d)
                })
            });
            if near {
                continue;
            }
            if self.opt.anchored {
                let Some(anchor) = AnchorPatch::new(frame, x, y, self.opt.klt.window_radius) else {
                    continue;
                };
                self.anchors.push((anchor, [1.0, 0.0, 0.0, 1.0]));
            }
            grid[at((x, y))].push((x, y));
            out.positions.push((x, y));
            out.tracks.push(self.next_track);
            self.next_track += 1;
        }
    }
}

/// The corners that two frames share: `(index in a, index in b)` for each track in
/// both (each frame's tracks in increasing order, as [`FrameCorners`] keeps them).
pub fn shared_tracks(a: &[TrackId], b: &[TrackId]) -> Vec<[u32; 2]> {
    let (mut i, mut j) = (0, 0);
    let mut out = Vec::new();
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            std::cmp::Ordering::Less => i += 1,
            std::cmp::Ordering::Greater => j += 1,
            std::cmp::Ordering::Equal => {
                out.push([i as u32, j as u32]);
                i += 1;
                j += 1;
            }
        }
    }
    out
}

/// The frame pairs to verify: each frame with the frames 1, 2, 3, 4, 6, 8, 12, 16,
/// … (about √2 apart) after it, up to `max_gap`, while they share at least
/// `min_shared` tracks ([`shared_tracks`] gives their matches). Consecutive frames
/// chain the tracks; the longer gaps give the baselines that starting and extending
/// the model need. About `2 log2(max_gap)` pairs per frame.
pub fn frame_pairs(
    tracks: &[Vec<TrackId>],
    max_gap: usize,
    min_shared: usize,
) -> Vec<(usize, usize)> {
    let mut gaps = vec![1usize];
    let mut g = 2usize;
    while g <= max_gap {
        gaps.push(g);
        let half = g + g / 2;
        if half <= max_gap && half != g {
            gaps.push(half);
        }
        g *= 2;
    }
    gaps.sort_unstable();
    gaps.dedup();
    let mut out = Vec::new();
    for i in 0..tracks.len() {
        for &d in &gaps {
            let j = i + d;
            if j >= tracks.len() || shared_tracks(&tracks[i], &tracks[j]).len() < min_shared {
                break;
            }
            out.push((i, j));
        }
    }
    out
}

/// The keyframes of a video: the first frame, each frame that keeps fewer than
/// `min_overlap` of the last keyframe's tracks, and the last frame. Where the
/// tracks are long the keyframes are far apart; where they are short (a
/// turntable's large steps) every other frame is one. Their features matched to
/// each other link frames that no track joins, closing loops (as ORB-SLAM's
/// keyframes do, Mur-Artal, Montiel & Tardós 2015).
pub fn keyframes(tracks: &[Vec<TrackId>], min_overlap: f64) -> Vec<usize> {
    let mut out = Vec::new();
    for (k, t) in tracks.iter().enumerate() {
        let key = match out.last() {
            None => true,
            Some(&last) => {
                let before: &Vec<TrackId> = &tracks[last];
                before.is_empty()
                    || (shared_tracks(before, t).len() as f64) < min_overlap * before.len() as f64
                    || k + 1 == tracks.len()
            }
        };
        if key {
            out.push(k);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Vector3};

    /// A pinhole camera of focal 300 px on 320x240 frames; `pose` is world to camera.
    const F: f64 = 300.0;
    const C: (f64, f64) = (160.0, 120.0);

    fn project(r: &Matrix3<f64>, t: &Vector3<f64>, x: &Vector3<f64>) -> (f64, f64) {
        let p = r * x + t;
        (F * p.x / p.z + C.0, F * p.y / p.z + C.1)
    }

    /// The patch of the far plane that slides (a moving object).
    fn on_patch(u: f64, v: f64, margin: f64) -> bool {
        (u - 0.5).abs() < 1.0 + margin && (v + 0.3).abs() < 1.0 + margin
    }

    /// Where a ray from `c` along `d` meets the scene: a wall z = 7 over x < -1 in
    /// front of a plane z = 10.
    fn hit(c: &Vector3<f64>, d: &Vector3<f64>) -> Vector3<f64> {
        let near = c + d * ((7.0 - c.z) / d.z);
        if near.x < -1.0 {
            near
        } else {
            c + d * ((10.0 - c.z) / d.z)
        }
    }

    /// A rendered frame of the scene from the camera `(r, t)`, the patch's texture
    /// moved down by `slide`.
    fn render(r: &Matrix3<f64>, t: &Vector3<f64>, slide: f64) -> GrayImage {
        let (w, h) = (320, 240);
        let mut img = GrayImage::new(w, h);
        let c = -(r.transpose() * t);
        for y in 0..h {
            for x in 0..w {
                let ray = Vector3::new((x as f64 + 0.5 - C.0) / F, (y as f64 + 0.5 - C.1) / F, 1.0);
                let p = hit(&c, &(r.transpose() * ray));
                let (u, mut v) = (p.x, p.y);
                if p.z > 9.0 && on_patch(u, v, 0.0) {
                    v -= slide;
                }
                img.data[y * w + x] = texture(u + p.z, v);
            }
        }
        img
    }

    fn texture(u: f64, v: f64) -> f32 {
        let mut s = 0.5;
        for k in 1..7 {
            let f = 1.7f64.powi(k);
            s += 0.25 / k as f64
                * ((f * u + 1.3 * k as f64).sin() * (0.9 * f * v + 0.7 * k as f64).cos()
                    + (0.8 * f * (u + v)).sin() * 0.5);
        }
        s as f32
    }

    fn pose(k: usize) -> (Matrix3<f64>, Vector3<f64>) {
        let r = *Rotation3::from_axis_angle(&Vector3::y_axis(), 0.01 * k as f64).matrix();
        let c = Vector3::new(0.12 * k as f64, 0.03 * k as f64, 0.1 * k as f64);
        (r, -(r * c))
    }

    /// Each track's errors against the truth, over 8 frames: `(sorted errors,
    /// observations of the moving patch kept after the 4-frame check applies)`, and
    /// the frames.
    fn track_errors(opt: VideoTrackerOptions) -> (Vec<f64>, usize, Vec<FrameCorners>) {
        let mut tracker = VideoTracker::new(opt);
        let mut frames = Vec::new();
        for k in 0..8 {
            let (r, t) = pose(k);
            frames.push(tracker.push(render(&r, &t, 0.05 * k as f64)).unwrap());
        }
        let f0 = &frames[0];
        let (mut on_patch_kept, mut errors) = (0, Vec::new());
        for (k, f) in frames.iter().enumerate().skip(1) {
            assert!(f.tracks.windows(2).all(|t| t[0] < t[1]));
            for m in shared_tracks(&f0.tracks, &f.tracks) {
                let p = f0.positions[m[0] as usize];
                // Frame 0 is the identity pose: back-project onto the scene.
                let ray = Vector3::new((p.0 as f64 - C.0) / F, (p.1 as f64 - C.1) / F, 1.0);
                let x = hit(&Vector3::zeros(), &ray);
                // A window over the patch's edge is pulled by it (0.3 is 9 px), and
                // corners on the near wall's edge are not points of the scene.
                if (x.z > 9.0 && on_patch(x.x, x.y, 0.3)) || (x.x + 1.0).abs() < 0.5 {
                    if on_patch(x.x, x.y, 0.0) && k > 4 {
                        on_patch_kept += 1;
                    }
                    continue;
                }
                let (r, t) = pose(k);
                let q = project(&r, &t, &x);
                let s = f.positions[m[1] as usize];
                errors.push(((q.0 - s.0 as f64).powi(2) + (q.1 - s.1 as f64).powi(2)).sqrt());
            }
        }
        errors.sort_by(f64::total_cmp);
        (errors, on_patch_kept, frames)
    }

    /// Tracks follow the true image motion of the rigid scene, without drift
    /// (anchored to their first window); the points of the sliding patch are
    /// dropped by the epipolar check over 4 frames, which the check between
    /// consecutive frames alone misses; tracks are in increasing order and shared
    /// between frames as expected.
    #[test]
    fn tracks_follow_the_scene_and_drop_a_moving_object() {
        let opt = VideoTrackerOptions {
            max_tracks: 600,
            ..Default::default()
        };
        let (errors, on_patch_kept, frames) = track_errors(opt.clone());
        let (median, worst) = (errors[errors.len() / 2], errors[errors.len() - 1]);
        eprintln!(
            "anchored: {} observations, median {median:.3} px, worst {worst:.3} px",
            errors.len()
        );
        assert!(errors.len() > 1000, "{}", errors.len());
        // Measured: 0.008 / 0.037 px.
        assert!(
            median < 0.03 && worst < 0.15,
            "median {median} px, worst {worst} px"
        );
        // The patch slides 0.05 per frame (1.5 px) across the epipolar lines.
        assert!(
            on_patch_kept < 10,
            "{on_patch_kept} observations of the moving patch kept"
        );
        // Frame to frame alone, errors add up: 0.056 / 0.44 px measured.
        let (drifting, _, _) = track_errors(VideoTrackerOptions {
            anchored: false,
            ..opt.clone()
        });
        let (m2, w2) = (drifting[drifting.len() / 2], drifting[drifting.len() - 1]);
        eprintln!("frame to frame: median {m2:.3} px, worst {w2:.3} px");
        assert!(m2 > 3.0 * median && w2 > 3.0 * worst, "{m2} {w2}");
        let (_, kept_by_consecutive, _) = track_errors(VideoTrackerOptions {
            epipolar_gap: 1,
            ..opt
        });
        assert!(kept_by_consecutive > 30, "{kept_by_consecutive}");
        // Pairs: consecutive frames, and longer gaps while they share tracks.
        let tracks: Vec<Vec<TrackId>> = frames.iter().map(|f| f.tracks.clone()).collect();
        let pairs = frame_pairs(&tracks, 4, 15);
        let gaps = pairs;
        assert!(gaps.contains(&(0, 1)) && gaps.contains(&(0, 4)) && gaps.contains(&(3, 6)));
        assert!(!gaps.contains(&(0, 5)));
    }

    #[test]
    fn keyframes_follow_the_tracks_overlap() {
        // Each frame keeps the last 3 of the previous frame's 4 tracks.
        let tracks: Vec<Vec<TrackId>> = (0..10).map(|k| (k..k + 4).collect()).collect();
        // Half of a keyframe's 4 tracks are gone two frames on.
        assert_eq!(keyframes(&tracks, 0.6), [0, 2, 4, 6, 8, 9]);
        assert_eq!(keyframes(&tracks, 0.3), [0, 3, 6, 9]);
        assert_eq!(keyframes(&tracks, 0.0), [0, 9]);
        assert_eq!(keyframes(&tracks[..1], 0.5), [0]);
        // A frame without corners does not hold the keyframes back.
        let gap = vec![vec![], vec![1, 2], vec![1, 2], vec![1, 2]];
        assert_eq!(keyframes(&gap, 0.5), [0, 1, 3]);
    }

    #[test]
    fn a_frame_of_another_size_is_an_error() {
        let mut t = VideoTracker::new(VideoTrackerOptions::default());
        t.push(GrayImage::new(64, 48)).unwrap();
        let e = t.push(GrayImage::new(48, 64)).unwrap_err();
        assert!(e.to_string().contains("48x64"), "{e}");
        assert!(matches!(
            t.push(GrayImage::new(16, 16)),
            Err(VideoError::TooSmall { .. })
        ));
    }
}
