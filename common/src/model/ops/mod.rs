//! Fused CPU operations for candle that the small networks here spend most of their time in
//! (`docs/BENCHMARKS.md`), each with a backward pass:
//!
//! - `tanh`: candle's own calls the C library's scalar `tanhf` element by element; this one is
//!   float32 arithmetic without branches (a polynomial near 0, a polynomial `exp` elsewhere), so
//!   that the loop over a slice vectorises, sixteen lanes wide with AVX-512 or eight with AVX2
//!   where the processor has them (`crate::simd`, which the other elementwise loops here use too).
//!   It is within 3 ulps of the exactly rounded `tanh`. Its backward pass `grad * (1 - tanh^2)` is
//!   one fused loop.
//! - `add_bias`: `x + bias` over rows, whose backward sums the gradient over rows in one
//!   contiguous pass (candle's broadcast backward reduces through strides).
//! - `dense`: a whole layer, `x W^T + b` and optionally the `tanh`, as one node of the graph in
//!   place of four (matrix product, transpose, bias, tanh). Candle's backward pass allocates,
//!   zeroes and adds a gradient buffer for every argument of every node; one node with three
//!   arguments does that three times instead of six, and not at all for an input that needs no
//!   gradient. It computes what the four nodes computed, in the same order: its matrix products
//!   run in candle's `gemm` kernel or, where the processor has AVX-512, in `kernel`, which
//!   gives the same bits sixteen lanes wide.
//! - `stack`: dense layers one after another as one node, so that candle keeps no gradient of
//!   the hidden layers' outputs (each would be a zeroed buffer it adds into) and each layer's
//!   backward pass hands its input gradient straight to the layer below. The same values as the
//!   layers one by one.
//! - `attend`: AET's multi-head attention over a board (scores, softmax, mix) as one node in
//!   place of a dozen per head, its tiny products in plain loops instead of one `gemm` call per
//!   group and head; the same bits as candle's graph of it where its module says so.

pub mod attend;
mod kernel;

use candle::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor};

use crate::simd::widest;

/// `exp(-y)` for `y` in [0.8, 18], with a relative error below 2e-7: `y = n ln 2 - r`,
/// `|r| <= ln 2 / 2`, `exp(-y) = 2^-n exp(r)` with a degree-7 Taylor polynomial for `exp(r)`.
#[inline(always)]
fn exp_neg(y: f32) -> f32 {
    // ln 2 split into a head with trailing zero bits (so `n * LN2_HI` is exact) and a tail.
    const LN2_HI: f32 = f32::from_bits(0x3f31_7200);
    const LN2_LO: f32 = f32::from_bits(0x35bf_be8e);
    // Adding 1.5 * 2^23 rounds to an integer (exact for |v| < 2^22), which then sits in the low
    // bits of the sum: no library call and no float-to-integer conversion, so it vectorises.
    const ROUNDER: f32 = 12_582_912.0;
    let t = y * std::f32::consts::LOG2_E + ROUNDER;
    let n_int = t.to_bits().wrapping_sub(ROUNDER.to_bits());
    let n = t - ROUNDER;
    let r = (n * LN2_HI - y) + n * LN2_LO;
    let mut p = 1.0 / 5_040.0; // 1/7!
    for k in (0..7).rev() {
        p = p * r + INVERSE_FACTORIALS[k];
    }
    p * f32::from_bits((127 - n_int) << 23)
}

/// 1/k! for k = 0..7.
const INVERSE_FACTORIALS: [f32; 7] = [
    1.0,
    1.0,
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
];

/// `tanh(x)`: below 0.4 its odd Taylor series to x^13 (no cancellation), elsewhere
/// `(1 - e) / (1 + e)` with `e = exp(-2|x|)`, |x| clamped to 9 (where `tanh` rounds to 1); both
/// are computed and one is selected, so the loop over a slice has no branches.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let a = x.abs().min(9.0);
    let e = exp_neg(2.0 * a);
    let far = (1.0 - e) / (1.0 + e);
    let s = a * a;
    let mut q = 21_844.0 / 6_081_075.0;
    for c in [
        -1_382.0 / 155_925.0,
        62.0 / 2_835.0,
        -17.0 / 315.0,
        2.0 / 15.0,
        -1.0 / 3.0,
    ] {
        q = q * s + c;
    }
    let near = a + a * s * q;
    let magnitude = if a < 0.4 { near } else { far };
    // `min` above turned a NaN into 9; a NaN must come out as NaN.
    let magnitude = if x.is_nan() { x } else { magnitude };
    magnitude.copysign(x)
}

/// `tanh` of every element into a new vector.
pub fn tanh_vec(input: &[f32]) -> Vec<f32> {
    let mut output = input.to_vec();
    tanh_in_place(&mut output);
    output
}

/// `tanh` of every element in place, with the widest vector unit the processor has (the same
/// bits on every path: `crate::simd`).
pub fn tanh_in_place(values: &mut [f32]) {
    widest(|| {
        for v in values.iter_mut() {
            *v = tanh(*v);
        }
    });
}

struct Tanh;

impl CustomOp1 for Tanh {
    fn name(&self) -> &'static str {
        "etmapg-tanh"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let data = f32_contiguous(storage, layout)?;
        Ok((CpuStorage::F32(tanh_vec(data)), layout.shape().clone()))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle::Result<Option<Tensor>> {
        Ok(Some(
            res.apply_op2_no_bwd(&grad_res.contiguous()?, &TanhGrad)?,
        ))
    }
}

/// `grad * (1 - y^2)` from the forward output `y` and the incoming gradient.
struct TanhGrad;

impl CustomOp2 for TanhGrad {
    fn name(&self) -> &'static str {
        "etmapg-tanh-grad"
    }

    fn cpu_fwd(
        &self,
        y: &CpuStorage,
        y_layout: &Layout,
        grad: &CpuStorage,
        grad_layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let (y, grad) = (
            f32_contiguous(y, y_layout)?,
            f32_contiguous(grad, grad_layout)?,
        );
        let values = widest(|| y.iter().zip(grad).map(|(y, g)| g * (1.0 - y * y)).collect());
        Ok((CpuStorage::F32(values), y_layout.shape().clone()))
    }
}

/// The f32 values of a contiguous storage.
fn f32_contiguous<'a>(storage: &'a CpuStorage, layout: &Layout) -> candle::Result<&'a [f32]> {
    let CpuStorage::F32(data) = storage else {
        return Err(candle::Error::Msg(
            "these operations are implemented for f32 tensors".into(),
        ));
    };
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle::Error::Msg("expected a contiguous tensor".into()))?;
    Ok(&data[start..end])
}

