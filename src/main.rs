//! The `teletwin` command line.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};

use teletwin::evaluate::{self, Evaluation};
use teletwin::filters::{self, PredictorConfig};
use teletwin::plot;
use teletwin::trace::{self, LoadOptions, TraceFormat};

#[derive(Parser)]
#[command(
    name = "teletwin",
    version,
    about = "A physics-simulated digital twin of a haptic teleoperation system that hides network latency by predicting the operator's motion"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate motion predictors on recorded traces (thesis Tables 3 and 4).
    Predict(PredictArgs),
    /// Run the physics twin headless on a scripted joint trajectory and report what happened.
    Sim(SimArgs),
    /// Run a haptic device's servo loop on its own: achieved rate, latest state, faults.
    Haptics(HapticsArgs),
    /// Automated pick-and-place trials with the scripted operator (thesis Table 2), state mode.
    Trials(TrialsArgs),
    /// The remote site: twin, renderer, HEVC encoder; streams to an operator over UDP.
    Remote(RemoteArgs),
    /// The operator site: device, predictor, HEVC decoder, display; connects to a remote site.
    Operator(OperatorArgs),
    /// Both sites in one process over an emulated network, in real time.
    Stream(StreamArgs),
    /// A live session: the operator's device, the predictor and both sites in real time over
    /// an emulated network, with the VR page and a recording of the device; Ctrl-C stops it
    /// cleanly.
    Run(StreamArgs),
    /// Measure a part of teletwin (`video`: each stage of the video path per frame; `vr`: the
    /// VR stage and the MJPEG server; `trials`: trials against real time).
    Bench(BenchArgs),
    /// Serve a video or image as the Cardboard view (stereo, lens correction, MJPEG over HTTP).
    Vr(VrArgs),
}

#[derive(Args)]
struct VrArgs {
    /// A video file, `camera:N`, or a PNG or JPEG still (default: the default scene's
    /// background).
    #[arg(long, default_value = "backgrounds/lab.png")]
    input: String,
    /// Address to serve on; 127.0.0.1 (this machine only) unless another is asked for, e.g.
    /// 0.0.0.0:8080 to reach it from a phone on the same network.
    #[arg(long, default_value = "127.0.0.1:8080")]
    serve: String,
    /// Frames per second to publish.
    #[arg(long, default_value_t = 24.0)]
    fps: f64,
    /// JPEG quality, 1–100.
    #[arg(long, default_value_t = 80)]
    quality: u8,
    /// Eye shift as a cut of the width (thesis: 0.0625); ignored with --ipd-mm.
    #[arg(long, default_value_t = 1.0 / 16.0)]
    cut: f64,
    /// Compute the shift from the interpupillary distance, mm (with --screen-width-mm).
    #[arg(long)]
    ipd_mm: Option<f64>,
    /// The phone screen's width, mm.
    #[arg(long, default_value_t = 120.0)]
    screen_width_mm: f64,
    /// Lens coefficients k1,k2 (default: Cardboard v1, 0.441,0.156).
    #[arg(long, default_value = "0.441,0.156")]
    k: String,
    /// Seconds to serve (default: until stopped).
    #[arg(long)]
    duration: Option<f64>,
}

#[derive(Args)]
struct BenchArgs {
    /// What to measure: `video`, `vr` or `trials`.
    what: String,
    /// Frames to measure.
    #[arg(long, default_value_t = 240)]
    frames: usize,
    #[command(flatten)]
    video: VideoArgs,
}

#[derive(Args, Clone)]
struct VideoArgs {
    /// The scene file.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    scene: PathBuf,
    /// Video bit rate, kbit/s.
    #[arg(long, default_value_t = 2000)]
    bitrate_kbps: u32,
    /// Frames between keyframes.
    #[arg(long, default_value_t = 48)]
    keyint: u32,
    /// Intra refresh instead of periodic keyframes.
    #[arg(long)]
    intra_refresh: bool,
    /// Send the twin's state only, no pixels.
    #[arg(long)]
    state_only: bool,
    /// Seconds to run.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
}

#[derive(Args)]
struct RemoteArgs {
    /// Address to listen on (UDP).
    #[arg(long, default_value = "127.0.0.1:7878")]
    listen: String,
    /// The session key file (64 hex digits; created if missing). Give the operator the same.
    #[arg(long, default_value = "teletwin.key")]
    key_file: PathBuf,
    /// Also write the encoded stream, exactly as sent, to this Annex-B file (.hevc).
    #[arg(long)]
    save_video: Option<PathBuf>,
    #[command(flatten)]
    video: VideoArgs,
}

#[derive(Args, Clone)]
struct OperatorSide {
    /// `scripted` (the scripted operator doing the task), `omni` (OpenHaptics) or `replay:FILE`.
    #[arg(long, default_value = "scripted")]
    operator: String,
    /// Path of OpenHaptics' libHD.so for `--operator omni` (default: $TELETWIN_LIBHD).
    #[arg(long)]
    libhd: Option<PathBuf>,
    /// Predictor (`hold` = none).
    #[arg(long, default_value = "hold")]
    filter: String,
    /// The latency the predictor hides, milliseconds (its horizon in frames, as in the thesis).
    #[arg(long, default_value_t = 0.0)]
    latency_ms: f64,
    /// Where the prediction horizon comes from: `latency` (the configured latency in frames, as
    /// in the thesis) or `measured` (the median glass-to-glass delay of the last second, measured
    /// from the echoed time stamps: the round trip plus the pipeline's own latency).
    #[arg(long, value_enum, default_value_t = teletwin::video::site::HorizonSource::Configured)]
    horizon: teletwin::video::site::HorizonSource,
    /// The scripted operator's seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also serve the Cardboard view of the displayed frames here (e.g. 127.0.0.1:8080).
    #[arg(long)]
    vr: Option<String>,
}

