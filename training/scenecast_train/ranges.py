"""Training ranges of the SIMP features, which the service flags inputs against.

    python3 -m scenecast_train.ranges --data data/prepared --models models

writes the ranges of the prepared training split into an existing model directory's manifest
(`train` records them itself); the data must be the one the models were trained on.
"""
import argparse
import json
import os

import numpy as np

from . import data


def feature_ranges(features, names):
    """Per feature, the smallest and largest training value (src/out_of_distribution.rs)."""
    return {"names": list(names), "min": [float(v) for v in features.min(axis=0)],
            "max": [float(v) for v in features.max(axis=0)]}


def main():
    ap = argparse.ArgumentParser(description="Record the SIMP training ranges in a model manifest.")
    ap.add_argument("--data", required=True, help="directory written by `scenecast prepare`")
    ap.add_argument("--models", required=True, help="model directory whose manifest gets the ranges")
    args = ap.parse_args()
    summary = data.summary(args.data)
    path = os.path.join(args.models, "manifest.json")
    with open(path) as f:
        manifest = json.load(f)
    trained_on = manifest.get("training", {}).get("data", {}).get("sha256")
    if trained_on != summary["data_sha256"]:
        raise SystemExit(f"{args.models} was trained on data {trained_on}, not {summary['data_sha256']}")
    manifest["training_ranges"] = feature_ranges(data.simp(args.data, "train")["features"],
                                                 summary["feature_names"])
    data.write_manifest(args.models, manifest)
    print(f"wrote training_ranges into {path}")


if __name__ == "__main__":
    main()
