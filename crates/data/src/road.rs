//! `road.json`: the lane-marking positions that the NGSIM format does not carry.
//! `{"lane_markings_ft": [left edge, markings..., right edge]}` (as the real data here), or
//! `lane_markings_m` in metres.

use scenecast_core::error::{Error, Result};
use scenecast_core::scene::Road;
use std::path::{Path, PathBuf};

/// Reads a road file.
pub fn read(path: &Path) -> Result<Road> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::json(path, &e))?;
    let (key, scale) = if v.get("lane_markings_m").is_some() {
        ("lane_markings_m", 1.0)
    } else {
        ("lane_markings_ft", crate::ngsim::FT)
    };
    let list = v
        .get(key)
        .and_then(|m| m.as_array())
        .ok_or_else(|| Error::Data {
            path: shown.clone(),
            line: 1,
            column: key.into(),
            reason: "needs an array `lane_markings_ft` (or `lane_markings_m`)".into(),
        })?;
    let markings = list
        .iter()
        .map(|m| m.as_f64().map(|x| x * scale))
        .collect::<Option<Vec<f64>>>()
        .ok_or_else(|| Error::Data {
            path: shown.clone(),
            line: 1,
            column: key.into(),
            reason: "entries must be numbers".into(),
        })?;
    Road::new(markings).map_err(|e| Error::Data {
        path: shown,
        line: 1,
        column: key.into(),
        reason: e.to_string(),
    })
}

/// The road file beside a trajectory file: `X.csv` -> `X.road.json`.
pub fn beside(trajectories: &Path) -> PathBuf {
    let stem = trajectories
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    trajectories.with_file_name(format!("{stem}.road.json"))
}
