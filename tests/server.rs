//! The service as a planner sees it: real scenes posted to the router (in process, without a
//! socket) and, for readiness, overload, the deadline and shutdown, to a real server on a
//! loopback port.

mod common;

use common::{InProcess, TestServer, big_scene, scene, strip_timing};
use serde_json::{Value, json};

fn request(targets: Value, samples: usize, seed: u64) -> Value {
    json!({"scene": scene(), "targets": targets, "samples": samples, "horizon": 4.0, "seed": seed})
}

#[tokio::test]
async fn predict_returns_every_area_with_consistent_samples() {
    let s = InProcess::start();
    let (status, r) = s.post(&request(json!([1]), 128, 7)).await;
    assert_eq!(status, 200, "{r}");
    assert_eq!(r["seed"], 7);
    assert_eq!(r["dt"], 0.1);
    let p = &r["predictions"][0];
    assert_eq!(p["id"], 1);
    assert_eq!(p["lane"], 2);
    let areas = p["areas"].as_array().unwrap();
    assert_eq!(areas.len(), 5);
    let wsum: f64 = areas.iter().map(|a| a["weight"].as_f64().unwrap()).sum();
    assert!((wsum - 1.0).abs() < 1e-9, "weights sum {wsum}");
    let nsum: u64 = areas.iter().map(|a| a["n_samples"].as_u64().unwrap()).sum();
    assert_eq!(nsum, 128);
    // The paper's figure: car2 = vehicle 2 for areas 1 and 2, car6 = vehicle 6, car4 = vehicle 5.
    let refs: Vec<Value> = areas.iter().map(|a| a["reference"]["id"].clone()).collect();
    assert_eq!(refs, vec![json!(2), json!(2), json!(6), json!(6), json!(5)]);
    for a in areas {
        let n = a["n_samples"].as_u64().unwrap() as usize;
        let samples = a["samples"].as_array().unwrap();
        assert_eq!(samples.len(), n);
        for smp in samples {
            // Every sample covers the whole horizon; a lane change that inserted says where,
            // never before its T.
            let len = smp["pred"]["x"].as_array().unwrap().len();
            assert_eq!(len, 40);
            assert_eq!(smp["pred"]["y"].as_array().unwrap().len(), len);
            assert_eq!(smp["ref"]["speed"].as_array().unwrap().len(), len);
            let ttlc = smp["ttlc"].as_f64().unwrap();
            assert_eq!(smp["reached"].as_bool().unwrap(), ttlc <= 4.0 + 1e-6);
            if let Some(k) = smp["insertion_step"].as_u64() {
                assert_ne!(a["model"], "keep");
                assert!(
                    k as f64 >= (ttlc / 0.1 - 1e-6).ceil() && k <= 40,
                    "{k} {ttlc}"
                );
            }
            // Speeds stay non-negative: the feasibility check holds on every step.
            assert!(
                smp["pred"]["speed"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .all(|v| v.as_f64().unwrap() >= 0.0)
            );
        }
        let summary = &a["summary"];
        let first_n = summary["n"][0].as_u64().unwrap() as usize;
        assert_eq!(first_n, n);
        let q = a["ttlc"]["quantiles"].as_array().unwrap();
        assert!(q[0].as_f64() <= q[1].as_f64() && q[1].as_f64() <= q[2].as_f64());
    }
    s.stop().await.unwrap();
}

#[tokio::test]
async fn same_seed_same_answer_whatever_the_worker_count() {
    let one = InProcess::start_with(|a| a.workers = 1);
    let four = InProcess::start_with(|a| a.workers = 4);
    let body = json!({"scene": scene(), "samples": 64, "seed": 1234});
    let (s1, r1) = one.post(&body).await;
    let (s2, r2) = four.post(&body).await;
    let (s3, r3) = four.post(&body).await;
    assert_eq!((s1, s2, s3), (200, 200, 200));
    let (r1, r2, r3) = (strip_timing(r1), strip_timing(r2), strip_timing(r3));
    assert_eq!(r1, r2, "1 worker vs 4 workers");
    assert_eq!(r2, r3, "repeat");
    assert_eq!(
        r1["predictions"].as_array().unwrap().len(),
        8,
        "default targets: every vehicle"
    );
    // A different seed gives different samples.
    let (_, r4) = one
        .post(&json!({"scene": scene(), "samples": 64, "seed": 1235}))
        .await;
    assert_ne!(r1["predictions"], strip_timing(r4)["predictions"]);
    one.stop().await.unwrap();
    four.stop().await.unwrap();
}

#[tokio::test]
async fn output_options_shape_the_response() {
    let s = InProcess::start();
    let body = json!({"scene": scene(), "targets": [1], "samples": 32, "seed": 3,
        "output": {"samples_per_area": 2, "fields": ["x"], "include_reference": false, "summaries": false}});
    let (status, r) = s.post(&body).await;
    assert_eq!(status, 200, "{r}");
    for a in r["predictions"][0]["areas"].as_array().unwrap() {
        if a["exists"] == true && a["n_samples"].as_u64().unwrap() > 0 {
            let smp = a["samples"].as_array().unwrap();
            assert!(smp.len() <= 2);
            assert!(smp[0]["pred"].get("y").is_none() && smp[0]["pred"].get("x").is_some());
            assert!(smp[0].get("ref").is_none());
            assert!(a.get("summary").is_none());
        }
    }
    // decimals rounds every returned point and nothing else: the same seed gives the same
    // trajectories to within half a unit of the last place kept.
    let (_, full) = s
        .post(&json!({"scene": scene(), "targets": [1], "samples": 32, "seed": 3}))
        .await;
    let (status, rounded) = s.post(&json!({"scene": scene(), "targets": [1], "samples": 32, "seed": 3, "output": {"decimals": 1}})).await;
    assert_eq!(status, 200, "{rounded}");
    let points = |r: &Value| -> Vec<f64> {
        let mut v = Vec::new();
        for a in r["predictions"][0]["areas"].as_array().unwrap() {
            for smp in a["samples"].as_array().into_iter().flatten() {
                for track in [&smp["pred"], &smp["ref"]] {
                    for f in ["x", "y", "speed"] {
                        v.extend(
                            track[f]
                                .as_array()
                                .unwrap()
                                .iter()
                                .map(|x| x.as_f64().unwrap()),
                        );
                    }
                }
            }
        }
        v
    };
    let (pf, pr) = (points(&full), points(&rounded));
    assert!(pf.len() > 100 && pf.len() == pr.len());
    assert!(
        pf.iter()
            .any(|v| ((v * 10.0).round() - v * 10.0).abs() > 1e-3)
    );
    for (f, r) in pf.iter().zip(&pr) {
        assert!(
            ((r * 10.0).round() - r * 10.0).abs() < 1e-3,
            "{r} has more than 1 decimal"
        );
        assert!((f - r).abs() <= 0.05 + 1e-4, "{f} rounded to {r}");
    }
    assert_eq!(
        full["predictions"][0]["areas"][4]["summary"],
        rounded["predictions"][0]["areas"][4]["summary"]
    );
    let (_, r0) = s.post(&json!({"scene": scene(), "targets": [1], "samples": 32, "seed": 3, "output": {"samples_per_area": 0}})).await;
    assert!(
        r0["predictions"][0]["areas"]
            .as_array()
            .unwrap()
            .iter()
            .all(|a| a.get("samples").is_none())
    );
    s.stop().await.unwrap();
}

#[tokio::test]
async fn masked_areas_and_virtual_references() {
    let s = InProcess::start();
    // One vehicle alone on the left lane of a two-lane road.
    let body = json!({"scene": {"road": {"lane_markings": [0.0, 3.5, 7.0]},
        "vehicles": [{"id": 9, "x": 1.7, "y": 50.0, "speed": 25.0}]}, "samples": 50, "seed": 1});
    let (status, r) = s.post(&body).await;
    assert_eq!(status, 200, "{r}");
    let areas = r["predictions"][0]["areas"].as_array().unwrap();
    for a in &areas[0..3] {
        assert_eq!(a["exists"], false);
        assert_eq!(a["weight"], 0.0);
        assert_eq!(a["n_samples"], 0);
        assert!(a["reason"].is_string());
    }
    assert_eq!(areas[3]["reference"]["virtual"], true);
    assert_eq!(areas[3]["reference"]["id"], Value::Null);
    assert_eq!(areas[4]["reference"]["virtual"], true);
    let n: u64 = areas.iter().map(|a| a["n_samples"].as_u64().unwrap()).sum();
    assert_eq!(n, 50);
    s.stop().await.unwrap();
}

async fn expect_error(
    s: &InProcess,
    body: impl Into<axum::body::Body>,
    status: u16,
    kind: &str,
    field: Option<&str>,
) {
    check_error(s.post_raw(body).await, status, kind, field);
}

/// An error response: its status, kind, message and field, and Retry-After on a 503.
fn check_error(
    (got, headers, v): (u16, axum::http::HeaderMap, Value),
    status: u16,
    kind: &str,
    field: Option<&str>,
) {
    assert_eq!(got, status, "{v}");
    assert_eq!(v["error"]["kind"], kind, "{v}");
    assert!(
        v["error"]["message"]
            .as_str()
            .is_some_and(|m| !m.is_empty())
    );
    match field {
        Some(f) => assert_eq!(v["error"]["field"], f, "{v}"),
        None => assert!(v["error"].get("field").is_none(), "{v}"),
    }
    if status == 503 {
        assert!(headers.get("retry-after").is_some());
    }
}

fn with(mutate: impl FnOnce(&mut Value)) -> Vec<u8> {
    let mut b = request(json!([1]), 16, 1);
    mutate(&mut b);
    serde_json::to_vec(&b).unwrap()
}

#[tokio::test]
async fn bad_input_gets_a_4xx_naming_the_field() {
    let s = InProcess::start_with(|a| a.max_body_bytes = 64 * 1024);
    // (body, status, error kind, field named)
    let mut cases: Vec<(axum::body::Body, u16, &str, Option<&str>)> = Vec::new();
    cases.push((
        axum::body::Body::from("{\"scene\": "),
        400,
        "malformed_json",
        None,
    ));
    cases.push((
        axum::body::Body::from("not json"),
        400,
        "malformed_json",
        None,
    ));
    cases.push((
        axum::body::Body::from(
            "{\"scene\": {\"road\": {\"lane_markings\": [0, NaN]}, \"vehicles\": []}}",
        ),
        422,
        "invalid_field",
        Some("scene.road.lane_markings[1]"),
    ));
    cases.push((
        axum::body::Body::from(
            "{\"scene\": {\"road\": {\"lane_markings\": [0, 1e999]}, \"vehicles\": []}}",
        ),
        422,
        "invalid_field",
        Some("scene.road.lane_markings[1]"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["scene"]["vehicles"][0]["speed"] = json!("fast"))),
        422,
        "invalid_field",
        Some("scene.vehicles[0].speed"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["samples"] = json!(-3))),
        422,
        "invalid_field",
        Some("samples"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["colour"] = json!("red"))),
        422,
        "invalid_field",
        Some("colour"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| {
            b.as_object_mut()
                .unwrap()
                .remove("scene")
                .map(|_| ())
                .unwrap()
        })),
        422,
        "invalid_field",
        Some("body"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["targets"] = json!([42]))),
        422,
        "invalid_field",
        Some("targets[0]"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["targets"] = json!([1, 1]))),
        422,
        "invalid_field",
        Some("targets[1]"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["targets"] = json!([]))),
        422,
        "invalid_field",
        Some("targets"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["scene"]["vehicles"][3]["id"] = json!(2))),
        422,
        "invalid_field",
        Some("scene.vehicles[3].id"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["scene"]["vehicles"][2]["x"] = json!(30.0))),
        422,
        "invalid_field",
        Some("scene.vehicles[2].x"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["scene"]["vehicles"][2]["speed"] = json!(-1.0))),
        422,
        "invalid_field",
        Some("scene.vehicles[2].speed"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["scene"]["vehicles"][2]["lane"] = json!(9))),
        422,
        "invalid_field",
        Some("scene.vehicles[2].lane"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["scene"]["vehicles"] = json!([]))),
        422,
        "invalid_field",
        Some("scene.vehicles"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| {
            b["scene"]["road"]["lane_markings"] = json!([0.0, 3.6, 3.0])
        })),
        422,
        "invalid_field",
        Some("scene.road.lane_markings[2]"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["output"] = json!({"decimals": 7}))),
        422,
        "invalid_field",
        Some("output.decimals"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["samples"] = json!(5000))),
        422,
        "limit_exceeded",
        Some("samples"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["samples"] = json!(0))),
        422,
        "limit_exceeded",
        Some("samples"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["horizon"] = json!(60.0))),
        422,
        "limit_exceeded",
        Some("horizon"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["horizon"] = json!(0.0))),
        422,
        "limit_exceeded",
        Some("horizon"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["sampler"] = json!({"min_weight": 2.0}))),
        422,
        "invalid_field",
        Some("sampler.min_weight"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| {
            b["sampler"] = json!({"limits": {"max_decel": -1.0}})
        })),
        422,
        "invalid_field",
        Some("sampler.limits.max_decel"),
    ));
    cases.push((
        axum::body::Body::from(with(|b| b["output"] = json!({"fields": ["colour"]}))),
        422,
        "invalid_field",
        Some("output.fields[0]"),
    ));
    let many = serde_json::to_vec(&json!({"scene": big_scene(300), "samples": 1})).unwrap();
    cases.push((
        axum::body::Body::from(many),
        422,
        "limit_exceeded",
        Some("scene.vehicles"),
    ));
    let targets: Vec<u64> = (100..140).collect();
    let too_many_targets =
        serde_json::to_vec(&json!({"scene": big_scene(40), "targets": targets, "samples": 1}))
            .unwrap();
    cases.push((
        axum::body::Body::from(too_many_targets),
        422,
        "limit_exceeded",
        Some("targets"),
    ));
    let huge = format!(
        "{{\"scene\": {{\"road\": {{\"lane_markings\": [{}]}}}}}}",
        vec!["0.0"; 40_000].join(",")
    );
    cases.push((axum::body::Body::from(huge), 413, "payload_too_large", None));
    for (body, status, kind, field) in cases {
        expect_error(&s, body, status, kind, field).await;
    }
    // The server is still healthy after all of that.
    let (status, _) = s.post(&request(json!([1]), 8, 1)).await;
    assert_eq!(status, 200);
    s.stop().await.unwrap();
}

