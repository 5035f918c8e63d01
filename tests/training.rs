//! The training pipeline end to end on a tiny fixture: Rust `prepare` writes arrays, PyTorch
//! trains a few steps and exports ONNX, and tract loads the result, reproduces the golden pairs
//! and serves a prediction.

mod common;
#[path = "models.rs"]
#[allow(dead_code)]
mod models_check;

use common::{fleet, write_fixture};
use std::process::Command;

#[test]
fn prepare_train_export_and_serve() {
    let dir = tempfile::tempdir().unwrap();
    let tracks = fleet(40, 12.0, |i| 15.0 + (i % 5) as f64, 0..120);
    let csv = write_fixture(dir.path(), "fx", &tracks);
    let prep = dir.path().join("prep");
    scenecast::data::prepare::prepare(&[csv], None, &prep, &Default::default()).unwrap();
    let out = dir.path().join("models");
    train(&[
        "--max-steps".as_ref(),
        "3".as_ref(),
        "--max-epochs".as_ref(),
        "1".as_ref(),
        "--data".as_ref(),
        prep.as_os_str(),
        "--out".as_ref(),
        out.as_os_str(),
    ]);
    assert_eq!(models_check::check_golden(&out), 10);
    let set = std::sync::Arc::new(scenecast::tract::load_models(&out).unwrap());
    assert!(set.manifest.trained);
    let p = scenecast::predictor::Predictor::new(set, 2).unwrap();
    let req = scenecast::api::PredictRequest::from_json(
        &serde_json::to_vec(
            &serde_json::json!({"scene": common::scene(), "samples": 16, "seed": 1}),
        )
        .unwrap(),
    )
    .unwrap()
    .validate(&Default::default())
    .unwrap();
    let r = p.predict(&req).unwrap();
    assert_eq!(r.predictions.len(), 8);
}

/// Runs the trainer from `training/` with `args`; panics with its output if it fails.
fn train(args: &[&std::ffi::OsStr]) {
    common::run_ok(
        Command::new("python3")
            .args(["-m", "scenecast_train.train"])
            .args(args)
            .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/training")),
        "training",
    );
}

/// Trains the decoders briefly (3 steps, 1 epoch each) into `out`, with `args` before.
fn train_decoders_briefly(args: &[&std::ffi::OsStr], out: &std::path::Path) {
    let brief: [&std::ffi::OsStr; 6] = [
        "--max-steps".as_ref(),
        "3".as_ref(),
        "--cvae-epochs".as_ref(),
        "1".as_ref(),
        "--out".as_ref(),
        out.as_os_str(),
    ];
    train(&[args, &brief].concat());
}

