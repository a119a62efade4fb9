//! Seeded synthetic scenes with known truth, for the tests and benchmarks of
//! every solver: cameras, points, Gaussian pixel noise, uniformly random
//! outliers, and degenerate layouts (planar scenes, zero baseline, collinear
//! points).
//!
//! Conventions: poses are `cam_from_world` ([`Rigid3`]); for two views the
//! world frame is camera 1, so `cam2_from_cam1` maps `X2 = R X1 + t`. Pixels
//! follow the crate-wide convention of `parallax-geometry`.

pub mod render;

use nalgebra::{Matrix3, Vector2, Vector3};
use parallax_geometry::{exp_so3, Camera, Rigid3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The deterministic generator used throughout the tests.
pub type SceneRng = ChaCha8Rng;

pub fn rng(seed: u64) -> SceneRng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A standard normal sample (Box–Muller).
pub fn gaussian(rng: &mut SceneRng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A uniformly random unit vector.
pub fn random_unit_vector(rng: &mut SceneRng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng));
        let n = v.norm();
        if n > 1e-6 {
            return v / n;
        }
    }
}

/// A uniformly random rotation matrix.
pub fn random_rotation(rng: &mut SceneRng) -> Matrix3<f64> {
    let q = nalgebra::Quaternion::new(gaussian(rng), gaussian(rng), gaussian(rng), gaussian(rng));
    nalgebra::UnitQuaternion::from_quaternion(q)
        .to_rotation_matrix()
        .into_inner()
}

/// A rotation of exactly `angle` radians about a random axis.
pub fn random_rotation_of_angle(rng: &mut SceneRng, angle: f64) -> Matrix3<f64> {
    exp_so3(&(random_unit_vector(rng) * angle))
}

/// A rotation whose optical axis (+z) points along `dir`, with a random roll.
pub fn look_along(rng: &mut SceneRng, dir: &Vector3<f64>) -> Matrix3<f64> {
    let z = dir.normalize();
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x0 = helper.cross(&z).normalize();
    let y0 = z.cross(&x0);
    let roll: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
    let (s, c) = roll.sin_cos();
    let x = x0 * c + y0 * s;
    let y = z.cross(&x);
    // Rows are the camera axes in world coordinates: cam_from_world rotation.
    Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()])
}

/// A 640x480 pinhole camera with a 60-degree horizontal field of view.
pub fn default_camera() -> Camera {
    Camera::new(
        parallax_geometry::CameraModel::Pinhole,
        640,
        480,
        &[554.0, 554.0, 320.0, 240.0],
    )
    .expect("valid camera")
}

/// How the points of a scene are laid out.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Layout {
    /// Points filling a box in front of the first camera, depth 4 to 12.
    General,
    /// All points on one random plane in front of the first camera.
    Planar,
    /// All points on one line (degenerate for everything).
    Collinear,
}

/// Options of a two-view scene. Defaults: 200 points, 0 px noise, no outliers,
/// general layout, baseline 1 (scene depth 4..12), both cameras [`default_camera`].
#[derive(Clone, Debug)]
pub struct TwoViewOptions {
    pub num_points: usize,
    pub noise_px: f64,
    pub outlier_ratio: f64,
    pub layout: Layout,
    /// Distance between the camera centres; 0 is a pure rotation.
    pub baseline: f64,
    pub camera1: Camera,
    pub camera2: Camera,
}

impl Default for TwoViewOptions {
    fn default() -> Self {
        Self {
            num_points: 200,
            noise_px: 0.0,
            outlier_ratio: 0.0,
            layout: Layout::General,
            baseline: 1.0,
            camera1: default_camera(),
            camera2: default_camera(),
        }
    }
}

/// Two views of one scene with their truth.
#[derive(Clone, Debug)]
pub struct TwoViewScene {
    pub camera1: Camera,
    pub camera2: Camera,
    /// Truth: `X2 = R X1 + t`.
    pub cam2_from_cam1: Rigid3,
    /// Points in the frame of camera 1 (for outliers: the point whose projection into view 1 is kept).
    pub points: Vec<Vector3<f64>>,
    pub x1: Vec<Vector2<f64>>,
    pub x2: Vec<Vector2<f64>>,
    pub is_inlier: Vec<bool>,
    /// The plane `n . X = d` (frame of camera 1) of a planar scene.
    pub plane: Option<(Vector3<f64>, f64)>,
}

impl TwoViewScene {
    pub fn num_inliers(&self) -> usize {
        self.is_inlier.iter().filter(|&&b| b).count()
    }
}

fn in_image(cam: &Camera, p: &Vector2<f64>) -> bool {
    p.x >= 0.0 && p.y >= 0.0 && p.x <= cam.width as f64 && p.y <= cam.height as f64
}