#[derive(Args)]
struct OperatorArgs {
    /// The remote site's address (UDP).
    #[arg(long, default_value = "127.0.0.1:7878")]
    connect: String,
    /// The session key file the remote site made.
    #[arg(long, default_value = "teletwin.key")]
    key_file: PathBuf,
    /// Write the last displayed frame here (PNG).
    #[arg(long)]
    save_frame: Option<PathBuf>,
    #[command(flatten)]
    side: OperatorSide,
    #[command(flatten)]
    video: VideoArgs,
}

#[derive(Args)]
struct StreamArgs {
    /// One-way jitter (normal, standard deviation), milliseconds.
    #[arg(long, default_value_t = 0.0)]
    jitter_ms: f64,
    /// Random loss probability, each direction.
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Bandwidth cap per direction, kbit/s (0: none).
    #[arg(long, default_value_t = 0.0)]
    rate_kbps: f64,
    /// Also write the encoded stream to this Annex-B file (.hevc).
    #[arg(long)]
    save_video: Option<PathBuf>,
    /// Record the operator's device to this CSV trace (replay it with `--operator replay:FILE`).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stream the session to a running Rerun viewer (`rerun` in another terminal), at its
    /// default address or at URL (e.g. rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, conflicts_with = "rrd")]
    rerun: Option<Option<String>>,
    /// Save the session's Rerun recording to this .rrd file (open it with `rerun FILE`).
    #[arg(long, value_name = "FILE")]
    rrd: Option<PathBuf>,
    /// Rerun: samples of the twin and the hand per second.
    #[arg(long, default_value_t = 100.0)]
    rerun_rate_hz: f64,
    #[command(flatten)]
    side: OperatorSide,
    #[command(flatten)]
    video: VideoArgs,
}

#[derive(Args)]
struct TrialsArgs {
    /// The scene file.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    scene: PathBuf,
    /// Latencies, milliseconds, comma-separated.
    #[arg(long, default_value = "0,200,400,800", value_delimiter = ',')]
    latency_ms: Vec<f64>,
    /// Predictors, comma-separated (`hold` = no prediction).
    #[arg(long, default_value = "hold,sg-lkf,sg-ukf")]
    filter: String,
    /// Trials per predictor × latency (thesis: 10).
    #[arg(long, default_value_t = 10)]
    repeats: usize,
    /// Seed of the first repeat.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Predictor configuration (TOML).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write summary.json, summary.md, trials.csv, trials.json, the plot and the angle traces
    /// here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// What the displayed frames carry: `state` (fast) or `full` (render, HEVC, decode, VR).
    #[arg(long, value_enum, default_value_t = teletwin::trial::VideoMode::State)]
    video: teletwin::trial::VideoMode,
    /// Run only shard I of N (e.g. 0/8) of the sweep; `teletwin trials merge` joins them.
    #[arg(long)]
    shard: Option<String>,
    /// Where the prediction horizon comes from: `latency` (the latency in frames, as in the
    /// thesis) or `measured` (the median glass-to-glass delay of the last second).
    #[arg(long, value_enum, default_value_t = teletwin::video::site::HorizonSource::Configured)]
    horizon: teletwin::video::site::HorizonSource,
    /// Log the first repeat of each predictor × latency to a Rerun recording (.rrd) in this
    /// folder.
    #[arg(long, value_name = "DIR")]
    rrd: Option<PathBuf>,
    #[command(subcommand)]
    action: Option<TrialsAction>,
}

#[derive(Subcommand)]
enum TrialsAction {
    /// Merge the shards' output folders (their trials.json) into one sweep's files.
    Merge(MergeArgs),
}

#[derive(Args)]
struct MergeArgs {
    /// The shards' --out folders.
    #[arg(required = true)]
    dirs: Vec<PathBuf>,
    /// Where to write the merged files.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Args)]
struct HapticsArgs {
    /// `omni` (OpenHaptics: libHD from --libhd or TELETWIN_LIBHD), `scripted` (the scripted
    /// operator doing the scene's task in front of an ideal display) or `replay:FILE` (a trace).
    #[arg(long, default_value = "omni")]
    device: String,
    /// The scene whose task the scripted operator does.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    scene: PathBuf,
    /// The scripted operator's seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Path of OpenHaptics' libHD.so (default: $TELETWIN_LIBHD).
    #[arg(long)]
    libhd: Option<PathBuf>,
    /// Seconds to run.
    #[arg(long, default_value_t = 5.0)]
    duration: f64,
    /// Record the device's trace to this CSV (t,q1,q2,q3,x,y,z,buttons).
    #[arg(long)]
    record: Option<PathBuf>,
    /// Servo rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
}

#[derive(Args)]
struct SimArgs {
    /// The scene file.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    scene: PathBuf,
    /// Waypoints CSV: t,q1,q2,q3,gripper (see scenes/pick_place_script.csv).
    #[arg(long)]
    script: PathBuf,
    /// Seconds simulated after the last waypoint.
    #[arg(long, default_value_t = 1.0)]
    settle_s: f64,
}

#[derive(Args)]
struct PredictArgs {
    /// Trace file(s) to evaluate on; repeat for several (a combined `all` table follows).
    #[arg(long, required_unless_present_any = ["list", "print_config"])]
    trace: Vec<PathBuf>,
    /// Trace format.
    #[arg(long, value_enum, default_value_t = TraceFormat::Auto)]
    format: TraceFormat,
    /// Predictors, comma-separated (`all` for every one; `--list` names them).
    #[arg(long, default_value = "hold,sg-lkf,sg-ukf")]
    filter: String,
    /// Latencies to compensate, milliseconds, comma-separated.
    #[arg(long, default_value = "200,400,800", value_delimiter = ',')]
    latency_ms: Vec<f64>,
    /// Frame rate the traces are resampled to (thesis: 24).
    #[arg(long, default_value_t = 24.0)]
    fps: f64,
    /// Longest step between samples before a trace is split, milliseconds.
    #[arg(long, default_value_t = 100.0)]
    max_gap_ms: f64,
    /// Predictor configuration (TOML, as printed by --print-config).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write summary.json, predictions CSV and PNG plots here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Frames shown in each plot (thesis: 340).
    #[arg(long, default_value_t = 340)]
    plot_frames: usize,
    /// Predictors drawn in the plots, comma-separated (default: those of hold, sg-lkf, sg-ukf,
    /// adaptive that were evaluated, else the first six evaluated).
    #[arg(long)]
    plot_filters: Option<String>,
    /// List the predictors and exit.
    #[arg(long)]
    list: bool,
    /// Print the complete predictor configuration as TOML and exit.
    #[arg(long)]
    print_config: bool,
}

fn main() -> std::process::ExitCode {
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Predict(a) => predict(a),
        Command::Sim(a) => sim(a),
        Command::Haptics(a) => haptics(a),
        Command::Trials(a) => trials(a),
        Command::Remote(a) => remote(a),
        Command::Operator(a) => operator(a),
        Command::Stream(a) => stream(a),
        Command::Run(a) => stream(a),
        Command::Bench(a) => bench(a),
        Command::Vr(a) => vr(a),
    }
}

