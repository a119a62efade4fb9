//! 3D line segments of a reconstruction from the line segments of its photos,
//! with the cameras known (Schmid & Zisserman, "Automatic line matching across
//! views", CVPR 1997, as the seeds' system matches lines: the epipolar geometry
//! proposes, a third view confirms). For a segment of one view, each segment of a
//! neighbouring view that the epipolar lines of its end points cross gives a
//! candidate 3D line (the meeting of the two back-projected planes); a candidate
//! stands when its projection into further views lands on their segments. Lines
//! are taken greedily by their number of views, each image segment used once, and
//! triangulated from all their views by maximum likelihood (a linear start from
//! the back-projected planes, H&Z §8.2.1, then the end points' image distances).
//!
//! Pure geometry over segments already detected (`parallax_features::lines`).

use nalgebra::{Matrix3, Matrix3x4, Vector2, Vector3, Vector4};
use parallax_features::lines::LineSegment;
use parallax_geometry::{skew, Camera, Rigid3};
use parallax_robust::line::refine_line_to_segments;
use parallax_solvers::{closest_points, triangulate_line, triangulate_line_from_segments};
use rayon::prelude::*;

/// A registered view and its detected segments (pixels).
#[derive(Clone, Copy, Debug)]
pub struct LineView<'a> {
    pub camera: &'a Camera,
    pub cam_from_world: &'a Rigid3,
    pub segments: &'a [LineSegment],
}

/// Options of [`reconstruct_lines`].
#[derive(Clone, Debug)]
pub struct LineMatchingOptions {
    /// Largest distance of a segment's end points from a projected line, pixels
    /// (default 1.5).
    pub max_distance_px: f64,
    /// Least share of the shorter of two segments that they overlap along the
    /// line (default 0.5).
    pub min_overlap: f64,
    /// Fewest views of a 3D line (default 3: the two that propose it and one that
    /// confirms it).
    pub min_views: usize,
    /// Least angle between the two back-projected planes that propose a line,
    /// degrees (default 2: below, the line lies near an epipolar plane and its
    /// depth is not determined).
    pub min_plane_angle_deg: f64,
    /// Shortest image segment used, pixels (default 15).
    pub min_length_px: f64,
}

impl Default for LineMatchingOptions {
    fn default() -> Self {
        Self {
            max_distance_px: 1.5,
            min_overlap: 0.5,
            min_views: 3,
            min_plane_angle_deg: 2.0,
            min_length_px: 15.0,
        }
    }
}

/// A reconstructed 3D line segment.
#[derive(Clone, Debug)]
pub struct Line3D {
    pub start: Vector3<f64>,
    pub end: Vector3<f64>,
    /// `(view, segment)` of each image segment it was made from, sorted.
    pub observations: Vec<(usize, usize)>,
    /// RMS distance of those segments' end points from its projections, pixels.
    pub rms_px: f64,
}

/// A view's segments in normalised image coordinates.
struct Prepared {
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    centre: Vector3<f64>,
    focal: f64,
    /// Per segment: end points (homogeneous, normalised) and the line through
    /// them scaled so that `l · x` is a normalised distance; `None` for segments
    /// too short or that the camera cannot unproject.
    segments: Vec<Option<Seg>>,
    /// Segment indices by the direction of their line (`BINS` bins over 180°).
    by_angle: Vec<Vec<usize>>,
}

#[derive(Clone, Copy)]
struct Seg {
    a: Vector3<f64>,
    b: Vector3<f64>,
    line: Vector3<f64>,
}

const BINS: usize = 60;

fn angle_bin(line: &Vector3<f64>) -> usize {
    // The direction of the line is (-l1, l0).
    let a = (-line.y).atan2(line.x).rem_euclid(std::f64::consts::PI);
    ((a / std::f64::consts::PI * BINS as f64) as usize).min(BINS - 1)
}