/// Adds `bias` to every row of `values` (rows of `bias.len()`).
fn add_bias_in_place(values: &mut [f32], bias: &[f32]) {
    widest(|| {
        for row in values.chunks_exact_mut(bias.len()) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
    });
}

/// `x + bias` for `x: (rows, width)` and `bias: (width)`.
struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "etmapg-add-bias"
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        bias: &CpuStorage,
        bias_layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let (x, bias) = (
            f32_contiguous(x, x_layout)?,
            f32_contiguous(bias, bias_layout)?,
        );
        let mut values = x.to_vec();
        add_bias_in_place(&mut values, bias);
        Ok((CpuStorage::F32(values), x_layout.shape().clone()))
    }

    fn bwd(
        &self,
        _x: &Tensor,
        bias: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>)> {
        let grad_bias = grad_res.contiguous()?.apply_op1_no_bwd(&SumRows {
            width: bias.elem_count(),
        })?;
        Ok((Some(grad_res.clone()), Some(grad_bias)))
    }
}

/// The sum over rows of a `(rows, width)` tensor.
struct SumRows {
    width: usize,
}

impl CustomOp1 for SumRows {
    fn name(&self) -> &'static str {
        "etmapg-sum-rows"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let data = f32_contiguous(storage, layout)?;
        let mut sums = vec![0f32; self.width];
        // Column by column, each sum adds its rows in order; the lanes are columns.
        widest(|| {
            for row in data.chunks_exact(self.width) {
                for (s, v) in sums.iter_mut().zip(row) {
                    *s += v;
                }
            }
        });
        Ok((CpuStorage::F32(sums), Shape::from(self.width)))
    }
}

/// `x + bias` broadcast over the rows of `x: (rows, width)`, differentiable in both.
pub fn add_bias(x: &Tensor, bias: &Tensor) -> candle::Result<Tensor> {
    x.contiguous()?.apply_op2(&bias.contiguous()?, AddBias)
}

/// One layer: `x W^T + b` for `x: (rows, inputs)`, `W: (outputs, inputs)`, `b: (outputs)`,
/// then `tanh` if `activate`.
struct Dense {
    activate: bool,
}

impl CustomOp3 for Dense {
    fn name(&self) -> &'static str {
        "etmapg-dense"
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        weight: &CpuStorage,
        weight_layout: &Layout,
        bias: &CpuStorage,
        bias_layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let (rows, inputs) = x_layout.shape().dims2()?;
        let (outputs, weight_inputs) = weight_layout.shape().dims2()?;
        let bias = f32_contiguous(bias, bias_layout)?;
        if weight_inputs != inputs || bias.len() != outputs {
            return Err(candle::Error::Msg(format!(
                "a dense layer of {outputs} x {weight_inputs} with {} biases cannot take {inputs} \
                 inputs",
                bias.len()
            )));
        }
        let x = f32_contiguous(x, x_layout)?;
        let weight = f32_contiguous(weight, weight_layout)?;
        let values = dense_forward(x, weight, bias, (rows, inputs, outputs), self.activate)?;
        Ok((CpuStorage::F32(values), Shape::from((rows, outputs))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // Data (no variable behind it) needs no gradient.
        let (grad_x, grad_weight, grad_bias) =
            dense_backward(x, weight, res, grad_res, self.activate, x.track_op())?;
        Ok((grad_x, Some(grad_weight), Some(grad_bias)))
    }
}

/// A dense layer's forward pass on contiguous data: `x W^T + b` for `x: (rows, inputs)`,
/// `W: (outputs, inputs)`, then `tanh` if `activate`.
fn dense_forward(
    x: &[f32],
    weight: &[f32],
    bias: &[f32],
    shape: (usize, usize, usize),
    activate: bool,
) -> candle::Result<Vec<f32>> {
    let (lhs, rhs, _) = LayerProduct::Forward.operands(shape, x, weight, &[]);
    let mut values = product(lhs, rhs, false)?;
    add_bias_in_place(&mut values, bias);
    if activate {
        tanh_in_place(&mut values);
    }
    Ok(values)
}

/// A dense layer's backward pass from its input `x`, its weight, its output `y` and the
/// gradient of `y`: the gradients of the input (if `input_grad`), of the weight and of the bias.
fn dense_backward(
    x: &Tensor,
    weight: &Tensor,
    y: &Tensor,
    grad_y: &Tensor,
    activate: bool,
    input_grad: bool,
) -> candle::Result<(Option<Tensor>, Tensor, Tensor)> {
    let grad_y = grad_y.contiguous()?;
    let grad = if activate {
        y.apply_op2_no_bwd(&grad_y, &TanhGrad)?
    } else {
        grad_y
    };
    let grad_x = if input_grad {
        Some(grad.apply_op2_no_bwd(weight, &DenseGrad::Input)?)
    } else {
        None
    };
    let grad_weight = grad.apply_op2_no_bwd(x, &DenseGrad::Weight)?;
    let grad_bias = grad.apply_op1_no_bwd(&SumRows {
        width: weight.dim(0)?,
    })?;
    Ok((grad_x, grad_weight, grad_bias))
}

/// A stack of dense layers as one node of the graph, over its input and its parameters packed
/// in one vector (each layer's weight, row-major, then its bias). Each layer computes what
/// [`dense`] computes. Between separate nodes candle would add each layer's input gradient into
/// a zeroed buffer of the same size before handing it on; here the backward pass hands it on
/// directly, which gives the same values (`0 + g` is `g`, a zero's sign aside) without two passes
/// over memory per layer.
struct Stack {
    /// Per layer: inputs, outputs, and whether a `tanh` follows.
    layers: Vec<(usize, usize, bool)>,
    /// The outputs of every layer but the last, kept by the forward pass for the backward pass.
    kept: std::sync::Mutex<Vec<Tensor>>,
}

impl Stack {
    /// Where each layer's weight and bias lie in the packed parameters.
    fn offsets(&self) -> Vec<(usize, usize)> {
        let mut at = 0;
        self.layers
            .iter()
            .map(|&(inputs, outputs, _)| {
                let weight = at;
                at += outputs * inputs + outputs;
                (weight, weight + outputs * inputs)
            })
            .collect()
    }

    /// The packed parameters' length.
    fn params_len(&self) -> usize {
        self.layers.iter().map(|&(i, o, _)| o * i + o).sum()
    }
}

impl CustomOp2 for Stack {
    fn name(&self) -> &'static str {
        "etmapg-stack"
    }