#[test]
fn fine_tuning_starts_from_the_bundled_simp_and_keeps_its_decoders() {
    let dir = tempfile::tempdir().unwrap();
    let a = write_fixture(
        dir.path(),
        "fa",
        &fleet(30, 12.0, |i| 15.0 + (i % 5) as f64, 0..120),
    );
    let b = write_fixture(
        dir.path(),
        "fb",
        &fleet(30, 12.0, |i| 13.0 + (i % 3) as f64, 0..120),
    );
    let prep = dir.path().join("prep");
    scenecast::data::prepare::prepare(&[a, b], None, &prep, &Default::default()).unwrap();
    let folds = dir.path().join("folds.json");
    std::fs::write(&folds, r#"{"folds": [["fa"], ["fb"]]}"#).unwrap();
    let bundled = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models"));
    let run = |lr: &str, out: &std::path::Path| {
        let args: Vec<&std::ffi::OsStr> = vec![
            "--data".as_ref(),
            prep.as_os_str(),
            "--init-from".as_ref(),
            bundled.as_os_str(),
            "--simp-only".as_ref(),
            "--folds".as_ref(),
            folds.as_os_str(),
            "--hold-out".as_ref(),
            "1".as_ref(),
            "--lr".as_ref(),
            lr.as_ref(),
            "--max-steps".as_ref(),
            "3".as_ref(),
            "--max-epochs".as_ref(),
            "1".as_ref(),
            "--out".as_ref(),
            out.as_os_str(),
        ];
        train(&args);
    };
    let frozen = dir.path().join("lr0");
    let tuned = dir.path().join("lr1e-2");
    run("0", &frozen);
    run("1e-2", &tuned);
    let start = scenecast::tract::load_models(&bundled).unwrap();
    // What each new SIMP answers on its golden inputs, against what the bundled SIMP answers.
    let drift = |out: &std::path::Path| {
        assert_eq!(models_check::check_golden(out), 10);
        let g: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("golden/simp.json")).unwrap()).unwrap();
        let feats: Vec<[f32; scenecast::features::N_SIMP_FEATURES]> = g["inputs"]["features"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                let v: Vec<f32> = serde_json::from_value(r.clone()).unwrap();
                v.try_into().unwrap()
            })
            .collect();
        let want: Vec<f32> = g["output"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| serde_json::from_value::<Vec<f32>>(r.clone()).unwrap())
            .collect();
        let got = start.simp.run_raw(&feats).unwrap();
        want.iter()
            .zip(&got)
            .map(|(w, g)| (w - g).abs() / (1.0 + g.abs()))
            .fold(0.0f32, f32::max)
    };
    // Learning rate 0: the start's weights and normalisation were recovered exactly.
    assert!(drift(&frozen) < 1e-4, "lr 0 drifted by {}", drift(&frozen));
    assert!(drift(&tuned) > 1e-3, "lr 1e-2 did not train");
    for (name, spec) in &start.manifest.decoders {
        let file = &spec.file;
        assert_eq!(
            std::fs::read(bundled.join(file)).unwrap(),
            std::fs::read(tuned.join(file)).unwrap(),
            "decoder {name} was not copied unchanged"
        );
    }
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tuned.join("manifest.json")).unwrap()).unwrap();
    let simp = &m["training"]["models"]["simp"];
    assert!(
        simp["initialised_from"]
            .as_str()
            .unwrap()
            .ends_with("models")
    );
    // Held out: fold 1 (fb) only.
    let held = simp["held_out"]["test"]["rows"].as_u64().unwrap();
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(prep.join("summary.json")).unwrap()).unwrap();
    let fb_rows: u64 = summary["events"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|e| e["source"].as_str().unwrap().ends_with("fb.csv"))
        .map(|e| e["rows"].as_u64().unwrap())
        .sum();
    assert_eq!(held, fb_rows);
}

#[test]
fn decoders_only_keeps_the_bundled_simp_and_its_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write_fixture(
        dir.path(),
        "fx",
        &fleet(30, 12.0, |i| 15.0 + (i % 5) as f64, 0..120),
    );
    let prep = dir.path().join("prep");
    scenecast::data::prepare::prepare(&[csv], None, &prep, &Default::default()).unwrap();
    let bundled = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models"));
    let out = dir.path().join("models");
    train_decoders_briefly(
        &[
            "--data".as_ref(),
            prep.as_os_str(),
            "--init-from".as_ref(),
            bundled.as_os_str(),
            "--decoders-only".as_ref(),
        ],
        &out,
    );
    assert_eq!(models_check::check_golden(&out), 10);
    let read = |p: std::path::PathBuf| std::fs::read(p).unwrap();
    assert_eq!(read(bundled.join("simp.onnx")), read(out.join("simp.onnx")));
    assert_ne!(
        read(bundled.join("yield_decoder.onnx")),
        read(out.join("yield_decoder.onnx")),
        "the yield decoder was not trained"
    );
    let manifest = |d: &std::path::Path| -> serde_json::Value {
        serde_json::from_slice(&read(d.join("manifest.json"))).unwrap()
    };
    let (b, m) = (manifest(&bundled), manifest(&out));
    assert!(b["simp_calibration"].is_object());
    for key in ["simp_calibration", "training_ranges"] {
        assert_eq!(b[key], m[key], "{key} not carried over");
    }
    assert_eq!(
        m["training"]["hyperparameters"]["ttlc_noise"].as_f64(),
        Some(0.3)
    );
    // The service loads the result with the bundled calibration in force.
    let set = scenecast::tract::load_models(&out).unwrap();
    assert!(set.manifest.simp_calibration.is_some());
}

