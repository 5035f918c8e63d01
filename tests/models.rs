//! The bundled `models/` load, match this build's feature schema, and — when trained —
//! reproduce the golden input/output pairs PyTorch computed, to 1e-4, through tract.

use scenecast::areas::MotionModel;
use scenecast::features::StateLayout;

use serde_json::Value;
use std::path::{Path, PathBuf};

fn rows(v: &Value) -> Vec<Vec<f32>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        })
        .collect()
}

/// Checks every golden pair listed in the manifest of `dir`; returns how many models were checked.
pub fn check_golden(dir: &Path) -> usize {
    let set = scenecast::tract::load_models(dir).unwrap();
    let Some(golden) = set.manifest.extra.get("golden").and_then(|g| g.as_object()) else {
        assert!(
            !set.manifest.trained,
            "a trained model directory must ship golden pairs"
        );
        return 0;
    };
    let mut checked = 0;
    for (name, file) in golden {
        let g: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(file.as_str().unwrap())).unwrap(),
        )
        .unwrap();
        let want = rows(&g["output"]);
        let got: Vec<f32> = if name == "simp" {
            let x = rows(&g["inputs"]["features"]);
            let feats: Vec<[f32; scenecast::features::N_SIMP_FEATURES]> =
                x.iter().map(|r| r.as_slice().try_into().unwrap()).collect();
            set.simp.run_raw(&feats).unwrap()
        } else {
            let (model, layout, given_t) = if let Some(m) = name.strip_suffix("_paper") {
                (m, StateLayout::Paper, false)
            } else if let Some(m) = name.strip_suffix("_given_t") {
                (m, StateLayout::Lateral, true)
            } else {
                (name.as_str(), StateLayout::Lateral, false)
            };
            let m = MotionModel::ALL
                .into_iter()
                .find(|m| m.name() == model)
                .unwrap();
            let decoder = if given_t {
                set.given_t_decoders
                    .get(&m)
                    .expect("given-T decoder loaded")
            } else {
                set.decoder_in(m, layout).unwrap()
            };
            // Each input row is the condition followed by z.
            let input: Vec<f32> = rows(&g["inputs"]["cond_z"]).concat();
            let mut s = decoder.session().unwrap();
            let mut actions = Vec::new();
            s.decode_into(want.len(), &input, &mut actions).unwrap();
            actions
        };
        let want: Vec<f32> = want.concat();
        assert_eq!(got.len(), want.len(), "{name}");
        for (i, (a, b)) in got.iter().zip(&want).enumerate() {
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + b.abs()),
                "{name}[{i}]: tract {a} vs torch {b}"
            );
        }
        checked += 1;
    }
    checked
}

#[test]
fn bundled_models_load_and_match_their_golden_pairs() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let set = scenecast::tract::load_models(&dir).unwrap();
    let n = check_golden(&dir);
    if set.manifest.trained {
        assert_eq!(
            n, 10,
            "SIMP, four decoders, two for a given T and three on the paper's state"
        );
    }
}

#[test]
fn no_input_is_normalised_by_a_spread_the_training_data_lacks() {
    // A feature constant in the simulation (one lane width) once became a 40-sigma input on real
    // roads; the trainer floors every standard deviation and records it, for every network.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let set = scenecast::tract::load_models(&dir).unwrap();
    if !set.manifest.trained {
        return;
    }
    let models = set.manifest.extra["training"]["models"]
        .as_object()
        .unwrap();
    let mut checked = 0;
    for (name, m) in models {
        let n = &m["normalisation"];
        let f = |k: &str| n["floor"][k].as_f64().unwrap();
        let (abs, rel) = (f("abs"), f("rel"));
        assert!(
            abs >= 0.01 && rel >= 0.05,
            "{name}: floor {abs} + {rel} |mean|"
        );
        let means = n["mean"].as_array().unwrap();
        let stds = n["std"].as_array().unwrap();
        assert_eq!(means.len(), n["names"].as_array().unwrap().len(), "{name}");
        for (i, (m, s)) in means.iter().zip(stds).enumerate() {
            let (m, s) = (m.as_f64().unwrap(), s.as_f64().unwrap());
            assert!(
                s >= (abs + rel * m.abs()) * (1.0 - 1e-6),
                "{name}: input {} has std {s} under the floor (mean {m})",
                n["names"][i]
            );
        }
        checked += 1;
    }
    assert_eq!(checked, 10, "SIMP and nine decoders");
}

