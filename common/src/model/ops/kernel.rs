//! A matrix-product kernel sixteen lanes wide for the layers' small products, with the same bits
//! as the `gemm` crate's.
//!
//! `gemm` 0.19 runs its AVX2 kernel (eight lanes) on stable Rust even where the processor has
//! AVX-512; its AVX-512 kernels need a nightly compiler. Its products were the largest cost of
//! training (`docs/BENCHMARKS.md`). This kernel computes the same products with AVX-512 FMAs.
//!
//! It gives the same bits because it performs the same operations on every element: `gemm`'s
//! microkernel keeps one accumulator per output element, starts it at zero and adds each term
//! with a fused multiply-add, in order along the shared dimension; past a block of that
//! dimension ([`shared_block`]) it adds the block's accumulator into the output. Multiplication commutes exactly, so which operand is broadcast
//! does not matter. [`block_len`] accepts only the shapes for which `gemm` takes that path; the
//! others (very small products, matrix-vector products) stay with `gemm`. The tests
//! compare the two bit for bit over shapes that cover each boundary.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::{
    _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_mask_storeu_ps, _mm512_maskz_loadu_ps, _mm512_set1_ps,
    _mm512_setzero_ps,
};

/// The longest block of the shared dimension a product sums in one pass.
const MAX_BLOCK: usize = 512;

/// The block length along the shared dimension `k` that every product here sums in: the sum
/// over `k` runs in order within a block and the blocks' sums are added in order. For outputs of
/// at most 64 x 64 `gemm-common` 0.19 (`gemm_basic_generic`) uses blocks of 512 and a shorter
/// last one; for larger outputs it sizes the blocks from the first-level cache (its
/// `kernel_params`: `k` split into `ceil(k / kc)` equal blocks, `kc` at least 512 and larger on a
/// larger or more associative cache), so that the same product would give different bits on
/// different processors. [`super::gemm_product`] fixes those blocks at what `gemm` chooses
/// with a 32 KiB 8-way cache (`kc` = 512): `ceil(k / ceil(k / 512))`.
pub(crate) fn shared_block(m: usize, n: usize, k: usize) -> usize {
    if m <= 64 && n <= 64 {
        k.min(MAX_BLOCK)
    } else {
        k.div_ceil(k.div_ceil(MAX_BLOCK).max(1))
    }
}

/// The block length along the shared dimension `k` for an `m x n` product ([`shared_block`])
/// when `gemm` takes its general path with one accumulator per element; `None` where it does
/// otherwise. From `gemm-common` 0.19's `gemm_basic_generic`: products of at most 256 elements
/// go to a kernel that reduces horizontally, `k <= 2` and a single row or column to
/// vector-product kernels.
pub(crate) fn block_len(m: usize, n: usize, k: usize) -> Option<usize> {
    if m <= 1 || n <= 1 || m * n <= 256 || k <= 2 {
        return None;
    }
    Some(shared_block(m, n, k))
}

/// The narrowest output rows [`product`] is for: it vectorises along them, and below one vector
/// of sixteen lanes `gemm`, which vectorises along the other dimension, is faster (measured at
/// widths 2 and 5, `docs/BENCHMARKS.md`).
pub(crate) const MIN_WIDTH: usize = 16;

/// Whether [`product`] can run here: AVX-512 and FMA. Checked once.
pub(crate) fn available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVAILABLE.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// An operand read through strides: element `(i, j)` is `data[i * rows + j * cols]`.
#[derive(Clone, Copy)]
pub(crate) struct Strided<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
}

