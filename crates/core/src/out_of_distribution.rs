//! Out-of-distribution warnings: which of a target's SIMP inputs lie far outside what the
//! models were trained on (the manifest's `training_ranges`), so that a planner knows when to
//! trust a prediction less. The service reports them per target and counts them in /metrics.

use crate::error::{Error, Result};
use crate::features::{N_SIMP_FEATURES, SIMP_FEATURES};
use serde::{Deserialize, Serialize};

/// How far past the training range an input must lie to be flagged, as a share of the range's
/// width: the extremes of the training rows are themselves rare, and a planner needs the
/// inputs the networks never came near, not every new record.
pub const MARGIN: f64 = 0.1;

/// The manifest's `training_ranges`: per SIMP feature, the smallest and largest value of the
/// training rows (written by the trainer, or by `scenecast_train.ranges` for a model directory).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingRanges {
    /// Feature names, in SIMP input order.
    pub names: Vec<String>,
    /// Smallest training value of each.
    pub min: Vec<f64>,
    /// Largest training value of each.
    pub max: Vec<f64>,
}

/// One flagged input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutOfRange {
    /// SIMP feature name.
    pub feature: String,
    /// Its value for this target.
    pub value: f64,
    /// The training range [min, max].
    pub training_range: [f64; 2],
}

impl TrainingRanges {
    /// Checks the ranges name this build's SIMP features and are finite and ordered.
    pub fn check(&self) -> Result<()> {
        if self.names != *SIMP_FEATURES
            || self.min.len() != N_SIMP_FEATURES
            || self.max.len() != N_SIMP_FEATURES
        {
            return Err(Error::Model(
                "training_ranges: names must be this build's SIMP features, with a min and a \
                 max each"
                    .into(),
            ));
        }
        if self
            .min
            .iter()
            .zip(&self.max)
            .any(|(lo, hi)| !(lo.is_finite() && hi.is_finite() && lo <= hi))
        {
            return Err(Error::Model(
                "training_ranges: every min and max must be finite, min <= max".into(),
            ));
        }
        Ok(())
    }

    /// The inputs of one feature vector outside [min - m, max + m], m = [`MARGIN`] x (max - min).
    pub fn flag(&self, x: &[f32; N_SIMP_FEATURES]) -> Vec<OutOfRange> {
        (0..N_SIMP_FEATURES)
            .filter_map(|i| {
                let (lo, hi, v) = (self.min[i], self.max[i], x[i] as f64);
                let m = MARGIN * (hi - lo);
                (v < lo - m || v > hi + m).then(|| OutOfRange {
                    feature: self.names[i].clone(),
                    value: v,
                    training_range: [lo, hi],
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_only_past_the_margin() {
        let r = TrainingRanges {
            names: SIMP_FEATURES.clone(),
            min: vec![0.0; N_SIMP_FEATURES],
            max: vec![10.0; N_SIMP_FEATURES],
        };
        r.check().unwrap();
        let mut x = [5.0f32; N_SIMP_FEATURES];
        assert!(r.flag(&x).is_empty());
        // Margin 1.0 either side: 10.9 and -0.9 pass, 11.5 and -1.5 do not.
        x[0] = 10.9;
        x[1] = -0.9;
        assert!(r.flag(&x).is_empty());
        x[0] = 11.5;
        x[3] = -1.5;
        let f = r.flag(&x);
        assert_eq!(f.len(), 2);
        assert_eq!(f[0].feature, SIMP_FEATURES[0]);
        assert_eq!((f[0].value, f[0].training_range), (11.5, [0.0, 10.0]));
        assert_eq!(f[1].feature, SIMP_FEATURES[3]);
        let bad = TrainingRanges {
            max: vec![-1.0; N_SIMP_FEATURES],
            ..r
        };
        assert!(bad.check().is_err());
    }
}
