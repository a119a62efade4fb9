//! Planar model building from a reconstruction (Fitzgibbon & Zisserman, "Automatic
//! 3D model acquisition and generation of new images from video sequences",
//! EUSIPCO 1998, §7). Planes are extracted from the 3D points by sequential RANSAC:
//! the best-supported plane is taken, cut down to its largest connected patch,
//! and its points (and its relief) are removed before the next search. Each patch
//! is shaped by the grid cells its points fill and textured from the photos that
//! see it best, warped onto the plane so that the projective distortion of each
//! view is removed, each photo only where it observed the plane's points.
//!
//! Pure geometry: the photos come in as pixel buffers, files are the caller's.

use nalgebra::{Matrix2, Vector2, Vector3};
use parallax_geometry::{Camera, Rigid3};
use parallax_robust::{ransac, PlaneEstimator, RansacOptions};
use parallax_solvers::linalg::tangent_basis;
use parallax_solvers::{fit_plane, Plane};
use rayon::prelude::*;
use std::collections::{HashMap, VecDeque};

/// Options of [`extract_planes`].
#[derive(Clone, Debug)]
pub struct PlaneExtractionOptions {
    /// Largest distance of a point from its plane, in the model's units (see
    /// [`default_plane_distance`]).
    pub distance: f64,
    /// Fewest points of a plane's patch (default: 2 % of the points, at least 30).
    pub min_points: usize,
    /// Most planes (default 16).
    pub max_planes: usize,
    /// Least ratio of the point density within a plane's slab to the density in
    /// the slabs beside it, up to four distances away (default 4): a plane must
    /// stand out of the points around it, not be a slice through a cloud.
    pub min_contrast: f64,
    /// Seed of the RANSAC searches (default 0).
    pub seed: u64,
    /// The scene's up direction (default none). Where given, the plane
    /// coordinates' `v` axis (and so a texture's columns) follows it on planes
    /// more than about 17° from horizontal, so that walls come out upright; else
    /// the axes follow the patch's extent.
    pub up: Option<Vector3<f64>>,
}

impl PlaneExtractionOptions {
    /// The defaults for `num_points` points and an inlier distance.
    pub fn new(distance: f64, num_points: usize) -> Self {
        Self {
            distance,
            min_points: (num_points / 50).max(30),
            max_planes: 16,
            min_contrast: 4.0,
            seed: 0,
            up: None,
        }
    }
}

/// The default inlier distance: 0.5 % of the median distance from a point to its
/// nearest camera centre, so that it scales with the scene and with its depth
/// resolution. `None` without points or cameras.
pub fn default_plane_distance(points: &[Vector3<f64>], centres: &[Vector3<f64>]) -> Option<f64> {
    if points.is_empty() || centres.is_empty() {
        return None;
    }
    let step = points.len().div_ceil(10_000);
    let mut d: Vec<f64> = points
        .iter()
        .step_by(step)
        .map(|p| {
            centres
                .iter()
                .map(|c| (p - c).norm())
                .fold(f64::INFINITY, f64::min)
        })
        .filter(|d| d.is_finite())
        .collect();
    if d.is_empty() {
        return None;
    }
    let mid = d.len() / 2;
    let (_, m, _) = d.select_nth_unstable_by(mid, f64::total_cmp);
    Some(0.005 * *m)
}

/// How far from its plane, in inlier distances, the points of a region's relief
/// lie: they join the region, not the search for the next plane.
const RELIEF: f64 = 3.0;

/// A plane of the model bounded by the outline of its points.
#[derive(Clone, Debug)]
pub struct PlanarRegion {
    /// The plane, its normal towards the cameras that see it.
    pub plane: Plane,
    /// Indices of the points of the patch and of its relief (within three inlier
    /// distances over its cells), sorted.
    pub points: Vec<usize>,
    /// The patch's centroid on the plane: the origin of its plane coordinates.
    pub origin: Vector3<f64>,
    /// In-plane unit axes `u` and `v` (`v` up where the options give an up
    /// direction, else `u` along the patch's longer extent), with `u x v =
    /// normal`.
    pub axes: [Vector3<f64>; 2],
    /// The convex outline in plane coordinates, counter-clockwise seen from the
    /// normal's side.
    pub outline: Vec<Vector2<f64>>,
    /// The region's shape: the cells of a grid over the plane (`cell_size` wide,
    /// cell `(i, j)` spanning `u` in `[i, i + 1) cell_size` and `v` likewise) that
    /// hold its points, with the gaps that most of their neighbours surround
    /// filled. Sorted. Unlike the convex outline it leaves out what the points do
    /// not cover: windows, the ground under an object, the sky over a roof.
    pub cells: Vec<(i32, i32)>,
    pub cell_size: f64,
    /// The cells' area.
    pub area: f64,
}

impl PlanarRegion {
    /// The point of the plane at plane coordinates `uv`.
    pub fn point_at(&self, uv: &Vector2<f64>) -> Vector3<f64> {
        self.origin + self.axes[0] * uv.x + self.axes[1] * uv.y
    }

    /// Plane coordinates of a point (projected onto the plane).
    pub fn coordinates(&self, p: &Vector3<f64>) -> Vector2<f64> {
        let d = p - self.origin;
        Vector2::new(d.dot(&self.axes[0]), d.dot(&self.axes[1]))
    }

    /// The outline's corners in the model frame.
    pub fn outline_3d(&self) -> Vec<Vector3<f64>> {
        self.outline.iter().map(|uv| self.point_at(uv)).collect()
    }

    /// The cells' bounding box `(min, max)` in plane coordinates.
    pub fn bounds(&self) -> (Vector2<f64>, Vector2<f64>) {
        let mut lo = Vector2::repeat(f64::INFINITY);
        let mut hi = Vector2::repeat(f64::NEG_INFINITY);
        for &(i, j) in &self.cells {
            let c = Vector2::new(i as f64, j as f64) * self.cell_size;
            lo = lo.inf(&c);
            hi = hi.sup(&(c + Vector2::repeat(self.cell_size)));
        }
        (lo, hi)
    }

    /// The grid cell of plane coordinates `uv`.
    pub fn cell_of(&self, uv: &Vector2<f64>) -> (i32, i32) {
        (
            (uv.x / self.cell_size).floor() as i32,
            (uv.y / self.cell_size).floor() as i32,
        )
    }

    /// Whether `uv` lies in the region's cells.
    pub fn contains(&self, uv: &Vector2<f64>) -> bool {
        self.cells.binary_search(&self.cell_of(uv)).is_ok()
    }

    /// Whether `cell` or one of the eight around it is one of the region's.
    pub fn near_cells(&self, cell: (i32, i32)) -> bool {
        (-1..=1).any(|di| {
            (-1..=1).any(|dj| {
                self.cells
                    .binary_search(&(cell.0 + di, cell.1 + dj))
                    .is_ok()
            })
        })
    }