/// `out = lhs rhs`, `out` row-major `p x q`, `lhs: (p, k)` read through any strides and `rhs:
/// (k, q)` with contiguous rows (`rhs[kk * q + j]`), the sum over `k` in blocks of `block`. It
/// writes every element of `out` and reads only what it wrote.
///
/// Panics if an operand is shorter than its shape needs, or if [`available`] is false.
pub(crate) fn product(
    lhs: Strided<'_>,
    rhs: &[f32],
    out: &mut [std::mem::MaybeUninit<f32>],
    (p, q, k): (usize, usize, usize),
    block: usize,
) {
    assert!(available(), "the kernel needs AVX-512 and FMA");
    assert!(p > 0 && q > 0 && k > 0 && block > 0, "an empty product");
    let last = (p - 1) * lhs.rows + (k - 1) * lhs.cols;
    assert!(last < lhs.data.len(), "the left operand is too short");
    assert!(rhs.len() >= k * q, "the right operand is too short");
    assert!(out.len() >= p * q, "the output is too short");
    #[cfg(target_arch = "x86_64")]
    // SAFETY: the processor has the features (asserted above), and every index the kernel forms
    // is within the bounds asserted above.
    unsafe {
        product_avx512(lhs, rhs, out, (p, q, k), block);
    }
}

/// Rows of the output per tile.
#[cfg(target_arch = "x86_64")]
const TILE_ROWS: usize = 4;
/// Sixteen-lane column chunks per tile.
#[cfg(target_arch = "x86_64")]
const TILE_CHUNKS: usize = 4;
#[cfg(target_arch = "x86_64")]
const LANES: usize = 16;
/// Depths per pass over the tiles: the right operand's rows for them, at 64 columns, take 32 KiB
/// and stay in the first-level cache while every tile of the output reads them. Between passes
/// a tile's accumulators wait in the output, so each element's sum runs in the same order.
#[cfg(target_arch = "x86_64")]
const PASS_DEPTH: usize = 128;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn product_avx512(
    lhs: Strided<'_>,
    rhs: &[f32],
    out: &mut [std::mem::MaybeUninit<f32>],
    (p, q, k): (usize, usize, usize),
    block: usize,
) {
    // The blocks after the first sum into here; each is then added into the output.
    let mut later_blocks: Vec<f32> = if k > block {
        vec![0.0; p * q]
    } else {
        Vec::new()
    };
    let out = out.as_mut_ptr().cast::<f32>();
    let panel = TILE_CHUNKS * LANES;
    for col in (0..q).step_by(panel) {
        let width = (q - col).min(panel);
        let chunks = width.div_ceil(LANES);
        let tail = width - (chunks - 1) * LANES;
        let tail_mask: u16 = if tail == LANES {
            u16::MAX
        } else {
            (1 << tail) - 1
        };
        for block_start in (0..k).step_by(block) {
            let block_end = (block_start + block).min(k);
            let sums = if block_start == 0 {
                out
            } else {
                later_blocks.as_mut_ptr()
            };
            for pass_start in (block_start..block_end).step_by(PASS_DEPTH) {
                let depths = pass_start..(pass_start + PASS_DEPTH).min(block_end);
                let resume = pass_start > block_start;
                let mut row = 0;
                while row < p {
                    let rows = (p - row).min(TILE_ROWS);
                    let at = Tile {
                        row,
                        col,
                        tail_mask,
                    };
                    let d = depths.clone();
                    // SAFETY: the tile's rows, columns and depths are within the asserted shapes,
                    // and it resumes only sums an earlier pass wrote.
                    unsafe {
                        match (rows, chunks) {
                            (4, 4) => tile::<4, 4>(lhs, rhs, sums, q, at, d, resume),
                            (4, 3) => tile::<4, 3>(lhs, rhs, sums, q, at, d, resume),
                            (4, 2) => tile::<4, 2>(lhs, rhs, sums, q, at, d, resume),
                            (4, 1) => tile::<4, 1>(lhs, rhs, sums, q, at, d, resume),
                            (3, 4) => tile::<3, 4>(lhs, rhs, sums, q, at, d, resume),
                            (3, 3) => tile::<3, 3>(lhs, rhs, sums, q, at, d, resume),
                            (3, 2) => tile::<3, 2>(lhs, rhs, sums, q, at, d, resume),
                            (3, 1) => tile::<3, 1>(lhs, rhs, sums, q, at, d, resume),
                            (2, 4) => tile::<2, 4>(lhs, rhs, sums, q, at, d, resume),
                            (2, 3) => tile::<2, 3>(lhs, rhs, sums, q, at, d, resume),
                            (2, 2) => tile::<2, 2>(lhs, rhs, sums, q, at, d, resume),
                            (2, 1) => tile::<2, 1>(lhs, rhs, sums, q, at, d, resume),
                            (1, 4) => tile::<1, 4>(lhs, rhs, sums, q, at, d, resume),
                            (1, 3) => tile::<1, 3>(lhs, rhs, sums, q, at, d, resume),
                            (1, 2) => tile::<1, 2>(lhs, rhs, sums, q, at, d, resume),
                            _ => tile::<1, 1>(lhs, rhs, sums, q, at, d, resume),
                        }
                    }
                    row += rows;
                }
            }
            if block_start > 0 {
                // `gemm`'s `dst = fma(1, acc, dst)`: one rounded addition.
                for i in 0..p {
                    for j in col..col + width {
                        // SAFETY: within both `p x q` buffers; the first block wrote the output.
                        unsafe { *out.add(i * q + j) += later_blocks[i * q + j] };
                    }
                }
            }
        }
    }
}