/// `--real-data` with `--folds`: the served decoders learn from every real window, one set per
/// fold from every other fold only (`decoder_folds`), and `scenecast eval` on that real data
/// rolls each window out with the set that never saw it; `--fold K` evaluates fold K alone.
#[test]
fn decoders_with_real_rows_are_evaluated_on_windows_they_never_saw() {
    let dir = tempfile::tempdir().unwrap();
    let sim = write_fixture(
        dir.path(),
        "sim",
        &fleet(30, 12.0, |i| 15.0 + (i % 5) as f64, 0..120),
    );
    let prep_sim = dir.path().join("prep-sim");
    scenecast::data::prepare::prepare(&[sim], None, &prep_sim, &Default::default()).unwrap();
    let real: Vec<_> = [("fa", 12.0), ("fb", 14.0)]
        .iter()
        .map(|&(name, base)| {
            write_fixture(
                dir.path(),
                name,
                &fleet(24, 14.0, |i| base + (i % 3) as f64, 0..110),
            )
        })
        .collect();
    let prep_real = dir.path().join("prep-real");
    let real_summary =
        scenecast::data::prepare::prepare(&real, None, &prep_real, &Default::default()).unwrap();
    let folds = dir.path().join("folds.json");
    std::fs::write(&folds, r#"{"folds": [["fa"], ["fb"]]}"#).unwrap();

    // The bundled models, calibrated on these folds (as the README's pipeline does).
    let bundled = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/models"));
    let start = dir.path().join("start");
    common::copy_models(&bundled, &start);
    common::run_ok(
        Command::new(env!("CARGO_BIN_EXE_scenecast"))
            .args(["calibrate", "--write", "--data"])
            .arg(&prep_real)
            .arg("--models")
            .arg(&start)
            .arg("--folds")
            .arg(&folds),
        "calibrate",
    );

    let train_with = |share: &str, out: &std::path::Path| {
        let args: [&std::ffi::OsStr; 13] = [
            "--data".as_ref(),
            prep_sim.as_os_str(),
            "--init-from".as_ref(),
            start.as_os_str(),
            "--decoders-only".as_ref(),
            "--real-data".as_ref(),
            prep_real.as_os_str(),
            "--folds".as_ref(),
            folds.as_os_str(),
            "--real-share".as_ref(),
            share.as_ref(),
            "--real-lateral-weight".as_ref(),
            "0.5".as_ref(),
        ];
        train_decoders_briefly(&args, out)
    };
    let out = dir.path().join("models");
    train_with("0.2,keep=0.1", &out);
    assert_eq!(models_check::check_golden(&out), 10);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("manifest.json")).unwrap()).unwrap();
    let spec = &manifest["decoder_folds"];
    assert_eq!(
        spec["data_sha256"].as_str(),
        Some(real_summary.data_sha256.as_str())
    );
    assert_eq!(spec["folds"][1]["sources"], serde_json::json!(["fb"]));

    // Real yield rows per source, counted independently of the trainer.
    let count: Vec<u64> = python_json(
        &format!(
            "import json, numpy as np\n\
             s = json.load(open({root:?} + '/summary.json'))\n\
             ev = np.concatenate([np.load({root:?} + f'/cvae/yield/{{p}}/event.npy') for p in ('train', 'test')])\n\
             src = [s['events'][e]['source'] for e in ev]\n\
             print([sum(x.endswith(n + '.csv') for x in src) for n in ('fa', 'fb')])\n",
            root = prep_real.display().to_string()
        ),
        "real rows per source",
    );
    assert!(count[0] > 0 && count[1] > 0, "{count:?}");
    let models = &manifest["training"]["models"];
    assert_eq!(
        models["yield"]["real_rows"].as_u64(),
        Some(count[0] + count[1])
    );
    // The paper-state ablation stays on the simulated rows.
    assert_eq!(models["yield_paper"]["real_rows"].as_u64(), Some(0));
    assert_eq!(models["yield"]["real_share"].as_f64(), Some(0.2));
    assert_eq!(models["keep"]["real_share"].as_f64(), Some(0.1));
    assert_eq!(
        manifest["training"]["real_data"]["lateral_weight"].as_f64(),
        Some(0.5)
    );
    assert!(
        spec["fitted_on"].as_str().unwrap().contains(
            "20% (keep 10%) of each decoder's fit rows, their lateral actions weighted 0.5"
        ),
        "{}",
        spec["fitted_on"]
    );
    for (k, rows) in [(0, count[1]), (1, count[0])] {
        let fold = &spec["folds"][k];
        assert_eq!(fold["models"]["yield"]["real_rows"].as_u64(), Some(rows));
        let file = fold["decoders"]["yield"]["file"].as_str().unwrap();
        assert_eq!(file, format!("folds/{k}/yield_decoder.onnx"));
        assert_ne!(
            std::fs::read(out.join(file)).unwrap(),
            std::fs::read(out.join("yield_decoder.onnx")).unwrap()
        );
    }
    let set = scenecast::tract::load_models(&out).unwrap();
    assert_eq!(
        set.decoder_fold_sets(&scenecast::tract::Tract)
            .unwrap()
            .len(),
        2
    );

    // eval: held out on the real windows, the served decoders elsewhere, one fold alone.
    let eval = |data: &std::path::Path, name: &str, extra: &[&std::ffi::OsStr]| {
        let report = dir.path().join(name);
        common::run_ok(
            Command::new(env!("CARGO_BIN_EXE_scenecast"))
                .args([
                    "eval",
                    "--split",
                    "all",
                    "--samples",
                    "8",
                    "--plot-events",
                    "0",
                ])
                .arg("--data")
                .arg(data)
                .arg("--models")
                .arg(&out)
                .arg("--out")
                .arg(&report)
                .args(extra),
            "eval",
        );
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(report.join("report.json")).unwrap()).unwrap();
        r
    };
    let r = eval(&prep_real, "real", &[]);
    assert!(
        r["decoders"].as_str().unwrap().starts_with("held out"),
        "{}",
        r["decoders"]
    );
    let r_sim = eval(&prep_sim, "sim", &[]);
    assert!(
        r_sim["decoders"]
            .as_str()
            .unwrap()
            .starts_with("the served ones")
    );
    let r_fb = eval(
        &prep_real,
        "fb",
        &[
            "--folds".as_ref(),
            folds.as_os_str(),
            "--fold".as_ref(),
            "1".as_ref(),
        ],
    );
    assert_eq!(r_fb["sources"], serde_json::json!(["fb"]));
    let keeps = |r: &serde_json::Value| r["events"]["keep"].as_u64().unwrap();
    let fb_keeps = real_summary
        .events
        .iter()
        .filter(|e| e.source.ends_with("fb.csv") && e.kind.name() == "keep")
        .count() as u64;
    assert_eq!(keeps(&r_fb), fb_keeps);
    assert!(keeps(&r) > fb_keeps);

    // Each decoder draws from its own random stream: keep without real rows (share 0 is
    // none) leaves every other decoder, served and per fold, byte-identical.
    let out2 = dir.path().join("models-keep0");
    train_with("0.2,keep=0", &out2);
    let m2: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out2.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(
        m2["training"]["models"]["keep"]["real_rows"].as_u64(),
        Some(0)
    );
    assert_eq!(
        m2["decoder_folds"]["folds"][0]["models"]["keep"]["real_rows"].as_u64(),
        Some(0)
    );
    let bytes = |dir: &std::path::Path, file: &str| std::fs::read(dir.join(file)).unwrap();
    for prefix in ["", "folds/0/", "folds/1/"] {
        for model in [
            "yield",
            "pass",
            "pass_notime",
            "yield_given_t",
            "pass_given_t",
        ] {
            let file = format!("{prefix}{model}_decoder.onnx");
            assert!(bytes(&out, &file) == bytes(&out2, &file), "{file} changed");
        }
        let keep = format!("{prefix}keep_decoder.onnx");
        assert!(
            bytes(&out, &keep) != bytes(&out2, &keep),
            "{keep} did not change"
        );
    }
    // The paper-state decoders are served only (no fold sets).
    for model in ["yield_paper", "pass_paper", "keep_paper"] {
        let file = format!("{model}_decoder.onnx");
        assert!(bytes(&out, &file) == bytes(&out2, &file), "{file} changed");
    }
}

