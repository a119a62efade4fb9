//! Chessboard calibration targets: the inner corners of a board of `cols x rows`
//! corners, found and ordered in a photo.
//!
//! Corners are the saddle points of the blurred intensity (negative Hessian
//! determinant, Lucchese & Mitra 2002; the X-junction detectors of Chen & Zhang 2005
//! and Geiger et al. 2012 use the same cue), refined to sub-pixel by the gradient
//! orthogonality of OpenCV's `cornerSubPix` (Förstner & Gülch 1987), given the two
//! edge directions that cross at each, and joined into a grid by growing from a
//! seed along those directions, each step predicted from the corners already found
//! (Geiger et al., "Automatic camera and range sensor calibration using a single
//! shot", ICRA 2012). The board is the one full `cols x rows` window of the grid,
//! and its squares must alternate dark and light. A blurred photo is tried again at
//! twice and four times the blur. Positions are in Parallax's pixel convention (the
//! top-left pixel's centre at (0.5, 0.5)).

use crate::GrayImage;
use nalgebra::{Matrix2, Vector2};

/// Detection settings. The defaults were measured on squares of 13 px and more, on
/// photos up to 3000 px wide and blurred by up to 3.5 px.
#[derive(Clone, Debug)]
pub struct ChessboardOptions {
    /// Gaussian blur before the saddle response, in pixels; 0 for
    /// `max(1.5, long side / 500)`, and then twice and four times that where the
    /// board is not found (blurred photos).
    pub blur_sigma: f32,
    /// Strongest saddle candidates kept.
    pub max_candidates: usize,
    /// Seeds tried for the grid, strongest first.
    pub max_seeds: usize,
}

impl Default for ChessboardOptions {
    fn default() -> Self {
        Self {
            blur_sigma: 0.0,
            max_candidates: 1500,
            max_seeds: 40,
        }
    }
}

/// Why no board was found.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ChessboardError {
    #[error("the board needs at least 2x2 inner corners, got {0}x{1}")]
    BoardTooSmall(usize, usize),
    #[error("no chessboard corners found (no saddle points in the image)")]
    NoCorners,
    #[error("no {cols}x{rows} grid of corners found ({candidates} corner candidates; the largest grid grown had {largest} corners over {largest_cols}x{largest_rows}): is the whole board in view, and its size right?")]
    NoGrid {
        cols: usize,
        rows: usize,
        candidates: usize,
        largest: usize,
        largest_cols: usize,
        largest_rows: usize,
    },
}

/// A saddle candidate: position (array coordinates, pixel centres at integers),
/// response, and the two edge directions crossing there (unit vectors).
#[derive(Clone, Copy, Debug)]
struct Candidate {
    p: Vector2<f64>,
    response: f32,
    edges: [Vector2<f64>; 2],
}

