//! The evaluation report: `report.md` for people, `report.json` for machines, SVG figures.

use super::{HORIZONS, LATE_S, Report, Row, SimpMetrics, TTLC_RMSE_S, plots, row_key};
use crate::baselines::Baseline;
use scenecast_core::areas::{Area, N_AREAS};
use scenecast_core::error::{Error, Result};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn f2(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

fn f3(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.3}"))
}

/// One table cell per horizon, joined as a Markdown row's middle.
fn per_horizon(cell: impl Fn(usize) -> String) -> String {
    (0..HORIZONS.len())
        .map(cell)
        .collect::<Vec<_>>()
        .join(" | ")
}

const QUANTITY: [&str; 4] = ["lateral pred", "lateral ref", "speed pred", "speed ref"];

/// Writes `report.md`, `report.json` and the figures into `out`; returns the files written.
pub fn write(report: &Report, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let mut files = Vec::new();
    let json = out.join("report.json");
    let text = serde_json::to_string_pretty(report).map_err(|e| Error::Plot {
        path: json.display().to_string(),
        reason: e.to_string(),
    })?;
    std::fs::write(&json, text + "\n").map_err(|e| Error::io(&json, e))?;
    files.push(json);
    let fig = out.join("error_vs_horizon.svg");
    plots::error_vs_horizon(report, &fig)?;
    files.push(fig);
    let fig = out.join("calibration.svg");
    plots::calibration(report, &fig)?;
    files.push(fig);
    let mut scene_files = Vec::new();
    for (i, (title, panels)) in report.scenes.iter().enumerate() {
        let name = format!("scene_{}.svg", i + 1);
        let fig = out.join(&name);
        plots::scene(title, panels, &fig)?;
        files.push(fig);
        scene_files.push((title.clone(), name));
    }
    let md = out.join("report.md");
    std::fs::write(&md, markdown(report, &scene_files)).map_err(|e| Error::io(&md, e))?;
    files.push(md);
    Ok(files)
}

/// The verdict: every model cell against the better of constant velocity and constant
/// acceleration on the same cases, with the count of cells won.
fn verdict_section(s: &mut String, r: &Report, hz: &str) {
    let _ = writeln!(
        s,
        "## Verdict: ours against the better kinematic baseline\n"
    );
    let _ = writeln!(
        s,
        "Each cell: our RMSE / the lower of constant velocity's and constant acceleration's on \
         the same cases, marked ✓ where ours is at or below it.\n"
    );
    let _ = writeln!(
        s,
        "| Model | Vehicle | Quantity | {hz} |\n{}|",
        "|---".repeat(3 + HORIZONS.len())
    );
    let mut counts = Vec::new();
    for row in Row::ALL {
        let Some(v) = r.verdicts.get(row_key(row)) else {
            continue;
        };
        if v.cells.is_empty() {
            continue;
        }
        for vehicle in ["pred", "ref"] {
            for quantity in ["lateral", "speed"] {
                let cells = per_horizon(|h| {
                    v.cells
                        .iter()
                        .find(|c| {
                            c.vehicle == vehicle
                                && c.quantity == quantity
                                && c.horizon == HORIZONS[h]
                        })
                        .map_or("-".into(), |c| {
                            format!(
                                "{:.2} / {:.2} {}",
                                c.ours,
                                c.baseline,
                                if c.ours_better { "✓" } else { "✗" }
                            )
                        })
                });
                let _ = writeln!(s, "| {} | {vehicle} | {quantity} | {cells} |", row.label());
            }
        }
        counts.push(format!(
            "{}: ours better in {} of {} cells",
            row.label(),
            v.better,
            v.cells.len()
        ));
    }
    let _ = writeln!(s, "\n{}.\n", counts.join("; "));
}