    fn cpu_fwd(
        &self,
        x: &CpuStorage,
        x_layout: &Layout,
        params: &CpuStorage,
        params_layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let (rows, inputs) = x_layout.shape().dims2()?;
        let params = f32_contiguous(params, params_layout)?;
        if inputs != self.layers[0].0 || params.len() != self.params_len() {
            return Err(candle::Error::Msg(format!(
                "a stack of layers of {} inputs and {} parameters cannot take {inputs} inputs and \
                 {} parameters",
                self.layers[0].0,
                self.params_len(),
                params.len()
            )));
        }
        let x = f32_contiguous(x, x_layout)?;
        let mut kept = Vec::with_capacity(self.layers.len() - 1);
        let mut output = Vec::new();
        for (l, (&(inputs, outputs, activate), (w, b))) in
            self.layers.iter().zip(self.offsets()).enumerate()
        {
            let input = if l == 0 { x } else { &output[..] };
            let next = dense_forward(
                input,
                &params[w..b],
                &params[b..b + outputs],
                (rows, inputs, outputs),
                activate,
            )?;
            let previous = std::mem::replace(&mut output, next);
            if l > 0 {
                kept.push(Tensor::from_vec(
                    previous,
                    (rows, inputs),
                    &candle::Device::Cpu,
                )?);
            }
        }
        *self.kept.lock().expect("never poisoned") = kept;
        let outputs = self.layers[self.layers.len() - 1].1;
        Ok((CpuStorage::F32(output), Shape::from((rows, outputs))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle::Result<(Option<Tensor>, Option<Tensor>)> {
        let kept = self.kept.lock().expect("never poisoned");
        let params = params.contiguous()?;
        let x = x.contiguous()?;
        let mut grad = grad_res.clone();
        let mut grads = Vec::with_capacity(2 * self.layers.len());
        let mut grad_x = None;
        for (l, (&(inputs, outputs, activate), (w, _))) in
            self.layers.iter().zip(self.offsets()).enumerate().rev()
        {
            let input = if l == 0 { &x } else { &kept[l - 1] };
            let output = if l + 1 == self.layers.len() {
                res
            } else {
                &kept[l]
            };
            let weight = params
                .narrow(0, w, outputs * inputs)?
                .reshape((outputs, inputs))?;
            let input_grad = l > 0 || x.track_op();
            let (g_x, g_w, g_b) =
                dense_backward(input, &weight, output, &grad, activate, input_grad)?;
            grads.push(g_b);
            grads.push(g_w.flatten_all()?);
            match g_x {
                Some(g) if l > 0 => grad = g,
                g => grad_x = g,
            }
        }
        grads.reverse();
        Ok((grad_x, Some(Tensor::cat(&grads, 0)?)))
    }
}

/// The gradients of a dense layer's matrix product from `grad: (rows, outputs)`: of the input,
/// `grad W` from `W: (outputs, inputs)`, and of the weight, `(x^T grad)^T` from `x: (rows, inputs)`,
/// written contiguous `(outputs, inputs)` with the product candle's `x.t().matmul(grad)` makes.
enum DenseGrad {
    Input,
    Weight,
}

impl CustomOp2 for DenseGrad {
    fn name(&self) -> &'static str {
        "etmapg-dense-grad"
    }

    fn cpu_fwd(
        &self,
        grad: &CpuStorage,
        grad_layout: &Layout,
        other: &CpuStorage,
        other_layout: &Layout,
    ) -> candle::Result<(CpuStorage, Shape)> {
        let (rows, outputs) = grad_layout.shape().dims2()?;
        let (other_rows, other_cols) = other_layout.shape().dims2()?;
        let (grad, other) = (
            f32_contiguous(grad, grad_layout)?,
            f32_contiguous(other, other_layout)?,
        );
        let (shared, expected, which, x, w) = match self {
            DenseGrad::Input => (
                outputs,
                "outputs",
                LayerProduct::InputGradient,
                &[][..],
                other,
            ),
            DenseGrad::Weight => (rows, "rows", LayerProduct::WeightGradient, other, &[][..]),
        };
        if other_rows != shared {
            return Err(candle::Error::Msg(format!(
                "a gradient of {rows} x {outputs} needs {shared} {expected} of the other operand, \
                 not {other_rows}"
            )));
        }
        let (lhs, rhs, transpose_out) = which.operands((rows, other_cols, outputs), x, w, grad);
        let shape = if transpose_out {
            (rhs.cols, lhs.rows)
        } else {
            (lhs.rows, rhs.cols)
        };
        let values = product(lhs, rhs, transpose_out)?;
        Ok((CpuStorage::F32(values), Shape::from(shape)))
    }
}

/// A matrix operand: contiguous `rows x cols` data, read as it is or as its transpose.
#[derive(Clone, Copy)]
struct Matrix<'a> {
    data: &'a [f32],
    /// Row and column strides of the matrix as read.
    row_stride: usize,
    col_stride: usize,
    /// Shape as read.
    rows: usize,
    cols: usize,
}

impl<'a> Matrix<'a> {
    fn plain(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "a {rows} x {cols} matrix");
        Self {
            data,
            row_stride: cols,
            col_stride: 1,
            rows,
            cols,
        }
    }

    /// This matrix's transpose, read from the same data.
    fn transposed_view(self) -> Self {
        Self {
            data: self.data,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
            rows: self.cols,
            cols: self.rows,
        }
    }

    /// The transpose of contiguous `rows x cols` data: a `cols x rows` matrix.
    fn transposed(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(data.len(), rows * cols, "a {rows} x {cols} matrix");
        Self {
            data,
            row_stride: 1,
            col_stride: cols,
            rows: cols,
            cols: rows,
        }
    }
}

/// `lhs rhs` into a fresh buffer, row-major, or row-major of its transpose if `transpose_out`.
/// The values are those of candle's product: it calls the kernel candle's matrix product calls
/// (`gemm`), with the same operands in the same order, or, for the shapes where that kernel
/// accumulates each element in order, [`kernel::product`], which does the same with wider
/// vectors. The buffer is not zeroed first.
fn product(lhs: Matrix<'_>, rhs: Matrix<'_>, transpose_out: bool) -> candle::Result<Vec<f32>> {
    if lhs.cols != rhs.rows {
        return Err(candle::Error::Msg(format!(
            "a product of {} x {} and {} x {} matrices",
            lhs.rows, lhs.cols, rhs.rows, rhs.cols
        )));
    }
    let (m, n, k) = (lhs.rows, rhs.cols, lhs.cols);
    if k == 0 {
        // An empty sum: zeros, which the kernels might not write.
        return Ok(vec![0.0; m * n]);
    }
    if m * n == 0 {
        return Ok(Vec::new());
    }
    // Candle's own thread count, read once rather than from the environment per product.
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    let threads = *THREADS.get_or_init(candle::utils::get_num_threads);
    match wide_block(lhs, rhs, transpose_out) {
        Some(block) if threads == 1 => Ok(wide_product(lhs, rhs, transpose_out, block)),
        _ => Ok(gemm_product(lhs, rhs, transpose_out, threads)),
    }
}

