//! `scenecast scene`: print a POST /predict body made from one recorded frame of NGSIM-format data
//! (the forward filter's estimates up to that frame, as a planner's tracker knows them), e.g. to
//! replay real traffic against the server. With `--history`, each vehicle carries its recorded
//! positions of the last seconds instead, and the server runs the tracker itself.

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
    /// Seconds of recorded positions each vehicle carries as its `history` (0 = none; at most
    /// 9.9); its position is then the recorded one at the frame.
    #[arg(long, default_value_t = 0.0)]
    pub history: f64,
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
        history,
    } = args;
    if !(0.0..=9.9).contains(&history) {
        anyhow::bail!("--history must be between 0 and 9.9 s, got {history}");
    }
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
    if history > 0.0 {
        add_histories(&mut input.vehicles, &tracks, frame, history);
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

/// Gives every vehicle that was recorded before `frame` its measured positions of the last
/// `seconds` as a history, and its measured position at `frame` as its own.
fn add_histories(
    vehicles: &mut [scenecast::scene::VehicleInput],
    tracks: &[scenecast::data::ngsim::Track],
    frame: i64,
    seconds: f64,
) {
    let first = frame - (seconds * scenecast::sampler::SAMPLING_RATE_HZ).round() as i64;
    let dt = scenecast::sampler::DT;
    let round = |v: f64| (v * 1000.0).round() / 1000.0;
    for v in vehicles.iter_mut() {
        let Some(track) = tracks.iter().find(|t| t.vehicle == v.id) else {
            continue;
        };
        let Some(now) = track.rows.iter().find(|r| r.frame == frame) else {
            continue;
        };
        let past: Vec<_> = track
            .rows
            .iter()
            .filter(|r| (first..frame).contains(&r.frame))
            .collect();
        if past.is_empty() {
            continue;
        }
        v.x = round(now.x);
        v.y = round(now.y);
        v.history = Some(scenecast::scene::HistoryInput {
            t: past
                .iter()
                .map(|r| round((r.frame - frame) as f64 * dt))
                .collect(),
            x: past.iter().map(|r| round(r.x)).collect(),
            y: past.iter().map(|r| round(r.y)).collect(),
        });
    }
}
