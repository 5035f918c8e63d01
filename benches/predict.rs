//! Compute-time benchmark of `Predictor::predict` (no HTTP): one target with 5 areas and a
//! 16-target scene, N_s = 128, 4 s horizon; plus response size and JSON encoding time for the
//! output shapes a planner can ask for. Run with `cargo bench --bench predict`.
//! Uses `models/` (or `SCENECAST_MODELS`), with 2 workers unless `SCENECAST_WORKERS` says otherwise.

use scenecast::api::{OutputOptions, PredictRequest, RequestLimits};

use scenecast::predictor::Predictor;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// CPU time (user + system) this process has used so far, in ms; 0 where /proc is missing.
fn cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let rest = stat.rsplit_once(')').map(|(_, r)| r).unwrap_or("");
    let ticks: f64 = rest
        .split_whitespace()
        .skip(11)
        .take(2)
        .filter_map(|v| v.parse::<f64>().ok())
        .sum();
    ticks * 10.0 // USER_HZ is 100 on Linux
}

fn load(name: &str) -> PredictRequest {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("examples")
        .join(name);
    PredictRequest::from_json(&std::fs::read(&path).expect("example request")).expect("parse")
}

/// Candidate plans for vehicle 1765 of request16.json (lane 2, not a target, the reference of
/// five of the sampled areas): hold the speed, brake, accelerate, brake hard; 4 s each.
fn ego_plans(n: usize) -> scenecast::ego_plan::EgoInput {
    let (x, y0, v0) = (5.49, 409.388, 15.666);
    let plans = [0.0, -2.0, 1.0, -4.0]
        .iter()
        .take(n)
        .map(|&a| {
            let (mut y, mut v) = (y0, v0);
            let (mut ys, mut vs) = (vec![], vec![]);
            for _ in 0..40 {
                let v2 = f64::max(v + a * 0.1, 0.0);
                y += 0.5 * (v + v2) * 0.1;
                v = v2;
                ys.push(y);
                vs.push(v);
            }
            scenecast::ego_plan::PlanInput {
                name: Some(format!("a = {a} m/s^2")),
                x: vec![x; 40],
                y: ys,
                speed: vs,
            }
        })
        .collect();
    scenecast::ego_plan::EgoInput { id: 1765, plans }
}

fn main() {
    let dir = std::env::var("SCENECAST_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models"));
    let workers: usize = std::env::var("SCENECAST_WORKERS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let models = Arc::new(scenecast::tract::load_models(&dir).expect("models"));
    println!(
        "models: {} ({}), workers: {workers}",
        dir.display(),
        models.manifest.model_version
    );
    let p = Predictor::new(models, workers).expect("predictor");
    let limits = RequestLimits::default();
    println!(
        "| case | median ms | p90 ms | CPU ms per request | decoder calls | redraws (step / trajectory) |"
    );
    println!("|---|---|---|---|---|---|");
    // (label, request, iterations, redraws off, summaries only, candidate plans of the ego)
    let cases = [
        (
            "1 target, N_s=128, 4 s",
            "request.json",
            300,
            false,
            false,
            0,
        ),
        ("1 target, redraws off", "request.json", 300, true, false, 0),
        (
            "16 targets, N_s=128, 4 s",
            "request16.json",
            60,
            false,
            false,
            0,
        ),
        (
            "16 targets, redraws off",
            "request16.json",
            60,
            true,
            false,
            0,
        ),
        (
            "16 targets, summaries only",
            "request16.json",
            60,
            false,
            true,
            0,
        ),
        (
            "16 targets x 1 candidate plan",
            "request16.json",
            60,
            false,
            false,
            1,
        ),
        (
            "16 targets x 4 candidate plans",
            "request16.json",
            60,
            false,
            false,
            4,
        ),
    ];
    for (label, file, iters, no_redraws, summaries_only, plans) in cases {
        let mut req = load(file);
        req.output = OutputOptions::default();
        if plans > 0 {
            req.ego = Some(ego_plans(plans));
        }
        if summaries_only {
            // What a planner that reads only the per-step Gaussians pays: no tracks built.
            req.output.samples_per_area = Some(0);
        }
        if no_redraws {
            // Isolates the cost of the roll-outs themselves from the redraws that untrained
            // models provoke.
            req.sampler.max_step_redraws = 0;
            req.sampler.max_sample_redraws = 0;
        }
        let valid = req.validate(&limits).expect("valid");
        for _ in 0..5 {
            p.predict(&valid).expect("warm-up");
        }
        let mut times = Vec::with_capacity(iters);
        let mut last = None;
        let cpu0 = cpu_ms();
        for _ in 0..iters {
            let t0 = Instant::now();
            let r = p.predict(&valid).expect("predict");
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            last = Some(r);
        }
        let cpu = (cpu_ms() - cpu0) / iters as f64;
        let r = last.expect("ran");
        println!(
            "| {label} | {:.2} | {:.2} | {cpu:.1} | {} | {} / {} |",
            percentile(&mut times, 0.5),
            percentile(&mut times, 0.9),
            r.redraws.decoder_calls,
            r.redraws.step,
            r.redraws.trajectories()
        );
    }
    println!();
    println!("Response size and JSON encoding, 16 targets x 128 samples x 40 steps:");
    println!("| output | bytes | encode ms |");
    println!("|---|---|---|");
    let shapes: [(&str, serde_json::Value); 5] = [
        ("everything (default)", serde_json::json!({})),
        (
            "everything, 2 decimals (cm, cm/s)",
            serde_json::json!({"decimals": 2}),
        ),
        (
            "16 samples per area, x and y, no reference",
            serde_json::json!({"samples_per_area": 16, "fields": ["x", "y"], "include_reference": false}),
        ),
        (
            "summaries only (samples_per_area = 0)",
            serde_json::json!({"samples_per_area": 0}),
        ),
        (
            "weights and distributions only",
            serde_json::json!({"samples_per_area": 0, "summaries": false}),
        ),
    ];
    for (label, out) in shapes {
        let mut req = load("request16.json");
        req.output = serde_json::from_value(out).expect("options");
        let valid = req.validate(&limits).expect("valid");
        let r = p.predict(&valid).expect("predict");
        let mut times = Vec::new();
        let mut bytes = 0;
        for _ in 0..20 {
            let t0 = Instant::now();
            let b = serde_json::to_vec(&r).expect("encode");
            times.push(t0.elapsed().as_secs_f64() * 1e3);
            bytes = b.len();
        }
        println!("| {label} | {bytes} | {:.2} |", percentile(&mut times, 0.5));
    }
}
