//! The reduced camera system `S dc = b` left after the Schur complement on the
//! points (Triggs et al. 2000, §6.1): stored dense, or block-sparse for sparse
//! Cholesky and preconditioned conjugate gradients.
//!
//! Only the lower triangle is stored. The block-sparse storage is compressed sparse
//! columns whose pattern is built once per solve from which parameter blocks share a
//! point (or an observation), so the symbolic Cholesky factorisation is reused across
//! iterations.

use faer::linalg::solvers::{Llt, Solve};
use faer::sparse::linalg::solvers::{Llt as SparseLlt, SymbolicLlt};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Mat, Side};
use nalgebra::{DMatrix, SMatrix};
use rayon::prelude::*;
use std::sync::Arc;

/// How the reduced camera system is solved.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinearSolver {
    /// Dense Cholesky for small or densely connected systems (up to
    /// [`SMALL_SYSTEM`] camera parameters, or up to [`DENSE_LIMIT`] when at least
    /// 30 % of the reduced matrix is non-zero), sparse Cholesky up to
    /// [`SPARSE_LIMIT`], conjugate gradients beyond.
    Auto,
    /// Dense Cholesky (faer).
    DenseCholesky,
    /// Supernodal sparse Cholesky (faer) of the block-sparse system, AMD ordering,
    /// symbolic factorisation computed once per solve.
    SparseCholesky,
    /// Conjugate gradients on the block-sparse system with a block-Jacobi
    /// preconditioner (the inverse of each camera block): memory linear in the
    /// number of non-zero blocks, for problems too large to factorise.
    ConjugateGradients,
}

/// Camera parameters up to which [`LinearSolver::Auto`] always uses dense Cholesky.
pub const SMALL_SYSTEM: usize = 500;
/// Camera parameters up to which [`LinearSolver::Auto`] uses dense Cholesky for a
/// densely connected system.
pub const DENSE_LIMIT: usize = 4000;
/// Camera parameters up to which [`LinearSolver::Auto`] uses sparse Cholesky.
pub const SPARSE_LIMIT: usize = 60_000;

impl LinearSolver {
    /// Parses `auto`, `dense`, `sparse`, `pcg` (also `cg`).
    pub fn parse(spec: &str) -> Result<Self, String> {
        match spec.to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "dense" => Ok(Self::DenseCholesky),
            "sparse" => Ok(Self::SparseCholesky),
            "pcg" | "cg" => Ok(Self::ConjugateGradients),
            _ => Err(format!(
                "unknown linear solver '{spec}' (expected auto, dense, sparse or pcg)"
            )),
        }
    }

    /// The solver used for `n` camera parameters whose reduced matrix has
    /// `lower_nnz()` non-zeros in its lower triangle (asked only when needed).
    pub fn resolve(self, n: usize, lower_nnz: impl FnOnce() -> usize) -> Self {
        if self != Self::Auto {
            return self;
        }
        if n <= SMALL_SYSTEM {
            return Self::DenseCholesky;
        }
        if n <= DENSE_LIMIT && lower_nnz() as f64 >= 0.3 * (n * (n + 1) / 2) as f64 {
            return Self::DenseCholesky;
        }
        if n <= SPARSE_LIMIT {
            Self::SparseCholesky
        } else {
            Self::ConjugateGradients
        }
    }

    /// Its name in summaries.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::DenseCholesky => "dense Cholesky",
            Self::SparseCholesky => "sparse Cholesky",
            Self::ConjugateGradients => "preconditioned conjugate gradients",
        }
    }
}

/// The widest parameter block: FULL_OPENCV's twelve intrinsics.
pub(crate) const MAXK: usize = 12;

/// The lower-triangle pattern of a block-sparse symmetric matrix in compressed
/// sparse columns. Blocks are the parameter blocks (a pose, a camera's free
/// intrinsics), identified by their first scalar index.
pub(crate) struct BlockPattern {
    n: usize,
    /// `(offset, width)` of each block, by offset.
    blocks: Vec<(usize, usize)>,
    /// Block index of each scalar index.
    block_of: Vec<usize>,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// For each block column, the blocks below the diagonal block (by index) with
    /// the position of their first row among the column's off-diagonal entries.
    below: Vec<Vec<(usize, usize)>>,
    /// Position of each diagonal entry in the values.
    diag: Vec<usize>,
}

impl BlockPattern {
    /// The pattern of blocks `blocks` (`(offset, width)`, covering `0..n` without
    /// gaps) in which the blocks of each clique (`(offset, width)` in any order: the
    /// blocks one point touches) are pairwise non-zero besides the diagonal blocks.
    ///
    /// Each block column gathers its rows from the cliques that hold it, deduplicated
    /// by a marker, so no list of every pair (a track seen in `L` views has `L²/2`)
    /// is ever stored or sorted.
    pub(crate) fn new(
        n: usize,
        mut blocks: Vec<(usize, usize)>,
        cliques: &[&[(usize, usize)]],
    ) -> Self {
        blocks.sort_unstable();
        let mut block_of = vec![0; n];
        for (b, &(off, w)) in blocks.iter().enumerate() {
            block_of[off..off + w].iter_mut().for_each(|x| *x = b);
        }
        // The cliques that hold each block, in compressed rows.
        let mut holds_start = vec![0usize; blocks.len() + 1];
        for clique in cliques {
            for &(off, _) in clique.iter() {
                holds_start[block_of[off] + 1] += 1;
            }
        }
        for b in 0..blocks.len() {
            holds_start[b + 1] += holds_start[b];
        }
        let mut fill = holds_start.clone();
        let mut holds = vec![0usize; holds_start[blocks.len()]];
        for (q, clique) in cliques.iter().enumerate() {
            for &(off, _) in clique.iter() {
                let b = block_of[off];
                holds[fill[b]] = q;
                fill[b] += 1;
            }
        }
        let mut below: Vec<Vec<(usize, usize)>> = (0..blocks.len())
            .into_par_iter()
            .map_init(
                || vec![usize::MAX; blocks.len()],
                |mark, b| {
                    let mut list = Vec::new();
                    for &q in &holds[holds_start[b]..holds_start[b + 1]] {
                        for &(off, _) in cliques[q] {
                            let a = block_of[off];
                            if a > b && mark[a] != b {
                                mark[a] = b;
                                list.push((a, 0));
                            }
                        }
                    }
                    list.sort_unstable();
                    list
                },
            )
            .collect();
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut diag = vec![0; n];
        col_ptr.push(0);
        for (b, list) in below.iter_mut().enumerate() {
            let mut prefix = 0;
            for e in list.iter_mut() {
                e.1 = prefix;
                prefix += blocks[e.0].1;
            }
            let (ob, wb) = blocks[b];
            for c in 0..wb {
                diag[ob + c] = row_idx.len();
                row_idx.extend(ob + c..ob + wb);
                for &(a, _) in list.iter() {
                    let (oa, wa) = blocks[a];
                    row_idx.extend(oa..oa + wa);
                }
                col_ptr.push(row_idx.len());
            }
        }
        Self {
            n,
            blocks,
            block_of,
            col_ptr,
            row_idx,
            below,
            diag,
        }
    }

