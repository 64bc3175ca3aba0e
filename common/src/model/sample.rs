//! Sampling from the model's outputs with the run's seeded generator, on plain slices (the
//! per-step decisions are tiny; candle's own sampling cannot be seeded).

use crate::rng::Rng;

/// `log(sigmoid(z))`, stable for large |z|.
pub fn log_sigmoid(z: f64) -> f64 {
    -softplus(-z)
}

/// `log(1 + e^x)`, stable for large |x|.
pub fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// Samples an event with probability `floor + (1 - floor) sigmoid(logit)` (`trigger.fire_floor`);
/// returns it and its log-probability. At floor 0 the probability is `sigmoid(logit)` and the
/// log-probabilities are computed as [`log_sigmoid`] of `logit` and `-logit`.
pub fn bernoulli_logit(logit: f32, floor: f64, rng: &mut Rng) -> (bool, f32) {
    let z = f64::from(logit);
    let p = floor + (1.0 - floor) / (1.0 + (-z).exp());
    let event = rng.next_f64() < p;
    let logp = match (event, floor > 0.0) {
        (true, false) => log_sigmoid(z),
        (false, false) => log_sigmoid(-z),
        (true, true) => p.ln(),
        // ln((1 - floor)(1 - sigmoid(z))), stable where sigmoid(z) is near 1.
        (false, true) => (-floor).ln_1p() + log_sigmoid(-z),
    };
    (event, logp as f32)
}

/// Samples from the categorical distribution with these logits; returns the index and its
/// log-probability.
pub fn categorical(logits: &[f32], rng: &mut Rng) -> (u32, f32) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let total: f64 = logits.iter().map(|&l| f64::from(l - max).exp()).sum();
    let log_total = total.ln();
    let mut u = rng.next_f64() * total;
    let mut chosen = logits.len() - 1;
    for (i, &l) in logits.iter().enumerate() {
        let weight = f64::from(l - max).exp();
        if u < weight {
            chosen = i;
            break;
        }
        u -= weight;
    }
    let logp = f64::from(logits[chosen] - max) - log_total;
    (chosen as u32, logp as f32)
}

/// `ln(2 pi) / 2`, the constant of the normal log-density.
pub const HALF_LN_TAU: f64 = 0.918_938_533_204_672_8;

