"""Train SIMP and the CVAE motion models from a prepared dataset, export ONNX to a model dir.

    python3 -m scenecast_train.train --data data/prepared --out models

(run from `training/`, or with `training/` on PYTHONPATH). Seeds are fixed; every epoch logs
train and validation loss; training stops early when validation stops improving.
"""
import argparse
import datetime
import hashlib
import json
import math
import os
import sys
import time

import numpy as np
import torch
from tqdm import tqdm

from . import data, finetune
from .ranges import feature_ranges
from .models import KEEP, N_AREAS, RAW, Cvae, DecoderExport, Simp, SimpExport, cvae_loss, simp_loss

LATENT = 3
# The sampler's step, the longest evaluated horizon and its default max_ttlc (crates/core/src/sampler.rs).
DT_S, HORIZON_S, MAX_TTLC_S = 0.1, 4.0, 10.0
# The models that also get a decoder for a given T (a what-if's override).
GIVEN_T_MODELS = ["yield", "pass"]
# The options that train decoders on rows perturbed off their truth; the given-T decoders get
# every one of them at 0.
NOISE_OPTIONS = ("ttlc_noise", "vx_noise", "vx_noise_ref")
# What the four action columns are in each state layout (crates/core/src/features.rs, docs/motion-models.md):
# the lateral layout mirrors lateral quantities into the direction of the move.
ACTION_COLUMNS = {
    "lateral": ["dvx_pred (mirrored)", "dv_pred", "dvx_ref (mirrored)", "dv_ref"],
    "paper": ["dx_pred", "dv_pred", "dx_ref", "dv_ref"],
}


def log(msg):
    print(msg, flush=True)


# No input is normalised by a spread the training data does not have (a feature that is
# constant in the simulation would become a huge input elsewhere): every standard deviation is
# at least STD_FLOOR_ABS + STD_FLOOR_REL * |mean|, recorded in the manifest and checked by
# tests/models.rs.
STD_FLOOR_ABS = 0.01
STD_FLOOR_REL = 0.05


def std_floor(mean):
    return STD_FLOOR_ABS + STD_FLOOR_REL * np.abs(mean)


def stats(x):
    mean = x.mean(axis=0) if len(x) else np.zeros(x.shape[1])
    std = x.std(axis=0) if len(x) else np.ones(x.shape[1])
    return mean.astype(np.float32), np.maximum(std, std_floor(mean)).astype(np.float32)


def norm_record(names, mean, std):
    """What the manifest says about one input normalisation."""
    return {"names": list(names), "mean": [float(v) for v in mean], "std": [float(v) for v in std],
            "floor": {"abs": STD_FLOOR_ABS, "rel": STD_FLOOR_REL}}


def batches(n, size, rng):
    idx = rng.permutation(n)
    for i in range(0, n, size):
        yield idx[i:i + size]


def fit(name, step_fn, eval_fn, params, n_train, args, rng, max_epochs, weight_decay=0.0, batch_fn=None,
        early_stop=True):
    """Adam, keeping the state of the best validation loss; with `early_stop`, stops after
    `args.patience` epochs without a better one. Returns the history.
    `batch_fn(rng)` yields the batches of an epoch (default: a permutation of the fit rows)."""
    opt = torch.optim.AdamW(params(), lr=args.lr, weight_decay=weight_decay)
    best, best_state, bad, history = math.inf, None, 0, []
    steps = 0
    for epoch in range(1, max_epochs + 1):
        t0 = time.time()
        total, count = 0.0, 0
        epoch_batches = batch_fn(rng) if batch_fn else batches(n_train, args.batch, rng)
        # A bar over the epoch's batches on a terminal; the per-epoch line below is the log.
        for b in tqdm(epoch_batches, desc=f"[{name}] epoch {epoch}", unit="batch", leave=False,
                      total=None if batch_fn else math.ceil(n_train / args.batch),
                      disable=not sys.stderr.isatty()):
            opt.zero_grad()
            loss = step_fn(b)
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
            count += len(b)
            steps += 1
            if args.max_steps and steps >= args.max_steps:
                break
        val = eval_fn()
        history.append({"epoch": epoch, "train": total / max(count, 1), "val": val})
        log(f"[{name}] epoch {epoch:3d}  train {total / max(count, 1):8.4f}  val {val:8.4f}  ({time.time() - t0:.1f} s)")
        if val < best - 1e-4:
            best, bad = val, 0
            best_state = {k: v.detach().clone() for k, v in params.__self__.state_dict().items()}
        else:
            bad += 1
            if early_stop and bad >= args.patience:
                log(f"[{name}] early stop at epoch {epoch} (best val {best:.4f})")
                break
        if args.max_steps and steps >= args.max_steps:
            break
    if best_state is not None:
        params.__self__.load_state_dict(best_state)
    return history


