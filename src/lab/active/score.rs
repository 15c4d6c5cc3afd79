//! Scores of candidate draws and the choice among them: the current
//! model's prediction error, an ensemble's disagreement, the top of a
//! score, and the random share.

use crate::engine::dataset::splitmix;
use crate::learn::model::Network;
use crate::learn::train::Pairs;
use burn::prelude::Device;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// Each sample's prediction loss (`loss_s`: the MSE of the prediction
/// against its post-state) under `model`.
pub fn prediction_errors(model: &Network, pairs: &Pairs, device: &Device) -> Vec<f64> {
    let idx: Vec<usize> = (0..pairs.len()).collect();
    let predictions = crate::lab::eval::predict_states(model, pairs, &idx, device);
    predictions.iter().enumerate().map(|(k, p)| mse(p, pairs.post_state(k))).collect()
}

/// Each sample's disagreement among `heads`: the variance of their
/// predicted outcomes from its initial state under its cut, per value of
/// the state, averaged over the state. It reads no post-state.
pub fn disagreement(heads: &[&Network], pairs: &Pairs, device: &Device) -> Vec<f64> {
    let idx: Vec<usize> = (0..pairs.len()).collect();
    let predictions: Vec<Vec<Vec<f32>>> =
        heads.iter().map(|m| crate::lab::eval::predict_states(m, pairs, &idx, device)).collect();
    (0..pairs.len())
        .map(|k| {
            let n = predictions.len() as f64;
            let len = predictions.first().map_or(0, |p| p[k].len());
            let mut total = 0.0;
            for i in 0..len {
                let values = predictions.iter().map(|p| f64::from(p[k][i]));
                let mean = values.clone().sum::<f64>() / n;
                total += values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
            }
            total / len.max(1) as f64
        })
        .collect()
}

fn mse(a: &[f32], b: &[f32]) -> f64 {
    let s: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
    s / a.len().max(1) as f64
}

/// The `k` ids of `scored` with the highest scores (ties and NaN scores
/// last, by id), in id order.
pub fn top(scored: &[(u64, f64)], k: usize) -> Vec<u64> {
    let mut order: Vec<(u64, f64)> = scored.to_vec();
    let key = |s: f64| if s.is_nan() { f64::NEG_INFINITY } else { s };
    order.sort_by(|a, b| key(b.1).total_cmp(&key(a.1)).then(a.0.cmp(&b.0)));
    let mut ids: Vec<u64> = order.into_iter().take(k).map(|(id, _)| id).collect();
    ids.sort_unstable();
    ids
}

/// `k` of `ids` drawn uniformly without replacement from `seed`, in id
/// order.
pub fn random_pick(ids: &[u64], k: usize, seed: u64) -> Vec<u64> {
    let mut shuffled = ids.to_vec();
    shuffled.shuffle(&mut ChaCha8Rng::seed_from_u64(splitmix(seed ^ 0xac71_5e1e_c7ed)));
    shuffled.truncate(k);
    shuffled.sort_unstable();
    shuffled
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn top_keeps_the_highest_scores_and_puts_nan_last() {
        let scored = [(4, 0.1), (7, f64::NAN), (2, 0.9), (9, 0.5), (3, 0.5)];
        assert_eq!(top(&scored, 2), vec![2, 3]);
        assert_eq!(top(&scored, 4), vec![2, 3, 4, 9]);
        assert_eq!(top(&scored, 9), vec![2, 3, 4, 7, 9]);
    }

    #[test]
    fn the_random_share_depends_on_the_seed_alone() {
        let ids: Vec<u64> = (100..140).collect();
        let a = random_pick(&ids, 5, 3);
        assert_eq!(a, random_pick(&ids, 5, 3));
        assert_ne!(a, random_pick(&ids, 5, 4));
        assert_eq!(a.len(), 5);
        assert!(a.windows(2).all(|w| w[0] < w[1]) && a.iter().all(|id| ids.contains(id)));
    }
}
