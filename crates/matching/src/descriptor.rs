//! Exact descriptor matching by blocked matrix products.

use faer::linalg::matmul::matmul;
use faer::reborrow::{Reborrow, ReborrowMut};
use faer::{Accum, Mat, MatRef, Par};
use parallax_features::{Features, DESCRIPTOR_SIZE};
use rayon::prelude::*;

/// Candidates kept per query for guided matching.
pub const NUM_CANDIDATES: usize = 16;

/// Options of [`match_descriptors`]. Defaults (COLMAP's): ratio 0.8, maximum
/// descriptor distance 0.7 (unit descriptors), mutual check on; 16 candidates kept
/// per query for guided matching.
#[derive(Clone, Debug)]
pub struct MatchOptions {
    pub ratio: f32,
    pub max_distance: f32,
    pub mutual: bool,
    /// Nearest descriptors kept per query (2 to [`NUM_CANDIDATES`]): 2 suffice for
    /// the ratio test, more feed guided matching. Fewer are faster to collect.
    pub candidates: usize,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self {
            ratio: 0.8,
            max_distance: 0.7,
            mutual: true,
            candidates: NUM_CANDIDATES,
        }
    }
}

/// The nearest descriptors in image 2 of every feature of image 1, best first:
/// `(index in image 2, squared distance)`; unused slots have index `u32::MAX`.
#[derive(Clone, Debug, Default)]
pub struct Candidates {
    pub lists: Vec<[(u32, f32); NUM_CANDIDATES]>,
}

/// The descriptors of `f` scaled to unit length, row by row.
pub(crate) fn to_unit_f32(f: &Features) -> Vec<f32> {
    let mut out = vec![0f32; f.len() * DESCRIPTOR_SIZE];
    out.par_chunks_mut(DESCRIPTOR_SIZE)
        .enumerate()
        .for_each(|(i, row)| {
            let d = f.descriptor(i);
            let n = d
                .iter()
                .map(|&v| (v as f32) * (v as f32))
                .sum::<f32>()
                .sqrt()
                .max(1e-12);
            for (o, &v) in row.iter_mut().zip(d) {
                *o = v as f32 / n;
            }
        });
    out
}

const BLOCK: usize = 256;

type CandidateList = [(u32, f32); NUM_CANDIDATES];

/// Per block of queries: their candidate lists and, per feature of image 2, its best query.
type BlockResult = (Vec<CandidateList>, Vec<(f32, u32)>);

/// Matches the features of two images. Returns the matches `(i1, i2)` (sorted by
/// `i1`) and each feature's nearest candidates for guided matching.
/// Deterministic at any thread count.
pub fn match_descriptors(
    a: &Features,
    b: &Features,
    opt: &MatchOptions,
) -> (Vec<[u32; 2]>, Candidates) {
    let (n1, n2) = (a.len(), b.len());
    if n1 == 0 || n2 == 0 {
        return (
            vec![],
            Candidates {
                lists: vec![[(u32::MAX, f32::INFINITY); NUM_CANDIDATES]; n1],
            },
        );
    }
    let kept = opt.candidates.clamp(2, NUM_CANDIDATES);
    // An exact SIMD kernel where the CPU has one (AVX2 or AVX-512), else the f32
    // GEMM, whose results are bit-identical.
    let (lists, best_rev) = if crate::int8::Kernel::best() != crate::int8::Kernel::Portable {
        let (tops, rev) = crate::int8::search(a, b, kept, true);
        let lists = tops
            .into_iter()
            .map(|top| {
                let mut out = [(u32::MAX, f32::INFINITY); NUM_CANDIDATES];
                for (o, t) in out.iter_mut().zip(top) {
                    if t.0 != u32::MAX {
                        *o = (t.0, (2.0 - 2.0 * t.1).max(0.0));
                    }
                }
                out
            })
            .collect();
        (lists, rev)
    } else {
        gemm_search(a, b, kept)
    };
    let max_d2 = opt.max_distance * opt.max_distance;
    let ratio2 = opt.ratio * opt.ratio;
    let mut matches = Vec::new();
    for (i, l) in lists.iter().enumerate() {
        let (j, d1) = l[0];
        if j == u32::MAX || d1 > max_d2 {
            continue;
        }
        let d2 = l[1].1;
        if d1 >= ratio2 * d2 {
            continue;
        }
        if opt.mutual && best_rev[j as usize].1 != i as u32 {
            continue;
        }
        matches.push([i as u32, j]);
    }
    (matches, Candidates { lists })
}

