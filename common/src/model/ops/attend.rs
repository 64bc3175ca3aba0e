//! Multi-head scaled dot-product attention over small boards as one node of candle's graph.
//!
//! As candle operations the attention of a group's queries over its board is a dozen nodes per
//! head (the heads split off by transposes, a batched product for the scores, a scale, the
//! softmax's max, difference, exponential, sum and quotient, a batched product for the mix, the
//! heads joined again), and every node's backward pass allocates and zeroes a gradient buffer.
//! The products are 3 x 16 by 16 x 3 and the like, one call of `gemm` per group and head, where
//! the call costs more than its arithmetic. This operation computes the same function over
//! `(groups, rows, heads x head_width)` tensors, without transposes, in plain loops.
//!
//! It gives the same bits as the graph, so that a model trains to the same numbers either way.
//! Every value is computed by the same IEEE operations in the same order as there:
//!
//! - A product's element, as `gemm` 0.19 computes it with its AVX2 kernels (which it runs on
//!   stable Rust wherever the processor has AVX2 and FMA): on its general path one accumulator
//!   from zero, each term added by a fused multiply-add in order along the shared dimension
//!   ([`Path::General`]); on its path for outputs of at most 256 elements whose operands are
//!   both contiguous along the shared dimension, eight lane accumulators that take every eighth
//!   term, then summed as `((l0 + l4) + (l2 + l6)) + ((l1 + l5) + (l3 + l7))`
//!   ([`Path::Lanes`]); on its matrix-vector path the first term a product and the others added
//!   by fused multiply-adds in order ([`Path::Vector`]). Which product takes which path follows
//!   from the shapes and strides candle passes (`gemm` turns a row-major destination into a
//!   column-major one by swapping the operands): with one query per group (the policy server)
//!   both products of the forward pass are matrix-vector products; with more, the gradients of
//!   the weights and of the queries take the lanes where they are small enough, the others the
//!   general path.
//! - The scale is candle's `affine`, `s * (1 / sqrt(d)) + 0`; the softmax is `candle_nn`'s
//!   (`max`, `x - max`, `exp`, a sum from zero in order, `num / den`).
//! - The backward pass is what candle's backward pass of those nodes computes: each gradient a
//!   sum into a zero (`0 + g`), the quotient's `g / den` and `-(g num) / (den den)`, the
//!   broadcasts' sums, the max's gradient to every entry equal to the max.
//!
//! [`fits`] says where that holds: with AVX2 and FMA, one query per group (the forward pass
//! only: nothing differentiates the policy server's) or at least three, at least three entries
//! (two would send some products to `gemm`'s kernel for a shared dimension of two), fewer than
//! 32 entries (from 32 candle sums in eight-lane blocks) and heads at most 512 wide (one block of
//! the shared dimension). Elsewhere the model keeps the graph. The tests compare both bit for
//! bit.

use candle::{CpuStorage, CustomOp3, Layout, Shape, Tensor};

use super::f32_contiguous;

/// Whether [`attend`] computes what candle's graph computes for `queries` queries per group over
/// `entries` entries, with heads `head_width` wide, on this processor.
pub fn fits(queries: usize, entries: usize, head_width: usize) -> bool {
    gemm_runs_fma()
        && (queries == 1 || queries >= 3)
        && (3..32).contains(&entries)
        && (3..=512).contains(&head_width)
}