/// The block length [`product`] runs [`kernel::product`] with (on one thread), or `None` where
/// it runs `gemm`: shapes the kernel does not take, outputs narrower than
/// [`kernel::MIN_WIDTH`], or a processor without AVX-512.
fn wide_block(lhs: Matrix<'_>, rhs: Matrix<'_>, transpose_out: bool) -> Option<usize> {
    let width = if transpose_out { lhs.rows } else { rhs.cols };
    let block = kernel::block_len(lhs.rows, rhs.cols, lhs.cols)?;
    (width >= kernel::MIN_WIDTH && kernel::available()).then_some(block)
}

/// [`product`] with the `gemm` crate, on `threads` threads; shapes checked by the caller, `k` and
/// the output not empty. Where `gemm` takes its general path ([`kernel::block_len`]), the shared
/// dimension is summed in the blocks of [`kernel::shared_block`], one `gemm` call per block, each
/// adding into the output what the previous left there: `gemm` does not split a block that
/// short, so the bits do not depend on the processor's caches. Its other paths do not depend on
/// them and get the whole product in one call.
fn gemm_product(lhs: Matrix<'_>, rhs: Matrix<'_>, transpose_out: bool, threads: usize) -> Vec<f32> {
    let (m, n, k) = (lhs.rows, rhs.cols, lhs.cols);
    let block = kernel::block_len(m, n, k).unwrap_or(k);
    let mut out: Vec<f32> = Vec::with_capacity(m * n);
    let (dst_rs, dst_cs) = if transpose_out { (1, m) } else { (n, 1) };
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    for start in (0..k).step_by(block) {
        let depth = block.min(k - start);
        let first = start == 0;
        // SAFETY: the operands' shapes and strides were checked against their data (`Matrix`'s
        // constructors and the caller), and `start + depth <= k`, so the block's operands lie
        // within them; the destination has room for `m * n` elements at these strides. The
        // first block runs with `read_dst` false, in which the kernel writes every element
        // without reading any; the later ones read what the first wrote (`dst + block sum`, as
        // `gemm` adds its own blocks).
        unsafe {
            gemm::gemm(
                m,
                n,
                depth,
                out.as_mut_ptr(),
                dst_cs as isize,
                dst_rs as isize,
                !first,
                lhs.data.as_ptr().add(start * lhs.col_stride),
                lhs.col_stride as isize,
                lhs.row_stride as isize,
                rhs.data.as_ptr().add(start * rhs.row_stride),
                rhs.col_stride as isize,
                rhs.row_stride as isize,
                if first { 0.0 } else { 1.0 },
                1.0,
                false,
                false,
                false,
                parallelism,
            );
            if first {
                out.set_len(m * n);
            }
        }
    }
    out
}

/// [`product`] with [`kernel::product`]: the output row-major `p x q`, which is `lhs rhs` or,
/// if `transpose_out`, its transpose `rhs^T lhs^T`; the operand read along the output's rows is
/// copied into contiguous rows first where it is not already.
fn wide_product(lhs: Matrix<'_>, rhs: Matrix<'_>, transpose_out: bool, block: usize) -> Vec<f32> {
    let (broadcast, along, q) = if transpose_out {
        (rhs.transposed_view(), lhs.transposed_view(), lhs.rows)
    } else {
        (lhs, rhs, rhs.cols)
    };
    let (p, k) = (broadcast.rows, broadcast.cols);
    let packed;
    let rows = if along.col_stride == 1 && along.row_stride == q {
        along.data
    } else {
        // The inner loop runs along the operand's contiguous dimension.
        let mut copy = vec![0.0f32; k * q];
        let (rs, cs) = (along.row_stride, along.col_stride);
        if rs < cs {
            for j in 0..q {
                for kk in 0..k {
                    copy[kk * q + j] = along.data[kk * rs + j * cs];
                }
            }
        } else {
            for (kk, row) in copy.chunks_exact_mut(q).enumerate() {
                for (j, value) in row.iter_mut().enumerate() {
                    *value = along.data[kk * rs + j * cs];
                }
            }
        }
        packed = copy;
        &packed
    };
    let lhs = kernel::Strided {
        data: broadcast.data,
        rows: broadcast.row_stride,
        cols: broadcast.col_stride,
    };
    let mut out: Vec<f32> = Vec::with_capacity(p * q);
    kernel::product(
        lhs,
        rows,
        &mut out.spare_capacity_mut()[..p * q],
        (p, q, k),
        block,
    );
    // SAFETY: the kernel wrote all `p * q` elements.
    unsafe { out.set_len(p * q) };
    out
}

/// One of a dense layer's three matrix products (for `etmapg bench products`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LayerProduct {
    /// `x W^T`: `(rows, inputs)` by `(outputs, inputs)` transposed.
    Forward,
    /// `grad W`: `(rows, outputs)` by `(outputs, inputs)`.
    InputGradient,
    /// `(x^T grad)^T`: `(inputs, rows)` by `(rows, outputs)`, written `(outputs, inputs)`.
    WeightGradient,
}

impl LayerProduct {
    /// The product's operands, and whether its output is written transposed, from a layer of
    /// `(rows, inputs, outputs)`: `x: (rows, inputs)`, `w: (outputs, inputs)`, `grad: (rows,
    /// outputs)`; only the two it multiplies are read. Panics if one of them does not match the
    /// shape.
    fn operands<'a>(
        self,
        (rows, inputs, outputs): (usize, usize, usize),
        x: &'a [f32],
        w: &'a [f32],
        grad: &'a [f32],
    ) -> (Matrix<'a>, Matrix<'a>, bool) {
        match self {
            // `x.matmul(&w.t())`: W^T is the transposed view of W.
            LayerProduct::Forward => (
                Matrix::plain(x, rows, inputs),
                Matrix::transposed(w, outputs, inputs),
                false,
            ),
            LayerProduct::InputGradient => (
                Matrix::plain(grad, rows, outputs),
                Matrix::plain(w, outputs, inputs),
                false,
            ),
            // candle's `x.t().matmul(grad)`, written transposed so that it comes out contiguous
            // `(outputs, inputs)`.
            LayerProduct::WeightGradient => (
                Matrix::transposed(x, rows, inputs),
                Matrix::plain(grad, rows, outputs),
                true,
            ),
        }
    }
}

