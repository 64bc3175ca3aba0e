//! Value-target normalisation with decaying statistics, and output preservation.
//!
//! The critic predicts returns in normalised units: targets are `(R - mean) / std` with a running
//! mean and standard deviation, and predictions are de-normalised for advantage estimation. Without
//! it the critic must reach returns of tens (about -80 per agent on `simple_spread`, bootstrapped
//! through the time limit) from a zero output bias, which a tanh network only does by saturating
//! its hidden units, after which its output no longer depends on the state.
//!
//! The statistics are exponential moving averages of each batch's mean and mean square (weight
//! `beta` on the past, per update, with the bias of the zero start divided out), so that they follow
//! the returns as the policy improves instead of remembering the first updates for ever. Every time
//! the statistics move, the critic's output layer is rescaled so that its de-normalised outputs
//! stay exactly what they were ("preserving outputs precisely while adaptively rescaling
//! targets"): the statistics can track the targets closely without the critic having to chase them.

/// Running statistics of the value targets.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueNorm {
    /// Weight of the past per update, in (0, 1).
    pub beta: f64,
    /// EMA of the batch means.
    pub mean_ema: f64,
    /// EMA of the batch mean squares.
    pub mean_sq_ema: f64,
    /// EMA of 1 (the weight the averages have accumulated; 0 before the first batch).
    pub debias: f64,
}

/// The smallest variance the normaliser divides by (returns that are all alike would otherwise
/// blow up the normalised targets).
const MIN_VAR: f64 = 1e-4;

/// `x -> x * scale + shift`: how normalised outputs change when the statistics do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rescale {
    pub scale: f64,
    pub shift: f64,
}

impl ValueNorm {
    /// Statistics with no data yet: normalising is the identity.
    pub fn new(beta: f64) -> Self {
        Self {
            beta,
            mean_ema: 0.0,
            mean_sq_ema: 0.0,
            debias: 0.0,
        }
    }

    /// The current mean and standard deviation (0 and 1 before the first batch).
    pub fn mean_std(&self) -> (f64, f64) {
        if self.debias == 0.0 {
            return (0.0, 1.0);
        }
        let mean = self.mean_ema / self.debias;
        let var = (self.mean_sq_ema / self.debias - mean * mean).max(MIN_VAR);
        (mean, var.sqrt())
    }

    /// Merges a batch of returns into the statistics. Returns how a normalised output must change
    /// to keep its de-normalised value, or `None` for the first batch: before it the statistics
    /// meant nothing, and the critic's near-zero initial outputs are better read in the new units
    /// (about the batch mean) than kept at a return of 0.
    pub fn update(&mut self, values: &[f32]) -> Option<Rescale> {
        if values.is_empty() {
            return Some(Rescale {
                scale: 1.0,
                shift: 0.0,
            });
        }
        let had_data = self.debias > 0.0;
        let (old_mean, old_std) = self.mean_std();
        let n = values.len() as f64;
        let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let mean_sq = values.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / n;
        let beta = self.beta;
        self.mean_ema = beta * self.mean_ema + (1.0 - beta) * mean;
        self.mean_sq_ema = beta * self.mean_sq_ema + (1.0 - beta) * mean_sq;
        self.debias = beta * self.debias + (1.0 - beta);
        let (new_mean, new_std) = self.mean_std();
        had_data.then(|| Rescale {
            scale: old_std / new_std,
            shift: (old_mean - new_mean) / new_std,
        })
    }

    pub fn normalize(&self, x: f32) -> f32 {
        let (mean, std) = self.mean_std();
        ((f64::from(x) - mean) / std) as f32
    }

    pub fn denormalize(&self, x: f32) -> f32 {
        let (mean, std) = self.mean_std();
        (f64::from(x) * std + mean) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_are_debiased_moving_averages() {
        // beta 0.5; batches with (mean, mean square) (2, 5) then (4, 18):
        //   after one:  mean_ema 1, mean_sq_ema 2.5, debias 0.5 -> mean 2, var 5 - 4 = 1
        //   after two:  mean_ema 0.5 + 2 = 2.5, mean_sq_ema 1.25 + 9 = 10.25, debias 0.75
        //               -> mean 10/3, var 41/3 - 100/9 = 23/9
        let mut norm = ValueNorm::new(0.5);
        assert_eq!(norm.mean_std(), (0.0, 1.0));
        assert_eq!(norm.update(&[1.0, 3.0]), None);
        let (mean, std) = norm.mean_std();
        assert!((mean - 2.0).abs() < 1e-12 && (std - 1.0).abs() < 1e-12);
        let rescale = norm.update(&[2.0, 6.0, 4.0, 4.0]).expect("second batch");
        let (mean, std) = norm.mean_std();
        assert!((mean - 10.0 / 3.0).abs() < 1e-12, "{mean}");
        assert!((std - (23.0f64 / 9.0).sqrt()).abs() < 1e-12, "{std}");
        // The rescale keeps de-normalised outputs: old units (2, 1) -> new (10/3, sqrt(23)/3).
        for old in [-1.5f64, 0.0, 2.25] {
            let value = old * 1.0 + 2.0;
            let new = old * rescale.scale + rescale.shift;
            assert!((new * std + mean - value).abs() < 1e-12);
        }
    }

    #[test]
    fn statistics_forget_old_returns() {
        // Returns around -80 for a long time, then around -20: with beta 0.9 the mean is within
        // 0.1 of -20 after 80 updates (60 * 0.9^80 = 0.013) and the std back near the batch's.
        let mut norm = ValueNorm::new(0.9);
        for _ in 0..200 {
            norm.update(&[-81.0, -79.0]);
        }
        for _ in 0..80 {
            norm.update(&[-21.0, -19.0]);
        }
        let (mean, std) = norm.mean_std();
        assert!((mean + 20.0).abs() < 0.1, "{mean}");
        assert!((std - 1.0).abs() < 0.5, "{std}");
        assert!((norm.denormalize(norm.normalize(3.25)) - 3.25).abs() < 1e-5);
    }
}