/// The Markdown report: the sections below in order, then the figures.
pub fn markdown(r: &Report, scene_files: &[(String, String)]) -> String {
    let mut s = String::new();
    let hz = HORIZONS
        .iter()
        .map(|h| format!("{h} s"))
        .collect::<Vec<_>>()
        .join(" | ");
    header(&mut s, r);
    full_horizon_section(&mut s, r);
    table_one(&mut s, r, &hz);
    verdict_section(&mut s, r, &hz);
    baselines_section(&mut s, r, &hz);
    distribution_section(&mut s, r);
    served_section(&mut s, r);
    simp_section(&mut s, r);
    simp_confusion_and_reliability(&mut s, &r.simp);
    simp_ttlc_and_final_check(&mut s, &r.simp);
    figures_section(&mut s, r, scene_files);
    s
}

/// The served mixture over the whole horizon: skill and coverage at a glance, then every number.
fn full_horizon_section(s: &mut String, r: &Report) {
    let f = &r.full_horizon;
    let pct = (f.interval * 100.0).round();
    let _ = writeln!(
        s,
        "## The whole horizon: the served mixture as a distribution
"
    );
    let refused: u64 = f.refused.values().sum();
    let _ = writeln!(
        s,
        "Every case posted as a planner posts it: the causal scene, P the one target, {} samples, \
         a 4 s horizon, validated as the server validates a request; every area's samples, \
         allocated by SIMP's weights, scored against the recorded (smoothed) truth at {} s after \
         the start, past the crossing too. Per axis: the CRPS of the samples' empirical \
         distribution, the coverage and width of its central {pct} % interval, the MAE of the \
         samples' mean; beside them the MAE (a point forecast's CRPS) of constant velocity (CV), \
         CV with no lateral speed, constant acceleration (CA) and an IDM follower of the observed \
         leader, all from the same causal state. Skill = CRPS / the best of those four: below 1 \
         the distribution is worth more than the best one-line extrapolation. Lateral is x, \
         longitudinal y (m). SIMP's reliability: expected calibration error {:.3} (the table \
         under \"Upper module\" and `calibration.svg`). Spread calibration: {}.{}\n",
        f.samples,
        f.times_s
            .iter()
            .map(|t| t.to_string())
            .collect::<Vec<_>>()
            .join(", "),
        r.simp.ece,
        f.spread_calibration,
        if refused > 0 {
            format!(
                " The service refused {refused} case(s), which are in no group: {}.",
                f.refused
                    .iter()
                    .map(|(why, n)| format!("{n} x {why}"))
                    .collect::<Vec<_>>()
                    .join("; ")
            )
        } else {
            String::new()
        }
    );
    let times = f
        .times_s
        .iter()
        .map(|t| format!("{t} s"))
        .collect::<Vec<_>>()
        .join(" | ");
    let rule = "|---".repeat(f.times_s.len() + 2) + "|";
    let mut tables: Vec<(&str, &[crate::full_horizon::GroupScores])> = vec![("", &f.groups)];
    if let Some(raw) = &f.uncalibrated {
        tables.push((
            ", the samples as drawn (without the spread calibration)",
            raw,
        ));
    }
    for (axis, name) in [(0, "lateral"), (1, "longitudinal")] {
        for (what, groups) in &tables {
            let _ = writeln!(
                s,
                "**Skill and {pct} % coverage, {name}{what}** (each cell: skill / coverage)\n\n| group | cases | {times} |\n{rule}"
            );
            for g in groups.iter() {
                let cells = g
                    .times
                    .iter()
                    .map(|t| format!("{} / {}", f2(t[axis].skill()), f2(t[axis].coverage())))
                    .collect::<Vec<_>>()
                    .join(" | ");
                let _ = writeln!(s, "| {} | {} | {cells} |", g.label, g.cases);
            }
            s.push('\n');
        }
    }
    for (axis, name) in [(0, "lateral"), (1, "longitudinal")] {
        let forecasts = crate::full_horizon::PointForecast::ALL;
        let _ = writeln!(
            s,
            "**Every number, {name}** (m; n: cases with a truth at that time)\n\n| group | t | n | CRPS | MAE of the mean | coverage | width | {} | best | skill |\n{}",
            forecasts.map(|p| p.short()).join(" | "),
            "|---".repeat(10 + forecasts.len()) + "|"
        );
        for g in &f.groups {
            for (t, sc) in f.times_s.iter().zip(&g.times) {
                let a = &sc[axis];
                let _ = writeln!(
                    s,
                    "| {} | {t} s | {} | {} | {} | {} | {} | {} | {} | {} |",
                    g.label,
                    a.n,
                    f3(a.crps()),
                    f3(a.mean_mae()),
                    f3(a.coverage()),
                    f2(a.width()),
                    forecasts.map(|p| f3(a.forecast_mae(p))).join(" | "),
                    a.best_forecast().map_or("-", |b| b.0.short()),
                    f2(a.skill()),
                );
            }
        }
        s.push('\n');
    }
}

