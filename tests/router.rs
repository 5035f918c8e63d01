//! The router without a socket: `server::app` on the test models, driven request by request with
//! `tower::ServiceExt::oneshot` (what the connection layer adds — header timeouts, the
//! connection cap, the drain — is tested on a real server in tests/reliability.rs).

mod common;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use common::InProcess;
use serde_json::{Value, json};
use std::sync::OnceLock;

/// One router on the test models for every test here.
fn service() -> &'static InProcess {
    static S: OnceLock<InProcess> = OnceLock::new();
    S.get_or_init(InProcess::start)
}

/// Sends one request; the body as JSON, or as a string when it is not JSON.
async fn send(req: Request<Body>) -> (StatusCode, Value) {
    let (status, _, bytes) = service().send(req).await;
    let body = serde_json::from_slice(&bytes)
        .unwrap_or(Value::String(String::from_utf8_lossy(&bytes).into_owned()));
    (StatusCode::from_u16(status).expect("status"), body)
}

fn post(body: &Value) -> Request<Body> {
    Request::post("/predict")
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(serde_json::to_vec(body).unwrap()))
        .unwrap()
}

#[tokio::test]
async fn ready_and_healthy_with_models_loaded() {
    let (s, b) = send(Request::get("/healthz").body(Body::empty()).unwrap()).await;
    assert_eq!((s, &b["status"]), (StatusCode::OK, &json!("ok")));
    let (s, b) = send(Request::get("/readyz").body(Body::empty()).unwrap()).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(b["status"], "ready");
    assert_eq!(
        b["model_version"],
        service().predictor.models().manifest.model_version
    );
}

