//! What-if options per target, as in the paper's robustness tests (Section IV-C): force the
//! motion model of an area (yield <-> pass), fix its time to lane change T, restrict sampling to
//! given areas, or set the area weights. The response marks every overridden part.

use crate::areas::{self, Area, InsertionArea, MotionModel, N_AREAS, Neighbours};
use crate::error::{Error, Result};
use crate::kinematics::DT;
use crate::sampler::SamplerOptions;
use crate::scene::Scene;
use serde::{Deserialize, Serialize};

/// A motion model a what-if may force on a lane-change area.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForcedModel {
    /// Enter the gap behind the area's reference vehicle.
    Yield,
    /// Enter the gap ahead of it.
    Pass,
}

/// Overrides of one area, as they arrive.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AreaOverrideInput {
    /// The area (the paper's number, 1..=5).
    pub area: u8,
    /// The motion model to use instead of the area's own (lane-change areas only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ForcedModel>,
    /// T (s) for every sample instead of a draw from SIMP's TTLC distribution (lane-change
    /// areas only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ttlc: Option<f64>,
}

/// The what-if options of one target, as they arrive.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WhatIfInput {
    /// The target they apply to (one of the request's targets).
    pub target: u64,
    /// Sample only these areas (paper numbers); the weights are renormalised over them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub areas: Option<Vec<u8>>,
    /// Weights to use instead of SIMP's, in area order (0 for masked areas); normalised.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<Vec<f64>>,
    /// Per-area overrides.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub overrides: Vec<AreaOverrideInput>,
}

/// The validated what-if options of one target; the default ([`WhatIf::NONE`]) overrides
/// nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct WhatIf {
    /// Weights instead of SIMP's (normalised).
    pub weights: Option<[f64; N_AREAS]>,
    /// Areas sampling is restricted to.
    pub only: Option<[bool; N_AREAS]>,
    /// Forced motion model per area.
    pub model: [Option<MotionModel>; N_AREAS],
    /// Fixed T per area (s).
    pub ttlc: [Option<f64>; N_AREAS],
}

/// Which parts of an area a what-if changed, as the response names them.
pub const OVERRIDDEN_WEIGHT: &str = "weight";
/// See [`OVERRIDDEN_WEIGHT`].
pub const OVERRIDDEN_MODEL: &str = "model";
/// See [`OVERRIDDEN_WEIGHT`].
pub const OVERRIDDEN_TTLC: &str = "ttlc";

impl Default for WhatIf {
    fn default() -> Self {
        WhatIf::NONE
    }
}

impl WhatIf {
    /// No overrides.
    pub const NONE: WhatIf = WhatIf {
        weights: None,
        only: None,
        model: [None; N_AREAS],
        ttlc: [None; N_AREAS],
    };

    /// The weights to sample by: SIMP's `simp` or the given ones, zeroed outside the areas
    /// sampling is restricted to and renormalised.
    pub fn weights(&self, simp: &[f64; N_AREAS]) -> [f64; N_AREAS] {
        let mut w = self.weights.unwrap_or(*simp);
        let Some(only) = self.only else { return w };
        for (w, keep) in w.iter_mut().zip(only) {
            if !keep {
                *w = 0.0;
            }
        }
        let total: f64 = w.iter().sum();
        if total > 0.0 {
            w.iter_mut().for_each(|v| *v /= total);
        }
        w
    }

    /// The parts of area `a` this what-if overrides.
    pub fn overridden(&self, a: usize) -> Vec<String> {
        let mut v = Vec::new();
        if self.weights.is_some() || self.only.is_some() {
            v.push(OVERRIDDEN_WEIGHT.to_string());
        }
        if self.model[a].is_some() {
            v.push(OVERRIDDEN_MODEL.to_string());
        }
        if self.ttlc[a].is_some() {
            v.push(OVERRIDDEN_TTLC.to_string());
        }
        v
    }

    /// Each area's motion model: its own or the forced one. An area whose model is forced to
    /// the other one takes the observed vehicles of its pair (the paper's areas come in
    /// yield/pass pairs around one reference vehicle: 1/2 and 3/4).
    pub fn force_models(&self, areas: &mut [InsertionArea; N_AREAS]) -> [MotionModel; N_AREAS] {
        let own = areas.each_ref().map(|a| a.area.model());
        let observed = areas.each_ref().map(|a| a.observed);
        std::array::from_fn(|a| match self.model[a] {
            Some(m) if m != own[a] => {
                areas[a].observed = observed[a ^ 1];
                m
            }
            _ => own[a],
        })
    }
}

/// The what-if options in target order: each names a target once, and only existing areas.
pub fn validate(
    scene: &Scene,
    targets: &[u64],
    inputs: Vec<WhatIfInput>,
    sampler: &SamplerOptions,
) -> Result<Vec<WhatIf>> {
    let mut out = vec![WhatIf::default(); targets.len()];
    let mut seen = vec![false; targets.len()];
    for (i, w) in inputs.into_iter().enumerate() {
        let field = |name: &str| format!("what_if[{i}].{name}");
        let t = targets
            .iter()
            .position(|&id| id == w.target)
            .ok_or_else(|| {
                Error::field(
                    field("target"),
                    format!("vehicle {} is not one of the request's targets", w.target),
                )
            })?;
        if std::mem::replace(&mut seen[t], true) {
            return Err(Error::field(
                field("target"),
                format!("vehicle {} has what-if options twice", w.target),
            ));
        }
        // Validation ran on the scene, so every target is in it.
        let Some(p) = scene.get(w.target) else {
            return Err(Error::field(field("target"), "not in the scene"));
        };
        let areas = areas::insertion_areas(scene, p, &Neighbours::find(scene, p));
        out[t] = w.check(&areas, sampler, &field)?;
    }
    Ok(out)
}

