//! Multi-view keypoint refinement: the keypoints of each 3D point are moved so that
//! the image patches around them agree, which detectors' independent sub-pixel
//! estimates do not guarantee. One observation per point is the reference (the
//! finest detection scale); every other one is aligned to it by Lucas–Kanade
//! (`parallax_features::align`) under the linear map that the local plane of the
//! point (facing the reference camera) induces between the two views — the idea of
//! the keypoint adjustment of Lindenberger et al., "Pixel-perfect structure-from-
//! motion with featuremetric refinement", ICCV 2021, on image intensities.
//!
//! Images are read through a callback, once or twice each (twice when keeping all
//! pyramids would exceed [`KeypointRefinementOptions::cache_bytes`]), so memory
//! stays bounded on large sets; the work is parallel over images and does not
//! depend on the thread count.

use crate::mapper::{MapperImage, Reconstruction};
use nalgebra::{Matrix2, Vector2, Vector3};
use parallax_features::{align, AlignOptions, GrayImage, Pyramid, ReferencePatch};
use rayon::prelude::*;

/// Options of [`refine_keypoints`]. Defaults: patches taken where the feature's
/// scale is 1.6 pixels (SIFT's base scale), the alignment defaults, pyramids kept
/// between the two passes up to 2 GiB.
#[derive(Clone, Debug)]
pub struct KeypointRefinementOptions {
    pub target_scale: f64,
    pub align: AlignOptions,
    pub cache_bytes: usize,
}

impl Default for KeypointRefinementOptions {
    fn default() -> Self {
        Self {
            target_scale: 1.6,
            align: AlignOptions::default(),
            cache_bytes: 2 << 30,
        }
    }
}

/// What [`refine_keypoints`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RefinementSummary {
    /// Points with a usable reference patch.
    pub points: usize,
    /// Non-reference observations tried.
    pub tried: usize,
    /// Observations moved to their aligned position.
    pub refined: usize,
    /// Median distance they moved (pixels).
    pub median_shift_px: f64,
}

/// What the first pass yields for one image: its pyramid when kept for the second
/// pass, and the reference patches of the points it is the reference of.
type ReferencePass = (usize, Option<Pyramid>, Vec<(usize, ReferencePatch)>);