fn prepare(v: &LineView, min_length_px: f64) -> Prepared {
    let rotation = v.cam_from_world.rotation_matrix();
    let translation = v.cam_from_world.translation;
    let focal = v.camera.mean_focal();
    let mut by_angle = vec![Vec::new(); BINS];
    let segments: Vec<Option<Seg>> = v
        .segments
        .iter()
        .enumerate()
        .map(|(k, s)| {
            if s.length() < min_length_px {
                return None;
            }
            let a = v.camera.unproject(&s.start).ok()?;
            let b = v.camera.unproject(&s.end).ok()?;
            let (a, b) = (Vector3::new(a.x, a.y, 1.0), Vector3::new(b.x, b.y, 1.0));
            let l = a.cross(&b);
            let n = l.xy().norm();
            if n <= 0.0 || !n.is_finite() {
                return None;
            }
            let line = l / n;
            by_angle[angle_bin(&line)].push(k);
            Some(Seg { a, b, line })
        })
        .collect();
    Prepared {
        rotation,
        translation,
        centre: -(rotation.transpose() * translation),
        focal,
        segments,
        by_angle,
    }
}

/// The plane a normalised image line back-projects to, `Pᵀ l` with `P = [R | t]`.
fn back_projected(p: &Prepared, line: &Vector3<f64>) -> Vector4<f64> {
    let n = p.rotation.transpose() * line;
    Vector4::new(n.x, n.y, n.z, p.translation.dot(line))
}

/// The interval of `[p, q]` projected on the segment `s` (as parameters along
/// it, `s.a` at 0 and `s.b` at its length), and their overlap with it as a
/// share of the shorter.
fn overlap(s: &Seg, p: &Vector2<f64>, q: &Vector2<f64>) -> f64 {
    let (a, b) = (s.a.xy(), s.b.xy());
    let len = (b - a).norm();
    let dir = (b - a) / len;
    let (u, v) = ((p - a).dot(&dir), (q - a).dot(&dir));
    let (lo, hi) = (u.min(v), u.max(v));
    let inter = (hi.min(len) - lo.max(0.0)).max(0.0);
    let shorter = len.min(hi - lo);
    if shorter > 0.0 {
        inter / shorter
    } else {
        0.0
    }
}

/// A proposed line: its observations beyond the first and their total distance.
struct Hypothesis {
    observations: Vec<(usize, usize)>,
    distance: f64,
}

/// 3D lines from the segments of registered views. `neighbours[i]` lists the
/// views to pair view `i` with and to confirm its candidates in (those sharing
/// the most points with it, say). Deterministic.
pub fn reconstruct_lines(
    views: &[LineView],
    neighbours: &[Vec<usize>],
    opt: &LineMatchingOptions,
) -> Vec<Line3D> {
    let prepared: Vec<Prepared> = views
        .par_iter()
        .map(|v| prepare(v, opt.min_length_px))
        .collect();
    let min_sin = opt.min_plane_angle_deg.to_radians().sin();
    // Every segment of every view proposes its best-supported line.
    let refs: Vec<(usize, usize)> = prepared
        .iter()
        .enumerate()
        .flat_map(|(i, p)| {
            (0..p.segments.len())
                .filter(move |&s| p.segments[s].is_some())
                .map(move |s| (i, s))
        })
        .collect();
    let mut hypotheses: Vec<Hypothesis> = refs
        .par_iter()
        .filter_map(|&(i, s)| {
            propose(
                &prepared,
                neighbours.get(i).map_or(&[][..], |n| n),
                i,
                s,
                opt,
                min_sin,
            )
        })
        .collect();
    // The lines with the most views first.
    hypotheses.sort_by(|a, b| {
        b.observations
            .len()
            .cmp(&a.observations.len())
            .then(a.distance.total_cmp(&b.distance))
            .then(a.observations.cmp(&b.observations))
    });
    let mut used: Vec<Vec<bool>> = prepared
        .iter()
        .map(|p| vec![false; p.segments.len()])
        .collect();
    let mut lines = Vec::new();
    for h in hypotheses {
        let free: Vec<(usize, usize)> = h
            .observations
            .iter()
            .copied()
            .filter(|&(v, s)| !used[v][s])
            .collect();
        // The two proposing observations must be free, and enough views left.
        if free.len() < opt.min_views
            || !free.contains(&h.observations[0])
            || !free.contains(&h.observations[1])
        {
            continue;
        }
        let Some(line) = triangulate(&prepared, &free, opt) else {
            continue;
        };
        for &(v, s) in &line.observations {
            used[v][s] = true;
        }
        lines.push(line);
    }
    lines
}