    /// The cells as a triangle mesh: vertices in plane coordinates (the cell
    /// corners, shared), two triangles a cell, counter-clockwise seen from the
    /// normal's side.
    pub fn mesh(&self) -> (Vec<Vector2<f64>>, Vec<[u32; 3]>) {
        let mut index: HashMap<(i32, i32), u32> = HashMap::new();
        let mut vertices = Vec::new();
        let mut vertex = |c: (i32, i32)| {
            *index.entry(c).or_insert_with(|| {
                vertices.push(Vector2::new(c.0 as f64, c.1 as f64) * self.cell_size);
                (vertices.len() - 1) as u32
            })
        };
        let mut triangles = Vec::with_capacity(2 * self.cells.len());
        for &(i, j) in &self.cells {
            let a = vertex((i, j));
            let b = vertex((i + 1, j));
            let c = vertex((i + 1, j + 1));
            let d = vertex((i, j + 1));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
        (vertices, triangles)
    }
}

/// Why extraction stopped, with the planes found.
#[derive(Clone, Debug)]
pub struct PlaneExtraction {
    pub regions: Vec<PlanarRegion>,
    /// Candidate planes refused: their largest connected patch too small, a line
    /// rather than an area, or too little contrast with the points around it.
    pub refused: usize,
    pub stop_reason: &'static str,
}

/// Sequential RANSAC plane extraction (Fitzgibbon & Zisserman 1998 §7): the
/// plane with the most points within `distance`, refined by robust TLS, cut to
/// its largest connected patch; its points, and those of its relief (up to three
/// distances from it over its cells), are removed and the search repeats until
/// the best plane has fewer than `min_points` points, three planes in a row are
/// refused (their patches then leave the search), or `max_planes` are found. `centres` (the cameras) orient each normal towards the side most of
/// them are on. Deterministic for a seed.
pub fn extract_planes(
    points: &[Vector3<f64>],
    centres: &[Vector3<f64>],
    opt: &PlaneExtractionOptions,
) -> PlaneExtraction {
    let mut remaining: Vec<usize> = (0..points.len())
        .filter(|&i| points[i].iter().all(|v| v.is_finite()))
        .collect();
    let mut regions = Vec::new();
    let mut refused = 0;
    let mut consecutive_refusals = 0;
    let min_points = opt.min_points.max(3);
    let t = opt.distance;
    if !(t > 0.0 && t.is_finite()) {
        return PlaneExtraction {
            regions,
            refused,
            stop_reason: "the inlier distance is not positive",
        };
    }
    let stop_reason = loop {
        if regions.len() >= opt.max_planes {
            break "the most planes asked for were found";
        }
        if remaining.len() < min_points {
            break "fewer points left than a plane needs";
        }
        if consecutive_refusals >= 3 {
            break "three planes in a row were refused (no connected patch of enough points, or none standing out of the points around it)";
        }
        let pts: Vec<Vector3<f64>> = remaining.iter().map(|&i| points[i]).collect();
        let ropt = RansacOptions {
            threshold: t,
            confidence: 0.999,
            min_iterations: 200,
            max_iterations: 5000,
            seed: opt.seed.wrapping_add(regions.len() as u64 + refused as u64),
            min_useful_inliers: min_points,
            ..Default::default()
        };
        let Ok(found) = ransac(&PlaneEstimator::new(&pts), &ropt) else {
            break "no plane through the points left";
        };
        if found.num_inliers < min_points {
            break "the best plane left has fewer points than a plane needs";
        }
        let inliers: Vec<usize> = found.inlier_indices();
        let patch = largest_patch(&pts, &found.model, &inliers, t);
        let patch_pts: Vec<Vector3<f64>> = patch.iter().map(|&k| pts[k]).collect();
        let region = (patch.len() >= min_points)
            .then(|| fit_plane(&patch_pts))
            .flatten()
            .and_then(|plane| region_of(plane, &patch_pts, centres, t, opt.up.as_ref()))
            .filter(|r| contrast(&pts, r, t) >= opt.min_contrast);
        // A refused plane (its largest patch too small, a line rather than an
        // area, or a slice through a cloud) gives up its patch, so that the next
        // search (with another seed) looks elsewhere; its other points may still
        // belong to planes crossing it.
        let mut taken: std::collections::HashSet<usize> = patch.iter().copied().collect();
        match region {
            Some(mut r) => {
                // The plane's relief: points beyond the inlier distance but within
                // RELIEF distances of it, over its cells, are its too, so that
                // the next search does not find the same surface again.
                for (k, p) in pts.iter().enumerate() {
                    if !taken.contains(&k)
                        && r.plane.signed_distance(p).abs() <= RELIEF * t
                        && r.near_cells(r.cell_of(&r.coordinates(p)))
                    {
                        taken.insert(k);
                    }
                }
                let mut own: Vec<usize> = taken.iter().map(|&k| remaining[k]).collect();
                own.sort_unstable();
                r.points = own;
                regions.push(r);
                consecutive_refusals = 0;
            }
            None => {
                refused += 1;
                consecutive_refusals += 1;
            }
        }
        remaining = remaining
            .iter()
            .enumerate()
            .filter(|(k, _)| !taken.contains(k))
            .map(|(_, &i)| i)
            .collect();
    };
    PlaneExtraction {
        regions,
        refused,
        stop_reason,
    }
}

/// The plane frame, normal orientation and outline of a patch; `None` when the
/// patch is a line rather than an area.
fn region_of(
    plane: Plane,
    pts: &[Vector3<f64>],
    centres: &[Vector3<f64>],
    t: f64,
    up: Option<&Vector3<f64>>,
) -> Option<PlanarRegion> {
    let in_front = centres
        .iter()
        .filter(|c| plane.signed_distance(c) > 0.0)
        .count();
    let plane = if 2 * in_front < centres.len() {
        Plane {
            normal: -plane.normal,
            offset: -plane.offset,
            rms: plane.rms,
        }
    } else {
        plane
    };
    let n = plane.normal;
    let c = pts.iter().fold(Vector3::zeros(), |a, p| a + p) / pts.len() as f64;
    let origin = c - n * plane.signed_distance(&c);
    // Principal in-plane axes of the patch.
    let (e1, e2) = tangent_basis(&n);
    let uv: Vec<Vector2<f64>> = pts
        .iter()
        .map(|p| Vector2::new((p - origin).dot(&e1), (p - origin).dot(&e2)))
        .collect();
    let mut s = Matrix2::zeros();
    for q in &uv {
        s += q * q.transpose();
    }
    let eig = s.symmetric_eigen();
    let (big, small) = if eig.eigenvalues[0] >= eig.eigenvalues[1] {
        (0, 1)
    } else {
        (1, 0)
    };
    // A patch narrower than a twentieth of its length is an edge, not an area.
    let (narrow, long) = (eig.eigenvalues[small], eig.eigenvalues[big]);
    if narrow.is_nan() || narrow <= 0.0025 * long {
        return None;
    }
    let dir = eig.eigenvectors.column(big);
    let mut u = (e1 * dir[0] + e2 * dir[1]).normalize();
    let mut v = n.cross(&u);
    // Upright where the plane is not near horizontal: `v` along the scene's up.
    if let Some(up) = up {
        let along = up - n * n.dot(up);
        if along.norm() > 0.3 * up.norm() {
            v = along.normalize();
            u = v.cross(&n);
        }
    }
    let uv: Vec<Vector2<f64>> = pts
        .iter()
        .map(|p| Vector2::new((p - origin).dot(&u), (p - origin).dot(&v)))
        .collect();
    let outline = convex_hull(&uv);
    if outline.len() < 3 {
        return None;
    }
    let cell_size = grid_cell(&uv, t);
    let cells = filled_cells(&uv, cell_size);
    let area = cells.len() as f64 * cell_size * cell_size;
    Some(PlanarRegion {
        plane,
        points: Vec::new(),
        origin,
        axes: [u, v],
        outline,
        cells,
        cell_size,
        area,
    })
}

/// The occupied cells of a grid over 2D points, with each empty cell that at
/// least five of its eight neighbours surround filled (one pass). Sorted.
fn filled_cells(uv: &[Vector2<f64>], cell: f64) -> Vec<(i32, i32)> {
    let key = |p: &Vector2<f64>| ((p.x / cell).floor() as i32, (p.y / cell).floor() as i32);
    let occupied: std::collections::HashSet<(i32, i32)> = uv.iter().map(key).collect();
    let mut candidates: Vec<(i32, i32)> = occupied
        .iter()
        .flat_map(|&(i, j)| (-1..=1).flat_map(move |di| (-1..=1).map(move |dj| (i + di, j + dj))))
        .filter(|c| !occupied.contains(c))
        .collect();
    candidates.sort_unstable();
    candidates.dedup();
    let mut cells: Vec<(i32, i32)> = occupied.iter().copied().collect();
    for (i, j) in candidates {
        let around = (-1..=1)
            .flat_map(|di| (-1..=1).map(move |dj| (i + di, j + dj)))
            .filter(|c| occupied.contains(c))
            .count();
        if around >= 5 {
            cells.push((i, j));
        }
    }
    cells.sort_unstable();
    cells
}

/// The grid cell of a patch's connectivity and shape: three mean point spacings
/// (from the spread of the middle 90 % of the points along each axis), at least
/// two inlier distances.
fn grid_cell(uv: &[Vector2<f64>], t: f64) -> f64 {
    if uv.is_empty() {
        return 2.0 * t;
    }
    let spread = |k: usize| {
        let mut v: Vec<f64> = uv.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
        q(0.95) - q(0.05)
    };
    let area = spread(0) * spread(1) / 0.81;
    let spacing = (area / uv.len() as f64).sqrt();
    let cell = (3.0 * spacing).max(2.0 * t);
    if cell.is_finite() {
        cell
    } else {
        2.0 * t
    }
}

/// The density of points within `t` of the region's plane over that of the slabs
/// from `t` to `4 t` on either side, among the points over its cells' box.
fn contrast(pts: &[Vector3<f64>], r: &PlanarRegion, t: f64) -> f64 {
    let (lo, hi) = r.bounds();
    let (mut inside, mut beside) = (0usize, 0usize);
    for p in pts {
        let uv = r.coordinates(p);
        if uv.x < lo.x || uv.x > hi.x || uv.y < lo.y || uv.y > hi.y {
            continue;
        }
        let d = r.plane.signed_distance(p).abs();
        if d <= t {
            inside += 1;
        } else if d <= 4.0 * t {
            beside += 1;
        }
    }
    // Per unit thickness: the slab is 2t thick, the two beside it 6t together.
    let density_in = inside as f64 / (2.0 * t);
    let density_beside = beside.max(1) as f64 / (6.0 * t);
    density_in / density_beside
}

/// The largest 8-connected patch of `inliers` (indices into `pts`) on a grid over
/// the plane ([`grid_cell`] wide).
fn largest_patch(pts: &[Vector3<f64>], plane: &Plane, inliers: &[usize], t: f64) -> Vec<usize> {
    if inliers.is_empty() {
        return Vec::new();
    }
    let (e1, e2) = tangent_basis(&plane.normal);
    let uv: Vec<Vector2<f64>> = inliers
        .iter()
        .map(|&i| Vector2::new(pts[i].dot(&e1), pts[i].dot(&e2)))
        .collect();
    let cell = grid_cell(&uv, t);
    let key = |p: &Vector2<f64>| ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
    let mut cells: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (k, p) in uv.iter().enumerate() {
        cells.entry(key(p)).or_default().push(k);
    }
    // Components in a fixed order (cells sorted) so the result is deterministic.
    let mut keys: Vec<(i64, i64)> = cells.keys().copied().collect();
    keys.sort_unstable();
    let mut label: HashMap<(i64, i64), usize> = HashMap::new();
    let mut best: Vec<usize> = Vec::new();
    for &start in &keys {
        if label.contains_key(&start) {
            continue;
        }
        let id = label.len();
        let mut members = Vec::new();
        let mut queue = VecDeque::from([start]);
        label.insert(start, id);
        while let Some(c) = queue.pop_front() {
            members.extend(cells[&c].iter().map(|&k| inliers[k]));
            for dx in -1..=1 {
                for dy in -1..=1 {
                    let nb = (c.0 + dx, c.1 + dy);
                    if cells.contains_key(&nb) && !label.contains_key(&nb) {
                        label.insert(nb, id);
                        queue.push_back(nb);
                    }
                }
            }
        }
        if members.len() > best.len() {
            best = members;
        }
    }
    best.sort_unstable();
    best
}

/// The convex hull of 2D points, counter-clockwise, without collinear points
/// (Andrew's monotone chain).
pub fn convex_hull(points: &[Vector2<f64>]) -> Vec<Vector2<f64>> {
    let mut p: Vec<Vector2<f64>> = points
        .iter()
        .copied()
        .filter(|q| q.x.is_finite() && q.y.is_finite())
        .collect();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let cross = |o: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>| (a - o).perp(&(b - o));
    let mut hull: Vec<Vector2<f64>> = Vec::with_capacity(2 * p.len());
    // The lower chain left to right, then the upper one back, which may not pop
    // below the lower chain's last point.
    for q in &p {
        while hull.len() >= 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0 {
            hull.pop();
        }
        hull.push(*q);
    }
    let lower = hull.len() + 1;
    for q in p.iter().rev().skip(1) {
        while hull.len() >= lower && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], q) <= 0.0 {
            hull.pop();
        }
        hull.push(*q);
    }
    hull.pop();
    hull
}