#[tokio::test]
async fn not_ready_until_models_load_and_failed_load_is_reported() {
    let s = TestServer::start_with(|a| a.models = "/nonexistent/models".into(), false).await;
    let mut last = String::new();
    for _ in 0..100 {
        let (status, body) = s.get("/readyz").await;
        assert_eq!(status, 503);
        last = body;
        if last.contains("failed") {
            break;
        }
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
    assert!(
        last.contains("failed") && last.contains("manifest.json"),
        "{last}"
    );
    assert_eq!(s.get("/healthz").await.0, 200);
    check_error(
        s.post_raw(serde_json::to_vec(&request(json!([1]), 8, 1)).unwrap())
            .await,
        503,
        "not_ready",
        None,
    );
    assert_eq!(s.get("/model").await.0, 503);
    s.stop().await.unwrap();
}

#[tokio::test]
async fn overload_gets_a_fast_503_and_deadline_is_enforced() {
    // One permit; a long request holds it while a second is refused at once.
    let s = TestServer::start_with(
        |a| {
            a.max_concurrent = 1;
            a.workers = 1;
            a.deadline_ms = 60_000;
        },
        true,
    )
    .await;
    let slow = common::long_request(32, 256);
    let first = s.post_in_background(slow.clone());
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    let t0 = std::time::Instant::now();
    check_error(
        s.post_raw(serde_json::to_vec(&request(json!([1]), 8, 1)).unwrap())
            .await,
        503,
        "overloaded",
        None,
    );
    assert!(
        t0.elapsed() < std::time::Duration::from_secs(2),
        "refusal was not fast"
    );
    assert_eq!(first.await.unwrap().unwrap(), 200);
    s.stop().await.unwrap();

    let d = TestServer::start_with(
        |a| {
            a.deadline_ms = 1;
            a.workers = 1;
        },
        true,
    )
    .await;
    check_error(d.post_raw(slow).await, 503, "deadline_exceeded", None);
    d.stop().await.unwrap();
}

#[tokio::test]
async fn graceful_shutdown_finishes_in_flight_requests() {
    let s = TestServer::start_with(
        |a| {
            a.workers = 1;
            a.deadline_ms = 60_000;
        },
        true,
    )
    .await;
    let inflight = s.post_in_background(common::long_request(16, 512));
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let base = s.base.clone();
    s.stop().await.unwrap();
    assert_eq!(
        inflight.await.unwrap().unwrap(),
        200,
        "in-flight request was cut off"
    );
    assert!(
        reqwest::get(format!("{base}/healthz")).await.is_err(),
        "still listening after shutdown"
    );
}

#[tokio::test]
async fn metrics_and_model_metadata() {
    let s = InProcess::start();
    let (status, _) = s.post(&request(json!([1]), 32, 1)).await;
    assert_eq!(status, 200);
    let (_, _, _) = s.post_raw("garbage").await;
    let (status, text) = s.get("/metrics").await;
    assert_eq!(status, 200);
    for name in [
        "scenecast_requests_total{status=\"200\"}",
        "scenecast_requests_total{status=\"400\"}",
        "scenecast_request_duration_seconds_bucket",
        "scenecast_requests_in_flight",
        "scenecast_samples_total{model=\"yield\"}",
        "scenecast_redraws_total{model=\"pass\",kind=\"step\"}",
        "scenecast_decoder_calls_total",
        "scenecast_response_bytes_bucket",
        "scenecast_model_info{version=\"synthetic-untrained-seed1\"}",
    ] {
        assert!(text.contains(name), "missing {name} in\n{text}");
    }
    let (status, body) = s.get("/model").await;
    assert_eq!(status, 200);
    let m: Value = serde_json::from_str(&body).unwrap();
    assert_eq!(m["trained"], false);
    assert_eq!(m["schema_version"], scenecast::features::SCHEMA_VERSION);
    assert_eq!(
        m["decoders"],
        json!(["yield", "pass", "keep", "pass_notime"])
    );
    s.stop().await.unwrap();
}

fn keep_area(r: &Value) -> &Value {
    &r["predictions"][0]["areas"][4]
}

#[tokio::test]
async fn redraws_are_bounded_and_counted() {
    let s = InProcess::start();
    // Every action infeasible (lateral speed limit ~0): each active row is redrawn exactly
    // max_step_redraws times per step, then clamped; nothing loops.
    let body = json!({"scene": scene(), "targets": [1], "samples": 40, "seed": 11, "horizon": 4.0,
        "sampler": {"max_step_redraws": 3, "max_sample_redraws": 0, "final_density_epsilon": 0.0,
                    "limits": {"max_lateral_speed": 1e-9}}});
    let (status, r) = s.post(&body).await;
    assert_eq!(status, 200, "{r}");
    let keep = keep_area(&r);
    let n = keep["n_samples"].as_u64().unwrap();
    assert!(n > 0);
    let rd = &keep["redraws"];
    assert_eq!(rd["step_clamped"].as_u64().unwrap(), n * 40);
    assert_eq!(rd["step"].as_u64().unwrap(), n * 40 * 3);
    assert_eq!(rd["decoder_calls"].as_u64().unwrap(), 40 * (1 + 3));
    // Clamped, P's lateral speed drops from -0.2 m/s to zero in the first step (x moves by
    // the mean speed times dt: 5.4 - 0.1 * 0.1 = 5.39) and then P holds its lateral position.
    for smp in keep["samples"].as_array().unwrap() {
        let x = smp["pred"]["x"].as_array().unwrap();
        assert!(
            x.iter().all(|x| (x.as_f64().unwrap() - 5.39).abs() < 1e-5),
            "{x:?}"
        );
    }

    // Every final state refused (epsilon huge): each keep sample is redrawn whole exactly
    // max_sample_redraws times and then kept, counted as exhausted.
    let body = json!({"scene": scene(), "targets": [1], "samples": 40, "seed": 11,
        "sampler": {"max_sample_redraws": 2, "final_density_epsilon": 1e9}});
    let (status, r) = s.post(&body).await;
    assert_eq!(status, 200, "{r}");
    let keep = keep_area(&r);
    let n = keep["n_samples"].as_u64().unwrap();
    assert_eq!(keep["redraws"]["final_state"].as_u64().unwrap(), n * 2);
    assert_eq!(keep["redraws"]["exhausted"].as_u64().unwrap(), n);
    assert_eq!(keep["samples"].as_array().unwrap().len() as u64, n);
    let total = &r["redraws"];
    assert!(total["final_state"].as_u64().unwrap() <= 40 * 2);

    // With the check off nothing is redrawn for the final state.
    let body = json!({"scene": scene(), "targets": [1], "samples": 40, "seed": 11, "sampler": {"final_density_epsilon": 0.0}});
    let (_, r) = s.post(&body).await;
    assert_eq!(r["redraws"]["final_state"], 0);
    // (The untrained lane-change models may still run into their reference: overlaps can
    // exhaust those areas, but not keep, whose reference is 30 m ahead.)
    assert_eq!(keep_area(&r)["redraws"]["exhausted"], 0);
    s.stop().await.unwrap();
}

/// A copy of the test models whose manifest `edit` changed.
fn models_with(edit: impl FnOnce(&mut scenecast::manifest::Manifest)) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    common::copy_models(&common::models_dir(), dir.path());
    let path = dir.path().join("manifest.json");
    let mut m: scenecast::manifest::Manifest =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut m);
    std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
    dir
}