/// SIMP's area weights, against hand-computed values: fit-row counts [10, 0, 0, 10, 80].
#[test]
fn area_weights_balance_uniformly_or_to_the_road() {
    let script = "from scenecast_train.train import area_weights\n\
                  print([area_weights([10, 0, 0, 10, 80]).tolist(), \
                         area_weights([10, 0, 0, 10, 80], keep_share=0.9).tolist()])\n";
    let rows: Vec<Vec<f64>> = python_json(script, "area_weights");
    // Uniform: each present area gets a third of the weight of 100 rows.
    // Road balance: keep 0.9 of it (80 rows at 1.125), the 20 lane-change rows 0.1 (0.5 each).
    let expected = [
        [100.0 / 30.0, 0.0, 0.0, 100.0 / 30.0, 100.0 / 240.0],
        [0.5, 0.5, 0.5, 0.5, 1.125],
    ];
    for (got, want) in rows.iter().zip(&expected) {
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{got:?} against {want:?}");
        }
    }
}

/// The T error the decoders train on (`--ttlc-noise`): unbiased, of the standard deviation
/// the docstring gives, and held in [dt, max_ttlc] as the sampler holds it.
#[test]
fn perturbed_ttlc_has_the_documented_spread_and_bounds() {
    // T = 5 s, scale 0.05: sd = 0.05 sqrt(E[(5 + U)^2]), U uniform on [0, 4] s, and
    // E[(5 + U)^2] = 25 + 5 * 4 + 16 / 3 (worked by hand) = 50.333, so sd = 0.35473 s.
    // T = 0.2 s, scale 1: about half the draws fall below dt and are held at it.
    let script = "import torch\n\
                  from scenecast_train.train import perturbed_ttlc\n\
                  g = torch.Generator().manual_seed(3)\n\
                  e = perturbed_ttlc(torch.full((400000,), 5.0), 0.05, g) - 5.0\n\
                  c = perturbed_ttlc(torch.full((400000,), 0.2), 1.0, g)\n\
                  print([float(e.mean()), float(e.std()), float(c.min()), float(c.max()), \
                         float((c == c.min()).float().mean())])\n";
    let v = python_json::<Vec<f64>>(script, "perturbed_ttlc");
    let sd = 0.05 * (25.0f64 + 20.0 + 16.0 / 3.0).sqrt();
    assert!(v[0].abs() < 0.003, "mean error {}", v[0]);
    assert!((v[1] / sd - 1.0).abs() < 0.01, "sd {} against {sd}", v[1]);
    assert!(
        (v[2] - 0.1).abs() < 1e-6 && v[3] <= 10.0 + 1e-6,
        "range {v:?}"
    );
    assert!(v[4] > 0.4 && v[4] < 0.6, "share held at dt {}", v[4]);
}