/// Title, provenance and the protocol.
fn header(s: &mut String, r: &Report) {
    let _ = writeln!(s, "# Evaluation: {}\n", r.title);
    let _ = writeln!(
        s,
        "Generated by `scenecast eval` (regenerate all reports with `scripts/eval-report`). \
         Models `{}`; prepared data `{}` (data hash `{}`), events: {} ({}); {}.\n",
        r.model_version,
        r.prepared,
        &r.data_sha256[..r.data_sha256.len().min(12)],
        r.events
            .iter()
            .map(|(k, v)| format!("{v} {k}"))
            .collect::<Vec<_>>()
            .join(", "),
        match r.split {
            super::SplitFilter::Test => "test split",
            super::SplitFilter::Train => "train split",
            super::SplitFilter::All => "all events",
        },
        if r.trained_on_more {
            "the models were trained on the train split of these sources, with other sources"
        } else if r.trained_on_this_data {
            "the models were trained on the train split of exactly this data"
        } else {
            "the models were not trained on this data"
        }
    );
    let _ = writeln!(
        s,
        "Protocol (paper Section IV-A): each lane change is predicted from h = 4, 3, 2, 1.5, 1 \
         and 0.5 s before its crossing, each lane keep from 4 s before its window's end. Every \
         predictor, ours and the baselines, gets the scene as a planner's tracker knows it: the \
         forward filter's estimates up to the prediction start (causal); the truths are the \
         smoothed tracks. {} samples per case are drawn by the service's sampler from the \
         ground-truth motion model only (the area the vehicle really enters, with that area's \
         reference), rolled out as served: the whole horizon, the lane-change model until the \
         insertion (first step at or after T past the lane mark), then the keep model in the \
         target lane; T {} (pass w/o time: the ablation \
         decoder, which does not see T and inserts when it crosses); with the served \
         feasibility and final-state checks. The \"paper state\" rows use decoders trained on \
         the paper's s_t (no lateral velocity, no lane geometry; displacement actions), \
         rolled out the same way. RMSE pools squared errors over cases, samples and 0.1 s \
         steps. Cells read `ours (paper)`; the paper's numbers are its Table I (NGSIM US-101). \
         Reference columns use only cases whose reference is a real vehicle seen over the whole \
         horizon. Decoders: {}{}. Seed {}; {:.1} s on this machine.\n",
        r.samples,
        match r.ttlc_from_truth {
            None => "from SIMP's TTLC distribution of that area".to_string(),
            Some(d) => format!(
                "fixed to the true time to the crossing {d:+} s (a diagnostic, \
                 `--ttlc-from-truth`; the served prediction below draws it from SIMP)"
            ),
        },
        r.decoders,
        match &r.sources {
            Some(only) => format!(
                "; only the events of {} (one fold, `--fold`)",
                only.iter().cloned().collect::<Vec<_>>().join(", ")
            ),
            None => String::new(),
        },
        r.seed,
        r.seconds
    );
}

