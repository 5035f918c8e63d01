//! Command line: `serve`, `predict`, and `synth-models`.

use anyhow::Context;
use clap::{Parser, Subcommand};
use scenecast::api::{PredictRequest, RequestLimits};
use scenecast::models::ModelSet;
use scenecast::predictor::Predictor;
use scenecast::server::{self, ServeArgs};
use std::path::PathBuf;
use std::sync::Arc;

/// Probabilistic traffic scene prediction service.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    /// Log as JSON lines instead of text.
    #[arg(long, env = "SCENECAST_LOG_JSON", global = true)]
    log_json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the HTTP API.
    Serve(ServeArgs),
    /// Predict one request body (a scene file) and print the JSON the server would return.
    Predict {
        /// Request body as for POST /predict.
        request: PathBuf,
        /// Model directory.
        #[arg(long, env = "SCENECAST_MODELS", default_value = "models")]
        models: PathBuf,
        /// Sampling worker threads (0 = one per core).
        #[arg(long, default_value_t = 0)]
        workers: usize,
    },
    /// Exit 0 if the server at ADDR answers 200 on /readyz (container HEALTHCHECK; no curl needed).
    Healthcheck {
        /// host:port of the server; default 127.0.0.1 and $SCENECAST_PORT (else 8080).
        addr: Option<String>,
    },
    /// NGSIM-format trajectories -> training arrays, split and summary (see `data::prepare`).
    Prepare {
        /// Trajectory files (NGSIM CSV or TXT); each needs `<name>.road.json` beside it.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// One road file for every input instead of the files beside them.
        #[arg(long)]
        road: Option<PathBuf>,
        /// Share of vehicles in the test split.
        #[arg(long, default_value_t = 0.2)]
        test_fraction: f64,
        /// Salt of the split hash.
        #[arg(long, default_value_t = 0)]
        split_seed: u64,
        /// Vehicle ids name the same vehicle across files (windows that share traffic).
        #[arg(long)]
        ids_global: bool,
        /// Estimate the SIMP features come from (CVAE rows always use the smoothed tracks).
        #[arg(long, value_enum, default_value_t = scenecast::data::events::Inputs::Causal)]
        simp_inputs: scenecast::data::events::Inputs,
    },
    /// highD recordings -> NGSIM-format files, one per driving direction, with their road files
    /// (`<out>/<XX>_dir<1|2>.csv` and `.road.json`), for `prepare` and `stats`.
    Highd {
        /// Recording prefixes, e.g. `highD/data/01` for `01_tracks.csv`, `01_tracksMeta.csv`
        /// and `01_recordingMeta.csv`.
        #[arg(required = true)]
        recordings: Vec<PathBuf>,
        /// Output directory (keep it out of any repository: highD is non-commercial).
        #[arg(long)]
        out: PathBuf,
    },
    /// Traffic statistics of NGSIM-format files (calibration of simulated against real traffic).
    Stats {
        /// Trajectory files, each with `<name>.road.json` beside it.
        #[arg(required = true)]
        inputs: Vec<PathBuf>,
        /// Cut each file into disjoint windows of this many seconds first, to see simulated
        /// traffic as the real windows see real traffic (docs/calibration.md).
        #[arg(long)]
        window_s: Option<f64>,
        /// With `--window-s`: also cut the road into stretches of this many metres.
        #[arg(long, requires = "window_s")]
        window_m: Option<f64>,
    },
    /// Held-out events -> the paper's Table I, baselines, probabilistic metrics and figures
    /// (see `eval`).
    Eval {
        /// Directory written by `prepare` (its sources are re-read and checked by hash).
        #[arg(long)]
        data: PathBuf,
        /// Model directory.
        #[arg(long, env = "SCENECAST_MODELS", default_value = "models")]
        models: PathBuf,
        /// Output directory for report.md, report.json and the SVG figures.
        #[arg(long)]
        out: PathBuf,
        /// Events to evaluate.
        #[arg(long, value_enum, default_value_t = scenecast::eval::SplitFilter::Test)]
        split: scenecast::eval::SplitFilter,
        /// Samples per case.
        #[arg(long, default_value_t = 64)]
        samples: usize,
        /// K of minADE/minFDE.
        #[arg(long, default_value_t = 10)]
        k: usize,
        /// Seed of every random stream.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Lane changes drawn like the paper's Fig. 3.
        #[arg(long, default_value_t = 3)]
        plot_events: usize,
        /// Report title.
        #[arg(long, default_value = "held-out events")]
        title: String,
    },
    /// Fit SIMP's post-hoc calibration on prepared real data, k-fold over disjoint window groups;
    /// prints the held-out scores and, with --write, stores the fit in the models' manifest.
    Calibrate {
        /// Directory written by `prepare` from real data.
        #[arg(long)]
        data: PathBuf,
        /// Model directory.
        #[arg(long, env = "SCENECAST_MODELS", default_value = "models")]
        models: PathBuf,
        /// JSON file of the folds: `{"folds": [[source stem, ...], ...]}`.
        #[arg(long)]
        folds: PathBuf,
        /// Write the calibration into `<models>/manifest.json`.
        #[arg(long)]
        write: bool,
        /// Temperature and biases only, without the linear term in the features.
        #[arg(long)]
        no_linear: bool,
    },
    /// Print a POST /predict body made from one recorded frame of NGSIM-format data (the forward
    /// filter's estimates up to that frame, as a planner's tracker knows them), e.g. to replay
    /// real traffic against the server.
    Scene {
        /// Trajectory file, with `<name>.road.json` beside it.
        input: PathBuf,
        /// Frame number.
        #[arg(long)]
        frame: i64,
        /// Only vehicles within this distance (m) of the section's middle vehicle.
        #[arg(long, default_value_t = 120.0)]
        window: f64,
        /// Targets: the N vehicles nearest the middle (0 = every vehicle in the window).
        #[arg(long, default_value_t = 1)]
        targets: usize,
        /// Samples N_s in the body.
        #[arg(long, default_value_t = 128)]
        samples: usize,
        /// Seed in the body.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Write untrained ONNX models of the right shapes (tests, benchmarks).
    SynthModels {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Weight seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let sub = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if cli.log_json {
        sub.json().init();
    } else {
        sub.init();
    }
    match cli.command {
        Command::Serve(args) => {
            let rt = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .build()?;
            let served = rt.block_on(server::serve(args));
            // Cancelled computations stop within a roll-out step; never wait on one for long.
            rt.shutdown_timeout(std::time::Duration::from_secs(1));
            served
        }
        Command::Predict {
            request,
            models,
            workers,
        } => {
            let body = std::fs::read(&request)
                .with_context(|| format!("reading {}", request.display()))?;
            let req = PredictRequest::from_json(&body)?.validate(&RequestLimits::default())?;
            let set = ModelSet::load(&models)?;
            let p = Predictor::new(Arc::new(set), scenecast::predictor::worker_count(workers))?;
            let resp = p.predict(&req)?;
            println!("{}", serde_json::to_string(&resp)?);
            Ok(())
        }
        Command::Prepare {
            inputs,
            out,
            road,
            test_fraction,
            split_seed,
            ids_global,
            simp_inputs,
        } => {
            let opts = scenecast::data::prepare::PrepareOptions {
                test_fraction,
                split_seed,
                ids_global,
                inputs: simp_inputs,
                ..Default::default()
            };
            let s = scenecast::data::prepare::prepare(&inputs, road.as_deref(), &out, &opts)?;
            let lc: usize = s.sources.iter().map(|x| x.lane_changes).sum();
            let lc_id: usize = s.sources.iter().map(|x| x.lane_changes_by_lane_id).sum();
            eprintln!(
                "{} sources, {} events ({lc} lane changes; {lc_id} by Lane_ID); SIMP rows {:?}; CVAE rows {:?}; wrote {}",
                s.sources.len(),
                s.events.len(),
                s.simp_rows,
                s.cvae_rows,
                out.display()
            );
            Ok(())
        }
        Command::Highd { recordings, out } => {
            for r in &recordings {
                for f in scenecast::data::highd::convert(r, &out)? {
                    eprintln!("wrote {}", f.display());
                }
            }
            Ok(())
        }
        Command::Stats {
            inputs,
            window_s,
            window_m,
        } => {
            use scenecast::data::{events::Traffic, stats};
            let mut traffics = Vec::new();
            for i in &inputs {
                let road = scenecast::data::road::read(&scenecast::data::road::beside(i))?;
                let tracks = scenecast::data::ngsim::read(i)?;
                let parts = match window_s {
                    Some(seconds) => stats::windows(
                        &tracks,
                        stats::Window {
                            seconds,
                            metres: window_m,
                        },
                    ),
                    None => vec![tracks],
                };
                for part in parts {
                    traffics.push(Traffic::new(road.clone(), &part, &Default::default()));
                }
            }
            println!(
                "{}",
                serde_json::to_string_pretty(&scenecast::data::stats::stats(&traffics))?
            );
            Ok(())
        }
        Command::Eval {
            data,
            models,
            out,
            split,
            samples,
            k,
            seed,
            plot_events,
            title,
        } => {
            anyhow::ensure!(samples > 0 && k > 0, "--samples and --k must be positive");
            let set = Arc::new(ModelSet::load(&models)?);
            let opts = scenecast::eval::EvalOptions {
                split,
                samples,
                k,
                seed,
                plot_events,
                title,
                ..Default::default()
            };
            let report = scenecast::eval::evaluate(&data, set, &opts)?;
            for f in scenecast::eval::report::write(&report, &out)? {
                eprintln!("wrote {}", f.display());
            }
            Ok(())
        }
        Command::Calibrate {
            data,
            models,
            folds,
            write,
            no_linear,
        } => {
            let set = ModelSet::load(&models)?;
            let folds = scenecast::eval::calibrate::Folds::read(&folds)?;
            let run = scenecast::eval::calibrate::calibrate(&data, &set, &folds, !no_linear)?;
            println!("{}", scenecast::eval::calibrate::summary_table(&run));
            println!("frames per fold: {:?}", run.fold_rows);
            println!("{}", serde_json::to_string_pretty(&run.spec)?);
            if write {
                let mut manifest = set.manifest.clone();
                manifest.simp_calibration = Some(run.spec);
                let path = models.join("manifest.json");
                std::fs::write(&path, serde_json::to_string_pretty(&manifest)? + "\n")?;
                eprintln!("wrote {}", path.display());
            }
            Ok(())
        }
        Command::Scene {
            input,
            frame,
            window,
            targets,
            samples,
            seed,
        } => {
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
                    &mut v.speed,
                    &mut v.lateral_velocity,
                    &mut v.acceleration,
                    &mut v.length,
                    &mut v.width,
                ] {
                    *f = round(*f);
                }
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
        Command::Healthcheck { addr } => {
            let port = std::env::var("SCENECAST_PORT").unwrap_or_else(|_| "8080".into());
            healthcheck(&addr.unwrap_or_else(|| format!("127.0.0.1:{port}")))
        }
        Command::SynthModels { out, seed } => {
            scenecast::modelgen::write_models(
                &out,
                &scenecast::modelgen::GenSpec {
                    seed,
                    ..Default::default()
                },
            )?;
            eprintln!("wrote untrained models to {}", out.display());
            Ok(())
        }
    }
}

/// A minimal HTTP/1.0 GET of /readyz with a short timeout.
fn healthcheck(addr: &str) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    use std::net::ToSocketAddrs;
    let timeout = std::time::Duration::from_secs(2);
    let sock = addr
        .to_socket_addrs()?
        .next()
        .context("address does not resolve")?;
    let mut stream = std::net::TcpStream::connect_timeout(&sock, timeout)?;
    stream.set_read_timeout(Some(timeout))?;
    write!(stream, "GET /readyz HTTP/1.0\r\nHost: {addr}\r\n\r\n")?;
    let mut head = [0u8; 12];
    stream.read_exact(&mut head)?;
    anyhow::ensure!(
        head.starts_with(b"HTTP/1.") && &head[9..12] == b"200",
        "not ready: {}",
        String::from_utf8_lossy(&head)
    );
    Ok(())
}
