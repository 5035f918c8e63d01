//! The request decoder and validation on arbitrary bytes: never a panic, and whatever is
//! accepted satisfies what the predictor trusts (limits, finite numbers, known targets).
#![no_main]

use libfuzzer_sys::fuzz_target;
use scenecast_core::api::{PredictRequest, RequestLimits};

fuzz_target!(|data: &[u8]| {
    let limits = RequestLimits::default();
    let Ok(req) = PredictRequest::from_json(data) else {
        return;
    };
    // What was decoded encodes again and decodes to the same validation outcome.
    let again = serde_json::to_vec(&req).expect("a decoded request encodes");
    let twice = PredictRequest::from_json(&again).expect("an encoded request decodes");
    let first = req.validate(&limits);
    let second = twice.validate(&limits);
    assert_eq!(first.is_ok(), second.is_ok());
    let Ok(valid) = first else {
        return;
    };
    assert!(!valid.targets.is_empty() && valid.targets.len() <= limits.max_targets);
    assert!(valid.samples >= 1 && valid.samples <= limits.max_samples);
    assert!(valid.horizon_steps >= 1 && valid.horizon_steps as f64 <= limits.max_horizon * 10.0 + 0.5);
    assert!(valid.worst_case_rows() <= limits.max_request_rows);
    assert!(valid.estimated_response_bytes() <= limits.max_response_bytes);
    for id in &valid.targets {
        assert!(valid.scene.get(*id).is_some());
    }
    for v in &valid.scene.vehicles {
        assert!(v.speed >= 0.0 && v.x.is_finite() && v.y.is_finite());
        assert!(valid.scene.road.has_lane(v.lane));
    }
});
