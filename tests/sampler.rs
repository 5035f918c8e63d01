//! Algorithm 1's roll-out lengths on real decoders (the untrained test models): as served,
//! min(T, horizon) with the final-state check at T; for the evaluation, the whole horizon with
//! the check still at step T, and none when T lies beyond the horizon.

mod common;

use scenecast::areas::{self, Agent, Area, MotionModel, Neighbours};
use scenecast::gmm::{Component2, Gmm2};
use scenecast::models::ModelSet;
use scenecast::sampler::{AreaTask, RolloutLength, SamplerOptions, sample_group};
use scenecast::scene::{Scene, SceneLimits};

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

fn run(
    t_mean: f64,
    length: RolloutLength,
    epsilon: f64,
) -> (Vec<usize>, scenecast::sampler::Redraws) {
    let models = ModelSet::load(&common::models_dir()).unwrap();
    let input = serde_json::from_value(common::scene()).unwrap();
    let scene = Scene::validate(input, &SceneLimits::default()).unwrap();
    let p = scene.get(1).unwrap();
    let n = Neighbours::find(&scene, p);
    let ia = areas::insertion_areas(&scene, p, &n);
    let g = gmm(t_mean);
    let task = AreaTask {
        area: &ia[Area::LeftAhead.index()],
        gmm: &g,
        pred: Agent::of(p),
        n: 6,
        horizon_steps: 40,
        length,
        seed: 3,
    };
    let opts = SamplerOptions {
        final_density_epsilon: epsilon,
        // Only the final-state check may redraw here.
        max_step_redraws: 0,
        limits: scenecast::kinematics::Limits {
            max_accel: 1e9,
            max_decel: 1e9,
            max_lateral_speed: 1e9,
        },
        ..Default::default()
    };
    let out = sample_group(&[task], models.decoder(MotionModel::Pass).unwrap(), &opts)
        .unwrap()
        .remove(0);
    let lens = out.samples.iter().map(|s| s.pred.len()).collect();
    (lens, out.redraws)
}

#[test]
fn served_roll_outs_stop_at_t_and_evaluation_roll_outs_run_the_horizon() {
    // T ~ 0.95 s: 10 steps as served, 40 for the evaluation.
    let (served, r) = run(0.95, RolloutLength::UntilTtlc, 0.0);
    assert_eq!(served, vec![10; 6]);
    assert_eq!(r.final_state, 0);
    let (eval, _) = run(0.95, RolloutLength::Horizon, 0.0);
    assert_eq!(eval, vec![40; 6]);
}

#[test]
fn the_final_state_check_applies_at_t_and_only_within_the_horizon() {
    // An epsilon no density reaches refuses every sample that reaches T: 5 redraws each, in
    // both modes.
    for length in [RolloutLength::UntilTtlc, RolloutLength::Horizon] {
        let (_, r) = run(0.95, length, 1e9);
        assert_eq!(r.final_state, 6 * 5, "{length:?}");
        assert_eq!(r.exhausted, 6, "{length:?}");
    }
    // T = 6 s lies beyond the 4 s horizon: nothing reaches T, nothing is checked.
    let (lens, r) = run(6.0, RolloutLength::Horizon, 1e9);
    assert_eq!(lens, vec![40; 6]);
    assert_eq!(r.final_state, 0);
    assert_eq!(r.exhausted, 0);
}