/// `which` product of a layer of `(rows, inputs, outputs)` from `x: (rows, inputs)`,
/// `w: (outputs, inputs)` and `grad: (rows, outputs)`, in `gemm` or, if `wide`, in the
/// sixteen-lane kernel (`None` where the kernel does not take the shape or the processor lacks
/// AVX-512); with whether training runs this product in the kernel. Panics if a slice does not
/// match the shape.
pub fn layer_product(
    which: LayerProduct,
    wide: bool,
    (rows, inputs, outputs): (usize, usize, usize),
    x: &[f32],
    w: &[f32],
    grad: &[f32],
) -> (Option<Vec<f32>>, bool) {
    assert!(rows > 0 && inputs > 0 && outputs > 0, "an empty layer");
    let (lhs, rhs, transpose_out) = which.operands((rows, inputs, outputs), x, w, grad);
    let in_training = wide_block(lhs, rhs, transpose_out).is_some();
    let values = if wide {
        kernel::block_len(lhs.rows, rhs.cols, lhs.cols)
            .filter(|_| kernel::available())
            .map(|block| wide_product(lhs, rhs, transpose_out, block))
    } else {
        Some(gemm_product(lhs, rhs, transpose_out, 1))
    };
    (values, in_training)
}

/// `x W^T + b`, then `tanh` if `activate`, differentiable in all three; `x: (rows, inputs)`.
pub fn dense(x: &Tensor, weight: &Tensor, bias: &Tensor, activate: bool) -> candle::Result<Tensor> {
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        Dense { activate },
    )
}

/// Dense layers one after another, each `x W^T + b` then `tanh` if its flag says so, as one node
/// of the graph; `layers` are `(weight, bias)` pairs, `x: (rows, inputs)`. Computes what
/// [`dense`] layer by layer computes, with the same gradients.
pub fn stack(x: &Tensor, layers: &[(&Tensor, &Tensor, bool)]) -> candle::Result<Tensor> {
    if layers.is_empty() {
        return Err(candle::Error::Msg("a stack of no layers".into()));
    }
    let mut packed = Vec::with_capacity(2 * layers.len());
    let mut shapes = Vec::with_capacity(layers.len());
    for &(weight, bias, activate) in layers {
        let (outputs, inputs) = weight.dims2()?;
        if let Some(&(_, previous, _)) = shapes.last()
            && previous != inputs
        {
            return Err(candle::Error::Msg(format!(
                "a layer of {inputs} inputs cannot follow one of {previous} outputs"
            )));
        }
        shapes.push((inputs, outputs, activate));
        packed.push(weight.flatten_all()?);
        packed.push(bias.clone());
    }
    let op = Stack {
        layers: shapes,
        kept: std::sync::Mutex::new(Vec::new()),
    };
    x.contiguous()?
        .apply_op2_arc(&Tensor::cat(&packed, 0)?, std::sync::Arc::new(Box::new(op)))
}