/// Refines the keypoints of `model`'s observations in `images` (its registered
/// ones are read by `load`). Observations that do not align (occluded, low
/// correlation, too far) keep their keypoint.
pub fn refine_keypoints<E, F>(
    model: &Reconstruction,
    images: &mut [MapperImage],
    load: F,
    opt: &KeypointRefinementOptions,
) -> Result<RefinementSummary, E>
where
    F: Fn(usize) -> Result<GrayImage, E> + Sync,
    E: Send,
{
    let scale_of = |i: usize, f: usize| -> f64 {
        images[i].scales.get(f).copied().unwrap_or(opt.target_scale)
    };
    // The reference of each point: its finest-scale observation (first on ties).
    let refs: Vec<(u32, u32)> = model
        .points
        .iter()
        .map(|p| {
            *p.observations
                .iter()
                .min_by(|a, b| {
                    scale_of(a.0 as usize, a.1 as usize)
                        .total_cmp(&scale_of(b.0 as usize, b.1 as usize))
                })
                .expect("points have observations")
        })
        .collect();
    let registered = &model.order;
    let pixels: usize = registered
        .iter()
        .map(|&i| {
            let c = &model.cameras[images[i].camera];
            c.width as usize * c.height as usize
        })
        .sum();
    // A pyramid holds 4/3 of its base in f32.
    let cache = pixels.saturating_mul(16) / 3 <= opt.cache_bytes;
    let pyramid = |i: usize| -> Result<Pyramid, E> { Ok(Pyramid::new(load(i)?, 8, 16)) };
    // Pass 1: reference patches, by image.
    let mut points_of_image: Vec<Vec<usize>> = vec![Vec::new(); images.len()];
    for (k, &(i, _)) in refs.iter().enumerate() {
        points_of_image[i as usize].push(k);
    }
    let imgs: &[MapperImage] = images;
    let pass1: Vec<ReferencePass> = registered
        .par_iter()
        .map(|&i| -> Result<_, E> {
            if !cache && points_of_image[i].is_empty() {
                return Ok((i, None, Vec::new()));
            }
            let pyr = pyramid(i)?;
            let patches = points_of_image[i]
                .iter()
                .filter_map(|&k| {
                    let f = refs[k].1 as usize;
                    let level = pyr.level_for_scale(scale_of(i, f), opt.target_scale);
                    ReferencePatch::new(&pyr, &imgs[i].keypoints[f], level, opt.align.radius)
                        .map(|p| (k, p))
                })
                .collect();
            Ok((i, cache.then_some(pyr), patches))
        })
        .collect::<Result<_, E>>()?;
    let mut patches: Vec<Option<ReferencePatch>> = vec![None; model.points.len()];
    let mut cached: Vec<Option<Pyramid>> = vec![None; images.len()];
    for (i, pyr, list) in pass1 {
        cached[i] = pyr;
        for (k, p) in list {
            patches[k] = Some(p);
        }
    }
    // Pass 2: align every other observation, by image.
    let mut obs_of_image: Vec<Vec<(usize, u32)>> = vec![Vec::new(); images.len()];
    for (k, p) in model.points.iter().enumerate() {
        if patches[k].is_none() {
            continue;
        }
        for &(i, f) in &p.observations {
            if (i, f) != refs[k] {
                obs_of_image[i as usize].push((k, f));
            }
        }
    }
    let tried = obs_of_image.iter().map(Vec::len).sum();
    let updates: Vec<Vec<(usize, usize, Vector2<f64>)>> = registered
        .par_iter()
        .map(|&i| -> Result<_, E> {
            if obs_of_image[i].is_empty() {
                return Ok(Vec::new());
            }
            let owned;
            let pyr = match &cached[i] {
                Some(p) => p,
                None => {
                    owned = pyramid(i)?;
                    &owned
                }
            };
            Ok(obs_of_image[i]
                .iter()
                .filter_map(|&(k, f)| {
                    let f = f as usize;
                    let (ri, rf) = (refs[k].0 as usize, refs[k].1 as usize);
                    let a = plane_map(model, imgs, ri, rf, i, &model.points[k].xyz)?;
                    let patch = patches[k].as_ref()?;
                    let start = imgs[i].keypoints[f];
                    align(patch, pyr, &start, &a, &opt.align).map(|r| (i, f, r.position))
                })
                .collect())
        })
        .collect::<Result<_, E>>()?;
    let mut shifts = Vec::new();
    for (i, f, x) in updates.into_iter().flatten() {
        shifts.push((x - images[i].keypoints[f]).norm());
        images[i].keypoints[f] = x;
    }
    shifts.sort_by(f64::total_cmp);
    Ok(RefinementSummary {
        points: patches.iter().filter(|p| p.is_some()).count(),
        tried,
        refined: shifts.len(),
        median_shift_px: shifts.get(shifts.len() / 2).copied().unwrap_or(0.0),
    })
}