/// The paper's Table I (ours and the paper's numbers) and the cases per cell.
fn table_one(s: &mut String, r: &Report, hz: &str) {
    let sep = "|---".repeat(2 + HORIZONS.len()) + "|";
    for (title, q0) in [
        ("Table I (a): RMSE of lateral position (m)", 0usize),
        ("Table I (b): RMSE of longitudinal velocity (m/s)", 2usize),
    ] {
        let _ = writeln!(s, "## {title}\n");
        let _ = writeln!(s, "| Model | Vehicle | {hz} |\n{sep}");
        for row in Row::ALL {
            for (v, q) in [("pred", q0), ("ref", q0 + 1)] {
                let cells = per_horizon(|h| {
                    let ours = r.models[row_key(row)][h]
                        .as_ref()
                        .and_then(|c| c.errors.rmse()[q]);
                    let paper = row.paper(h).map(|p| p[q]);
                    match (ours, paper) {
                        (None, None) => "-".to_string(),
                        (o, p) => format!("{} ({})", f2(o), f2(p)),
                    }
                });
                let _ = writeln!(s, "| {} | {v} | {cells} |", row.label());
            }
        }
        s.push('\n');
    }
    let _ = writeln!(s, "Cases per cell (with a real reference in brackets):\n");
    let _ = writeln!(
        s,
        "| Model | {hz} |\n{}|",
        "|---".repeat(1 + HORIZONS.len())
    );
    for row in Row::ALL {
        let cells = per_horizon(|h| {
            r.models[row_key(row)][h].as_ref().map_or("-".into(), |c| {
                format!("{} ({})", c.cases, c.cases_with_reference)
            })
        });
        let _ = writeln!(s, "| {} | {cells} |", row.label());
    }
    s.push('\n');
}

/// The baselines on the same cases, with ours beside them.
fn baselines_section(s: &mut String, r: &Report, hz: &str) {
    let sep = "|---".repeat(2 + HORIZONS.len()) + "|";
    let _ = writeln!(s, "## Baselines on the same cases\n");
    let _ = writeln!(
        s,
        "RMSE over steps (baselines do not sample). Constant velocity holds lateral and \
         longitudinal speed; constant acceleration also holds the longitudinal acceleration; \
         the lane-change kinematic baseline moves laterally on a cubic from the current \
         position and lateral speed to the crossed lane mark, reached at the true crossing \
         time with {} m/s (an oracle on timing), at constant speed; for a lane keep it holds \
         the lateral position. The reference vehicle keeps its lane under that baseline.\n",
        super::baselines::LANE_CHANGE_LATERAL_SPEED
    );
    for (q, qn) in QUANTITY.iter().enumerate() {
        let _ = writeln!(s, "**{qn}** ({})\n", if q < 2 { "m" } else { "m/s" });
        let _ = writeln!(s, "| Events | Baseline | {hz} |\n{sep}");
        for served in [Row::Keep, Row::Yield, Row::Pass] {
            let g = served.events();
            for b in Baseline::ALL {
                let key = b.key();
                let cells = per_horizon(|h| {
                    f2(r.baselines[key][g][h]
                        .as_ref()
                        .and_then(|c| c.errors.rmse()[q]))
                });
                let _ = writeln!(s, "| {g} | {} | {cells} |", b.label());
            }
            for &ours_row in served.sampled_for() {
                let cells = per_horizon(|h| {
                    f2(r.models[row_key(ours_row)][h]
                        .as_ref()
                        .and_then(|c| c.errors.rmse()[q]))
                });
                let _ = writeln!(s, "| {g} | **ours ({})** | {cells} |", ours_row.label());
            }
        }
        s.push('\n');
    }
}

/// minADE/minFDE, miss rate, NLL and redraws of the ground-truth model's samples.
fn distribution_section(s: &mut String, r: &Report) {
    let _ = writeln!(s, "## Beyond the paper: the samples as a distribution\n");
    let _ = writeln!(
        s,
        "minADE/minFDE of P's position (x, y) over the first K = {} samples, each minimised \
         on its own; a miss is a case with minFDE above {} m. NLL: per step, a 2-D Gaussian \
         fitted to all {} samples' positions of P (sample mean, population covariance + {} m² \
         on the diagonal), the negative log density of the true position averaged over steps \
         and cases (nats). Redrawn: share of samples that needed an action redraw or a whole \
         new trajectory (feasibility, overlap or final-state check).\n",
        r.k, r.miss_threshold_m, r.samples, r.nll_regularisation
    );
    let _ = writeln!(
        s,
        "| Model | horizon | cases | minADE (m) | minFDE (m) | miss rate | NLL | redrawn | final-state redraws per sample |\n|---|---|---|---|---|---|---|---|---|"
    );
    for row in Row::ALL {
        for (h, hv) in HORIZONS.iter().enumerate() {
            let Some(c) = r.models[row_key(row)][h].as_ref() else {
                continue;
            };
            let _ = writeln!(
                s,
                "| {} | {hv} s | {} | {} | {} | {} | {} | {} | {} |",
                row.label(),
                c.cases,
                f2(c.per_case(c.min_ade_sum)),
                f2(c.per_case(c.min_fde_sum)),
                f3(c.per_case(c.misses as f64)),
                f2(c.per_case(c.nll_sum)),
                f3((c.samples > 0).then(|| c.redrawn as f64 / c.samples as f64)),
                f2((c.samples > 0).then(|| c.redraws.final_state as f64 / c.samples as f64)),
            );
        }
    }
    s.push('\n');
}