fn sample_point(rng: &mut SceneRng, cam: &Camera, depth: (f64, f64)) -> Vector3<f64> {
    let px = Vector2::new(
        rng.random_range(0.0..cam.width as f64),
        rng.random_range(0.0..cam.height as f64),
    );
    let n = cam
        .unproject(&px)
        .expect("camera is invertible over its image");
    Vector3::new(n.x, n.y, 1.0) * rng.random_range(depth.0..depth.1)
}

/// A random two-view scene. Every inlier point is in front of both cameras
/// and inside both images; outliers have a uniformly random second pixel.
pub fn two_view(rng: &mut SceneRng, opt: &TwoViewOptions) -> TwoViewScene {
    let (c1, c2) = (&opt.camera1, &opt.camera2);
    let centre = Vector3::new(0.0, 0.0, 8.0);
    let plane = match opt.layout {
        Layout::Planar => {
            let mut n = random_unit_vector(rng);
            if n.z < 0.0 {
                n = -n;
            }
            // Keep the plane within 60 degrees of fronto-parallel so it fills the view.
            let n = (n + Vector3::z() * 1.2).normalize();
            Some((n, n.dot(&centre)))
        }
        _ => None,
    };
    let line = (centre, random_unit_vector(rng));
    'retry: loop {
        // Second camera: centre at `baseline` from the first, looking at the scene centre
        // with a small random deviation.
        let c2_world = random_unit_vector(rng) * opt.baseline;
        let dir = (centre - c2_world).normalize() + random_unit_vector(rng) * 0.05;
        let r = look_along(rng, &dir);
        let pose = Rigid3::from_rt(&r, &(-(r * c2_world)));
        let mut scene = TwoViewScene {
            camera1: c1.clone(),
            camera2: c2.clone(),
            cam2_from_cam1: pose,
            points: Vec::with_capacity(opt.num_points),
            x1: Vec::new(),
            x2: Vec::new(),
            is_inlier: Vec::new(),
            plane,
        };
        let mut attempts = 0usize;
        while scene.points.len() < opt.num_points {
            attempts += 1;
            if attempts > 200 * opt.num_points + 1000 {
                continue 'retry;
            }
            let x = match opt.layout {
                Layout::General => sample_point(rng, c1, (4.0, 12.0)),
                Layout::Planar => {
                    let (n, d) = plane.unwrap();
                    let ray = sample_point(rng, c1, (1.0, 1.0001));
                    let s = d / n.dot(&ray);
                    if s <= 0.0 {
                        continue;
                    }
                    ray * s
                }
                Layout::Collinear => line.0 + line.1 * rng.random_range(-3.0..3.0),
            };
            let x2c = pose.transform_point(&x);
            let (Some(p1), Some(p2)) = (c1.project(&x), c2.project(&x2c)) else {
                continue;
            };
            if !in_image(c1, &p1) || !in_image(c2, &p2) || x.z < 0.5 || x2c.z < 0.5 {
                continue;
            }
            let noisy = |rng: &mut SceneRng, p: Vector2<f64>| {
                p + Vector2::new(gaussian(rng), gaussian(rng)) * opt.noise_px
            };
            let p1n = noisy(rng, p1);
            let outlier = rng.random::<f64>() < opt.outlier_ratio;
            let p2n = if outlier {
                Vector2::new(
                    rng.random_range(0.0..c2.width as f64),
                    rng.random_range(0.0..c2.height as f64),
                )
            } else {
                noisy(rng, p2)
            };
            scene.points.push(x);
            scene.x1.push(p1n);
            scene.x2.push(p2n);
            scene.is_inlier.push(!outlier);
        }
        return scene;
    }
}

/// Options of an absolute-pose (PnP) scene: 200 points at depth 4..12, no noise or outliers.
#[derive(Clone, Debug)]
pub struct AbsolutePoseOptions {
    pub num_points: usize,
    pub noise_px: f64,
    pub outlier_ratio: f64,
    pub layout: Layout,
    pub camera: Camera,
}

impl Default for AbsolutePoseOptions {
    fn default() -> Self {
        Self {
            num_points: 200,
            noise_px: 0.0,
            outlier_ratio: 0.0,
            layout: Layout::General,
            camera: default_camera(),
        }
    }
}

/// World points, their pixels in one camera, and the true pose.
#[derive(Clone, Debug)]
pub struct AbsolutePoseScene {
    pub camera: Camera,
    pub cam_from_world: Rigid3,
    pub points: Vec<Vector3<f64>>,
    pub pixels: Vec<Vector2<f64>>,
    pub is_inlier: Vec<bool>,
}