/// The best-supported line through segment `s` of view `i`.
fn propose(
    prepared: &[Prepared],
    neighbours: &[usize],
    i: usize,
    s: usize,
    opt: &LineMatchingOptions,
    min_sin: f64,
) -> Option<Hypothesis> {
    let pi = &prepared[i];
    let seg = pi.segments[s]?;
    let plane_i = back_projected(pi, &seg.line);
    let ni = plane_i.xyz().normalize();
    let mut best: Option<Hypothesis> = None;
    for &j in neighbours {
        if j == i || j >= prepared.len() {
            continue;
        }
        let pj = &prepared[j];
        // Epipolar lines in j of the end points of s: E_ji = [t_ji]x R_ji.
        let r_ji = pj.rotation * pi.rotation.transpose();
        let t_ji = pj.translation - r_ji * pi.translation;
        let e = skew(&t_ji) * r_ji;
        let (ea, eb) = (e * seg.a, e * seg.b);
        for (t, cand) in pj.segments.iter().enumerate() {
            let Some(cand) = cand else { continue };
            // Where the epipolar lines cross the candidate's line.
            let (za, zb) = (ea.cross(&cand.line), eb.cross(&cand.line));
            if za.z.abs() <= 1e-12 * za.norm() || zb.z.abs() <= 1e-12 * zb.norm() {
                continue;
            }
            let (pa, pb) = (za.xy() / za.z, zb.xy() / zb.z);
            if overlap(cand, &pa, &pb) < opt.min_overlap {
                continue;
            }
            // The same polarity: LSD orients a segment by its gradient, dark on
            // the same side in every view that sees the edge from the front.
            if (pb - pa).dot(&(cand.b - cand.a).xy()) <= 0.0 {
                continue;
            }
            let plane_j = back_projected(pj, &cand.line);
            if ni.cross(&plane_j.xyz().normalize()).norm() < min_sin {
                continue;
            }
            let Some(l) = triangulate_line(&[plane_i, plane_j]) else {
                continue;
            };
            // The 3D segment: s's end points back-projected onto the line.
            let along = |x: &Vector3<f64>| {
                closest_points(
                    &l.point,
                    &l.direction,
                    &pi.centre,
                    &(pi.rotation.transpose() * x),
                )
                .map(|st| st.0)
            };
            let (Some(ua), Some(ub)) = (along(&seg.a), along(&seg.b)) else {
                continue;
            };
            let (xa, xb) = (l.point + l.direction * ua, l.point + l.direction * ub);
            let in_front =
                |p: &Prepared, x: &Vector3<f64>| (p.rotation * x + p.translation).z > 0.0;
            if !(in_front(pi, &xa) && in_front(pi, &xb) && in_front(pj, &xa) && in_front(pj, &xb)) {
                continue;
            }
            // Confirmation in the other neighbours.
            let mut obs = vec![(i, s), (j, t)];
            let mut distance = 0.0;
            for &k in neighbours {
                if k == i || k == j || k >= prepared.len() {
                    continue;
                }
                if let Some((u, d)) = confirm(&prepared[k], &xa, &xb, opt) {
                    obs.push((k, u));
                    distance += d;
                }
            }
            if obs.len() < opt.min_views {
                continue;
            }
            let better = best.as_ref().is_none_or(|b| {
                obs.len() > b.observations.len()
                    || (obs.len() == b.observations.len() && distance < b.distance)
            });
            if better {
                best = Some(Hypothesis {
                    observations: obs,
                    distance,
                });
            }
        }
    }
    best
}

