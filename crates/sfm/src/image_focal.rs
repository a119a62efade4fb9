//! Each registered image's own focal length against its camera's, from the
//! model's points: where photos share a camera, an image taken at another zoom
//! setting stands out, since a model with depth fixes one photo's focal to a few
//! tenths of a percent (a resection with the focal free, Hartley & Zisserman §7.1
//! with the calibration reduced to one scale).

use nalgebra::{SMatrix, SVector, Vector2, Vector3};
use parallax_geometry::{exp_so3, skew, Camera, Rigid3};
use parallax_robust::{levenberg_marquardt, LeastSquares, LmOptions};
use rayon::prelude::*;

use crate::mapper::{MapperImage, Reconstruction};

/// The focal of one image relative to its camera's.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageFocalFit {
    /// The factor on the camera's focal lengths (about its principal point) that
    /// fits the image best, its pose refined with it.
    pub factor: f64,
    /// Standard deviation of `ln factor`, from the fit's curvature and residuals.
    pub sigma: f64,
    /// Observations the fit used.
    pub observations: usize,
}

/// Fewest observations for a fit.
const MIN_OBSERVATIONS: usize = 30;

/// Pose and log focal factor of one image against fixed points.
struct PoseFocal<'a> {
    camera: &'a Camera,
    points: Vec<Vector3<f64>>,
    pixels: Vec<Vector2<f64>>,
}

impl PoseFocal<'_> {
    /// The pixel of `x` under `pose` and focal factor `e^t`, with its Jacobian in
    /// (rotation, translation, t).
    fn project(
        &self,
        state: &(Rigid3, f64),
        x: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, SMatrix<f64, 2, 7>)> {
        let (pose, t) = state;
        let rx = pose.rotation_matrix() * x;
        let p = self
            .camera
            .project_with_jacobians(&(rx + pose.translation))?;
        let pp = self.camera.principal_point();
        let s = t.exp();
        let mut j = SMatrix::<f64, 2, 7>::zeros();
        let mut dxc = SMatrix::<f64, 3, 6>::zeros();
        dxc.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&rx)));
        dxc.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&nalgebra::Matrix3::identity());
        j.fixed_view_mut::<2, 6>(0, 0)
            .copy_from(&(p.d_point * dxc * s));
        let offset = (p.pixel - pp) * s;
        j.set_column(6, &offset);
        Some((pp + offset, j))
    }
}

impl LeastSquares<7> for PoseFocal<'_> {
    type State = (Rigid3, f64);
    fn linearize(
        &self,
        state: &Self::State,
        jtj: &mut SMatrix<f64, 7, 7>,
        jtr: &mut SVector<f64, 7>,
    ) -> f64 {
        let mut cost = 0.0;
        for (x, px) in self.points.iter().zip(&self.pixels) {
            if let Some((p, j)) = self.project(state, x) {
                let r = p - px;
                *jtj += j.transpose() * j;
                *jtr += j.transpose() * r;
                cost += 0.5 * r.norm_squared();
            }
        }
        cost
    }
    fn cost(&self, state: &Self::State) -> f64 {
        (self.points.iter().zip(&self.pixels))
            .map(|(x, px)| {
                self.project(state, x)
                    .map_or(1e30, |(p, _)| 0.5 * (p - px).norm_squared())
            })
            .sum()
    }
    fn retract(&self, state: &Self::State, d: &SVector<f64, 7>) -> Self::State {
        let (pose, t) = state;
        let r = exp_so3(&Vector3::new(d[0], d[1], d[2])) * pose.rotation_matrix();
        (
            Rigid3::from_rt(&r, &(pose.translation + Vector3::new(d[3], d[4], d[5]))),
            t + d[6],
        )
    }
}