fn trials(a: TrialsArgs) -> Result<()> {
    use teletwin::sim::{Model, Scene};
    use teletwin::trial::{self, TrialConfig, TrialRecord};
    if let Some(TrialsAction::Merge(m)) = &a.action {
        return merge_trials(m);
    }
    let scene = Scene::from_file(&a.scene)?;
    let model = Model::from_file(&scene.urdf_path())?;
    let names = filters::parse_names(&a.filter)?;
    if a.repeats == 0 || a.latency_ms.iter().any(|l| !(l.is_finite() && *l >= 0.0)) {
        bail!("--repeats must be >= 1 and --latency-ms values >= 0");
    }
    let shard = match &a.shard {
        None => None,
        Some(s) => {
            let (i, n) = s
                .split_once('/')
                .and_then(|(i, n)| Some((i.parse::<usize>().ok()?, n.parse::<usize>().ok()?)))
                .filter(|(i, n)| *n >= 1 && i < n)
                .with_context(|| format!("--shard `{s}`: I/N with 0 <= I < N"))?;
            Some((i, n))
        }
    };
    let base = TrialConfig {
        predictors: load_config(a.config.as_deref())?,
        video: a.video,
        horizon_source: a.horizon,
        ..TrialConfig::default()
    };
    let threads = a.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let started = std::time::Instant::now();
    let spec = trial::SweepSpec {
        filters: names.clone(),
        latencies_ms: a.latency_ms.clone(),
        repeats: a.repeats,
        seed: a.seed,
        threads,
        shard,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        rrd_dir: a.rrd.clone(),
    };
    let (rows, all) = trial::sweep(&scene, &model, &base, &spec)?;
    let mode = match a.video {
        trial::VideoMode::State => "state mode: the displayed state crosses the emulated link as datagrams, without pixels",
        trial::VideoMode::Full => "full mode: every frame rendered, HEVC-encoded, carried, decoded and made into the VR view",
    };
    println!(
        "{} trials{} ({mode}) in {:.1} s on {threads} threads\n",
        all.len(),
        shard
            .map(|(i, n)| format!(", shard {i}/{n}"))
            .unwrap_or_default(),
        started.elapsed().as_secs_f64()
    );
    print!("{}", trial::thesis_tables(&rows));
    if let Some(out) = &a.out {
        let records: Vec<TrialRecord> = all.iter().map(TrialRecord::of).collect();
        write_trials(out, &rows, &records, a.repeats)?;
        // The angle traces of each predictor × latency's first trial (thesis figures 13–18).
        for run in all.iter().filter(|r| r.seed == a.seed) {
            let name = format!("angles_{}_{}ms.csv", run.filter, run.latency_ms);
            let mut csv = String::from("t,q1,q2,q3,shown_q1,shown_q2,shown_q3\n");
            for x in &run.result.angles {
                csv.push_str(&format!(
                    "{},{},{},{},{},{},{}\n",
                    x.t, x.hand[0], x.hand[1], x.hand[2], x.shown[0], x.shown[1], x.shown[2]
                ));
            }
            std::fs::write(out.join(&name), csv).with_context(|| format!("writing {name}"))?;
            let a = &run.result.angles;
            let series = evaluate::Series {
                latency_ms: run.latency_ms,
                segment: vec![0; a.len()],
                t: a.iter().map(|x| x.t).collect(),
                truth: a.iter().map(|x| x.hand).collect(),
                predicted: vec![("shown".into(), a.iter().map(|x| x.shown).collect())],
            };
            plot::plot_series(
                &series,
                0,
                usize::MAX,
                &[],
                &format!(
                    "trial {} at {} ms (seed {}): the operator's hand vs what the display showed",
                    run.filter, run.latency_ms, run.seed
                ),
                &out.join(name.replace(".csv", ".png")),
            )?;
        }
        println!("\nwrote {}", out.display());
    }
    Ok(())
}

