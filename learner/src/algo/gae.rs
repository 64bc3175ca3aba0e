//! Generalised advantage estimation (Schulman et al. 2016) over a time-major rollout, with
//! bootstrapping at truncation: an episode cut by the time limit is not a terminal state, so the
//! value of its final state stands in for the rest of the episode, and advantages do not flow
//! across the reset.

/// The per-sample inputs, `steps x lanes` each (`[t][lane]`, a lane being one agent of one
/// instance).
pub struct Samples<'a> {
    pub rewards: &'a [f32],
    pub values: &'a [f32],
    /// The value of the state after the step: of the next step's state within an episode, of
    /// the final state at truncation, of the state after the rollout for the last step.
    pub next_values: &'a [f32],
    /// Whether the step ended the episode.
    pub truncated: &'a [bool],
}

/// Advantages and returns (`advantage + value`) of every sample.
pub fn gae(
    steps: usize,
    lanes: usize,
    samples: &Samples<'_>,
    gamma: f64,
    lambda: f64,
) -> (Vec<f32>, Vec<f32>) {
    let Samples {
        rewards,
        values,
        next_values,
        truncated,
    } = *samples;
    let n = steps * lanes;
    assert!(
        rewards.len() == n && values.len() == n && next_values.len() == n && truncated.len() == n
    );
    let mut advantages = vec![0f32; n];
    let mut carry = vec![0f64; lanes];
    for t in (0..steps).rev() {
        for (lane, carried) in carry.iter_mut().enumerate() {
            let i = t * lanes + lane;
            let delta =
                f64::from(rewards[i]) + gamma * f64::from(next_values[i]) - f64::from(values[i]);
            let continues = if truncated[i] || t + 1 == steps {
                0.0
            } else {
                1.0
            };
            *carried = delta + gamma * lambda * continues * *carried;
            advantages[i] = *carried as f32;
        }
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The definition, written independently: A_t = sum_l (gamma lambda)^l delta_{t+l} up to the
    /// end of the episode or of the rollout.
    fn by_definition(
        steps: usize,
        lanes: usize,
        s: &Samples<'_>,
        gamma: f64,
        lambda: f64,
    ) -> Vec<f64> {
        let mut out = vec![0.0; steps * lanes];
        for lane in 0..lanes {
            for t in 0..steps {
                let mut total = 0.0;
                let mut weight = 1.0;
                for u in t..steps {
                    let i = u * lanes + lane;
                    let delta = f64::from(s.rewards[i]) + gamma * f64::from(s.next_values[i])
                        - f64::from(s.values[i]);
                    total += weight * delta;
                    if s.truncated[i] {
                        break;
                    }
                    weight *= gamma * lambda;
                }
                out[t * lanes + lane] = total;
            }
        }
        out
    }

    #[test]
    fn matches_the_definition_with_truncations_in_the_middle() {
        let (steps, lanes) = (7, 3);
        let n = steps * lanes;
        let rewards: Vec<f32> = (0..n)
            .map(|i| ((i * 7919) % 13) as f32 * 0.25 - 1.0)
            .collect();
        let values: Vec<f32> = (0..n).map(|i| ((i * 104729) % 11) as f32 * 0.1).collect();
        let next_values: Vec<f32> = (0..n).map(|i| ((i * 31) % 5) as f32 * 0.3 - 0.2).collect();
        let truncated: Vec<bool> = (0..n)
            .map(|i| i == 2 * lanes + 1 || i == 4 * lanes || i == 5 * lanes + 2)
            .collect();
        let samples = Samples {
            rewards: &rewards,
            values: &values,
            next_values: &next_values,
            truncated: &truncated,
        };
        let (adv, ret) = gae(steps, lanes, &samples, 0.99, 0.95);
        let expected = by_definition(steps, lanes, &samples, 0.99, 0.95);
        for i in 0..n {
            assert!((f64::from(adv[i]) - expected[i]).abs() < 1e-5, "sample {i}");
            assert!((ret[i] - (adv[i] + values[i])).abs() < 1e-6);
        }
        // lambda = 0 is the one-step TD error.
        let (adv, _) = gae(steps, lanes, &samples, 0.9, 0.0);
        for i in 0..n {
            let delta = rewards[i] + 0.9 * next_values[i] - values[i];
            assert!((adv[i] - delta).abs() < 1e-6);
        }
    }
}
