//! The predictor and the sampler on networks that are plain functions (`net::RowFn`), without
//! any model file or runtime: allocation of the samples over the areas, bounded redraws,
//! determinism across worker counts, and actions that reach the rolled-out trajectories.

mod common;

use scenecast::areas::{MotionModel, N_AREAS};
use scenecast::cvae::Decoder;
use scenecast::features::{self, N_ACTION, N_LATENT, N_SIMP_FEATURES, StateLayout};
use scenecast::models::ModelSet;
use scenecast::net::{Net, RowFn};
use scenecast::predictor::Predictor;
use scenecast::sampler;
use scenecast::simp::{self, Simp};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::sync::Arc;

/// Area weight logits of the mock SIMP (areas 1-4, then keep).
const LOGITS: [f32; N_AREAS] = [1.0, 0.0, -0.5, -1.0, 2.0];

/// A SIMP that answers `LOGITS` for every target, every area's TTLC N(2 s, 0.3 s) and
/// destination y_s N(`destination`, `spread`).
fn mock_simp(destination: f32, spread: f32) -> Simp {
    let width = simp::output_width(1);
    let net = RowFn::new(N_SIMP_FEATURES, width, move |_x: &[f32], y: &mut [f32]| {
        y[..N_AREAS].copy_from_slice(&LOGITS);
        for a in 0..N_AREAS {
            // alpha logit, mu_s, mu_t, ln sigma_s, ln sigma_t, pre-tanh rho
            let c = &mut y[N_AREAS + a * 6..N_AREAS + (a + 1) * 6];
            c.copy_from_slice(&[0.0, destination, 2.0, spread.ln(), 0.3f32.ln(), 0.0]);
        }
    });
    Simp::new(Arc::new(net), 1, Default::default()).unwrap()
}

/// A decoder whose every action is `action` (lateral layout: dvx_pred, dv_pred, dvx_ref,
/// dv_ref per step), whatever the condition and z.
fn constant_decoder(m: MotionModel, action: [f32; N_ACTION]) -> Decoder {
    let width = features::condition_len(m, StateLayout::Lateral) + N_LATENT;
    let net: Arc<dyn Net> = Arc::new(RowFn::new(
        width,
        N_ACTION,
        move |_x: &[f32], y: &mut [f32]| y.copy_from_slice(&action),
    ));
    Decoder::new(m, StateLayout::Lateral, net).unwrap()
}

/// Models of mocks: lane changes accelerate sideways by `lateral` m/s per step (mirrored into
/// the direction of the move), keep does nothing; SIMP as [`mock_simp`].
fn mock_models(lateral: f32, destination: f32, spread: f32) -> Arc<ModelSet> {
    let mut decoders = BTreeMap::new();
    for m in [MotionModel::Yield, MotionModel::Pass] {
        decoders.insert(m, constant_decoder(m, [lateral, 0.0, 0.0, 0.0]));
    }
    decoders.insert(
        MotionModel::Keep,
        constant_decoder(MotionModel::Keep, [0.0; 4]),
    );
    Arc::new(ModelSet::from_nets(
        &format!("mock-{lateral}"),
        mock_simp(destination, spread),
        decoders,
    ))
}

fn predict(models: &Arc<ModelSet>, workers: usize, body: Value) -> Value {
    let req = scenecast::api::PredictRequest::from_json(&serde_json::to_vec(&body).unwrap())
        .unwrap()
        .validate(&Default::default())
        .unwrap();
    let r = Predictor::new(models.clone(), workers)
        .unwrap()
        .predict(&req)
        .unwrap();
    common::strip_timing(serde_json::to_value(r).unwrap())
}

fn target(resp: &Value, id: u64) -> &Value {
    resp["predictions"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["id"] == id)
        .unwrap()
}

#[test]
fn samples_are_allocated_by_the_mock_weights() {
    let models = mock_models(0.05, 0.0, 50.0);
    let r = predict(
        &models,
        2,
        json!({"scene": common::scene(), "targets": [1], "samples": 100, "seed": 3}),
    );
    let areas = target(&r, 1)["areas"].as_array().unwrap();
    let weights: Vec<f64> = areas
        .iter()
        .map(|a| a["weight"].as_f64().unwrap())
        .collect();
    let exists: Vec<bool> = areas
        .iter()
        .map(|a| a["exists"].as_bool().unwrap())
        .collect();
    // The weights are the softmax of the mock's logits over the areas that exist.
    let z: f64 = (0..N_AREAS)
        .filter(|&a| exists[a])
        .map(|a| (LOGITS[a] as f64).exp())
        .sum();
    for a in 0..N_AREAS {
        let want = if exists[a] {
            (LOGITS[a] as f64).exp() / z
        } else {
            0.0
        };
        assert!(
            (weights[a] - want).abs() < 1e-6,
            "area {a}: {} != {want}",
            weights[a]
        );
    }
    let want = sampler::allocate(&weights, 100, 0.01);
    let got: Vec<usize> = areas
        .iter()
        .map(|a| a["n_samples"].as_u64().unwrap() as usize)
        .collect();
    assert_eq!(got, want);
    assert_eq!(got.iter().sum::<usize>(), 100);
}