/// The linear map, at the reference keypoint, from reference pixels to pixels of
/// image `i` through the plane at `x` that faces the reference camera (central
/// differences over one pixel, so lens distortion is included).
fn plane_map(
    model: &Reconstruction,
    images: &[MapperImage],
    ri: usize,
    rf: usize,
    i: usize,
    x: &Vector3<f64>,
) -> Option<Matrix2<f64>> {
    let (p0, p1) = (model.poses[ri].as_ref()?, model.poses[i].as_ref()?);
    let (c0, c1) = (
        &model.cameras[images[ri].camera],
        &model.cameras[images[i].camera],
    );
    let centre = p0.center();
    let normal = (centre - x).try_normalize(1e-12)?;
    let r0t = p0.rotation_matrix().transpose();
    let through = |d: Vector2<f64>| -> Option<Vector2<f64>> {
        let b = c0.unproject_bearing(&(images[ri].keypoints[rf] + d)).ok()?;
        let ray = r0t * b;
        let denom = normal.dot(&ray);
        if denom.abs() < 1e-9 {
            return None;
        }
        let y = centre + ray * (normal.dot(&(x - centre)) / denom);
        c1.project(&p1.transform_point(&y))
    };
    let (ex, ey) = (Vector2::new(1.0, 0.0), Vector2::new(0.0, 1.0));
    let dx = (through(ex)? - through(-ex)?) * 0.5;
    let dy = (through(ey)? - through(-ey)?) * 0.5;
    Some(Matrix2::from_columns(&[dx, dy]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mapper::Point3D;
    use parallax_geometry::{Camera, Rigid3};
    use parallax_synthetic as synth;

    #[test]
    fn aligns_noisy_keypoints_onto_the_reference_surface_point() {
        let mut cam = Camera::pinhole(320.0, 320.0, 200.0, 150.0);
        cam.width = 400;
        cam.height = 300;
        let scene = synth::render::Scene::default();
        let poses = synth::render::demo_cameras(4, 24.0);
        let frames: Vec<GrayImage> = poses
            .iter()
            .map(|p| GrayImage::from_data(400, 300, scene.render(&cam, p)).unwrap())
            .collect();
        let centre = |p: &Rigid3| p.center();
        let ray = |p: &Rigid3, px: &Vector2<f64>| {
            p.inverse().rotation * cam.unproject_bearing(px).unwrap()
        };
        // Visible (unoccluded, inside the margins) in view i.
        let sees = |i: usize, x: &Vector3<f64>| -> Option<Vector2<f64>> {
            let px = cam.project(&poses[i].transform_point(x))?;
            if px.x < 20.0 || px.y < 20.0 || px.x > 380.0 || px.y > 280.0 {
                return None;
            }
            let hit = scene.surface_point(&centre(&poses[i]), &ray(&poses[i], &px))?;
            ((hit - x).norm() < 1e-6 * (1.0 + x.norm())).then_some(px)
        };
        let mut rng = synth::rng(5);
        let mut images: Vec<MapperImage> = (0..4)
            .map(|i| MapperImage::new(format!("{i}"), 0))
            .collect();
        let mut points = Vec::new();
        for gy in (30..270).step_by(12) {
            for gx in (30..370).step_by(12) {
                let px = Vector2::new(gx as f64 + 0.37, gy as f64 + 0.61);
                let Some(x) = scene.surface_point(&centre(&poses[0]), &ray(&poses[0], &px)) else {
                    continue;
                };
                let Some(proj) = (0..4).map(|i| sees(i, &x)).collect::<Option<Vec<_>>>() else {
                    continue;
                };
                let mut observations = Vec::new();
                for (i, p) in proj.iter().enumerate() {
                    let noise = Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng));
                    images[i].keypoints.push(p + noise * 0.5);
                    // View 0 detects at the finest scale: the reference.
                    images[i].scales.push(if i == 0 { 1.2 } else { 1.6 });
                    observations.push((i as u32, (images[i].keypoints.len() - 1) as u32));
                }
                points.push(Point3D {
                    xyz: x,
                    observations,
                    error: 0.0,
                });
            }
        }
        assert!(points.len() > 200, "{} points", points.len());
        let model = Reconstruction {
            cameras: vec![cam.clone()],
            poses: poses.iter().copied().map(Some).collect(),
            points,
            order: vec![0, 1, 2, 3],
        };
        // Where each observation should end up: the surface point seen at the
        // (noisy) reference keypoint, projected.
        let expected: Vec<Vec<Option<Vector2<f64>>>> = model
            .points
            .iter()
            .map(|p| {
                let r = images[0].keypoints[p.observations[0].1 as usize];
                let y = scene.surface_point(&centre(&poses[0]), &ray(&poses[0], &r));
                (1..4)
                    .map(|i| y.and_then(|y| cam.project(&poses[i].transform_point(&y))))
                    .collect()
            })
            .collect();
        // Errors of the non-reference observations that `keep` selects.
        let error = |images: &[MapperImage], keep: &dyn Fn(usize, usize) -> bool| -> Vec<f64> {
            let mut e: Vec<f64> = Vec::new();
            for (p, ex) in model.points.iter().zip(&expected) {
                for i in 1..4 {
                    let (vi, f) = (p.observations[i].0 as usize, p.observations[i].1 as usize);
                    if let (Some(x), true) = (ex[i - 1], keep(vi, f)) {
                        e.push((images[vi].keypoints[f] - x).norm());
                    }
                }
            }
            e.sort_by(f64::total_cmp);
            e
        };
        let original = images.clone();
        let before = error(&images, &|_, _| true);
        let summary = refine_keypoints(
            &model,
            &mut images,
            |i| Ok::<_, ()>(frames[i].clone()),
            &KeypointRefinementOptions::default(),
        )
        .unwrap();
        let moved = |i: usize, f: usize| images[i].keypoints[f] != original[i].keypoints[f];
        let after = error(&images, &moved);
        assert!(summary.refined * 10 >= summary.tried * 7, "{summary:?}");
        assert_eq!(after.len(), summary.refined);
        let median = |v: &[f64]| v[v.len() / 2];
        // Both keypoints carry 0.5 px of noise per coordinate before; the aligned
        // ones agree with the reference to a few hundredths of a pixel.
        assert!(median(&before) > 0.6, "median before {}", median(&before));
        assert!(
            median(&after) < 0.08,
            "median after {} ({summary:?})",
            median(&after)
        );
        // The reference keypoints did not move.
        assert_eq!(images[0].keypoints, original[0].keypoints);
    }
}