    pub(crate) fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    fn symbolic(&self) -> SymbolicSparseColMatRef<'_, usize> {
        SymbolicSparseColMatRef::new_checked(self.n, self.n, &self.col_ptr, None, &self.row_idx)
    }

    /// `values[oa.., ob..] += scale * blk[..wa, ..wb]` for a block at or below the
    /// diagonal (`oa >= ob`, both block offsets); of a diagonal block only the lower
    /// triangle is written.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn add_block<const R: usize, const C: usize>(
        &self,
        values: &mut [f64],
        oa: usize,
        ob: usize,
        wa: usize,
        wb: usize,
        blk: &SMatrix<f64, R, C>,
        scale: f64,
    ) {
        if oa == ob {
            if wa == R && wb == C {
                // The common full-width block, in fixed-size loops (the same sums).
                for c in 0..C.min(R) {
                    let base = self.diag[ob + c];
                    let dst = &mut values[base..base + R - c];
                    let src = &blk.as_slice()[c * R + c..(c + 1) * R];
                    for (v, b) in dst.iter_mut().zip(src) {
                        *v += scale * b;
                    }
                }
                return;
            }
            for c in 0..wb {
                let base = self.diag[ob + c];
                for r in c..wa {
                    values[base + r - c] += scale * blk[(r, c)];
                }
            }
            return;
        }
        let prefix = self.prefix(oa, ob);
        self.add_block_at(values, prefix, ob, wa, wb, blk, scale);
    }

    /// Where the off-diagonal block at scalar offsets `(oa, ob)`, `oa > ob`, starts
    /// among its column's off-diagonal rows.
    pub(crate) fn prefix(&self, oa: usize, ob: usize) -> usize {
        let (a, b) = (self.block_of[oa], self.block_of[ob]);
        let list = &self.below[b];
        let k = list
            .binary_search_by_key(&a, |e| e.0)
            .expect("block pair in the pattern");
        list[k].1
    }

    /// `values[.., ob..] += scale * blk[..wa, ..wb]` for the off-diagonal block
    /// whose [`prefix`](Self::prefix) is known.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn add_block_at<const R: usize, const C: usize>(
        &self,
        values: &mut [f64],
        prefix: usize,
        ob: usize,
        wa: usize,
        wb: usize,
        blk: &SMatrix<f64, R, C>,
        scale: f64,
    ) {
        if wa == R && wb == C {
            // The common full-width block, in fixed-size loops (the same sums).
            for c in 0..C {
                let base = self.diag[ob + c] + (C - c) + prefix;
                add_column(&mut values[base..base + R], blk, c, scale);
            }
            return;
        }
        for c in 0..wb {
            let base = self.diag[ob + c] + (wb - c) + prefix;
            for (r, v) in values[base..base + wa].iter_mut().enumerate() {
                *v += scale * blk[(r, c)];
            }
        }
    }

    /// `values[block (oa, ob)] -= a b^T` for full `K x K` blocks, `oa >= ob`: the
    /// diagonal block's lower triangle, or the off-diagonal block at `prefix`
    /// (found when `None`).
    #[inline(always)]
    fn sub_outer<const K: usize>(
        &self,
        values: &mut [f64],
        prefix: Option<usize>,
        oa: usize,
        ob: usize,
        a: &SMatrix<f64, K, 3>,
        b: &SMatrix<f64, K, 3>,
    ) {
        if oa == ob {
            for c in 0..K {
                let base = self.diag[ob + c];
                let bc = [b[(c, 0)], b[(c, 1)], b[(c, 2)]];
                sub_outer_column(&mut values[base..base + K - c], a, c, bc);
            }
            return;
        }
        let prefix = prefix.unwrap_or_else(|| self.prefix(oa, ob));
        for c in 0..K {
            let base = self.diag[ob + c] + (K - c) + prefix;
            let bc = [b[(c, 0)], b[(c, 1)], b[(c, 2)]];
            sub_outer_column(&mut values[base..base + K], a, 0, bc);
        }
    }

    /// `y = S x` for the symmetric `S` whose lower triangle is `values`.
    fn mul(&self, values: &[f64], x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for j in 0..self.n {
            let (s, e) = (self.col_ptr[j], self.col_ptr[j + 1]);
            let xj = x[j];
            // The first entry of each column is its diagonal.
            y[j] += values[s] * xj;
            let mut acc = 0.0;
            for k in s + 1..e {
                let i = self.row_idx[k];
                y[i] += values[k] * xj;
                acc += values[k] * x[i];
            }
            y[j] += acc;
        }
    }

    /// The inverse of each diagonal block of `values` (its diagonal's inverse where
    /// the block is not positive definite).
    fn block_jacobi(&self, values: &[f64]) -> Vec<DMatrix<f64>> {
        self.blocks
            .iter()
            .map(|&(ob, wb)| {
                let mut m = DMatrix::zeros(wb, wb);
                for c in 0..wb {
                    for r in c..wb {
                        let v = values[self.diag[ob + c] + r - c];
                        m[(r, c)] = v;
                        m[(c, r)] = v;
                    }
                }
                match m.clone().cholesky() {
                    Some(ch) => ch.inverse(),
                    None => DMatrix::from_fn(wb, wb, |r, c| {
                        if r == c && m[(r, r)] > 0.0 {
                            1.0 / m[(r, r)]
                        } else {
                            0.0
                        }
                    }),
                }
            })
            .collect()
    }
}

