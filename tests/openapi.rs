//! `openapi.yaml` is complete and true: every path, method and status it lists is exercised on
//! a running server, and every body that comes back validates against the documented schema.

mod common;

use common::{TestServer, scene};
use serde_json::{Value, json};
use std::collections::BTreeSet;

/// YAML 1.2, as OpenAPI tools read it: only `true` and `false` are booleans (an unquoted `y`
/// in an enum stays a string).
fn parse_yaml(text: &str) -> Value {
    serde_saphyr::from_str_with_options(text, serde_saphyr::options! { strict_booleans: true })
        .unwrap()
}

fn spec() -> Value {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi.yaml")).unwrap();
    parse_yaml(&text)
}

/// Validates `instance` against `#/components/schemas/<name>` or an inline schema pointer.
fn check(spec: &Value, pointer: &str, instance: &Value) {
    let mut root = spec.clone();
    root["$ref"] = json!(format!("#{pointer}"));
    let v =
        jsonschema::draft202012::new(&root).unwrap_or_else(|e| panic!("bad schema {pointer}: {e}"));
    let errors: Vec<String> = v
        .iter_errors(instance)
        .map(|e| format!("{} at {}", e, e.instance_path()))
        .collect();
    assert!(errors.is_empty(), "{pointer}: {errors:?}\n{instance}");
}

fn response_schema(spec: &Value, path: &str, method: &str, status: u16) -> String {
    let esc = path.replace('/', "~1");
    let base = format!("/paths/{esc}/{method}/responses/{status}");
    let r = spec
        .pointer(&base)
        .unwrap_or_else(|| panic!("{method} {path} {status} is not in openapi.yaml"));
    match r.get("$ref").and_then(|v| v.as_str()) {
        Some(target) => format!("{}/content/application~1json/schema", &target[1..]),
        None => format!("{base}/content/application~1json/schema"),
    }
}