/// Write a sweep's files: summary.json, summary.md, trials.csv, trials.json, the plot.
fn write_trials(
    out: &Path,
    rows: &[teletwin::trial::SweepRow],
    records: &[teletwin::trial::TrialRecord],
    repeats: usize,
) -> Result<()> {
    use teletwin::trial;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let f = File::create(out.join("summary.json")).context("creating summary.json")?;
    serde_json::to_writer_pretty(BufWriter::new(f), rows).context("writing summary.json")?;
    let f = File::create(out.join("trials.json")).context("creating trials.json")?;
    serde_json::to_writer_pretty(BufWriter::new(f), records).context("writing trials.json")?;
    std::fs::write(
        out.join("summary.md"),
        format!(
            "{}\nAll measures, per predictor × latency:\n\n{}",
            trial::thesis_tables(rows),
            trial::markdown_table(rows)
        ),
    )
    .context("writing summary.md")?;
    let mut csv = String::from("filter,latency_ms,seed,completion_ms,success,submovements,frames,frames_lost,rtt_ms,sse_deg2,compute_ms,drops,knocked_over,glass_to_glass_ms\n");
    for rec in records {
        let r = &rec.metrics;
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{:.1},{},{},{},{},{:.1}\n",
            rec.filter,
            rec.latency_ms,
            rec.seed,
            r.completion_s
                .map(|t| format!("{:.0}", t * 1e3))
                .unwrap_or_default(),
            r.success,
            r.submovements,
            r.frames,
            r.frames_lost,
            r.rtt_ms,
            r.sse_deg2,
            r.compute_ms,
            r.drops,
            r.knocked_over,
            r.glass_to_glass_ms
        ));
    }
    std::fs::write(out.join("trials.csv"), csv).context("writing trials.csv")?;
    let series: Vec<(String, f64, f64, f64)> = rows
        .iter()
        .map(|r| {
            (
                r.filter.clone(),
                r.latency_ms,
                r.completion_ms_mean,
                r.completion_ms_sd,
            )
        })
        .collect();
    plot::plot_completion(
        &series,
        &format!("pick-and-place completion time vs latency ({repeats} trials each)"),
        &out.join("completion_vs_latency.png"),
    )?;
    Ok(())
}