/// The whole service on the same cases, against the kinematic baselines.
fn served_section(s: &mut String, r: &Report) {
    let _ = writeln!(s, "## The served prediction, as a planner gets it\n");
    let _ = writeln!(
        s,
        "The same cases sent through the whole service: every area, K = {} samples split by \
         SIMP's weights, full-horizon roll-outs as served. Top area: the most likely area is the \
         true one. True-area share: samples allocated to the true area. minADE/minFDE of P's \
         position over the K samples; a miss is minFDE above {} m. Beside them, the ADE/FDE of \
         constant velocity and constant acceleration on the same cases.\n",
        r.k, r.miss_threshold_m
    );
    let _ = writeln!(
        s,
        "| Events | horizon | cases | top area | true-area share | minADE (m) | minFDE (m) | miss rate | CV ADE / FDE (m) | CA ADE / FDE (m) |\n|---|---|---|---|---|---|---|---|---|---|"
    );
    for (g, label) in [("keep", "keep"), ("yield", "yield"), ("pass", "pass")] {
        for (h, hv) in HORIZONS.iter().enumerate() {
            let Some(c) = r.served.get(g).and_then(|v| v[h].as_ref()) else {
                continue;
            };
            let per = |x: f64| (c.cases > 0).then(|| x / c.cases as f64);
            let _ = writeln!(
                s,
                "| {label} | {hv} s | {} | {} | {} | {} | {} | {} | {} / {} | {} / {} |",
                c.cases,
                f3(per(c.top_area_hits as f64)),
                f3((c.samples > 0).then(|| c.true_area_samples as f64 / c.samples as f64)),
                f2(per(c.min_ade_sum)),
                f2(per(c.min_fde_sum)),
                f3(per(c.misses as f64)),
                f2(per(c.cv_ade_sum)),
                f2(per(c.cv_fde_sum)),
                f2(per(c.ca_ade_sum)),
                f2(per(c.ca_fde_sum)),
            );
        }
    }
    s.push('\n');
}