/// Whether `gemm` runs its AVX2 and FMA kernels here. Checked once.
fn gemm_runs_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        static AVAILABLE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *AVAILABLE.get_or_init(|| {
            std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// The mix of the values `v` by the softmax of the scaled scores of the queries `q` against the
/// keys `k` (plus `mask`, if any), head by head: `q: (groups, queries, heads x d)`, `k`, `v:
/// (groups, entries, heads x d)`, `mask: (groups, queries, entries)` added to every head's
/// scores `-> (groups, queries, heads x d)`. Differentiable in `q`, `k` and `v` (with more than
/// one query per group). Only where [`fits`] says so.
pub fn attend(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
    mask: Option<&Tensor>,
) -> candle::Result<Tensor> {
    let (groups, queries, hidden) = q.dims3()?;
    let (_, entries, _) = k.dims3()?;
    let mask = mask
        .map(|m| m.contiguous()?.flatten_all()?.to_vec1::<f32>())
        .transpose()?;
    let shape = Dims {
        groups,
        queries,
        entries,
        heads,
        d: hidden / heads.max(1),
    };
    if heads == 0 || hidden % heads != 0 || k.dims3()? != (groups, entries, hidden) {
        return Err(candle::Error::Msg(format!(
            "attention of {heads} heads over queries {:?} and keys {:?}",
            q.dims(),
            k.dims()
        )));
    }
    if v.dims3()? != (groups, entries, hidden)
        || mask
            .as_ref()
            .is_some_and(|m| m.len() != groups * queries * entries)
    {
        return Err(candle::Error::Msg(format!(
            "attention over keys {:?} with values {:?} and a mask of {:?} elements",
            k.dims(),
            v.dims(),
            mask.as_ref().map(Vec::len)
        )));
    }
    if !fits(queries, entries, shape.d) {
        return Err(candle::Error::Msg(format!(
            "the fused attention does not compute the graph's values for {queries} queries over \
             {entries} entries with heads {} wide here",
            shape.d
        )));
    }
    q.contiguous()?
        .apply_op3(&k.contiguous()?, &v.contiguous()?, Attend { shape, mask })
}

/// The shapes of one attention.
#[derive(Debug, Clone, Copy)]
struct Dims {
    groups: usize,
    queries: usize,
    entries: usize,
    heads: usize,
    /// The width of a head.
    d: usize,
}

impl Dims {
    fn hidden(&self) -> usize {
        self.heads * self.d
    }
}

struct Attend {
    shape: Dims,
    /// `(groups, queries, entries)`, added to every head's scores.
    mask: Option<Vec<f32>>,
}

/// How `gemm` sums a product's element ([`self`] module's documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Path {
    /// One accumulator from zero, the terms in order.
    General,
    /// Eight lanes, each taking every eighth term in order, summed pairwise.
    Lanes,
    /// The first term a product, the others added in order.
    Vector,
}

impl Path {
    /// The path of a product with an output of `elements` elements whose operands are both
    /// contiguous along the shared dimension.
    fn of_contiguous(elements: usize) -> Self {
        if elements <= 256 {
            Self::Lanes
        } else {
            Self::General
        }
    }

    /// The path of a forward product with `queries` queries per group: a matrix-vector product
    /// for one.
    fn forward(queries: usize) -> Self {
        if queries == 1 {
            Self::Vector
        } else {
            Self::General
        }
    }

    /// `sum_t a[t] b[t]` as `gemm` sums it on this path.
    #[inline(always)]
    fn dot(self, a: &[f32], b: &[f32]) -> f32 {
        match self {
            Self::General => dot_in_order(a, b),
            Self::Lanes => dot_in_lanes(a, b),
            Self::Vector => dot_from_product(a, b),
        }
    }

    /// `out[c] = sum_t w_t row_t[c]` for every column, each as `gemm` sums it on this path;
    /// `lanes` a scratch of eight rows as wide as `out`.
    #[inline(always)]
    fn mix<'a>(
        self,
        terms: impl Iterator<Item = (f32, &'a [f32])>,
        lanes: &mut [f32],
        out: &mut [f32],
    ) {
        match self {
            Self::General => mix_in_order(terms, out),
            Self::Lanes => mix_in_lanes(terms, lanes, out),
            Self::Vector => mix_from_product(terms, out),
        }
    }
}

/// `sum_t a[t] b[t]` on [`Path::General`].
#[inline(always)]
fn dot_in_order(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).fold(0.0, |acc, (&a, &b)| a.mul_add(b, acc))
}

/// `sum_t a[t] b[t]` on [`Path::Vector`] (`a` not empty).
#[inline(always)]
fn dot_from_product(a: &[f32], b: &[f32]) -> f32 {
    a[1..]
        .iter()
        .zip(&b[1..])
        .fold(a[0] * b[0], |acc, (&a, &b)| a.mul_add(b, acc))
}

/// `sum_t a[t] b[t]` on [`Path::Lanes`].
#[inline(always)]
fn dot_in_lanes(a: &[f32], b: &[f32]) -> f32 {
    let mut lanes = [0f32; 8];
    for (a, b) in a.chunks(8).zip(b.chunks(8)) {
        for (lane, (&a, &b)) in lanes.iter_mut().zip(a.iter().zip(b)) {
            *lane = a.mul_add(b, *lane);
        }
    }
    sum_lanes(|l| lanes[l])
}

/// `gemm`'s sum of its eight lanes.
#[inline(always)]
fn sum_lanes(lane: impl Fn(usize) -> f32) -> f32 {
    ((lane(0) + lane(4)) + (lane(2) + lane(6))) + ((lane(1) + lane(5)) + (lane(3) + lane(7)))
}