/// The area of a simple polygon (positive when counter-clockwise).
pub fn polygon_area(poly: &[Vector2<f64>]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| poly[i].perp(&poly[(i + 1) % n]))
        .sum::<f64>()
        / 2.0
}

/// A registered view: its camera and pose.
#[derive(Clone, Copy, Debug)]
pub struct PlaneView<'a> {
    pub camera: &'a Camera,
    pub cam_from_world: &'a Rigid3,
}

/// A photo as an RGB pixel buffer, row-major, `width x height`.
#[derive(Clone, Copy, Debug)]
pub struct Photo<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [[u8; 3]],
}

impl Photo<'_> {
    /// Bilinear colour at pixel coordinates (COLMAP's convention: the top-left
    /// pixel's centre at (0.5, 0.5)); `None` outside the pixel centres' hull.
    pub fn sample(&self, x: f64, y: f64) -> Option<[f64; 3]> {
        let (fx, fy) = (x - 0.5, y - 0.5);
        if !(fx >= 0.0 && fy >= 0.0) {
            return None;
        }
        let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let (ax, ay) = (fx - x0 as f64, fy - y0 as f64);
        let px = |xx: usize, yy: usize| self.data[yy * self.width + xx];
        let (p00, p10, p01, p11) = (
            px(x0, y0),
            px(x0 + 1, y0),
            px(x0, y0 + 1),
            px(x0 + 1, y0 + 1),
        );
        Some(std::array::from_fn(|k| {
            let top = p00[k] as f64 * (1.0 - ax) + p10[k] as f64 * ax;
            let bottom = p01[k] as f64 * (1.0 - ax) + p11[k] as f64 * ax;
            top * (1.0 - ay) + bottom * ay
        }))
    }
}