/// `teletwin trials merge`: the shards' trials.json files into one sweep's files.
fn merge_trials(m: &MergeArgs) -> Result<()> {
    use teletwin::trial::{self, TrialRecord};
    let mut records: Vec<TrialRecord> = Vec::new();
    for d in &m.dirs {
        let p = d.join("trials.json");
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        let mut r: Vec<TrialRecord> = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a trials.json of teletwin trials", p.display()))?;
        records.append(&mut r);
    }
    let mut seen = std::collections::HashSet::new();
    for r in &records {
        if !seen.insert((r.filter.clone(), r.latency_ms.to_bits(), r.seed)) {
            bail!(
                "trial {} at {} ms with seed {} is in more than one shard",
                r.filter,
                r.latency_ms,
                r.seed
            );
        }
    }
    let mut filters: Vec<String> = Vec::new();
    let mut latencies: Vec<f64> = Vec::new();
    for r in &records {
        if !filters.contains(&r.filter) {
            filters.push(r.filter.clone());
        }
        if !latencies.contains(&r.latency_ms) {
            latencies.push(r.latency_ms);
        }
    }
    latencies.sort_by(f64::total_cmp);
    // The sweep's own order (predictor, latency, seed), so that sums come out the same.
    let pos = |f: &str| filters.iter().position(|x| x == f).unwrap_or(usize::MAX);
    records.sort_by(|a, b| {
        (pos(&a.filter), a.latency_ms, a.seed)
            .partial_cmp(&(pos(&b.filter), b.latency_ms, b.seed))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let rows = trial::summarize(&records, &filters, &latencies);
    let repeats = rows.iter().map(|r| r.repeats).max().unwrap_or(0);
    println!("{} trials from {} shards\n", records.len(), m.dirs.len());
    print!("{}", trial::thesis_tables(&rows));
    write_trials(&m.out, &rows, &records, repeats)?;
    println!("\nwrote {}", m.out.display());
    Ok(())
}

fn haptics(a: HapticsArgs) -> Result<()> {
    use teletwin::haptics::openhaptics::OpenHaptics;
    use teletwin::haptics::replay::Replay;
    use teletwin::haptics::servo::ServoLoop;
    use teletwin::haptics::{ForceClamp, HapticDevice, Recorder};
    if !(a.duration.is_finite() && a.duration > 0.0 && a.rate_hz.is_finite() && a.rate_hz >= 1.0) {
        bail!("--duration must be > 0 and --rate-hz >= 1");
    }
    let device: Box<dyn HapticDevice> = if a.device == "omni" {
        let path = OpenHaptics::library_path(a.libhd.as_deref())?;
        Box::new(ForceClamp::new(OpenHaptics::open(&path)?))
    } else if a.device == "scripted" {
        use teletwin::haptics::operator::{OperatorConfig, Rehearsal};
        let scene = teletwin::sim::Scene::from_file(&a.scene)?;
        let model = teletwin::sim::Model::from_file(&scene.urdf_path())?;
        let config = OperatorConfig {
            seed: a.seed,
            ..Default::default()
        };
        let op = teletwin::trial::scripted_operator(&scene, &model, &config)?;
        println!(
            "scripted operator (seed {}): the task of {} in front of an ideal display",
            a.seed,
            a.scene.display()
        );
        Box::new(Rehearsal::new(op, 24.0))
    } else if let Some(file) = a.device.strip_prefix("replay:") {
        Box::new(Replay::from_file(Path::new(file))?)
    } else {
        bail!(
            "unknown --device `{}`: use `omni`, `scripted` or `replay:FILE`",
            a.device
        );
    };
    let caps = device.capabilities();
    if caps.force_output {
        println!(
            "{}: max force {:.2} N, continuous {:.2} N (every command is clamped to it), workspace {:?} m",
            device.name(),
            caps.max_force_n,
            caps.max_continuous_force_n,
            caps.workspace_m
        );
    } else {
        println!("{}: no force output", device.name());
    }
    let device: Box<dyn HapticDevice> = match &a.record {
        Some(path) => {
            let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
            Box::new(Recorder::new(device, BufWriter::new(f), path.clone()))
        }
        None => device,
    };
    let servo =
        ServoLoop::spawn(device, a.rate_hz, 4096, 0.05).context("starting the servo thread")?;
    let mut samples = 0usize;
    let mut last = None;
    let mut faults = Vec::new();
    while servo.now() < a.duration {
        std::thread::sleep(std::time::Duration::from_millis(20));
        let s = servo.drain_samples();
        samples += s.len();
        if let Some(x) = s.last() {
            last = Some(*x);
        }
        faults.extend(servo.drain_faults());
    }
    let elapsed = servo.now();
    let stats = servo.stop();
    println!(
        "servo loop: {} ticks in {:.3} s ({:.0} Hz, asked {:.0} Hz), {} samples, {} faults",
        stats.ticks,
        elapsed,
        stats.ticks as f64 / elapsed,
        a.rate_hz,
        samples,
        stats.faults
    );
    if let Some(s) = last {
        println!(
            "latest: device t {:.3} s, joints [{:.4} {:.4} {:.4}] rad, gimbal [{:.4} {:.4} {:.4}] rad, stylus [{:.4} {:.4} {:.4}] m, buttons {:#04b}",
            s.device_t, s.joints[0], s.joints[1], s.joints[2], s.gimbal[0], s.gimbal[1], s.gimbal[2], s.stylus_m[0], s.stylus_m[1], s.stylus_m[2], s.buttons
        );
    }
    for f in faults.iter().take(10) {
        println!("fault at {:.3} s: {}", f.t, f.message);
    }
    if let Some(p) = &a.record {
        println!("recorded to {}", p.display());
    }
    Ok(())
}

fn sim(a: SimArgs) -> Result<()> {
    use teletwin::sim::{script, Model, Scene, Twin};
    if !(a.settle_s.is_finite() && a.settle_s >= 0.0) {
        bail!("--settle-s must be >= 0");
    }
    let scene = Scene::from_file(&a.scene)?;
    let model = Model::from_file(&scene.urdf_path())?;
    let plan = script::Script::from_file(&a.script)?;
    let mut twin = Twin::new(&scene, &model)?;
    let start = std::time::Instant::now();
    let report = script::run(&mut twin, &scene, &plan, a.settle_s);
    let wall = start.elapsed().as_secs_f64();
    println!(
        "simulated {:.3} s at 1 kHz in {:.3} s of wall time ({:.0}x real time)",
        report.t_end,
        wall,
        report.t_end / wall.max(1e-9)
    );
    for e in &report.contacts {
        println!(
            "{:8.3} s  finger {} contact {} ({:.1} N)",
            e.t,
            e.finger,
            if e.started { "start" } else { "stop " },
            e.force_n
        );
    }
    for (t, g) in &report.grasps {
        println!("{t:8.3} s  grasp {}", if *g { "on" } else { "off" });
    }
    let o = report.object_m;
    println!("object at ({:.4}, {:.4}, {:.4}) m", o[0], o[1], o[2]);
    println!(
        "object {} the target region (centre {:?}, size {:?} m)",
        if report.in_target {
            "rests inside"
        } else {
            "is NOT inside"
        },
        scene.target.centre_xy_m,
        scene.target.size_xy_m
    );
    Ok(())
}

fn load_config(path: Option<&Path>) -> Result<PredictorConfig> {
    match path {
        None => Ok(PredictorConfig::default()),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Ok(PredictorConfig::from_toml(&text, &p.display().to_string())?)
        }
    }
}

fn predict(a: PredictArgs) -> Result<()> {
    let config = load_config(a.config.as_deref())?;
    if a.list {
        for n in filters::BASE_NAMES {
            println!("{n:<10} {}", filters::describe(n));
        }
        println!("sg-<name>  <name> smoothed by the 5-point quadratic Savitzky–Golay filter (thesis 3.4); slkf, sukf = sg-lkf, sg-ukf");
        println!("none       alias of hold");
        return Ok(());
    }
    if a.print_config {
        print!("{}", config.to_toml());
        return Ok(());
    }
    if !(a.fps > 0.0 && a.fps.is_finite()) {
        bail!("--fps must be > 0");
    }
    if a.latency_ms.iter().any(|l| !(l.is_finite() && *l >= 0.0)) {
        bail!("--latency-ms values must be >= 0");
    }
    let names = filters::parse_names(&a.filter)?;
    let opts = LoadOptions {
        max_gap_s: a.max_gap_ms / 1000.0,
        ..LoadOptions::default()
    };
    let mut evals: Vec<Evaluation> = Vec::new();
    for path in &a.trace {
        let raw = trace::load(path, a.format, &opts)?;
        let tr = raw.resample(a.fps)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| path.display().to_string());
        println!(
            "# {} ({}): {} samples, {:.1} s in {} segments ({} gaps split, {} samples left out); {} frames at {} fps",
            path.display(),
            raw.format,
            raw.len(),
            raw.duration(),
            raw.segments.len(),
            raw.gaps,
            raw.dropped,
            tr.len(),
            a.fps
        );
        let e = evaluate::evaluate(&tr, &name, &names, &config, &a.latency_ms, a.fps)?;
        evals.push(e);
    }
    let mut all_scores: Vec<evaluate::Score> =
        evals.iter().flat_map(|e| e.scores.clone()).collect();
    if evals.len() > 1 {
        all_scores.extend(evaluate::combine(&evals));
    }
    println!();
    print!("{}", evaluate::markdown_table(&all_scores));
    if let Some(out) = &a.out {
        write_outputs(out, &a, &evals, &all_scores, &config)?;
        println!("\nwrote {}", out.display());
    }
    Ok(())
}

