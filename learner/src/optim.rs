//! Adam (Kingma and Ba) with gradient-norm clipping (over all variables or per group), on the variables' flat values.
//!
//! candle-nn's `AdamW` keeps its moments private (a checkpoint could not hold them) and spends ten
//! tensor operations per variable per step, which dominates for a network this small; this one
//! works on plain slices and exposes its state.

use candle::backprop::GradStore;
use candle::{Device, Tensor, Var};
use etmapg_common::simd::widest;

/// Adam's state: the step count and both moments of every variable, in variable order.
#[derive(Debug, Clone, PartialEq)]
pub struct Adam {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub step: u64,
    pub first_moment: Vec<Vec<f32>>,
    pub second_moment: Vec<Vec<f32>>,
}

impl Adam {
    /// Zeroed moments for variables of these sizes; `eps` 1e-5 as in the PPO baselines.
    pub fn new(sizes: &[usize]) -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            step: 0,
            first_moment: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            second_moment: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One step on `vars` (the same variables, in the same order, every time) with their
    /// gradients clipped as `clip` says. A variable without a gradient is treated as having a zero
    /// gradient. Returns each clip group's gradient norm before clipping.
    pub fn step(
        &mut self,
        vars: &[Var],
        grads: &GradStore,
        lr: f64,
        clip: &Clip<'_>,
    ) -> candle::Result<Vec<f64>> {
        self.step_flat(vars, flat_gradients(vars, grads)?, lr, clip)
    }

    /// [`Adam::step`] with the gradients already flat, one entry per variable.
    pub fn step_flat(
        &mut self,
        vars: &[Var],
        flat: Vec<Option<Vec<f32>>>,
        lr: f64,
        clip: &Clip<'_>,
    ) -> candle::Result<Vec<f64>> {
        let group = |i: usize| clip.groups.get(i).copied().unwrap_or(0);
        let groups = (0..vars.len()).map(group).max().map_or(1, |g| g + 1);
        let mut sum_sq = vec![0f64; groups];
        for (i, grad) in flat.iter().enumerate() {
            if let Some(grad) = grad {
                sum_sq[group(i)] += grad
                    .iter()
                    .map(|&x| f64::from(x) * f64::from(x))
                    .sum::<f64>();
            }
        }
        let norms: Vec<f64> = sum_sq.iter().map(|s| s.sqrt()).collect();
        let global = sum_sq.iter().sum::<f64>().sqrt();
        let scale_of = |norm: f64| {
            if norm > clip.max_norm {
                clip.max_norm / (norm + 1e-6)
            } else {
                1.0
            }
        };
        let scales: Vec<f64> = if clip.separately {
            norms.iter().map(|&n| scale_of(n)).collect()
        } else {
            vec![scale_of(global); groups]
        };
        self.step += 1;
        let t = self.step as i32;
        let correction1 = 1.0 - self.beta1.powi(t);
        let correction2 = 1.0 - self.beta2.powi(t);
        for (i, (var, grad)) in vars.iter().zip(flat).enumerate() {
            let Some(grad) = grad else { continue };
            let mut theta = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let (m, v) = (&mut self.first_moment[i], &mut self.second_moment[i]);
            if grad.len() != theta.len() || m.len() != theta.len() {
                return Err(candle::Error::Msg(format!(
                    "variable {i} has {} values, its gradient {} and its moments {}",
                    theta.len(),
                    grad.len(),
                    m.len()
                )));
            }
            let (beta1, beta2, eps) = (self.beta1, self.beta2, self.eps);
            let scale = scales[group(i)];
            // Element by element, so every vector path gives the same bits (`simd`).
            widest(|| {
                let moments = m.iter_mut().zip(v.iter_mut());
                for ((theta, &g), (m, v)) in theta.iter_mut().zip(&grad).zip(moments) {
                    let g = f64::from(g) * scale;
                    let mj = beta1 * f64::from(*m) + (1.0 - beta1) * g;
                    let vj = beta2 * f64::from(*v) + (1.0 - beta2) * g * g;
                    *m = mj as f32;
                    *v = vj as f32;
                    let update = lr * (mj / correction1) / ((vj / correction2).sqrt() + eps);
                    *theta = (f64::from(*theta) - update) as f32;
                }
            });
            var.set(&Tensor::from_vec(theta, var.shape(), &Device::Cpu)?)?;
        }
        Ok(norms)
    }
}

