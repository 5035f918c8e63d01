//! Cost of one decoder call by batch size: what every roll-out step of Algorithm 1 pays.
//! Separates tract's fixed cost per call from its cost per row, on one thread.
//! Run with `cargo bench --bench decoder`; uses `models/` (or `SCENECAST_MODELS`).

use scenecast::areas::MotionModel;

use std::path::PathBuf;
use std::time::Instant;

const BATCHES: [usize; 8] = [1, 8, 16, 33, 66, 128, 256, 512];

fn main() {
    let dir = std::env::var("SCENECAST_MODELS")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models"));
    let models = scenecast::tract::load_models(&dir).expect("models");
    println!(
        "models: {} ({})",
        dir.display(),
        models.manifest.model_version
    );
    println!("| decoder | rows | us per call (median of 7) | us per row |");
    println!("|---|---|---|---|");
    for m in [MotionModel::Keep, MotionModel::Yield] {
        let decoder = models.decoder(m).expect("decoder");
        let mut session = decoder.session().expect("session");
        let w = decoder.row_len();
        for n in BATCHES {
            // Plausible magnitudes, varied per entry so nothing is constant-folded.
            let input: Vec<f32> = (0..n * w).map(|i| ((i * 7919) % 97) as f32 * 0.1).collect();
            let iters = (100_000 / n.max(4)).max(50);
            let mut actions = Vec::new();
            let mut per_call = Vec::with_capacity(7);
            for _ in 0..7 {
                let t0 = Instant::now();
                for _ in 0..iters {
                    session
                        .decode_into(n, &input, &mut actions)
                        .expect("decode");
                    std::hint::black_box(&actions);
                }
                per_call.push(t0.elapsed().as_secs_f64() * 1e6 / iters as f64);
            }
            per_call.sort_by(|a, b| a.total_cmp(b));
            let us = per_call[3];
            println!("| {} | {n} | {us:.1} | {:.3} |", m.name(), us / n as f64);
        }
    }
}
