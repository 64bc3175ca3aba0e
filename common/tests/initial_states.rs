//! The random initial states follow the reference's distributions (Farama `mpe2`
//! 1.1.1 and the paper's integrators): the random stream need not be numpy's, the distribution must be.

use etmapg_common::env::simple_reference::SimpleReferenceConfig;
use etmapg_common::env::simple_spread::SimpleSpreadConfig;
use etmapg_common::env::{Env, Snapshot};
use etmapg_common::rng::Rng;

/// Mean and variance of a sample.
fn moments(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (
        mean,
        values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n,
    )
}

#[test]
fn spread_agents_and_landmarks_start_uniform_in_the_square_at_rest() {
    let mut env = SimpleSpreadConfig::default().build();
    let mut rng = Rng::new(42);
    let mut obs = vec![0f32; 3 * 18];
    let (mut agent_coords, mut landmark_coords) = (Vec::new(), Vec::new());
    for _ in 0..20_000 {
        env.reset(&mut rng, &mut obs);
        let Snapshot::Particles {
            agent_pos,
            agent_vel,
        } = env.snapshot()
        else {
            panic!("particle snapshot")
        };
        assert!(agent_vel.iter().all(|v| *v == [0.0, 0.0]));
        agent_coords.extend(agent_pos.iter().flatten());
        // Agent 0 sees landmark l at obs[4 + 2l..] relative to its position obs[2..4].
        for l in 0..3 {
            for d in 0..2 {
                landmark_coords.push(f64::from(obs[4 + 2 * l + d]) + f64::from(obs[2 + d]));
            }
        }
    }
    for coords in [&agent_coords, &landmark_coords] {
        assert!(coords.iter().all(|c| (-1.0..=1.0).contains(c)));
        // Uniform(-1, 1): mean 0, variance 1/3. With 120_000 draws the mean's sd is 0.0017.
        let (mean, variance) = moments(coords);
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((variance - 1.0 / 3.0).abs() < 0.01, "variance {variance}");
    }
}

#[test]
fn reference_goals_are_independent_and_uniform_over_the_landmarks() {
    let mut env = SimpleReferenceConfig::default().build();
    let mut rng = Rng::new(7);
    let mut obs = vec![0f32; 2 * 21];
    let colours = [
        [0.75f32, 0.25, 0.25],
        [0.25, 0.75, 0.25],
        [0.25, 0.25, 0.75],
    ];
    let mut counts = [[0u32; 3]; 3];
    let trials = 27_000;
    for _ in 0..trials {
        env.reset(&mut rng, &mut obs);
        let goal = |agent: usize| {
            let seen = &obs[agent * 21 + 8..agent * 21 + 11];
            colours
                .iter()
                .position(|c| c[..] == *seen)
                .expect("a landmark colour")
        };
        counts[goal(0)][goal(1)] += 1;
        assert!(
            obs[11..21].iter().chain(&obs[32..42]).all(|&c| c == 0.0),
            "nobody has spoken yet"
        );
    }
    // Each of the 9 goal pairs has probability 1/9: 3000 expected, sd ~52.
    for row in counts {
        for count in row {
            assert!((count as i64 - 3000).abs() < 300, "{counts:?}");
        }
    }
}
