//! The questions a planner asks, on a real server with the bundled (trained) models: ego plans,
//! what-ifs, and tracks instead of snapshots (docs/planner-queries.md).

mod common;

use common::{TestServer, scene};
use serde_json::{Value, json};
use std::path::PathBuf;

/// A server on the bundled models.
async fn server() -> TestServer {
    let models = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    TestServer::start_with(|a| a.models = models, true).await
}

/// A plan for a vehicle in lane 1 at `y0`, `v0`: constant acceleration `a` for `n` steps.
fn plan(name: &str, y0: f64, v0: f64, a: f64, n: usize) -> Value {
    let (mut y, mut v) = (y0, v0);
    let (mut ys, mut vs) = (vec![], vec![]);
    for _ in 0..n {
        let v2 = (v + a * 0.1).max(0.0);
        y += 0.5 * (v + v2) * 0.1;
        v = v2;
        ys.push(y);
        vs.push(v);
    }
    json!({"name": name, "x": vec![1.8; n], "y": ys, "speed": vs})
}

/// Vehicle 2 of `scene()` (lane 1, y = 92, 22 m/s) is the reference of target 1's left areas.
fn ego_request(plans: Vec<Value>, seed: u64) -> Value {
    json!({"scene": scene(), "targets": [1], "samples": 64, "seed": seed,
           "ego": {"id": 2, "plans": plans},
           // SIMP gives the pass area little weight here; sample it alone.
           "what_if": [{"target": 1, "areas": [2]}]})
}

/// Area `a` (1-based) of the first target of a prediction set.
fn area(set: &Value, a: usize) -> &Value {
    &set["predictions"][0]["areas"][a - 1]
}

/// Share of an area's samples whose predicted vehicle ends ahead of the reference.
fn ends_ahead(area: &Value) -> f64 {
    let s = area["samples"].as_array().expect("samples");
    let last = |t: &Value| {
        t["y"]
            .as_array()
            .and_then(|y| y.last())
            .and_then(Value::as_f64)
    };
    let ahead = s
        .iter()
        .filter(|s| last(&s["pred"]) > last(&s["ref"]))
        .count();
    ahead as f64 / s.len() as f64
}

#[tokio::test]
async fn the_ego_plan_moves_the_pass_outcome_and_the_ego_follows_it() {
    let s = server().await;
    let brake = plan("brake", 92.0, 22.0, -6.0, 40);
    let accelerate = plan("accelerate", 92.0, 22.0, 2.0, 40);
    let (status, body) = s
        .post(&ego_request(vec![brake.clone(), accelerate], 11))
        .await;
    assert_eq!(status, 200, "{body}");
    let plans = body["plans"].as_array().unwrap();
    assert_eq!(plans.len(), 2);
    assert_eq!(plans[0]["name"], "brake");
    let (after_brake, after_accel) = (area(&plans[0], 2), area(&plans[1], 2));
    assert_eq!(after_brake["conditioned_on_plan"], true);
    assert_eq!(after_brake["n_samples"], 64);
    // Braking opens the gap ahead of the ego: the target passes it more often.
    let (b, a) = (ends_ahead(after_brake), ends_ahead(after_accel));
    assert!(
        b > a + 0.5,
        "ends ahead: {b} after braking, {a} after accelerating"
    );
    // The ego's returned track, and the reference track of every sample, is the plan.
    let to_f32 = |v: &Value| -> Vec<f32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    for field in ["x", "y", "speed"] {
        assert_eq!(
            to_f32(&plans[0]["ego"][field]),
            to_f32(&brake[field]),
            "{field}"
        );
        for sample in after_brake["samples"].as_array().unwrap() {
            assert_eq!(
                to_f32(&sample["ref"][field]),
                to_f32(&brake[field]),
                "{field}"
            );
        }
    }
    // Every sample covers the horizon; the keep area, without the ego, is not conditioned.
    for sample in after_brake["samples"].as_array().unwrap() {
        assert_eq!(sample["pred"]["x"].as_array().unwrap().len(), 40);
    }
    assert!(area(&plans[0], 5).get("conditioned_on_plan").is_none());
    // The request's counters count the work once: the set without a plan, and of each plan
    // the areas sampled for it.
    let calls = |v: &Value| v["redraws"]["decoder_calls"].as_u64().unwrap_or(0);
    let conditioned: u64 = plans
        .iter()
        .flat_map(|p| p["predictions"][0]["areas"].as_array().unwrap())
        .filter(|a| a["conditioned_on_plan"] == true)
        .map(calls)
        .sum();
    assert_eq!(calls(&body), calls(&body["predictions"][0]) + conditioned);
    s.stop().await.unwrap();
}

