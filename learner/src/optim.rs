//! Adam (Kingma and Ba) with global gradient-norm clipping, on the variables' flat values.
//!
//! candle-nn's `AdamW` keeps its moments private (a checkpoint could not hold them) and spends ten
//! tensor operations per variable per step, which dominates for a network this small; this one
//! works on plain slices and exposes its state.

use candle::backprop::GradStore;
use candle::{Device, Tensor, Var};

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
    /// gradients scaled so that the global norm is at most `max_grad_norm`. A variable without a
    /// gradient is treated as having a zero gradient. Returns the norm before clipping.
    pub fn step(
        &mut self,
        vars: &[Var],
        grads: &GradStore,
        lr: f64,
        max_grad_norm: f64,
    ) -> candle::Result<f64> {
        self.step_flat(vars, flat_gradients(vars, grads)?, lr, max_grad_norm)
    }

    /// [`Adam::step`] with the gradients already flat, one entry per variable.
    pub fn step_flat(
        &mut self,
        vars: &[Var],
        flat: Vec<Option<Vec<f32>>>,
        lr: f64,
        max_grad_norm: f64,
    ) -> candle::Result<f64> {
        let sum_sq: f64 = flat
            .iter()
            .flatten()
            .map(|g| g.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>())
            .sum();
        let norm = sum_sq.sqrt();
        let scale = if norm > max_grad_norm {
            max_grad_norm / (norm + 1e-6)
        } else {
            1.0
        };
        self.step += 1;
        let t = self.step as i32;
        let correction1 = 1.0 - self.beta1.powi(t);
        let correction2 = 1.0 - self.beta2.powi(t);
        for (i, (var, grad)) in vars.iter().zip(flat).enumerate() {
            let Some(grad) = grad else { continue };
            let mut theta = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let (m, v) = (&mut self.first_moment[i], &mut self.second_moment[i]);
            for j in 0..theta.len() {
                let g = f64::from(grad[j]) * scale;
                let mj = self.beta1 * f64::from(m[j]) + (1.0 - self.beta1) * g;
                let vj = self.beta2 * f64::from(v[j]) + (1.0 - self.beta2) * g * g;
                m[j] = mj as f32;
                v[j] = vj as f32;
                let update = lr * (mj / correction1) / ((vj / correction2).sqrt() + self.eps);
                theta[j] = (f64::from(theta[j]) - update) as f32;
            }
            var.set(&Tensor::from_vec(theta, var.shape(), &Device::Cpu)?)?;
        }
        Ok(norm)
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
            .step(std::slice::from_ref(&w), &grads, 0.1, 100.0)
            .expect("step");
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
        adam.step(std::slice::from_ref(&w), &grads, 0.1, 100.0)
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
            .step(std::slice::from_ref(&x), &grads, 0.1, 0.5)
            .expect("step");
        assert!((norm - 10.0).abs() < 1e-6);
        let m = &adam.first_moment[0];
        assert!(
            (f64::from(m[0]) - 0.1 * (-6.0 * 0.05)).abs() < 1e-6
                && (f64::from(m[1]) - 0.1 * (-8.0 * 0.05)).abs() < 1e-6
        );
    }
}
