//! Exact nearest-neighbour search on the 8-bit descriptors themselves, fused: the
//! integer dot products of a tile of 4 queries x 32 features are computed with
//! AVX-512 VNNI (`vpdpbusd`: 64 byte products per instruction, 4x the multiply
//! rate of f32 FMA) and reduced at once into each query's best candidates and
//! each feature's best query, so the similarity matrix is never written out.
//!
//! Similarities are `(a · b) / (|a| |b|)` with the dot product exact in i32 and the
//! same float operations in every code path, so the SIMD kernel and the portable
//! one give bit-identical results.

use crate::descriptor::NUM_CANDIDATES;
use parallax_features::{Features, DESCRIPTOR_SIZE};
use rayon::prelude::*;

/// Queries per parallel task (each task keeps its own best-query-per-feature row).
const TASK: usize = 256;
/// Features per packed block (one 512-bit register of i32 lanes).
const LANES: usize = 16;
/// Bytes of one packed block: 32 steps of 4 descriptor bytes for 16 features.
const BLOCK_BYTES: usize = DESCRIPTOR_SIZE * LANES;
/// Packed blocks per tile: 4 queries x 4 blocks keep 16 independent accumulator
/// chains in flight, enough to hide `vpdpbusd`'s latency on two ports.
const TILE_BLOCKS: usize = 4;

/// Best candidates of one query, by decreasing similarity.
pub(crate) type TopList = [(u32, f32); NUM_CANDIDATES];

/// Per query its candidates; per feature of image 2 its best `(similarity, query)`.
pub(crate) type SearchResult = (Vec<TopList>, Vec<(f32, u32)>);

/// The features of image 2 in the kernel's layout: blocks of 16 features, each
/// `[step k][feature][4 bytes]`, bytes stored as `b - 128` (signed, as `vpdpbusd`
/// takes its second operand); padded with zero descriptors to whole tiles.
struct Packed {
    data: Vec<i8>,
    inv_norm: Vec<f32>,
    /// Real features (the rest is padding).
    n: usize,
}

fn inv_norm(d: &[u8]) -> f32 {
    let s: u32 = d.iter().map(|&v| v as u32 * v as u32).sum();
    if s == 0 {
        0.0
    } else {
        1.0 / (s as f32).sqrt()
    }
}

fn pack(b: &Features) -> Packed {
    let n = b.len();
    let padded = n.div_ceil(TILE_BLOCKS * LANES) * TILE_BLOCKS * LANES;
    let mut data = vec![-128i8; padded * DESCRIPTOR_SIZE];
    let mut inv = vec![0f32; padded];
    for j in 0..n {
        let d = b.descriptor(j);
        inv[j] = inv_norm(d);
        let (blk, lane) = (j / LANES, j % LANES);
        for k in 0..DESCRIPTOR_SIZE / 4 {
            for t in 0..4 {
                data[blk * BLOCK_BYTES + k * 4 * LANES + lane * 4 + t] =
                    (d[4 * k + t] as i16 - 128) as i8;
            }
        }
    }
    Packed {
        data,
        inv_norm: inv,
        n,
    }
}

/// The similarity of an exact dot product, identically in every code path.
#[inline(always)]
fn similarity(dot: i32, inv_a: f32, inv_b: f32) -> f32 {
    (dot as f32 * inv_a) * inv_b
}

/// Inserts `(j, v)` into a list sorted by decreasing similarity, keeping `kept`.
#[inline]
fn insert(top: &mut TopList, kept: usize, j: u32, v: f32) {
    let mut k = kept - 1;
    while k > 0 && top[k - 1].1 < v {
        top[k] = top[k - 1];
        k -= 1;
    }
    top[k] = (j, v);
}

/// Whether this CPU runs the VNNI kernel.
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vnni")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Per query its `kept` best candidates `(feature, similarity)`; per feature of
/// image 2 its best query `(similarity, query)` (lowest query on ties). Uses the
/// VNNI kernel when `simd` and the CPU has it, else the portable loop (same results).
pub(crate) fn search(a: &Features, b: &Features, kept: usize, simd: bool) -> SearchResult {
    let packed = pack(b);
    let n1 = a.len();
    let simd = simd && available();
    let tasks: Vec<SearchResult> = (0..n1.div_ceil(TASK))
        .into_par_iter()
        .map(|t| {
            let start = t * TASK;
            let task = Task {
                a,
                start,
                end: (start + TASK).min(n1),
                packed: &packed,
                kept,
            };
            let mut best = Best::new(&task);
            #[cfg(target_arch = "x86_64")]
            if simd {
                // SAFETY: the CPU has AVX-512 F/BW/VNNI (checked by `available`).
                unsafe { vnni::task(&task, &mut best) };
                return best.into_result(packed.n);
            }
            let _ = simd;
            portable_task(&task, &mut best);
            best.into_result(packed.n)
        })
        .collect();
    let mut lists = Vec::with_capacity(n1);
    let mut best_rev = vec![(f32::NEG_INFINITY, u32::MAX); packed.n];
    for (tops, rev) in tasks {
        lists.extend(tops);
        for (r, b) in best_rev.iter_mut().zip(rev) {
            // Tasks come in query order, so ties keep the lowest query index.
            if b.0 > r.0 {
                *r = b;
            }
        }
    }
    (lists, best_rev)
}