/// The descriptors of `f` as f32, row by row: their byte values, unscaled.
fn to_f32(f: &Features) -> Vec<f32> {
    (0..f.len())
        .flat_map(|i| f.descriptor(i).iter().map(|&v| v as f32))
        .collect()
}

/// Best candidates per query and best query per feature by f32 matrix products
/// (faer GEMM), for CPUs without the integer kernel. The products are of the byte
/// values themselves: every partial sum is an integer below 2^24 (128 x 255²), so
/// each dot product is exact whatever the summation order, and the similarities,
/// `(dot · 1/|a|) · 1/|b|` as the integer kernels compute them, are bit-identical
/// to theirs: the same matches on every CPU.
fn gemm_search(a: &Features, b: &Features, kept: usize) -> crate::int8::SearchResult {
    let (n1, n2) = (a.len(), b.len());
    let da = to_f32(a);
    let db = to_f32(b);
    let inv_a: Vec<f32> = (0..n1)
        .map(|i| crate::int8::inv_norm(a.descriptor(i)))
        .collect();
    let inv_b: Vec<f32> = (0..n2)
        .map(|j| crate::int8::inv_norm(b.descriptor(j)))
        .collect();
    let bm = MatRef::from_row_major_slice(&db, n2, DESCRIPTOR_SIZE);
    // Per block of queries: S^T = B A_blk^T (n2 x blk, column-major, so each query's
    // similarities are contiguous), then top-K per query and best query per B row.
    let blocks: Vec<BlockResult> = (0..n1.div_ceil(BLOCK))
        .into_par_iter()
        // One similarity buffer per worker, reused across blocks (no page faults, no zeroing).
        .map_init(
            || (Mat::<f32>::zeros(n2, BLOCK), vec![0f32; n2]),
            |(buf, col), blk| {
                let start = blk * BLOCK;
                let len = BLOCK.min(n1 - start);
                let am = MatRef::from_row_major_slice(
                    &da[start * DESCRIPTOR_SIZE..(start + len) * DESCRIPTOR_SIZE],
                    len,
                    DESCRIPTOR_SIZE,
                );
                let mut s = buf.as_mut().subcols_mut(0, len);
                matmul(
                    s.rb_mut(),
                    Accum::Replace,
                    bm,
                    am.transpose(),
                    1.0f32,
                    Par::Seq,
                );
                let mut tops = Vec::with_capacity(len);
                let mut rev_v = vec![f32::NEG_INFINITY; n2];
                let mut rev_i = vec![u32::MAX; n2];
                for q in 0..len {
                    let dots = s.rb().col(q);
                    let dots = dots.try_as_col_major().expect("column-major").as_slice();
                    let ia = inv_a[start + q];
                    for ((c, &d), &ib) in col.iter_mut().zip(dots).zip(&inv_b) {
                        *c = (d * ia) * ib;
                    }
                    let col = &col[..];
                    // Best query of every feature of image 2: branch-free so that it vectorises;
                    // strict `>` keeps the lowest query index on ties.
                    let qi = (start + q) as u32;
                    for ((rv, ri), &v) in rev_v.iter_mut().zip(rev_i.iter_mut()).zip(col) {
                        let m = v > *rv;
                        *rv = if m { v } else { *rv };
                        *ri = if m { qi } else { *ri };
                    }
                    let mut top = [(u32::MAX, f32::NEG_INFINITY); NUM_CANDIDATES];
                    let mut worst = f32::NEG_INFINITY;
                    const CHUNK: usize = 16;
                    let mut insert = |j: usize, v: f32, worst: &mut f32| {
                        // Insert, keeping the list sorted by decreasing similarity.
                        let mut k = kept - 1;
                        while k > 0 && top[k - 1].1 < v {
                            top[k] = top[k - 1];
                            k -= 1;
                        }
                        top[k] = (j as u32, v);
                        *worst = top[kept - 1].1;
                    };
                    let chunks = col.chunks_exact(CHUNK);
                    let rest = chunks.remainder();
                    for (c, chunk) in chunks.enumerate() {
                        // Most chunks hold nothing better than the current K-th candidate:
                        // a fixed-width maximum (a tree the compiler vectorises) skips them.
                        let chunk: &[f32; CHUNK] = chunk.try_into().expect("chunk width");
                        let mut m = [f32::NEG_INFINITY; 8];
                        for k in 0..8 {
                            m[k] = chunk[k].max(chunk[k + 8]);
                        }
                        let mx = m.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
                        if mx <= worst {
                            continue;
                        }
                        for (o, &v) in chunk.iter().enumerate() {
                            if v > worst {
                                insert(c * CHUNK + o, v, &mut worst);
                            }
                        }
                    }
                    let base = col.len() - rest.len();
                    for (o, &v) in rest.iter().enumerate() {
                        if v > worst {
                            insert(base + o, v, &mut worst);
                        }
                    }
                    let mut out = [(u32::MAX, f32::INFINITY); NUM_CANDIDATES];
                    for (o, t) in out.iter_mut().zip(top) {
                        if t.0 != u32::MAX {
                            *o = (t.0, (2.0 - 2.0 * t.1).max(0.0));
                        }
                    }
                    tops.push(out);
                }
                (tops, rev_v.into_iter().zip(rev_i).collect())
            },
        )
        .collect();
    let mut lists = Vec::with_capacity(n1);
    let mut best_rev = vec![(f32::NEG_INFINITY, u32::MAX); n2];
    for (tops, rev) in blocks {
        lists.extend(tops);
        for (r, b) in best_rev.iter_mut().zip(rev) {
            // Blocks come in query order, so ties keep the lowest query index.
            if b.0 > r.0 {
                *r = b;
            }
        }
    }
    (lists, best_rev)
}