/// The lateral-speed error the decoders train on (`--vx-noise`, `--vx-noise-ref`): the predicted
/// vehicle's speed moves by an error of the given SD and its action by the opposite, so the next
/// speed is still the true one; the reference's speed moves with its action unchanged; every other
/// column stays as it was.
#[test]
fn perturbed_lateral_speeds_keep_the_next_true_speed() {
    // Columns in raw units = normalised x std. Condition stds 0.5 (pred vx, column 1) and 2
    // (ref vx, column 2); action std 0.25 (column 0). SDs 0.1 and 0.3 m/s.
    let script = "import torch\n\
                  from scenecast_train.train import perturbed_lateral_speeds\n\
                  g = torch.Generator().manual_seed(5)\n\
                  n = 200000\n\
                  cs, acs = torch.tensor([1.0, 0.5, 2.0]), torch.tensor([0.25, 1.0])\n\
                  c0, a0 = torch.randn(n, 3, generator=g), torch.randn(n, 2, generator=g)\n\
                  c0k, a0k = c0.clone(), a0.clone()\n\
                  c, a = perturbed_lateral_speeds(c0, a0, [(1, 0, 0.1), (2, None, 0.3)], cs, acs, g)\n\
                  ep, er = (c[:, 1] - c0[:, 1]) * 0.5, (c[:, 2] - c0[:, 2]) * 2.0\n\
                  nxt = (c[:, 1] * 0.5 + a[:, 0] * 0.25) - (c0[:, 1] * 0.5 + a0[:, 0] * 0.25)\n\
                  print([float(ep.std()), float(er.std()), float(nxt.abs().max()), \
                         float((c[:, 0] - c0[:, 0]).abs().max()), float((a[:, 1] - a0[:, 1]).abs().max()), \
                         float((c0 - c0k).abs().max() + (a0 - a0k).abs().max())])\n";
    let v = python_json::<Vec<f64>>(script, "perturbed_lateral_speeds");
    assert!((v[0] / 0.1 - 1.0).abs() < 0.01, "pred sd {}", v[0]);
    assert!((v[1] / 0.3 - 1.0).abs() < 0.01, "ref sd {}", v[1]);
    assert!(v[2] < 1e-5, "next pred speed moved by {}", v[2]);
    assert!(v[3] == 0.0 && v[4] == 0.0, "other columns moved: {v:?}");
    assert!(
        v[5] == 0.0,
        "the batch itself was changed in place: {}",
        v[5]
    );
}

