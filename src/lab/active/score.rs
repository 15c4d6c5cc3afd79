//! Scores of candidate draws and the choice among them: the current
//! model's prediction error, an ensemble's disagreement, the top of a
//! score, and the random share.

use crate::engine::dataset::{SampleMeta, splitmix};
use crate::learn::model::Network;
use crate::learn::train::Pairs;
use burn::prelude::Device;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;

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

/// The region of a draw that [`super::Criterion::Progress`] tracks its
/// loss in: the ingredient's kind and the kind of cut, `single` (the
/// recorded cut is the first) or `sequential` (it follows earlier cuts),
/// as `eval-predict`'s tables split them: `Cylinder/single`.
pub fn region(meta: &SampleMeta) -> String {
    let cut = if meta.earlier_cuts == 0 { "single" } else { "sequential" };
    format!("{}/{cut}", crate::lab::eval::ingredient_kind(&meta.ingredient))
}

/// One region's loss in a round: measured by the model the round starts
/// from on the round's scored candidates (round 0: the fresh network on
/// its samples), its learning progress since the round before, and how
/// many of its candidates were chosen.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RegionLoss {
    /// The region ([`region`]).
    pub region: String,
    /// Candidates of the region scored.
    pub scored: u64,
    /// Their mean `loss_s` (NaN losses left out; NaN if none is left,
    /// which JSON writes as `null`).
    #[serde(deserialize_with = "nan_if_null")]
    pub mean_loss_s: f64,
    /// The relative fall of the region's mean loss since the round before,
    /// `(before - now) / before`; `None` where the round before had no
    /// candidate of the region (round 0 has no round before).
    #[serde(default)]
    pub progress: Option<f64>,
    /// Candidates of the region chosen.
    #[serde(default)]
    pub chosen: u64,
    /// Samples of the region in the run's fixed probe
    /// ([`super::ActiveConfig::progress_probe`]); when the run has one,
    /// `mean_loss_s` is theirs, not the candidates'. Left out when 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub probe: u64,
}

/// A number, or NaN where JSON wrote `null` (serde_json writes NaN so).
fn nan_if_null<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(<Option<f64> as serde::Deserialize>::deserialize(d)?.unwrap_or(f64::NAN))
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

/// The mean loss of each region of a probe's samples (`(id, region,
/// loss)`), counted as probe samples rather than candidates.
pub fn probe_losses(probe: &[(u64, String, f64)]) -> Vec<RegionLoss> {
    let mut regions = region_losses(probe);
    for r in &mut regions {
        r.probe = std::mem::take(&mut r.scored);
    }
    regions
}

/// The regions of `candidates` measured on `probe` ([`probe_losses`]):
/// each keeps its candidates' count and takes the probe's mean loss (NaN
/// where the probe has none of it); the probe's regions with no candidate
/// are added (0 scored), so that the next round knows where they were.
pub fn measured_on(candidates: Vec<RegionLoss>, probe: &[RegionLoss]) -> Vec<RegionLoss> {
    let mut by_name: BTreeMap<String, RegionLoss> =
        candidates.into_iter().map(|r| (r.region.clone(), r)).collect();
    for r in by_name.values_mut() {
        r.mean_loss_s = f64::NAN;
    }
    for p in probe {
        let r = by_name
            .entry(p.region.clone())
            .or_insert_with(|| RegionLoss { region: p.region.clone(), ..RegionLoss::default() });
        r.mean_loss_s = p.mean_loss_s;
        r.probe = p.probe;
    }
    by_name.into_values().collect()
}

/// The mean loss of each region of `candidates` (`(id, region, loss)`), by
/// region name.
pub fn region_losses(candidates: &[(u64, String, f64)]) -> Vec<RegionLoss> {
    let mut sums: BTreeMap<&str, (u64, f64, u64)> = BTreeMap::new();
    for (_, r, loss) in candidates {
        let e = sums.entry(r.as_str()).or_default();
        e.0 += 1;
        if loss.is_finite() {
            e.1 += loss;
            e.2 += 1;
        }
    }
    sums.into_iter()
        .map(|(r, (scored, sum, finite))| RegionLoss {
            region: r.to_string(),
            scored,
            mean_loss_s: if finite > 0 { sum / finite as f64 } else { f64::NAN },
            ..RegionLoss::default()
        })
        .collect()
}