/// A copy of the test models served with calibration `cal`.
fn models_calibrated(cal: scenecast::simp_calibration::SimpCalibration) -> tempfile::TempDir {
    models_with(|m| {
        m.simp_calibration = Some(scenecast::manifest::CalibrationSpec {
            fitted_on: "test".into(),
            data_sha256: "none".into(),
            served: cal,
            folds: vec![],
        })
    })
}

/// The first target's area weights in a response.
fn weights(r: &Value) -> Vec<f64> {
    r["predictions"][0]["areas"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a["weight"].as_f64().unwrap())
        .collect()
}

/// P's speed set to `v` in the standard request.
fn at_speed(v: f64) -> Value {
    let mut body = request(json!([1]), 16, 3);
    for veh in body["scene"]["vehicles"].as_array_mut().unwrap() {
        if veh["id"] == 1 {
            veh["speed"] = json!(v);
        }
    }
    body
}

/// The manifest's SIMP calibration is what the service serves: a copy of the test models with
/// a calibration that pushes every lane-change logit down by 30 sends every sample to keep,
/// and one whose linear term reads P's speed moves the weights when only the speed changes.
#[tokio::test]
async fn the_manifest_calibration_is_applied_to_every_answer() {
    use scenecast::features::{N_SIMP_FEATURES, SIMP_FEATURES};
    use scenecast::simp_calibration::SimpCalibration;

    let keep_only = models_calibrated(SimpCalibration {
        area_bias: [-30.0, -30.0, -30.0, -30.0, 0.0],
        ..Default::default()
    });
    let s = InProcess::start_with(|a| a.models = keep_only.path().to_path_buf());
    let (status, r) = s.post(&request(json!([1]), 64, 3)).await;
    assert_eq!(status, 200, "{r}");
    let w = weights(&r);
    assert!(w[4] > 1.0 - 1e-9, "{w:?}");
    assert_eq!(r["predictions"][0]["areas"][4]["n_samples"], 64);

    // Linear term: +2 on area 1's logit per standardised unit of ego_speed (mean 0, std 1).
    let speed = SIMP_FEATURES.iter().position(|n| n == "ego_speed").unwrap();
    let mut fw = vec![[0.0; 5]; N_SIMP_FEATURES];
    fw[speed][0] = 2.0;
    let linear = models_calibrated(SimpCalibration {
        feature_weights: fw,
        feature_mean: vec![0.0; N_SIMP_FEATURES],
        feature_std: vec![1.0; N_SIMP_FEATURES],
        ..Default::default()
    });
    let s = InProcess::start_with(|a| a.models = linear.path().to_path_buf());
    let plain = InProcess::start();
    let odds = |w: &[f64]| w[0] / w[4];
    for v in [1.0, 2.5] {
        let (_, cal) = s.post(&at_speed(v)).await;
        let (_, raw) = plain.post(&at_speed(v)).await;
        // Area 1 exists here: its odds against keep are the uncalibrated ones times e^(2 v).
        let gain = (odds(&weights(&cal)) / odds(&weights(&raw))).ln();
        assert!(
            (gain - 2.0 * v).abs() < 1e-3,
            "log odds gain {gain} at {v} m/s"
        );
    }
}