/// `out[c] = sum_t w_t row_t[c]` for every column `c`, each on [`Path::General`] (the terms
/// `(w_t, row_t)` in order); the columns side by side, so that the loop vectorises.
#[inline(always)]
fn mix_in_order<'a>(terms: impl Iterator<Item = (f32, &'a [f32])>, out: &mut [f32]) {
    out.fill(0.0);
    for (w, row) in terms {
        for (o, &x) in out.iter_mut().zip(row) {
            *o = w.mul_add(x, *o);
        }
    }
}

/// [`mix_in_order`] on [`Path::Vector`] (at least one term).
#[inline(always)]
fn mix_from_product<'a>(mut terms: impl Iterator<Item = (f32, &'a [f32])>, out: &mut [f32]) {
    if let Some((w, row)) = terms.next() {
        for (o, &x) in out.iter_mut().zip(row) {
            *o = w * x;
        }
    }
    for (w, row) in terms {
        for (o, &x) in out.iter_mut().zip(row) {
            *o = w.mul_add(x, *o);
        }
    }
}

/// [`mix_in_order`] on [`Path::Lanes`]: term `t` into lane `t % 8`, `lanes` a scratch of eight
/// rows as wide as `out`.
#[inline(always)]
fn mix_in_lanes<'a>(
    terms: impl Iterator<Item = (f32, &'a [f32])>,
    lanes: &mut [f32],
    out: &mut [f32],
) {
    let width = out.len();
    lanes.fill(0.0);
    for (t, (w, row)) in terms.enumerate() {
        let lane = &mut lanes[(t % 8) * width..(t % 8 + 1) * width];
        for (o, &x) in lane.iter_mut().zip(row) {
            *o = w.mul_add(x, *o);
        }
    }
    for (c, o) in out.iter_mut().enumerate() {
        *o = sum_lanes(|l| lanes[l * width + c]);
    }
}

/// `0 + x` for every element: what the sum into a zeroed gradient buffer leaves (a negative zero
/// turns positive).
#[inline(always)]
fn into_zero(values: &mut [f32]) {
    for v in values {
        *v += 0.0;
    }
}

/// One group and head's softmax, row by row of `queries x entries`, and the backward pass's
/// scratch; reused from head to head.
struct Scratch {
    /// The scores, scaled and masked.
    scores: Vec<f32>,
    /// Per query, the max of its scores.
    max: Vec<f32>,
    /// `exp(score - max)`.
    num: Vec<f32>,
    /// Per query, the sum of its `num`.
    den: Vec<f32>,
    /// `num / den`.
    weights: Vec<f32>,
    /// The scores' gradient (before the scale).
    grad_scores: Vec<f32>,
    /// Eight lanes of a head's width.
    lanes: Vec<f32>,
}

impl Scratch {
    fn new(shape: &Dims) -> Self {
        let (nq, ne) = (shape.queries, shape.entries);
        Self {
            scores: vec![0.0; nq * ne],
            max: vec![0.0; nq],
            num: vec![0.0; nq * ne],
            den: vec![0.0; nq],
            weights: vec![0.0; nq * ne],
            grad_scores: vec![0.0; nq * ne],
            lanes: vec![0.0; 8 * shape.d],
        }
    }
}

impl Attend {
    /// Where head `h` of row `r` of group `g` starts in a `(groups, rows, hidden)` tensor.
    #[inline(always)]
    fn at(&self, rows: usize, g: usize, r: usize, h: usize) -> usize {
        let s = &self.shape;
        (g * rows + r) * s.hidden() + h * s.d
    }