/// The segment of view `p` that the 3D segment `[xa, xb]` projects onto, and its
/// end points' largest distance (pixels) from the projection.
fn confirm(
    p: &Prepared,
    xa: &Vector3<f64>,
    xb: &Vector3<f64>,
    opt: &LineMatchingOptions,
) -> Option<(usize, f64)> {
    let (ca, cb) = (
        p.rotation * xa + p.translation,
        p.rotation * xb + p.translation,
    );
    if ca.z <= 0.0 || cb.z <= 0.0 {
        return None;
    }
    let (qa, qb) = (ca / ca.z, cb / cb.z);
    let l = qa.cross(&qb);
    let n = l.xy().norm();
    if n <= 0.0 {
        return None;
    }
    let line = l / n;
    let bin = angle_bin(&line);
    let tolerance = opt.max_distance_px / p.focal;
    let mut best: Option<(usize, f64)> = None;
    for db in [BINS - 1, 0, 1] {
        for &u in &p.by_angle[(bin + db) % BINS] {
            let Some(seg) = p.segments[u] else { continue };
            let d = line.dot(&seg.a).abs().max(line.dot(&seg.b).abs());
            if d > tolerance
                || overlap(&seg, &qa.xy(), &qb.xy()) < opt.min_overlap
                || (qb - qa).xy().dot(&(seg.b - seg.a).xy()) <= 0.0
            {
                continue;
            }
            if best.is_none_or(|b| d < b.1 || (d == b.1 && u < b.0)) {
                best = Some((u, d));
            }
        }
    }
    best.map(|(u, d)| (u, d * p.focal))
}

