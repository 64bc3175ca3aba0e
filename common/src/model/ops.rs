//! Two fused CPU operations for candle that the small networks here spend most of their time in
//! (`docs/BENCHMARKS.md`), each with a backward pass:
//!
//! - `tanh`: candle's own calls the C library's scalar `tanhf` element by element; this one
//!   evaluates `tanh` in float64 from a polynomial `exp` without branches, vectorised with AVX2
//!   where the processor has it, and rounds once to float32, so it is as accurate as `tanhf` and
//!   several times faster. Its backward pass `grad * (1 - tanh^2)` is one fused loop.
//! - `add_bias`: `x + bias` over rows, whose backward sums the gradient over rows in one
//!   contiguous pass (candle's broadcast backward reduces through strides).

use candle::{CpuStorage, CustomOp1, CustomOp2, Layout, Shape, Tensor};

/// `exp(-y)` for `y` in [0, 40], with a relative error below 1e-14: `y = n ln 2 - r`,
/// `|r| <= ln 2 / 2`, `exp(-y) = 2^-n exp(r)` with a degree-12 Taylor polynomial for `exp(r)`.
#[inline(always)]
fn exp_neg(y: f64) -> f64 {
    // ln 2 split into a head with trailing zero bits (so `n * LN2_HI` is exact) and a tail.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // Round to nearest by adding and subtracting 1.5 * 2^52 (exact for |v| < 2^51), which
    // needs no library call and vectorises.
    const ROUNDER: f64 = 6_755_399_441_055_744.0;
    let n = (y * std::f64::consts::LOG2_E + ROUNDER) - ROUNDER;
    let r = (n * LN2_HI - y) + n * LN2_LO;
    let mut p = 1.0 / 479_001_600.0; // 1/12!
    for k in (1..12).rev() {
        p = p * r + INVERSE_FACTORIALS[k];
    }
    let p = p * r + 1.0;
    p * f64::from_bits(((1023 - n as i64) as u64) << 52)
}

/// 1/k! for k = 0..12.
const INVERSE_FACTORIALS: [f64; 12] = [
    1.0,
    1.0,
    1.0 / 2.0,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5_040.0,
    1.0 / 40_320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
];

/// `tanh(x)`: near 0 its odd Taylor series to x^11 (no cancellation), elsewhere
/// `(1 - e) / (1 + e)` with `e = exp(-2|x|)`; both are computed and one is selected, so the loop
/// over a slice has no branches.
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let x = f64::from(x);
    let a = x.abs().min(20.0);
    let e = exp_neg(2.0 * a);
    let far = (1.0 - e) / (1.0 + e);
    let s = a * a;
    let near = a
        * (1.0
            + s * (-1.0 / 3.0
                + s * (2.0 / 15.0
                    + s * (-17.0 / 315.0 + s * (62.0 / 2_835.0 + s * (-1_382.0 / 155_925.0))))));
    let magnitude = if a < 0.1 { near } else { far };
    // `min` above turned a NaN into 20; a NaN must come out as NaN.
    let magnitude = if x.is_nan() { x } else { magnitude };
    (magnitude.copysign(x)) as f32
}

/// `output[i] = tanh(input[i])`, with AVX2 and FMA where the processor has them.
pub fn tanh_slice(input: &[f32], output: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the features the function is compiled for were just detected.
        unsafe { tanh_slice_avx2(input, output) };
        return;
    }
    tanh_slice_portable(input, output);
}

#[inline(always)]
fn tanh_slice_portable(input: &[f32], output: &mut [f32]) {
    for (out, &x) in output.iter_mut().zip(input) {
        *out = tanh(x);
    }
}

/// The same loop compiled for AVX2 and FMA, so that it vectorises four lanes wide.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tanh_slice_avx2(input: &[f32], output: &mut [f32]) {
    tanh_slice_portable(input, output);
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
        let mut values = vec![0f32; data.len()];
        tanh_slice(data, &mut values);
        Ok((CpuStorage::F32(values), layout.shape().clone()))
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
        let values = y.iter().zip(grad).map(|(y, g)| g * (1.0 - y * y)).collect();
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
        for row in values.chunks_exact_mut(bias.len()) {
            for (v, b) in row.iter_mut().zip(bias) {
                *v += b;
            }
        }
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
        for row in data.chunks_exact(self.width) {
            for (s, v) in sums.iter_mut().zip(row) {
                *s += v;
            }
        }
        Ok((CpuStorage::F32(sums), Shape::from(self.width)))
    }
}

/// `x + bias` broadcast over the rows of `x: (rows, width)`, differentiable in both.
pub fn add_bias(x: &Tensor, bias: &Tensor) -> candle::Result<Tensor> {
    x.contiguous()?.apply_op2(&bias.contiguous()?, AddBias)
}

/// Elementwise `tanh` of an f32 tensor, differentiable.
pub fn tanh_tensor(x: &Tensor) -> candle::Result<Tensor> {
    x.contiguous()?.apply_op1(Tanh)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle::{Device, Var};

    #[test]
    fn agrees_with_the_float64_tanh_to_float32_rounding() {
        let mut worst = 0f64;
        let mut x = -25.0f64;
        while x <= 25.0 {
            let reference = x.tanh();
            let got = f64::from(tanh(x as f32));
            let exact = (x as f32 as f64).tanh();
            // Half an ulp of float32 plus the float64 evaluation's own error.
            let tolerance = (reference.abs() * f64::from(f32::EPSILON) * 0.5).max(1e-45) * 1.001;
            worst = worst.max((got - exact).abs() / tolerance);
            x += 0.000_97;
        }
        assert!(worst <= 1.0, "worst error {worst} half-ulps");
        for x in [
            0.0f32,
            -0.0,
            1e-30,
            -1e-8,
            0.099_999,
            0.1,
            0.100_001,
            9.0,
            30.0,
            f32::MAX,
        ] {
            let exact = f64::from(x).tanh() as f32;
            assert_eq!(tanh(x), exact, "{x}");
        }
        assert!(tanh(f32::NAN).is_nan());
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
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
}