/// Side of the square tiles of [`TiledMatrix`]: a pose's six parameters.
const TILE: usize = 6;

/// A dense symmetric matrix stored by its lower-triangle tiles of `TILE x TILE`
/// entries (column-major within a tile, tiles column by column). Every parameter
/// block starts a tile (a block wider than a tile takes several): the Schur
/// complement adds one block per pair of a point's parameter blocks, here into
/// 288 contiguous bytes, where column-major storage spreads it over six columns a
/// matrix height apart (on 150 cameras, six pages per block and 561 blocks per
/// point of a 33-view track). A narrower block (a camera's three intrinsics)
/// leaves the rest of its tiles unused. Entries above the diagonal are not kept,
/// except inside the diagonal tiles, where they hold whatever is added there and
/// are never read.
#[derive(Clone)]
pub(crate) struct TiledMatrix {
    n: usize,
    /// Tiles per side.
    tiles: usize,
    /// Tile row (and column) of each scalar parameter, and its place in the tile.
    tile_of: Vec<u32>,
    within: Vec<u8>,
    values: Vec<f64>,
}

impl TiledMatrix {
    /// Storage for parameter blocks `(offset, width)` that cover `0..n` in order.
    fn zeros(n: usize, blocks: &[(usize, usize)]) -> Self {
        let (mut tile_of, mut within) = (Vec::with_capacity(n), Vec::with_capacity(n));
        let mut tiles = 0;
        for &(off, w) in blocks {
            debug_assert_eq!(off, tile_of.len(), "blocks cover the parameters in order");
            for q in 0..w {
                tile_of.push((tiles + q / TILE) as u32);
                within.push((q % TILE) as u8);
            }
            tiles += w.div_ceil(TILE);
        }
        assert_eq!(tile_of.len(), n, "blocks cover the parameters");
        Self {
            n,
            tiles,
            tile_of,
            within,
            values: vec![0.0; tiles * (tiles + 1) / 2 * TILE * TILE],
        }
    }

    /// First entry of tile `(ti, tj)`, `ti >= tj`.
    #[inline(always)]
    fn tile_start(&self, ti: usize, tj: usize) -> usize {
        debug_assert!(ti >= tj);
        // Tile columns before tj hold tiles - k tiles each (k = 0..tj).
        (tj * self.tiles - tj * (tj.saturating_sub(1)) / 2 + (ti - tj)) * TILE * TILE
    }

    /// Position of entry `(i, j)` when it is stored (`None` above the diagonal
    /// tiles).
    #[inline(always)]
    fn index(&self, i: usize, j: usize) -> Option<usize> {
        let (ti, tj) = (self.tile_of[i] as usize, self.tile_of[j] as usize);
        (ti >= tj).then(|| {
            self.tile_start(ti, tj) + self.within[i] as usize + TILE * self.within[j] as usize
        })
    }

    /// `(i, j) += v` where `(i, j)` is stored (an entry above the diagonal tiles is
    /// never read, so it is dropped).
    #[inline(always)]
    fn add(&mut self, i: usize, j: usize, v: f64) {
        if let Some(k) = self.index(i, j) {
            self.values[k] += v;
        }
    }

    /// Entry `(i, j)` of the lower triangle, `i >= j`.
    #[inline(always)]
    fn get(&self, i: usize, j: usize) -> f64 {
        self.values[self.index(i, j).expect("the lower triangle")]
    }

    /// The tile that starts at entry `(oa, ob)`, when both start a tile: the tile
    /// of a block pair whose blocks are at most a tile wide.
    #[inline(always)]
    fn tile_at(&mut self, oa: usize, ob: usize) -> Option<&mut [f64; TILE * TILE]> {
        if self.within[oa] != 0 || self.within[ob] != 0 {
            return None;
        }
        let k = self.index(oa, ob)?;
        Some(
            (&mut self.values[k..k + TILE * TILE])
                .try_into()
                .expect("a whole tile"),
        )
    }

    /// The lower triangle into `m` (`n x n`), for the dense factorisation.
    fn lower_into(&self, m: &mut Mat<f64>) {
        for j in 0..self.n {
            let col = m.col_as_slice_mut(j);
            for (i, v) in col.iter_mut().enumerate().skip(j) {
                *v = self.get(i, j);
            }
        }
    }
}

/// One parameter block's column of a [`TiledMatrix`]: its tile columns, every tile
/// on and below the diagonal, borrowed apart from the other blocks' so that the
/// columns are assembled side by side, each summed in its own fixed order.
pub(crate) struct TileColumn<'a> {
    /// The block's first tile column.
    first: usize,
    /// Tiles per side of the whole matrix.
    tiles: usize,
    tile_of: &'a [u32],
    values: &'a mut [f64],
}

impl TiledMatrix {
    /// The columns of `blocks`, the parameter blocks the matrix was made for, in
    /// their order.
    pub(crate) fn block_columns(&mut self, blocks: &[(usize, usize)]) -> Vec<TileColumn<'_>> {
        let Self {
            tiles,
            tile_of,
            values,
            ..
        } = self;
        let tiles = *tiles;
        let mut rest: &mut [f64] = values;
        let mut columns = Vec::with_capacity(blocks.len());
        for &(off, w) in blocks {
            let first = tile_of[off] as usize;
            let len: usize = (first..first + w.div_ceil(TILE))
                .map(|tj| (tiles - tj) * TILE * TILE)
                .sum();
            let (mine, later) = std::mem::take(&mut rest).split_at_mut(len);
            rest = later;
            columns.push(TileColumn {
                first,
                tiles,
                tile_of,
                values: mine,
            });
        }
        debug_assert!(rest.is_empty(), "the blocks cover the matrix");
        columns
    }
}

