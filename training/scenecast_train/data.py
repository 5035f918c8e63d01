"""Loading what `scenecast prepare` wrote (see crates/data/src/prepare.rs for the layout)."""
import json
import os

import numpy as np

MODELS = ["yield", "pass", "keep", "pass_notime"]
# Decoders on the paper's state (ablation rows of the evaluation), in `cvae_paper/`.
PAPER_MODELS = ["yield", "pass", "keep"]


def summary(root):
    with open(os.path.join(root, "summary.json")) as f:
        return json.load(f)


def simp(root, split):
    d = os.path.join(root, "simp", split)
    return {k: np.load(os.path.join(d, f"{k}.npy")) for k in ["features", "mask", "area", "y", "event"]}


def cvae(root, model, split, layout="lateral"):
    d = os.path.join(root, "cvae" if layout == "lateral" else "cvae_paper", model, split)
    return {k: np.load(os.path.join(d, f"{k}.npy")) for k in ["cond", "action", "event"]}


def by_event_split(event, fraction, seed):
    """Validation rows: whole events, chosen by a seeded permutation of event ids."""
    ids = np.unique(event)
    rng = np.random.default_rng(seed)
    val_ids = set(rng.permutation(ids)[: max(1, int(round(len(ids) * fraction)))].tolist()) if len(ids) > 1 else set()
    val = np.array([e in val_ids for e in event], dtype=bool)
    return ~val, val


def decoder_entries(manifest):
    """Every decoder a model manifest lists, as (key, model name, spec). The key is the model
    name for the served ones, `<model>_paper` for the paper-state ones and `<model>_given_t` for
    the given-T ones: the keys of the manifest's golden files and training records."""
    return ([(n, n, s) for n, s in manifest["decoders"].items()]
            + [(f"{n}_paper", n, s) for n, s in manifest.get("paper_decoders", {}).items()]
            + [(f"{n}_given_t", n, s) for n, s in manifest.get("given_t_decoders", {}).items()])


def write_manifest(model_dir, manifest):
    """Writes `model_dir/manifest.json` in the layout `scenecast calibrate --write` keeps (two
    spaces, a final newline), so that a retrained directory diffs cleanly against the bundled one."""
    with open(os.path.join(model_dir, "manifest.json"), "w") as f:
        f.write(json.dumps(manifest, indent=2, ensure_ascii=False) + "\n")