/// A random pose and points in its view, expressed in a random world frame.
pub fn absolute_pose(rng: &mut SceneRng, opt: &AbsolutePoseOptions) -> AbsolutePoseScene {
    let tv = two_view(
        rng,
        &TwoViewOptions {
            num_points: opt.num_points,
            noise_px: 0.0,
            outlier_ratio: 0.0,
            layout: opt.layout,
            baseline: 1.0,
            camera1: opt.camera.clone(),
            camera2: opt.camera.clone(),
        },
    );
    let world_from_cam = Rigid3::from_rt(
        &random_rotation(rng),
        &(random_unit_vector(rng) * rng.random_range(0.0..10.0)),
    );
    let cam_from_world = world_from_cam.inverse();
    let mut scene = AbsolutePoseScene {
        camera: opt.camera.clone(),
        cam_from_world,
        points: Vec::with_capacity(opt.num_points),
        pixels: Vec::with_capacity(opt.num_points),
        is_inlier: Vec::with_capacity(opt.num_points),
    };
    for (x, p) in tv.points.iter().zip(&tv.x1) {
        scene.points.push(world_from_cam.transform_point(x));
        let outlier = rng.random::<f64>() < opt.outlier_ratio;
        let px = if outlier {
            Vector2::new(
                rng.random_range(0.0..opt.camera.width as f64),
                rng.random_range(0.0..opt.camera.height as f64),
            )
        } else {
            p + Vector2::new(gaussian(rng), gaussian(rng)) * opt.noise_px
        };
        scene.pixels.push(px);
        scene.is_inlier.push(!outlier);
    }
    scene
}

/// Several cameras looking at one scene, for triangulation and bundle adjustment.
#[derive(Clone, Debug)]
pub struct MultiViewScene {
    pub camera: Camera,
    pub cam_from_world: Vec<Rigid3>,
    pub points: Vec<Vector3<f64>>,
    /// `observations[j][i]`: pixel of point `j` in view `i` (all points seen in all views).
    pub observations: Vec<Vec<Vector2<f64>>>,
}

/// `num_views` cameras on an arc of radius 10 looking at points near the origin.
pub fn multi_view(
    rng: &mut SceneRng,
    num_views: usize,
    num_points: usize,
    noise_px: f64,
    arc_deg: f64,
) -> MultiViewScene {
    let camera = default_camera();
    let mut poses = Vec::with_capacity(num_views);
    for i in 0..num_views {
        let a = if num_views > 1 {
            (i as f64 / (num_views - 1) as f64 - 0.5) * arc_deg.to_radians()
        } else {
            0.0
        };
        let c = Vector3::new(10.0 * a.sin(), rng.random_range(-0.5..0.5), -10.0 * a.cos());
        let dir = -c + random_unit_vector(rng) * 0.3;
        let r = look_along(rng, &dir);
        poses.push(Rigid3::from_rt(&r, &(-(r * c))));
    }
    let mut points = Vec::with_capacity(num_points);
    let mut observations = Vec::with_capacity(num_points);
    while points.len() < num_points {
        let x = Vector3::new(
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
        );
        let obs: Option<Vec<_>> = poses
            .iter()
            .map(|p: &Rigid3| {
                camera
                    .project(&p.transform_point(&x))
                    .filter(|q| in_image(&camera, q))
            })
            .collect();
        if let Some(obs) = obs {
            points.push(x);
            observations.push(
                obs.into_iter()
                    .map(|q| q + Vector2::new(gaussian(rng), gaussian(rng)) * noise_px)
                    .collect(),
            );
        }
    }
    MultiViewScene {
        camera,
        cam_from_world: poses,
        points,
        observations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_view_truth_is_consistent() {
        let mut r = rng(3);
        let s = two_view(
            &mut r,
            &TwoViewOptions {
                outlier_ratio: 0.3,
                num_points: 500,
                ..Default::default()
            },
        );
        assert_eq!(s.points.len(), 500);
        let frac = s.num_inliers() as f64 / 500.0;
        assert!((0.6..0.8).contains(&frac), "{frac}");
        for i in 0..500 {
            let p1 = s.camera1.project(&s.points[i]).unwrap();
            assert!((p1 - s.x1[i]).norm() < 1e-9);
            if s.is_inlier[i] {
                let p2 = s
                    .camera2
                    .project(&s.cam2_from_cam1.transform_point(&s.points[i]))
                    .unwrap();
                assert!((p2 - s.x2[i]).norm() < 1e-9);
            }
        }
        // Same seed, same scene.
        let s2 = two_view(
            &mut rng(3),
            &TwoViewOptions {
                outlier_ratio: 0.3,
                num_points: 500,
                ..Default::default()
            },
        );
        assert_eq!(s.x2, s2.x2);
    }

    #[test]
    fn planar_points_lie_on_plane() {
        let s = two_view(
            &mut rng(4),
            &TwoViewOptions {
                layout: Layout::Planar,
                ..Default::default()
            },
        );
        let (n, d) = s.plane.unwrap();
        assert!(s.points.iter().all(|x| (n.dot(x) - d).abs() < 1e-9));
    }
}
