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
