"""Fine-tuning on your own (real) data: SIMP started from an exported model directory, the rows
chosen by folds of source files (docs/simp-calibration.md, "Fine-tuning").

    python3 -m scenecast_train.train --data ../data/prepared-real --init-from ../models --simp-only \
        --folds folds/us101.json --hold-out 0 --lr 1e-4 --max-epochs 3 --out /tmp/ft0
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from . import data
from .models import N_AREAS, RAW, Simp


def stem(path):
    return os.path.splitext(os.path.basename(path))[0]


def read_folds(folds_file, summary, hold_out):
    """The folds of `folds_file`, checked to list every source of `summary` and to have fold
    `hold_out`."""
    with open(folds_file) as f:
        folds = json.load(f)["folds"]
    if not 0 <= hold_out < len(folds):
        raise SystemExit(f"--hold-out {hold_out}: {folds_file} has folds 0..{len(folds) - 1}")
    sources = {stem(e["source"]) for e in summary["events"]}
    listed = {s for fold in folds for s in fold}
    if sources - listed:
        raise SystemExit(f"{folds_file} leaves out sources {sorted(sources - listed)}")
    return folds


def simp_sets(root, folds_file, hold_out):
    """SIMP's training and held-out rows. Without folds: the prepared train and test splits. With
    folds: every row (both splits) of the sources outside fold `hold_out` trains, fold
    `hold_out` is held out, so windows that share vehicles never sit on both sides."""
    tr, te = data.simp(root, "train"), data.simp(root, "test")
    if folds_file is None:
        return tr, te
    held = set(read_folds(folds_file, data.summary(root), hold_out)[hold_out])
    events = data.summary(root)["events"]
    both = {k: np.concatenate([tr[k], te[k]]) for k in tr}
    in_fold = np.array([stem(events[e]["source"]) in held for e in both["event"]], dtype=bool)
    return ({k: v[~in_fold] for k, v in both.items()}, {k: v[in_fold] for k, v in both.items()})


def simp_from_onnx(models, dropout):
    """SIMP's network and normalisation from `<models>/simp.onnx` (the graph `SimpExport` writes:
    the initialisers keep the module's parameter names; the output's scale and shift hold the
    target normalisation)."""
    graph = onnx.load(os.path.join(models, "simp.onnx")).graph
    init = {i.name: torch.as_tensor(numpy_helper.to_array(i).copy()) for i in graph.initializer}
    with open(os.path.join(models, "manifest.json")) as f:
        m = json.load(f)["simp"]["n_components"]
    state = {k.removeprefix("simp."): v for k, v in init.items() if k.startswith("simp.")}
    hidden, n_features = state["body.0.weight"].shape
    model = Simp(n_features, m, hidden=hidden, dropout=dropout)
    model.load_state_dict(state)
    scale, shift = init["scale"].numpy(), init["shift"].numpy()
    base = N_AREAS  # first component of the first area: [logit, y_s, y_t, log sigma_s, log sigma_t, rho]
    y_std = np.array([scale[base + 1], scale[base + 2]], dtype=np.float32)
    y_mean = np.array([shift[base + 1], shift[base + 2]], dtype=np.float32)
    assert np.allclose(np.exp(shift[base + 3:base + 5]), y_std, rtol=1e-5), "simp.onnx is not SimpExport's layout"
    assert scale.shape[0] == N_AREAS + N_AREAS * m * RAW
    return model, (init["x_mean"].numpy(), init["x_std"].numpy(), y_mean, y_std)


def copy_decoders(src, out):
    """The decoders of `src` into `out` unchanged: ONNX files, golden files, manifest entries."""
    with open(os.path.join(src, "manifest.json")) as f:
        manifest = json.load(f)
    golden, training = {}, {}
    for key, _, spec in data.decoder_entries(manifest):
        shutil.copyfile(os.path.join(src, spec["file"]), os.path.join(out, spec["file"]))
        with open(os.path.join(src, manifest["golden"][key])) as f:
            golden[key] = json.load(f)
        training[key] = dict(manifest["training"]["models"].get(key, {}), copied_from=os.path.abspath(src))
    return (manifest["decoders"], manifest.get("paper_decoders", {}), manifest.get("given_t_decoders", {}),
            {"golden": golden, "training": training})


def copy_simp(src, out):
    """SIMP of `src` into `out` unchanged, with what belongs to it: its golden file, training
    record, training ranges and post-hoc calibration (fitted to this very network)."""
    with open(os.path.join(src, "manifest.json")) as f:
        manifest = json.load(f)
    shutil.copyfile(os.path.join(src, manifest["simp"]["file"]), os.path.join(out, manifest["simp"]["file"]))
    with open(os.path.join(src, manifest["golden"]["simp"])) as f:
        golden = json.load(f)
    training = dict(manifest["training"]["models"]["simp"], copied_from=src,
                    copied_from_model_version=manifest["model_version"])
    return {"golden": golden, "training": training, "ranges": manifest.get("training_ranges"),
            "calibration": manifest.get("simp_calibration")}


def merged_ranges(models, ranges):
    """The starting model's training ranges widened by the fine-tuning rows' (it has seen both)."""
    with open(os.path.join(models, "manifest.json")) as f:
        old = json.load(f).get("training_ranges")
    if not old or old["names"] != ranges["names"]:
        return ranges
    return {"names": ranges["names"], "min": [min(a, b) for a, b in zip(old["min"], ranges["min"])],
            "max": [max(a, b) for a, b in zip(old["max"], ranges["max"])]}


def main():
    """Fine-tunes once per fold (trained on the others) and pools the held-out SIMP scores."""
    ap = argparse.ArgumentParser(description="k-fold fine-tuning of SIMP on prepared real data.")
    ap.add_argument("--data", required=True, help="directory written by `scenecast prepare` from real data")
    ap.add_argument("--init-from", required=True, help="model directory to start from (e.g. ../models)")
    ap.add_argument("--folds", required=True)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--max-epochs", type=int, default=3)
    ap.add_argument("--out", help="write the per-fold and pooled scores as JSON here")
    args = ap.parse_args()
    with open(args.folds) as f:
        k = len(json.load(f)["folds"])
    per_fold = []
    with tempfile.TemporaryDirectory() as work:
        for fold in range(k):
            out = os.path.join(work, f"fold{fold}")
            subprocess.run([sys.executable, "-W", "ignore::DeprecationWarning", "-m", "scenecast_train.train",
                            "--data", args.data, "--init-from", args.init_from, "--simp-only", "--folds", args.folds, "--hold-out", str(fold),
                            "--lr", str(args.lr), "--max-epochs", str(args.max_epochs), "--patience", "100",
                            "--out", out], check=True, stdout=subprocess.DEVNULL)
            with open(os.path.join(out, "manifest.json")) as f:
                per_fold.append(json.load(f)["training"]["models"]["simp"]["held_out"]["test"])
            print(f"fold {fold}: " + json.dumps({n: round(v, 4) if isinstance(v, float) else v
                                                 for n, v in per_fold[-1].items()}), flush=True)
    rows = sum(f["rows"] for f in per_fold)
    keys = ["area_accuracy", "brier", "always_keep_accuracy"]
    pooled = {n: sum(f[n] * f["rows"] for f in per_fold) / rows for n in keys}
    print("pooled held-out: " + json.dumps({n: round(v, 4) for n, v in pooled.items()}))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"lr": args.lr, "epochs": args.max_epochs, "folds": per_fold, "pooled": pooled}, f, indent=1)


if __name__ == "__main__":
    main()
