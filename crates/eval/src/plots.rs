//! SVG figures of the evaluation report, drawn with `plotters`.

use super::{HORIZONS, Report, Role, Row, ScenePlot, row_key};
use plotters::coord::Shift;
use plotters::prelude::*;
use scenecast_core::error::{Error, Result};
use std::path::Path;

const YIELD: RGBColor = RGBColor(230, 120, 20);
const PASS: RGBColor = RGBColor(30, 150, 60);
const PASS_NOTIME: RGBColor = RGBColor(140, 60, 170);
const KEEP: RGBColor = RGBColor(150, 150, 150);
const TRUTH_PRED: RGBColor = RGBColor(220, 30, 30);
const TRUTH_REF: RGBColor = RGBColor(30, 60, 220);

fn plot_err(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::Plot {
        path: path.display().to_string(),
        reason: e.to_string(),
    }
}

fn row_colour(r: Row) -> RGBColor {
    match r {
        Row::Keep | Row::KeepPaper => KEEP,
        Row::Yield | Row::YieldPaper => YIELD,
        Row::Pass | Row::PassPaper => PASS,
        Row::PassNoTime => PASS_NOTIME,
    }
}

/// RMSE against horizon per model (ours solid, the paper's dashed) and baselines (grey), for
/// lateral position and speed of P and the reference.
pub fn error_vs_horizon(report: &Report, path: &Path) -> Result<()> {
    let root = SVGBackend::new(path, (1100, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let panels = root.split_evenly((2, 2));
    let titles = [
        "lateral position of P (m)",
        "lateral position of the reference (m)",
        "speed of P (m/s)",
        "speed of the reference (m/s)",
    ];
    for (q, area) in panels.iter().enumerate() {
        draw_rmse_panel(report, area, q, titles[q]).map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))
}

type Panel<'a> = DrawingArea<SVGBackend<'a>, Shift>;

fn draw_rmse_panel(
    report: &Report,
    area: &Panel,
    q: usize,
    title: &str,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let rows = [Row::Yield, Row::Pass, Row::PassNoTime];
    let ours = |r: Row| -> Vec<(f64, f64)> {
        report.models[row_key(r)]
            .iter()
            .zip(HORIZONS)
            .filter_map(|(c, h)| c.as_ref().and_then(|c| c.errors.rmse()[q]).map(|v| (h, v)))
            .collect()
    };
    let paper = |r: Row| -> Vec<(f64, f64)> {
        HORIZONS
            .iter()
            .enumerate()
            .filter_map(|(i, &h)| r.paper(i).map(|p| (h, p[q])))
            .collect()
    };
    let base = |b: &str| -> Vec<(f64, f64)> {
        report.baselines[b]["lane_changes"]
            .iter()
            .zip(HORIZONS)
            .filter_map(|(c, h)| c.as_ref().and_then(|c| c.errors.rmse()[q]).map(|v| (h, v)))
            .collect()
    };
    let baselines = [
        (
            "constant_velocity",
            "constant velocity",
            RGBColor(90, 90, 90),
        ),
        ("lane_change", "lane-change kinematic", RGBColor(0, 0, 0)),
    ];
    let mut ymax: f64 = 0.1;
    for r in rows {
        for (_, v) in ours(r).into_iter().chain(paper(r)) {
            ymax = ymax.max(v);
        }
    }
    for (b, _, _) in baselines {
        for (_, v) in base(b) {
            ymax = ymax.max(v);
        }
    }
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(45)
        .build_cartesian_2d(0.0f64..4.2, 0.0f64..ymax * 1.1)?;
    chart
        .configure_mesh()
        .x_desc("prediction horizon (s)")
        .y_desc("RMSE")
        .draw()?;
    for r in rows {
        let c = row_colour(r);
        chart
            .draw_series(LineSeries::new(ours(r), c.stroke_width(2)))?
            .label(format!("{} (ours)", r.label()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(ours(r).into_iter().map(|p| Circle::new(p, 3, c.filled())))?;
        chart
            .draw_series(DashedLineSeries::new(paper(r), 6, 4, c.stroke_width(1)))?
            .label(format!("{} (paper)", r.label()))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(1)));
    }
    for (b, label, c) in baselines {
        chart
            .draw_series(DashedLineSeries::new(base(b), 2, 3, c.stroke_width(1)))?
            .label(format!("{label} (lane changes)"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(1)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 11))
        .draw()?;
    Ok(())
}

/// Reliability diagram of SIMP's area weights.
pub fn calibration(report: &Report, path: &Path) -> Result<()> {
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        let root = SVGBackend::new(path, (520, 480)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!("SIMP weights: reliability (ECE {:.3})", report.simp.ece),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(0.0f64..1.0, 0.0f64..1.0)?;
        chart
            .configure_mesh()
            .x_desc("predicted w_a")
            .y_desc("observed frequency")
            .draw()?;
        chart.draw_series(LineSeries::new(vec![(0.0, 0.0), (1.0, 1.0)], KEEP))?;
        let pts: Vec<(f64, f64)> = report
            .simp
            .calibration
            .bins
            .iter()
            .filter_map(|b| Some((b.mean_w()?, b.frequency()?)))
            .collect();
        chart.draw_series(LineSeries::new(pts.clone(), TRUTH_REF.stroke_width(2)))?;
        chart.draw_series(
            pts.into_iter()
                .map(|p| Circle::new(p, 4, TRUTH_REF.filled())),
        )?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| plot_err(path, e))
}

/// One figure per event: a panel per prediction start, road drawn with the driving direction
/// to the right and the left lane on top, as in the paper's Fig. 3.
pub fn scene(title: &str, panels: &[ScenePlot], path: &Path) -> Result<()> {
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        let h = 230 * panels.len().max(1) as u32 + 40;
        let root = SVGBackend::new(path, (1100, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, body) = root.split_vertically(40);
        top.titled(title, ("sans-serif", 20))?;
        for (p, area) in panels
            .iter()
            .zip(body.split_evenly((panels.len().max(1), 1)))
        {
            draw_scene_panel(p, &area)?;
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| plot_err(path, e))
}

fn draw_scene_panel(
    p: &ScenePlot,
    area: &Panel,
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let pred_y = p
        .vehicles
        .iter()
        .find(|v| v.4 == Role::Pred)
        .map_or(0.0, |v| v.1);
    let (x0, x1) = (
        p.markings.first().copied().unwrap_or(0.0),
        p.markings.last().copied().unwrap_or(10.0),
    );
    let weights = p
        .weights
        .iter()
        .enumerate()
        .filter(|(_, w)| **w > 0.0)
        .map(|(a, w)| format!("w{}={:.2}", a + 1, w))
        .collect::<Vec<_>>()
        .join(" ");
    // Lateral axis reversed: smaller x (the left lanes) on top.
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{}   {}", p.title, weights), ("sans-serif", 14))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(40)
        .build_cartesian_2d((pred_y - 40.0)..(pred_y + 110.0), x1..x0)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("longitudinal y (m)")
        .y_desc("lateral x (m)")
        .draw()?;
    for &m in &p.markings {
        chart.draw_series(LineSeries::new(
            vec![(pred_y - 40.0, m), (pred_y + 110.0, m)],
            KEEP.stroke_width(1),
        ))?;
    }
    for (x, y, len, wid, role) in &p.vehicles {
        let style = match role {
            Role::Pred => RGBColor(240, 200, 0).filled(),
            Role::Reference => RGBColor(110, 150, 240).filled(),
            Role::Other => RGBColor(200, 200, 200).filled(),
        };
        chart.draw_series(std::iter::once(Rectangle::new(
            [(y - len, x - wid / 2.0), (*y, x + wid / 2.0)],
            style,
        )))?;
    }
    for smp in &p.samples {
        let (pred, reference) = (&smp.pred, &smp.reference);
        let c = match smp.area {
            1 | 3 => YIELD,
            2 | 4 => PASS,
            _ => KEEP,
        };
        let pts: Vec<(f64, f64)> = pred.iter().map(|&(x, y)| (y, x)).collect();
        chart.draw_series(LineSeries::new(pts, c.mix(0.35).stroke_width(1)))?;
        // The keep area's reference is the leader, not a lane-change partner: left out, as
        // the paper's figure leaves keep out.
        if smp.area != 5 {
            let pts: Vec<(f64, f64)> = reference.iter().map(|&(x, y)| (y, x)).collect();
            chart.draw_series(LineSeries::new(pts, TRUTH_REF.mix(0.12).stroke_width(1)))?;
        }
    }
    let swap = |v: &[(f64, f64)]| v.iter().map(|&(x, y)| (y, x)).collect::<Vec<_>>();
    chart.draw_series(DashedLineSeries::new(
        swap(&p.truth_pred),
        4,
        3,
        TRUTH_PRED.stroke_width(2),
    ))?;
    chart.draw_series(DashedLineSeries::new(
        swap(&p.truth_ref),
        4,
        3,
        TRUTH_REF.stroke_width(2),
    ))?;
    Ok(())
}