fn write_outputs(
    out: &Path,
    a: &PredictArgs,
    evals: &[Evaluation],
    scores: &[evaluate::Score],
    config: &PredictorConfig,
) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let evaluated: Vec<String> = evals
        .first()
        .map(|e| e.scores.iter().map(|s| s.filter.clone()).collect())
        .unwrap_or_default();
    let shown: Vec<String> = match &a.plot_filters {
        Some(list) => filters::parse_names(list)?,
        None => {
            let preferred: Vec<String> = ["hold", "sg-lkf", "sg-ukf", "adaptive"]
                .iter()
                .map(|s| s.to_string())
                .filter(|n| evaluated.contains(n))
                .collect();
            if preferred.len() >= 2 {
                preferred
            } else {
                let mut first: Vec<String> = Vec::new();
                for n in &evaluated {
                    if !first.contains(n) && first.len() < 6 {
                        first.push(n.clone());
                    }
                }
                first
            }
        }
    };
    let summary = out.join("summary.json");
    let f = File::create(&summary).with_context(|| format!("creating {}", summary.display()))?;
    serde_json::to_writer_pretty(BufWriter::new(f), scores)
        .with_context(|| format!("writing {}", summary.display()))?;
    let cfg = out.join("config.toml");
    std::fs::write(&cfg, config.to_toml()).with_context(|| format!("writing {}", cfg.display()))?;
    let table = out.join("summary.md");
    std::fs::write(&table, evaluate::markdown_table(scores))
        .with_context(|| format!("writing {}", table.display()))?;
    for e in evals {
        for s in &e.series {
            let stem = format!("{}_{}ms", e.trace, s.latency_ms);
            let csv = out.join(format!("predictions_{stem}.csv"));
            let f = File::create(&csv).with_context(|| format!("creating {}", csv.display()))?;
            let mut w = BufWriter::new(f);
            evaluate::write_series_csv(s, &mut w)
                .with_context(|| format!("writing {}", csv.display()))?;
            w.flush()
                .with_context(|| format!("writing {}", csv.display()))?;
            // Plot the longest segment, as the thesis plotted one continuous stretch.
            let segment = longest_segment(s);
            let png = out.join(format!("angles_{stem}.png"));
            let title = format!(
                "{}: true vs predicted angles, {} ms latency ({} frames at {} fps)",
                e.trace,
                s.latency_ms,
                filters::latency_frames(s.latency_ms, a.fps),
                a.fps
            );
            plot::plot_series(s, segment, a.plot_frames, &shown, &title, &png)?;
        }
    }
    Ok(())
}

fn longest_segment(s: &evaluate::Series) -> usize {
    let mut best = (0, 0);
    let mut k = 0;
    while k < s.segment.len() {
        let seg = s.segment[k];
        let start = k;
        while k < s.segment.len() && s.segment[k] == seg {
            k += 1;
        }
        if k - start > best.1 {
            best = (seg, k - start);
        }
    }
    best.0
}

fn video_setup(
    v: &VideoArgs,
) -> Result<(
    teletwin::sim::Scene,
    teletwin::sim::Model,
    teletwin::video::site::RemoteConfig,
)> {
    use teletwin::video::run::codec_for;
    if !(v.duration.is_finite() && v.duration > 0.0) {
        bail!("--duration must be > 0");
    }
    let scene = teletwin::sim::Scene::from_file(&v.scene)?;
    let model = teletwin::sim::Model::from_file(&scene.urdf_path())?;
    let codec = teletwin::video::codec::CodecConfig {
        bitrate_kbps: v.bitrate_kbps,
        keyint: v.keyint,
        intra_refresh: v.intra_refresh,
        ..codec_for(&scene)
    };
    codec.validate()?;
    let remote = teletwin::video::site::RemoteConfig {
        video: (!v.state_only).then_some(codec),
        ..Default::default()
    };
    Ok((scene, model, remote))
}

fn operator_setup(
    side: &OperatorSide,
    video: &VideoArgs,
    scene: &teletwin::sim::Scene,
    model: &teletwin::sim::Model,
) -> Result<(
    teletwin::video::site::OperatorConfig,
    teletwin::video::run::OperatorDevice,
)> {
    use teletwin::haptics::openhaptics::OpenHaptics;
    use teletwin::haptics::replay::Replay;
    use teletwin::haptics::ForceClamp;
    use teletwin::video::run::OperatorDevice;
    if !(side.latency_ms.is_finite() && side.latency_ms >= 0.0) {
        bail!("--latency-ms must be >= 0");
    }
    let device = if side.operator == "scripted" {
        OperatorDevice::scripted(scene, model, side.seed)?
    } else if side.operator == "omni" {
        let path = OpenHaptics::library_path(side.libhd.as_deref())?;
        OperatorDevice::Device(Box::new(ForceClamp::new(OpenHaptics::open(&path)?)))
    } else if let Some(file) = side.operator.strip_prefix("replay:") {
        OperatorDevice::Device(Box::new(Replay::from_file(Path::new(file))?))
    } else {
        bail!(
            "unknown --operator `{}`: use `scripted`, `omni` or `replay:FILE`",
            side.operator
        );
    };
    let config = teletwin::video::site::OperatorConfig {
        filter: side.filter.clone(),
        horizon_s: filters::Horizon::from_latency_ms(side.latency_ms, 24.0).seconds(),
        horizon_source: side.horizon,
        video: !video.state_only,
        ..Default::default()
    };
    Ok((config, device))
}