impl TileColumn<'_> {
    /// Tile `(ti, tj)` of the column, `ti >= tj`.
    #[inline(always)]
    fn tile(&mut self, ti: usize, tj: usize) -> &mut [f64; TILE * TILE] {
        let c = tj - self.first;
        // Earlier tile columns of the block hold tiles - first - c' tiles each.
        let k =
            (c * (self.tiles - self.first) - c * c.saturating_sub(1) / 2 + (ti - tj)) * TILE * TILE;
        (&mut self.values[k..k + TILE * TILE])
            .try_into()
            .expect("a whole tile")
    }

    /// `S[block (oa, ob)] -= a[..wa] b[..wb]^T`, where `ob` (width `wb`) is this
    /// column's block and `oa >= ob`; rows of `a` and `b` beyond their widths are
    /// zero. Each entry is `s - (a0 b0 + a1 b1 + a2 b2)`, as in
    /// [`ReducedMatrix::sub_outer`].
    #[inline(always)]
    pub(crate) fn sub_outer<const K: usize>(
        &mut self,
        oa: usize,
        wa: usize,
        a: &SMatrix<f64, K, 3>,
        wb: usize,
        b: &SMatrix<f64, K, 3>,
    ) {
        let (ta, tb) = (self.tile_of[oa] as usize, self.first);
        let (a, b) = (a.as_slice(), b.as_slice());
        // Both blocks within one tile: their first six rows, read in place.
        if wa <= TILE && wb <= TILE {
            sub_outer_tile_strided::<K, K>(self.tile(ta, tb), a, b);
            return;
        }
        for rb in 0..wb.div_ceil(TILE) {
            // Within the diagonal block only the tiles on and below its diagonal.
            let first_ra = if ta == tb { rb } else { 0 };
            for ra in first_ra..wa.div_ceil(TILE) {
                let (fa, fb) = (ra * TILE, rb * TILE);
                let tile = self.tile(ta + ra, tb + rb);
                if fa + TILE <= K && fb + TILE <= K {
                    sub_outer_tile_strided::<K, K>(tile, &a[fa..], &b[fb..]);
                } else {
                    // A last tile row past K (OPENCV's eight): padded copies.
                    let (a6, b6) = (tile_rows::<K>(a, fa), tile_rows::<K>(b, fb));
                    sub_outer_tile(tile, &a6, &b6);
                }
            }
        }
    }
}

/// Rows `from..from + TILE` of a column-major `K x 3` matrix, zero past `K`.
#[inline(always)]
fn tile_rows<const K: usize>(m: &[f64], from: usize) -> [f64; TILE * 3] {
    let mut out = [0.0; TILE * 3];
    for k in 0..3 {
        for r in 0..TILE.min(K - from) {
            out[k * TILE + r] = m[k * K + from + r];
        }
    }
    out
}

/// The reduced camera system's matrix (lower triangle).
pub(crate) enum ReducedMatrix {
    Dense(TiledMatrix),
    Sparse {
        pattern: Arc<BlockPattern>,
        values: Vec<f64>,
    },
}

impl Clone for ReducedMatrix {
    fn clone(&self) -> Self {
        match self {
            Self::Dense(m) => Self::Dense(m.clone()),
            Self::Sparse { pattern, values } => Self::Sparse {
                pattern: pattern.clone(),
                values: values.clone(),
            },
        }
    }
}

/// `dst += scale * blk[.., c]` for a whole column of `R` entries, in a fixed-size
/// loop.
#[inline(always)]
fn add_column<const R: usize, const C: usize>(
    dst: &mut [f64],
    blk: &SMatrix<f64, R, C>,
    c: usize,
    scale: f64,
) {
    let dst: &mut [f64; R] = dst.try_into().expect("R entries");
    let src: &[f64; R] = blk.as_slice()[c * R..(c + 1) * R]
        .try_into()
        .expect("R entries");
    for r in 0..R {
        dst[r] += scale * src[r];
    }
}

/// `dst[r - first] -= sum_k a[(r, k)] b[k]` for rows `first..R`: one column of
/// `-a b^T`, each entry summed in the order of the matrix product.
#[inline(always)]
fn sub_outer_column<const R: usize>(
    dst: &mut [f64],
    a: &SMatrix<f64, R, 3>,
    first: usize,
    b: [f64; 3],
) {
    for (r, d) in (first..R).zip(dst) {
        *d -= a[(r, 0)] * b[0] + a[(r, 1)] * b[1] + a[(r, 2)] * b[2];
    }
}

/// `tile -= a b^T` for one `TILE x TILE` tile and `a`, `b` of `TILE x 3` (both
/// column-major), each entry `t - (a0 b0 + a1 b1 + a2 b2)` as in
/// [`sub_outer_column`]. Where the CPU has AVX it runs four rows at once: the same
/// operations in the same order (no fused multiply-add), so the same sums to the
/// last bit.
#[inline(always)]
fn sub_outer_tile(tile: &mut [f64; TILE * TILE], a: &[f64; TILE * 3], b: &[f64; TILE * 3]) {
    sub_outer_tile_strided::<TILE, TILE>(tile, a, b);
}

/// [`sub_outer_tile`] for `a` and `b` whose three columns start `SA` and `SB`
/// entries apart: six rows of column-major `SA x 3` and `SB x 3` matrices, read in
/// place.
#[inline(always)]
fn sub_outer_tile_strided<const SA: usize, const SB: usize>(
    tile: &mut [f64; TILE * TILE],
    a: &[f64],
    b: &[f64],
) {
    assert!(a.len() >= 2 * SA + TILE && b.len() >= 2 * SB + TILE);
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx") {
        // SAFETY: the CPU has AVX, checked just above; the lengths just above.
        unsafe { sub_outer_tile_avx::<SA, SB>(tile, a, b) };
        return;
    }
    sub_outer_tile_portable::<SA, SB>(tile, a, b);
}

#[inline(always)]
fn sub_outer_tile_portable<const SA: usize, const SB: usize>(
    tile: &mut [f64; TILE * TILE],
    a: &[f64],
    b: &[f64],
) {
    for c in 0..TILE {
        let (b0, b1, b2) = (b[c], b[SB + c], b[2 * SB + c]);
        for r in 0..TILE {
            tile[c * TILE + r] -= a[r] * b0 + a[SA + r] * b1 + a[2 * SA + r] * b2;
        }
    }
}