#[test]
fn the_same_seed_gives_the_same_answer_on_one_and_two_workers() {
    let models = mock_models(0.05, 0.0, 50.0);
    let body = json!({"scene": common::scene(), "samples": 32, "seed": 11});
    let one = predict(&models, 1, body.clone());
    let two = predict(&models, 2, body);
    assert_eq!(one, two);
    assert!(one["predictions"].as_array().unwrap().len() > 1);
}

#[test]
fn final_states_that_always_fail_are_redrawn_exactly_max_sample_redraws_times() {
    // Every destination the mock SIMP allows lies 500 m away within 1 m, which no 2-4 s
    // roll-out reaches: every attempt fails the final-state check, every sample is redrawn
    // `max_sample_redraws` times and then kept as exhausted.
    let models = mock_models(0.05, 500.0, 1.0);
    let redraws = 3;
    let r = predict(
        &models,
        2,
        json!({"scene": common::scene(), "targets": [1], "samples": 40, "seed": 5,
               "sampler": {"max_sample_redraws": redraws}}),
    );
    let mut sampled = 0;
    for a in target(&r, 1)["areas"].as_array().unwrap() {
        let n = a["n_samples"].as_u64().unwrap();
        let rd = &a["redraws"];
        // A redraw is counted once, by the first check that refused the attempt (a few
        // attempts overlap the reference before their end).
        let whole = rd["final_state"].as_u64().unwrap() + rd["overlap"].as_u64().unwrap();
        assert_eq!(whole, n * redraws, "area {}: {rd}", a["area"]);
        assert_eq!(rd["exhausted"].as_u64().unwrap(), n, "area {}", a["area"]);
        assert_eq!(a["samples"].as_array().unwrap().len() as u64, n);
        sampled += n;
    }
    assert_eq!(sampled, 40);
    // With a destination the roll-outs can reach, the same request needs fewer redraws.
    let easy = predict(
        &mock_models(0.05, 0.0, 50.0),
        2,
        json!({"scene": common::scene(), "targets": [1], "samples": 40, "seed": 5,
               "sampler": {"max_sample_redraws": redraws}}),
    );
    let exhausted: u64 = target(&easy, 1)["areas"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["redraws"]["exhausted"].as_u64().unwrap())
        .sum();
    assert!(exhausted < 40, "{exhausted} of 40 exhausted");
}

#[test]
fn lateral_actions_reach_the_rolled_out_trajectory() {
    // Every lane-change action adds 0.05 m/s of lateral speed towards the target lane, so up to
    // the insertion the second difference of the lateral position is 0.05 m/s * 0.1 s, signed
    // by the direction of the move (x grows to the right); keep does nothing, so its lateral
    // speed stays the scene's -0.2 m/s.
    let models = mock_models(0.05, 0.0, 50.0);
    let r = predict(
        &models,
        1,
        json!({"scene": common::scene(), "targets": [1], "samples": 40, "seed": 2}),
    );
    let mut checked = 0;
    for a in target(&r, 1)["areas"].as_array().unwrap() {
        let name = a["name"].as_str().unwrap();
        for s in a["samples"].as_array().unwrap() {
            let x: Vec<f64> = serde_json::from_value(s["pred"]["x"].clone()).unwrap();
            assert_eq!(x.len(), 40);
            let until = s["insertion_step"].as_u64().map_or(x.len(), |k| k as usize);
            let want = match name {
                "keep" => 0.0,
                n if n.starts_with("left") => -0.005,
                _ => 0.005,
            };
            for k in 1..until.saturating_sub(1) {
                let d2 = x[k + 1] - 2.0 * x[k] + x[k - 1];
                assert!(
                    (d2 - want).abs() < 1e-4,
                    "{name} step {k}: {d2}, expected {want}"
                );
            }
            if name == "keep" {
                assert!((x[1] - x[0] + 0.02).abs() < 1e-4, "keep moves at -0.2 m/s");
            }
            checked += 1;
        }
    }
    assert_eq!(checked, 40);
}