/// Where a view sees a region: the share of the outline it covers, the share of
/// the region's points it observed, and its resolution on the plane.
#[derive(Clone, Copy, Debug)]
pub struct ViewOfRegion {
    pub view: usize,
    /// Share of sample points of the outline's interior that project into the
    /// photo, in front of the camera, from the normal's side.
    pub coverage: f64,
    /// Share of the region's points that the view observed (tracks): visibility,
    /// occlusions included.
    pub observed: f64,
    /// Photo pixels per model unit on the plane at the region's centroid, the
    /// square root of the area scale (foreshortening included).
    pub pixels_per_unit: f64,
}

/// Interior sample points of a region's outline (a grid over its box, kept where
/// inside), up to about `n x n`.
pub fn interior_samples(r: &PlanarRegion, n: usize) -> Vec<Vector2<f64>> {
    let (lo, hi) = r.bounds();
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let uv = Vector2::new(
                lo.x + (hi.x - lo.x) * (i as f64 + 0.5) / n as f64,
                lo.y + (hi.y - lo.y) * (j as f64 + 0.5) / n as f64,
            );
            if r.contains(&uv) {
                out.push(uv);
            }
        }
    }
    out
}

/// How each view sees a region. `observed[v]` is the number of the region's
/// points that view `v` observed.
pub fn views_of_region(
    r: &PlanarRegion,
    views: &[PlaneView],
    observed: &[usize],
) -> Vec<ViewOfRegion> {
    let samples = interior_samples(r, 24);
    views
        .iter()
        .enumerate()
        .map(|(k, v)| {
            let centre = v.cam_from_world.center();
            let front = r.plane.signed_distance(&centre) > 0.0;
            let inside = |x: &Vector3<f64>| {
                v.camera
                    .project(&v.cam_from_world.transform_point(x))
                    .is_some_and(|p| {
                        p.x >= 0.0
                            && p.y >= 0.0
                            && p.x <= v.camera.width as f64
                            && p.y <= v.camera.height as f64
                    })
            };
            let covered = if front {
                samples.iter().filter(|uv| inside(&r.point_at(uv))).count()
            } else {
                0
            };
            let coverage = covered as f64 / samples.len().max(1) as f64;
            let pixels_per_unit = resolution(r, v).unwrap_or(0.0);
            ViewOfRegion {
                view: k,
                coverage,
                observed: observed.get(k).copied().unwrap_or(0) as f64
                    / r.points.len().max(1) as f64,
                pixels_per_unit,
            }
        })
        .collect()
}

/// Photo pixels per unit at the region's centroid (square root of the area
/// scale of the plane-to-photo map).
fn resolution(r: &PlanarRegion, v: &PlaneView) -> Option<f64> {
    let scale = r.area.sqrt().max(1e-12) * 1e-3;
    let proj = |uv: Vector2<f64>| {
        v.camera
            .project(&v.cam_from_world.transform_point(&r.point_at(&uv)))
    };
    // The origin of the plane coordinates is the patch's centroid.
    let c = Vector2::zeros();
    let p0 = proj(c)?;
    let pu = proj(c + Vector2::new(scale, 0.0))?;
    let pv = proj(c + Vector2::new(0.0, scale))?;
    let det = (pu - p0).perp(&(pv - p0)).abs() / (scale * scale);
    det.is_finite().then(|| det.sqrt())
}

/// The views to texture a region from, best first. The first is, among the
/// views that cover at least 90 % as much of the outline as the best one, the
/// one with the most observed points times pixels per unit (the seed's "most
/// fronto-parallel" view, weighed by distance and by what the view saw); the
/// others follow by the same score and fill in what it does not see. At most
/// `max_views`; empty when no view sees any of the outline.
pub fn rank_texture_views(seen: &[ViewOfRegion], max_views: usize) -> Vec<ViewOfRegion> {
    let best_cover = seen.iter().map(|s| s.coverage).fold(0.0, f64::max);
    if best_cover <= 0.0 {
        return Vec::new();
    }
    let score = |s: &ViewOfRegion| s.observed * s.pixels_per_unit;
    let by_score = |a: &&ViewOfRegion, b: &&ViewOfRegion| {
        score(b).total_cmp(&score(a)).then(a.view.cmp(&b.view))
    };
    let mut candidates: Vec<&ViewOfRegion> = seen
        .iter()
        .filter(|s| s.coverage > 0.0 && s.pixels_per_unit > 0.0)
        .collect();
    candidates.sort_by(by_score);
    let Some(first) = candidates
        .iter()
        .find(|s| s.coverage >= 0.9 * best_cover)
        .copied()
    else {
        return Vec::new();
    };
    let mut out = vec![*first];
    out.extend(
        candidates
            .iter()
            .filter(|s| s.view != first.view)
            .take(max_views.saturating_sub(1))
            .map(|s| **s),
    );
    out
}