/// The `cols x rows` inner corners of a chessboard in `image`, row by row (`cols`
/// per row). The order is one of the board's symmetries, never a mirror image: the
/// first row's direction turned by +90° (towards +y in the image) points along the
/// columns, as the board's x and y axes do seen from its front.
pub fn find_chessboard(
    image: &GrayImage,
    cols: usize,
    rows: usize,
    opt: &ChessboardOptions,
) -> Result<Vec<Vector2<f64>>, ChessboardError> {
    if cols < 2 || rows < 2 {
        return Err(ChessboardError::BoardTooSmall(cols, rows));
    }
    let sigma = if opt.blur_sigma > 0.0 {
        opt.blur_sigma
    } else {
        (image.width.max(image.height) as f32 / 500.0).max(1.5)
    };
    // A photo blurred by defocus or motion has its corners at a coarser scale: the
    // detection is tried again at twice and four times the blur.
    let mut first_error = None;
    for scale in [1.0, 2.0, 4.0] {
        match detect_at(image, cols, rows, sigma * scale, opt) {
            Ok(corners) => return Ok(corners),
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
        if opt.blur_sigma > 0.0 {
            break;
        }
    }
    Err(first_error.expect("tried at least once"))
}

/// [`find_chessboard`] at one blur.
fn detect_at(
    image: &GrayImage,
    cols: usize,
    rows: usize,
    sigma: f32,
    opt: &ChessboardOptions,
) -> Result<Vec<Vector2<f64>>, ChessboardError> {
    let blurred = image.gaussian_blur(sigma);
    let cands = saddle_candidates(&blurred, sigma, opt.max_candidates);
    if cands.is_empty() {
        return Err(ChessboardError::NoCorners);
    }
    let refined: Vec<Candidate> = cands
        .into_iter()
        .filter_map(|(p, response)| {
            let ring = (2.5 * sigma).max(4.0) as f64;
            if !is_x_junction(&blurred, p, ring) {
                return None;
            }
            let q = refine_corner(image, p, (2.5 * sigma).max(3.0) as i32)?;
            if !is_x_junction(&blurred, q, ring) {
                return None;
            }
            let edges = edge_directions(&blurred, q, (3.0 * sigma).max(4.0))?;
            Some(Candidate {
                p: q,
                response,
                edges,
            })
        })
        .collect();
    // Strongest first, as `dedupe` leaves them: the seeds are tried in that order.
    let refined = dedupe(refined, sigma as f64);
    let mut largest = (0, 0, 0);
    for seed in 0..refined.len().min(opt.max_seeds) {
        let Some(cells) = grow_grid(&refined, seed) else {
            continue;
        };
        if cells.len() > largest.0 {
            let span = |f: fn(&(i32, i32)) -> i32| {
                let v: Vec<i32> = cells.keys().map(f).collect();
                (v.iter().max().unwrap() - v.iter().min().unwrap() + 1) as usize
            };
            largest = (cells.len(), span(|k| k.0), span(|k| k.1));
        }
        let Some(grid) = board_window(&cells, cols, rows) else {
            continue;
        };
        if !grid.alternates(&blurred, &refined) {
            continue;
        }
        let corners = grid.ordered(&refined, cols, rows);
        return Ok(refine_with_spacing(image, corners, cols, rows));
    }
    Err(ChessboardError::NoGrid {
        cols,
        rows,
        candidates: refined.len(),
        largest: largest.0,
        largest_cols: largest.1,
        largest_rows: largest.2,
    })
}

/// Local maxima of the saddle response `-(Ixx Iyy - Ixy^2)` whose Laplacian is small
/// against it (an X-junction is symmetric; a blob or an edge's end is not), the
/// `max_count` strongest above a hundredth of the strongest.
fn saddle_candidates(img: &GrayImage, sigma: f32, max_count: usize) -> Vec<(Vector2<f64>, f32)> {
    let (w, h) = (img.width, img.height);
    let mut resp = vec![0.0f32; w * h];
    let border = (2.0 * sigma).ceil() as usize + 2;
    if w <= 2 * border || h <= 2 * border {
        return Vec::new();
    }
    for y in border..h - border {
        for x in border..w - border {
            let c = img.at(x, y);
            let ixx = img.at(x + 1, y) - 2.0 * c + img.at(x - 1, y);
            let iyy = img.at(x, y + 1) - 2.0 * c + img.at(x, y - 1);
            let ixy = 0.25
                * (img.at(x + 1, y + 1) - img.at(x - 1, y + 1) - img.at(x + 1, y - 1)
                    + img.at(x - 1, y - 1));
            let s = ixy * ixy - ixx * iyy;
            if s > 0.0 && (ixx + iyy).abs() < 1.5 * s.sqrt() {
                resp[y * w + x] = s;
            }
        }
    }
    let max = resp.iter().copied().fold(0.0f32, f32::max);
    if max <= 0.0 {
        return Vec::new();
    }
    let r = (1.5 * sigma).ceil() as isize;
    let mut out = Vec::new();
    for y in border..h - border {
        for x in border..w - border {
            let v = resp[y * w + x];
            if v < 0.01 * max {
                continue;
            }
            let mut is_max = true;
            'n: for dy in -r..=r {
                for dx in -r..=r {
                    let (xx, yy) = (x as isize + dx, y as isize + dy);
                    if xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                        continue;
                    }
                    let u = resp[yy as usize * w + xx as usize];
                    // Ties go to the first in raster order.
                    if u > v || (u == v && (dy < 0 || (dy == 0 && dx < 0))) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                out.push((Vector2::new(x as f64, y as f64), v));
            }
        }
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out.truncate(max_count);
    out
}

/// Sub-pixel corner: the point `q` that every gradient in the window is orthogonal
/// to `p - q` from (Förstner & Gülch 1987; OpenCV's `cornerSubPix`), Gaussian
/// weighted; `None` where it leaves the window or the image.
fn refine_corner(img: &GrayImage, start: Vector2<f64>, half: i32) -> Option<Vector2<f64>> {
    let (w, h) = (img.width as i64, img.height as i64);
    // Gaussian weights of sigma half/sqrt(2), as cornerSubPix weighs its window:
    // measured on rendered boards blurred by 3.5 px, a narrower sigma of half/2
    // leaves the corners 0.116 px RMS from the truth against 0.089.
    let s2 = 0.5 * (half as f64).powi(2);
    let side = (2 * half + 1) as usize;
    let weights: Vec<f64> = (-half..=half)
        .flat_map(|dy| (-half..=half).map(move |dx| (dx, dy)))
        .map(|(dx, dy)| {
            // The centre pixels carry no direction (OpenCV leaves a zero zone).
            if dx.abs() <= 1 && dy.abs() <= 1 {
                0.0
            } else {
                (-((dx * dx + dy * dy) as f64) / (2.0 * s2)).exp()
            }
        })
        .collect();
    let at = |x: i64, y: i64| img.data[y as usize * img.width + x as usize] as f64;
    let mut q = start;
    for _ in 0..20 {
        // Every window point lies the same fraction past a pixel: its bilinear
        // weights are shared, and the central-difference gradient of the bilinear
        // image is the bilinear blend of the pixels' central differences.
        let (bx, by) = (q.x.floor() as i64, q.y.floor() as i64);
        let (fx, fy) = (q.x - bx as f64, q.y - by as f64);
        let hh = half as i64;
        if bx - hh - 2 < 0 || by - hh - 2 < 0 || bx + hh + 3 >= w || by + hh + 3 >= h {
            return None;
        }
        let bw = [
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        ];
        let gxi = |x: i64, y: i64| 0.5 * (at(x + 1, y) - at(x - 1, y));
        let gyi = |x: i64, y: i64| 0.5 * (at(x, y + 1) - at(x, y - 1));
        let mut a = Matrix2::<f64>::zeros();
        let mut b = Vector2::<f64>::zeros();
        for (k, &wgt) in weights.iter().enumerate() {
            if wgt == 0.0 {
                continue;
            }
            let (dx, dy) = ((k % side) as i64 - hh, (k / side) as i64 - hh);
            let (x, y) = (bx + dx, by + dy);
            let gx = bw[0] * gxi(x, y)
                + bw[1] * gxi(x + 1, y)
                + bw[2] * gxi(x, y + 1)
                + bw[3] * gxi(x + 1, y + 1);
            let gy = bw[0] * gyi(x, y)
                + bw[1] * gyi(x + 1, y)
                + bw[2] * gyi(x, y + 1)
                + bw[3] * gyi(x + 1, y + 1);
            let p = q + Vector2::new(dx as f64, dy as f64);
            let (gxx, gxy, gyy) = (gx * gx * wgt, gx * gy * wgt, gy * gy * wgt);
            a[(0, 0)] += gxx;
            a[(0, 1)] += gxy;
            a[(1, 1)] += gyy;
            b.x += gxx * p.x + gxy * p.y;
            b.y += gxy * p.x + gyy * p.y;
        }
        a[(1, 0)] = a[(0, 1)];
        let next = a.try_inverse()? * b;
        let step = (next - q).norm();
        q = next;
        if (q - start).norm() > half as f64 {
            return None;
        }
        if step < 1e-3 {
            break;
        }
    }
    Some(q)
}

/// The corners refined again with a window as large as the board allows: a third
/// of the distance to the nearest neighbouring corner, at most 10 px (the detection
/// window suits the blur, not the squares).
fn refine_with_spacing(
    img: &GrayImage,
    corners: Vec<Vector2<f64>>,
    cols: usize,
    rows: usize,
) -> Vec<Vector2<f64>> {
    let at = |i: usize, j: usize| corners[j * cols + i];
    (0..rows)
        .flat_map(|j| (0..cols).map(move |i| (i, j)))
        .map(|(i, j)| {
            let p = at(i, j);
            let mut d = f64::MAX;
            for (di, dj) in [(1i64, 0i64), (-1, 0), (0, 1), (0, -1)] {
                let (a, b) = (i as i64 + di, j as i64 + dj);
                if a >= 0 && b >= 0 && (a as usize) < cols && (b as usize) < rows {
                    d = d.min((at(a as usize, b as usize) - p).norm());
                }
            }
            let half = (d / 3.0).clamp(3.0, 10.0) as i32;
            // Array coordinates for the refinement, and back.
            let shift = Vector2::new(0.5, 0.5);
            match refine_corner(img, p - shift, half) {
                Some(q) if (q - (p - shift)).norm() < 0.5 * half as f64 => q + shift,
                _ => p,
            }
        })
        .collect()
}

/// An X-junction, as a chessboard's inner corners are: on a circle around it the
/// intensity falls into four sectors, dark and light alternately, each dark one
/// opposite a dark one (an L-junction at the board's edge has two sectors).
fn is_x_junction(img: &GrayImage, c: Vector2<f64>, radius: f64) -> bool {
    const N: usize = 32;
    let v: Vec<f32> = (0..N)
        .map(|k| {
            let a = k as f64 / N as f64 * std::f64::consts::TAU;
            img.sample(
                (c.x + radius * a.cos()) as f32,
                (c.y + radius * a.sin()) as f32,
            )
        })
        .collect();
    let (lo, hi) = v
        .iter()
        .fold((f32::MAX, f32::MIN), |(l, h), &x| (l.min(x), h.max(x)));
    if hi - lo < 0.05 {
        return false;
    }
    let mid = 0.5 * (lo + hi);
    let dark: Vec<bool> = v.iter().map(|&x| x < mid).collect();
    let changes = (0..N).filter(|&k| dark[k] != dark[(k + 1) % N]).count();
    let opposite = (0..N).filter(|&k| dark[k] == dark[(k + N / 2) % N]).count();
    changes == 4 && opposite >= N * 3 / 4
}

/// The two edge directions crossing at a corner: the two modes of the gradient
/// orientations (mod 180°) on a ring around it, weighted by gradient magnitude,
/// each mode's edge perpendicular to its gradients. `None` when the modes are not
/// at least 20° apart.
fn edge_directions(img: &GrayImage, c: Vector2<f64>, radius: f32) -> Option<[Vector2<f64>; 2]> {
    const BINS: usize = 36;
    let mut hist = [0.0f64; BINS];
    let r = radius.ceil() as i32;
    for dy in -r..=r {
        for dx in -r..=r {
            let d2 = (dx * dx + dy * dy) as f32;
            if d2 > radius * radius || d2 < 0.25 * radius * radius {
                continue;
            }
            let (x, y) = (c.x as f32 + dx as f32, c.y as f32 + dy as f32);
            let gx = 0.5 * (img.sample(x + 1.0, y) - img.sample(x - 1.0, y)) as f64;
            let gy = 0.5 * (img.sample(x, y + 1.0) - img.sample(x, y - 1.0)) as f64;
            let m = gx.hypot(gy);
            if m == 0.0 {
                continue;
            }
            let a = gy.atan2(gx).rem_euclid(std::f64::consts::PI);
            let k = ((a / std::f64::consts::PI * BINS as f64) as usize).min(BINS - 1);
            hist[k] += m;
        }
    }
    // Smooth circularly, then take the two strongest separated peaks.
    let smooth: Vec<f64> = (0..BINS)
        .map(|k| 0.25 * hist[(k + BINS - 1) % BINS] + 0.5 * hist[k] + 0.25 * hist[(k + 1) % BINS])
        .collect();
    let mut peaks: Vec<usize> = (0..BINS)
        .filter(|&k| {
            smooth[k] >= smooth[(k + BINS - 1) % BINS] && smooth[k] > smooth[(k + 1) % BINS]
        })
        .collect();
    peaks.sort_by(|&a, &b| smooth[b].total_cmp(&smooth[a]));
    let first = *peaks.first()?;
    let sep = |a: usize, b: usize| {
        let d = a.abs_diff(b);
        d.min(BINS - d)
    };
    let second = peaks.iter().copied().find(|&k| sep(k, first) >= 4)?;
    if smooth[second] < 0.2 * smooth[first] {
        return None;
    }
    // The peak's angle, refined by a parabola through its neighbours.
    let angle = |k: usize| {
        let (l, m, r) = (
            smooth[(k + BINS - 1) % BINS],
            smooth[k],
            smooth[(k + 1) % BINS],
        );
        let den = l - 2.0 * m + r;
        let off = if den.abs() > 1e-12 {
            0.5 * (l - r) / den
        } else {
            0.0
        };
        (k as f64 + 0.5 + off) / BINS as f64 * std::f64::consts::PI
    };
    // Gradient at angle a: the edge runs at a + 90°.
    let edge = |a: f64| Vector2::new(-a.sin(), a.cos());
    Some([edge(angle(first)), edge(angle(second))])
}

/// Candidates closer than `sigma` to a stronger one are dropped (two maxima of one
/// corner).
fn dedupe(mut c: Vec<Candidate>, sigma: f64) -> Vec<Candidate> {
    c.sort_by(|a, b| b.response.total_cmp(&a.response));
    let mut out: Vec<Candidate> = Vec::with_capacity(c.len());
    for x in c {
        if out.iter().all(|y| (y.p - x.p).norm() > sigma) {
            out.push(x);
        }
    }
    out
}

/// The board's grid: the candidate at each of its `cols x rows` cells, row by row.
struct Grid {
    cols: usize,
    rows: usize,
    cells: Vec<usize>,
}

impl Grid {
    fn at(&self, i: usize, j: usize) -> usize {
        self.cells[j * self.cols + i]
    }

    /// The squares' centres alternate dark and light (at least 90 % of them).
    fn alternates(&self, img: &GrayImage, c: &[Candidate]) -> bool {
        let mut votes = [0usize; 2];
        let mut total = 0;
        for j in 0..self.rows - 1 {
            for i in 0..self.cols - 1 {
                let centre = (c[self.at(i, j)].p
                    + c[self.at(i + 1, j)].p
                    + c[self.at(i, j + 1)].p
                    + c[self.at(i + 1, j + 1)].p)
                    / 4.0;
                // The square's centre against its four corners, whose intensity
                // lies midway between dark and light.
                let v = img.sample(centre.x as f32, centre.y as f32);
                let corners_mean = [(i, j), (i + 1, j), (i, j + 1), (i + 1, j + 1)]
                    .iter()
                    .map(|&(a, b)| {
                        let p = c[self.at(a, b)].p;
                        img.sample(p.x as f32, p.y as f32)
                    })
                    .sum::<f32>()
                    / 4.0;
                let dark = v < corners_mean;
                votes[((i + j) % 2) ^ usize::from(dark)] += 1;
                total += 1;
            }
        }
        votes[0].max(votes[1]) * 10 >= total * 9
    }

    /// The corners row by row with `cols` per row, never mirrored (see
    /// [`find_chessboard`]).
    fn ordered(&self, c: &[Candidate], cols: usize, rows: usize) -> Vec<Vector2<f64>> {
        let transpose = self.cols != cols;
        let get = |i: usize, j: usize| {
            if transpose {
                c[self.at(j, i)].p
            } else {
                c[self.at(i, j)].p
            }
        };
        let (a, b, o) = (get(1, 0), get(0, 1), get(0, 0));
        let (u, v) = (a - o, b - o);
        let flip = u.x * v.y - u.y * v.x < 0.0;
        let mut out = Vec::with_capacity(cols * rows);
        for j in 0..rows {
            for i in 0..cols {
                let jj = if flip { rows - 1 - j } else { j };
                // Array coordinates to Parallax's (pixel centres at +0.5).
                out.push(get(i, jj) + Vector2::new(0.5, 0.5));
            }
        }
        out
    }
}

/// The candidate nearest `p` within `radius` whose edges agree with `edges`
/// (each within 25°), not in `used`.
fn nearest(
    c: &[Candidate],
    p: Vector2<f64>,
    radius: f64,
    edges: &[Vector2<f64>; 2],
    used: &[bool],
) -> Option<usize> {
    let cos_tol = 25f64.to_radians().cos();
    let agrees = |e: &[Vector2<f64>; 2]| {
        let m = |a: &Vector2<f64>| e.iter().map(|b| a.dot(b).abs()).fold(0.0, f64::max);
        m(&edges[0]) > cos_tol && m(&edges[1]) > cos_tol
    };
    let mut best: Option<(usize, f64)> = None;
    for (k, x) in c.iter().enumerate() {
        if used[k] {
            continue;
        }
        let d = (x.p - p).norm();
        if d < radius && best.is_none_or(|(_, bd)| d < bd) && agrees(&x.edges) {
            best = Some((k, d));
        }
    }
    best.map(|b| b.0)
}

/// Grows a grid from `seed` along its edge directions: the first step to each side
/// at the nearest candidate along the edge, each later one predicted by continuing
/// the row or column already found (which follows perspective and lens distortion),
/// accepted within a third of the local spacing. Returns the cells found
/// (`None` where the seed has no neighbours on all four sides).
fn grow_grid(c: &[Candidate], seed: usize) -> Option<std::collections::HashMap<(i32, i32), usize>> {
    use std::collections::HashMap;
    let s = c[seed];
    // The first neighbour along each edge direction, both ways.
    let step = |dir: Vector2<f64>| -> Option<(usize, Vector2<f64>)> {
        let cos_tol = 15f64.to_radians().cos();
        let mut best: Option<(usize, f64)> = None;
        for (k, x) in c.iter().enumerate() {
            if k == seed {
                continue;
            }
            let d = x.p - s.p;
            let n = d.norm();
            if n < 3.0 || d.dot(&dir) < cos_tol * n {
                continue;
            }
            if best.is_none_or(|(_, bn)| n < bn) {
                best = Some((k, n));
            }
        }
        best.map(|(k, _)| (k, c[k].p - s.p))
    };
    let (ua, ub) = (step(s.edges[0])?, step(-s.edges[0])?);
    let (va, vb) = (step(s.edges[1])?, step(-s.edges[1])?);
    let lens = [ua.1.norm(), ub.1.norm(), va.1.norm(), vb.1.norm()];
    let (lo, hi) = lens
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, h), &x| (l.min(x), h.max(x)));
    if hi > 1.8 * lo {
        return None;
    }
    let mut used = vec![false; c.len()];
    let mut cell: HashMap<(i32, i32), usize> = HashMap::new();
    for (key, k) in [
        ((0, 0), seed),
        ((1, 0), ua.0),
        ((-1, 0), ub.0),
        ((0, 1), va.0),
        ((0, -1), vb.0),
    ] {
        if used[k] {
            return None;
        }
        used[k] = true;
        cell.insert(key, k);
    }
    let pos = |cell: &HashMap<(i32, i32), usize>, k: (i32, i32)| cell.get(&k).map(|&i| c[i].p);
    // Grow until no cell is added; each round tries the neighbours of every cell in
    // a fixed order (deterministic).
    loop {
        let mut keys: Vec<(i32, i32)> = cell.keys().copied().collect();
        keys.sort_unstable();
        let mut added = false;
        for (i, j) in keys {
            for (di, dj) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let target = (i + di, j + dj);
                if cell.contains_key(&target) {
                    continue;
                }
                let here = pos(&cell, (i, j)).unwrap();
                // Continue the line (a second point back bends the prediction with
                // it), or else copy the step of a neighbouring line.
                let (predicted, spacing) = if let Some(back) = pos(&cell, (i - di, j - dj)) {
                    let p = match pos(&cell, (i - 2 * di, j - 2 * dj)) {
                        Some(back2) => here * 3.0 - back * 3.0 + back2,
                        None => here * 2.0 - back,
                    };
                    (p, (here - back).norm())
                } else {
                    let side = [(dj, di), (-dj, -di)].into_iter().find_map(|(ei, ej)| {
                        Some((
                            pos(&cell, (i + ei, j + ej))?,
                            pos(&cell, (i + di + ei, j + dj + ej))?,
                        ))
                    });
                    let Some((a, b)) = side else {
                        continue;
                    };
                    (here + (b - a), (b - a).norm())
                };
                let edges = c[cell[&(i, j)]].edges;
                if let Some(k) = nearest(c, predicted, spacing / 3.0, &edges, &used) {
                    used[k] = true;
                    cell.insert(target, k);
                    added = true;
                }
            }
        }
        if !added {
            break;
        }
    }
    Some(cell)
}