#[tokio::test]
async fn responses_match_the_spec_and_every_documented_status_is_exercised() {
    let spec = spec();
    let mut seen: BTreeSet<(String, String, u16)> = BTreeSet::new();
    let s = TestServer::start_with(|a| a.max_body_bytes = 4096, true).await;
    let mut record = |path: &str, method: &str, status: u16, body: Option<&Value>| {
        if let Some(b) = body {
            check(&spec, &response_schema(&spec, path, method, status), b);
        }
        seen.insert((path.to_string(), method.to_string(), status));
    };

    let requests = [
        json!({"scene": scene(), "targets": [1], "samples": 32, "seed": 1}),
        json!({"scene": scene(), "samples": 8, "seed": 2, "horizon": 2.5,
               "output": {"samples_per_area": 1, "fields": ["y", "speed"], "include_reference": false}}),
        json!({"scene": {"road": {"lane_markings": [0.0, 3.5, 7.0]}, "vehicles": [{"id": 9, "x": 1.7, "y": 50.0, "speed": 25.0, "lane": 1}]},
               "samples": 10, "sampler": {"min_weight": 0.2, "limits": {"max_accel": 3.0}}}),
    ];
    for req in &requests {
        check(&spec, "/components/schemas/PredictRequest", req);
        let (status, body) = s.post(req).await;
        assert_eq!(status, 200, "{body}");
        record("/predict", "post", status, Some(&body));
    }
    // The spec's own request examples are valid and served.
    let examples = spec
        .pointer("/paths/~1predict/post/requestBody/content/application~1json/examples")
        .and_then(|e| e.as_object())
        .expect("openapi.yaml has request examples");
    for (name, ex) in examples {
        let req = &ex["value"];
        check(&spec, "/components/schemas/PredictRequest", req);
        let (status, body) = s.post(req).await;
        assert_eq!(status, 200, "example {name}: {body}");
        record("/predict", "post", status, Some(&body));
    }
    let (status, _, body) = s.post_raw("{").await;
    record("/predict", "post", status, Some(&body));
    let (status, _, body) = s
        .post_raw(serde_json::to_vec(&json!({"scene": scene(), "samples": 0})).unwrap())
        .await;
    record("/predict", "post", status, Some(&body));
    let (status, _, body) = s.post_raw(vec![b' '; 5000]).await;
    record("/predict", "post", status, Some(&body));
    for path in ["/healthz", "/readyz", "/model"] {
        let (status, text) = s.get(path).await;
        record(
            path,
            "get",
            status,
            Some(&serde_json::from_str(&text).unwrap()),
        );
    }
    let (status, text) = s.get("/metrics").await;
    assert!(text.contains("scenecast_requests_total"));
    record("/metrics", "get", status, None);
    let (status, text) = s.get("/openapi.yaml").await;
    assert_eq!(parse_yaml(&text), spec);
    record("/openapi.yaml", "get", status, None);
    let (status, text) = s.get("/viewer").await;
    assert!(text.contains("<title>scenecast viewer</title>"));
    record("/viewer", "get", status, None);
    s.stop().await.unwrap();

    // A token, a short body timeout: 401, 408 and 415.
    let guarded = TestServer::start_with(
        |a| {
            a.api_token = Some("t0k3n".into());
            a.body_timeout_ms = 300;
        },
        true,
    )
    .await;
    let (status, _, body) = guarded.post_raw("{}").await;
    record("/predict", "post", status, Some(&body));
    let (status, text) = guarded.get("/model").await;
    record(
        "/model",
        "get",
        status,
        Some(&serde_json::from_str(&text).unwrap()),
    );
    let r = guarded
        .client
        .post(format!("{}/predict", guarded.base))
        .bearer_auth("t0k3n")
        .header("content-type", "text/plain")
        .body("{}")
        .send()
        .await
        .unwrap();
    let status = r.status().as_u16();
    record("/predict", "post", status, Some(&r.json().await.unwrap()));
    // A body that never arrives: one byte of a declared 100, then silence.
    let (status, body) = stalled_body(&guarded.base).await;
    record("/predict", "post", status, Some(&body));
    guarded.stop().await.unwrap();

    // Not ready: 503 from /readyz, /predict and /model.
    let down = TestServer::start_with(|a| a.models = "/nonexistent".into(), false).await;
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    for (path, method) in [("/readyz", "get"), ("/model", "get")] {
        let (status, text) = down.get(path).await;
        record(
            path,
            method,
            status,
            Some(&serde_json::from_str(&text).unwrap()),
        );
    }
    let (status, _, body) = down
        .post_raw(serde_json::to_vec(&requests[0]).unwrap())
        .await;
    record("/predict", "post", status, Some(&body));
    down.stop().await.unwrap();

    let documented: BTreeSet<(String, String, u16)> = spec["paths"]
        .as_object()
        .unwrap()
        .iter()
        .flat_map(|(p, ops)| {
            ops.as_object().unwrap().iter().flat_map(move |(m, op)| {
                op["responses"]
                    .as_object()
                    .unwrap()
                    .keys()
                    .map(move |c| (p.clone(), m.clone(), c.parse().unwrap()))
            })
        })
        .collect();
    let missing: Vec<_> = documented.difference(&seen).collect();
    let undocumented: Vec<_> = seen.difference(&documented).collect();
    assert!(
        missing.is_empty(),
        "documented but not exercised: {missing:?}"
    );
    assert!(
        undocumented.is_empty(),
        "returned but not documented: {undocumented:?}"
    );
}

/// Posts headers and one byte of a 100-byte body on a raw connection, then waits for the
/// server's answer (it closes the connection after its 408); returns its status and JSON body.
async fn stalled_body(base: &str) -> (u16, Value) {
    use tokio::io::AsyncWriteExt;
    let mut c = tokio::net::TcpStream::connect(base.trim_start_matches("http://"))
        .await
        .unwrap();
    c.write_all(b"POST /predict HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer t0k3n\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{")
        .await
        .unwrap();
    let (text, _) = common::read_until_close(&mut c, std::time::Duration::from_secs(10)).await;
    let status = text.get(9..12).and_then(|s| s.parse().ok());
    let body = text
        .split_once("\r\n\r\n")
        .and_then(|(_, b)| serde_json::from_str(b).ok());
    match (status, body) {
        (Some(s), Some(b)) => (s, b),
        _ => panic!("no answer to a stalled body: {text}"),
    }
}
