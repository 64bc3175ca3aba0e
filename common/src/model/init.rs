//! Weight initialisation from the run's seeded generator (candle's CPU generator cannot be
//! seeded): orthogonal matrices scaled by a gain, as in the PPO implementations the defaults come
//! from (JaxMARL, cleanrl: hidden layers sqrt(2), policy heads 0.01, value head 1).

use crate::rng::Rng;

/// A standard normal draw (Box-Muller; the second value of each pair is dropped for simplicity
/// of the stream, which costs nothing that matters at initialisation).
pub fn standard_normal(rng: &mut Rng) -> f64 {
    let u1 = 1.0 - rng.next_f64();
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A `rows x cols` matrix (row-major) with orthonormal rows (if `rows <= cols`) or columns
/// (otherwise), times `gain`: the QR decomposition of a Gaussian matrix with the signs of R's
/// diagonal folded into Q, which makes the distribution uniform over orthogonal matrices.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Rng) -> Vec<f32> {
    // Orthonormalise the columns of a tall n x k matrix (n >= k), then transpose if needed.
    let (n, k) = if rows >= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut columns: Vec<Vec<f64>> = (0..k)
        .map(|_| (0..n).map(|_| standard_normal(rng)).collect())
        .collect();
    // Modified Gram-Schmidt, twice for numerical orthogonality; the first pass's norms are R's
    // diagonal (positive), which is the sign convention wanted.
    for _ in 0..2 {
        for j in 0..k {
            for i in 0..j {
                let (done, rest) = columns.split_at_mut(j);
                let dot: f64 = done[i].iter().zip(&rest[0]).map(|(a, b)| a * b).sum();
                for (x, q) in rest[0].iter_mut().zip(&done[i]) {
                    *x -= dot * q;
                }
            }
            let norm = columns[j].iter().map(|x| x * x).sum::<f64>().sqrt();
            let norm = if norm > 0.0 { norm } else { 1.0 };
            for x in &mut columns[j] {
                *x /= norm;
            }
        }
    }
    let mut out = vec![0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            // Tall case: entry (r, c) is column c's r-th value; wide case: the transpose.
            let value = if rows >= cols {
                columns[c][r]
            } else {
                columns[r][c]
            };
            out[r * cols + c] = (gain * value) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `a^T a` for a row-major rows x cols matrix if tall, `a a^T` if wide.
    fn gram(a: &[f32], rows: usize, cols: usize) -> Vec<f64> {
        let k = rows.min(cols);
        let mut g = vec![0.0; k * k];
        for i in 0..k {
            for j in 0..k {
                g[i * k + j] = if rows >= cols {
                    (0..rows)
                        .map(|r| f64::from(a[r * cols + i]) * f64::from(a[r * cols + j]))
                        .sum()
                } else {
                    (0..cols)
                        .map(|c| f64::from(a[i * cols + c]) * f64::from(a[j * cols + c]))
                        .sum()
                };
            }
        }
        g
    }

    #[test]
    fn orthogonal_matrices_have_orthonormal_rows_or_columns_times_the_gain() {
        let mut rng = Rng::new(1);
        for (rows, cols, gain) in [
            (64, 21, 2f64.sqrt()),
            (5, 64, 0.01),
            (64, 64, 1.0),
            (1, 64, 1.0),
        ] {
            let w = orthogonal(rows, cols, gain, &mut rng);
            let k = rows.min(cols);
            let g = gram(&w, rows, cols);
            for i in 0..k {
                for j in 0..k {
                    let expected = if i == j { gain * gain } else { 0.0 };
                    assert!(
                        (g[i * k + j] - expected).abs() < 1e-5 * gain * gain.max(1.0),
                        "{rows}x{cols}"
                    );
                }
            }
        }
    }

    #[test]
    fn normal_draws_have_unit_moments_and_seeds_repeat() {
        let mut rng = Rng::new(2);
        let xs: Vec<f64> = (0..200_000).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(
            mean.abs() < 0.01 && (var - 1.0).abs() < 0.02,
            "{mean} {var}"
        );
        assert_eq!(
            orthogonal(8, 4, 1.0, &mut Rng::new(3)),
            orthogonal(8, 4, 1.0, &mut Rng::new(3))
        );
    }
}
