//! How far a cheaper way of scoring (bf16) agrees with the reference (f32) on the same
//! requests: rank correlation of the scores, and whether the plan it would choose is the f32
//! best or close to it.

/// Agreement over a set of requests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Agreement {
    /// Requests compared.
    pub requests: usize,
    /// Mean Spearman rank correlation of the two score vectors.
    pub mean_spearman: f64,
    /// Share of requests whose argmax is the same.
    pub same_choice: f64,
    /// Share of requests whose chosen plan's reference score is within `tolerance` x (reference
    /// spread, max - min) of the reference best.
    pub within_tolerance: f64,
    /// The tolerance used, as a fraction of each request's reference score spread.
    pub tolerance: f64,
}

/// Spearman rank correlation (ties broken by position).
pub fn spearman(a: &[f32], b: &[f32]) -> f64 {
    let ranks = |v: &[f32]| {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        for (rank, i) in idx.into_iter().enumerate() {
            r[i] = rank as f64;
        }
        r
    };
    let n = a.len() as f64;
    if a.len() < 2 {
        return 1.0;
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let d2: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - y).powi(2)).sum();
    1.0 - 6.0 * d2 / (n * (n * n - 1.0))
}

fn argmax(v: &[f32]) -> usize {
    v.iter()
        .enumerate()
        .fold(0, |best, (i, x)| if *x > v[best] { i } else { best })
}

/// Compares per-request score vectors `reference[r]` and `candidate[r]` (same plans, same order).
pub fn agreement(reference: &[Vec<f32>], candidate: &[Vec<f32>], tolerance: f64) -> Agreement {
    let n = reference.len().min(candidate.len());
    let (mut rho, mut same, mut close) = (0.0, 0usize, 0usize);
    for (a, b) in reference.iter().zip(candidate).take(n) {
        rho += spearman(a, b);
        let (best, chosen) = (argmax(a), argmax(b));
        same += usize::from(best == chosen);
        let (lo, hi) = a
            .iter()
            .fold((f32::MAX, f32::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
        close += usize::from(f64::from(hi - a[chosen]) <= tolerance * f64::from(hi - lo));
    }
    let share = |k: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Agreement {
        requests: n,
        mean_spearman: if n == 0 { 0.0 } else { rho / n as f64 },
        same_choice: share(same),
        within_tolerance: share(close),
        tolerance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_reversed_and_near_scores() {
        let a = vec![vec![0.1f32, 0.5, 0.3, 0.9]];
        assert_eq!(
            agreement(&a, &a, 0.01),
            Agreement {
                requests: 1,
                mean_spearman: 1.0,
                same_choice: 1.0,
                within_tolerance: 1.0,
                tolerance: 0.01
            }
        );
        let reversed = vec![vec![0.9f32, 0.3, 0.5, 0.1]];
        let r = agreement(&a, &reversed, 0.01);
        assert!(
            (r.mean_spearman + 1.0).abs() < 1e-9
                && r.same_choice == 0.0
                && r.within_tolerance == 0.0
        );
        // Picks plan 2 (0.85) where the best is 0.9 of a 0.8 spread: within 10%, not within 5%.
        let near = vec![vec![0.1f32, 0.2, 0.85, 0.9]];
        let b = vec![vec![0.0f32, 0.1, 1.0, 0.5]];
        assert_eq!(agreement(&near, &b, 0.1).within_tolerance, 1.0);
        assert_eq!(agreement(&near, &b, 0.05).within_tolerance, 0.0);
    }
}