fn remote(a: RemoteArgs) -> Result<()> {
    use teletwin::video::run;
    let (scene, model, config) = video_setup(&a.video)?;
    let key = run::session_key(&a.key_file, true)?;
    let transport = run::listen(&a.listen)?;
    run::stop_on_ctrl_c()?;
    println!(
        "remote site listening on {} (session key {}) for {} s",
        transport.local_addr()?,
        a.key_file.display(),
        a.video.duration
    );
    let report = run::run_remote(
        &scene,
        &model,
        &config,
        transport,
        &key,
        a.save_video.as_deref(),
        a.video.duration,
        std::time::Instant::now,
        None,
    )?;
    println!("{report}");
    if let Some(p) = &a.save_video {
        println!("wrote {} (HEVC Annex B)", p.display());
    }
    Ok(())
}

fn operator(a: OperatorArgs) -> Result<()> {
    use teletwin::video::run;
    let (scene, model, _) = video_setup(&a.video)?;
    let (config, device) = operator_setup(&a.side, &a.video, &scene, &model)?;
    let key = run::session_key(&a.key_file, false)?;
    let transport = run::connect(&a.connect)?;
    run::stop_on_ctrl_c()?;
    println!(
        "operator site sending to {} ({}, predictor {}, horizon {:.0} ms) for {} s",
        a.connect,
        a.side.operator,
        config.filter,
        config.horizon_s * 1e3,
        a.video.duration
    );
    let report = run::run_operator(
        &config,
        device,
        transport,
        &key,
        a.video.duration,
        std::time::Instant::now,
        run::Outputs {
            save_frame: a.save_frame.clone(),
            vr: vr_output(&a.side)?,
            record: None,
            telemetry: None,
        },
    )?;
    println!("{report}");
    if let Some(p) = &a.save_frame {
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn stream(a: StreamArgs) -> Result<()> {
    use teletwin::video::link::NetemConfig;
    use teletwin::video::run;
    let (scene, model, remote) = video_setup(&a.video)?;
    let (config, device) = operator_setup(&a.side, &a.video, &scene, &model)?;
    let link = |seed: u64| NetemConfig {
        delay_ms: a.side.latency_ms / 2.0,
        jitter_ms: a.jitter_ms,
        loss: a.loss,
        rate_bps: a.rate_kbps * 1000.0,
        seed,
        ..Default::default()
    };
    let (up, down) = (link(1), link(2));
    up.validate()?;
    let record = match &a.record {
        Some(p) => {
            let f = File::create(p).with_context(|| format!("creating {}", p.display()))?;
            Some(teletwin::haptics::TraceWriter::new(
                BufWriter::new(f),
                p.clone(),
            ))
        }
        None => None,
    };
    let sink = match (&a.rerun, &a.rrd) {
        (Some(url), _) => Some(teletwin::telemetry::Sink::Viewer(url.clone())),
        (None, Some(p)) => Some(teletwin::telemetry::Sink::File(p.clone())),
        (None, None) => None,
    };
    let telemetry = sink
        .map(|sink| {
            teletwin::telemetry::Telemetry::open(
                &sink,
                &format!(
                    "{} {} ms {}",
                    a.side.operator, a.side.latency_ms, a.side.filter
                ),
                &scene,
                &model,
                teletwin::telemetry::TelemetryConfig {
                    rate_hz: a.rerun_rate_hz,
                    ..Default::default()
                },
            )
        })
        .transpose()?;
    run::stop_on_ctrl_c()?;
    println!(
        "both sites in one process, {} ms round trip emulated (jitter {} ms, loss {}), for {} s",
        a.side.latency_ms, a.jitter_ms, a.loss, a.video.duration
    );
    if let Some(t) = &telemetry {
        println!("Rerun: logging to {}", t.sink());
    }
    let (r, o) = run::run_stream(
        &scene,
        &model,
        &remote,
        &config,
        device,
        &up,
        &down,
        a.save_video.as_deref(),
        a.video.duration,
        run::Outputs {
            save_frame: None,
            vr: vr_output(&a.side)?,
            record,
            telemetry: telemetry.clone(),
        },
    )?;
    println!("{r}\n{o}");
    if let Some(t) = &telemetry {
        // A file that cannot be completed is an error; a viewer that went away during the
        // session is told about, and the session's results stand.
        match (t.finish(), t.sink()) {
            (Err(e), teletwin::telemetry::Sink::File(_)) => return Err(e.into()),
            (Err(e), _) => eprintln!("warning: {e}"),
            (Ok(()), _) => {}
        }
        match t.sink() {
            teletwin::telemetry::Sink::File(p) => {
                println!(
                    "Rerun recording: {} (open it with `rerun {}`)",
                    p.display(),
                    p.display()
                )
            }
            s => println!("Rerun: streamed to the {s}"),
        }
    }
    if let Some(p) = &a.record {
        println!("recorded the device to {}", p.display());
    }
    Ok(())
}

fn bench(a: BenchArgs) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    match a.what.as_str() {
        "video" => bench_video(a),
        "vr" => bench_vr(a),
        "trials" => bench_trials(a),
        other => bail!("unknown benchmark `{other}`: use `video`, `vr` or `trials`"),
    }
}

fn bench_trials(a: BenchArgs) -> Result<()> {
    use teletwin::trial::{run_trial, TrialConfig, VideoMode};
    let (scene, model, _) = video_setup(&a.video)?;
    println!(
        "| mode | latency | predictor | sim time (s) | wall time (s) | faster than real time |"
    );
    println!("|---|---:|---|---:|---:|---:|");
    for video in [VideoMode::State, VideoMode::Full] {
        for (latency_ms, filter) in [(0.0, "hold"), (200.0, "sg-lkf"), (800.0, "adaptive")] {
            let cfg = TrialConfig {
                latency_ms,
                filter: filter.into(),
                video,
                ..Default::default()
            };
            let started = std::time::Instant::now();
            let r = run_trial(&scene, &model, &cfg)?;
            let wall = started.elapsed().as_secs_f64();
            let sim = r.metrics.completion_s.unwrap_or(cfg.timeout_s);
            println!(
                "| {video:?} | {latency_ms} ms | {filter} | {sim:.2} | {wall:.3} | {:.0}× |",
                sim / wall
            );
        }
    }
    Ok(())
}

fn bench_vr(a: BenchArgs) -> Result<()> {
    use teletwin::video::render::{Poses, Renderer};
    use teletwin::video::source::VideoSource;
    let (scene, model, _) = video_setup(&a.video)?;
    // Frames of the twin as the operator would see them: rendered over the background.
    let mut twin = teletwin::sim::Twin::new(&scene, &model)?;
    let mut r = Renderer::new(&scene, &model, scene.camera.width, scene.camera.height)?;
    r.set_background(VideoSource::open(&scene.background_source())?.frame());
    let mut frames = Vec::new();
    for k in 0..24 {
        twin.set_arm_targets(&[0.6 * (k as f64 / 4.0).sin(), 0.9, -1.6]);
        for _ in 0..42 {
            twin.step();
        }
        frames.push(r.render(&Poses::of(&twin, &model))?);
    }
    let b = teletwin::vr::bench(&frames, a.frames, 5, 5.0)?;
    println!(
        "VR stage, {} frames of {}×{} → {}×{} (stereo + Cardboard v1 correction, JPEG quality 80):",
        b.frames, b.input.0, b.input.1, b.output.0, b.output.1
    );
    println!("| stage | median (ms) | p95 (ms) |\n|---|---:|---:|");
    println!(
        "| stereo + distortion (one remap) | {:.2} | {:.2} |",
        b.remap_ms.0, b.remap_ms.1
    );
    println!(
        "| whole stage (remap + JPEG) | {:.2} | {:.2} |",
        b.total_ms.0, b.total_ms.1
    );
    println!(
        "JPEG {:.0} bytes; server: {:.1} fps published, {} clients received {:.1}–{:.1} fps each",
        b.jpeg_bytes, b.published_fps, b.clients, b.client_fps.0, b.client_fps.1
    );
    Ok(())
}

fn bench_video(a: BenchArgs) -> Result<()> {
    let (scene, model, remote) = video_setup(&a.video)?;
    let Some(codec) = remote.video else {
        bail!("--state-only has no video to measure");
    };
    let r = teletwin::video::run::bench_video(&scene, &model, &codec, a.frames)?;
    println!("{r}");
    Ok(())
}

fn vr(a: VrArgs) -> Result<()> {
    use teletwin::video::source::VideoSource;
    use teletwin::vr::lens::{LensConfig, Shift};
    use teletwin::vr::server::MjpegServer;
    use teletwin::vr::VrView;
    if !(a.fps.is_finite() && a.fps > 0.0 && a.fps <= 120.0) {
        bail!("--fps must be in (0, 120]");
    }
    let k: Vec<f64> =
        a.k.split(',')
            .map(|v| v.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("--k `{}`: two numbers, k1,k2", a.k))?;
    let [k1, k2] = k[..] else {
        bail!("--k `{}`: two numbers, k1,k2", a.k);
    };
    let shift = match a.ipd_mm {
        Some(ipd_mm) => Shift::Geometry {
            ipd_mm,
            screen_width_mm: a.screen_width_mm,
        },
        None => Shift::Cut(a.cut),
    };
    let config = LensConfig {
        shift,
        k1,
        k2,
        ..Default::default()
    };
    let mut source = VideoSource::open(&a.input)?;
    let mut view = VrView::new(&config, a.quality)?;
    let server = MjpegServer::start(&a.serve)?;
    let local = server.addr();
    println!(
        "serving the Cardboard view of {} on http://{local}/",
        a.input
    );
    if local.ip().is_loopback() {
        println!("(this machine only; pass --serve 0.0.0.0:8080 to reach it from a phone)");
    }
    teletwin::video::run::stop_on_ctrl_c()?;
    let start = std::time::Instant::now();
    let period = std::time::Duration::from_secs_f64(1.0 / a.fps);
    let mut next = start;
    loop {
        if a.duration
            .is_some_and(|d| start.elapsed().as_secs_f64() >= d)
            || teletwin::video::run::STOP.load(std::sync::atomic::Ordering::SeqCst)
        {
            break;
        }
        let frame = if source.is_live() {
            view.process(source.next_frame()?)?
        } else {
            view.process(source.frame())?
        };
        server.publish(frame, None);
        next += period;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    let s = server.stats();
    println!(
        "published {} frames, served {} parts, {} clients at the end",
        s.frames_published, s.frames_served, s.clients
    );
    Ok(())
}

fn vr_output(
    side: &OperatorSide,
) -> Result<Option<(teletwin::vr::VrView, teletwin::vr::server::MjpegServer)>> {
    let Some(addr) = &side.vr else {
        return Ok(None);
    };
    let view = teletwin::vr::VrView::new(&Default::default(), 80)?;
    let server = teletwin::vr::server::MjpegServer::start(addr)?;
    println!("Cardboard view on http://{}/", server.addr());
    Ok(Some((view, server)))
}