/// Guided matching: for each feature of image 1, the best of its descriptor
/// candidates that satisfies the geometry (`consistent(i1, i2)`), accepted when
/// it passes the ratio test against the next consistent candidate; each feature
/// of image 2 is used at most once (the closest descriptor wins).
pub fn guided_matches(
    cands: &Candidates,
    ratio: f32,
    max_distance: f32,
    consistent: impl Fn(u32, u32) -> bool + Sync,
) -> Vec<[u32; 2]> {
    let ratio2 = ratio * ratio;
    let max_d2 = max_distance * max_distance;
    let picks: Vec<Option<(u32, u32, f32)>> = cands
        .lists
        .par_iter()
        .enumerate()
        .map(|(i, l)| {
            let mut best: Option<(u32, f32)> = None;
            let mut second = f32::INFINITY;
            for &(j, d) in l {
                if j == u32::MAX || !consistent(i as u32, j) {
                    continue;
                }
                match best {
                    None => best = Some((j, d)),
                    Some(_) => {
                        second = second.min(d);
                        break;
                    }
                }
            }
            let (j, d) = best?;
            (d <= max_d2 && d < ratio2 * second).then_some((i as u32, j, d))
        })
        .collect();
    let mut owner: std::collections::HashMap<u32, (u32, f32)> = std::collections::HashMap::new();
    for (i, j, d) in picks.into_iter().flatten() {
        let e = owner.entry(j).or_insert((i, d));
        if d < e.1 {
            *e = (i, d);
        }
    }
    let mut out: Vec<[u32; 2]> = owner.into_iter().map(|(j, (i, _))| [i, j]).collect();
    out.sort_unstable();
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn features(desc: Vec<[u8; 128]>) -> Features {
        Features::from_descriptors(desc.into_iter().flatten().collect())
    }

    #[test]
    fn exact_nearest_neighbours_ratio_and_mutual() {
        // Pseudo-random descriptors; image 2 holds permuted, slightly perturbed copies
        // of image 1's first 600, plus 400 unrelated ones.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        let a: Vec<[u8; 128]> = (0..1000)
            .map(|_| std::array::from_fn(|_| (next() % 120) as u8))
            .collect();
        let perm: Vec<usize> = {
            let mut p: Vec<usize> = (0..600).collect();
            for i in (1..p.len()).rev() {
                p.swap(i, next() as usize % (i + 1));
            }
            p
        };
        let mut b: Vec<[u8; 128]> = perm
            .iter()
            .map(|&i| std::array::from_fn(|k| a[i][k].saturating_add((next() % 3) as u8)))
            .collect();
        b.extend((0..400).map(|_| std::array::from_fn::<u8, 128, _>(|_| (next() % 120) as u8)));
        let (fa, fb) = (features(a), features(b));
        let (m, c) = match_descriptors(&fa, &fb, &MatchOptions::default());
        assert_eq!(c.lists.len(), 1000);
        let correct = m
            .iter()
            .filter(|p| (p[1] as usize) < 600 && perm[p[1] as usize] == p[0] as usize)
            .count();
        assert!(correct >= 590, "{correct} correct of {}", m.len());
        assert_eq!(correct, m.len(), "no wrong matches");
        // The candidate lists are exact: compare with brute force for a few queries.
        for q in [0usize, 17, 599, 999] {
            let da = to_unit_f32(&fa);
            let dbv = to_unit_f32(&fb);
            let mut all: Vec<(f32, usize)> = (0..1000)
                .map(|j| {
                    let d: f32 = (0..128)
                        .map(|k| (da[q * 128 + k] - dbv[j * 128 + k]).powi(2))
                        .sum();
                    (d, j)
                })
                .collect();
            all.sort_by(|x, y| x.0.total_cmp(&y.0));
            assert_eq!(c.lists[q][0].0 as usize, all[0].1);
            assert!((c.lists[q][0].1 - all[0].0).abs() < 1e-4);
        }
        // Guided matching with an oracle geometry recovers the same pairs.
        let g = guided_matches(&c, 0.9, 0.7, |i, j| {
            (j as usize) < 600 && perm[j as usize] == i as usize
        });
        assert!(g.len() >= 595);
    }

    /// The f32 GEMM path (CPUs without the 8-bit kernel) and the integer kernels give
    /// bit-identical candidates and best queries: its dot products are exact.
    #[test]
    fn gemm_and_integer_searches_agree_exactly() {
        let mut s = 7u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as u8
        };
        // Full-range bytes (the largest dot products), and near-duplicates so that
        // ties and close runners-up occur.
        let mut da: Vec<[u8; 128]> = (0..300).map(|_| std::array::from_fn(|_| next())).collect();
        da[1] = [255; 128];
        let mut db: Vec<[u8; 128]> = (0..280).map(|_| std::array::from_fn(|_| next())).collect();
        db[5] = da[7];
        db[6] = da[7];
        db[9] = [255; 128];
        let (a, b) = (features(da), features(db));
        let (la, ra) = gemm_search(&a, &b, NUM_CANDIDATES);
        let (lb, rb) = crate::int8::search(&a, &b, NUM_CANDIDATES, false);
        for (q, (x, y)) in la.iter().zip(&lb).enumerate() {
            for (cx, cy) in x.iter().zip(y) {
                assert_eq!(cx.0, cy.0, "query {q}");
                // Squared distance of unit vectors from the same similarity.
                assert_eq!(
                    cx.1.to_bits(),
                    (2.0 - 2.0 * cy.1).max(0.0).to_bits(),
                    "query {q}"
                );
            }
        }
        assert_eq!(ra.len(), rb.len());
        for (j, (x, y)) in ra.iter().zip(&rb).enumerate() {
            assert_eq!((x.0.to_bits(), x.1), (y.0.to_bits(), y.1), "feature {j}");
        }
    }
}