/// How gradients are clipped: by norm, per group of variables or over all of them.
#[derive(Debug, Clone, Copy)]
pub struct Clip<'a> {
    pub max_norm: f64,
    /// The group of each variable (by index; missing entries are group 0). Norms are reported
    /// per group.
    pub groups: &'a [usize],
    /// Clip each group's norm on its own; otherwise scale all by the norm over every group.
    pub separately: bool,
}

impl Clip<'static> {
    /// One norm over every variable.
    pub fn global(max_norm: f64) -> Self {
        Self {
            max_norm,
            groups: &[],
            separately: false,
        }
    }
}

/// The gradient of each variable of `vars` as a flat vector (`None` where it has none).
pub fn flat_gradients(vars: &[Var], grads: &GradStore) -> candle::Result<Vec<Option<Vec<f32>>>> {
    vars.iter()
        .map(|var| {
            grads
                .get(var.as_tensor())
                .map(|g| g.flatten_all()?.to_vec1::<f32>())
                .transpose()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_steps_match_the_adam_formulas_and_clipping_rescales() {
        // f(w) = 0.5 * (w - 3)^2 at w = 1: gradient -2. Adam's first step moves by lr exactly
        // (m_hat = g, v_hat = g^2): w = 1 + 0.1 * 2 / (2 + 1e-5).
        let w = Var::new(&[1f32], &Device::Cpu).expect("var");
        let mut adam = Adam::new(&[1]);
        let loss = |w: &Var| {
            ((w.as_tensor() - 3.0).expect("sub").sqr().expect("sqr") * 0.5)
                .expect("mul")
                .sum_all()
                .expect("sum")
        };
        let grads = loss(&w).backward().expect("backward");
        let norm = adam
            .step(std::slice::from_ref(&w), &grads, 0.1, &Clip::global(100.0))
            .expect("step")[0];
        assert!((norm - 2.0).abs() < 1e-9);
        let w1 = w.as_tensor().to_vec1::<f32>().expect("values")[0];
        assert!(
            (f64::from(w1) - (1.0 + 0.1 * 2.0 / (2.0 + 1e-5))).abs() < 1e-6,
            "{w1}"
        );
        // Second step, by hand: g2 = w1 - 3; m = 0.9*0.1*(-2)... computed with the same formulas.
        let g1 = -2.0f64;
        let g2 = f64::from(w1) - 3.0;
        let m = 0.9 * (0.1 * g1) + 0.1 * g2;
        let v = 0.999 * (0.001 * g1 * g1) + 0.001 * g2 * g2;
        let expected = f64::from(w1)
            - 0.1 * (m / (1.0 - 0.81)) / ((v / (1.0 - 0.999f64.powi(2))).sqrt() + 1e-5);
        let grads = loss(&w).backward().expect("backward");
        adam.step(std::slice::from_ref(&w), &grads, 0.1, &Clip::global(100.0))
            .expect("step");
        let w2 = w.as_tensor().to_vec1::<f32>().expect("values")[0];
        assert!(
            (f64::from(w2) - expected).abs() < 1e-5,
            "{w2} vs {expected}"
        );

        // Clipping: a gradient of norm 5 clipped to 0.5 is scaled by 0.1 before the moments.
        let x = Var::new(&[0f32, 0.0], &Device::Cpu).expect("var");
        let mut adam = Adam::new(&[2]);
        let target = Tensor::new(&[3f32, 4.0], &Device::Cpu).expect("target");
        let grads = (x.as_tensor() - &target)
            .expect("sub")
            .sqr()
            .expect("sqr")
            .sum_all()
            .expect("sum")
            .backward()
            .expect("backward");
        // d/dx sum((x - t)^2) = 2 (x - t) = (-6, -8): norm 10.
        let norm = adam
            .step(std::slice::from_ref(&x), &grads, 0.1, &Clip::global(0.5))
            .expect("step")[0];
        assert!((norm - 10.0).abs() < 1e-6);
        let m = &adam.first_moment[0];
        assert!(
            (f64::from(m[0]) - 0.1 * (-6.0 * 0.05)).abs() < 1e-6
                && (f64::from(m[1]) - 0.1 * (-8.0 * 0.05)).abs() < 1e-6
        );
    }

    #[test]
    fn groups_clip_on_their_own_or_together() {
        // Gradients (3, 4) in group 0 (norm 5) and (0.1) in group 1 (norm 0.1), clip 0.5.
        let grads = || vec![Some(vec![3.0f32, 4.0]), Some(vec![0.1f32])];
        let first_moments = |separately: bool| {
            let vars = [
                Var::new(&[0f32, 0.0], &Device::Cpu).expect("var"),
                Var::new(&[0f32], &Device::Cpu).expect("var"),
            ];
            let mut adam = Adam::new(&[2, 1]);
            let clip = Clip {
                max_norm: 0.5,
                groups: &[0, 1],
                separately,
            };
            let norms = adam.step_flat(&vars, grads(), 0.1, &clip).expect("step");
            assert!((norms[0] - 5.0).abs() < 1e-6 && (norms[1] - 0.1).abs() < 1e-6);
            adam.first_moment.concat()
        };
        // Separately: group 0 scaled by 0.5 / 5 = 0.1, group 1 untouched; m = 0.1 * g.
        let m = first_moments(true);
        let expected = [0.1 * 0.3, 0.1 * 0.4, 0.1 * 0.1];
        assert!(
            m.iter()
                .zip(expected)
                .all(|(a, b)| (f64::from(*a) - b).abs() < 1e-6),
            "{m:?}"
        );
        // Together: the global norm sqrt(25.01) sets one scale for all.
        let scale = 0.5 / 25.01f64.sqrt();
        let m = first_moments(false);
        let expected = [0.3 * scale, 0.4 * scale, 0.01 * scale];
        assert!(
            m.iter()
                .zip(expected)
                .all(|(a, b)| (f64::from(*a) - b).abs() < 1e-6),
            "{m:?}"
        );
    }

    #[test]
    fn every_vector_path_takes_the_same_steps_bit_for_bit() {
        // 67 values: sixteen- and eight-wide loops with a remainder; three steps with clipping.
        let start: Vec<f32> = (0..67).map(|i| (i as f32 * 0.37).sin()).collect();
        let grad = |step: usize| -> Vec<f32> {
            (0..67)
                .map(|i| ((i * 7 + step * 13) as f32 * 0.11).cos() * 3.0)
                .collect()
        };
        let runs = etmapg_common::simd::on_each_path(|| {
            let w = Var::new(start.as_slice(), &Device::Cpu).expect("var");
            let mut adam = Adam::new(&[67]);
            for step in 0..3 {
                adam.step_flat(
                    std::slice::from_ref(&w),
                    vec![Some(grad(step))],
                    0.01,
                    &Clip::global(0.5),
                )
                .expect("step");
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>();
            let theta = w.as_tensor().to_vec1::<f32>().expect("values");
            (
                bits(&theta),
                bits(&adam.first_moment[0]),
                bits(&adam.second_moment[0]),
            )
        });
        let (_, plain) = &runs[0];
        assert_ne!(
            plain.0,
            start.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
        for (path, got) in &runs[1..] {
            assert!(got == plain, "{path:?} differs from the plain path");
        }
    }

    #[test]
    fn a_gradient_of_the_wrong_length_is_an_error() {
        let w = Var::new(&[1f32, 2.0], &Device::Cpu).expect("var");
        let mut adam = Adam::new(&[2]);
        let err = adam
            .step_flat(
                std::slice::from_ref(&w),
                vec![Some(vec![1.0])],
                0.1,
                &Clip::global(1.0),
            )
            .expect_err("one value for two");
        assert!(err.to_string().contains("gradient 1"), "{err}");
    }
}
