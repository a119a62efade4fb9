//! Calibration from views of a plane (Zhang, "A flexible new technique for camera
//! calibration", PAMI 2000): each homography `H ~ K [r1 r2 t]` from the plane to the
//! image gives two constraints on the image of the absolute conic `B = K^-T K^-1`,
//! `h1ᵀ B h2 = 0` and `h1ᵀ B h1 = h2ᵀ B h2`. With the principal point at the image
//! centre (as OpenCV's `initIntrinsicParams2D` starts) they are linear in `1/fx²`
//! and `1/fy²`, and the plane's pose follows from `K^-1 H` (Zhang §3.1).

use crate::linalg::nearest_rotation;
use nalgebra::{Matrix2, Matrix3, Vector2, Vector3};

/// Focal lengths `(fx, fy)` from homographies of a plane (plane coordinates to
/// pixels), the principal point `pp` given; one focal for both axes where
/// `one_focal`. `None` where the views do not determine it (planes seen
/// head-on, or parallel to each other, leave the constraints degenerate).
pub fn focals_from_plane_homographies(
    hs: &[Matrix3<f64>],
    pp: Vector2<f64>,
    one_focal: bool,
) -> Option<(f64, f64)> {
    let centre = Matrix3::new(1.0, 0.0, -pp.x, 0.0, 1.0, -pp.y, 0.0, 0.0, 1.0);
    // Rows a·(u, w) = b for u = 1/fx², w = 1/fy², each homography scaled to a unit
    // last row's first two entries so that the views weigh alike.
    let mut ata = Matrix2::<f64>::zeros();
    let mut atb = Vector2::<f64>::zeros();
    for h in hs {
        let h = centre * h;
        let (h1, h2) = (h.column(0), h.column(1));
        let scale = (h1.norm() * h2.norm()).max(1e-300);
        let rows = [
            (Vector2::new(h1[0] * h2[0], h1[1] * h2[1]), -h1[2] * h2[2]),
            (
                Vector2::new(h1[0] * h1[0] - h2[0] * h2[0], h1[1] * h1[1] - h2[1] * h2[1]),
                -(h1[2] * h1[2] - h2[2] * h2[2]),
            ),
        ];
        for (a, b) in rows {
            let (a, b) = (a / scale, b / scale);
            ata += a * a.transpose();
            atb += a * b;
        }
    }
    let (u, w) = if one_focal {
        let s = ata.sum();
        let u = (atb[0] + atb[1]) / s;
        (u, u)
    } else {
        let x = ata.try_inverse()? * atb;
        (x[0], x[1])
    };
    if !(u > 0.0 && w > 0.0 && u.is_finite() && w.is_finite()) {
        return None;
    }
    Some((1.0 / u.sqrt(), 1.0 / w.sqrt()))
}

/// The pose `(R, t)` of the plane `z = 0` (plane coordinates to camera) from its
/// homography and the calibration: `[r1 r2 t] = λ K^-1 H`, with `λ` making `r1` a
/// unit vector, the plane in front of the camera, and `R` the nearest rotation.
pub fn plane_pose_from_homography(
    k: &Matrix3<f64>,
    h: &Matrix3<f64>,
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let m = k.try_inverse()? * h;
    let (c1, c2, c3) = (m.column(0), m.column(1), m.column(2));
    let mut lambda = 2.0 / (c1.norm() + c2.norm());
    if !lambda.is_finite() {
        return None;
    }
    // The plane's origin in front of the camera.
    if c3[2] * lambda < 0.0 {
        lambda = -lambda;
    }
    let (r1, r2) = (c1 * lambda, c2 * lambda);
    let r = Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]);
    Some((nearest_rotation(&r)?, c3 * lambda))
}

#[cfg(test)]
mod tests {
    use super::*;
    use parallax_geometry::exp_so3;

    #[test]
    fn focals_and_poses_from_tilted_planes() {
        let k = Matrix3::new(800.0, 0.0, 330.0, 0.0, 780.0, 236.0, 0.0, 0.0, 1.0);
        let poses: Vec<(Matrix3<f64>, Vector3<f64>)> = [
            (Vector3::new(0.4, 0.1, 0.0), Vector3::new(-0.1, 0.0, 1.5)),
            (Vector3::new(-0.2, 0.5, 0.3), Vector3::new(0.05, -0.1, 1.2)),
            (Vector3::new(0.1, -0.4, -0.2), Vector3::new(0.0, 0.1, 1.8)),
        ]
        .iter()
        .map(|(w, t)| (exp_so3(w), *t))
        .collect();
        let hs: Vec<Matrix3<f64>> = poses
            .iter()
            .map(|(r, t)| {
                k * Matrix3::from_columns(&[r.column(0).into(), r.column(1).into(), *t]) * 3.7
            })
            .collect();
        let pp = Vector2::new(330.0, 236.0);
        let (fx, fy) = focals_from_plane_homographies(&hs, pp, false).unwrap();
        assert!(
            (fx - 800.0).abs() < 1e-6 && (fy - 780.0).abs() < 1e-6,
            "{fx} {fy}"
        );
        let (f, _) = focals_from_plane_homographies(&hs, pp, true).unwrap();
        assert!(f > 780.0 && f < 800.0, "{f}");
        for ((r, t), h) in poses.iter().zip(&hs) {
            let (re, te) = plane_pose_from_homography(&k, &(-h)).unwrap();
            assert!((re - r).norm() < 1e-9 && (te - t).norm() < 1e-9);
        }
        // Planes seen head-on determine no focal.
        let flat: Vec<Matrix3<f64>> = [1.0, 1.5, 2.0]
            .iter()
            .map(|&z| k * Matrix3::new(1.0, 0.0, 0.1, 0.0, 1.0, 0.0, 0.0, 0.0, z))
            .collect();
        assert!(focals_from_plane_homographies(&flat, pp, false).is_none());
    }
}