    /// Head `h` of row `r` of group `g` of `x: (groups, rows, hidden)`.
    #[inline(always)]
    fn head<'a>(&self, x: &'a [f32], rows: usize, g: usize, r: usize, h: usize) -> &'a [f32] {
        let start = self.at(rows, g, r, h);
        &x[start..start + self.shape.d]
    }

    /// The scores and softmax of group `g` and head `h` into `scratch`.
    #[inline(always)]
    fn softmax(&self, q: &[f32], k: &[f32], g: usize, h: usize, scratch: &mut Scratch) {
        let s = self.shape;
        let (nq, ne) = (s.queries, s.entries);
        let scale = (1.0 / (s.d as f64).sqrt()) as f32;
        for i in 0..nq {
            let query = self.head(q, nq, g, i, h);
            for j in 0..ne {
                let dot = Path::forward(nq).dot(query, self.head(k, ne, g, j, h));
                let mut score = dot * scale + 0.0;
                if let Some(mask) = &self.mask {
                    score += mask[(g * nq + i) * ne + j];
                }
                scratch.scores[i * ne + j] = score;
            }
        }
        for i in 0..nq {
            let row = i * ne..(i + 1) * ne;
            let scores = &scratch.scores[row.clone()];
            let max = scores[1..].iter().fold(scores[0], |m, &x| m.max(x));
            let mut den = 0f32;
            for (e, &x) in scratch.num[row.clone()].iter_mut().zip(scores) {
                *e = (x - max).exp();
                den += *e;
            }
            for (w, &e) in scratch.weights[row.clone()]
                .iter_mut()
                .zip(&scratch.num[row])
            {
                *w = e / den;
            }
            (scratch.max[i], scratch.den[i]) = (max, den);
        }
    }

    /// The output. Compiled with AVX2 and FMA, so that `mul_add` is one instruction rather than
    /// a library call (the same value either way).
    ///
    /// # Safety
    /// The processor must have AVX2 and FMA ([`fits`] checks).
    #[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx2,fma"))]
    unsafe fn forward(&self, q: &[f32], k: &[f32], v: &[f32]) -> Vec<f32> {
        let s = self.shape;
        let (nq, ne) = (s.queries, s.entries);
        let mut out = vec![0f32; s.groups * nq * s.hidden()];
        let mut scratch = Scratch::new(&s);
        for g in 0..s.groups {
            for h in 0..s.heads {
                self.softmax(q, k, g, h, &mut scratch);
                for i in 0..nq {
                    let start = self.at(nq, g, i, h);
                    let weights = &scratch.weights[i * ne..(i + 1) * ne];
                    Path::forward(nq).mix(
                        (0..ne).map(|j| (weights[j], self.head(v, ne, g, j, h))),
                        &mut scratch.lanes,
                        &mut out[start..start + s.d],
                    );
                }
            }
        }
        out
    }

    /// The gradients of `q`, `k` and `v` from the output's `grad`, compiled as [`Self::forward`].
    ///
    /// # Safety
    /// As [`Self::forward`].
    #[cfg_attr(target_arch = "x86_64", target_feature(enable = "avx2,fma"))]
    unsafe fn backward(
        &self,
        q: &[f32],
        k: &[f32],
        v: &[f32],
        grad: &[f32],
    ) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let s = self.shape;
        let (nq, ne, d) = (s.queries, s.entries, s.d);
        let scale = (1.0 / (d as f64).sqrt()) as f32;
        let (mut grad_q, mut grad_k, mut grad_v) = (
            vec![0f32; q.len()],
            vec![0f32; k.len()],
            vec![0f32; v.len()],
        );
        let weights_path = Path::of_contiguous(nq * ne);
        let queries_path = Path::of_contiguous(nq * d);
        let mut scratch = Scratch::new(&s);
        let mut grad_num = vec![0f32; ne];
        for g in 0..s.groups {
            for h in 0..s.heads {
                self.softmax(q, k, g, h, &mut scratch);
                for i in 0..nq {
                    let row = i * ne..(i + 1) * ne;
                    let grad_out = self.head(grad, nq, g, i, h);
                    let den = scratch.den[i];
                    // The weights' gradient `grad v^T`, then the quotient `num / den` and the
                    // sum into `den`.
                    let mut grad_den = 0f32;
                    for (j, (gn, &n)) in grad_num
                        .iter_mut()
                        .zip(&scratch.num[row.clone()])
                        .enumerate()
                    {
                        let values = self.head(v, ne, g, j, h);
                        let gw = 0.0 + weights_path.dot(grad_out, values);
                        *gn = 0.0 + gw / den;
                        grad_den += 0.0 - (gw * n) / (den * den);
                    }
                    let grad_den = 0.0 + grad_den;
                    // The exponential, the difference `score - max`, the sum into the max.
                    let mut grad_max = 0f32;
                    let grad_scores = &mut scratch.grad_scores[row.clone()];
                    for ((gs, &gn), &n) in grad_scores
                        .iter_mut()
                        .zip(&grad_num)
                        .zip(&scratch.num[row.clone()])
                    {
                        let grad_diff = 0.0 + (gn + grad_den) * n;
                        *gs = 0.0 + grad_diff;
                        grad_max += 0.0 - grad_diff;
                    }
                    let grad_max = 0.0 + grad_max;
                    // The max's gradient to the entries equal to it; the mask's sum (which
                    // changes no value) and the scale.
                    for (gs, &score) in grad_scores.iter_mut().zip(&scratch.scores[row]) {
                        let at_max = f32::from(u8::from(scratch.max[i] == score));
                        *gs = 0.0 + (0.0 + (*gs + at_max * grad_max)) * scale;
                    }
                }
                let gs = &scratch.grad_scores;
                for i in 0..nq {
                    let start = self.at(nq, g, i, h);
                    let terms = (0..ne).map(|j| (gs[i * ne + j], self.head(k, ne, g, j, h)));
                    let out = &mut grad_q[start..start + d];
                    queries_path.mix(terms, &mut scratch.lanes, out);
                    into_zero(out);
                }
                for j in 0..ne {
                    let start = self.at(ne, g, j, h);
                    let out = &mut grad_k[start..start + d];
                    mix_in_order(
                        (0..nq).map(|i| (gs[i * ne + j], self.head(q, nq, g, i, h))),
                        out,
                    );
                    into_zero(out);
                    let out = &mut grad_v[start..start + d];
                    mix_in_order(
                        (0..nq)
                            .map(|i| (scratch.weights[i * ne + j], self.head(grad, nq, g, i, h))),
                        out,
                    );
                    into_zero(out);
                }
            }
        }
        (grad_q, grad_k, grad_v)
    }
}