#[test]
fn bundled_calibration_is_held_out_by_disjoint_folds() {
    // The served SIMP calibration comes with one fit per fold, each applied by the evaluation
    // to its own windows only; the folds are the committed folds file, so no window group is
    // split and every real window is evaluated held out.
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let set = scenecast::tract::load_models(&root.join("models")).unwrap();
    let Some(c) = &set.manifest.simp_calibration else {
        assert!(
            !set.manifest.trained,
            "trained models ship a SIMP calibration"
        );
        return;
    };
    let folds =
        scenecast::eval::calibrate::Folds::read(&root.join("training/folds/us101.json")).unwrap();
    let ours: Vec<&Vec<String>> = c.folds.iter().map(|f| &f.sources).collect();
    assert_eq!(ours, folds.folds.iter().collect::<Vec<_>>());
    assert!(!c.served.is_identity());
    assert_eq!(
        set.simp.calibration(),
        &c.served,
        "the service applies the served fit"
    );
    for f in &c.folds {
        assert_ne!(f.calibration, c.served, "each fold has its own fit");
    }
    // The trained models record their training ranges, for the out-of-distribution flags.
    let r = set
        .manifest
        .training_ranges
        .as_ref()
        .expect("training_ranges");
    r.check().unwrap();
}

/// SIMP's answer (weights and mean TTLC per area) for P in the middle of three lanes of width
/// `w`, every vehicle at about `v`.
fn weights_and_ttlc(
    p: &scenecast::predictor::Predictor,
    w: f64,
    v: f64,
) -> (Vec<f64>, Vec<Option<f64>>) {
    let c = |lane: f64| (lane - 0.5) * w;
    let body = serde_json::json!({
        "scene": {"road": {"lane_markings": [0.0, w, 2.0 * w, 3.0 * w]}, "vehicles": [
            {"id": 1, "x": c(2.0), "y": 100.0, "speed": v},
            {"id": 2, "x": c(1.0), "y": 92.0, "speed": v + 1.0},
            {"id": 3, "x": c(1.0), "y": 125.0, "speed": v},
            {"id": 4, "x": c(2.0), "y": 130.0, "speed": v},
            {"id": 5, "x": c(3.0), "y": 85.0, "speed": v - 1.0},
            {"id": 6, "x": c(3.0), "y": 118.0, "speed": v}]},
        "targets": [1], "samples": 4, "horizon": 1.0, "seed": 1,
        "output": {"samples_per_area": 0}
    });
    let req = scenecast::api::PredictRequest::from_json(body.to_string().as_bytes())
        .unwrap()
        .validate(&Default::default())
        .unwrap();
    let r = p.predict(&req).unwrap();
    let areas = &r.predictions[0].areas;
    (
        areas.iter().map(|a| a.weight).collect(),
        areas
            .iter()
            .map(|a| a.ttlc.as_ref().map(|t| t.mean))
            .collect(),
    )
}

#[test]
fn weights_and_ttlc_move_smoothly_over_lane_widths_and_speeds() {
    // Real roads have lanes of 3.2-4.0 m and free-flow speeds to 35 m/s. No single input may
    // throw SIMP to 0 or 1 (the lane width once did, a 20-sigma input), nor make its answer
    // jump between neighbouring inputs. The floor is 1e-5: beyond the real calibration's speeds
    // (24 m/s) the weights are the network's own, and its smallest answer on this scene is
    // 3e-5 (at 15-18 m/s, uncalibrated), for the gap behind a car 15 m behind P.
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("models");
    let set = std::sync::Arc::new(scenecast::tract::load_models(&dir).unwrap());
    if !set.manifest.trained {
        return;
    }
    let p = scenecast::predictor::Predictor::new(set, 1).unwrap();
    let widths: Vec<f64> = (0..=8).map(|i| 3.2 + 0.1 * i as f64).collect();
    let speeds: Vec<f64> = (5..=35).map(f64::from).collect();
    for (name, sweep) in [
        (
            "lane width",
            widths.iter().map(|&w| (w, 15.0)).collect::<Vec<_>>(),
        ),
        ("speed", speeds.iter().map(|&v| (3.66, v)).collect()),
    ] {
        let answers: Vec<_> = sweep
            .iter()
            .map(|&(w, v)| weights_and_ttlc(&p, w, v))
            .collect();
        for ((w, t), &(lw, v)) in answers.iter().zip(&sweep) {
            for a in 0..5 {
                assert!(
                    (1e-5..=1.0 - 1e-5).contains(&w[a]),
                    "{name}: area {} saturates at {} (width {lw}, speed {v})",
                    a + 1,
                    w[a]
                );
                assert!(t[a].is_some_and(|t| t.is_finite() && t > 0.0));
            }
        }
        for (pair, step) in answers.windows(2).zip(sweep.windows(2)) {
            for a in 0..5 {
                let dw = (pair[1].0[a] - pair[0].0[a]).abs();
                let dt = (pair[1].1[a].unwrap() - pair[0].1[a].unwrap()).abs();
                assert!(
                    dw <= 0.1 && dt <= 0.3,
                    "{name}: area {} jumps by {dw:.3} in weight, {dt:.2} s in TTLC from {:?} to {:?}",
                    a + 1,
                    step[0],
                    step[1]
                );
            }
        }
    }
}