/// SIMP's area accuracy and Brier score against simple predictors, flags and late frames.
fn simp_section(s: &mut String, r: &Report) {
    let m = &r.simp;
    let _ = writeln!(s, "## Upper module (SIMP) on every frame of these events\n");
    let _ = writeln!(
        s,
        "SIMP calibration: {}.\n\n{} frames (per true area 1..5: {}).\n",
        r.simp_calibration,
        m.rows,
        m.rows_per_area
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(" / ")
    );
    let _ = writeln!(
        s,
        "| predictor | area accuracy | Brier score |\n|---|---|---|"
    );
    let _ = writeln!(s, "| SIMP | {:.3} | {:.3} |", m.accuracy, m.brier);
    let u = &r.simp_uncalibrated;
    let _ = writeln!(
        s,
        "| SIMP without its calibration (ECE {:.3}; last 1.5 s: top area right {}, true area \
         sampled {}) | {:.3} | {:.3} |",
        u.ece,
        f3(u.late_top_share()),
        f3(u.late_sampled_share()),
        u.accuracy,
        u.brier
    );
    let _ = writeln!(
        s,
        "| always keep | {:.3} | {:.3} |",
        m.keep_accuracy, m.keep_brier
    );
    if let (Some(a), Some(b)) = (m.prior_accuracy, m.prior_brier) {
        let _ = writeln!(
            s,
            "| training-split area frequencies (masked) | {a:.3} | {b:.3} |"
        );
    }
    s.push('\n');
    planner_balance_table(s, r);
    if let Some((part, none)) = r.beyond_calibration {
        let share = |k: u64| f3((m.rows > 0).then(|| k as f64 / m.rows as f64));
        let _ = writeln!(
            s,
            "Frames beyond the speeds the SIMP calibration was fitted on, where its weights' \
             correction fades (docs/simp-calibration.md, \"Where it applies\"): {part} of {} \
             ({}), {none} of them ({}) beyond its fastest fit row, with SIMP's own weights.\n",
            m.rows,
            share(part),
            share(none)
        );
    }
    if let Some((n, per)) = &r.out_of_distribution {
        let mut top: Vec<(&String, &u64)> = per.iter().collect();
        top.sort_by(|a, b| b.1.cmp(a.1).then(a.0.cmp(b.0)));
        let _ = writeln!(
            s,
            "Frames the service would flag out of distribution (a SIMP input beyond the training \
             range by more than 10 % of its width): {n} of {} ({}){}.\n",
            m.rows,
            f3((m.rows > 0).then(|| *n as f64 / m.rows as f64)),
            if top.is_empty() {
                String::new()
            } else {
                format!(
                    "; most often {}",
                    top.iter()
                        .take(4)
                        .map(|(f, k)| format!("`{f}` ({k})"))
                        .collect::<Vec<_>>()
                        .join(", ")
                )
            }
        );
    }
    let _ = writeln!(
        s,
        "Lane-change frames at most {LATE_S} s before the crossing ({} frames): top area right \
         {}, true area sampled (weight >= {}) {}. TTLC RMSE of lane-change frames at most \
         {TTLC_RMSE_S} s before the crossing: {} s ({} frames).\n",
        m.late_rows,
        f3(m.late_top_share()),
        m.min_weight,
        f3(m.late_sampled_share()),
        f2(m.ttlc_recent.rmse()),
        m.ttlc_recent.n
    );
}

/// "1 right-yield", ... per area index.
fn area_names() -> Vec<String> {
    (0..N_AREAS)
        .map(|a| Area::from_index(a).map_or("?".into(), |x| format!("{} {}", x.number(), x.name())))
        .collect()
}

/// SIMP's confusion matrix and the reliability of its weights.
fn simp_confusion_and_reliability(s: &mut String, m: &SimpMetrics) {
    let _ = writeln!(
        s,
        "Confusion (rows: true area, columns: SIMP's most likely area):\n"
    );
    let names = area_names();
    let _ = writeln!(
        s,
        "| true \\ predicted | {} |\n{}|",
        names.join(" | "),
        "|---".repeat(1 + N_AREAS)
    );
    for (a, row) in m.confusion.iter().enumerate() {
        let _ = writeln!(
            s,
            "| {} | {} |",
            names[a],
            row.iter()
                .map(|n| n.to_string())
                .collect::<Vec<_>>()
                .join(" | ")
        );
    }
    s.push('\n');
    let _ = writeln!(
        s,
        "Calibration of w_a over every (frame, existing area), expected calibration error {:.3}:\n",
        m.ece
    );
    let _ = writeln!(
        s,
        "| w_a bin | n | mean w_a | observed frequency |\n|---|---|---|---|"
    );
    for b in &m.calibration.bins {
        let _ = writeln!(
            s,
            "| {:.1}-{:.1} | {} | {} | {} |",
            b.lo,
            b.hi,
            b.n,
            f3(b.mean_w()),
            f3(b.frequency())
        );
    }
    s.push('\n');
}