/// Where a tile sits: its first output row and column, and the lanes of its last chunk.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Tile {
    row: usize,
    col: usize,
    tail_mask: u16,
}

/// One `R x (16 C)` tile of the sums over `depths`, from zero or, if `resume`, from the sums
/// there; written back to `sums` (row-major, `q` columns).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,fma")]
unsafe fn tile<const R: usize, const C: usize>(
    lhs: Strided<'_>,
    rhs: &[f32],
    sums: *mut f32,
    q: usize,
    at: Tile,
    depths: std::ops::Range<usize>,
    resume: bool,
) {
    let mask = |c: usize| if c + 1 == C { at.tail_mask } else { u16::MAX };
    let at_sums = |r: usize, c: usize| (at.row + r) * q + at.col + c * LANES;
    let mut acc = [[_mm512_setzero_ps(); C]; R];
    if resume {
        for (r, acc) in acc.iter_mut().enumerate() {
            for (c, acc) in acc.iter_mut().enumerate() {
                // SAFETY: within the sums, masked to the tile's columns.
                *acc = unsafe { _mm512_maskz_loadu_ps(mask(c), sums.add(at_sums(r, c))) };
            }
        }
    }
    let (lhs_ptr, rhs_ptr) = (lhs.data.as_ptr(), rhs.as_ptr());
    for kk in depths {
        // SAFETY (all loads): the caller keeps the tile's rows, columns and depths in bounds,
        // and a masked load reads only its unmasked lanes.
        let mut b = [_mm512_setzero_ps(); C];
        for (c, b) in b.iter_mut().enumerate() {
            let at_rhs = unsafe { rhs_ptr.add(kk * q + at.col + c * LANES) };
            *b = if c + 1 == C {
                unsafe { _mm512_maskz_loadu_ps(mask(c), at_rhs) }
            } else {
                unsafe { _mm512_loadu_ps(at_rhs) }
            };
        }
        for (r, acc) in acc.iter_mut().enumerate() {
            let a =
                _mm512_set1_ps(unsafe { *lhs_ptr.add((at.row + r) * lhs.rows + kk * lhs.cols) });
            for (acc, b) in acc.iter_mut().zip(&b) {
                *acc = _mm512_fmadd_ps(a, *b, *acc);
            }
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        for (c, acc) in acc.iter().enumerate() {
            // SAFETY: within the sums, masked to the tile's columns.
            unsafe { _mm512_mask_storeu_ps(sums.add(at_sums(r, c)), mask(c), *acc) };
        }
    }
}