/// `--real-lateral-weight`: the squared errors of the weighted columns count by their weight
/// (rows [[1, 2], [3, 4]] of errors, weights [[1, 1], [0, 0.5]]: 1 + 4 and 0 + 8, by hand), the
/// KL term is untouched; `--real-share` parses a share per model.
#[test]
fn real_rows_weigh_their_lateral_errors_and_take_a_share_per_model() {
    let script = r#"
import json, torch
from scenecast_train.models import cvae_loss
from scenecast_train.train import real_shares, share_of
act, recon = torch.zeros(2, 2), torch.tensor([[1.0, 2.0], [3.0, 4.0]])
mu, logvar = torch.tensor([[1.0], [0.0]]), torch.zeros(2, 1)
loss, mse, kl = cvae_loss(recon, act, mu, logvar, torch.tensor([[1.0, 1.0], [0.0, 0.5]]))
s = real_shares("0.1,keep=0.05")
bad = []
for text in ["kep=0.1", "0.1,keep=1", "x"]:
    try:
        real_shares(text)
    except Exception as e:
        bad.append(type(e).__name__)
print(json.dumps([mse.tolist(), kl.tolist(), loss.tolist(),
                  [share_of(s, m) for m in ("yield", "keep")], share_of(real_shares("0.3"), "pass"), bad]))
"#;
    let v: serde_json::Value = python_json(script, "cvae_loss weights");
    assert_eq!(v[0], serde_json::json!([5.0, 8.0]));
    // KL of N(1, 1) against N(0, 1) is 1/2; of N(0, 1) nothing.
    assert_eq!(v[1], serde_json::json!([0.5, 0.0]));
    assert_eq!(v[2], serde_json::json!([5.5, 8.0]));
    assert_eq!(v[3], serde_json::json!([0.1, 0.05]));
    assert_eq!(v[4], serde_json::json!(0.3));
    assert_eq!(
        v[5],
        serde_json::to_value(["ArgumentTypeError"; 3]).unwrap()
    );
}

/// The decoders train for their whole epoch budget and keep the state of the best validation
/// loss (docs/motion-models.md, "Training length"); SIMP's early stopping still stops after
/// `--patience` epochs without progress. A one-weight model whose gradient is constant moves
/// every epoch, so the state kept tells which epoch it came from.
#[test]
fn decoders_train_their_whole_budget_and_keep_the_best_state() {
    let script = r#"
import argparse, contextlib, io, json, numpy as np, torch
from scenecast_train.train import fit
def run(early_stop):
    model = torch.nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        model.weight.fill_(1.0)
    vals, seen = iter([3.0, 1.0, 2.0, 2.5, 2.7, 2.9]), []
    def evaluate():
        seen.append(model.weight.item())
        return next(vals)
    args = argparse.Namespace(lr=0.1, batch=4, max_steps=0, patience=2)
    with contextlib.redirect_stdout(io.StringIO()):  # the per-epoch log
        history = fit("toy", lambda b: model.weight.sum(), evaluate, model.parameters, 4, args,
                      np.random.default_rng(0), 6, early_stop=early_stop)
    return [len(history), model.weight.item(), seen]
print(json.dumps([run(False), run(True)]))
"#;
    let v: Vec<(usize, f64, Vec<f64>)> = python_json(script, "fit's budget");
    let (budget, stopped) = (&v[0], &v[1]);
    assert_eq!(budget.0, 6, "every epoch of the budget runs");
    assert_eq!(
        stopped.0, 4,
        "two epochs without progress after the best stop it"
    );
    for (n, kept, seen) in [budget, stopped] {
        assert_eq!(
            *kept, seen[1],
            "the state of the best validation loss is kept ({n} epochs)"
        );
        assert!(
            seen.windows(2).all(|w| w[1] < w[0]),
            "the weight moved every epoch: {seen:?}"
        );
    }
}

/// Runs a Python snippet in training/ and parses the JSON it prints.
fn python_json<T: serde::de::DeserializeOwned>(script: &str, what: &str) -> T {
    let out = common::run_ok(
        Command::new("python3")
            .args(["-c", script])
            .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/training")),
        what,
    );
    serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap()
}