/// SIMP's TTLC error by time before the crossing, and the final-state check on the truth.
fn simp_ttlc_and_final_check(s: &mut String, m: &SimpMetrics) {
    let names = area_names();
    let _ = writeln!(
        s,
        "TTLC error of lane-change frames (mean of the true area's TTLC distribution minus the \
         true time to the crossing), by the true time before the crossing:\n"
    );
    let _ = writeln!(
        s,
        "| time before crossing (s) | n | MAE (s) | bias (s) |\n|---|---|---|---|"
    );
    let t = &m.ttlc_error;
    for i in 0..t.n.len() {
        let _ = writeln!(
            s,
            "| {:.1}-{:.1} | {} | {} | {} |",
            t.edges[i],
            t.edges[i + 1],
            t.n[i],
            f2(t.mae(i)),
            f2(t.bias(i))
        );
    }
    s.push('\n');

    let _ = writeln!(
        s,
        "Final-state check on the truth: share of frames whose real outcome (y_s, y_t) has \
         p(y_s | y_t) >= {} under SIMP's distribution of the true area, the test every sampled \
         trajectory must pass. A low share means the check refuses trajectories like the real \
         ones (SIMP too confident), and the sampler spends its redraws on them.\n",
        m.final_density_epsilon
    );
    let _ = writeln!(s, "| true area | frames | truth passes |\n|---|---|---|");
    for (a, name) in names.iter().enumerate() {
        let n = m.rows_per_area[a];
        let _ = writeln!(
            s,
            "| {name} | {n} | {} |",
            f3((n > 0).then(|| m.truth_passes_final_check[a] as f64 / n as f64))
        );
    }
    s.push('\n');
}

/// The figures: error against horizon, calibration, scenes.
fn figures_section(s: &mut String, r: &Report, scene_files: &[(String, String)]) {
    let _ = writeln!(s, "## Figures\n");
    let _ = writeln!(
        s,
        "Error against horizon (ours solid, the paper dashed, baselines over all lane changes \
         dotted):\n\n![error against horizon](error_vs_horizon.svg)\n"
    );
    let _ = writeln!(s, "![calibration](calibration.svg)\n");
    if !scene_files.is_empty() {
        let _ = writeln!(
            s,
            "Held-out lane changes as the service predicts them (every area, the served sampler, \
             {} samples, 4 s horizon) at 4, 3, 2 and 1 s before the crossing: P yellow, the true \
             area's reference blue, samples of P orange (yield) / green (pass) / grey (keep), \
             the reference's samples light blue (lane-change areas only; keep's reference is the leader), the real trajectories dashed (P red, reference \
             blue) up to the crossing. Driving direction to the right, left lanes on top.\n",
            r.samples
        );
        for (title, f) in scene_files {
            let _ = writeln!(s, "![{title}]({f})\n");
        }
    }
}

/// SIMP's scores with the frames weighted to the balance a planner meets on this traffic.
fn planner_balance_table(s: &mut String, r: &Report) {
    let b = &r.planner_balance;
    let (Some((acc, brier)), Some((u_acc, u_brier))) = (
        r.simp.at_keep_share(b.keep_share),
        r.simp_uncalibrated.at_keep_share(b.keep_share),
    ) else {
        return;
    };
    let _ = writeln!(
        s,
        "At a planner's frame balance: it asks at every frame, and {} lane changes x {} frames \
         over the sources' {} vehicle-frames leave {:.3} of them with no crossing within 6 s; \
         these events' frames are {:.3} keep (the protocol takes one keep window per vehicle but \
         every lane change). The same scores with the keep frames weighted to {:.3} \
         (docs/simp-calibration.md, \"What it costs on simulated traffic\"):\n",
        b.lane_changes,
        scenecast_data::events::LANE_CHANGE_WINDOW,
        b.vehicle_frames,
        b.keep_share,
        r.simp.keep_accuracy,
        b.keep_share
    );
    let _ = writeln!(
        s,
        "| predictor, keep frames weighted to {:.3} | area accuracy | Brier score |\n|---|---|---|",
        b.keep_share
    );
    let _ = writeln!(s, "| SIMP | {acc:.3} | {brier:.3} |");
    let _ = writeln!(
        s,
        "| SIMP without its calibration | {u_acc:.3} | {u_brier:.3} |"
    );
    let _ = writeln!(
        s,
        "| always keep | {:.3} | {:.3} |\n",
        b.keep_share,
        2.0 * (1.0 - b.keep_share)
    );
}