def step_and_evaluate(model, loss_of, fi, vi):
    """The training step on a batch of fit rows and the validation loss, from a per-row loss."""

    def step(b):
        model.train()
        return loss_of(fi[b]).mean()

    def evaluate():
        if len(vi) == 0:
            return 0.0
        model.eval()
        with torch.no_grad():
            return float(loss_of(vi).mean())

    return step, evaluate


def t(x, dtype=torch.float32):
    return torch.as_tensor(x, dtype=dtype)


def perturbed_ttlc(t_remaining, scale, gen):
    """T_j as a served roll-out sees it: the true time left plus an error of standard
    deviation `scale` x (the time left + the time since the roll-out began, uniform over
    the longest horizon), since a roll-out keeps the error of the T drawn at its start;
    held in [dt, max_ttlc] as the sampler holds it."""
    since = torch.rand(t_remaining.shape, generator=gen) * HORIZON_S
    err = scale * (t_remaining + since) * torch.randn(t_remaining.shape, generator=gen)
    return (t_remaining + err).clamp(DT_S, MAX_TTLC_S)


def perturbed_lateral_speeds(cond, act, cols, c_std, a_std, gen):
    """Copies of a batch's normalised condition and action with lateral speeds off their truth,
    as a tracker's error or a roll-out's drift leaves them: for each (condition column, action
    column or None, SD) the column gets an error of that SD (m/s), and the action column, if
    any, the opposite error, so that speed + action is still the next true speed."""
    cond, act = cond.clone(), act.clone()
    for ci, ai, sd in cols:
        e = sd * torch.randn(len(cond), generator=gen)
        cond[:, ci] += e / float(c_std[ci])
        if ai is not None:
            act[:, ai] -= e / float(a_std[ai])
    return cond, act


def weights_digest(model_dir, manifest):
    """SHA-256 over the network files `manifest` lists (names and bytes, in name order): part of
    the model version, so that two trainings of one day on the same data differ where they serve
    differently."""
    h = hashlib.sha256()
    for name in sorted([manifest["simp"]["file"]] + [s["file"] for _, _, s in data.decoder_entries(manifest)]):
        h.update(name.encode() + b"\0")
        with open(os.path.join(model_dir, name), "rb") as f:
            h.update(f.read())
    return h.hexdigest()


def area_weights(counts, keep_share=None):
    """Loss weight of a row of each area, from the fit rows' counts per area, scaled to mean 1
    over those rows: the inverse frequency (every area the same total weight), or with
    `keep_share` the road's balance, keep rows weighted to that share of the total and the
    lane-change areas in their own proportions."""
    counts = np.asarray(counts, dtype=np.float64)
    if keep_share is None:
        w = np.where(counts > 0, 1.0 / np.maximum(counts, 1.0), 0.0)
    else:
        w = np.full(N_AREAS, (1.0 - keep_share) / max(counts[:KEEP].sum(), 1.0))
        w[KEEP] = keep_share / max(counts[KEEP], 1.0)
    return w * counts.sum() / max((w * counts).sum(), 1e-12)


