//! A small ray caster for synthetic photographs: a ground plane, a back wall and
//! two boxes covered with multi-octave value noise (texture rich enough for SIFT),
//! or a courtyard whose four walls repeat one pattern, seen by pinhole cameras.
//! Used by `parallax demo` and by tests.

use nalgebra::{Vector2, Vector3};
use parallax_geometry::{Camera, Rigid3};

/// Deterministic lattice hash to [0, 1).
#[inline]
fn hash(i: i64, j: i64, seed: u64) -> f64 {
    let mut h = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed;
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1].
fn value_noise(p: Vector2<f64>, seed: u64) -> f64 {
    let (x0, y0) = (p.x.floor(), p.y.floor());
    let (fx, fy) = (p.x - x0, p.y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (i, j) = (x0 as i64, y0 as i64);
    let a = hash(i, j, seed) * (1.0 - sx) + hash(i + 1, j, seed) * sx;
    let b = hash(i, j + 1, seed) * (1.0 - sx) + hash(i + 1, j + 1, seed) * sx;
    a * (1.0 - sy) + b * sy
}

/// Multi-octave texture of surface coordinates (metres).
fn texture(p: Vector2<f64>, seed: u64) -> f64 {
    let (mut f, mut amp, mut sum, mut norm) = (3.0, 1.0, 0.0, 0.0);
    for o in 0..6 {
        sum += amp * value_noise(p * f, seed.wrapping_add(o));
        norm += amp;
        f *= 2.0;
        amp *= 0.6;
    }
    sum / norm
}

/// Surface id of the first courtyard wall (the four are this and the next three);
/// the ids below are the ground's, the back wall's and the boxes' faces.
const COURTYARD_WALLS: u64 = 100;

/// An axis-aligned box.
#[derive(Clone, Copy, Debug)]
pub struct SceneBox {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

/// The demo scene (world frame: x right, y down, z forward; the ground is `y = 1.5`).
#[derive(Clone, Debug)]
pub struct Scene {
    pub ground_y: f64,
    /// The back wall's plane `z = wall_z` (infinite: no wall).
    pub wall_z: f64,
    pub boxes: Vec<SceneBox>,
    /// A courtyard: the inside of this box's four vertical walls (open above
    /// `min.y`, standing on the ground), seen from within.
    pub courtyard: Option<SceneBox>,
    /// The courtyard walls' texture repeats with this period (metres) along and up
    /// every wall, the same pattern on all four, as rows of identical windows do;
    /// a fainter texture of their own (a fifth of the contrast) is all that tells
    /// the walls and the repeats apart.
    pub courtyard_period: f64,
}

impl Default for Scene {
    fn default() -> Self {
        Self {
            ground_y: 1.5,
            wall_z: 4.0,
            boxes: vec![
                SceneBox {
                    min: Vector3::new(-2.2, 0.0, -0.5),
                    max: Vector3::new(-0.7, 1.5, 1.0),
                },
                SceneBox {
                    min: Vector3::new(0.6, 0.4, 0.2),
                    max: Vector3::new(1.8, 1.5, 1.4),
                },
            ],
            courtyard: None,
            courtyard_period: 2.0,
        }
    }
}

impl Scene {
    /// The ground and the boxes alone, to be seen from every side ([`orbit_cameras`]).
    pub fn without_wall() -> Self {
        Self {
            wall_z: f64::INFINITY,
            ..Self::default()
        }
    }

    /// The ground alone, flat and level, for views from above ([`survey_cameras`]).
    pub fn ground_only() -> Self {
        Self {
            wall_z: f64::INFINITY,
            boxes: Vec::new(),
            ..Self::default()
        }
    }

    /// A courtyard 16 x 12 wide with walls 6 high, its texture repeating every
    /// 2 along and up each wall and the same on all four
    /// ([`courtyard_cameras`]): repeated structure, where descriptors match the
    /// wrong repeat or the wrong wall, as in the Strecha castle sets.
    pub fn courtyard() -> Self {
        Self {
            wall_z: f64::INFINITY,
            boxes: Vec::new(),
            courtyard: Some(SceneBox {
                min: Vector3::new(-8.0, -4.5, -6.0),
                max: Vector3::new(8.0, 1.5, 6.0),
            }),
            ..Self::default()
        }
    }

    /// The first surface point on the ray `o + t d`, `t > 0`.
    pub fn surface_point(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<Vector3<f64>> {
        self.intersect(o, d).map(|(t, ..)| o + d * t)
    }

    /// The nearest surface hit of a ray: distance, surface coordinates, normal and surface id.
    fn intersect(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
    ) -> Option<(f64, Vector2<f64>, Vector3<f64>, u64)> {
        let mut best: Option<(f64, Vector2<f64>, Vector3<f64>, u64)> = None;
        let mut consider = |t: f64, uv: Vector2<f64>, n: Vector3<f64>, id: u64| {
            if t > 1e-6 && best.is_none_or(|b| t < b.0) {
                best = Some((t, uv, n, id));
            }
        };
        if d.y.abs() > 1e-12 {
            let t = (self.ground_y - o.y) / d.y;
            let p = o + d * t;
            consider(t, Vector2::new(p.x, p.z), Vector3::new(0.0, -1.0, 0.0), 1);
        }
        if self.wall_z.is_finite() && d.z.abs() > 1e-12 {
            let t = (self.wall_z - o.z) / d.z;
            let p = o + d * t;
            if p.y <= self.ground_y {
                consider(t, Vector2::new(p.x, p.y), Vector3::new(0.0, 0.0, -1.0), 2);
            }
        }
        if let Some(c) = &self.courtyard {
            // From inside: the ray leaves through the nearest wall (x or z).
            let (mut t, mut axis) = (f64::INFINITY, 0);
            for a in [0, 2] {
                if d[a].abs() > 1e-12 {
                    let wall = if d[a] > 0.0 { c.max[a] } else { c.min[a] };
                    let ta = (wall - o[a]) / d[a];
                    if ta > 0.0 && ta < t {
                        (t, axis) = (ta, a);
                    }
                }
            }
            let p = o + d * t;
            if t.is_finite() && p.y >= c.min.y && p.y <= self.ground_y {
                let mut n = Vector3::zeros();
                n[axis] = -d[axis].signum();
                // Along the wall, then up it; each wall its own surface id.
                let along = if axis == 0 { p.z } else { p.x };
                let id = COURTYARD_WALLS + axis as u64 + u64::from(d[axis] > 0.0);
                consider(t, Vector2::new(along, p.y), n, id);
            }
        }
        for (k, b) in self.boxes.iter().enumerate() {
            // Slab method.
            let (mut t0, mut t1, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
            for a in 0..3 {
                if d[a].abs() < 1e-12 {
                    if o[a] < b.min[a] || o[a] > b.max[a] {
                        t0 = f64::INFINITY;
                    }
                    continue;
                }
                let (mut ta, mut tb) = ((b.min[a] - o[a]) / d[a], (b.max[a] - o[a]) / d[a]);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                if ta > t0 {
                    t0 = ta;
                    axis = a;
                }
                t1 = t1.min(tb);
            }
            if t0 <= t1 && t0 > 1e-6 {
                let p = o + d * t0;
                let mut n = Vector3::zeros();
                n[axis] = -d[axis].signum();
                let uv = match axis {
                    0 => Vector2::new(p.y, p.z),
                    1 => Vector2::new(p.x, p.z),
                    _ => Vector2::new(p.x, p.y),
                };
                consider(t0, uv, n, 10 + 3 * k as u64 + axis as u64);
            }
        }
        best
    }

    /// The texture of surface `id` at `uv`: the courtyard walls' (ids from [`COURTYARD_WALLS`])
    /// one repeating pattern over a faint one of their own, every other surface its
    /// own noise.
    fn albedo(&self, uv: Vector2<f64>, id: u64) -> f64 {
        if id < COURTYARD_WALLS {
            return texture(uv, id);
        }
        let p = self.courtyard_period;
        let tile = Vector2::new(uv.x.rem_euclid(p), uv.y.rem_euclid(p));
        0.8 * texture(tile, COURTYARD_WALLS - 1) + 0.2 * texture(uv, id)
    }

    /// Renders a grey image (row-major, [0, 1]) of `width x height` from `cam_from_world`,
    /// with 2x2 supersampling.
    pub fn render(&self, camera: &Camera, cam_from_world: &Rigid3) -> Vec<f32> {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let world_from_cam = cam_from_world.inverse();
        let o = world_from_cam.translation;
        let light = Vector3::new(0.3, -1.0, -0.4).normalize();
        let mut out = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for (sx, sy) in [(0.25, 0.25), (0.75, 0.25), (0.25, 0.75), (0.75, 0.75)] {
                    let px = Vector2::new(x as f64 + sx, y as f64 + sy);
                    let Ok(b) = camera.unproject_bearing(&px) else {
                        continue;
                    };
                    let d = world_from_cam.rotation * b;
                    acc += match self.intersect(&o, &d) {
                        Some((_, uv, n, id)) => {
                            let shade = 0.55 + 0.45 * n.dot(&-light).max(0.0);
                            (0.1 + 0.85 * self.albedo(uv, id)) * shade
                        }
                        None => 0.9, // sky
                    };
                }
                out[y * w + x] = (acc / 4.0) as f32;
            }
        }
        out
    }
}

/// `n` cameras in [`Scene::courtyard`], on a circle of radius `radius` about its
/// centre, 1.6 above the ground (eye level), each looking out at the walls (5°
/// down, the ground in the lower third), the circle walked once: a loop whose
/// views of the four alike walls descriptors confuse.
pub fn courtyard_cameras(n: usize, radius: f64) -> Vec<Rigid3> {
    (0..n)
        .map(|i| {
            let a = i as f64 / n.max(1) as f64 * std::f64::consts::TAU;
            let (s, c) = a.sin_cos();
            let centre = Vector3::new(radius * s, -0.1, radius * c);
            let down = 5f64.to_radians().tan();
            let target = centre + Vector3::new(s, down, c);
            look_at(&centre, &target)
        })
        .collect()
}

/// The pose (world to camera) of a camera at `c` looking at `target`, its x axis
/// level (y down).
fn look_at(c: &Vector3<f64>, target: &Vector3<f64>) -> Rigid3 {
    let z = (target - c).normalize();
    let x = Vector3::new(0.0, 1.0, 0.0).cross(&z).normalize();
    let y = z.cross(&x);
    let r = nalgebra::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    Rigid3::from_rt(&r, &(-(r * c)))
}

/// `n` cameras on an arc of `arc_deg` degrees around the scene, radius 8, looking at its centre.
pub fn demo_cameras(n: usize, arc_deg: f64) -> Vec<Rigid3> {
    let target = Vector3::new(0.0, 0.7, 1.0);
    (0..n)
        .map(|i| {
            let a = if n > 1 {
                (i as f64 / (n - 1) as f64 - 0.5) * arc_deg.to_radians()
            } else {
                0.0
            };
            let c = Vector3::new(
                8.0 * a.sin(),
                -1.2 + 0.1 * (i % 3) as f64,
                1.0 - 8.0 * a.cos(),
            );
            look_at(&c, &target)
        })
        .collect()
}

/// `n` cameras on a full circle of radius `radius` around the boxes of
/// [`Scene::without_wall`], 2.7 above the ground, looking at their centre: a
/// video that comes back to its start (a loop to close).
pub fn orbit_cameras(n: usize, radius: f64) -> Vec<Rigid3> {
    let target = Vector3::new(-0.2, 0.9, 0.45);
    (0..n)
        .map(|i| {
            let a = i as f64 / n.max(1) as f64 * std::f64::consts::TAU;
            let c = Vector3::new(
                target.x + radius * a.sin(),
                -1.2,
                target.z - radius * a.cos(),
            );
            look_at(&c, &target)
        })
        .collect()
}

/// `n` cameras looking straight down on the ground of [`Scene::ground_only`] from
/// `height` above it, as a drone flies a survey: rows of four along x, `0.36 *
/// height` apart, rows `0.28 * height` apart (about two-thirds overlap both ways
/// with a 554 px focal on 640 x 480 px), flown in alternate directions (heading 0°
/// and 180°, each up to 3.4° off).
/// Parallel optical axes over a plane: a configuration that fixes neither the focal
/// length nor the principal point (Sturm 1997; the focal trades with the height,
/// the principal point with the positions).
pub fn survey_cameras(n: usize, height: f64) -> Vec<Rigid3> {
    let ground_y = Scene::ground_only().ground_y;
    (0..n)
        .map(|i| {
            let (row, col) = (i / 4, i % 4);
            // Back and forth: odd rows run the other way.
            let along = if row % 2 == 0 { col } else { 3 - col };
            let c = Vector3::new(
                0.36 * height * (along as f64 - 1.5),
                ground_y - height,
                0.28 * height * (row as f64 - 1.0),
            );
            // Heading jitter of 0, ±1.7 or ±3.4 degrees, fixed per view.
            let jitter = (1.7 * ((i * 7 + 3) % 5) as f64 - 3.4).to_radians();
            let heading = if row % 2 == 0 {
                0.0
            } else {
                std::f64::consts::PI
            } + jitter;
            // Looking down (+y, the world's y pointing down): the camera's z axis is
            // +y; its x axis turns in the ground plane with the heading.
            let z = Vector3::new(0.0, 1.0, 0.0);
            let x = Vector3::new(heading.cos(), 0.0, heading.sin());
            let y = z.cross(&x);
            let r = nalgebra::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
            Rigid3::from_rt(&r, &(-(r * c)))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The orbit closes: every camera on the circle, looking at the boxes' centre,
    /// the last one a step short of the first; and the scene has no wall to hit.
    #[test]
    fn orbit_cameras_circle_the_boxes() {
        let target = Vector3::new(-0.2, 0.9, 0.45);
        let cams = orbit_cameras(36, 7.0);
        for (i, c) in cams.iter().enumerate() {
            let centre = c.center();
            let flat = Vector2::new(centre.x - target.x, centre.z - target.z);
            assert!((flat.norm() - 7.0).abs() < 1e-12 && (centre.y + 1.2).abs() < 1e-12);
            // The target on the optical axis.
            let p = c.transform_point(&target);
            assert!(
                p.z > 0.0 && p.x.abs() < 1e-9 && p.y.abs() < 1e-9,
                "{i}: {p}"
            );
        }
        let step = |a: &Rigid3, b: &Rigid3| (a.center() - b.center()).norm();
        let chord = 2.0 * 7.0 * (std::f64::consts::PI / 36.0).sin();
        assert!((step(&cams[0], &cams[35]) - chord).abs() < 1e-12);
        assert!((step(&cams[0], &cams[1]) - chord).abs() < 1e-12);
        // Looking along the ground from the far side: the ground far off, not the
        // wall that the default scene has behind the boxes.
        let scene = Scene::without_wall();
        let back = Vector3::new(-0.2, -1.2, 10.0);
        let p = scene.surface_point(&back, &Vector3::new(0.0, 0.01, -1.0).normalize());
        assert!(p.is_some_and(|p| (p.y - scene.ground_y).abs() < 1e-9 && p.z < -200.0));
        let with_wall = Scene::default().surface_point(&back, &Vector3::new(0.0, 0.01, -1.0));
        assert!(with_wall.is_some_and(|p| (p.z - 4.0).abs() < 1e-9));
    }

    /// The courtyard's cameras stand inside it at eye level and look out at its
    /// walls; the four walls wear one pattern, repeated every period, under a
    /// fainter texture of each wall's own.
    #[test]
    fn courtyard_cameras_look_out_at_alike_walls() {
        let scene = Scene::courtyard();
        let c = scene.courtyard.unwrap();
        for (i, cam) in courtyard_cameras(36, 2.5).iter().enumerate() {
            let centre = cam.center();
            assert!((scene.ground_y - centre.y - 1.6).abs() < 1e-12, "{i}");
            assert!((centre.x.hypot(centre.z) - 2.5).abs() < 1e-12, "{i}");
            // The optical axis, outwards and 5 degrees down, meets a wall.
            let axis = cam.rotation_matrix().transpose() * Vector3::new(0.0, 0.0, 1.0);
            let flat = Vector2::new(axis.x, axis.z).normalize();
            let out = Vector2::new(centre.x, centre.z).normalize();
            assert!(flat.dot(&out) > 1.0 - 1e-12, "{i}");
            assert!((axis.y.atan2(axis.x.hypot(axis.z)).to_degrees() - 5.0).abs() < 1e-9);
            let p = scene.surface_point(&centre, &axis).unwrap();
            let on_wall = (p.x.abs() - c.max.x).abs() < 1e-9 || (p.z.abs() - c.max.z).abs() < 1e-9;
            assert!(on_wall, "{i}: {p}");
        }
        // One period apart, along a wall or from wall to wall, the pattern is
        // the same up to the fainter texture's fifth.
        let (a, b) = (Vector2::new(0.3, -1.1), Vector2::new(2.3, -3.1));
        let (p, q) = (scene.albedo(a, 100), scene.albedo(b, 103));
        assert!((p - q).abs() <= 0.2, "{p} {q}");
        let differs = (0..50).any(|k| {
            let u = Vector2::new(0.1 * k as f64, 0.37);
            (scene.albedo(u, 100) - scene.albedo(u, 101)).abs() > 1e-3
        });
        assert!(differs, "the walls' own textures tell them apart");
    }

    /// The survey looks straight down from one height, rows flown back and forth,
    /// and every view sees the ground.
    #[test]
    fn survey_cameras_look_straight_down_on_the_ground() {
        let scene = Scene::ground_only();
        let cams = survey_cameras(12, 2.5);
        for (i, c) in cams.iter().enumerate() {
            let r = c.rotation_matrix();
            let axis = r.transpose() * Vector3::new(0.0, 0.0, 1.0);
            assert!((axis - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12, "{i}");
            assert!((scene.ground_y - c.center().y - 2.5).abs() < 1e-12);
            // The heading: the camera's x axis in the ground plane, along +x on
            // even rows and -x on odd ones, within 4 degrees.
            let x = r.transpose() * Vector3::new(1.0, 0.0, 0.0);
            let sign = if (i / 4) % 2 == 0 { 1.0 } else { -1.0 };
            assert!(sign * x.x > 4f64.to_radians().cos(), "{i}: {x:?}");
            let p = scene.surface_point(&c.center(), &axis);
            assert!(p.is_some_and(|p| (p.y - scene.ground_y).abs() < 1e-9));
        }
        // Neighbours in a row 0.9 apart; the next row, 0.7 on, starts where the
        // last ended.
        assert!(((cams[1].center() - cams[0].center()).norm() - 0.9).abs() < 1e-12);
        assert!(((cams[4].center() - cams[3].center()).norm() - 0.7).abs() < 1e-12);
    }
}