/// [`sub_outer_tile_portable`] in AVX registers: a column's first four rows in one
/// register, its last two in a half one, each entry `t - ((a0 b0 + a1 b1) + a2 b2)`
/// by separate multiplies and adds in that order, so the sums are the portable
/// code's to the last bit.
///
/// # Safety
/// The CPU has AVX, `a` holds at least `2 SA + 6` entries and `b` `2 SB + 6`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
#[inline]
unsafe fn sub_outer_tile_avx<const SA: usize, const SB: usize>(
    tile: &mut [f64; TILE * TILE],
    a: &[f64],
    b: &[f64],
) {
    use std::arch::x86_64::*;
    let (ap, bp, tp) = (a.as_ptr(), b.as_ptr(), tile.as_mut_ptr());
    // SAFETY: the loads of `a` and `b` lie within the lengths the caller
    // guarantees, those of `tile` within its 36 entries.
    unsafe {
        let lo = [
            _mm256_loadu_pd(ap),
            _mm256_loadu_pd(ap.add(SA)),
            _mm256_loadu_pd(ap.add(2 * SA)),
        ];
        let hi = [
            _mm_loadu_pd(ap.add(4)),
            _mm_loadu_pd(ap.add(SA + 4)),
            _mm_loadu_pd(ap.add(2 * SA + 4)),
        ];
        for c in 0..TILE {
            let b0 = _mm256_broadcast_sd(&*bp.add(c));
            let b1 = _mm256_broadcast_sd(&*bp.add(SB + c));
            let b2 = _mm256_broadcast_sd(&*bp.add(2 * SB + c));
            let sum = _mm256_add_pd(
                _mm256_add_pd(_mm256_mul_pd(lo[0], b0), _mm256_mul_pd(lo[1], b1)),
                _mm256_mul_pd(lo[2], b2),
            );
            let t = tp.add(c * TILE);
            _mm256_storeu_pd(t, _mm256_sub_pd(_mm256_loadu_pd(t), sum));
            let (h0, h1, h2) = (
                _mm256_castpd256_pd128(b0),
                _mm256_castpd256_pd128(b1),
                _mm256_castpd256_pd128(b2),
            );
            let sum = _mm_add_pd(
                _mm_add_pd(_mm_mul_pd(hi[0], h0), _mm_mul_pd(hi[1], h1)),
                _mm_mul_pd(hi[2], h2),
            );
            let t = t.add(4);
            _mm_storeu_pd(t, _mm_sub_pd(_mm_loadu_pd(t), sum));
        }
    }
}

/// Why a reduced system could not be solved.
pub(crate) struct NotPositiveDefinite;

impl ReducedMatrix {
    /// Dense storage for the parameter blocks `(offset, width)`, which cover
    /// `0..n` in order.
    pub(crate) fn dense(n: usize, blocks: &[(usize, usize)]) -> Self {
        Self::Dense(TiledMatrix::zeros(n, blocks))
    }

    pub(crate) fn sparse(pattern: Arc<BlockPattern>) -> Self {
        let values = vec![0.0; pattern.nnz()];
        Self::Sparse { pattern, values }
    }

    /// The dense storage, if that is how it is stored.
    pub(crate) fn as_dense_mut(&mut self) -> Option<&mut TiledMatrix> {
        match self {
            Self::Dense(m) => Some(m),
            Self::Sparse { .. } => None,
        }
    }

    /// Makes `self` a copy of `other` (same storage kind and size), reusing its memory.
    pub(crate) fn copy_from(&mut self, other: &Self) {
        match (self, other) {
            (Self::Dense(a), Self::Dense(b)) => a.values.copy_from_slice(&b.values),
            (Self::Sparse { values: a, .. }, Self::Sparse { values: b, .. }) => {
                a.copy_from_slice(b)
            }
            _ => unreachable!("copy between different storage kinds"),
        }
    }

    /// `self += other` (same storage kind and size).
    pub(crate) fn add_assign(&mut self, other: &Self) {
        match (self, other) {
            (
                Self::Dense(TiledMatrix { values: a, .. }),
                Self::Dense(TiledMatrix { values: b, .. }),
            ) => {
                for (x, y) in a.iter_mut().zip(b) {
                    *x += y;
                }
            }
            (Self::Sparse { values: a, .. }, Self::Sparse { values: b, .. }) => {
                for (x, y) in a.iter_mut().zip(b) {
                    *x += y;
                }
            }
            _ => unreachable!("sum of different storage kinds"),
        }
    }

    /// Bytes of matrix storage.
    pub(crate) fn bytes(&self) -> usize {
        8 * match self {
            Self::Dense(m) => m.values.len(),
            Self::Sparse { values, .. } => values.len(),
        }
    }

    pub(crate) fn fill_zero(&mut self) {
        match self {
            Self::Dense(m) => m.values.iter_mut().for_each(|v| *v = 0.0),
            Self::Sparse { values, .. } => values.iter_mut().for_each(|v| *v = 0.0),
        }
    }

    #[inline(always)]
    pub(crate) fn diagonal(&self, i: usize) -> f64 {
        match self {
            Self::Dense(m) => m.get(i, i),
            Self::Sparse { pattern, values } => values[pattern.diag[i]],
        }
    }

    #[inline(always)]
    pub(crate) fn add_diagonal(&mut self, i: usize, v: f64) {
        match self {
            Self::Dense(m) => m.add(i, i, v),
            Self::Sparse { pattern, values } => values[pattern.diag[i]] += v,
        }
    }