/// The weights' calibration applies at the speeds it was fitted on and fades beyond them: with
/// a support of full strength to 2 m/s and none from 4 m/s, a calibration that pushes every
/// lane-change logit down by 30 does so in full at 1 m/s, by 15 at 3 m/s and not at 6 m/s,
/// where the answer is the uncalibrated one; the response says how much applied, and /metrics
/// counts the targets that got less than all of it.
#[tokio::test]
async fn the_weight_calibration_fades_beyond_its_speeds() {
    use scenecast::simp_calibration::{SimpCalibration, SpeedSupport};
    let dir = models_calibrated(SimpCalibration {
        area_bias: [-30.0, -30.0, -30.0, -30.0, 0.0],
        speed_support: Some(SpeedSupport {
            min: 0.0,
            full_from: 0.0,
            full_to: 2.0,
            max: 4.0,
        }),
        ..Default::default()
    });
    let s = InProcess::start_with(|a| a.models = dir.path().to_path_buf());
    let plain = InProcess::start();
    let log_odds = |w: &[f64]| (w[0] / w[4]).ln();
    for (v, strength) in [(1.0, 1.0), (3.0, 0.5), (6.0, 0.0)] {
        let (status, cal) = s.post(&at_speed(v)).await;
        assert_eq!(status, 200, "{cal}");
        let (_, raw) = plain.post(&at_speed(v)).await;
        assert_eq!(
            cal["predictions"][0]["calibration_strength"],
            json!(strength)
        );
        assert!(raw["predictions"][0].get("calibration_strength").is_none());
        let shift = log_odds(&weights(&cal)) - log_odds(&weights(&raw));
        assert!(
            (shift + 30.0 * strength).abs() < 1e-6,
            "{v} m/s: log odds moved by {shift}"
        );
    }
    let (_, text) = s.get("/metrics").await;
    let counted = text
        .lines()
        .find(|l| l.starts_with("scenecast_beyond_calibration_targets_total"))
        .and_then(|l| l.rsplit(' ').next())
        .and_then(|v| v.parse::<f64>().ok());
    // Only this test's models carry a calibration, so only its two faded targets count.
    assert_eq!(counted, Some(2.0), "{text}");
}