impl CustomOp3 for Attend {
    fn name(&self) -> &'static str {
        "etmapg-attend"
    }

    fn cpu_fwd(
        &self,
        q: &CpuStorage,
        q_layout: &Layout,
        k: &CpuStorage,
        k_layout: &Layout,
        v: &CpuStorage,
        v_layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let (q, k, v) = (
            f32_contiguous(q, q_layout)?,
            f32_contiguous(k, k_layout)?,
            f32_contiguous(v, v_layout)?,
        );
        // SAFETY: `attend` builds this operation only where `fits` found AVX2 and FMA.
        let out = unsafe { self.forward(q, k, v) };
        Ok((CpuStorage::F32(out), q_layout.shape().clone()))
    }

    fn bwd(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        if self.shape.queries == 1 {
            return Err(candle::Error::Msg(
                "the fused attention of one query per group has no backward pass (its products \
                 would take gemm's other kernels)"
                    .into(),
            ));
        }
        let data = |t: &Tensor| t.contiguous()?.flatten_all()?.to_vec1::<f32>();
        let (qd, kd, vd, grad) = (data(q)?, data(k)?, data(v)?, data(grad_res)?);
        // SAFETY: as in `cpu_fwd`.
        let (grad_q, grad_k, grad_v) = unsafe { self.backward(&qd, &kd, &vd, &grad) };
        let device = q.device();
        Ok((
            Some(Tensor::from_vec(grad_q, q.shape(), device)?),
            Some(Tensor::from_vec(grad_k, k.shape(), device)?),
            Some(Tensor::from_vec(grad_v, v.shape(), device)?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use candle::Device;

    use super::*;

    fn zeros(dims: (usize, usize, usize)) -> Tensor {
        Tensor::zeros(dims, candle::DType::F32, &Device::Cpu).expect("zeros")
    }

    #[test]
    fn it_runs_only_where_it_gives_the_graphs_bits_and_refuses_shapes_that_do_not_match() {
        let here = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        assert_eq!(
            (fits(3, 3, 16), fits(1, 3, 16), fits(30, 31, 512)),
            (here, here, here)
        );
        // Two queries or two entries (a shared dimension of two), 32 entries, heads of two.
        for (queries, entries, width) in
            [(2, 3, 16), (3, 2, 16), (3, 32, 16), (3, 3, 2), (3, 3, 513)]
        {
            assert!(
                !fits(queries, entries, width),
                "{queries} {entries} {width}"
            );
        }
        if !here {
            return;
        }
        let (q, k) = (zeros((2, 3, 64)), zeros((2, 4, 64)));
        let message =
            |r: candle::Result<Tensor>| r.err().map(|e| e.to_string()).unwrap_or_default();
        assert!(message(attend(&q, &k, &k, 3, None)).contains("attention of 3 heads"));
        assert!(message(attend(&q, &k, &k, 0, None)).contains("attention of 0 heads"));
        assert!(message(attend(&q, &zeros((2, 4, 32)), &k, 4, None)).contains("keys [2, 4, 32]"));
        assert!(message(attend(&q, &k, &zeros((2, 5, 64)), 4, None)).contains("values [2, 5, 64]"));
        let mask = Tensor::zeros((2, 3, 3), candle::DType::F32, &Device::Cpu).expect("mask");
        assert!(message(attend(&q, &k, &k, 4, Some(&mask))).contains("a mask of Some(18)"));
        assert!(message(attend(&zeros((2, 2, 64)), &k, &k, 4, None)).contains("2 queries"));
        // And the shapes that fit give an output of the queries' shape.
        let out = attend(&q, &k, &k, 4, None).expect("attend");
        assert_eq!(out.dims(), &[2, 3, 64]);
    }
}