/// Chooses `n` of `candidates` (`(id, region, loss under the current
/// model)`) by learning progress: each region's share of the `n` is
/// proportional to how fast its mean loss fell since `before` (the round
/// before's [`RegionLoss`]es), and within a region the draws are taken at
/// random from `seed`, not by their loss, so that a region whose loss stays
/// high because its outcomes are chaotic draws no samples. With `probe`
/// (the run's fixed probe, [`probe_losses`] under the current model) the
/// regions' losses are the probe's ([`measured_on`]), and `before` must be
/// measured on the same probe.
///
/// A region's weight is its relative progress, `(before - now) / before`,
/// floored at 0. A region the round before did not see gets the largest
/// weight of those it did (unknown progress is explored); when no region
/// progressed, every region weighs the same. The shares are apportioned by
/// Sainte-Laguë's highest averages (ties to the region first by name),
/// each capped by the region's candidates; seats left over when every
/// progressing region is used up go to the others evenly. Returns the
/// chosen ids in id order and the regions' records.
pub fn choose_by_progress(
    before: &[RegionLoss],
    probe: Option<&[RegionLoss]>,
    candidates: &[(u64, String, f64)],
    n: usize,
    seed: u64,
) -> (Vec<u64>, Vec<RegionLoss>) {
    let mut regions = region_losses(candidates);
    if let Some(probe) = probe {
        regions = measured_on(regions, probe);
    }
    for r in &mut regions {
        r.progress = before
            .iter()
            .find(|b| {
                b.region == r.region
                    && b.scored + b.probe > 0
                    && b.mean_loss_s.is_finite()
                    && b.mean_loss_s > 0.0
            })
            .filter(|_| r.mean_loss_s.is_finite())
            .map(|b| (b.mean_loss_s - r.mean_loss_s) / b.mean_loss_s);
    }
    let known = regions.iter().filter_map(|r| r.progress).fold(0.0_f64, |a, p| a.max(p));
    let mut weights: Vec<f64> = regions.iter().map(|r| r.progress.map_or(known, |p| p.max(0.0))).collect();
    if weights.iter().all(|w| *w <= 0.0) {
        weights.iter_mut().for_each(|w| *w = 1.0);
    }
    let seats = apportion(&weights, &regions.iter().map(|r| r.scored as usize).collect::<Vec<_>>(), n);
    let mut chosen = Vec::with_capacity(n);
    for (r, seats) in regions.iter_mut().zip(seats) {
        let ids: Vec<u64> = candidates.iter().filter(|c| c.1 == r.region).map(|c| c.0).collect();
        let region_seed = r.region.bytes().fold(seed, |h, b| splitmix(h ^ u64::from(b)));
        let picked = random_pick(&ids, seats, region_seed);
        r.chosen = picked.len() as u64;
        chosen.extend(picked);
    }
    chosen.sort_unstable();
    (chosen, regions)
}