/// Samples from the diagonal Gaussian of `mean` and `log_std` (one per value) into `out`;
/// returns the log-density of the sample, `sum -((a - mean) / std)^2 / 2 - log_std - ln(2 pi) / 2`.
pub fn gaussian(mean: &[f32], log_std: &[f32], rng: &mut Rng, out: &mut Vec<f32>) -> f32 {
    let mut logp = 0.0;
    for (&mean, &log_std) in mean.iter().zip(log_std) {
        let z = rng.normal();
        let std = f64::from(log_std).exp();
        let action = (f64::from(mean) + std * z) as f32;
        out.push(action);
        // The density of the value sent, as the update computes it from the stored action.
        let scaled = (f64::from(action) - f64::from(mean)) / std;
        logp += -0.5 * scaled * scaled - f64::from(log_std) - HALF_LN_TAU;
    }
    logp as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_draws_have_the_mean_spread_and_density_of_the_distribution() {
        let (mean, log_std) = ([0.5f32, -1.0], [0.0f32, (0.2f32).ln()]);
        let mut rng = Rng::new(8);
        let n = 40_000;
        let mut sums = [0f64; 2];
        let mut squares = [0f64; 2];
        let mut out = Vec::new();
        for _ in 0..n {
            out.clear();
            let logp = gaussian(&mean, &log_std, &mut rng, &mut out);
            // The density by hand: N(a; m, s) = exp(-(a - m)^2 / (2 s^2)) / (s sqrt(2 pi)).
            let density: f64 = (0..2)
                .map(|k| {
                    let s = f64::from(log_std[k]).exp();
                    let d = f64::from(out[k]) - f64::from(mean[k]);
                    (-d * d / (2.0 * s * s)).exp() / (s * std::f64::consts::TAU.sqrt())
                })
                .product();
            assert!((f64::from(logp) - density.ln()).abs() < 1e-4, "{logp}");
            for k in 0..2 {
                sums[k] += f64::from(out[k]);
                squares[k] += f64::from(out[k]).powi(2);
            }
        }
        for k in 0..2 {
            let m = sums[k] / f64::from(n);
            let sd = (squares[k] / f64::from(n) - m * m).sqrt();
            let want_sd = f64::from(log_std[k]).exp();
            // The sd of the sample mean is want_sd / 200; of the sample sd about want_sd / 283.
            assert!(
                (m - f64::from(mean[k])).abs() < 5.0 * want_sd / 200.0,
                "{m}"
            );
            assert!((sd - want_sd).abs() < 5.0 * want_sd / 283.0, "{sd}");
        }
    }

    #[test]
    fn categorical_frequencies_and_log_probabilities_match_the_softmax() {
        let logits = [0.0f32, 1.0, -1.0, 2.0];
        let z: f64 = logits.iter().map(|&l| f64::from(l).exp()).sum();
        let probs: Vec<f64> = logits.iter().map(|&l| f64::from(l).exp() / z).collect();
        let mut rng = Rng::new(4);
        let mut counts = [0u32; 4];
        let n = 100_000;
        for _ in 0..n {
            let (a, logp) = categorical(&logits, &mut rng);
            assert!((f64::from(logp) - probs[a as usize].ln()).abs() < 1e-6);
            counts[a as usize] += 1;
        }
        for (c, p) in counts.iter().zip(&probs) {
            // sd of a frequency is sqrt(p(1-p)/n) <= 0.0016.
            assert!(
                (f64::from(*c) / f64::from(n) - p).abs() < 0.008,
                "{counts:?} {probs:?}"
            );
        }
    }

    #[test]
    fn a_floored_bernoulli_fires_at_least_at_its_floor() {
        // p = floor + (1 - floor) sigmoid(z), by hand: at z = 0.7 and floor 0.2,
        // 0.2 + 0.8 x 0.668188 = 0.734550; at z = -30 the sigmoid is 9.4e-14 and p is the floor.
        for (logit, floor, p) in [(0.7f32, 0.2, 0.734_550_4), (-30.0, 0.1, 0.1)] {
            let mut rng = Rng::new(11);
            let mut events = 0;
            for _ in 0..50_000 {
                let (event, logp) = bernoulli_logit(logit, floor, &mut rng);
                let expected: f64 = if event { p } else { 1.0 - p };
                assert!(
                    (f64::from(logp) - expected.ln()).abs() < 1e-5,
                    "{logit} {floor}: {logp} against ln {expected}"
                );
                events += u32::from(event);
            }
            // sd of the frequency is sqrt(p(1-p)/n) <= 0.0023.
            assert!((f64::from(events) / 50_000.0 - p).abs() < 0.01, "{events}");
        }
    }

    #[test]
    fn bernoulli_log_probabilities_are_those_of_the_sigmoid() {
        let mut rng = Rng::new(5);
        let logit = 0.7f32;
        let p = 1.0 / (1.0 + (-0.7f64).exp());
        let mut events = 0;
        for _ in 0..50_000 {
            let (event, logp) = bernoulli_logit(logit, 0.0, &mut rng);
            let expected = if event { p.ln() } else { (1.0 - p).ln() };
            assert!((f64::from(logp) - expected).abs() < 1e-6);
            events += u32::from(event);
        }
        assert!((f64::from(events) / 50_000.0 - p).abs() < 0.01);
        assert!(
            (log_sigmoid(-800.0) + 800.0).abs() < 1e-9,
            "stable far in the tail"
        );
        assert_eq!(softplus(0.0), std::f64::consts::LN_2);
    }
}