    /// Adds `scale * blk[..wa, ..wb]` at block `(oa, ob)`, `oa >= ob`.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn add_block<const R: usize, const C: usize>(
        &mut self,
        oa: usize,
        ob: usize,
        wa: usize,
        wb: usize,
        blk: &SMatrix<f64, R, C>,
        scale: f64,
    ) {
        match self {
            Self::Dense(m) => {
                if R == TILE && C == TILE {
                    if let Some(tile) = m.tile_at(oa, ob) {
                        // Blocks of at most a tile each, one tile (the same sums; the
                        // entries beyond wa x wb fall in the tile's unused part).
                        for b in 0..C {
                            add_column(&mut tile[b * TILE..(b + 1) * TILE], blk, b, scale);
                        }
                        return;
                    }
                }
                for b in 0..wb {
                    for a in 0..wa {
                        m.add(oa + a, ob + b, scale * blk[(a, b)]);
                    }
                }
            }
            Self::Sparse { pattern, values } => {
                pattern.add_block(values, oa, ob, wa, wb, blk, scale)
            }
        }
    }

    /// Adds `scale * blk[..wa, ..wb]` at the off-diagonal block of column `ob`
    /// whose [`BlockPattern::prefix`] is `prefix` (sparse storage only).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn add_block_at<const R: usize, const C: usize>(
        &mut self,
        prefix: usize,
        ob: usize,
        wa: usize,
        wb: usize,
        blk: &SMatrix<f64, R, C>,
        scale: f64,
    ) {
        match self {
            Self::Dense(_) => unreachable!("block positions exist in sparse storage only"),
            Self::Sparse { pattern, values } => {
                pattern.add_block_at(values, prefix, ob, wa, wb, blk, scale)
            }
        }
    }

    /// `S[block (oa, ob)] -= a b^T` for full `K x K` blocks, `oa >= ob`: the same
    /// entries and sums as adding `-1 * (a * b^T)` by [`Self::add_block`] or
    /// [`Self::add_block_at`], without the product's temporary. `prefix` as for
    /// `add_block_at` where known (sparse storage only).
    #[inline(always)]
    pub(crate) fn sub_outer<const K: usize>(
        &mut self,
        prefix: Option<usize>,
        oa: usize,
        ob: usize,
        a: &SMatrix<f64, K, 3>,
        b: &SMatrix<f64, K, 3>,
    ) {
        match self {
            Self::Dense(m) => {
                if K == TILE {
                    if let Some(tile) = m.tile_at(oa, ob) {
                        let (a, b) = (a.as_slice(), b.as_slice());
                        sub_outer_tile(
                            tile,
                            a.try_into().expect("6 x 3"),
                            b.try_into().expect("6 x 3"),
                        );
                        return;
                    }
                }
                for c in 0..K {
                    for r in 0..K {
                        m.add(
                            oa + r,
                            ob + c,
                            -(a[(r, 0)] * b[(c, 0)]
                                + a[(r, 1)] * b[(c, 1)]
                                + a[(r, 2)] * b[(c, 2)]),
                        );
                    }
                }
            }
            Self::Sparse { pattern, values } => pattern.sub_outer(values, prefix, oa, ob, a, b),
        }
    }

    /// `S x`.
    #[cfg(test)]
    pub(crate) fn mul(&self, x: &[f64]) -> Vec<f64> {
        let n = x.len();
        let mut y = vec![0.0; n];
        match self {
            Self::Dense(m) => {
                for j in 0..n {
                    y[j] += m.get(j, j) * x[j];
                    for i in j + 1..n {
                        y[i] += m.get(i, j) * x[j];
                        y[j] += m.get(i, j) * x[i];
                    }
                }
            }
            Self::Sparse { pattern, values } => pattern.mul(values, x, &mut y),
        }
        y
    }
}

/// Solver state kept across the iterations of one adjustment: the symbolic
/// factorisation of the sparse pattern.
#[derive(Default)]
pub(crate) struct ReducedSolver {
    symbolic: Option<SymbolicLlt<usize>>,
    /// The dense matrix factorised, reused across iterations.
    dense: Option<Mat<f64>>,
}

/// Options of the conjugate-gradient solve.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CgOptions {
    pub max_iterations: usize,
    pub tolerance: f64,
}

impl ReducedSolver {
    /// Solves `S x = b` with the chosen solver (resolved: not `Auto`).
    pub(crate) fn solve(
        &mut self,
        s: &ReducedMatrix,
        b: &[f64],
        solver: LinearSolver,
        cg: CgOptions,
    ) -> Result<Vec<f64>, NotPositiveDefinite> {
        let n = b.len();
        if n == 0 {
            return Ok(vec![]);
        }
        match (s, solver) {
            (ReducedMatrix::Dense(m), _) => {
                let dense = match &mut self.dense {
                    Some(d) if d.nrows() == n => d,
                    slot => slot.insert(Mat::zeros(n, n)),
                };
                m.lower_into(dense);
                let llt = Llt::new(dense.as_ref(), Side::Lower).map_err(|_| NotPositiveDefinite)?;
                let mut x = Mat::<f64>::from_fn(n, 1, |i, _| b[i]);
                llt.solve_in_place(x.as_mut());
                Ok((0..n).map(|i| x[(i, 0)]).collect())
            }
            (ReducedMatrix::Sparse { pattern, values }, LinearSolver::ConjugateGradients) => {
                conjugate_gradients(pattern, values, b, cg)
            }
            (ReducedMatrix::Sparse { pattern, values }, _) => {
                let symbolic = match &self.symbolic {
                    Some(s) => s.clone(),
                    None => {
                        let s = SymbolicLlt::try_new(pattern.symbolic(), Side::Lower)
                            .map_err(|_| NotPositiveDefinite)?;
                        self.symbolic = Some(s.clone());
                        s
                    }
                };
                let mat = SparseColMatRef::new(pattern.symbolic(), values);
                let llt = SparseLlt::try_new_with_symbolic(symbolic, mat, Side::Lower)
                    .map_err(|_| NotPositiveDefinite)?;
                let mut x = Mat::<f64>::from_fn(n, 1, |i, _| b[i]);
                llt.solve_in_place(x.as_mut());
                let x: Vec<f64> = (0..n).map(|i| x[(i, 0)]).collect();
                if x.iter().all(|v| v.is_finite()) {
                    Ok(x)
                } else {
                    Err(NotPositiveDefinite)
                }
            }
        }
    }
}