/// For each image of `images` registered in `model`, its own focal against its
/// camera's ([`ImageFocalFit`]), from the observations the model holds (its
/// inliers); `None` for images not registered or with fewer than 30 of them.
pub fn image_focal_factors(
    model: &Reconstruction,
    images: &[MapperImage],
) -> Vec<Option<ImageFocalFit>> {
    let mut seen: Vec<Vec<(usize, usize)>> = vec![Vec::new(); images.len()];
    for (k, p) in model.points.iter().enumerate() {
        for &(i, f) in &p.observations {
            seen[i as usize].push((k, f as usize));
        }
    }
    (0..images.len())
        .into_par_iter()
        .map(|i| {
            let pose = model.poses[i]?;
            let camera = &model.cameras[images[i].camera];
            let (mut points, mut pixels) = (Vec::new(), Vec::new());
            for &(k, f) in &seen[i] {
                points.push(model.points[k].xyz);
                pixels.push(images[i].keypoints[f]);
            }
            let n = points.len();
            if n < MIN_OBSERVATIONS {
                return None;
            }
            let problem = PoseFocal {
                camera,
                points,
                pixels,
            };
            let (state, summary) =
                levenberg_marquardt(&problem, &(pose, 0.0), &LmOptions::default());
            let (mut jtj, mut jtr) = (SMatrix::zeros(), SVector::zeros());
            problem.linearize(&state, &mut jtj, &mut jtr);
            let variance = 2.0 * summary.final_cost / (2 * n - 7) as f64;
            let sigma = jtj
                .try_inverse()
                .map_or(f64::INFINITY, |c| (c[(6, 6)] * variance).max(0.0).sqrt());
            Some(ImageFocalFit {
                factor: state.1.exp(),
                sigma,
                observations: n,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_geometry::CameraModel;
    use parallax_synthetic as synth;

    /// Images of a scene with depth, all but one at the camera's focal: each fit
    /// returns its image's factor, 1 for the others and 1.06 for the zoomed one,
    /// within a few standard deviations of noise 0.5 px.
    #[test]
    fn an_image_at_another_zoom_is_told_by_its_focal_factor() {
        let mut rng = synth::rng(5);
        let camera =
            Camera::new(CameraModel::SimplePinhole, 800, 600, &[700.0, 400.0, 300.0]).unwrap();
        let points: Vec<Vector3<f64>> = (0..400)
            .map(|_| {
                Vector3::new(
                    synth::gaussian(&mut rng) * 2.0,
                    synth::gaussian(&mut rng) * 1.5,
                    8.0 + synth::gaussian(&mut rng) * 2.0,
                )
            })
            .collect();
        let factors = [1.0, 1.0, 1.06, 1.0];
        let mut images = Vec::new();
        let mut poses = Vec::new();
        for (k, &s) in factors.iter().enumerate() {
            let pose = Rigid3::from_rt(
                &synth::random_rotation_of_angle(&mut rng, 0.1),
                &Vector3::new(0.3 * k as f64, 0.0, 0.0),
            );
            let mut zoomed = camera.clone();
            zoomed.set_focal(700.0 * s);
            let keypoints = points
                .iter()
                .map(|x| {
                    let p = zoomed.project(&pose.transform_point(x)).unwrap();
                    p + Vector2::new(synth::gaussian(&mut rng), synth::gaussian(&mut rng)) * 0.5
                })
                .collect();
            images.push(MapperImage {
                name: format!("{k}"),
                camera: 0,
                keypoints,
                scales: Vec::new(),
                shapes: Vec::new(),
                descriptors: Vec::new(),
            });
            poses.push(Some(pose));
        }
        let model = Reconstruction {
            cameras: vec![camera],
            poses,
            points: (points.iter().enumerate())
                .map(|(k, &xyz)| crate::mapper::Point3D {
                    xyz,
                    observations: (0..4).map(|i| (i, k as u32)).collect(),
                    error: 0.0,
                })
                .collect(),
            order: vec![0, 1, 2, 3],
        };
        for (fit, s) in image_focal_factors(&model, &images).iter().zip(factors) {
            let fit = fit.as_ref().unwrap();
            assert!(fit.sigma > 0.0 && fit.sigma < 0.003, "{fit:?}");
            assert!(
                (fit.factor.ln() - f64::ln(s)).abs() < 4.0 * fit.sigma,
                "{s}: {fit:?}"
            );
        }
    }
}