/// A target whose inputs leave the manifest's training ranges is flagged in the response and
/// counted in /metrics; one inside them is not.
#[tokio::test]
async fn inputs_outside_the_training_ranges_are_flagged_and_counted() {
    use scenecast::features::{N_SIMP_FEATURES, SIMP_FEATURES};
    use scenecast::out_of_distribution::TrainingRanges;
    let speed = SIMP_FEATURES.iter().position(|n| n == "ego_speed").unwrap();
    let dir = models_with(|m| {
        let mut r = TrainingRanges {
            names: SIMP_FEATURES.clone(),
            min: vec![-1e6; N_SIMP_FEATURES],
            max: vec![1e6; N_SIMP_FEATURES],
        };
        (r.min[speed], r.max[speed]) = (5.0, 25.0);
        m.training_ranges = Some(r);
    });
    let s = InProcess::start_with(|a| a.models = dir.path().to_path_buf());
    let (status, inside) = s.post(&at_speed(20.0)).await;
    assert_eq!(status, 200, "{inside}");
    assert_eq!(inside["predictions"][0]["out_of_distribution"], json!([]));
    // The margin is 10 % of the range's width: 27 m/s passes, 35 m/s does not.
    let (_, edge) = s.post(&at_speed(27.0)).await;
    assert_eq!(edge["predictions"][0]["out_of_distribution"], json!([]));
    let (_, fast) = s.post(&at_speed(35.0)).await;
    assert_eq!(
        fast["predictions"][0]["out_of_distribution"],
        json!([{"feature": "ego_speed", "value": 35.0, "training_range": [5.0, 25.0]}])
    );
    let (_, text) = s.get("/metrics").await;
    let value = |name: &str| -> f64 {
        text.lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.rsplit(' ').next())
            .and_then(|v| v.parse().ok())
            .unwrap_or(0.0)
    };
    // Other tests in this binary share the process-wide recorder, but only this one flags.
    assert_eq!(
        value("scenecast_out_of_distribution_targets_total"),
        1.0,
        "{text}"
    );
    assert_eq!(
        value("scenecast_out_of_distribution_inputs_total{feature=\"ego_speed\"}"),
        1.0
    );
}