def train_simp(root, args):
    """SIMP trained and exported; returns the export, its training record, the held-out rows and
    the training rows' features (their ranges go into the manifest)."""
    # SIMP's own stream (the decoders seed theirs in `own_streams`).
    rng = np.random.default_rng(args.seed)
    tr, te = finetune.simp_sets(root, args.folds, args.hold_out)
    fit_rows, val_rows = data.by_event_split(tr["event"], 0.1, args.seed)
    if args.init_from:
        # Fine-tuning keeps the starting model's normalisation: its weights expect inputs on that scale.
        model, (x_mean, x_std, y_mean, y_std) = finetune.simp_from_onnx(args.init_from, args.simp_dropout)
        log(f"[simp] initialised from {args.init_from}/simp.onnx")
    else:
        x_mean, x_std = stats(tr["features"][fit_rows])
        y_mean, y_std = stats(tr["y"][fit_rows])
    norm = lambda d: (t((d["features"] - x_mean) / x_std), t(d["mask"]), t(d["area"], torch.long), t((d["y"] - y_mean) / y_std))
    X, Mk, A, Y = norm(tr)
    if not args.init_from:
        model = Simp(X.shape[1], args.components, dropout=args.simp_dropout)
    fi, vi = np.flatnonzero(fit_rows), np.flatnonzero(val_rows)
    # W1, W2: put the two terms on the same order of magnitude at initialisation (paper).
    with torch.no_grad():
        probe = fi[: min(len(fi), 4096)]
        _, nll0, ce0 = simp_loss(model(X[probe]), Mk[probe], A[probe], Y[probe], args.components, 1.0, 1.0)
    w1 = 1.0
    w2 = float(max(abs(nll0.mean()), 0.1) / max(ce0.mean(), 1e-3))
    log(f"[simp] {len(fi)} fit rows, {len(vi)} validation rows; W1 = {w1}, W2 = {w2:.3f}")

    # Area balance (measured in docs/simp-calibration.md): `weights` scales each row's loss by
    # the inverse frequency of its area among the fit rows (mean 1), or with --keep-share by the
    # road's balance; `sampling` draws every batch with probabilities in that proportion
    # instead; validation stays unweighted.
    counts = np.bincount(tr["area"][fi], minlength=N_AREAS).astype(np.float64)
    row_w = area_weights(counts, args.keep_share)[tr["area"]]
    W = t(row_w)
    weighted = args.area_balance == "weights"

    def loss_of(rows):
        loss = simp_loss(model(X[rows]), Mk[rows], A[rows], Y[rows], args.components, w1, w2)[0]
        return loss * W[rows] if weighted and model.training else loss

    batch_fn = None
    if args.area_balance == "sampling":
        p = row_w[fi] / row_w[fi].sum()

        def batch_fn(rng_):
            for _ in range(max(1, len(fi) // args.batch)):
                yield rng_.choice(len(fi), size=args.batch, replace=True, p=p)

    step, evaluate = step_and_evaluate(model, loss_of, fi, vi)
    history = fit("simp", step, evaluate, model.parameters, len(fi), args, rng, args.max_epochs,
                  weight_decay=args.simp_weight_decay, batch_fn=batch_fn)
    model.eval()
    export = SimpExport(model, x_mean, x_std, y_mean, y_std).eval()
    metrics = {name: simp_metrics(export, d, args.components) for name, d in [("test", te)] if len(d["area"])}
    info = {"history": history, "w1": w1, "w2": w2, "area_balance": args.area_balance, "held_out": metrics,
            "initialised_from": args.init_from and os.path.abspath(args.init_from),
            "normalisation": norm_record(data.summary(root)["feature_names"], x_mean, x_std)}
    return export, info, te, tr["features"]


def simp_metrics(export, d, m):
    """Area accuracy, NLL of (y_s, y_t) under the true area's GMM (raw units), TTLC mean error."""
    with torch.no_grad():
        out = export(t(d["features"]))
    mask, area, y = t(d["mask"]), t(d["area"], torch.long), t(d["y"])
    logits = out[:, :N_AREAS].masked_fill(mask < 0.5, -1e9)
    acc = float((logits.argmax(1) == area).float().mean())
    _, nll, ce = simp_loss(out, mask, area, y, m, 1.0, 1.0)
    g = out[:, N_AREAS:].view(-1, N_AREAS, m, RAW)[torch.arange(len(area)), area]
    alpha = torch.softmax(g[..., 0], -1)
    ttlc = (alpha * g[..., 2]).sum(-1)
    lc = area != KEEP
    err = (ttlc - y[:, 1]).abs()
    p = torch.softmax(logits, 1)
    brier = float(((p - torch.nn.functional.one_hot(area, N_AREAS)) ** 2).sum(1).mean())
    return {
        "rows": len(area),
        "area_accuracy": acc,
        "brier": brier,
        "always_keep_accuracy": float((area == KEEP).float().mean()),
        "nll": float(nll.mean()),
        "cross_entropy": float(ce.mean()),
        "ttlc_mae_s": float(err[lc].mean()) if lc.any() else None,
        "ttlc_rmse_s": float(err[lc].pow(2).mean().sqrt()) if lc.any() else None,
    }


def real_rows(args, name, layout):
    """The decoder rows of `--real-data` that train (both splits; with --hold-out, not those of
    that fold's windows), or None without --real-data."""
    if not args.real_data:
        return None
    root = args.real_data
    both = [data.cvae(root, name, split, layout) for split in ("train", "test")]
    rows = {k: np.concatenate([b[k] for b in both]) for k in both[0]}
    if args.hold_out is not None:
        summary = data.summary(root)
        held = set(finetune.read_folds(args.folds, summary, args.hold_out)[args.hold_out])
        events = summary["events"]
        keep = np.array([finetune.stem(events[e]["source"]) not in held for e in rows["event"]], dtype=bool)
        rows = {k: v[keep] for k, v in rows.items()}
    return rows


def real_record(args):
    """What the manifest says of the real rows the decoders saw: the data, and the windows left out."""
    real = data.summary(args.real_data)
    held = [] if args.hold_out is None else finetune.read_folds(args.folds, real, args.hold_out)[args.hold_out]
    return {"sha256": real["data_sha256"], "sources": real["sources"], "share": args.real_share,
            "lateral_weight": args.real_lateral_weight,
            "folds": args.folds and os.path.abspath(args.folds), "held_out_fold": args.hold_out,
            "held_out_sources": held}


REAL_SHARE = 0.2  # --real-share's default, for the models it does not name


def real_shares(text):
    """`--real-share`: "S" for every decoder, or "S,keep=S2,..." with a share per model."""
    shares = {}
    for part in text.split(","):
        name, _, value = part.rpartition("=")
        if name and name not in data.MODELS:
            raise argparse.ArgumentTypeError(f"unknown model {name!r} (one of {', '.join(data.MODELS)})")
        try:
            shares[name or "default"] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{value!r} is not a number")
    if not all(0 <= v < 1 for v in shares.values()):
        raise argparse.ArgumentTypeError("every share needs a value in [0, 1)")
    return {"default": REAL_SHARE, **shares}


def share_of(shares, name):
    """The real share of model `name` under `--real-share`."""
    return shares.get(name, shares["default"])


def with_real_rows(tr, fi, real, share):
    """`tr` with the real rows appended, and the fit indices with the real ones repeated so
    that they make about `share` of them (validation stays on the simulated rows, so the
    epoch kept is chosen on like for like)."""
    if real is None or not len(real["action"]):
        return tr, fi
    n = len(tr["action"])
    joined = {k: np.concatenate([tr[k], real[k] + (tr["event"].max() + 1 if k == "event" else 0)]) for k in tr}
    repeats = max(1, int(round(share / max(1.0 - share, 1e-9) * len(fi) / len(real["action"]))))
    return joined, np.concatenate([fi, np.tile(np.arange(n, n + len(real["action"])), repeats)])


def own_streams(seed, *key):
    """Seeds torch's global generator and returns a numpy generator for one model alone, from
    the seed and the model's key: each decoder is then a function of its own rows and options,
    so that changing one model (its --real-share, say) leaves every other one byte-identical
    instead of moving them all by a reshuffle of a shared stream."""
    digest = int.from_bytes(hashlib.sha256(repr((seed,) + key).encode()).digest()[:8], "little")
    torch.manual_seed(digest)
    return np.random.default_rng(digest)


def train_cvae(root, name, layout, args):
    rng = own_streams(args.seed, name, layout, args.hold_out)
    tr, te = data.cvae(root, name, "train", layout), data.cvae(root, name, "test", layout)
    fit_rows, val_rows = data.by_event_split(tr["event"], 0.1, args.seed)
    # Normalised by the simulated fit rows alone: real rows, when they join, are a repeated few.
    c_mean, c_std = stats(tr["cond"][fit_rows])
    a_mean, a_std = stats(tr["action"][fit_rows])
    fi, vi = np.flatnonzero(fit_rows), np.flatnonzero(val_rows)
    # A share of 0 means no real rows at all (rather than each of them once).
    share = share_of(args.real_share, name)
    real = real_rows(args, name, layout) if share > 0 else None
    tr, fi = with_real_rows(tr, fi, real, share)
    C, Act = t((tr["cond"] - c_mean) / c_std), t((tr["action"] - a_mean) / a_std)
    model = Cvae(C.shape[1], latent=LATENT)
    n_real = 0 if real is None else len(real["action"])
    # Real rows may teach the speeds only (--real-lateral-weight 0): their lateral actions cost
    # the simulated lateral cells and bought none on the real windows, while their speeds are
    # what the simulation lacks (docs/motion-models.md, measured).
    weight = None
    if n_real and args.real_lateral_weight != 1.0:
        weight = torch.ones(len(tr["action"]), Act.shape[1])
        lateral = [i for i, c in enumerate(ACTION_COLUMNS[layout]) if c.startswith("dvx")]
        weight[len(tr["action"]) - n_real:, lateral] = args.real_lateral_weight
    log(f"[{name}, {layout} state] {len(fi)} fit rows ({n_real} real, repeated), {len(vi)} validation rows")
    names = data.summary(root)["condition_names" if layout == "lateral" else "paper_condition_names"][name]
    # Served, T_j counts down from a T drawn from SIMP, not from the truth: with --ttlc-noise
    # the lateral decoders learn from the T they will be given (docs/motion-models.md).
    noisy = args.ttlc_noise > 0 and layout == "lateral" and names[-1] == "t_remaining"
    gen = torch.Generator().manual_seed(args.seed)
    if noisy:
        t_raw = t(tr["cond"][:, -1])

        def noisy_t(rows):
            """A fresh draw of T_j for `rows`, normalised like the rest of the condition."""
            return (perturbed_ttlc(t_raw[rows], args.ttlc_noise, gen) - float(c_mean[-1])) / float(c_std[-1])

        # Validation sees one fixed draw, so that the epochs compare like with like.
        C_val = C.clone()
        C_val[:, -1] = noisy_t(slice(None))

    # (condition column, action column or None, SD) of the lateral speeds trained off their
    # truth. The predicted vehicle's action takes its speed back to the next true one; the
    # reference's error is a nuisance the decoder learns not to lean on, since a taught
    # correction made the simulated references, which hold their lane, wander (docs/motion-models.md).
    vx_cols = []
    if layout == "lateral":
        vx_cols = [(names.index("vx_pred"), 0, args.vx_noise), (names.index("vx_ref"), None, args.vx_noise_ref)]
        vx_cols = [c for c in vx_cols if c[2] > 0]

    def loss_of(rows):
        cond, act = C[rows], Act[rows]
        if noisy:
            if model.training:
                cond = cond.clone()
                cond[:, -1] = noisy_t(rows)
            else:
                cond = C_val[rows]
        if vx_cols and model.training:
            cond, act = perturbed_lateral_speeds(cond, act, vx_cols, c_std, a_std, gen)
        recon, mu, logvar = model(cond, act)
        return cvae_loss(recon, act, mu, logvar, None if weight is None else weight[rows])[0]

    step, evaluate = step_and_evaluate(model, loss_of, fi, vi)
    # A fixed budget, not early stopping: the per-step loss keeps falling after the roll-outs'
    # lateral error has started to grow (docs/motion-models.md, "Training length").
    history = fit(f"{name}/{layout}", step, evaluate, model.parameters, len(fi), args, rng, args.cvae_epochs,
                  early_stop=False)
    model.eval()
    export = DecoderExport(model, c_mean, c_std, a_mean, a_std).eval()
    metrics = {}
    if len(te["action"]):
        with torch.no_grad():
            Ct, At = t((te["cond"] - c_mean) / c_std), t((te["action"] - a_mean) / a_std)
            recon, _, _ = model(Ct, At)
            raw = recon * t(a_std) + t(a_mean)
            z = torch.randn(len(Ct), LATENT, generator=torch.Generator().manual_seed(args.seed))
            prior = export(torch.cat([t(te["cond"]), z], dim=1))
        truth = t(te["action"])
        metrics = {
            "rows": len(truth),
            "reconstruction_rmse": ((raw - truth) ** 2).mean(0).sqrt().tolist(),
            "prior_sample_rmse": ((prior - truth) ** 2).mean(0).sqrt().tolist(),
            "action_std": truth.std(0).tolist(),
            "columns": ACTION_COLUMNS[layout],
        }
    return export, {"history": history, "held_out": metrics, "real_rows": n_real,
                    "real_share": share if n_real else 0.0,
                    "normalisation": norm_record(names, c_mean, c_std)}, te


def train_decoders(sets, args, summary, prefix):
    """Trains and exports the decoders of `sets` ((kind, model name) pairs) into
    `args.out/prefix`; returns their manifest specs by kind, golden pairs and training records
    (keyed as the manifest's `golden` and `training.models` are). The paper-state decoders
    never see real rows: their rows of the evaluation are the paper's state and data."""
    exact = argparse.Namespace(**{**vars(args), **dict.fromkeys(NOISE_OPTIONS, 0.0)})
    sim_only = argparse.Namespace(**{**vars(args), "real_data": None})
    out = {"specs": {"lateral": {}, "paper": {}, "given_t": {}}, "golden": {}, "training": {}}
    for kind, name in sets:
        layout = "paper" if kind == "paper" else "lateral"
        opts = {"given_t": exact, "paper": sim_only}.get(kind, args)
        dec, info, te = train_cvae(args.data, name, layout, opts)
        names = summary["condition_names" if layout == "lateral" else "paper_condition_names"][name]
        key = name if kind == "lateral" else f"{name}_{kind}"
        file = os.path.join(prefix, f"{key}_decoder.onnx") if prefix else f"{key}_decoder.onnx"
        # One input row per sample: the condition, then z.
        export_onnx(dec, (torch.zeros(2, len(names) + LATENT),), os.path.join(args.out, file), ["cond_z"], "action")
        cond = te["cond"][:8] if len(te["cond"]) >= 8 else data.cvae(args.data, name, "train", layout)["cond"][:8]
        z = torch.randn(len(cond), LATENT, generator=torch.Generator().manual_seed(args.seed))
        out["golden"][key] = golden(dec, (torch.cat([t(cond), z], dim=1),), ["cond_z"], "action")
        out["specs"][kind][name] = {"file": file, "input": "cond_z", "output": "action", "layout": layout,
                                    "condition_names": names, "latent_dim": LATENT}
        out["training"][key] = info
    return out


def train_decoder_folds(sets, args, summary):
    """With --real-data and --folds (no --hold-out): besides the served decoders (every fold's
    real rows), one set per fold trained without that fold's windows, in `folds/<k>/`, so that
    `scenecast eval` can roll out every real window with decoders that never saw it. Returns
    the manifest's `decoder_folds`."""
    real = data.summary(args.real_data)
    folds = finetune.read_folds(args.folds, real, 0)
    out = []
    for k, sources in enumerate(folds):
        log(f"[decoder folds] fold {k} of {len(folds)}: trained without {len(sources)} windows")
        os.makedirs(os.path.join(args.out, "folds", str(k)), exist_ok=True)
        held = argparse.Namespace(**{**vars(args), "hold_out": k})
        trained = train_decoders([s for s in sets if s[0] != "paper"], held, summary, f"folds/{k}")
        out.append({"sources": sources, "decoders": trained["specs"]["lateral"],
                    "given_t_decoders": trained["specs"]["given_t"],
                    "models": {key: {"real_rows": v["real_rows"], "held_out": v["held_out"]}
                               for key, v in trained["training"].items()}})
    return {"fitted_on": f"{os.path.basename(os.path.normpath(args.real_data))} ({len(real['sources'])} sources), "
                         f"folds {os.path.basename(args.folds)}, real rows {share_text(args.real_share)} of each decoder's fit rows"
                         + ("" if args.real_lateral_weight == 1 else f", their lateral actions weighted {args.real_lateral_weight:g}"),
            "data_sha256": real["data_sha256"], "folds": out}


def share_text(shares):
    """`--real-share` as the manifest's note says it: "20%", or "20% (keep 5%)"."""
    rest = [f"{k} {v:.0%}" for k, v in shares.items() if k != "default"]
    return f"{shares['default']:.0%}" + (f" ({', '.join(rest)})" if rest else "")


def export_onnx(module, args_, path, inputs, output):
    axes = {n: {0: "N"} for n in inputs + [output]}
    torch.onnx.export(module, args_, path, input_names=inputs, output_names=[output], dynamic_axes=axes,
                      opset_version=17, dynamo=False)


def golden(module, args_, names, output):
    with torch.no_grad():
        out = module(*args_)
    return {"inputs": {n: a.tolist() for n, a in zip(names, args_)}, "output": out.tolist()}


def main():
    ap = argparse.ArgumentParser(description="Train SIMP and the CVAE motion models; export ONNX.")
    ap.add_argument("--data", required=True, help="directory written by `scenecast prepare`")
    ap.add_argument("--out", required=True, help="model directory to write (manifest.json + ONNX)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--components", type=int, default=3)
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--max-epochs", type=int, default=15, help="SIMP epochs at most")
    ap.add_argument("--cvae-epochs", type=int, default=12,
                    help="epochs per CVAE, run in full (no early stopping; the state of the best validation loss is kept): "
                         "chosen by the roll-outs on the training split (docs/motion-models.md)")
    ap.add_argument("--patience", type=int, default=3, help="SIMP: epochs without a better validation loss before stopping")
    ap.add_argument("--simp-dropout", type=float, default=0.1)
    ap.add_argument("--simp-weight-decay", type=float, default=0.0)
    ap.add_argument("--area-balance", choices=["none", "weights", "sampling"], default="none",
                    help="SIMP: weight rows, or sample batches, by the inverse frequency of their area")
    ap.add_argument("--keep-share", type=float, metavar="S",
                    help="with --area-balance weights|sampling: keep rows get share S of the weight (the road's "
                         "balance, e.g. 0.92 on the real US-101 windows) instead of a uniform balance")
    ap.add_argument("--ttlc-noise", type=float, default=0.3, metavar="S",
                    help="yield and pass decoders (lateral state): train on T_j with an error of S x the time "
                         "to the crossing, as a T drawn from SIMP has (0.3: SIMP's spread of about 1.2 s "
                         "4 s before a crossing); 0 trains on the true T")
    ap.add_argument("--vx-noise", type=float, default=0.1, metavar="SIGMA",
                    help="lateral-state decoders: train with the predicted vehicle's lateral speed in the condition "
                         "off by an error of SD SIGMA (m/s) and the action that takes it back to the next true speed "
                         "(docs/motion-models.md); 0 trains on clean rows")
    ap.add_argument("--vx-noise-ref", type=float, default=0.2, metavar="SIGMA",
                    help="the reference vehicle's lateral speed off by an error of SD SIGMA (m/s) with its action "
                         "unchanged, a nuisance the decoders learn not to lean on; 0 trains on clean rows")
    ap.add_argument("--max-steps", type=int, default=0, help="stop each model after this many steps (tests)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--paper-state", action=argparse.BooleanOptionalAction, default=True,
                    help="also train the yield, pass and keep decoders on the paper's state (the evaluation's ablation rows)")
    ap.add_argument("--init-from", metavar="DIR",
                    help="fine-tune: start SIMP from DIR's simp.onnx (weights and normalisation), e.g. the bundled models")
    ap.add_argument("--simp-only", action="store_true",
                    help="train SIMP only; the decoders are copied from --init-from unchanged")
    ap.add_argument("--decoders-only", action="store_true",
                    help="train the decoders only; SIMP and its calibration are copied from --init-from unchanged")
    ap.add_argument("--real-data", metavar="DIR",
                    help="with --decoders-only: prepared real data whose decoder rows join the training rows; "
                         "with --folds, also one decoder set per fold trained without it (folds/<k>/), or with "
                         "--hold-out K only the set without fold K")
    ap.add_argument("--real-share", type=real_shares, default={"default": REAL_SHARE}, metavar="S[,MODEL=S]",
                    help="with --real-data: the real rows are repeated to about this share of each decoder's fit "
                         "rows (0: none); MODEL=S sets one model's share (yield, pass, keep, pass_notime; the "
                         "given-T decoders follow their model). Each decoder draws from its own random "
                         "stream, so one model's share leaves the others byte-identical")
    ap.add_argument("--real-lateral-weight", type=float, default=0.0, metavar="W",
                    help="with --real-data: the weight of the real rows' lateral action errors (0, the default: the "
                         "real rows teach speeds only, the lateral motion comes from the simulation; 1: as much as "
                         "the speeds; docs/motion-models.md)")
    ap.add_argument("--folds", metavar="FILE", help="k-fold: {\"folds\": [[source stem, ...], ...]} (training/folds/)")
    ap.add_argument("--hold-out", type=int, metavar="K",
                    help="with --folds: train on every row (both splits) of the other folds, score on fold K")
    args = ap.parse_args()
    if args.keep_share is not None and (args.area_balance == "none" or not 0.0 < args.keep_share < 1.0):
        ap.error("--keep-share S needs --area-balance weights|sampling and 0 < S < 1")
    if args.simp_only and not args.init_from:
        ap.error("--simp-only needs --init-from (the decoders come from there)")
    for k in NOISE_OPTIONS:
        if getattr(args, k) < 0 or not math.isfinite(getattr(args, k)):
            ap.error(f"--{k.replace('_', '-')} needs a finite value >= 0")
    if args.decoders_only and (not args.init_from or args.simp_only):
        ap.error("--decoders-only needs --init-from (SIMP comes from there) and excludes --simp-only")
    if args.init_from and os.path.exists(args.out) and os.path.samefile(args.init_from, args.out):
        ap.error("--out must differ from --init-from (files are copied from there)")
    if args.hold_out is not None and args.folds is None:
        ap.error("--hold-out needs --folds")
    if args.folds is not None and args.hold_out is None and not args.real_data:
        ap.error("--folds needs --hold-out (or --real-data, for decoder sets per fold)")
    if not 0 <= args.real_lateral_weight <= 1:
        ap.error("--real-lateral-weight needs a value in [0, 1]")
    if args.real_data and not args.decoders_only:
        ap.error("--real-data needs --decoders-only (SIMP learns real data through `scenecast calibrate`)")
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    summary = data.summary(args.data)
    os.makedirs(os.path.join(args.out, "golden"), exist_ok=True)
    t0 = time.time()

    if args.init_from:
        with open(os.path.join(args.init_from, "manifest.json")) as f:
            start = json.load(f)
        if start["schema_version"] != summary["schema_version"] or start["feature_names"] != summary["feature_names"]:
            raise SystemExit(f"{args.init_from} has feature schema {start['schema_version']}, "
                             f"the data {summary['schema_version']}: prepare the data with the same scenecast")
    calibration = None
    if args.decoders_only:
        kept = finetune.copy_simp(args.init_from, args.out)
        gold, simp_info, ranges, calibration = {"simp": kept["golden"]}, kept["training"], kept["ranges"], kept["calibration"]
    else:
        simp, simp_info, simp_te, simp_train_features = train_simp(args.data, args)
        export_onnx(simp, (torch.zeros(2, len(summary["feature_names"])),), os.path.join(args.out, "simp.onnx"), ["features"], "simp_out")
        feats = simp_te["features"][:8] if len(simp_te["area"]) >= 8 else data.simp(args.data, "train")["features"][:8]
        gold = {"simp": golden(simp, (t(feats),), ["features"], "simp_out")}
        ranges = feature_ranges(simp_train_features, summary["feature_names"])
        if args.init_from:
            ranges = finetune.merged_ranges(args.init_from, ranges)
    decoders, paper_decoders, given_t_decoders, training = {}, {}, {}, {"simp": simp_info}
    # "given_t": yield and pass on the lateral state trained on the true T and clean rows, for
    # areas whose T a what-if gives (the served ones hedge a T as if drawn from SIMP).
    sets = [("lateral", name) for name in data.MODELS] + [("given_t", name) for name in GIVEN_T_MODELS]
    if args.paper_state:
        sets += [("paper", name) for name in data.PAPER_MODELS]
    if args.simp_only:
        sets = []
        decoders, paper_decoders, given_t_decoders, copied = finetune.copy_decoders(args.init_from, args.out)
        gold.update(copied["golden"])
        training.update(copied["training"])
    trained = train_decoders(sets, args, summary, "")
    for kind, specs in [("lateral", decoders), ("paper", paper_decoders), ("given_t", given_t_decoders)]:
        specs.update(trained["specs"][kind])
    gold.update(trained["golden"])
    training.update(trained["training"])
    decoder_folds = None
    if args.real_data and args.folds is not None and args.hold_out is None:
        decoder_folds = train_decoder_folds(sets, args, summary)
    for name, g in gold.items():
        with open(os.path.join(args.out, "golden", f"{name}.json"), "w") as f:
            json.dump(g, f)
    manifest = {
        "schema_version": summary["schema_version"],
        "model_version": None,  # set below, from the files the manifest lists
        "trained": True,
        "feature_names": summary["feature_names"],
        "simp": {"file": "simp.onnx", "input": "features", "output": "simp_out", "n_areas": N_AREAS,
                 "n_components": args.components},
        "decoders": decoders,
        "paper_decoders": paper_decoders,
        "given_t_decoders": given_t_decoders,
        **({"simp_calibration": calibration} if calibration else {}),
        **({"decoder_folds": decoder_folds} if decoder_folds else {}),
        "golden": {name: f"golden/{name}.json" for name in gold},
        "training_ranges": ranges,
        "training": {
            "data": {"sha256": summary["data_sha256"], "sources": summary["sources"], "simp_rows": summary["simp_rows"],
                     "cvae_rows": summary["cvae_rows"], "split": summary["split"]},
            **({"real_data": real_record(args)} if args.real_data else {}),
            "seed": args.seed,
            "hyperparameters": {k: v for k, v in vars(args).items() if k not in ("data", "out")},
            "versions": {"torch": torch.__version__, "numpy": np.__version__},
            "simp_inputs": summary.get("inputs"),
            "seconds": round(time.time() - t0, 1),
            "models": training,
        },
    }
    manifest["model_version"] = (f"trained-{datetime.date.today().isoformat()}-{summary['data_sha256'][:8]}"
                                 f"-s{args.seed}-w{weights_digest(args.out, manifest)[:8]}")
    data.write_manifest(args.out, manifest)
    log(f"wrote {args.out} in {time.time() - t0:.0f} s")
    log(json.dumps({k: v.get("held_out") for k, v in training.items()}, indent=1))


if __name__ == "__main__":
    main()