/// The board's window in a grown grid: the one placement of `cols x rows` (or
/// `rows x cols`) cells that are all filled. A grid grown one corner beyond the
/// board (a stray saddle in line with it) still gives the board; two placements
/// are ambiguous and give none.
fn board_window(
    cell: &std::collections::HashMap<(i32, i32), usize>,
    cols: usize,
    rows: usize,
) -> Option<Grid> {
    let (i0, i1) = (
        cell.keys().map(|k| k.0).min()?,
        cell.keys().map(|k| k.0).max()?,
    );
    let (j0, j1) = (
        cell.keys().map(|k| k.1).min()?,
        cell.keys().map(|k| k.1).max()?,
    );
    let mut found: Option<Grid> = None;
    let shapes = if cols == rows {
        vec![(cols, rows)]
    } else {
        vec![(cols, rows), (rows, cols)]
    };
    for (gc, gr) in shapes {
        let (gc_i, gr_i) = (gc as i32, gr as i32);
        for a in i0..=i1 - gc_i + 1 {
            for b in j0..=j1 - gr_i + 1 {
                let full = (0..gr_i).all(|j| (0..gc_i).all(|i| cell.contains_key(&(a + i, b + j))));
                if !full {
                    continue;
                }
                if found.is_some() {
                    return None;
                }
                let cells = (0..gr_i)
                    .flat_map(|j| (0..gc_i).map(move |i| (i, j)))
                    .map(|(i, j)| cell[&(a + i, b + j)])
                    .collect();
                found = Some(Grid {
                    cols: gc,
                    rows: gr,
                    cells,
                });
            }
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A board rendered through a homography-like warp with 8x8 supersampling:
    /// `to_board` maps a pixel (array coordinates) to board coordinates in squares.
    fn render(
        w: usize,
        h: usize,
        squares: (i32, i32),
        to_board: impl Fn(f64, f64) -> Option<(f64, f64)>,
    ) -> GrayImage {
        let mut img = GrayImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..8 {
                    for sx in 0..8 {
                        let (px, py) = (
                            x as f64 + (sx as f64 + 0.5) / 8.0 - 0.5,
                            y as f64 + (sy as f64 + 0.5) / 8.0 - 0.5,
                        );
                        let v = match to_board(px, py) {
                            Some((u, v))
                                if u >= -1.0
                                    && v >= -1.0
                                    && u < squares.0 as f64 + 1.0
                                    && v < squares.1 as f64 + 1.0 =>
                            {
                                if u < 0.0
                                    || v < 0.0
                                    || u >= squares.0 as f64
                                    || v >= squares.1 as f64
                                {
                                    0.9 // the board's white margin
                                } else if (u.floor() as i32 + v.floor() as i32) % 2 == 0 {
                                    0.1
                                } else {
                                    0.9
                                }
                            }
                            _ => 0.5,
                        };
                        acc += v;
                    }
                }
                img.data[y * w + x] = (acc / 64.0) as f32;
            }
        }
        img
    }

    #[test]
    fn finds_a_tilted_board_to_a_fraction_of_a_pixel() {
        // 10 x 7 squares: 9 x 6 inner corners. Board point (u, v) in squares maps to
        // the image by a homography (a tilted board).
        let hm = nalgebra::Matrix3::new(38.0, 6.0, 120.0, -4.0, 36.0, 90.0, 0.02, 0.01, 1.0);
        let inv = hm.try_inverse().unwrap();
        let img = render(640, 480, (10, 7), |x, y| {
            let b = inv * nalgebra::Vector3::new(x, y, 1.0);
            (b.z > 0.0).then(|| (b.x / b.z, b.y / b.z))
        });
        let corners = find_chessboard(&img, 9, 6, &ChessboardOptions::default()).unwrap();
        assert_eq!(corners.len(), 54);
        // Each found corner against the true inner corner (u, v) = (i + 1, j + 1),
        // matched by nearest (the order is one of the board's symmetries).
        let truth: Vec<Vector2<f64>> = (1..=6)
            .flat_map(|j| (1..=9).map(move |i| (i, j)))
            .map(|(i, j)| {
                let p = hm * nalgebra::Vector3::new(i as f64, j as f64, 1.0);
                Vector2::new(p.x / p.z + 0.5, p.y / p.z + 0.5)
            })
            .collect();
        let (mut worst, mut sum) = (0.0f64, 0.0);
        for c in &corners {
            let d = truth
                .iter()
                .map(|t| (t - c).norm())
                .fold(f64::MAX, f64::min);
            worst = worst.max(d);
            sum += d * d;
        }
        let rms = (sum / corners.len() as f64).sqrt();
        eprintln!("corner error: RMS {rms:.4} px, worst {worst:.4} px");
        assert!(worst < 0.08, "worst corner error {worst} px (RMS {rms})");
        // Rows of 9, and not mirrored: first row's direction turned by +90° points
        // along the columns.
        let (u, v) = (corners[1] - corners[0], corners[9] - corners[0]);
        assert!(u.x * v.y - u.y * v.x > 0.0);
        assert!((corners[8] - corners[0]).norm() > (corners[45] - corners[0]).norm());
    }

    #[test]
    fn a_partly_hidden_board_is_not_found() {
        let img = render(640, 480, (10, 7), |x, y| {
            // Half the board outside the image.
            Some(((x - 380.0) / 40.0, (y - 100.0) / 40.0))
        });
        let e = find_chessboard(&img, 9, 6, &ChessboardOptions::default()).unwrap_err();
        assert!(matches!(e, ChessboardError::NoGrid { .. }), "{e}");
        let blank = GrayImage::new(100, 100);
        assert_eq!(
            find_chessboard(&blank, 9, 6, &ChessboardOptions::default()),
            Err(ChessboardError::NoCorners)
        );
    }
}