/// A region's texture: the photos resampled on a grid of the plane.
#[derive(Clone, Debug)]
pub struct PlaneTexture {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[u8; 3]>,
    /// Which source each texel came from (its index in the sources given to
    /// [`rectify_texture`]; `u16::MAX` where none saw it).
    pub source: Vec<u16>,
    /// Plane coordinates of the texture's left and right edges (`u`).
    pub u_range: [f64; 2],
    /// Plane coordinates of the texture's bottom and top edges (`v`; the first row
    /// is the top, at `v_range[1]`).
    pub v_range: [f64; 2],
}

impl PlaneTexture {
    /// Texture coordinates of a plane point in glTF's convention (`s` right, `t`
    /// down from the top row, both in [0, 1] over the texture).
    pub fn texcoord(&self, uv: &Vector2<f64>) -> [f64; 2] {
        [
            (uv.x - self.u_range[0]) / (self.u_range[1] - self.u_range[0]),
            (self.v_range[1] - uv.y) / (self.v_range[1] - self.v_range[0]),
        ]
    }

    /// Bilinear colour at a plane point, `None` outside the texture.
    pub fn sample(&self, uv: &Vector2<f64>) -> Option<[f64; 3]> {
        let [s, t] = self.texcoord(uv);
        Photo {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
        .sample(s * self.width as f64, t * self.height as f64)
    }

    /// The source of the texel nearest a plane point.
    pub fn source_at(&self, uv: &Vector2<f64>) -> Option<u16> {
        let [s, t] = self.texcoord(uv);
        let (x, y) = (s * self.width as f64, t * self.height as f64);
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        let (x, y) = (x as usize, y as usize);
        (x < self.width && y < self.height).then(|| self.source[y * self.width + x])
    }
}

/// Which views observed a region's points, on a grid half as wide as the
/// region's cells. A view textures (or is checked against) a texel only where
/// it observed points of the texel's cell (of the eight around it where the
/// cell has none; anywhere where no point is near at all): a view does not
/// paint onto the plane what hides the plane from it.
#[derive(Clone, Debug, Default)]
pub struct SourceVisibility {
    cell_size: f64,
    cells: HashMap<(i32, i32), u64>,
}

impl SourceVisibility {
    /// From each point of the region (`points[k]` in the model frame) and the
    /// views (indices below 64, the caller's numbering) that observed it.
    pub fn new(r: &PlanarRegion, points: &[Vector3<f64>], observers: &[Vec<usize>]) -> Self {
        let cell_size = r.cell_size / 2.0;
        let mut cells: HashMap<(i32, i32), u64> = HashMap::new();
        for (p, obs) in points.iter().zip(observers) {
            let mask = obs
                .iter()
                .filter(|&&k| k < 64)
                .fold(0u64, |m, &k| m | (1 << k));
            let uv = r.coordinates(p);
            let key = (
                (uv.x / cell_size).floor() as i32,
                (uv.y / cell_size).floor() as i32,
            );
            *cells.entry(key).or_default() |= mask;
        }
        Self { cell_size, cells }
    }

