//! `scenecast scene`: print a POST /predict body made from one recorded frame of NGSIM-format data
//! (the forward filter's estimates up to that frame, as a planner's tracker knows them), e.g. to
//! replay real traffic against the server.

use anyhow::Context;
use std::path::PathBuf;

/// Arguments of `scenecast scene`.
#[derive(clap::Args)]
pub struct Args {
    /// Trajectory file, with `<name>.road.json` beside it.
    pub input: PathBuf,
    /// Frame number.
    #[arg(long)]
    pub frame: i64,
    /// Only vehicles within this distance (m) of the section's middle vehicle.
    #[arg(long, default_value_t = 120.0)]
    pub window: f64,
    /// Targets: the N vehicles nearest the middle (0 = every vehicle in the window).
    #[arg(long, default_value_t = 1)]
    pub targets: usize,
    /// Samples N_s in the body.
    #[arg(long, default_value_t = 128)]
    pub samples: usize,
    /// Seed in the body.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Runs the command.
pub fn run(args: Args) -> anyhow::Result<()> {
    let Args {
        input,
        frame,
        window,
        targets,
        samples,
        seed,
    } = args;
    let road = scenecast::data::road::read(&scenecast::data::road::beside(&input))?;
    let tracks = scenecast::data::ngsim::read(&input)?;
    let traffic = scenecast::data::events::Traffic::new(road, &tracks, &Default::default());
    let scene = traffic
        .causal_scene(frame)
        .with_context(|| format!("no vehicles at frame {frame}"))?;
    let mut ys: Vec<f64> = scene.vehicles.iter().map(|v| v.y).collect();
    ys.sort_by(f64::total_cmp);
    let mid = ys[ys.len() / 2];
    let round = |v: f64| (v * 1000.0).round() / 1000.0;
    let mut input = scene.to_input();
    input.vehicles.retain(|v| (v.y - mid).abs() <= window);
    for v in &mut input.vehicles {
        for f in [
            &mut v.x,
            &mut v.y,
            &mut v.lateral_velocity,
            &mut v.acceleration,
            &mut v.length,
            &mut v.width,
        ] {
            *f = round(*f);
        }
        v.speed = v.speed.map(round);
    }
    let mut by_distance: Vec<(f64, u64)> = input
        .vehicles
        .iter()
        .map(|v| ((v.y - mid).abs(), v.id))
        .collect();
    by_distance.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut body = serde_json::json!({
        "scene": input,
        "samples": samples,
        "horizon": 4.0,
        "seed": seed,
    });
    if targets > 0 {
        let ids: Vec<u64> = by_distance.iter().take(targets).map(|p| p.1).collect();
        body["targets"] = serde_json::json!(ids);
    }
    println!("{}", serde_json::to_string_pretty(&body)?);
    Ok(())
}
