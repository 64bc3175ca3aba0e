//! Running normalisation of value targets (MAPPO's value normalisation): the critic predicts
//! normalised values; targets are normalised with the running mean and variance of all returns
//! seen, and predictions are de-normalised for advantage estimation.

/// Running mean and variance (parallel Welford merge of batches).
#[derive(Debug, Clone, PartialEq)]
pub struct ValueNorm {
    pub mean: f64,
    pub var: f64,
    pub count: f64,
}

impl Default for ValueNorm {
    fn default() -> Self {
        Self {
            mean: 0.0,
            var: 1.0,
            count: 0.0,
        }
    }
}

impl ValueNorm {
    /// Merges a batch of returns into the statistics.
    pub fn update(&mut self, values: &[f32]) {
        if values.is_empty() {
            return;
        }
        let n = values.len() as f64;
        let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = values
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        if self.count == 0.0 {
            (self.mean, self.var, self.count) = (mean, var, n);
            return;
        }
        let total = self.count + n;
        let delta = mean - self.mean;
        let m2 = self.var * self.count + var * n + delta * delta * self.count * n / total;
        self.mean += delta * n / total;
        self.var = m2 / total;
        self.count = total;
    }

    fn std(&self) -> f64 {
        self.var.max(1e-8).sqrt()
    }

    pub fn normalize(&self, x: f32) -> f32 {
        ((f64::from(x) - self.mean) / self.std()) as f32
    }

    pub fn denormalize(&self, x: f32) -> f32 {
        (f64::from(x) * self.std() + self.mean) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_statistics_equal_those_of_the_whole_sample() {
        let data: Vec<f32> = (0..100).map(|i| ((i * 37) % 23) as f32 - 4.5).collect();
        let mut norm = ValueNorm::default();
        for chunk in data.chunks(17) {
            norm.update(chunk);
        }
        let n = data.len() as f64;
        let mean = data.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = data
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!((norm.mean - mean).abs() < 1e-9 && (norm.var - var).abs() < 1e-9);
        assert!((norm.denormalize(norm.normalize(3.25)) - 3.25).abs() < 1e-5);
    }
}