    /// Whether view `k` may texture or check the texel at plane coordinates `uv`.
    pub fn allows(&self, uv: &Vector2<f64>, k: usize) -> bool {
        let bit = if k < 64 { 1u64 << k } else { 0 };
        let cell = (
            (uv.x / self.cell_size).floor() as i32,
            (uv.y / self.cell_size).floor() as i32,
        );
        if let Some(m) = self.cells.get(&cell) {
            return m & bit != 0;
        }
        let (mut any, mut mask) = (false, 0u64);
        for di in -1..=1 {
            for dj in -1..=1 {
                if let Some(m) = self.cells.get(&(cell.0 + di, cell.1 + dj)) {
                    any = true;
                    mask |= m;
                }
            }
        }
        !any || mask & bit != 0
    }
}

/// Resamples the photos onto the region's plane at `pixels_per_unit`, at most
/// `max_side` texels a side (the resolution lowered to fit). Each texel comes
/// from the first source whose photo its ray lands in (so the first, the
/// best view, textures all it sees, and the others fill in the rest); texels no
/// source sees, and those more than a cell from the region's cells, get the mean
/// colour of the others. With `visibility` (numbered as `sources`), a source
/// textures only where it saw the plane's points, unless none of them did.
pub fn rectify_texture(
    r: &PlanarRegion,
    sources: &[(PlaneView, Photo)],
    visibility: Option<&SourceVisibility>,
    pixels_per_unit: f64,
    max_side: usize,
) -> Option<PlaneTexture> {
    let (lo, hi) = r.bounds();
    let extent = hi - lo;
    if !(extent.x > 0.0 && extent.y > 0.0 && pixels_per_unit > 0.0) || sources.is_empty() {
        return None;
    }
    let mut ppu = pixels_per_unit;
    let longest = extent.x.max(extent.y) * ppu;
    if longest > max_side as f64 {
        ppu *= max_side as f64 / longest;
    }
    let width = ((extent.x * ppu).ceil() as usize).clamp(2, max_side.max(2));
    let height = ((extent.y * ppu).ceil() as usize).clamp(2, max_side.max(2));
    let (du, dv) = (extent.x / width as f64, extent.y / height as f64);
    let texels: Vec<Option<([f64; 3], u16)>> = (0..height)
        .into_par_iter()
        .flat_map_iter(|row| {
            (0..width).map(move |col| {
                let uv = Vector2::new(
                    lo.x + (col as f64 + 0.5) * du,
                    hi.y - (row as f64 + 0.5) * dv,
                );
                // Texels the mesh does not show (beyond a cell's margin, for the
                // filtering at its edges) are left to the mean colour.
                if !r.near_cells(r.cell_of(&uv)) {
                    return None;
                }
                let x = r.point_at(&uv);
                // The first source that saw the plane here; where none did, the
                // first whose photo the texel lands in.
                let mut fallback = None;
                for (k, (view, photo)) in sources.iter().enumerate() {
                    let allowed = visibility.is_none_or(|v| v.allows(&uv, k));
                    if !allowed && fallback.is_some() {
                        continue;
                    }
                    let Some(colour) = view
                        .camera
                        .project(&view.cam_from_world.transform_point(&x))
                        .and_then(|p| photo.sample(p.x, p.y))
                    else {
                        continue;
                    };
                    if allowed {
                        return Some((colour, k as u16));
                    }
                    fallback = Some((colour, k as u16));
                }
                fallback
            })
        })
        .collect();
    let found: Vec<&[f64; 3]> = texels.iter().flatten().map(|(c, _)| c).collect();
    if found.is_empty() {
        return None;
    }
    let mean: [f64; 3] =
        std::array::from_fn(|k| found.iter().map(|c| c[k]).sum::<f64>() / found.len() as f64);
    let data = texels
        .iter()
        .map(|t| {
            let c = t.map_or(mean, |(c, _)| c);
            std::array::from_fn(|k| c[k].round().clamp(0.0, 255.0) as u8)
        })
        .collect();
    let source = texels
        .iter()
        .map(|t| t.map_or(u16::MAX, |(_, k)| k))
        .collect();
    Some(PlaneTexture {
        width,
        height,
        data,
        source,
        u_range: [lo.x, hi.x],
        v_range: [lo.y, hi.y],
    })
}

/// Normalised cross-correlation of the grey values of a region's texture and of
/// a photo of it: how well the textured plane predicts a view, from the others.
/// Both are compared box-filtered over cells two of the coarser one's pixels
/// wide (the photo's pixels on the plane or the texels), so that the finer one's
/// detail does not count against it, on a grid of at most 96 x 96 cells inside
/// the region that project into the photo and whose texels came from another
/// source than `exclude` (the photo's own index among the texture's sources, if
/// it is one), and, with `visibility` and the view's number in it, where the view
/// saw the plane. `None` with fewer than 50 such cells or a flat texture.
pub fn photo_consistency(
    r: &PlanarRegion,
    texture: &PlaneTexture,
    view: &PlaneView,
    photo: &Photo,
    exclude: Option<u16>,
    visibility: Option<(&SourceVisibility, usize)>,
) -> Option<f64> {
    const SUB: usize = 4;
    let grey = |c: [f64; 3]| 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
    let texels_per_unit = texture.width as f64 / (texture.u_range[1] - texture.u_range[0]);
    let ppu = resolution(r, view)?.min(texels_per_unit);
    let (lo, hi) = r.bounds();
    let extent = hi - lo;
    let step = (2.0 / ppu).max(extent.x.max(extent.y) / 96.0);
    if !(step > 0.0 && step.is_finite()) {
        return None;
    }
    let (nx, ny) = (
        (extent.x / step).floor() as usize,
        (extent.y / step).floor() as usize,
    );
    let cell = |i: usize, j: usize| -> Option<(f64, f64)> {
        let c = lo + Vector2::new((i as f64 + 0.5) * step, (j as f64 + 0.5) * step);
        if !r.contains(&c) {
            return None;
        }
        let src = texture.source_at(&c)?;
        if src == u16::MAX || Some(src) == exclude {
            return None;
        }
        if visibility.is_some_and(|(v, k)| !v.allows(&c, k)) {
            return None;
        }
        let (mut a, mut b) = (0.0, 0.0);
        for si in 0..SUB {
            for sj in 0..SUB {
                let uv = c + Vector2::new(
                    ((si as f64 + 0.5) / SUB as f64 - 0.5) * step,
                    ((sj as f64 + 0.5) / SUB as f64 - 0.5) * step,
                );
                a += grey(texture.sample(&uv)?);
                let x = view.cam_from_world.transform_point(&r.point_at(&uv));
                let p = view.camera.project(&x)?;
                b += grey(photo.sample(p.x, p.y)?);
            }
        }
        Some((a, b))
    };
    let pairs: Vec<(f64, f64)> = (0..nx)
        .flat_map(|i| (0..ny).map(move |j| (i, j)))
        .filter_map(|(i, j)| cell(i, j))
        .collect();
    if pairs.len() < 50 {
        return None;
    }
    let n = pairs.len() as f64;
    let (ma, mb) = (
        pairs.iter().map(|p| p.0).sum::<f64>() / n,
        pairs.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (a, b) in &pairs {
        sab += (a - ma) * (b - mb);
        saa += (a - ma) * (a - ma);
        sbb += (b - mb) * (b - mb);
    }
    let d = (saa * sbb).sqrt();
    (d > 0.0).then(|| sab / d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    fn on_plane(
        rng: &mut impl Rng,
        n: Vector3<f64>,
        d: f64,
        half: [f64; 2],
        centre: [f64; 2],
        count: usize,
        noise: f64,
    ) -> Vec<Vector3<f64>> {
        let (u, v) = tangent_basis(&n);
        (0..count)
            .map(|_| {
                n * (d + rng.random_range(-noise..noise))
                    + u * (centre[0] + rng.random_range(-half[0]..half[0]))
                    + v * (centre[1] + rng.random_range(-half[1]..half[1]))
            })
            .collect()
    }

    fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        a.dot(b).abs().clamp(0.0, 1.0).acos().to_degrees()
    }

    /// Three planes at right angles (a floor and two walls), with noise and 20 %
    /// scattered points: the three planes, their points and nothing else.
    #[test]
    fn the_planes_of_a_room_corner_are_found_and_nothing_more() {
        let mut rng = parallax_synthetic::rng(3);
        let floor = Vector3::new(0.0, -1.0, 0.0); // y = 2
        let wall1 = Vector3::new(0.0, 0.0, 1.0);
        let wall2 = Vector3::new(1.0, 0.0, 0.0);
        // The floor spans z in [0, 6] and x in [-6, 0], with a 2 x 2 hole in the
        // middle (an object standing on it).
        let in_hole = |p: &Vector3<f64>| (2.0..4.0).contains(&p.z) && (-4.0..-2.0).contains(&p.x);
        let mut pts: Vec<Vector3<f64>> =
            on_plane(&mut rng, floor, -2.0, [3.0, 3.0], [3.0, 3.0], 2250, 0.01)
                .into_iter()
                .filter(|p| !in_hole(p))
                .collect();
        let floor_points = pts.len();
        pts.extend(on_plane(
            &mut rng,
            wall1,
            0.0,
            [3.0, 1.0],
            [3.0, 1.0],
            1500,
            0.01,
        ));
        pts.extend(on_plane(
            &mut rng,
            wall2,
            0.0,
            [1.0, 3.0],
            [1.0, 3.0],
            1000,
            0.01,
        ));
        let planted = pts.len();
        for _ in 0..900 {
            pts.push(Vector3::new(
                rng.random_range(0.0..6.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(0.0..6.0),
            ));
        }
        let centres = [Vector3::new(5.0, 0.0, 5.0)];
        let opt = PlaneExtractionOptions::new(0.02, pts.len());
        let ex = extract_planes(&pts, &centres, &opt);
        assert_eq!(ex.regions.len(), 3, "{:?} {}", ex.stop_reason, ex.refused);
        let normals = [floor, wall1, wall2];
        let sizes = [floor_points, 1500, 1000];
        let starts = [0, floor_points, floor_points + 1500];
        for (k, r) in ex.regions.iter().enumerate() {
            // Largest first.
            assert!(
                angle_deg(&r.plane.normal, &normals[k]) < 0.5,
                "{k}: {:?}",
                r.plane
            );
            // Oriented towards the camera.
            assert!(r.plane.signed_distance(&centres[0]) > 0.0);
            let own = r
                .points
                .iter()
                .filter(|&&i| i >= starts[k] && i < starts[k] + sizes[k])
                .count();
            assert!(own as f64 > 0.97 * sizes[k] as f64, "{k}: {own}");
            // Points of the other planes and scattered ones, within the slab only.
            assert!(r.points.len() < sizes[k] + 80, "{k}: {}", r.points.len());
            assert!(r.plane.rms < 0.01, "{}", r.plane.rms);
        }
        // The floor's convex outline spans its 6 x 6 square; its cells leave the
        // hole out and overshoot the edges by up to half a cell.
        let fl = &ex.regions[0];
        assert!(
            (polygon_area(&fl.outline) - 36.0).abs() < 1.5,
            "{}",
            polygon_area(&fl.outline)
        );
        let hole_centre = fl.coordinates(&Vector3::new(-3.0, 2.0, 3.0));
        assert!(!fl.contains(&hole_centre));
        assert!(fl.contains(&fl.coordinates(&Vector3::new(-1.0, 2.0, 1.0))));
        let overshoot = 24.0 * fl.cell_size / 2.0 + 8.0 * fl.cell_size / 2.0;
        assert!(
            fl.area > 36.0 - 4.0 - 1.0 && fl.area < 32.0 + overshoot + 1.0,
            "{}",
            fl.area
        );
        // Its mesh covers its cells, two triangles a cell.
        let (vertices, triangles) = fl.mesh();
        assert_eq!(triangles.len(), 2 * fl.cells.len());
        let mesh_area: f64 = triangles
            .iter()
            .map(|t| {
                (vertices[t[1] as usize] - vertices[t[0] as usize])
                    .perp(&(vertices[t[2] as usize] - vertices[t[0] as usize]))
                    / 2.0
            })
            .sum();
        assert!((mesh_area - fl.area).abs() < 1e-9, "{mesh_area}");
        // With the scene's up given (-y, COLMAP's world), the walls' v axis is
        // up and the floor keeps its principal axes; the planes are the same.
        let upright = extract_planes(
            &pts,
            &centres,
            &PlaneExtractionOptions {
                up: Some(Vector3::new(0.0, -1.0, 0.0)),
                ..opt.clone()
            },
        );
        assert_eq!(upright.regions.len(), 3);
        for (k, r) in upright.regions.iter().enumerate() {
            assert_eq!(r.points, ex.regions[k].points);
            let (u, v) = (r.axes[0], r.axes[1]);
            assert!((u.cross(&v) - r.plane.normal).norm() < 1e-12);
            if k > 0 {
                assert!((v - Vector3::new(0.0, -1.0, 0.0)).norm() < 0.02, "{v:?}");
            } else {
                assert_eq!(r.axes, ex.regions[0].axes);
            }
        }
        // Nothing is taken from the scattered points alone.
        let scattered = ex
            .regions
            .iter()
            .flat_map(|r| &r.points)
            .filter(|&&i| i >= planted)
            .count();
        assert!(scattered < 20, "{scattered}");
    }

    /// Points scattered in a box hold no plane, though every slab of them holds
    /// more than `min_points`.
    #[test]
    fn a_cloud_holds_no_plane() {
        let mut rng = parallax_synthetic::rng(8);
        let pts: Vec<Vector3<f64>> = (0..4000)
            .map(|_| {
                Vector3::new(
                    rng.random_range(0.0..1.0),
                    rng.random_range(0.0..1.0),
                    rng.random_range(0.0..1.0),
                )
            })
            .collect();
        let opt = PlaneExtractionOptions::new(0.02, pts.len());
        let ex = extract_planes(&pts, &[Vector3::new(0.5, 0.5, -3.0)], &opt);
        assert!(ex.regions.is_empty(), "{:?}", ex.regions.len());
        assert!(ex.refused >= 1, "{}", ex.stop_reason);
    }

    /// Two patches of one plane far apart are two regions, each with its own
    /// outline: a plane is cut to its connected patch.
    #[test]
    fn coplanar_patches_apart_are_separate_regions() {
        let mut rng = parallax_synthetic::rng(11);
        let n = Vector3::new(0.0, 0.0, -1.0);
        let mut pts = on_plane(&mut rng, n, -4.0, [1.0, 1.0], [0.0, 0.0], 800, 0.005);
        pts.extend(on_plane(
            &mut rng,
            n,
            -4.0,
            [1.0, 1.0],
            [6.0, 0.0],
            600,
            0.005,
        ));
        let opt = PlaneExtractionOptions::new(0.02, pts.len());
        let ex = extract_planes(&pts, &[Vector3::zeros()], &opt);
        assert_eq!(ex.regions.len(), 2, "{}", ex.stop_reason);
        assert_eq!(ex.regions[0].points.len(), 800);
        assert_eq!(ex.regions[1].points.len(), 600);
        assert!(ex.regions[0].points.iter().all(|&i| i < 800));
        for r in &ex.regions {
            let overshoot = 8.0 * r.cell_size / 2.0;
            assert!(r.area > 3.8 && r.area < 4.0 + overshoot + 0.2, "{}", r.area);
        }
        // The same result on every run.
        let again = extract_planes(&pts, &[Vector3::zeros()], &opt);
        assert_eq!(again.regions[1].points, ex.regions[1].points);
    }

    /// A facade with relief (a raised band 2.3 distances out) and a recess a
    /// step back beside it: the facade once, its band with it, the recess apart.
    #[test]
    fn a_plane_with_relief_is_found_once() {
        let mut rng = parallax_synthetic::rng(12);
        let n = Vector3::new(0.0, 0.0, -1.0);
        let mut pts = on_plane(&mut rng, n, -4.0, [2.0, 2.0], [0.0, 0.0], 1500, 0.01);
        let band = on_plane(&mut rng, n, -4.046, [2.0, 0.3], [0.0, 0.0], 400, 0.003);
        pts.extend(band);
        let recess = on_plane(&mut rng, n, -4.4, [1.0, 1.0], [3.5, 0.0], 500, 0.01);
        pts.extend(recess);
        let opt = PlaneExtractionOptions::new(0.02, pts.len());
        let ex = extract_planes(&pts, &[Vector3::zeros()], &opt);
        assert_eq!(ex.regions.len(), 2, "{}", ex.stop_reason);
        let facade = &ex.regions[0];
        assert!(facade.points.iter().filter(|&&i| i < 1900).count() > 1880);
        assert!(facade.points.iter().all(|&i| i < 1900));
        assert!(
            (facade.plane.offset.abs() - 4.0).abs() < 0.01,
            "{:?}",
            facade.plane
        );
        let step = &ex.regions[1];
        assert!(step.points.iter().all(|&i| i >= 1900));
        assert!(
            (step.plane.offset.abs() - 4.4).abs() < 0.01,
            "{:?}",
            step.plane
        );
    }

    #[test]
    fn convex_hull_and_area() {
        let sq = [
            Vector2::new(0.0, 0.0),
            Vector2::new(2.0, 0.0),
            Vector2::new(1.0, 1.0),
            Vector2::new(2.0, 2.0),
            Vector2::new(0.0, 2.0),
            Vector2::new(1.0, 0.0),
        ];
        let h = convex_hull(&sq);
        assert_eq!(h.len(), 4, "{h:?}");
        assert!((polygon_area(&h) - 4.0).abs() < 1e-12);
        assert!(convex_hull(&sq[..2]).len() == 2);
    }

    /// A textured plane photographed obliquely: the rectified texture is the
    /// plane's own pattern, and it predicts a second photo of it.
    #[test]
    fn a_photographed_plane_is_rectified_to_its_texture() {
        // The plane z = 5 with a smooth pattern of (x, y).
        let pattern = |x: f64, y: f64| {
            128.0 + 60.0 * (3.0 * x).sin() * (2.0 * y).cos() + 30.0 * (5.0 * y).sin()
        };
        let mut cam = Camera::pinhole(500.0, 500.0, 320.0, 240.0);
        (cam.width, cam.height) = (640, 480);
        let look = |c: Vector3<f64>| {
            let target = Vector3::new(0.0, 0.0, 5.0);
            let z = (target - c).normalize();
            let x = Vector3::new(0.0, 1.0, 0.0).cross(&z).normalize();
            let y = z.cross(&x);
            let r = nalgebra::Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
            Rigid3::from_rt(&r, &(-(r * c)))
        };
        let render = |pose: &Rigid3| {
            let inv = pose.inverse();
            let mut data = vec![[0u8; 3]; 640 * 480];
            for yy in 0..480 {
                for xx in 0..640 {
                    let b = cam
                        .unproject_bearing(&Vector2::new(xx as f64 + 0.5, yy as f64 + 0.5))
                        .unwrap();
                    let d = inv.rotation * b;
                    let o = inv.translation;
                    let t = (5.0 - o.z) / d.z;
                    let p = o + d * t;
                    let g = pattern(p.x, p.y).round() as u8;
                    data[yy * 640 + xx] = [g, g, g];
                }
            }
            data
        };
        let poses = [
            look(Vector3::new(-2.0, 0.5, 0.0)),
            look(Vector3::new(2.5, -0.5, 0.5)),
        ];
        let photos: Vec<Vec<[u8; 3]>> = poses.iter().map(render).collect();
        let mut rng = parallax_synthetic::rng(1);
        let pts = on_plane(
            &mut rng,
            Vector3::new(0.0, 0.0, -1.0),
            -5.0,
            [1.5, 1.0],
            [0.0, 0.0],
            500,
            1e-9,
        );
        let centres: Vec<Vector3<f64>> = poses.iter().map(|p| p.center()).collect();
        let ex = extract_planes(&pts, &centres, &PlaneExtractionOptions::new(0.01, 500));
        assert_eq!(ex.regions.len(), 1);
        let r = &ex.regions[0];
        let views: Vec<PlaneView> = poses
            .iter()
            .map(|p| PlaneView {
                camera: &cam,
                cam_from_world: p,
            })
            .collect();
        let seen = views_of_region(r, &views, &[500, 250]);
        assert!(seen.iter().all(|s| s.coverage > 0.99), "{seen:?}");
        let ranked = rank_texture_views(&seen, 4);
        assert_eq!(ranked.len(), 2);
        let choice = ranked[0];
        assert_eq!(choice.view, 0);
        let photo = |k: usize| Photo {
            width: 640,
            height: 480,
            data: &photos[k],
        };
        let tex = rectify_texture(
            r,
            &[(views[0], photo(0))],
            None,
            choice.pixels_per_unit,
            4096,
        )
        .unwrap();
        // About as many texels a unit as the photo's pixels there.
        let ppu = tex.width as f64 / (tex.u_range[1] - tex.u_range[0]);
        assert!((ppu / choice.pixels_per_unit - 1.0).abs() < 0.05, "{ppu}");
        // Texels against the pattern at their plane points.
        let mut worst: f64 = 0.0;
        for uv in interior_samples(r, 20) {
            let c = tex.sample(&uv).unwrap();
            let p = r.point_at(&uv);
            worst = worst.max((c[0] - pattern(p.x, p.y)).abs());
        }
        assert!(worst < 2.0, "{worst}");
        let ncc = photo_consistency(r, &tex, &views[1], &photo(1), None, None).unwrap();
        assert!(ncc > 0.995, "{ncc}");
        // Against its own source it is not measured.
        assert!(photo_consistency(r, &tex, &views[0], &photo(0), Some(0), None).is_none());
        // A capped texture keeps the region and lowers the resolution.
        let small =
            rectify_texture(r, &[(views[0], photo(0))], None, choice.pixels_per_unit, 64).unwrap();
        assert!(small.width.max(small.height) <= 64);
        // A view that sees only part of the plane is filled in by the next: the
        // first photo cropped to its left half.
        let half: Vec<[u8; 3]> = photos[0]
            .iter()
            .enumerate()
            .map(|(i, c)| if i % 640 < 320 { *c } else { [0, 0, 0] })
            .collect();
        let left = Photo {
            width: 320,
            height: 480,
            data: &half
                .chunks(640)
                .flat_map(|row| row[..320].to_vec())
                .collect::<Vec<_>>(),
        };
        let mosaic = rectify_texture(
            r,
            &[(views[0], left), (views[1], photo(1))],
            None,
            choice.pixels_per_unit,
            4096,
        )
        .unwrap();
        let from = |k: u16| mosaic.source.iter().filter(|&&s| s == k).count();
        assert!(from(0) > 0 && from(1) > 0, "{} {}", from(0), from(1));
        let mut worst: f64 = 0.0;
        for uv in interior_samples(r, 20) {
            let c = mosaic.sample(&uv).unwrap();
            let p = r.point_at(&uv);
            worst = worst.max((c[0] - pattern(p.x, p.y)).abs());
        }
        assert!(worst < 3.0, "{worst}");
        // The mosaic predicts the first view from the texels of the second.
        let ncc = photo_consistency(r, &mosaic, &views[0], &photo(0), Some(0), None).unwrap();
        assert!(ncc > 0.99, "{ncc}");
        // Seen from behind the plane, a view covers none of it.
        let behind = Rigid3::from_rt(
            &nalgebra::Matrix3::identity(),
            &Vector3::new(0.0, 0.0, -10.0),
        );
        let seen = views_of_region(
            r,
            &[PlaneView {
                camera: &cam,
                cam_from_world: &behind,
            }],
            &[0],
        );
        assert_eq!(seen[0].coverage, 0.0);
    }
}
