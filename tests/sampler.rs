//! Algorithm 1's roll-outs on real decoders: every sample covers the whole horizon, a
//! lane-change sample inserts at the first step at or after T where P is past the lane mark and
//! goes on with the keep model, and the final-state check applies at step T (only when T falls
//! within the horizon). The untrained test models check the mechanics; the bundled trained
//! models check that an inserted vehicle really ends in its target lane.

mod common;

use scenecast::areas::{self, Agent, Area, MotionModel, Neighbours};
use scenecast::cancel::Cancel;
use scenecast::gmm::{Component2, Gmm2};
use scenecast::models::ModelSet;
use scenecast::sampler::{AreaSamples, AreaTask, Decoders, SamplerOptions, sample_group};
use scenecast::scene::{Scene, SceneLimits};
use serde_json::{Value, json};
use std::path::PathBuf;

/// A GMM with T ~ N(t_mean, 0.01^2) and y_s broad.
fn gmm(t_mean: f64) -> Gmm2 {
    Gmm2 {
        components: vec![Component2 {
            alpha: 1.0,
            mu: [0.0, t_mean],
            sigma: [1e3, 0.01],
            rho: 0.0,
        }],
    }
}

/// `n` samples of target 1's `area` in `scene` with `models`, 40 steps.
fn run(
    models: &ModelSet,
    scene: Value,
    area: Area,
    t_mean: f64,
    n: usize,
    opts: &SamplerOptions,
) -> AreaSamples {
    let input = serde_json::from_value(scene).unwrap();
    let scene = Scene::validate(input, &SceneLimits::default()).unwrap();
    let p = scene.get(1).unwrap();
    let nb = Neighbours::find(&scene, p);
    let ia = areas::insertion_areas(&scene, p, &nb);
    let g = gmm(t_mean);
    let task = AreaTask {
        area: &ia[area.index()],
        gmm: &g,
        pred: Agent::of(p),
        n,
        horizon_steps: 40,
        seed: 3,
        ego: None,
        fixed_ttlc: None,
        final_check: true,
    };
    let decoders = Decoders {
        area: models.decoder(area.model()).unwrap(),
        keep: models.decoder(MotionModel::Keep).unwrap(),
    };
    sample_group(&[task], decoders, opts, &Cancel::never())
        .unwrap()
        .remove(0)
}

/// Only the final-state check may redraw: no kinematic limits.
fn check_only(epsilon: f64) -> SamplerOptions {
    SamplerOptions {
        final_density_epsilon: epsilon,
        max_step_redraws: 0,
        limits: scenecast::kinematics::Limits {
            max_accel: 1e9,
            max_decel: 1e9,
            max_lateral_speed: 1e9,
            max_lateral_accel: 1e9,
        },
        ..Default::default()
    }
}

#[test]
fn every_sample_covers_the_horizon_and_inserts_after_t_past_the_mark() {
    let models = scenecast::tract::load_models(&common::models_dir()).unwrap();
    // P (lane 2, x = 5.4) moves left at 1.2 m/s: the mark at 3.6 is 1.5 s away; T ~ 0.95 s.
    let mut scene = common::scene();
    scene["vehicles"][0]["lateral_velocity"] = json!(-1.2);
    let out = run(&models, scene, Area::LeftAhead, 0.95, 16, &check_only(0.0));
    assert_eq!(out.samples.len(), 16);
    let mut inserted = 0;
    for s in &out.samples {
        assert_eq!(s.pred.len(), 40);
        assert_eq!(s.reference.len(), 40);
        assert!(s.reached);
        let Some(k) = s.insertion_step else { continue };
        inserted += 1;
        // Not before T (10 steps), past the mark at point k - 1 and not at any earlier point
        // from T on.
        assert!(k >= 10, "inserted at {k}");
        assert!(s.pred[k - 1][0] <= 3.6, "{:?}", s.pred[k - 1]);
        for p in &s.pred[9..k - 1] {
            assert!(p[0] > 3.6, "crossed before the insertion: {p:?}");
        }
    }
    assert!(inserted > 0, "no sample inserted");
    assert_eq!(out.redraws.final_state, 0);
}

#[test]
fn the_final_state_check_applies_at_t_and_only_within_the_horizon() {
    let models = scenecast::tract::load_models(&common::models_dir()).unwrap();
    // An epsilon no density reaches refuses every sample at step T: 5 redraws each.
    let out = run(
        &models,
        common::scene(),
        Area::LeftAhead,
        0.95,
        6,
        &check_only(1e9),
    );
    assert_eq!(out.redraws.final_state, 6 * 5);
    assert_eq!(out.redraws.exhausted, 6);
    assert!(
        out.samples
            .iter()
            .all(|s| s.attempts == 6 && s.pred.len() == 40)
    );
    // T = 6 s lies beyond the 4 s horizon: nothing reaches T, nothing is checked.
    let out = run(
        &models,
        common::scene(),
        Area::LeftAhead,
        6.0,
        6,
        &check_only(1e9),
    );
    assert!(out.samples.iter().all(|s| s.pred.len() == 40 && !s.reached));
    assert_eq!(out.redraws.final_state, 0);
    // Keep is checked at the horizon.
    let out = run(
        &models,
        common::scene(),
        Area::Keep,
        0.5,
        4,
        &check_only(1e9),
    );
    assert_eq!(out.redraws.final_state, 4 * 5);
    assert!(out.samples.iter().all(|s| s.insertion_step.is_none()));
}

#[test]
fn trained_models_carry_an_inserted_vehicle_on_in_its_target_lane() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let models = scenecast::tract::load_models(&dir).unwrap();
    assert!(models.manifest.trained, "the bundled models are trained");
    // P 0.6 m right of the mark into lane 1, moving left at 1 m/s, passing car 2 (30 m
    // behind); T ~ 0.6 s. Lane 1 is [0, 3.6], the road's left edge at 0.
    let scene = json!({
        "road": {"lane_markings": [0.0, 3.6, 7.2, 10.8]},
        "vehicles": [
            {"id": 1, "x": 4.2, "y": 100.0, "speed": 15.0, "lateral_velocity": -1.0},
            {"id": 2, "x": 1.8, "y": 70.0, "speed": 15.0},
            {"id": 3, "x": 1.8, "y": 150.0, "speed": 15.0},
            {"id": 4, "x": 5.4, "y": 140.0, "speed": 15.0},
            {"id": 5, "x": 9.0, "y": 100.0, "speed": 15.0}
        ]
    });
    let out = run(
        &models,
        scene,
        Area::LeftAhead,
        0.6,
        256,
        &SamplerOptions::default(),
    );
    assert_eq!(out.samples.len(), 256);
    for s in &out.samples {
        assert_eq!(s.pred.len(), 40);
        let k = s.insertion_step.expect("every sample inserts");
        assert!((6..=20).contains(&k), "inserted at step {k}");
        // In lane 1 with its 1.8 m body on the road (the sampler's road-edge check): a decoder
        // that carries the insertion's sideways speed on would otherwise leave it. A clamped
        // last braking step may overshoot by a few millimetres (half its speed times dt).
        let end = s.pred[39][0];
        assert!((0.89..3.6).contains(&end), "ends at x = {end}");
        assert!(s.pred.iter().all(|q| q[0] >= 0.89), "{:?}", s.pred);
        // The reference stays in lane 1 behind P.
        let r = s.reference[39];
        assert!((0.0..3.6).contains(&r[0]) && r[1] < s.pred[39][1], "{r:?}");
    }
}
