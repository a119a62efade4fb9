//! Exact nearest-neighbour search on the 8-bit descriptors themselves, fused: the
//! integer dot products of a tile of 4 queries x 32 features are computed with
//! AVX-512 VNNI (`vpdpbusd`: 64 byte products per instruction, 4x the multiply
//! rate of f32 FMA) and reduced at once into each query's best candidates and
//! each feature's best query, so the similarity matrix is never written out.
//! Where the CPU has Intel AMX (`tdpbusd`: a 16x16 block of 64-byte dot products
//! per instruction) and Linux grants it, 32 queries x 32 features are multiplied
//! in the tile registers and only their 4 KB of products go through memory.
//! CPUs with AVX2 but no AVX-512 (most laptops, AMD before Zen 4) get the same
//! fused search with `vpmaddwd` on the bytes widened to i16 (16 products summed
//! in pairs into i32 lanes per instruction), 6 queries x 16 features per tile,
//! so the dot products are exact there too.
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

/// `1 / |d|` of a descriptor (0 for the zero descriptor), the same in every path.
pub(crate) fn inv_norm(d: &[u8]) -> f32 {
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

/// Features per block of the AVX2 kernel's layout (two 256-bit registers).
const AVX2_BLOCK: usize = 16;

/// The features of image 2 for the AVX2 `vpmaddwd` kernel: blocks of 16 features,
/// each `[element pair][feature][2 elements]` as i16, zero-padded to `padded`.
fn pack_i16(b: &Features, padded: usize) -> Vec<i16> {
    debug_assert_eq!(padded % AVX2_BLOCK, 0);
    let mut data = vec![0i16; padded * DESCRIPTOR_SIZE];
    for j in 0..b.len() {
        let d = b.descriptor(j);
        let (blk, lane) = (j / AVX2_BLOCK, j % AVX2_BLOCK);
        for (k, &v) in d.iter().enumerate() {
            data[blk * AVX2_BLOCK * DESCRIPTOR_SIZE
                + (k / 2) * 2 * AVX2_BLOCK
                + lane * 2
                + k % 2] = v as i16;
        }
    }
    data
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

/// The dot-product kernels; all give bit-identical results.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Kernel {
    Portable,
    /// AVX2 `vpmaddwd` on the bytes as i16 (pair products summed in i32, exact),
    /// for the many CPUs without AVX-512.
    Avx2,
    /// AVX-512 VNNI.
    Vnni,
    /// AMX-INT8 tiles, AVX-512 for the rest.
    Amx,
}

impl Kernel {
    /// The fastest kernel this machine runs.
    pub(crate) fn best() -> Self {
        if amx_available() {
            Kernel::Amx
        } else if available() {
            Kernel::Vnni
        } else if avx2_available() {
            Kernel::Avx2
        } else {
            Kernel::Portable
        }
    }

    /// Whether this machine runs the kernel.
    pub(crate) fn runs_here(self) -> bool {
        match self {
            Kernel::Portable => true,
            Kernel::Avx2 => avx2_available(),
            Kernel::Vnni => available(),
            Kernel::Amx => amx_available(),
        }
    }
}

/// Whether AMX-INT8 runs in this process: the CPU has it (and AVX-512 VNNI, for
/// the reductions), and Linux grants the process the tile data state
/// (`arch_prctl(ARCH_REQ_XCOMP_PERM)`, Linux 5.16+), asked once.
pub(crate) fn amx_available() -> bool {
    #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
    {
        static OK: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *OK.get_or_init(|| {
            if !available() {
                return false;
            }
            // CPUID leaf 7 exists on every CPU with AVX-512.
            let c = std::arch::x86_64::__cpuid_count(7, 0);
            let (tile, int8) = ((c.edx >> 24) & 1 == 1, (c.edx >> 25) & 1 == 1);
            if !(tile && int8) {
                return false;
            }
            const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
            const XFEATURE_XTILEDATA: libc::c_long = 18;
            // SAFETY: a plain system call with integer arguments.
            unsafe {
                libc::syscall(
                    libc::SYS_arch_prctl,
                    ARCH_REQ_XCOMP_PERM,
                    XFEATURE_XTILEDATA,
                ) == 0
            }
        })
    }
    #[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
    {
        false
    }
}

/// Offers features `j..j + LANES` with similarities `lanes` (those `mask` selects,
/// real features only) to a query's candidates; returns the worst one kept.
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
#[inline]
fn offer(
    top: &mut TopList,
    kept: usize,
    lanes: &[f32; LANES],
    mask: u16,
    j: usize,
    n: usize,
) -> f32 {
    for (l, &v) in lanes.iter().enumerate() {
        if (mask >> l) & 1 == 1 && j + l < n && v > top[kept - 1].1 {
            insert(top, kept, (j + l) as u32, v);
        }
    }
    top[kept - 1].1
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

/// Whether this CPU runs the AVX2 kernel.
pub(crate) fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Per query its `kept` best candidates `(feature, similarity)`; per feature of
/// image 2 its best query `(similarity, query)` (lowest query on ties). Uses the
/// fastest kernel the CPU has when `simd`, else the portable loop (same results).
pub(crate) fn search(a: &Features, b: &Features, kept: usize, simd: bool) -> SearchResult {
    let kernel = if simd {
        Kernel::best()
    } else {
        Kernel::Portable
    };
    search_with(a, b, kept, kernel)
}

/// [`search`] with a given kernel (which must run here).
pub(crate) fn search_with(a: &Features, b: &Features, kept: usize, kernel: Kernel) -> SearchResult {
    assert!(
        kernel.runs_here(),
        "the {kernel:?} kernel does not run on this machine"
    );
    let packed = pack(b);
    let packed_i16 = if kernel == Kernel::Avx2 {
        pack_i16(b, packed.inv_norm.len())
    } else {
        Vec::new()
    };
    let n1 = a.len();
    let tasks: Vec<SearchResult> = (0..n1.div_ceil(TASK))
        .into_par_iter()
        .map(|t| {
            let start = t * TASK;
            let task = Task {
                a,
                start,
                end: (start + TASK).min(n1),
                packed: &packed,
                packed_i16: &packed_i16,
                kept,
            };
            let mut best = Best::new(&task);
            match kernel {
                #[cfg(all(target_arch = "x86_64", target_os = "linux"))]
                // SAFETY: the CPU has AMX-INT8 and AVX-512 F/BW/VNNI and the process
                // the tile state (checked by `runs_here`).
                Kernel::Amx => unsafe { amx::task(&task, &mut best) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the CPU has AVX-512 F/BW/VNNI (checked by `runs_here`).
                Kernel::Vnni => unsafe { vnni::task(&task, &mut best) },
                #[cfg(target_arch = "x86_64")]
                // SAFETY: the CPU has AVX2 (checked by `runs_here`).
                Kernel::Avx2 => unsafe { avx2::task(&task, &mut best) },
                _ => portable_task(&task, &mut best),
            }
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
    /// The AVX2 kernel's layout of the same features (empty for the others).
    packed_i16: &'a [i16],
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
                            worst[qq] =
                                offer(&mut tops[q0 - start + qq], kept, &lanes, m, j, packed.n);
                        }
                    }
                }
                j0 += TILE_BLOCKS * LANES;
            }
            q0 += 4;
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::*;
    use std::arch::x86_64::*;

    /// Queries per tile: 6 queries x 16 features keep 12 accumulators, two
    /// feature registers and one broadcast in the 16 registers.
    const ROWS: usize = 6;
    /// Descriptor elements are taken in pairs, as `vpmaddwd` sums them.
    const PAIRS: usize = DESCRIPTOR_SIZE / 2;

    /// Queries `start..end` against all packed features. Features outermost, in
    /// blocks of 16 that stay in L1 while every query of the task meets them, so
    /// that each query still sees the features in increasing order and each
    /// feature the queries (the same ties as the other kernels).
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn task(t: &Task, best: &mut Best) {
        let (a, start, end, packed, kept) = (t.a, t.start, t.end, t.packed, t.kept);
        let (tops, rev_v, rev_i) = (&mut best.tops, &mut best.rev_v, &mut best.rev_i);
        let count = end - start;
        let groups = count.div_ceil(ROWS);
        // The task's queries as pairs of elements (two i16 in one i32, the lower
        // first, as `vpmaddwd` pairs them), zero-padded to whole tiles.
        let mut qbuf = vec![0i32; groups * ROWS * PAIRS];
        for (k, row) in qbuf.chunks_exact_mut(PAIRS).take(count).enumerate() {
            for (o, v) in row.iter_mut().zip(a.descriptor(start + k).chunks_exact(2)) {
                *o = (v[0] as u32 | (v[1] as u32) << 16) as i32;
            }
        }
        let inv_a: Vec<f32> = (0..count)
            .map(|k| inv_norm(a.descriptor(start + k)))
            .collect();
        let mut worst: Vec<f32> = tops.iter().map(|t| t[kept - 1].1).collect();
        let npad = packed.inv_norm.len();
        for j0 in (0..npad).step_by(AVX2_BLOCK) {
            let bp = t.packed_i16.as_ptr().add(j0 * DESCRIPTOR_SIZE);
            let inv_b = [
                _mm256_loadu_ps(packed.inv_norm.as_ptr().add(j0)),
                _mm256_loadu_ps(packed.inv_norm.as_ptr().add(j0 + 8)),
            ];
            for g in 0..groups {
                let qp = qbuf.as_ptr().add(g * ROWS * PAIRS);
                let mut iacc = [[_mm256_setzero_si256(); 2]; ROWS];
                for kp in 0..PAIRS {
                    let b0 = _mm256_loadu_si256(bp.add(kp * 2 * AVX2_BLOCK) as *const __m256i);
                    let b1 = _mm256_loadu_si256(bp.add(kp * 2 * AVX2_BLOCK + 16) as *const __m256i);
                    for (r, acc) in iacc.iter_mut().enumerate() {
                        let av = _mm256_set1_epi32(*qp.add(r * PAIRS + kp));
                        acc[0] = _mm256_add_epi32(acc[0], _mm256_madd_epi16(av, b0));
                        acc[1] = _mm256_add_epi32(acc[1], _mm256_madd_epi16(av, b1));
                    }
                }
                let acc: [[__m256; 2]; ROWS] = std::array::from_fn(|r| {
                    [
                        _mm256_cvtepi32_ps(iacc[r][0]),
                        _mm256_cvtepi32_ps(iacc[r][1]),
                    ]
                });
                let rows = (count - g * ROWS).min(ROWS);
                for h in 0..2 {
                    let j = j0 + 8 * h;
                    // Best query per feature over the tile's rows, in query order
                    // (strict: the lowest query keeps ties), then one update.
                    let mut bv = _mm256_loadu_ps(rev_v.as_ptr().add(j));
                    let mut bi = _mm256_loadu_si256(rev_i.as_ptr().add(j) as *const _);
                    for (r, acc) in acc.iter().enumerate().take(rows) {
                        let q = g * ROWS + r;
                        let s = _mm256_mul_ps(
                            _mm256_mul_ps(acc[h], _mm256_set1_ps(inv_a[q])),
                            inv_b[h],
                        );
                        let m = _mm256_cmp_ps::<_CMP_GT_OQ>(s, bv);
                        bv = _mm256_blendv_ps(bv, s, m);
                        bi = _mm256_blendv_epi8(
                            bi,
                            _mm256_set1_epi32((start + q) as i32),
                            _mm256_castps_si256(m),
                        );
                        // Candidates of the query: rarely anything beats the kept worst.
                        let m = _mm256_cmp_ps::<_CMP_GT_OQ>(s, _mm256_set1_ps(worst[q]));
                        let bits = _mm256_movemask_ps(m) as u16;
                        if bits != 0 {
                            let mut lanes = [0f32; LANES];
                            _mm256_storeu_ps(lanes.as_mut_ptr(), s);
                            worst[q] = offer(&mut tops[q], kept, &lanes, bits, j, packed.n);
                        }
                    }
                    _mm256_storeu_ps(rev_v.as_mut_ptr().add(j), bv);
                    _mm256_storeu_si256(rev_i.as_mut_ptr().add(j) as *mut _, bi);
                }
            }
        }
    }
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
mod amx {
    use super::*;
    use std::arch::asm;
    use std::arch::x86_64::*;

    /// Queries (and features) per side of a block: 2 x 2 tiles of 16 x 16 products.
    const GROUP: usize = 32;

    /// LDTILECFG's 64-byte operand: palette 1, tiles 0-7 all 16 rows x 64 bytes.
    #[repr(C, align(64))]
    struct TileConfig {
        palette: u8,
        start_row: u8,
        reserved: [u8; 14],
        colsb: [u16; 16],
        rows: [u8; 16],
    }

    /// The products of one block: tile `2 qb + fb` holds queries `16 qb..` x
    /// features `16 fb..`, row-major i32.
    #[repr(C, align(64))]
    struct Products([i32; 4 * 256]);

    /// Queries `start..end` against all packed features, 32 x 32 per block: tiles
    /// 0-3 accumulate the products, 4-5 hold 16 queries' descriptor halves (rows of
    /// 64 bytes, as stored), 6-7 16 features' (the packed blocks are already in the
    /// layout `tdpbusd` takes: 4 bytes of each of 16 features per 64-byte row).
    #[target_feature(enable = "avx512f,avx512bw")]
    pub(super) unsafe fn task(t: &Task, best: &mut Best) {
        let (a, start, end, packed, kept) = (t.a, t.start, t.end, t.packed, t.kept);
        let (tops, rev_v, rev_i) = (&mut best.tops, &mut best.rev_v, &mut best.rev_i);
        let count = end - start;
        let groups = count.div_ceil(GROUP);
        // The task's queries, zero-padded to whole groups.
        let mut qbuf = vec![0u8; groups * GROUP * DESCRIPTOR_SIZE];
        for (k, d) in qbuf
            .chunks_exact_mut(DESCRIPTOR_SIZE)
            .take(count)
            .enumerate()
        {
            d.copy_from_slice(a.descriptor(start + k));
        }
        let inv_a: Vec<f32> = (0..count)
            .map(|k| inv_norm(a.descriptor(start + k)))
            .collect();
        let bias: Vec<i32> = (0..count)
            .map(|k| {
                128 * a
                    .descriptor(start + k)
                    .iter()
                    .map(|&v| v as i32)
                    .sum::<i32>()
            })
            .collect();
        let mut worst: Vec<f32> = tops.iter().map(|t| t[kept - 1].1).collect();
        let cfg = TileConfig {
            palette: 1,
            start_row: 0,
            reserved: [0; 14],
            colsb: std::array::from_fn(|k| if k < 8 { 64 } else { 0 }),
            rows: std::array::from_fn(|k| if k < 8 { 16 } else { 0 }),
        };
        asm!("ldtilecfg [{}]", in(reg) &cfg, options(nostack, readonly));
        let mut c = Products([0; 4 * 256]);
        let npad = packed.inv_norm.len();
        debug_assert_eq!(npad % GROUP, 0);
        // Features outermost: each block of 32 is read once per task, and every
        // query still meets the features in increasing order, every feature the
        // queries.
        for j0 in (0..npad).step_by(GROUP) {
            let b0 = packed.data.as_ptr().add(j0 * DESCRIPTOR_SIZE);
            let b1 = b0.add(BLOCK_BYTES);
            for g in 0..groups {
                let qa = qbuf.as_ptr().add(g * GROUP * DESCRIPTOR_SIZE);
                let qb = qa.add(16 * DESCRIPTOR_SIZE);
                let rows = (count - g * GROUP).min(GROUP);
                asm!(
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    "tileloadd tmm4, [{qa} + {s128}*1]",
                    "tileloadd tmm5, [{qb} + {s128}*1]",
                    "tileloadd tmm6, [{b0} + {s64}*1]",
                    "tileloadd tmm7, [{b1} + {s64}*1]",
                    "tdpbusd tmm0, tmm4, tmm6",
                    "tdpbusd tmm1, tmm4, tmm7",
                    "tdpbusd tmm2, tmm5, tmm6",
                    "tdpbusd tmm3, tmm5, tmm7",
                    "tileloadd tmm4, [{qa} + {s128}*1 + 64]",
                    "tileloadd tmm5, [{qb} + {s128}*1 + 64]",
                    "tileloadd tmm6, [{b0} + {s64}*1 + 1024]",
                    "tileloadd tmm7, [{b1} + {s64}*1 + 1024]",
                    "tdpbusd tmm0, tmm4, tmm6",
                    "tdpbusd tmm1, tmm4, tmm7",
                    "tdpbusd tmm2, tmm5, tmm6",
                    "tdpbusd tmm3, tmm5, tmm7",
                    "tilestored [{c} + {s64}*1], tmm0",
                    "tilestored [{c} + {s64}*1 + 1024], tmm1",
                    "tilestored [{c} + {s64}*1 + 2048], tmm2",
                    "tilestored [{c} + {s64}*1 + 3072], tmm3",
                    qa = in(reg) qa,
                    qb = in(reg) qb,
                    b0 = in(reg) b0,
                    b1 = in(reg) b1,
                    c = in(reg) c.0.as_mut_ptr(),
                    s128 = in(reg) DESCRIPTOR_SIZE,
                    s64 = in(reg) 64usize,
                    options(nostack),
                );
                for fb in 0..2 {
                    let j = j0 + 16 * fb;
                    let inv_b = _mm512_loadu_ps(packed.inv_norm.as_ptr().add(j));
                    // Best query per feature over the block's rows, in query order
                    // (strict: the lowest query keeps ties), then one update.
                    let mut bv = _mm512_loadu_ps(rev_v.as_ptr().add(j));
                    let mut bi = _mm512_loadu_si512(rev_i.as_ptr().add(j) as *const _);
                    for r in 0..rows {
                        let q = g * GROUP + r;
                        let tile = 2 * (r / 16) + fb;
                        let prod = _mm512_loadu_si512(
                            c.0.as_ptr().add(tile * 256 + (r % 16) * 16) as *const _
                        );
                        let dot = _mm512_add_epi32(prod, _mm512_set1_epi32(bias[q]));
                        let s = _mm512_mul_ps(
                            _mm512_mul_ps(_mm512_cvtepi32_ps(dot), _mm512_set1_ps(inv_a[q])),
                            inv_b,
                        );
                        let m = _mm512_cmp_ps_mask(s, bv, _CMP_GT_OQ);
                        bv = _mm512_mask_blend_ps(m, bv, s);
                        bi = _mm512_mask_blend_epi32(m, bi, _mm512_set1_epi32((start + q) as i32));
                        // Candidates of the query: rarely anything beats the kept worst.
                        let m = _mm512_cmp_ps_mask(s, _mm512_set1_ps(worst[q]), _CMP_GT_OQ);
                        if m != 0 {
                            let mut lanes = [0f32; LANES];
                            _mm512_storeu_ps(lanes.as_mut_ptr(), s);
                            worst[q] = offer(&mut tops[q], kept, &lanes, m, j, packed.n);
                        }
                    }
                    _mm512_storeu_ps(rev_v.as_mut_ptr().add(j), bv);
                    _mm512_storeu_si512(rev_i.as_mut_ptr().add(j) as *mut _, bi);
                }
            }
        }
        asm!("tilerelease", options(nostack, nomem));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_descriptors(n: usize, seed: u64) -> Vec<[u8; DESCRIPTOR_SIZE]> {
        let mut s = seed;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 33) as u32
        };
        // Sparse-ish, SIFT-like: many small values, some up to 255.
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
            .collect()
    }

    fn random_features(n: usize, seed: u64) -> Features {
        crate::descriptor::tests::features(random_descriptors(n, seed))
    }

    #[test]
    fn simd_and_portable_kernels_agree_exactly() {
        // Sizes that exercise partial query tiles and feature padding, and queries
        // that repeat (ties between queries for one feature).
        let da = random_descriptors(523, 1);
        let mut db = random_descriptors(301, 2);
        db.extend_from_within(0..17);
        let mut da2 = da.clone();
        da2.extend_from_within(40..77);
        let a = crate::descriptor::tests::features(da);
        let b = crate::descriptor::tests::features(db);
        let a2 = crate::descriptor::tests::features(da2);
        for (a, b) in [(&a, &b), (&a2, &b), (&b, &a2)] {
            for kept in [2, NUM_CANDIDATES] {
                let reference = search_with(a, b, kept, Kernel::Portable);
                for kernel in [Kernel::Avx2, Kernel::Vnni, Kernel::Amx] {
                    if kernel.runs_here() {
                        assert_eq!(search_with(a, b, kept, kernel), reference, "{kernel:?}");
                    }
                }
            }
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