/// The viewer is one page that needs nothing from elsewhere (its behaviour in a browser:
/// tests/browser/, scripts/browser-test).
#[tokio::test]
async fn the_viewer_is_one_self_contained_page() {
    let (status, headers, bytes) = service()
        .send(Request::get("/viewer").body(Body::empty()).unwrap())
        .await;
    assert_eq!(status, 200);
    assert_eq!(headers[header::CONTENT_TYPE], "text/html; charset=utf-8");
    let csp = headers[header::CONTENT_SECURITY_POLICY].to_str().unwrap();
    assert!(csp.starts_with("default-src 'none'") && csp.contains("connect-src 'self'"));
    let page = String::from_utf8(bytes.to_vec()).unwrap();
    // No address of another host (the SVG namespace is a name, not a fetch), and the examples
    // are built in.
    let addresses = page.replace("http://www.w3.org/2000/svg", "");
    assert!(!addresses.contains("http://") && !addresses.contains("https://"));
    assert!(!addresses.contains("src=") && !addresses.contains("<link"));
    assert!(page.contains(r#""request16.json (16 targets)":{"#));
    assert!(!page.contains("/*EXAMPLES*/"));
}

#[tokio::test]
async fn the_same_seed_gives_the_same_prediction() {
    let body = json!({"scene": common::scene(), "targets": [1], "samples": 16, "seed": 9});
    let (s1, a) = send(post(&body)).await;
    let (s2, b) = send(post(&body)).await;
    assert_eq!((s1, s2), (StatusCode::OK, StatusCode::OK));
    assert_eq!(common::strip_timing(a.clone()), common::strip_timing(b));
    assert_eq!(a["predictions"][0]["id"], 1);
    assert_eq!(a["seed"], 9);
}

#[tokio::test]
async fn a_bad_scene_is_422_naming_the_field() {
    let mut scene = common::scene();
    scene["vehicles"][0]["speed"] = json!(-5.0);
    let (s, b) = send(post(&json!({"scene": scene}))).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{b}");
    assert_eq!(b["error"]["kind"], "invalid_field");
    assert!(
        b["error"]["field"].as_str().unwrap().contains("speed"),
        "{b}"
    );
}

#[tokio::test]
async fn wrong_content_type_unknown_path_and_method_are_refused_in_json() {
    let req = Request::post("/predict")
        .header(header::CONTENT_TYPE, "text/plain")
        .body(Body::from("{}"))
        .unwrap();
    let (s, b) = send(req).await;
    assert_eq!(s, StatusCode::UNSUPPORTED_MEDIA_TYPE);
    assert_eq!(b["error"]["kind"], "unsupported_media_type");
    let (s, b) = send(Request::get("/nope").body(Body::empty()).unwrap()).await;
    assert_eq!(
        (s, &b["error"]["kind"]),
        (StatusCode::NOT_FOUND, &json!("not_found"))
    );
    let (s, _) = send(Request::get("/predict").body(Body::empty()).unwrap()).await;
    assert_eq!(s, StatusCode::METHOD_NOT_ALLOWED);
}

#[tokio::test]
async fn metrics_count_what_the_router_answered() {
    let _ = send(Request::get("/nope").body(Body::empty()).unwrap()).await;
    let (s, text) = send(Request::get("/metrics").body(Body::empty()).unwrap()).await;
    assert_eq!(s, StatusCode::OK);
    let text = text.as_str().unwrap().to_string();
    assert!(
        text.lines()
            .any(|l| l.starts_with("scenecast_http_responses_total") && l.contains("404")),
        "{text}"
    );
}

/// Sends a raw body to `/predict`.
async fn post_bytes(bytes: &[u8]) -> (StatusCode, Value) {
    send(
        Request::post("/predict")
            .header(header::CONTENT_TYPE, "application/json")
            .body(Body::from(bytes.to_vec()))
            .unwrap(),
    )
    .await
}

/// D4: a body is one JSON value: anything after it but whitespace is a malformed body.
#[tokio::test]
async fn bytes_after_the_json_body_are_a_malformed_body() {
    let body = serde_json::to_vec(&json!({"scene": common::scene(), "samples": 8})).unwrap();
    let (s, _) = post_bytes(&body).await;
    assert_eq!(s, StatusCode::OK);
    let mut spaced = body.clone();
    spaced.extend_from_slice(b" \n\t\r\n");
    assert_eq!(post_bytes(&spaced).await.0, StatusCode::OK);
    for tail in [&b"{\"samples\":1024}"[..], b"xyz", b"\0\0\0\0"] {
        let mut bad = body.clone();
        bad.extend_from_slice(tail);
        let (s, b) = post_bytes(&bad).await;
        assert_eq!(s, StatusCode::BAD_REQUEST, "{tail:?}: {b}");
        assert_eq!(b["error"]["kind"], "malformed_json", "{b}");
        assert!(
            b["error"]["message"]
                .as_str()
                .unwrap()
                .contains("after the JSON body"),
            "{b}"
        );
    }
}

/// D5 and D6: what-if weights near f64::MAX normalise without overflowing; more overrides
/// than areas, or one area overridden twice, are 422s naming the field.
#[tokio::test]
async fn what_if_weights_and_overrides_are_checked_whole() {
    let req = |what_if: Value| json!({"scene": common::scene(), "targets": [1], "samples": 20, "seed": 1, "what_if": [what_if]});
    let (s, b) = send(post(&req(
        json!({"target": 1, "weights": [0, 1e308, 0, 0, 1e308]}),
    )))
    .await;
    assert_eq!(s, StatusCode::OK, "{b}");
    let areas = b["predictions"][0]["areas"].as_array().unwrap();
    let w: Vec<f64> = areas
        .iter()
        .map(|a| a["weight"].as_f64().unwrap())
        .collect();
    assert!(
        (w[1] - 0.5).abs() < 1e-12 && (w[4] - 0.5).abs() < 1e-12,
        "{w:?}"
    );
    let n: u64 = areas.iter().map(|a| a["n_samples"].as_u64().unwrap()).sum();
    assert_eq!(n, 20);
    let ov = |area: u64| json!({"area": area, "ttlc": 2.0});
    let six = json!({"target": 1, "overrides": [ov(2), ov(2), ov(2), ov(2), ov(2), ov(2)]});
    let (s, b) = send(post(&req(six))).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{b}");
    assert_eq!(b["error"]["field"], "what_if[0].overrides", "{b}");
    let twice = json!({"target": 1, "overrides": [{"area": 2, "ttlc": 2.0}, {"area": 2, "model": "yield"}]});
    let (s, b) = send(post(&req(twice))).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{b}");
    assert_eq!(b["error"]["field"], "what_if[0].overrides[1].area", "{b}");
}

/// D8: a jump in a history or a plan names the coordinate that jumped, at the point that is off.
#[tokio::test]
async fn a_jump_names_the_field_that_is_wrong() {
    let mut scene = common::scene();
    scene["vehicles"][0]["history"] =
        json!({"t": [-0.3, -0.2, -0.1], "x": [5.4, -50.0, 5.4], "y": [94.0, 96.0, 98.0]});
    let (s, b) = send(post(&json!({"scene": scene, "targets": [1]}))).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{b}");
    assert_eq!(b["error"]["field"], "scene.vehicles[0].history.x[1]", "{b}");
    // Along the road at the start of a history: the first point.
    let mut scene = common::scene();
    scene["vehicles"][0]["history"] =
        json!({"t": [-0.3, -0.2, -0.1], "x": [5.4, 5.4, 5.4], "y": [0.0, 96.0, 98.0]});
    let (_, b) = send(post(&json!({"scene": scene, "targets": [1]}))).await;
    assert_eq!(b["error"]["field"], "scene.vehicles[0].history.y[0]", "{b}");
    // A plan that leaves the road sideways names x.
    let ys: Vec<f64> = (1..=10).map(|k| 94.0 + 2.2 * k as f64).collect();
    let mut xs = vec![1.8; 10];
    xs[3] = -50.0;
    let body = json!({"scene": common::scene(), "targets": [1], "samples": 8,
        "ego": {"id": 2, "plans": [{"x": xs, "y": ys, "speed": vec![22.0; 10]}]}});
    let (s, b) = send(post(&body)).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{b}");
    assert!(
        b["error"]["field"]
            .as_str()
            .unwrap()
            .ends_with("plans[0].x[3]"),
        "{b}"
    );
}

/// D9: a 405 carries an `Error` like every 4xx (and axum's `Allow`), and `/openapi.yaml` is
/// what its own schema says: a YAML document that parses to an object with `openapi` and `paths`.
#[tokio::test]
async fn a_405_is_an_error_and_the_spec_describes_itself() {
    let (status, headers, bytes) = service()
        .send(Request::get("/predict").body(Body::empty()).unwrap())
        .await;
    assert_eq!(status, 405);
    assert_eq!(headers[header::ALLOW], "POST");
    let b: Value = serde_json::from_slice(&bytes).expect("a JSON error body");
    assert_eq!(b["error"]["kind"], "method_not_allowed");
    let (_, _, yaml) = service()
        .send(Request::get("/openapi.yaml").body(Body::empty()).unwrap())
        .await;
    let doc: Value = serde_saphyr::from_str(std::str::from_utf8(&yaml).unwrap()).unwrap();
    let spec: Value = serde_saphyr::from_str(scenecast::server::OPENAPI).unwrap();
    let schema = &spec["paths"]["/openapi.yaml"]["get"]["responses"]["200"]["content"]["application/yaml"]
        ["schema"];
    assert_eq!(schema["type"], "object");
    for key in schema["required"].as_array().unwrap() {
        assert!(doc.get(key.as_str().unwrap()).is_some(), "{key}");
    }
    let kinds = &spec["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["kind"]
        ["enum"];
    for k in ["not_found", "method_not_allowed"] {
        assert!(kinds.as_array().unwrap().iter().any(|v| v == k), "{k}");
    }
}

/// D7: the `Authorization` scheme is case-insensitive (RFC 9110); the token is not.
#[tokio::test]
async fn the_bearer_scheme_is_case_insensitive() {
    let s = InProcess::start_with(|a| a.api_token = Some("secret".into()));
    let body = serde_json::to_vec(&json!({"scene": common::scene(), "samples": 8})).unwrap();
    for (auth, want) in [
        ("Bearer secret", 200),
        ("bearer secret", 200),
        ("BEARER  secret", 200),
        ("Bearer Secret", 401),
        ("Basic secret", 401),
        ("Bearersecret", 401),
    ] {
        let req = Request::post("/predict")
            .header(header::CONTENT_TYPE, "application/json")
            .header(header::AUTHORIZATION, auth)
            .body(Body::from(body.clone()))
            .unwrap();
        assert_eq!(s.send(req).await.0, want, "{auth}");
    }
}