#[tokio::test]
async fn a_plans_samples_do_not_depend_on_the_other_plans() {
    let s = server().await;
    let (p1, p2) = (
        plan("hold", 92.0, 22.0, 0.0, 25),
        plan("brake", 92.0, 22.0, -3.0, 40),
    );
    let (status, both) = s.post(&ego_request(vec![p1.clone(), p2.clone()], 5)).await;
    assert_eq!(status, 200, "{both}");
    for (k, p) in [p1, p2].into_iter().enumerate() {
        let (status, alone) = s.post(&ego_request(vec![p], 5)).await;
        assert_eq!(status, 200, "{alone}");
        assert_eq!(alone["plans"][0], both["plans"][k], "plan {k}");
        // The set without a plan is the same in both requests too.
        assert_eq!(alone["predictions"], both["predictions"]);
    }
    s.stop().await.unwrap();
}

#[tokio::test]
async fn forcing_yield_on_a_pass_area_puts_the_target_behind_its_reference() {
    let s = server().await;
    let req = |overrides: Value| {
        json!({"scene": scene(), "targets": [1], "samples": 64, "seed": 3,
               "what_if": [{"target": 1, "weights": [0, 1, 0, 0, 0], "overrides": overrides}]})
    };
    let (status, pass) = s.post(&req(json!([]))).await;
    assert_eq!(status, 200, "{pass}");
    let (status, forced) = s.post(&req(json!([{"area": 2, "model": "yield"}]))).await;
    assert_eq!(status, 200, "{forced}");
    let (p, f) = (area(&pass, 2), area(&forced, 2));
    assert_eq!(p["model"], "pass");
    assert_eq!(f["model"], "yield");
    assert_eq!(f["overridden"], json!(["weight", "model"]));
    assert_eq!(p["weight"], 1.0);
    // The paper's Fig. 4: passing, the target ends ahead of the reference; made to yield, behind.
    let (ahead_pass, ahead_yield) = (ends_ahead(p), ends_ahead(f));
    assert!(
        ahead_pass > 0.8 && ahead_yield < 0.2,
        "ends ahead: {ahead_pass} passing, {ahead_yield} yielding"
    );
    s.stop().await.unwrap();
}

