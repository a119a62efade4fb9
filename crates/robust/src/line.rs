//! The maximum-likelihood 3D line of image segments: Levenberg–Marquardt
//! ([`crate::lm`]) on the distances of the segments' end points from the line's
//! images, under isotropic noise of the end points (the line by two of its
//! points, each moved across it: four parameters, analytic Jacobians). Started from `parallax_solvers::triangulate_line_from_segments`.

use crate::lm::{levenberg_marquardt, LeastSquares, LmOptions};
use nalgebra::{Matrix3, Matrix3x4, SMatrix, SVector, Vector2, Vector3};
use parallax_geometry::skew;
use parallax_solvers::linalg::tangent_basis;
use parallax_solvers::Line3;

/// The line's state: two of its points.
#[derive(Clone, Copy, Debug)]
struct TwoPoints {
    x1: Vector3<f64>,
    x2: Vector3<f64>,
}

struct LineProblem<'a> {
    projections: &'a [Matrix3x4<f64>],
    segments: &'a [[Vector2<f64>; 2]],
    /// Directions across the starting line, scaled to its distance from the
    /// first camera: each point moves along them.
    across: [Vector3<f64>; 2],
}

impl LineProblem<'_> {
    /// The image line of `s` in view `p` (homogeneous), `None` where a point lies
    /// at the camera centre's depth or the line through its centre.
    fn image_line(
        p: &Matrix3x4<f64>,
        s: &TwoPoints,
    ) -> Option<(Vector3<f64>, Vector3<f64>, Vector3<f64>)> {
        let (a, b) = (p * s.x1.push(1.0), p * s.x2.push(1.0));
        let l = a.cross(&b);
        let n = l.xy().norm();
        (n > 0.0 && n.is_finite()).then_some((l, a, b))
    }
}

impl LeastSquares<4> for LineProblem<'_> {
    type State = TwoPoints;

    fn linearize(
        &self,
        s: &TwoPoints,
        jtj: &mut SMatrix<f64, 4, 4>,
        jtr: &mut SVector<f64, 4>,
    ) -> f64 {
        let mut cost = 0.0;
        for (p, seg) in self.projections.iter().zip(self.segments) {
            let Some((l, a, b)) = Self::image_line(p, s) else {
                return f64::INFINITY;
            };
            let m: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
            let n2 = l.x * l.x + l.y * l.y;
            let n = n2.sqrt();
            // l = a x b with a = M x1 + p4, b = M x2 + p4.
            let dl_dx1 = -skew(&b) * m;
            let dl_dx2 = skew(&a) * m;
            for e in seg {
                let q = Vector3::new(e.x, e.y, 1.0);
                let r = l.dot(&q) / n;
                // dr/dl = q / n - (l . q) / n^3 (l0, l1, 0).
                let dr_dl = q / n - Vector3::new(l.x, l.y, 0.0) * (l.dot(&q) / (n2 * n));
                let g1 = dl_dx1.transpose() * dr_dl;
                let g2 = dl_dx2.transpose() * dr_dl;
                let g = SVector::<f64, 4>::new(
                    g1.dot(&self.across[0]),
                    g1.dot(&self.across[1]),
                    g2.dot(&self.across[0]),
                    g2.dot(&self.across[1]),
                );
                *jtj += g * g.transpose();
                *jtr += g * r;
                cost += 0.5 * r * r;
            }
        }
        cost
    }

    fn cost(&self, s: &TwoPoints) -> f64 {
        let mut cost = 0.0;
        for (p, seg) in self.projections.iter().zip(self.segments) {
            let Some((l, _, _)) = Self::image_line(p, s) else {
                return f64::INFINITY;
            };
            let n = l.xy().norm();
            for e in seg {
                let r = l.dot(&Vector3::new(e.x, e.y, 1.0)) / n;
                cost += 0.5 * r * r;
            }
        }
        cost
    }

    fn retract(&self, s: &TwoPoints, d: &SVector<f64, 4>) -> TwoPoints {
        TwoPoints {
            x1: s.x1 + self.across[0] * d[0] + self.across[1] * d[1],
            x2: s.x2 + self.across[0] * d[2] + self.across[1] * d[3],
        }
    }
}

/// The maximum-likelihood line of segments `[a, b]` seen through cameras `P_i`,
/// from `start`; `rms` is the RMS distance of the end points from its images
/// (units of the `P_i`). `None` where the start's images are undefined (a view
/// whose centre it passes through).
pub fn refine_line_to_segments(
    projections: &[Matrix3x4<f64>],
    segments: &[[Vector2<f64>; 2]],
    start: &Line3,
) -> Option<Line3> {
    if projections.len() != segments.len() || projections.is_empty() {
        return None;
    }
    // Two points a unit of the line's own scale apart: its distance from the
    // first camera's centre, which also scales the steps across it.
    let m: Matrix3<f64> = projections[0].fixed_view::<3, 3>(0, 0).into_owned();
    let scale = m
        .try_inverse()
        .map(|inv| (start.point + inv * projections[0].column(3)).norm())
        .unwrap_or(1.0)
        .max(1e-9);
    let (u, v) = tangent_basis(&start.direction);
    let problem = LineProblem {
        projections,
        segments,
        across: [u * scale, v * scale],
    };
    let initial = TwoPoints {
        x1: start.point,
        x2: start.point + start.direction * scale,
    };
    if !problem.cost(&initial).is_finite() {
        return None;
    }
    let (s, summary) = levenberg_marquardt(
        &problem,
        &initial,
        &LmOptions {
            max_iterations: 20,
            ..Default::default()
        },
    );
    Some(Line3 {
        point: s.x1,
        direction: (s.x2 - s.x1).normalize(),
        rms: (2.0 * summary.final_cost / (2 * segments.len()) as f64).sqrt(),
    })
}