/// Elementwise `tanh` of an f32 tensor, differentiable.
pub fn tanh_tensor(x: &Tensor) -> candle::Result<Tensor> {
    x.contiguous()?.apply_op1(Tanh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle::{DType, Device, Var};

    /// The distance from `got` to `exact` in units of the float32 spacing at `exact`.
    fn ulps(got: f32, exact: f64) -> f64 {
        let rounded = (exact as f32).abs().max(f32::MIN_POSITIVE);
        let spacing = f64::from(f32::from_bits(rounded.to_bits() + 1) - rounded);
        (f64::from(got) - exact).abs() / spacing
    }

    #[test]
    fn is_within_three_ulps_of_the_exact_tanh() {
        let mut worst = (0f64, 0f32);
        let mut x = -25.0f64;
        while x <= 25.0 {
            let x32 = x as f32;
            let error = ulps(tanh(x32), f64::from(x32).tanh());
            if error > worst.0 {
                worst = (error, x32);
            }
            x += 0.000_097;
        }
        assert!(
            worst.0 <= 3.0,
            "worst error {} ulps at {}",
            worst.0,
            worst.1
        );
        // Exact where the value is representable or rounds away from the polynomial's error.
        for x in [0.0f32, 1e-30, -1e-8, 30.0, f32::MAX] {
            assert_eq!(tanh(x), f64::from(x).tanh() as f32, "{x}");
        }
        assert!(tanh(-0.0).is_sign_negative());
        assert!(tanh(f32::NAN).is_nan());
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert_eq!(tanh(f32::INFINITY), 1.0);
    }

    #[test]
    fn the_vectorised_loop_agrees_with_the_scalar_function_bit_for_bit() {
        // Odd lengths leave a remainder after the sixteen- and eight-wide loops; both branches
        // of `tanh` are covered. Every path this processor can run is checked, not only the one
        // `widest` picks.
        let input: Vec<f32> = (0..1_003)
            .map(|i| (i as f32 * 0.618_034).sin() * 6.0)
            .collect();
        let expected: Vec<u32> = input.iter().map(|x| tanh(*x).to_bits()).collect();
        for (path, got) in crate::simd::on_each_path(|| tanh_vec(&input)) {
            assert_eq!(got.len(), input.len());
            for ((x, y), want) in input.iter().zip(&got).zip(&expected) {
                assert_eq!(y.to_bits(), *want, "{path:?} at {x}");
            }
        }
    }

    #[test]
    fn gradient_is_one_minus_tanh_squared() {
        let values = [-2.0f32, -0.3, 0.0, 0.05, 1.7];
        let x = Var::new(&values, &Device::Cpu).expect("var");
        let y = tanh_tensor(x.as_tensor()).expect("tanh");
        let grads = y.sum_all().expect("sum").backward().expect("backward");
        let g = grads
            .get(x.as_tensor())
            .expect("gradient")
            .to_vec1::<f32>()
            .expect("values");
        for (v, g) in values.iter().zip(g) {
            let expected = 1.0 - f64::from(*v).tanh().powi(2);
            assert!(
                (f64::from(g) - expected).abs() < 1e-6,
                "{v}: {g} vs {expected}"
            );
        }
        // A non-contiguous input (a transpose) is made contiguous first.
        let m = Tensor::new(&[[0.5f32, -1.0], [2.0, 0.0]], &Device::Cpu).expect("matrix");
        let t = tanh_tensor(&m.t().expect("transpose"))
            .expect("tanh")
            .to_vec2::<f32>()
            .expect("values");
        assert_eq!(t[0][1], tanh(2.0));
    }

    #[test]
    fn add_bias_and_its_gradients() {
        let x = Var::new(&[[1f32, 2.0, 3.0], [4.0, 5.0, 6.0]], &Device::Cpu).expect("var");
        let b = Var::new(&[10f32, 20.0, 30.0], &Device::Cpu).expect("var");
        let y = add_bias(x.as_tensor(), b.as_tensor()).expect("add");
        assert_eq!(
            y.to_vec2::<f32>().expect("values"),
            [[11.0, 22.0, 33.0], [14.0, 25.0, 36.0]]
        );
        // d/dx sum(w * y) = w, d/db = column sums of w.
        let w = Tensor::new(&[[1f32, -1.0, 0.5], [2.0, 0.0, 3.0]], &Device::Cpu).expect("weights");
        let grads = (y * &w)
            .expect("mul")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("backward");
        let gx = grads
            .get(x.as_tensor())
            .expect("x gradient")
            .to_vec2::<f32>()
            .expect("values");
        let gb = grads
            .get(b.as_tensor())
            .expect("bias gradient")
            .to_vec1::<f32>()
            .expect("values");
        assert_eq!(gx, [[1.0, -1.0, 0.5], [2.0, 0.0, 3.0]]);
        assert_eq!(gb, [3.0, -1.0, 3.5]);
    }

    /// The gradients of `sum(y * weights)`, `weights` shaped as `y`.
    fn weighted_sum_backward(y: &Tensor, weights: Vec<f32>) -> candle::backprop::GradStore {
        let weights = Tensor::from_vec(weights, y.shape(), &Device::Cpu).expect("weights");
        (y * &weights)
            .expect("mul")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("backward")
    }

    /// A tensor's values, flattened.
    fn flat(t: &Tensor) -> Vec<f32> {
        t.flatten_all()
            .expect("flat")
            .to_vec1::<f32>()
            .expect("values")
    }

    /// `(y, grad x, grad W, grad b)` of `sum(y * w)`, by the fused layer or by candle's own
    /// matrix product, transpose, `add_bias` and `tanh_tensor`.
    fn layer_and_gradients(
        fused: bool,
        x_is_var: bool,
        activate: bool,
    ) -> (Vec<f32>, Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
        layer_and_gradients_of((37, 11, 6), fused, x_is_var, activate)
    }

    fn layer_and_gradients_of(
        (rows, inputs, outputs): (usize, usize, usize),
        fused: bool,
        x_is_var: bool,
        activate: bool,
    ) -> (Vec<f32>, Option<Vec<f32>>, Vec<f32>, Vec<f32>) {
        let values = |n: usize, scale: f32, phase: f32| -> Vec<f32> {
            (0..n)
                .map(|i| ((i as f32 + phase) * 0.731).sin() * scale)
                .collect()
        };
        let cpu = &Device::Cpu;
        let x_data =
            Tensor::from_vec(values(rows * inputs, 1.5, 0.3), (rows, inputs), cpu).expect("x");
        let x_var = Var::from_tensor(&x_data).expect("var");
        let x = if x_is_var {
            x_var.as_tensor().clone()
        } else {
            x_data
        };
        let w = Var::from_tensor(
            &Tensor::from_vec(values(outputs * inputs, 0.8, 1.1), (outputs, inputs), cpu)
                .expect("w"),
        )
        .expect("var");
        let b = Var::from_tensor(
            &Tensor::from_vec(values(outputs, 0.5, 2.9), outputs, cpu).expect("b"),
        )
        .expect("var");
        let y = if fused {
            dense(&x, w.as_tensor(), b.as_tensor(), activate).expect("dense")
        } else {
            let product = x.matmul(&w.as_tensor().t().expect("t")).expect("matmul");
            let y = add_bias(&product, b.as_tensor()).expect("bias");
            if activate {
                tanh_tensor(&y).expect("tanh")
            } else {
                y
            }
        };
        let grads = weighted_sum_backward(&y, values(rows * outputs, 1.0, 4.2));
        (
            flat(&y),
            grads.get(x_var.as_tensor()).map(flat),
            flat(grads.get(w.as_tensor()).expect("w gradient")),
            flat(grads.get(b.as_tensor()).expect("b gradient")),
        )
    }

    #[test]
    fn the_fused_layer_computes_what_the_separate_operations_compute() {
        for activate in [true, false] {
            let reference = layer_and_gradients(false, true, activate);
            assert_eq!(
                layer_and_gradients(true, true, activate),
                reference,
                "{activate}"
            );
            // An input that is data gets no gradient; the others are unchanged.
            let (y, grad_x, grad_w, grad_b) = layer_and_gradients(true, false, activate);
            assert_eq!(grad_x, None);
            assert_eq!((y, grad_w, grad_b), (reference.0, reference.2, reference.3));
        }
    }

    #[test]
    fn every_vector_path_gives_the_same_bits() {
        // Widths past sixteen lanes with remainders, so that the wide loops and their tails run.
        for dims in [(37, 11, 6), (70, 23, 41)] {
            for activate in [true, false] {
                let runs = crate::simd::on_each_path(|| {
                    let (y, grad_x, grad_w, grad_b) =
                        layer_and_gradients_of(dims, true, true, activate);
                    let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
                    (bits(y), grad_x.map(bits), bits(grad_w), bits(grad_b))
                });
                let (_, plain) = &runs[0];
                for (path, got) in &runs[1..] {
                    assert!(
                        got == plain,
                        "{path:?} differs from the plain path at {dims:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_wide_kernel_gives_the_bits_of_gemm_on_the_shapes_it_takes() {
        if !kernel::available() {
            eprintln!("skipped: this processor has no AVX-512, so every product runs in gemm");
            return;
        }
        let values = |n: usize, phase: f32| -> Vec<f32> {
            (0..n)
                .map(|i| ((i as f32 + phase) * 0.731).sin() * (1.0 + (i % 7) as f32))
                .collect()
        };
        // (m, n, k): the layers' products at a minibatch of 1,536 rows and a shard of 768, the
        // actor's 48 rows, heads of 5 and 2 outputs, output widths past 64 with remainders, and
        // the shared dimension at 3, 512 and past it (blocks of 512, added; past 64 x 64 outputs,
        // equal blocks of at most 512).
        let shapes = [
            (1536, 64, 21),
            (768, 64, 64),
            (768, 5, 64),
            (1536, 2, 64),
            (48, 64, 21),
            (64, 64, 1536),
            (21, 64, 768),
            (5, 64, 1000),
            (88, 64, 1536),
            (65, 64, 513),
            (64, 64, 512),
            (64, 64, 513),
            (17, 130, 33),
            (130, 17, 300),
            (3, 100, 7),
            (2, 129, 3),
        ];
        for (m, n, k) in shapes {
            let block = kernel::block_len(m, n, k).expect("a shape the kernel takes");
            let (a, b) = (values(m * k, 0.3), values(k * n, 1.9));
            for (lhs_transposed, rhs_transposed, transpose_out) in
                (0..8).map(|bits| (bits & 1 == 1, bits & 2 == 2, bits & 4 == 4))
            {
                let lhs = if lhs_transposed {
                    Matrix::transposed(&a, k, m)
                } else {
                    Matrix::plain(&a, m, k)
                };
                let rhs = if rhs_transposed {
                    Matrix::transposed(&b, n, k)
                } else {
                    Matrix::plain(&b, k, n)
                };
                let bits = |v: Vec<f32>| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
                let wide = bits(wide_product(lhs, rhs, transpose_out, block));
                let reference = bits(gemm_product(lhs, rhs, transpose_out, 1));
                let case = (m, n, k, lhs_transposed, rhs_transposed, transpose_out);
                assert_eq!(wide.len(), reference.len(), "{case:?}");
                let differing = wide.iter().zip(&reference).filter(|(w, r)| w != r).count();
                assert_eq!(differing, 0, "{differing} elements differ at {case:?}");
            }
        }
    }

    /// `lhs rhs` for row-major `lhs: (m, k)` and `rhs: (k, n)`, each element summed as the
    /// general path of `gemm` sums it: a fused multiply-add per term in order, from zero, within
    /// blocks of `block`, and the blocks' sums added in order.
    fn blocked_reference(
        lhs: &[f32],
        rhs: &[f32],
        (m, n, k): (usize, usize, usize),
        block: usize,
    ) -> Vec<f32> {
        let mut out = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut total = None;
                for start in (0..k).step_by(block) {
                    let mut acc = 0f32;
                    for kk in start..(start + block).min(k) {
                        acc = lhs[i * k + kk].mul_add(rhs[kk * n + j], acc);
                    }
                    total = Some(total.map_or(acc, |t: f32| t + acc));
                }
                out[i * n + j] = total.expect("k > 0");
            }
        }
        out
    }

    #[test]
    fn long_products_sum_in_blocks_that_do_not_depend_on_the_processor() {
        let values = |n: usize, phase: f32| -> Vec<f32> {
            (0..n)
                .map(|i| ((i as f32 + phase) * 0.731).sin() * (1.0 + (i % 7) as f32))
                .collect()
        };
        // (m, n, k, block): at most 64 x 64, blocks of 512 and a shorter last one; larger
        // outputs (a trigger head's 88 inputs, a six-agent encoder's 106), equal blocks of at
        // most 512: 1,536 rows in 3 of 512, 1,000 in 2 of 500, 1,100 in 3 of 367 and one of 366.
        for (m, n, k, block) in [
            (64, 64, 1536, 512),
            (21, 64, 1000, 512),
            (88, 64, 1536, 512),
            (64, 106, 1000, 500),
            (130, 17, 1100, 367),
            (88, 64, 512, 512),
            (88, 64, 300, 300),
        ] {
            assert_eq!(kernel::shared_block(m, n, k), block, "{m} x {n} x {k}");
            let (a, b) = (values(m * k, 0.3), values(k * n, 1.9));
            let expected = blocked_reference(&a, &b, (m, n, k), block);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
            let got =
                product(Matrix::plain(&a, m, k), Matrix::plain(&b, k, n), false).expect("product");
            assert_eq!(bits(&got), bits(&expected), "{m} x {n} x {k}");
            // Read transposed and written transposed (a weight gradient's form): the same sums.
            let (a_t, b_t) = (transpose(&a, m, k), transpose(&b, k, n));
            let got = gemm_product(
                Matrix::transposed(&a_t, k, m),
                Matrix::transposed(&b_t, n, k),
                true,
                1,
            );
            assert_eq!(
                bits(&got),
                bits(&transpose(&expected, m, n)),
                "{m} x {n} x {k}, transposed"
            );
        }
    }

    /// The transpose of row-major `(rows, cols)` data, row-major.
    fn transpose(data: &[f32], rows: usize, cols: usize) -> Vec<f32> {
        (0..cols)
            .flat_map(|j| (0..rows).map(move |i| data[i * cols + j]))
            .collect()
    }

    #[test]
    fn the_wide_kernel_leaves_to_gemm_the_shapes_gemm_reduces_otherwise() {
        // At most 256 outputs (a horizontal kernel), one row or column (matrix-vector kernels),
        // k <= 2 (an outer-product kernel).
        for (m, n, k) in [(16, 16, 64), (1, 300, 64), (300, 1, 64), (100, 100, 2)] {
            assert_eq!(kernel::block_len(m, n, k), None, "{m} x {n} x {k}");
        }
        assert_eq!(kernel::block_len(64, 64, 1536), Some(512));
        assert_eq!(kernel::block_len(65, 64, 513), Some(257));
        assert_eq!(kernel::block_len(1536, 64, 64), Some(64));
    }

    /// A stack of layers of `widths` on `rows` rows, as one [`stack`] or as [`dense`] layer by
    /// layer: its output, and the gradients of its input (when it is a variable) and of every
    /// weight and bias, of the sum of the output times fixed weights.
    #[allow(clippy::type_complexity)]
    fn stack_and_gradients(
        rows: usize,
        widths: &[usize],
        activate_last: bool,
        x_is_var: bool,
        fused: bool,
    ) -> (Vec<f32>, Option<Vec<f32>>, Vec<Vec<f32>>) {
        let values = |n: usize, scale: f32, phase: f32| -> Vec<f32> {
            (0..n)
                .map(|i| ((i as f32 + phase) * 0.613).sin() * scale)
                .collect()
        };
        let cpu = &Device::Cpu;
        let var = |data: Vec<f32>, shape: &[usize]| {
            Var::from_tensor(&Tensor::from_vec(data, shape, cpu).expect("tensor")).expect("var")
        };
        let x_var = var(values(rows * widths[0], 1.5, 0.3), &[rows, widths[0]]);
        let x = if x_is_var {
            x_var.as_tensor().clone()
        } else {
            x_var.as_tensor().detach()
        };
        let params: Vec<(Var, Var)> = widths
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                let phase = l as f32 * 1.7;
                (
                    var(values(w[1] * w[0], 0.4, 1.1 + phase), &[w[1], w[0]]),
                    var(values(w[1], 0.5, 2.9 + phase), &[w[1]]),
                )
            })
            .collect();
        let layers: Vec<(&Tensor, &Tensor, bool)> = params
            .iter()
            .enumerate()
            .map(|(l, (w, b))| {
                (
                    w.as_tensor(),
                    b.as_tensor(),
                    activate_last || l + 2 < widths.len(),
                )
            })
            .collect();
        let y = if fused {
            stack(&x, &layers).expect("stack")
        } else {
            layers.iter().fold(x, |x, &(w, b, activate)| {
                dense(&x, w, b, activate).expect("dense")
            })
        };
        let out = widths[widths.len() - 1];
        let grads = weighted_sum_backward(&y, values(rows * out, 1.0, 4.2));
        let param_grads = params
            .iter()
            .flat_map(|(w, b)| [w, b])
            .map(|v| flat(grads.get(v.as_tensor()).expect("a parameter gradient")))
            .collect();
        (
            flat(&y),
            grads.get(x_var.as_tensor()).map(flat),
            param_grads,
        )
    }

    #[test]
    fn the_stack_computes_what_its_layers_compute_one_by_one() {
        // 300 rows and 64-wide layers take the sixteen-lane kernel where the processor has it;
        // the narrow ones take `gemm`.
        for (rows, widths) in [
            (37, &[11, 6][..]),
            (37, &[11, 16, 5, 3]),
            (300, &[21, 64, 64, 1]),
        ] {
            for activate_last in [true, false] {
                let reference = stack_and_gradients(rows, widths, activate_last, true, false);
                let fused = stack_and_gradients(rows, widths, activate_last, true, true);
                let case = format!("{widths:?}, activate_last {activate_last}");
                assert_eq!(fused, reference, "{case}");
                assert!(reference.1.is_some(), "{case}: the input is a variable");
                // An input that is data gets no gradient; the rest is unchanged.
                let data = stack_and_gradients(rows, widths, activate_last, false, true);
                assert_eq!(data.1, None, "{case}");
                assert_eq!((data.0, data.2), (reference.0, reference.2), "{case}");
            }
        }
    }

    #[test]
    fn the_stack_refuses_inputs_of_another_width_layers_that_do_not_chain_and_none() {
        let cpu = &Device::Cpu;
        let x = Tensor::zeros((4, 3), DType::F32, cpu).expect("x");
        let w = Tensor::zeros((2, 5), DType::F32, cpu).expect("w");
        let b = Tensor::zeros(2, DType::F32, cpu).expect("b");
        let err = stack(&x, &[(&w, &b, true)]).expect_err("5 inputs expected, 3 given");
        assert!(err.to_string().contains("cannot take 3 inputs"), "{err}");
        assert!(stack(&x, &[]).is_err());
        let w3 = Tensor::zeros((2, 3), DType::F32, cpu).expect("w");
        let err = stack(&x, &[(&w3, &b, true), (&w3, &b, true)]).expect_err("2 outputs, 3 inputs");
        assert!(err.to_string().contains("cannot follow"), "{err}");
    }

    #[test]
    fn the_fused_layer_by_hand() {
        // x = [1, 2], W = [[0.5, -1], [2, 0]], b = [0.1, 0.2]: pre-activations -1.4 and 2.2.
        let cpu = &Device::Cpu;
        let x = Var::new(&[[1f32, 2.0]], cpu).expect("x");
        let w = Var::new(&[[0.5f32, -1.0], [2.0, 0.0]], cpu).expect("w");
        let b = Var::new(&[0.1f32, 0.2], cpu).expect("b");
        let y = dense(x.as_tensor(), w.as_tensor(), b.as_tensor(), true).expect("dense");
        let got = y.to_vec2::<f32>().expect("values");
        let (t0, t1) = ((-1.4f64).tanh(), 2.2f64.tanh());
        assert!(
            (f64::from(got[0][0]) - t0).abs() < 1e-6 && (f64::from(got[0][1]) - t1).abs() < 1e-6
        );
        // d sum(y) / d pre = 1 - tanh^2 = g; dW = g^T x, db = g, dx = g W.
        let grads = y.sum_all().expect("sum").backward().expect("backward");
        let (g0, g1) = (1.0 - t0 * t0, 1.0 - t1 * t1);
        let get = |v: &Var| {
            grads
                .get(v.as_tensor())
                .expect("gradient")
                .flatten_all()
                .expect("flat")
                .to_vec1::<f32>()
                .expect("values")
        };
        let close = |got: Vec<f32>, want: &[f64]| {
            assert_eq!(got.len(), want.len());
            for (g, w) in got.iter().zip(want) {
                assert!((f64::from(*g) - w).abs() < 1e-6, "{got:?} vs {want:?}");
            }
        };
        close(get(&w), &[g0, 2.0 * g0, g1, 2.0 * g1]);
        close(get(&b), &[g0, g1]);
        close(get(&x), &[0.5 * g0 + 2.0 * g1, -g0]);
        // No rows in, no rows out.
        let empty = Tensor::zeros((0, 2), DType::F32, cpu).expect("empty");
        let none = dense(&empty, w.as_tensor(), b.as_tensor(), true).expect("dense");
        assert_eq!(none.dims(), &[0, 2]);
        // The gradients through no rows are zeros.
        let empty_x = Var::from_tensor(&empty).expect("var");
        let grads = dense(empty_x.as_tensor(), w.as_tensor(), b.as_tensor(), true)
            .expect("dense")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("backward");
        let zeros = |v: &Var| {
            let g = grads.get(v.as_tensor()).expect("gradient");
            g.flatten_all()
                .expect("flat")
                .to_vec1::<f32>()
                .expect("values")
        };
        assert_eq!(zeros(&w), [0.0; 4]);
        assert_eq!(zeros(&b), [0.0; 2]);
        // Three inputs for a layer of two is refused, not read out of bounds.
        let wide = Tensor::zeros((1, 3), DType::F32, cpu).expect("wide");
        let err = dense(&wide, w.as_tensor(), b.as_tensor(), true).expect_err("widths differ");
        assert!(err.to_string().contains("cannot take 3 inputs"), "{err}");
    }
}