/// One parallel task: queries `start..end` of `a` against all of `packed`.
struct Task<'a> {
    a: &'a Features,
    start: usize,
    end: usize,
    packed: &'a Packed,
    kept: usize,
}

/// What a task finds: its queries' candidates and, per packed feature, the best of
/// its queries.
struct Best {
    tops: Vec<TopList>,
    rev_v: Vec<f32>,
    rev_i: Vec<u32>,
}

impl Best {
    fn new(t: &Task) -> Self {
        Self {
            tops: vec![[(u32::MAX, f32::NEG_INFINITY); NUM_CANDIDATES]; t.end - t.start],
            rev_v: vec![f32::NEG_INFINITY; t.packed.inv_norm.len()],
            rev_i: vec![u32::MAX; t.packed.inv_norm.len()],
        }
    }

    fn into_result(self, n: usize) -> SearchResult {
        (
            self.tops,
            self.rev_v.into_iter().zip(self.rev_i).take(n).collect(),
        )
    }
}

fn portable_task(t: &Task, best: &mut Best) {
    let (a, start, end, packed, kept) = (t.a, t.start, t.end, t.packed, t.kept);
    let (tops, rev_v, rev_i) = (&mut best.tops, &mut best.rev_v, &mut best.rev_i);
    for q in start..end {
        let da = a.descriptor(q);
        let inv_a = inv_norm(da);
        let sum_a: i32 = da.iter().map(|&v| v as i32).sum();
        let top = &mut tops[q - start];
        for j in 0..packed.n {
            let (blk, lane) = (j / LANES, j % LANES);
            let mut dot = 128 * sum_a;
            for k in 0..DESCRIPTOR_SIZE / 4 {
                for t in 0..4 {
                    dot += da[4 * k + t] as i32
                        * packed.data[blk * BLOCK_BYTES + k * 4 * LANES + lane * 4 + t] as i32;
                }
            }
            let s = similarity(dot, inv_a, packed.inv_norm[j]);
            if s > rev_v[j] {
                rev_v[j] = s;
                rev_i[j] = q as u32;
            }
            if s > top[kept - 1].1 {
                insert(top, kept, j as u32, s);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod vnni {
    use super::*;
    use std::arch::x86_64::*;

    /// Queries `start..end` against all packed features, 4 queries x 64 features
    /// per tile.
    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub(super) unsafe fn task(t: &Task, best: &mut Best) {
        let (a, start, end, packed, kept) = (t.a, t.start, t.end, t.packed, t.kept);
        let (tops, rev_v, rev_i) = (&mut best.tops, &mut best.rev_v, &mut best.rev_i);
        let npad = packed.inv_norm.len();
        let zero = [0u8; DESCRIPTOR_SIZE];
        let mut q0 = start;
        while q0 < end {
            let count = (end - q0).min(4);
            let descs: [&[u8]; 4] = std::array::from_fn(|k| {
                if k < count {
                    a.descriptor(q0 + k)
                } else {
                    &zero[..]
                }
            });
            let inv_a: [f32; 4] = std::array::from_fn(|k| inv_norm(descs[k]));
            let bias: [__m512i; 4] = std::array::from_fn(|k| {
                _mm512_set1_epi32(128 * descs[k].iter().map(|&v| v as i32).sum::<i32>())
            });
            let mut worst: [f32; 4] = std::array::from_fn(|k| {
                if k < count {
                    tops[q0 - start + k][kept - 1].1
                } else {
                    f32::INFINITY
                }
            });
            let mut j0 = 0;
            while j0 < npad {
                let base = packed.data.as_ptr().add(j0 * DESCRIPTOR_SIZE);
                let mut acc = [_mm512_setzero_si512(); 4 * TILE_BLOCKS];
                for k in 0..DESCRIPTOR_SIZE / 4 {
                    let b: [__m512i; TILE_BLOCKS] = std::array::from_fn(|h| {
                        _mm512_loadu_si512(base.add(h * BLOCK_BYTES + k * 64) as *const _)
                    });
                    for qq in 0..4 {
                        let av = _mm512_set1_epi32(i32::from_le_bytes(
                            descs[qq][4 * k..4 * k + 4].try_into().unwrap(),
                        ));
                        for h in 0..TILE_BLOCKS {
                            acc[TILE_BLOCKS * qq + h] =
                                _mm512_dpbusd_epi32(acc[TILE_BLOCKS * qq + h], av, b[h]);
                        }
                    }
                }
                for qq in 0..count {
                    let qi = (q0 + qq) as u32;
                    for h in 0..TILE_BLOCKS {
                        let j = j0 + h * LANES;
                        let dot = _mm512_add_epi32(acc[TILE_BLOCKS * qq + h], bias[qq]);
                        let s = _mm512_mul_ps(
                            _mm512_mul_ps(_mm512_cvtepi32_ps(dot), _mm512_set1_ps(inv_a[qq])),
                            _mm512_loadu_ps(packed.inv_norm.as_ptr().add(j)),
                        );
                        // Best query per feature (strict: the lowest query keeps ties).
                        let rv = _mm512_loadu_ps(rev_v.as_ptr().add(j));
                        let m = _mm512_cmp_ps_mask(s, rv, _CMP_GT_OQ);
                        if m != 0 {
                            _mm512_storeu_ps(
                                rev_v.as_mut_ptr().add(j),
                                _mm512_mask_blend_ps(m, rv, s),
                            );
                            let ri = _mm512_loadu_si512(rev_i.as_ptr().add(j) as *const _);
                            _mm512_storeu_si512(
                                rev_i.as_mut_ptr().add(j) as *mut _,
                                _mm512_mask_blend_epi32(m, ri, _mm512_set1_epi32(qi as i32)),
                            );
                        }
                        // Candidates of the query: rarely anything beats the kept worst.
                        let m = _mm512_cmp_ps_mask(s, _mm512_set1_ps(worst[qq]), _CMP_GT_OQ);
                        if m != 0 {
                            let mut lanes = [0f32; LANES];
                            _mm512_storeu_ps(lanes.as_mut_ptr(), s);
                            let top = &mut tops[q0 - start + qq];
                            for (l, &v) in lanes.iter().enumerate() {
                                if (m >> l) & 1 == 1 && j + l < packed.n && v > top[kept - 1].1 {
                                    insert(top, kept, (j + l) as u32, v);
                                }
                            }
                            worst[qq] = top[kept - 1].1;
                        }
                    }
                }
                j0 += TILE_BLOCKS * LANES;
            }
            q0 += 4;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_features(n: usize, seed: u64) -> Features {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        // Sparse-ish, SIFT-like: many small values, some up to 255.
        crate::descriptor::tests::features(
            (0..n)
                .map(|_| {
                    std::array::from_fn(|_| {
                        let v = next() % 256;
                        if v < 128 {
                            (v / 8) as u8
                        } else {
                            v as u8
                        }
                    })
                })
                .collect(),
        )
    }

    #[test]
    fn simd_and_portable_kernels_agree_exactly() {
        // Sizes that exercise partial query tiles and feature padding.
        let a = random_features(523, 1);
        let b = random_features(301, 2);
        for kept in [2, NUM_CANDIDATES] {
            let (ta, ra) = search(&a, &b, kept, true);
            let (tb, rb) = search(&a, &b, kept, false);
            assert_eq!(ta, tb);
            assert_eq!(ra, rb);
        }
    }

    #[test]
    fn finds_the_true_nearest_neighbours() {
        let a = random_features(97, 3);
        let b = random_features(150, 4);
        let (tops, rev) = search(&a, &b, 3, true);
        let cos = |x: &[u8], y: &[u8]| {
            let d: f64 = x.iter().zip(y).map(|(&p, &q)| p as f64 * q as f64).sum();
            let n = |v: &[u8]| v.iter().map(|&p| (p as f64).powi(2)).sum::<f64>().sqrt();
            d / (n(x) * n(y))
        };
        for (q, t) in tops.iter().enumerate() {
            let mut all: Vec<(f64, usize)> = (0..b.len())
                .map(|j| (cos(a.descriptor(q), b.descriptor(j)), j))
                .collect();
            all.sort_by(|x, y| y.0.total_cmp(&x.0));
            for k in 0..3 {
                assert_eq!(t[k].0 as usize, all[k].1, "query {q} rank {k}");
                assert!((t[k].1 as f64 - all[k].0).abs() < 1e-5);
            }
        }
        for (j, r) in rev.iter().enumerate() {
            let best = (0..a.len())
                .max_by(|&x, &y| {
                    cos(a.descriptor(x), b.descriptor(j))
                        .total_cmp(&cos(a.descriptor(y), b.descriptor(j)))
                        .then(y.cmp(&x))
                })
                .unwrap();
            assert_eq!(r.1 as usize, best, "feature {j}");
        }
    }
}
