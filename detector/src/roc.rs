//! A ROC from scores: for each threshold, the targets a detector would miss and the empty views
//! it would alarm on, as counts and as the rates the planner's search assumes.
//!
//! The rates are Jeffreys estimates (k + ½)/(n + 1) rather than k/n: a validation set that saw
//! no false alarm does not prove e_f = 0, and a planner told e_f = 0 takes every report as proof.

use serde::Serialize;

/// The thresholds a ROC is measured at: 0.05 to 0.95 in steps of 0.05, plus finer ends (the
/// same list as `training/calibrate.py`).
pub const THRESHOLDS: [f64; 25] = [
    0.01, 0.02, 0.03, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7,
    0.75, 0.8, 0.85, 0.9, 0.95, 0.97, 0.98, 0.99,
];

/// One threshold's counts and rates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RocCount {
    /// A score at or above it is reported as a target.
    pub threshold: f64,
    /// Jeffreys estimate of the missed-detection rate.
    pub e_d: f64,
    /// Jeffreys estimate of the false-alarm rate.
    pub e_f: f64,
    /// Target views scored below the threshold.
    pub missed: usize,
    /// Target views in all.
    pub targets: usize,
    /// Empty views scored at or above the threshold.
    pub false_alarms: usize,
    /// Empty views in all.
    pub spares: usize,
}

/// Jeffreys estimate (k + ½)/(n + 1) of a rate seen k times in n trials.
pub fn jeffreys(k: usize, n: usize) -> f64 {
    (k as f64 + 0.5) / (n as f64 + 1.0)
}

/// The ROC of `target_scores` (views holding a target) and `empty_scores` at `thresholds`.
pub fn roc(target_scores: &[f32], empty_scores: &[f32], thresholds: &[f64]) -> Vec<RocCount> {
    thresholds
        .iter()
        .map(|&threshold| {
            let t = threshold as f32;
            let missed = target_scores.iter().filter(|&&s| s < t).count();
            let false_alarms = empty_scores.iter().filter(|&&s| s >= t).count();
            RocCount {
                threshold,
                e_d: jeffreys(missed, target_scores.len()),
                e_f: jeffreys(false_alarms, empty_scores.len()),
                missed,
                targets: target_scores.len(),
                false_alarms,
                spares: empty_scores.len(),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_jeffreys_rates() {
        let targets = [0.95, 0.6, 0.3, 0.8];
        let empty = [0.1, 0.55, 0.02];
        let r = roc(&targets, &empty, &[0.5, 0.9]);
        assert_eq!((r[0].missed, r[0].false_alarms), (1, 1));
        assert_eq!((r[1].missed, r[1].false_alarms), (3, 0));
        assert_eq!(r[0].e_d, 1.5 / 5.0);
        assert_eq!(r[1].e_f, 0.5 / 4.0, "no alarm seen is not e_f = 0");
        assert_eq!((r[1].targets, r[1].spares), (4, 3));
    }

    #[test]
    fn a_score_equal_to_the_threshold_is_reported() {
        let r = roc(&[0.5], &[0.5], &[0.5]);
        assert_eq!((r[0].missed, r[0].false_alarms), (0, 1));
    }

    #[test]
    fn thresholds_increase_inside_the_unit_interval() {
        assert!(THRESHOLDS.windows(2).all(|w| w[0] < w[1]));
        assert!(THRESHOLDS.iter().all(|&t| t > 0.0 && t <= 1.0));
    }
}