/// `n` seats among parties of `weights`, each at most its `capacity`, by
/// Sainte-Laguë's highest averages (`w / (2 s + 1)`); the seats left when
/// every party of positive weight is full go to the rest evenly.
fn apportion(weights: &[f64], capacity: &[usize], n: usize) -> Vec<usize> {
    let mut seats = vec![0usize; weights.len()];
    for _ in 0..n {
        let mut best: Option<(usize, (u8, f64))> = None;
        for (k, (&w, &cap)) in weights.iter().zip(capacity).enumerate() {
            if seats[k] >= cap {
                continue;
            }
            let quotient = if w > 0.0 { w } else { 1.0 } / (2 * seats[k] + 1) as f64;
            let key = (u8::from(w > 0.0), quotient);
            if best.is_none_or(|(_, b)| key.0 > b.0 || (key.0 == b.0 && key.1 > b.1)) {
                best = Some((k, key));
            }
        }
        match best {
            Some((k, _)) => seats[k] += 1,
            None => break,
        }
    }
    seats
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

    fn candidates() -> Vec<(u64, String, f64)> {
        let mut c = Vec::new();
        for id in 0..40u64 {
            let (region, loss) = match id % 4 {
                0 => ("Cuboid/single", 0.5),
                1 => ("Cuboid/sequential", 0.9),
                2 => ("Cylinder/single", 2.0),
                _ => ("Cylinder/sequential", 0.7),
            };
            c.push((id, region.to_string(), loss));
        }
        c
    }

    fn before(region: &str, loss: f64) -> RegionLoss {
        RegionLoss { region: region.into(), scored: 10, mean_loss_s: loss, ..RegionLoss::default() }
    }

    #[test]
    fn progress_shares_follow_the_fall_of_each_region_and_ignore_a_high_loss() {
        let c = candidates();
        // Cuboid/single fell from 1.0 to 0.5 (progress 0.5), Cuboid/sequential
        // from 1.0 to 0.9 (0.1), Cylinder/single rose (2.0 from 1.9: the
        // chaotic region with the highest loss), Cylinder/sequential is new.
        let before =
            [before("Cuboid/single", 1.0), before("Cuboid/sequential", 1.0), before("Cylinder/single", 1.9)];
        let (ids, regions) = choose_by_progress(&before, None, &c, 11, 7);
        assert_eq!(ids.len(), 11);
        let chosen: BTreeMap<&str, u64> = regions.iter().map(|r| (r.region.as_str(), r.chosen)).collect();
        assert_eq!(chosen["Cylinder/single"], 0, "{regions:?}");
        // Cuboid/single (0.5) and the new region (weighted as the best known,
        // 0.5) share most; Cuboid/sequential (0.1) gets one of 11.
        assert_eq!(chosen["Cuboid/single"], 5, "{regions:?}");
        assert_eq!(chosen["Cylinder/sequential"], 5, "{regions:?}");
        assert_eq!(chosen["Cuboid/sequential"], 1, "{regions:?}");
        let p = regions.iter().find(|r| r.region == "Cuboid/single").and_then(|r| r.progress);
        assert!(p.is_some_and(|p| (p - 0.5).abs() < 1e-12), "{p:?}");
        assert!(
            regions.iter().find(|r| r.region == "Cylinder/sequential").is_some_and(|r| r.progress.is_none())
        );
        // Every chosen id is a candidate of its region, in id order, once.
        assert!(ids.windows(2).all(|w| w[0] < w[1]));
        for id in &ids {
            let region = &c[*id as usize].1;
            assert!(chosen[region.as_str()] > 0);
        }
        // The same seed gives the same ids; another seed other ids of the
        // same shares.
        assert_eq!(choose_by_progress(&before, None, &c, 11, 7).0, ids);
        let (other, other_regions) = choose_by_progress(&before, None, &c, 11, 8);
        assert_ne!(other, ids);
        assert_eq!(other_regions, regions);
    }

    #[test]
    fn progress_caps_a_region_at_its_candidates_and_falls_back_to_even_shares() {
        let c = candidates();
        // Only Cuboid/single progressed: its 10 candidates are all taken, the
        // other 6 seats go evenly to the regions that did not progress.
        let before = [
            before("Cuboid/single", 1.0),
            before("Cuboid/sequential", 0.5),
            before("Cylinder/single", 1.0),
            before("Cylinder/sequential", 0.2),
        ];
        let (ids, regions) = choose_by_progress(&before, None, &c, 16, 1);
        assert_eq!(ids.len(), 16);
        let chosen: Vec<u64> = regions.iter().map(|r| r.chosen).collect();
        // By name: Cuboid/sequential, Cuboid/single, Cylinder/sequential, Cylinder/single.
        assert_eq!(chosen, vec![2, 10, 2, 2], "{regions:?}");
        // No region progressed: even shares. More seats than candidates: all.
        let flat: Vec<RegionLoss> = region_losses(&c);
        let (_, even) = choose_by_progress(&flat, None, &c, 8, 1);
        assert!(even.iter().all(|r| r.chosen == 2), "{even:?}");
        assert_eq!(choose_by_progress(&flat, None, &c, 100, 1).0.len(), 40);
        // Round 0's records are the first "before": nothing known yet.
        let (_, first) = choose_by_progress(&[], None, &c, 8, 1);
        assert!(first.iter().all(|r| r.chosen == 2 && r.progress.is_none()), "{first:?}");
    }

    #[test]
    fn with_a_probe_the_shares_follow_the_probe_not_the_candidates() {
        let c = candidates();
        let probe: Vec<(u64, String, f64)> = [
            ("Cuboid/single", 0.4),
            ("Cuboid/single", 0.4),
            ("Cuboid/sequential", 1.0),
            ("Cylinder/single", 0.9),
            ("Cylinder/sequential", 1.2),
            ("Potato/single", 0.3),
        ]
        .iter()
        .enumerate()
        .map(|(k, (r, l))| (1_000 + k as u64, r.to_string(), *l))
        .collect();
        let now = probe_losses(&probe);
        assert!(now.iter().all(|r| r.scored == 0 && r.probe > 0), "{now:?}");
        // Every region's probe loss was 1.0 the round before: Cuboid/single
        // fell by 0.6, Cylinder/single by 0.1, the rest did not fall. The
        // candidates' own losses (0.5, 0.9, 2.0, 0.7) would say otherwise.
        let before: Vec<RegionLoss> = now
            .iter()
            .map(|r| RegionLoss {
                region: r.region.clone(),
                probe: 2,
                mean_loss_s: 1.0,
                ..RegionLoss::default()
            })
            .collect();
        let (ids, regions) = choose_by_progress(&before, Some(&now), &c, 7, 3);
        assert_eq!(ids.len(), 7);
        let by: BTreeMap<&str, &RegionLoss> = regions.iter().map(|r| (r.region.as_str(), r)).collect();
        // Sainte-Laguë on 0.6 and 0.1: 6 and 1 of 7.
        assert_eq!((by["Cuboid/single"].chosen, by["Cylinder/single"].chosen), (6, 1), "{regions:?}");
        assert_eq!(by["Cuboid/sequential"].chosen + by["Cylinder/sequential"].chosen, 0, "{regions:?}");
        // The losses are the probe's, the counts the candidates'; the
        // probe's region with no candidate is recorded and draws nothing.
        assert_eq!((by["Cuboid/single"].scored, by["Cuboid/single"].probe), (10, 2));
        assert!((by["Cuboid/single"].mean_loss_s - 0.4).abs() < 1e-12);
        assert!(by["Cuboid/single"].progress.is_some_and(|p| (p - 0.6).abs() < 1e-12));
        assert_eq!(
            (by["Potato/single"].scored, by["Potato/single"].chosen, by["Potato/single"].probe),
            (0, 0, 1)
        );
        // Without the probe the same candidates give other shares.
        let plain: Vec<RegionLoss> =
            before.iter().map(|b| RegionLoss { scored: 10, probe: 0, ..b.clone() }).collect();
        let (_, without) = choose_by_progress(&plain, None, &c, 7, 3);
        let cylinder_seq = without.iter().find(|r| r.region == "Cylinder/sequential").map(|r| r.chosen);
        assert!(cylinder_seq.is_some_and(|n| n > 0), "{without:?}");
    }

    #[test]
    fn a_region_the_probe_lacks_has_no_loss_and_survives_a_round_trip() {
        let probe = probe_losses(&[(1_000, "Cuboid/single".to_string(), 0.25)]);
        let regions = measured_on(region_losses(&candidates()), &probe);
        assert_eq!(regions.len(), 4);
        assert!(
            regions.iter().all(|r| (r.region == "Cuboid/single") == r.mean_loss_s.is_finite()),
            "{regions:?}"
        );
        // rounds.json writes NaN as null; a resumed run reads it back as NaN.
        let json = serde_json::to_string(&regions).expect("json");
        assert!(json.contains("\"mean_loss_s\":null"), "{json}");
        let back: Vec<RegionLoss> = serde_json::from_str(&json).expect("read back");
        for (a, b) in regions.iter().zip(&back) {
            assert_eq!((&a.region, a.scored, a.probe), (&b.region, b.scored, b.probe));
            assert!(a.mean_loss_s == b.mean_loss_s || (a.mean_loss_s.is_nan() && b.mean_loss_s.is_nan()));
        }
    }
}