/// The manifest's spread calibration widens what is served: each area's samples of P spread
/// around the same mean by the knot's factor, moved as a whole by its width, the same for a
/// seed; the target says it applied, and the summaries agree with the widened samples.
#[tokio::test]
async fn the_manifest_spread_calibration_widens_every_area_around_its_mean() {
    use scenecast::spread_calibration::{Knot, SpreadCalibration};
    let scaled = |scale: f64, sigma: f64| {
        models_with(move |m| {
            let k = Knot { scale, sigma };
            m.spread_calibration = Some(scenecast::manifest::CalibrationSpec {
                fitted_on: "test".into(),
                data_sha256: "none".into(),
                served: SpreadCalibration {
                    lateral: vec![k; 5],
                    longitudinal: vec![k; 5],
                },
                folds: vec![],
            })
        })
    };
    let wide = scaled(3.0, 0.0);
    let body = request(json!([1]), 64, 5);
    let plain = InProcess::start();
    let s = InProcess::start_with(|a| a.models = wide.path().to_path_buf());
    let (_, raw) = plain.post(&body).await;
    let (status, cal) = s.post(&body).await;
    assert_eq!(status, 200, "{cal}");
    assert!(
        raw["predictions"][0]
            .get("spread_calibration_strength")
            .is_none()
    );
    assert_eq!(cal["predictions"][0]["spread_calibration_strength"], 1.0);
    // Per area and step from 0.5 s: the same mean, three times the spread.
    let stats = |r: &Value, a: usize, k: usize, f: &str| -> (f64, f64) {
        let xs: Vec<f64> = r["predictions"][0]["areas"][a]["samples"]
            .as_array()
            .unwrap()
            .iter()
            .map(|s| s["pred"][f][k].as_f64().unwrap())
            .collect();
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        (m, sd)
    };
    let mut checked = 0;
    for a in 0..5 {
        if raw["predictions"][0]["areas"][a]["n_samples"]
            .as_u64()
            .unwrap_or(0)
            < 2
        {
            continue;
        }
        for k in [4, 19, 39] {
            for f in ["x", "y"] {
                let ((m0, s0), (m1, s1)) = (stats(&raw, a, k, f), stats(&cal, a, k, f));
                assert!(
                    (m0 - m1).abs() < 1e-3,
                    "area {a} step {k} {f}: mean {m0} -> {m1}"
                );
                assert!(
                    (s1 - 3.0 * s0).abs() < 1e-3 + 1e-3 * s0,
                    "area {a} step {k} {f}: sd {s0} -> {s1}"
                );
                checked += 1;
            }
            // The summary is the widened samples' own.
            let summary = &cal["predictions"][0]["areas"][a]["summary"];
            let var_x = summary["cov"][k][0].as_f64().unwrap();
            assert!((var_x.sqrt() - stats(&cal, a, k, "x").1).abs() < 1e-3);
        }
    }
    assert!(checked > 0);
    // A width moves each sample as a whole; the same seed gives the same answer.
    let shifted = scaled(1.0, 0.5);
    let s = InProcess::start_with(|a| a.models = shifted.path().to_path_buf());
    let (_, one) = s.post(&body).await;
    let (_, two) = s.post(&body).await;
    assert_eq!(strip_timing(one.clone()), strip_timing(two));
    let area = (0..5)
        .find(|&a| {
            raw["predictions"][0]["areas"][a]["n_samples"]
                .as_u64()
                .unwrap_or(0)
                > 0
        })
        .unwrap();
    let sample = |r: &Value, k: usize| {
        r["predictions"][0]["areas"][area]["samples"][0]["pred"]["x"][k]
            .as_f64()
            .unwrap()
    };
    let (d10, d30) = (
        sample(&one, 9) - sample(&raw, 9),
        sample(&one, 29) - sample(&raw, 29),
    );
    assert!(d10.abs() > 1e-4 && (d10 - d30).abs() < 1e-4, "{d10} {d30}");
}