/// The index of area number `n`, which must exist.
fn existing_area(areas: &[InsertionArea; N_AREAS], n: u8, field: String) -> Result<usize> {
    let a = (n as usize)
        .checked_sub(1)
        .and_then(Area::from_index)
        .ok_or_else(|| Error::field(field.clone(), format!("area {n} is not 1..=5")))?
        .index();
    if !areas[a].exists {
        return Err(Error::field(
            field,
            format!(
                "area {n} is masked in this scene ({})",
                areas[a].reason.unwrap_or("it does not exist")
            ),
        ));
    }
    Ok(a)
}

impl WhatIfInput {
    fn check(
        self,
        areas: &[InsertionArea; N_AREAS],
        sampler: &SamplerOptions,
        field: &dyn Fn(&str) -> String,
    ) -> Result<WhatIf> {
        let mut out = WhatIf::default();
        if let Some(list) = self.areas {
            if list.is_empty() {
                return Err(Error::field(field("areas"), "must name at least one area"));
            }
            let mut only = [false; N_AREAS];
            for (k, n) in list.into_iter().enumerate() {
                only[existing_area(areas, n, field(&format!("areas[{k}]")))?] = true;
            }
            out.only = Some(only);
        }
        if let Some(w) = self.weights {
            out.weights = Some(check_weights(areas, &w, &field("weights"))?);
        }
        if let (Some(w), Some(only)) = (out.weights, out.only)
            && !w.iter().zip(only).any(|(w, o)| o && *w > 0.0)
        {
            return Err(Error::field(
                field("areas"),
                "every area named has weight 0 in what_if.weights",
            ));
        }
        if self.overrides.len() > N_AREAS {
            return Err(Error::field(
                field("overrides"),
                format!(
                    "at most one override per area ({N_AREAS}), got {}",
                    self.overrides.len()
                ),
            ));
        }
        let mut seen = [false; N_AREAS];
        for (k, o) in self.overrides.into_iter().enumerate() {
            let f = |name: &str| field(&format!("overrides[{k}].{name}"));
            let a = existing_area(areas, o.area, f("area"))?;
            if std::mem::replace(&mut seen[a], true) {
                return Err(Error::field(
                    f("area"),
                    format!(
                        "area {} is overridden twice: give its model and T in one override",
                        o.area
                    ),
                ));
            }
            let lane_change = areas[a].area.model() != MotionModel::Keep;
            if let Some(m) = o.model {
                let m = match m {
                    ForcedModel::Yield => MotionModel::Yield,
                    ForcedModel::Pass => MotionModel::Pass,
                };
                if !lane_change {
                    return Err(Error::field(
                        f("model"),
                        "the keep area has no lane change to force",
                    ));
                }
                if areas[a].reference.is_none_or(|r| r.is_virtual()) && m != areas[a].area.model() {
                    return Err(Error::field(
                        f("model"),
                        format!("area {} has no real reference vehicle to yield to", o.area),
                    ));
                }
                out.model[a] = Some(m);
            }
            if let Some(t) = o.ttlc {
                if !lane_change {
                    return Err(Error::field(
                        f("ttlc"),
                        "the keep area has no lane change to time",
                    ));
                }
                if !(t.is_finite() && (DT..=sampler.max_ttlc).contains(&t)) {
                    return Err(Error::field(
                        f("ttlc"),
                        format!(
                            "must be between {DT} and sampler.max_ttlc = {} s",
                            sampler.max_ttlc
                        ),
                    ));
                }
                out.ttlc[a] = Some(t);
            }
        }
        Ok(out)
    }
}

/// Given weights: one per area, finite, non-negative, 0 on masked areas, not all 0; normalised.
fn check_weights(
    areas: &[InsertionArea; N_AREAS],
    w: &[f64],
    field: &str,
) -> Result<[f64; N_AREAS]> {
    if w.len() != N_AREAS {
        return Err(Error::field(
            field,
            format!("must hold {N_AREAS} weights (areas 1..=5), got {}", w.len()),
        ));
    }
    for (a, &v) in w.iter().enumerate() {
        if !(v.is_finite() && v >= 0.0) {
            return Err(Error::field(
                format!("{field}[{a}]"),
                "must be a finite number >= 0",
            ));
        }
        if v > 0.0 && !areas[a].exists {
            return Err(Error::field(
                format!("{field}[{a}]"),
                format!(
                    "area {} is masked in this scene: its weight must be 0",
                    a + 1
                ),
            ));
        }
    }
    // Relative to the largest first, so weights near f64::MAX do not overflow their sum.
    let largest = w.iter().copied().fold(0.0, f64::max);
    if largest <= 0.0 {
        return Err(Error::field(field, "must not all be 0"));
    }
    let total: f64 = w.iter().map(|v| v / largest).sum();
    Ok(std::array::from_fn(|a| w[a] / largest / total))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn restricted_weights_are_renormalised_by_hand() {
        let simp = [0.1, 0.3, 0.0, 0.0, 0.6];
        let w = WhatIf {
            only: Some([false, true, false, false, true]),
            ..Default::default()
        };
        let got = w.weights(&simp);
        assert!((got[1] - 1.0 / 3.0).abs() < 1e-12 && (got[4] - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(got[0], 0.0);
        let set = WhatIf {
            weights: Some([0.5, 0.5, 0.0, 0.0, 0.0]),
            ..Default::default()
        };
        assert_eq!(set.weights(&simp), [0.5, 0.5, 0.0, 0.0, 0.0]);
        assert_eq!(WhatIf::default().weights(&simp), simp);
        assert_eq!(set.overridden(3), vec!["weight"]);
        assert!(WhatIf::default().overridden(0).is_empty());
    }
}