#[tokio::test]
async fn a_fixed_ttlc_of_one_second_completes_the_move_within_about_a_second() {
    let s = server().await;
    let req = |ttlc: f64| {
        json!({"scene": scene(), "targets": [1], "samples": 64, "seed": 9,
               "what_if": [{"target": 1, "areas": [2], "overrides": [{"area": 2, "ttlc": ttlc}]}]})
    };
    let (status, body) = s.post(&req(1.0)).await;
    assert_eq!(status, 200, "{body}");
    let a = area(&body, 2);
    assert_eq!(a["overridden"], json!(["weight", "ttlc"]));
    let samples = a["samples"].as_array().unwrap();
    // Target 1 starts on its lane's centre (x = 5.4); the mark to the left lane is at 3.6.
    let x_at = |s: &Value, k: usize| s["pred"]["x"][k].as_f64().unwrap();
    for s in samples {
        assert_eq!(s["ttlc"], 1.0);
        let step = s["insertion_step"].as_u64().expect("inserted");
        assert!(step <= 15, "inserted at step {step}");
        assert!(
            x_at(s, 14) < 3.6,
            "not across the mark at 1.5 s: {}",
            x_at(s, 14)
        );
    }
    // With T = 3 s the same target crosses later.
    let (status, late) = s.post(&req(3.0)).await;
    assert_eq!(status, 200, "{late}");
    let mut steps: Vec<u64> = area(&late, 2)["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["insertion_step"].as_u64().unwrap_or(99))
        .collect();
    steps.sort();
    assert!(
        steps[steps.len() / 2] >= 25,
        "median insertion step {}",
        steps[steps.len() / 2]
    );
    s.stop().await.unwrap();
}

#[tokio::test]
async fn history_in_state_out_is_the_forward_filter() {
    let s = server().await;
    // 2 s of a synthetic track: 20 m/s, drifting left at 0.5 m/s, with a few cm of noise.
    let noise = |k: usize| 0.03 * ((k * 7919 % 13) as f64 / 6.0 - 1.0);
    let (mut t, mut x, mut y) = (vec![], vec![], vec![]);
    for k in 0..=20 {
        let tk = -2.0 + 0.1 * k as f64;
        t.push(tk);
        x.push(5.9 - 0.5 * (tk + 2.0) + noise(k));
        y.push(100.0 + 20.0 * tk + noise(k + 3));
    }
    let (now_x, now_y) = (x.pop().unwrap(), y.pop().unwrap());
    t.pop();
    let mut sc = scene();
    sc["vehicles"][0] = json!({"id": 1, "x": now_x, "y": now_y,
                               "history": {"t": t, "x": x, "y": y}});
    let (status, body) = s
        .post(&json!({"scene": sc, "targets": [1], "samples": 8, "seed": 1}))
        .await;
    assert_eq!(status, 200, "{body}");
    let state = &body["predictions"][0]["state"];
    let (ts, xs, ys) = (
        t.iter().copied().chain([0.0]).collect::<Vec<_>>(),
        x.iter().copied().chain([now_x]).collect::<Vec<_>>(),
        y.iter().copied().chain([now_y]).collect::<Vec<_>>(),
    );
    let want = scenecast::ekf::current_state(&ts, &xs, &ys).unwrap();
    for (field, w) in [
        ("x", want.x),
        ("y", want.y),
        ("speed", want.speed),
        ("lateral_velocity", want.lateral_velocity),
        ("acceleration", want.acceleration),
    ] {
        let got = state[field].as_f64().unwrap();
        assert!(
            (got - w).abs() < 1e-9,
            "{field}: {got} against the filter's {w}"
        );
    }
    assert!(
        (want.speed - 20.0).abs() < 1.0 && (want.lateral_velocity + 0.5).abs() < 0.3,
        "{want:?}"
    );
    // A vehicle without a history reports no state.
    let (_, plain) = s
        .post(&json!({"scene": scene(), "targets": [1], "samples": 8, "seed": 1}))
        .await;
    assert!(plain["predictions"][0].get("state").is_none());
    s.stop().await.unwrap();
}

#[tokio::test]
async fn bad_planner_input_is_a_422_naming_the_field() {
    let s = server().await;
    let good = || ego_request(vec![plan("hold", 92.0, 22.0, 0.0, 10)], 1);
    let with = |f: &dyn Fn(&mut Value)| {
        let mut r = good();
        f(&mut r);
        r
    };
    let mut jump = plan("jump", 92.0, 22.0, 0.0, 10);
    jump["y"][4] = json!(150.0);
    let mut backwards = scene();
    backwards["vehicles"][0]["history"] =
        json!({"t": [-0.3, -0.1, -0.2], "x": [5.4, 5.4, 5.4], "y": [94.0, 98.0, 96.0]});
    let cases: Vec<(Value, &str)> = vec![
        (with(&|r| r["ego"]["id"] = json!(99)), "ego.id"),
        (
            with(&|r| r["ego"]["plans"] = json!([jump.clone()])),
            "ego.plans[0].y[4]",
        ),
        (with(&|r| r["targets"] = json!([1, 2])), "targets[1]"),
        (
            with(&|r| r["scene"] = backwards.clone()),
            "scene.vehicles[0].history.t[1]",
        ),
        (
            // One lane: the left areas are masked.
            json!({"scene": {"road": {"lane_markings": [0.0, 3.6, 7.2]},
                             "vehicles": [{"id": 1, "x": 1.8, "y": 50.0, "speed": 20.0}]},
                   "what_if": [{"target": 1, "areas": [1]}]}),
            "what_if[0].areas[0]",
        ),
        (
            with(&|r| {
                r["what_if"] = json!([{"target": 1, "overrides": [{"area": 5, "ttlc": 1.0}]}])
            }),
            "what_if[0].overrides[0].ttlc",
        ),
    ];
    for (req, field) in cases {
        let (status, body) = s.post(&req).await;
        assert_eq!(status, 422, "{field}: {body}");
        assert_eq!(body["error"]["field"], field, "{body}");
    }
    // NaN is not JSON, but encoders write it: the field is named all the same.
    let text = serde_json::to_string(&good())
        .unwrap()
        .replacen("22.0", "NaN", 1);
    let nan_field = {
        let (status, _, body) = s.post_raw(text).await;
        assert_eq!(status, 422, "{body}");
        body["error"]["field"].as_str().unwrap().to_string()
    };
    assert!(
        nan_field.starts_with("scene.vehicles[") || nan_field.starts_with("ego.plans[0]"),
        "{nan_field}"
    );
    let mut body = good();
    body["ego"]["plans"][0]["speed"][3] = json!(1.0);
    let text = serde_json::to_string(&body).unwrap().replace(
        "\"speed\":[22.0,22.0,22.0,1.0",
        "\"speed\":[22.0,22.0,22.0,NaN",
    );
    let (status, _, body) = s.post_raw(text).await;
    assert_eq!(status, 422, "{body}");
    assert_eq!(body["error"]["field"], "ego.plans[0].speed[3]");
    s.stop().await.unwrap();
}
