"""Held-out numbers of an exported model directory on any prepared dataset (e.g. the real
US-101 windows), running the ONNX files themselves with onnx's reference evaluator.

    python3 -m scenecast_train.evaluate --models ../models --data ../data/prepared-real --split all
"""
import argparse
import json
import os

import numpy as np
import torch
from onnx.reference import ReferenceEvaluator

from . import data
from .train import ACTION_COLUMNS, LATENT, simp_metrics


def concat(root, kind, name=None, layout="lateral"):
    parts = [data.simp(root, s) if kind == "simp" else data.cvae(root, name, s, layout) for s in ("train", "test")]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--models", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", choices=["test", "all"], default="test", help="all: train and test rows (evaluation-only data)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    with open(os.path.join(args.models, "manifest.json")) as f:
        manifest = json.load(f)
    load = (lambda kind, name=None, layout="lateral": concat(args.data, kind, name, layout)) if args.split == "all" else (
        lambda kind, name=None, layout="lateral": data.simp(args.data, "test") if kind == "simp" else data.cvae(args.data, name, "test", layout))
    out = {}
    simp = ReferenceEvaluator(os.path.join(args.models, manifest["simp"]["file"]))
    d = load("simp")
    run = lambda x: torch.as_tensor(simp.run(None, {"features": x.numpy()})[0])
    out["simp"] = simp_metrics(run, d, manifest["simp"]["n_components"])
    for key, name, spec in data.decoder_entries(manifest):
        d = load("cvae", name, spec["layout"])
        if not len(d["action"]):
            out[key] = {"rows": 0}
            continue
        dec = ReferenceEvaluator(os.path.join(args.models, spec["file"]))
        z = np.random.default_rng(args.seed).standard_normal((len(d["cond"]), LATENT)).astype(np.float32)
        pred = dec.run(None, {spec["input"]: np.concatenate([d["cond"].astype(np.float32), z], axis=1)})[0]
        out[key] = {
            "rows": int(len(pred)),
            "prior_sample_rmse": np.sqrt(((pred - d["action"]) ** 2).mean(0)).tolist(),
            "action_std": d["action"].std(0).tolist(),
            "columns": ACTION_COLUMNS[spec["layout"]],
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