/// Conjugate gradients with a block-Jacobi preconditioner (Hestenes & Stiefel
/// 1952; Saad, "Iterative methods for sparse linear systems", alg. 9.1), from zero,
/// until `|r| <= tolerance |b|`.
fn conjugate_gradients(
    pattern: &BlockPattern,
    values: &[f64],
    b: &[f64],
    opt: CgOptions,
) -> Result<Vec<f64>, NotPositiveDefinite> {
    let n = b.len();
    let pre = pattern.block_jacobi(values);
    let precondition = |r: &[f64], z: &mut [f64]| {
        for (&(off, w), m) in pattern.blocks.iter().zip(&pre) {
            for i in 0..w {
                let mut acc = 0.0;
                for j in 0..w {
                    acc += m[(i, j)] * r[off + j];
                }
                z[off + i] = acc;
            }
        }
    };
    let dot = |a: &[f64], c: &[f64]| a.iter().zip(c).map(|(x, y)| x * y).sum::<f64>();
    let bnorm = dot(b, b).sqrt();
    let mut x = vec![0.0; n];
    if bnorm == 0.0 {
        return Ok(x);
    }
    let mut r = b.to_vec();
    let mut z = vec![0.0; n];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let mut q = vec![0.0; n];
    for _ in 0..opt.max_iterations {
        pattern.mul(values, &p, &mut q);
        let pq = dot(&p, &q);
        if pq.is_nan() || pq <= 0.0 {
            return Err(NotPositiveDefinite);
        }
        let alpha = rz / pq;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * q[i];
        }
        if dot(&r, &r).sqrt() <= opt.tolerance * bnorm {
            break;
        }
        precondition(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = rz_new / rz;
        rz = rz_new;
        for i in 0..n {
            p[i] = z[i] + beta * p[i];
        }
    }
    if x.iter().all(|v| v.is_finite()) {
        Ok(x)
    } else {
        Err(NotPositiveDefinite)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A number uniform in [-0.5, 0.5) from a linear congruential generator.
    fn uniform(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    }

    /// A random symmetric positive definite block matrix with the pattern of
    /// `pairs`, stored both dense and sparse.
    fn system() -> (ReducedMatrix, ReducedMatrix, Vec<f64>) {
        let blocks = vec![(0, 6), (6, 6), (12, 3), (15, 6), (21, 6)];
        let pairs = [(6, 0), (12, 0), (12, 6), (21, 15), (15, 6), (12, 21)];
        let n = 27;
        let cliques: Vec<[(usize, usize); 2]> =
            pairs.iter().map(|&(oa, ob)| [(oa, 0), (ob, 0)]).collect();
        let cliques: Vec<&[(usize, usize)]> = cliques.iter().map(|c| &c[..]).collect();
        let pattern = Arc::new(BlockPattern::new(n, blocks.clone(), &cliques));
        let mut dense = ReducedMatrix::dense(n, &blocks);
        let mut sparse = ReducedMatrix::sparse(pattern);
        let mut seed = 12345u64;
        let mut rnd = || uniform(&mut seed);
        // S = sum of J^T J over "observations" touching two blocks, plus a ridge.
        for &(oa, ob) in &pairs {
            let wa = blocks.iter().find(|b| b.0 == oa).unwrap().1;
            let wb = blocks.iter().find(|b| b.0 == ob).unwrap().1;
            let ja = SMatrix::<f64, 4, MAXK>::from_fn(|_, c| if c < wa { rnd() } else { 0.0 });
            let jb = SMatrix::<f64, 4, MAXK>::from_fn(|_, c| if c < wb { rnd() } else { 0.0 });
            let (hi, lo, jh, jl, wh, wl) = if oa > ob {
                (oa, ob, ja, jb, wa, wb)
            } else {
                (ob, oa, jb, ja, wb, wa)
            };
            for m in [&mut dense, &mut sparse] {
                m.add_block(hi, hi, wh, wh, &jh.tr_mul(&jh), 1.0);
                m.add_block(lo, lo, wl, wl, &jl.tr_mul(&jl), 1.0);
                m.add_block(hi, lo, wh, wl, &jh.tr_mul(&jl), 1.0);
            }
        }
        for i in 0..n {
            dense.add_diagonal(i, 0.1);
            sparse.add_diagonal(i, 0.1);
        }
        let b = (0..n).map(|_| rnd()).collect();
        (dense, sparse, b)
    }

    #[test]
    fn sparse_storage_and_solvers_agree_with_dense() {
        let (dense, sparse, b) = system();
        let (yd, ys) = (dense.mul(&b), sparse.mul(&b));
        let diff = yd
            .iter()
            .zip(&ys)
            .map(|(a, c)| (a - c).abs())
            .fold(0.0, f64::max);
        assert!(diff < 1e-12, "{diff}");
        let mut solver = ReducedSolver::default();
        let cg = CgOptions {
            max_iterations: 200,
            tolerance: 1e-12,
        };
        let xd = solver
            .solve(&dense, &b, LinearSolver::DenseCholesky, cg)
            .ok()
            .unwrap();
        for kind in [
            LinearSolver::SparseCholesky,
            LinearSolver::ConjugateGradients,
        ] {
            // Twice: the second sparse solve reuses the symbolic factorisation.
            for _ in 0..2 {
                let x = solver.solve(&sparse, &b, kind, cg).ok().unwrap();
                let err = x
                    .iter()
                    .zip(&xd)
                    .map(|(a, c)| (a - c).abs())
                    .fold(0.0, f64::max);
                assert!(err < 1e-9, "{kind:?}: {err}");
            }
        }
        // Residual of the dense solution.
        let r = dense.mul(&xd);
        let res = r
            .iter()
            .zip(&b)
            .map(|(a, c)| (a - c).abs())
            .fold(0.0, f64::max);
        assert!(res < 1e-10, "{res}");
    }

    /// The dense (tiled) storage takes the Schur complement's rank-3 updates as
    /// the sparse one does, in diagonal and off-diagonal blocks, every block in
    /// its own tiles (the narrow block at 12 leaves half of its tiles unused),
    /// with the same entries to the last bit. The blocks `system` adds are eight
    /// wide, so they go entry by entry.
    #[test]
    fn outer_products_agree_between_storages() {
        let (mut dense, mut sparse, b) = system();
        let mut seed = 777u64;
        let mut rnd = || uniform(&mut seed);
        for (oa, ob) in [
            (0, 0),
            (6, 0),
            (6, 6),
            (15, 6),
            (21, 15),
            (21, 21),
            (15, 15),
        ] {
            let a = SMatrix::<f64, 6, 3>::from_fn(|_, _| rnd());
            let c = SMatrix::<f64, 6, 3>::from_fn(|_, _| rnd());
            dense.sub_outer(None, oa, ob, &a, &c);
            sparse.sub_outer(None, oa, ob, &a, &c);
        }
        // The kernel this CPU runs and the portable one give the same bits.
        let a: [f64; 18] = std::array::from_fn(|_| rnd());
        let c: [f64; 18] = std::array::from_fn(|_| rnd());
        let mut t1: [f64; 36] = std::array::from_fn(|_| rnd());
        let mut t2 = t1;
        sub_outer_tile(&mut t1, &a, &c);
        sub_outer_tile_portable::<TILE, TILE>(&mut t2, &a, &c);
        assert_eq!(t1.map(f64::to_bits), t2.map(f64::to_bits));
        // Six rows read in place from twelve-row matrices (FULL_OPENCV's blocks).
        let (a12, c12): (Vec<f64>, Vec<f64>) = (
            (0..36).map(|_| rnd()).collect(),
            (0..36).map(|_| rnd()).collect(),
        );
        for from in [0, 6] {
            let (mut t3, mut t4) = (t1, t1);
            sub_outer_tile_strided::<12, 12>(&mut t3, &a12[from..], &c12[from..]);
            sub_outer_tile_portable::<12, 12>(&mut t4, &a12[from..], &c12[from..]);
            assert_eq!(t3.map(f64::to_bits), t4.map(f64::to_bits));
            assert_ne!(t3, t1);
        }
        let (ReducedMatrix::Dense(d), ReducedMatrix::Sparse { pattern, values }) =
            (&dense, &sparse)
        else {
            unreachable!()
        };
        for j in 0..b.len() {
            for k in pattern.col_ptr[j]..pattern.col_ptr[j + 1] {
                let i = pattern.row_idx[k];
                assert_eq!(d.get(i, j).to_bits(), values[k].to_bits(), "({i}, {j})");
            }
        }
    }

    #[test]
    fn an_indefinite_system_is_reported() {
        let (_, mut sparse, b) = system();
        sparse.add_diagonal(3, -1e6);
        let mut solver = ReducedSolver::default();
        let cg = CgOptions {
            max_iterations: 200,
            tolerance: 1e-12,
        };
        assert!(solver
            .solve(&sparse, &b, LinearSolver::SparseCholesky, cg)
            .is_err());
    }

    #[test]
    fn pattern_from_cliques_holds_every_pair_and_no_other() {
        // Blocks of widths 6 and 3 in shuffled order; tracks of 1–9 blocks.
        let mut seed = 99u64;
        let mut blocks = Vec::new();
        let mut off = 0;
        for b in 0..40 {
            let w = if b % 7 == 3 { 3 } else { 6 };
            blocks.push((off, w));
            off += w;
        }
        let n = off;
        let mut shuffled = blocks.clone();
        shuffled.reverse();
        let cliques: Vec<Vec<(usize, usize)>> = (0..200)
            .map(|_| {
                let len = 1 + ((uniform(&mut seed) + 0.5) * 9.0) as usize;
                let mut c: Vec<(usize, usize)> = (0..len)
                    .map(|_| blocks[((uniform(&mut seed) + 0.5) * 40.0) as usize])
                    .collect();
                c.dedup();
                c
            })
            .collect();
        let refs: Vec<&[(usize, usize)]> = cliques.iter().map(|c| &c[..]).collect();
        let pattern = BlockPattern::new(n, shuffled, &refs);
        let mut expected = std::collections::BTreeSet::new();
        for c in &cliques {
            for &(a, _) in c {
                for &(b, _) in c {
                    if a > b {
                        expected.insert((a, b));
                    }
                }
            }
        }
        let mut found = std::collections::BTreeSet::new();
        let mut nnz = 0;
        for (lo, list) in pattern.below.iter().enumerate() {
            let (ob, wb) = pattern.blocks[lo];
            let mut prefix = 0;
            for &(hi, at) in list {
                assert_eq!(at, prefix, "rows laid out in block order");
                assert!(hi > lo);
                found.insert((pattern.blocks[hi].0, ob));
                prefix += pattern.blocks[hi].1;
            }
            nnz += wb * (wb + 1) / 2 + wb * prefix;
        }
        assert_eq!(found, expected);
        assert_eq!(pattern.nnz(), nnz);
        for &(a, b) in &expected {
            let k = pattern.below[pattern.block_of[b]]
                .iter()
                .find(|e| e.0 == pattern.block_of[a])
                .unwrap()
                .1;
            assert_eq!(pattern.prefix(a, b), k);
        }
    }

    #[test]
    fn solver_names_parse() {
        assert_eq!(
            LinearSolver::parse("pcg"),
            Ok(LinearSolver::ConjugateGradients)
        );
        assert_eq!(
            LinearSolver::parse("Sparse"),
            Ok(LinearSolver::SparseCholesky)
        );
        assert!(LinearSolver::parse("qr").is_err());
        let never = || -> usize { unreachable!() };
        assert_eq!(
            LinearSolver::Auto.resolve(100, never),
            LinearSolver::DenseCholesky
        );
        assert_eq!(
            LinearSolver::SparseCholesky.resolve(100, never),
            LinearSolver::SparseCholesky
        );
        // (parameters, lower-triangle non-zeros, expected): densely connected gives
        // dense, banded sparse, the largest PCG.
        for (n, nnz, expected) in [
            (2000, 1_500_000, LinearSolver::DenseCholesky),
            (2000, 100_000, LinearSolver::SparseCholesky),
            (5000, 12_000_000, LinearSolver::SparseCholesky),
            (100_000, 1_000_000, LinearSolver::ConjugateGradients),
        ] {
            assert_eq!(LinearSolver::Auto.resolve(n, || nnz), expected, "{n} {nnz}");
        }
    }
}