/// The maximum-likelihood line of the observations (end points' image distances,
/// in pixel units through each camera's focal: the linear start of
/// `triangulate_line_from_segments`, refined by `refine_line_to_segments`), its
/// extent the medians of where the views' segments end; `None` for a segment
/// behind one of its views.
fn triangulate(
    prepared: &[Prepared],
    obs: &[(usize, usize)],
    opt: &LineMatchingOptions,
) -> Option<Line3D> {
    let segs: Vec<(usize, Seg)> = obs
        .iter()
        .map(|&(v, s)| {
            (
                v,
                prepared[v].segments[s].expect("observations are prepared segments"),
            )
        })
        .collect();
    let projections: Vec<Matrix3x4<f64>> = segs
        .iter()
        .map(|(v, _)| {
            let p = &prepared[*v];
            let mut m = Matrix3x4::zeros();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&p.rotation);
            m.set_column(3, &p.translation);
            Matrix3::from_diagonal(&Vector3::new(p.focal, p.focal, 1.0)) * m
        })
        .collect();
    let segments: Vec<[Vector2<f64>; 2]> = segs
        .iter()
        .map(|(v, seg)| {
            let f = prepared[*v].focal;
            [seg.a.xy() * f, seg.b.xy() * f]
        })
        .collect();
    let start = triangulate_line_from_segments(&projections, &segments)?;
    let line = refine_line_to_segments(&projections, &segments, &start)?;
    if line.rms > opt.max_distance_px {
        return None;
    }
    // Extent: per view, where its segment's end points' rays pass the line.
    let (mut starts, mut ends) = (Vec::new(), Vec::new());
    for &(v, seg) in &segs {
        let p = &prepared[v];
        let along = |x: &Vector3<f64>| {
            closest_points(
                &line.point,
                &line.direction,
                &p.centre,
                &(p.rotation.transpose() * x),
            )
            .map(|st| st.0)
        };
        let (ua, ub) = (along(&seg.a)?, along(&seg.b)?);
        starts.push(ua.min(ub));
        ends.push(ua.max(ub));
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let (a, b) = (median(&mut starts), median(&mut ends));
    if b <= a {
        return None;
    }
    let (start, end) = (
        line.point + line.direction * a,
        line.point + line.direction * b,
    );
    // The segment in front of every view it was made from.
    let in_front = |p: &Prepared, x: &Vector3<f64>| (p.rotation * x + p.translation).z > 0.0;
    if !segs
        .iter()
        .all(|(v, _)| in_front(&prepared[*v], &start) && in_front(&prepared[*v], &end))
    {
        return None;
    }
    let mut observations = obs.to_vec();
    observations.sort_unstable();
    Some(Line3D {
        start,
        end,
        observations,
        rms_px: line.rms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// Segments between random points of a scene seen by six cameras, 0.3 px of
    /// noise on their end points and as many random segments per view as clutter:
    /// most true lines are found, from at least three views each, and almost
    /// nothing else.
    #[test]
    fn lines_of_a_synthetic_scene_are_found_among_clutter() {
        let mut rng = parallax_synthetic::rng(31);
        let views = 6;
        let s = parallax_synthetic::multi_view(&mut rng, views, 120, 0.0, 40.0);
        let truth: Vec<(Vector3<f64>, Vector3<f64>)> = (0..60)
            .map(|k| (s.points[2 * k], s.points[2 * k + 1]))
            .collect();
        let (w, h) = (s.camera.width as f64, s.camera.height as f64);
        let mut segments: Vec<Vec<LineSegment>> = vec![Vec::new(); views];
        for (k, seg) in segments.iter_mut().enumerate() {
            for j in 0..truth.len() {
                let noisy = |p: Vector2<f64>, rng: &mut parallax_synthetic::SceneRng| {
                    p + Vector2::new(
                        parallax_synthetic::gaussian(rng),
                        parallax_synthetic::gaussian(rng),
                    ) * 0.3
                };
                let (a, b) = (s.observations[2 * j][k], s.observations[2 * j + 1][k]);
                seg.push(LineSegment {
                    start: noisy(a, &mut rng),
                    end: noisy(b, &mut rng),
                    width: 1.0,
                    log_nfa: -10.0,
                });
            }
            for _ in 0..60 {
                let a = Vector2::new(rng.random_range(0.0..w), rng.random_range(0.0..h));
                let b = a + Vector2::new(
                    rng.random_range(-150.0..150.0),
                    rng.random_range(-150.0..150.0),
                );
                seg.push(LineSegment {
                    start: a,
                    end: b,
                    width: 1.0,
                    log_nfa: -10.0,
                });
            }
        }
        let line_views: Vec<LineView> = (0..views)
            .map(|k| LineView {
                camera: &s.camera,
                cam_from_world: &s.cam_from_world[k],
                segments: &segments[k],
            })
            .collect();
        let neighbours: Vec<Vec<usize>> = (0..views)
            .map(|i| (0..views).filter(|&j| j != i).collect())
            .collect();
        let lines = reconstruct_lines(&line_views, &neighbours, &LineMatchingOptions::default());
        // A line is rightly made when all its segments are one true segment's
        // images (clutter comes after the true segments in every view).
        let true_id = |l: &Line3D| {
            let j = l.observations[0].1;
            (j < truth.len() && l.observations.iter().all(|o| o.1 == j)).then_some(j)
        };
        let right: Vec<(&Line3D, usize)> = lines
            .iter()
            .filter_map(|l| Some((l, true_id(l)?)))
            .collect();
        let wrong = lines.len() - right.len();
        assert!(
            right.len() >= 55,
            "{} of {} true lines",
            right.len(),
            truth.len()
        );
        assert!(wrong <= 3, "{wrong} lines from clutter or mixed segments");
        // Their accuracy. At 0.3 px, f = 554 and a baseline of 6.8 at depth 10, a
        // line's depth is good to about 0.01; lines near an epipolar plane less.
        let mut offsets: Vec<f64> = right
            .iter()
            .map(|(l, j)| {
                let d = (l.end - l.start).normalize();
                let (a, b) = truth[*j];
                ((a - l.start).cross(&d).norm()).max((b - l.start).cross(&d).norm())
            })
            .collect();
        offsets.sort_by(f64::total_cmp);
        let median = offsets[offsets.len() / 2];
        let p90 = offsets[offsets.len() * 9 / 10];
        assert!(
            median < 0.02 && p90 < 0.08,
            "offsets: median {median}, 90 % {p90}"
        );
        for l in &lines {
            assert!(l.observations.len() >= 3);
            assert!(l.rms_px < 0.6, "{}", l.rms_px);
        }
        // The same lines on a second run.
        let again = reconstruct_lines(&line_views, &neighbours, &LineMatchingOptions::default());
        assert_eq!(again.len(), lines.len());
        assert!(again
            .iter()
            .zip(&lines)
            .all(|(a, b)| a.observations == b.observations));
    }
}
