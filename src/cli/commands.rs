//! Each command's handler: check the arguments, call the library, print what it did.

use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};

use super::args::*;
use teletwin::filters::{self, PredictorConfig};
use teletwin::haptics::browser::BrowserInput;
use teletwin::net::handshake::Keying;
use teletwin::net::transport::{NetemConfig, UdpTransport};
use teletwin::session::live::{self, Outputs};
use teletwin::session::robot::RobotSpec;
use teletwin::session::station::{OperatorDevice, StationOptions, StationParts};
use teletwin::session::{OperatorSiteConfig, RemoteSiteConfig};
use teletwin::sim::reality::Reality;
use teletwin::sim::{Model, Scene};
use teletwin::telemetry::{OperatorProbe, RemoteProbe, Sink, Telemetry, TelemetryConfig};
use teletwin::trace::{self, LoadOptions};
use teletwin::trial::{self, TrialConfig, TrialRecord, VideoMode};
use teletwin::{bench as benches, evaluate};

fn load_scene(path: &Path) -> Result<(Scene, Model)> {
    let scene = Scene::from_file(path)?;
    let model = scene.model()?;
    for n in &model.notes {
        eprintln!("note: {}: {n}", scene.urdf_path().display());
    }
    for j in scene.free_joints(&model) {
        eprintln!(
            "warning: {}: joint `{j}` moves freely: it is neither servoed (`[arm] joints`) nor the gripper (`gripper_joint` = `{}`) nor mimics one; make it `fixed` in the URDF, or give it `<mimic joint=\"{}\"/>` if it is a finger",
            path.display(),
            scene.arm.gripper_joint,
            scene.arm.gripper_joint
        );
    }
    Ok((scene, model))
}

fn load_config(path: Option<&Path>) -> Result<PredictorConfig> {
    let Some(p) = path else {
        return Ok(PredictorConfig::default());
    };
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    Ok(PredictorConfig::from_toml(&text, &p.display().to_string())?)
}

/// The command line after the program name, without the flags named (and their values, as
/// `--flag value` or `--flag=value`).
fn args_without(flags: &[&str]) -> Vec<String> {
    let mut out = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if flags.contains(&a.as_str()) {
            args.next();
        } else if !flags.iter().any(|f| a.starts_with(&format!("{f}="))) {
            out.push(a);
        }
    }
    out
}

/// `teletwin trials --slurm N`: the sweep as a job array and a merge job.
fn trials_slurm(a: &TrialsArgs, shards: usize, out: &Path) -> Result<()> {
    let args = args_without(&[
        "--slurm",
        "--out",
        "--partition",
        "--account",
        "--time",
        "--cpus-per-task",
    ]);
    let options = trial::slurm::SlurmOptions {
        partition: a.partition.clone(),
        account: a.account.clone(),
        time: a.time.clone(),
        cpus_per_task: a.cpus_per_task,
    };
    let exe = std::env::current_exe().context("finding the teletwin executable")?;
    let cwd = std::env::current_dir().context("the working folder")?;
    let s = trial::slurm::submit(&exe, args, shards, out, &cwd, options)?;
    println!(
        "submitted {} shards as job array {} and the merge as job {} (runs when every shard succeeded)
         shards write to {}/shards/, logs to {}/slurm/; `teletwin trials status {}` shows where they stand,          `teletwin trials resume {}` submits failed ones again",
        s.shards.len(), s.array, s.merge, out.display(), out.display(), out.display(), out.display()
    );
    Ok(())
}

pub(crate) fn trials(a: TrialsArgs) -> Result<()> {
    match &a.action {
        Some(TrialsAction::Status(d)) => {
            let states = trial::slurm::status(&d.dir)?;
            let done = states
                .iter()
                .filter(|(_, s)| matches!(s, trial::slurm::ShardState::Done { .. }))
                .count();
            for (i, s) in &states {
                println!("shard {i}: {s}");
            }
            println!("{done} of {} shards done", states.len());
            return Ok(());
        }
        Some(TrialsAction::Resume(d)) => {
            match trial::slurm::resume(&d.dir)? {
                Some(s) => println!(
                    "submitted shards {:?} again as job array {}, and the merge as job {}",
                    s.shards, s.array, s.merge
                ),
                None => println!("no shard failed: nothing to submit"),
            }
            return Ok(());
        }
        _ => {}
    }
    if let (Some(n), Some(out)) = (a.slurm, &a.out) {
        return trials_slurm(&a, n, out);
    }
    if let Some(TrialsAction::Merge(m)) = &a.action {
        let merged = trial::report::merge(&m.dirs)?;
        println!(
            "{} trials from {} shards\n",
            merged.records.len(),
            m.dirs.len()
        );
        print!("{}", trial::report::thesis_tables(&merged.rows));
        trial::report::write_sweep(&m.out, &merged.rows, &merged.records, merged.repeats)?;
        println!("\nwrote {}", m.out.display());
        return Ok(());
    }
    let (scene, model) = load_scene(&a.scene)?;
    if a.repeats == 0 || a.latency_ms.iter().any(|l| !(l.is_finite() && *l >= 0.0)) {
        bail!("--repeats must be >= 1 and --latency-ms values >= 0");
    }
    let shard = a
        .shard
        .as_deref()
        .map(|s| {
            s.split_once('/')
                .and_then(|(i, n)| Some((i.parse::<usize>().ok()?, n.parse::<usize>().ok()?)))
                .filter(|(i, n)| *n >= 1 && i < n)
                .with_context(|| format!("--shard `{s}`: I/N with 0 <= I < N"))
        })
        .transpose()?;
    let video: VideoMode = a.video.into();
    let (keyint, intra_refresh) = a.recovery.keyint_and_refresh(
        teletwin::media::codec::CodecConfig::default().keyint,
        TRIAL_REFRESH_FRAMES,
    );
    let base = TrialConfig {
        predictors: load_config(a.config.as_deref())?,
        operator: a.model.config(a.seed)?,
        video,
        horizon_source: a.horizon.into(),
        push: a.push.as_deref().map(parse_push).transpose()?,
        network: lossy_link(a.jitter_ms, a.loss, a.burst)?,
        fec: a.fec,
        nack: !a.no_nack,
        recovery: a.recovery.recovery(TRIAL_REFRESH_FRAMES),
        codec: teletwin::media::codec::CodecConfig {
            keyint,
            intra_refresh,
            ..Default::default()
        },
        ..TrialConfig::default()
    };
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let started = std::time::Instant::now();
    let realities = a
        .reality
        .iter()
        .map(|spec| Ok(Reality::named_in(spec, &scene, &a.scene)?))
        .collect::<Result<Vec<_>>>()?;
    let spec = trial::SweepSpec {
        realities,
        displays: a.display.iter().map(|&d| d.into()).collect(),
        filters: filters::parse_names(&a.filter)?,
        latencies_ms: a.latency_ms.clone(),
        repeats: a.repeats,
        seed: a.seed,
        threads,
        shard,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        rrd_dir: a.rrd.clone(),
    };
    let (rows, all) = if a.ros2 {
        let graph = teletwin::ros2::Graph {
            discovery: teletwin::ros2::Discovery::Localhost,
            ..a.ros2_topics.graph(&scene.ros2)?
        };
        println!(
            "over ROS 2: the twin as a ROS 2 robot on domain {}, driven over DDS, in real time\n",
            graph.domain
        );
        let topics = a.ros2_topics.topics(&scene.ros2);
        trial::sweep::sweep_ros2(&scene, &model, &base, &spec, graph, &topics)?
    } else {
        trial::sweep(&scene, &model, &base, &spec)?
    };
    let mode = match video {
        VideoMode::State => "state mode: the displayed state crosses the emulated link as datagrams, without pixels",
        VideoMode::Full => "full mode: every frame rendered, HEVC-encoded, carried, decoded and made into the VR view",
    };
    let shard_text = shard
        .map(|(i, n)| format!(", shard {i}/{n}"))
        .unwrap_or_default();
    let secs = started.elapsed().as_secs_f64();
    println!(
        "{} trials{shard_text} ({mode}) in {secs:.1} s on {threads} threads\n",
        all.len()
    );
    print!("{}", trial::report::thesis_tables(&rows));
    if let Some(out) = &a.out {
        let records: Vec<TrialRecord> = all.iter().map(TrialRecord::of).collect();
        trial::report::write_sweep(out, &rows, &records, a.repeats)?;
        for run in all.iter().filter(|r| r.seed == a.seed) {
            trial::report::write_angles(out, run)?;
        }
        if let Some((shard, of)) = shard {
            // Last: the mark says the shard's folder is whole.
            let mark = trial::report::ShardMark {
                shard,
                of,
                sweep: trial::sweep::sweep_id(&base, &spec) + if a.ros2 { "+ros2" } else { "" },
                trials: records.len(),
            };
            trial::report::write_shard_mark(out, &mark)?;
        }
        println!("\nwrote {}", out.display());
    }
    Ok(())
}

/// The intra-refresh period of trials with `--recovery refresh`, frames.
const TRIAL_REFRESH_FRAMES: u32 = 12;

/// The rest of a trial's link: jitter, and loss independent (`burst` 1) or in bursts.
fn lossy_link(jitter_ms: f64, loss: f64, burst: f64) -> Result<NetemConfig> {
    let n = NetemConfig {
        jitter_ms,
        ..Default::default()
    };
    n.with_loss(loss, burst)
        .with_context(|| format!("--loss {loss} --burst {burst}"))
}

/// `T:IX,IY,IZ` → a push at T s with that impulse.
fn parse_push(s: &str) -> Result<trial::Push> {
    let bad =
        || anyhow::anyhow!("--push `{s}`: expected T:IX,IY,IZ (seconds, N·s), e.g. 1.0:0,0.004,0");
    let (t, i) = s.split_once(':').ok_or_else(bad)?;
    let at_s: f64 = t.trim().parse().map_err(|_| bad())?;
    let v: Vec<f64> = i
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| bad())?;
    let ok = at_s.is_finite() && at_s >= 0.0 && v.len() == 3 && v.iter().all(|x| x.is_finite());
    if !ok {
        return Err(bad());
    }
    Ok(trial::Push {
        at_s,
        impulse_ns: [v[0], v[1], v[2]],
    })
}

pub(crate) fn haptics(a: HapticsArgs) -> Result<()> {
    use teletwin::haptics::{HapticDevice, Recorder};
    if !(a.duration.is_finite() && a.duration > 0.0 && a.rate_hz.is_finite() && a.rate_hz >= 1.0) {
        bail!("--duration must be > 0 and --rate-hz >= 1");
    }
    // A rate device's hand starts where the scene's arm home puts it.
    let home = match a.device {
        teletwin::haptics::DeviceSpec::Gamepad(..)
        | teletwin::haptics::DeviceSpec::SpaceMouse(_) => {
            let (scene, model) = load_scene(&a.scene)?;
            teletwin::sim::drive::Drive::new(&scene, &model)?.home_view()
        }
        _ => [0.0; 3],
    };
    let device: Box<dyn HapticDevice> = match a.device.open(a.libhd.as_deref(), home)? {
        Some(d) => d,
        None => {
            use teletwin::human::operator::Rehearsal;
            let (scene, model) = load_scene(&a.scene)?;
            let config = a.model.config(a.seed)?;
            let op = teletwin::human::task::scripted_operator(&scene, &model, &config)?;
            let scene_name = a.scene.display();
            println!("scripted operator (seed {}): the task of {scene_name} in front of an ideal display", a.seed);
            Box::new(Rehearsal::new(op, 24.0))
        }
    };
    let caps = device.capabilities();
    if caps.force_output {
        println!(
            "{}: max force {:.2} N, continuous {:.2} N (every command is clamped to it), workspace {:?} m",
            device.name(), caps.max_force_n, caps.max_continuous_force_n, caps.workspace_m
        );
    } else if caps.max_continuous_force_n > 0.0 {
        println!(
            "{}: no force output (contact vibration as rumble, full at {:.2} N)",
            device.name(),
            caps.max_continuous_force_n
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
    let m = teletwin::haptics::servo::monitor(device, a.rate_hz, a.duration)
        .context("starting the servo thread")?;
    println!(
        "servo loop: {} ticks in {:.3} s ({:.0} Hz, asked {:.0} Hz), {} samples, {} faults",
        m.stats.ticks,
        m.seconds,
        m.stats.ticks as f64 / m.seconds,
        a.rate_hz,
        m.samples,
        m.stats.faults
    );
    if let Some(s) = m.last {
        println!(
            "latest: device t {:.3} s, joints [{:.4} {:.4} {:.4}] rad, gimbal [{:.4} {:.4} {:.4}] rad, stylus [{:.4} {:.4} {:.4}] m, buttons {:#04b}",
            s.device_t, s.joints[0], s.joints[1], s.joints[2], s.gimbal[0], s.gimbal[1], s.gimbal[2], s.stylus_m[0], s.stylus_m[1], s.stylus_m[2], s.buttons
        );
    }
    for f in &m.faults {
        println!("fault at {:.3} s: {}", f.t, f.message);
    }
    if let Some(p) = &a.record {
        println!("recorded to {}", p.display());
    }
    Ok(())
}

pub(crate) fn sim(a: SimArgs) -> Result<()> {
    use teletwin::sim::{script, Twin};
    if !(a.settle_s.is_finite() && a.settle_s >= 0.0) {
        bail!("--settle-s must be >= 0");
    }
    let (scene, model) = load_scene(&a.scene)?;
    if scene.mapping.is_none() {
        bail!(
            "{}: a script's rows give three arm joint angles, for a scene with a joint `[mapping]`; \
             this arm has {} joints driven by `[cartesian]` (run `teletwin trials` or `teletwin run` on it)",
            a.scene.display(),
            scene.arm.joints.len()
        );
    }
    let plan = script::Script::from_file(&a.script)?;
    let mut twin = Twin::new(&scene, &model)?;
    let start = std::time::Instant::now();
    let r = script::run(&mut twin, &scene, &plan, a.settle_s);
    let wall = start.elapsed().as_secs_f64();
    let speed = r.t_end / wall.max(1e-9);
    println!(
        "simulated {:.3} s at 1 kHz in {wall:.3} s of wall time ({}x real time)",
        r.t_end,
        teletwin::text::two_significant(speed)
    );
    for e in &r.contacts {
        let what = if e.started { "start" } else { "stop " };
        println!(
            "{:8.3} s  finger {} contact {what} ({:.1} N)",
            e.t, e.finger, e.force_n
        );
    }
    for (t, g) in &r.grasps {
        println!("{t:8.3} s  grasp {}", if *g { "on" } else { "off" });
    }
    let o = r.object_m;
    println!("object at ({:.4}, {:.4}, {:.4}) m", o[0], o[1], o[2]);
    let inside = if r.in_target {
        "rests inside"
    } else {
        "is NOT inside"
    };
    let tg = &scene.target;
    println!(
        "object {inside} the target region (centre {:?}, size {:?} m)",
        tg.centre_xy_m, tg.size_xy_m
    );
    Ok(())
}

/// A trace's gap-free segments, as plain angle runs (what a model learns from).
fn angle_runs(tr: &trace::Trace) -> Vec<Vec<filters::Angles>> {
    tr.segments
        .iter()
        .map(|s| s.samples.iter().map(|x| x.q).collect())
        .collect()
}

fn fingerprint_of(runs: &[Vec<filters::Angles>]) -> u64 {
    let v: Vec<&[filters::Angles]> = runs.iter().map(|r| r.as_slice()).collect();
    filters::ar::fingerprint(&v)
}

/// The traces' angle runs as one list of segments, and each trace's fingerprint.
fn training_set<'a>(
    runs: &[&'a Vec<Vec<filters::Angles>>],
) -> (Vec<&'a [filters::Angles]>, Vec<u64>) {
    let segs = runs
        .iter()
        .flat_map(|t| t.iter().map(|s| s.as_slice()))
        .collect();
    (segs, runs.iter().map(|t| fingerprint_of(t)).collect())
}

/// Learn the `ar` model from `runs` (the traces' angle runs) with `lambda`.
fn train_ar(
    runs: &[&Vec<Vec<filters::Angles>>],
    fps: f64,
    lambda: f64,
) -> Result<filters::ar::ArModel> {
    let (segs, prints) = training_set(runs);
    filters::ar::train(&segs, fps, lambda, &prints).map_err(|e| anyhow::anyhow!("training ar: {e}"))
}

/// Learn the `nn` model from `runs` (the traces' angle runs).
fn train_nn(
    runs: &[&Vec<Vec<filters::Angles>>],
    fps: f64,
    config: &filters::nn::TrainConfig,
) -> Result<filters::nn::NnModel> {
    let (segs, prints) = training_set(runs);
    filters::nn::train(&segs, fps, &prints, config).map_err(|e| anyhow::anyhow!("training nn: {e}"))
}

pub(crate) fn train(a: TrainArgs) -> Result<()> {
    let filter = a.filter.trim();
    if filter != "ar" && filter != "nn" {
        bail!("--filter {}: `ar` and `nn` are trained", a.filter);
    }
    if a.steps == 0 {
        bail!("--steps must be at least 1");
    }
    if !(a.fps > 0.0 && a.fps.is_finite() && a.lambda.is_finite() && a.lambda >= 0.0) {
        bail!("--fps must be > 0 and --lambda >= 0");
    }
    let opts = LoadOptions {
        max_gap_s: a.max_gap_ms / 1000.0,
        ..LoadOptions::default()
    };
    let mut runs = Vec::new();
    let mut names = Vec::new();
    for path in &a.trace {
        let tr = trace::load(path, a.format.into(), &opts)?.resample(a.fps)?;
        runs.push(angle_runs(&tr));
        names.push(path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        ));
    }
    let refs: Vec<&Vec<Vec<filters::Angles>>> = runs.iter().collect();
    let traces: String = names.iter().map(|n| format!(" --trace {n}")).collect();
    let (body, header, rows) = if filter == "ar" {
        let model = train_ar(&refs, a.fps, a.lambda)?;
        #[derive(serde::Serialize)]
        struct File<'a> {
            ar: &'a filters::ar::ArModel,
        }
        let header = format!(
            "# The `ar` predictor's model (src/filters/ar.rs): ridge regression of the displacement\n\
             # 1-{} frames ahead on the last {} displacements, per joint, at {} fps, lambda {}.\n\
             # Trained on {} rows from: {}.\n\
             # Made by: teletwin train --filter ar{traces} --out FILE\n",
            filters::ar::HORIZONS,
            filters::ar::WINDOW,
            a.fps,
            a.lambda,
            model.rows,
            names.join(", "),
        );
        let body = toml::to_string(&File { ar: &model }).context("writing the model")?;
        (body, header, model.rows)
    } else {
        let config = filters::nn::TrainConfig {
            steps: a.steps,
            seed: a.seed,
            ..Default::default()
        };
        let started = std::time::Instant::now();
        let model = train_nn(&refs, a.fps, &config)?;
        #[derive(serde::Serialize)]
        struct File<'a> {
            nn: &'a filters::nn::NnModel,
        }
        let header = format!(
            "# The `nn` predictor's model (src/filters/nn.rs): the ar model's linear map plus {} tanh\n\
             # units, the displacement 1-{} frames ahead from the last {} displacements, per joint, at\n\
             # {} fps; candle, AdamW, {} steps of {} rows, seed {}.\n\
             # Trained on {} rows from: {}.\n\
             # Made by: teletwin train --filter nn --steps {} --seed {}{traces} --out FILE\n",
            filters::nn::HIDDEN,
            filters::ar::HORIZONS,
            filters::ar::WINDOW,
            a.fps,
            a.steps,
            filters::nn::BATCH,
            a.seed,
            model.rows,
            names.join(", "),
            a.steps,
            a.seed,
        );
        println!("trained in {:.1} s", started.elapsed().as_secs_f64());
        let body = toml::to_string(&File { nn: &model }).context("writing the model")?;
        (body, header, model.rows)
    };
    std::fs::write(&a.out, header + &body)
        .with_context(|| format!("writing {}", a.out.display()))?;
    println!(
        "trained {filter} on {rows} rows of {} traces; wrote {}",
        names.len(),
        a.out.display()
    );
    Ok(())
}

pub(crate) fn predict(a: PredictArgs) -> Result<()> {
    let mut config = load_config(a.config.as_deref())?;
    if let Some(m) = &a.model {
        let file = load_config(Some(m))?;
        config.ar = file.ar;
        config.nn = file.nn;
    }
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
    if !(a.fps > 0.0 && a.fps.is_finite())
        || a.latency_ms.iter().any(|l| !(l.is_finite() && *l >= 0.0))
    {
        bail!("--fps must be > 0 and --latency-ms values >= 0");
    }
    let names = filters::parse_names(&a.filter)?;
    let opts = LoadOptions {
        max_gap_s: a.max_gap_ms / 1000.0,
        ..LoadOptions::default()
    };
    let mut loaded = Vec::new();
    for path in &a.trace {
        let raw = trace::load(path, a.format.into(), &opts)?;
        let tr = raw.resample(a.fps)?;
        let name = path.file_stem().map_or_else(
            || path.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        println!(
            "# {} ({}): {} samples, {:.1} s in {} segments ({} gaps split, {} samples left out); {} frames at {} fps",
            path.display(), raw.format, raw.len(), raw.duration(), raw.segments.len(), raw.gaps, raw.dropped, tr.len(), a.fps
        );
        let runs = angle_runs(&tr);
        loaded.push((tr, name, runs));
    }
    let uses_ar = names.iter().any(|n| n == "ar" || n == "sg-ar");
    let uses_nn = names.iter().any(|n| n == "nn" || n == "sg-nn");
    if a.leave_one_out && loaded.len() < 2 {
        bail!("--leave-one-out needs at least two traces");
    }
    let mut evals = Vec::new();
    for (i, (tr, name, runs)) in loaded.iter().enumerate() {
        let mut cfg = config;
        let others: Vec<&Vec<Vec<filters::Angles>>> = loaded
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, l)| &l.2)
            .collect();
        if a.leave_one_out && uses_ar {
            cfg.ar = train_ar(&others, a.fps, config.ar.lambda)?;
            println!(
                "# {name}: ar trained on the other {} traces ({} rows), not on this one",
                others.len(),
                cfg.ar.rows
            );
        }
        if a.leave_one_out && uses_nn {
            let steps = config.nn.steps.max(1) as usize;
            let tc = filters::nn::TrainConfig {
                steps,
                ..Default::default()
            };
            cfg.nn = train_nn(&others, a.fps, &tc)?;
            println!(
                "# {name}: nn trained on the other {} traces ({} rows, {steps} steps), not on this one",
                others.len(),
                cfg.nn.rows
            );
        }
        if !a.leave_one_out {
            let print = fingerprint_of(runs);
            let trained_on = [
                ("ar", uses_ar && cfg.ar.trained_on_trace(print)),
                ("nn", uses_nn && cfg.nn.trained_on_trace(print)),
            ];
            for (model, _) in trained_on.iter().filter(|(_, on)| *on) {
                println!(
                    "# warning: the {model} model was trained on {name}: its scores there are not \
                     held out (--leave-one-out trains one without it)"
                );
            }
        }
        evals.push(evaluate::evaluate(
            tr,
            name,
            &names,
            &cfg,
            &a.latency_ms,
            a.fps,
        )?);
    }
    let mut scores: Vec<evaluate::Score> = evals.iter().flat_map(|e| e.scores.clone()).collect();
    if evals.len() > 1 {
        scores.extend(evaluate::combine(&evals));
    }
    print!("\n{}", evaluate::markdown_table(&scores));
    if let Some(out) = &a.out {
        let shown = a
            .plot_filters
            .as_deref()
            .map(filters::parse_names)
            .transpose()?;
        evaluate::write_outputs(
            out,
            &evals,
            &scores,
            &config,
            a.fps,
            a.plot_frames,
            shown.as_deref(),
        )?;
        println!("\nwrote {}", out.display());
    }
    Ok(())
}

/// The scene, the model and the remote site's settings of a video command.
fn video_setup(v: &VideoArgs, mount: bool) -> Result<(Scene, Model, RemoteSiteConfig)> {
    if !(v.duration.is_finite() && v.duration > 0.0) {
        bail!("--duration must be > 0");
    }
    let (mut scene, model) = load_scene(&v.scene)?;
    if (mount || v.camera_mount) && scene.camera.mount.is_none() {
        scene.camera.mount = Some(Default::default());
    }
    let (keyint, intra_refresh) = v.repair.keyint_and_refresh(v.keyint);
    let codec = teletwin::media::codec::CodecConfig {
        width: scene.camera.width,
        height: scene.camera.height,
        bitrate_kbps: v.bitrate_kbps,
        keyint,
        intra_refresh,
        threads: v.encoder_threads,
        ..Default::default()
    };
    codec.validate()?;
    let remote = RemoteSiteConfig {
        video: (!v.state_only).then_some(codec),
        fec: v.repair.fec,
        model_updates: v.model_updates.then(Default::default),
        ..Default::default()
    };
    Ok((scene, model, remote))
}

/// `teletwin remote --ros2`: the twin as a ROS 2 robot.
fn remote_ros2(a: &RemoteArgs, scene: &Scene, model: &Model) -> Result<()> {
    let path = scene.urdf_path();
    let urdf =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let graph = a.ros2_topics.graph(&scene.ros2)?;
    let topics = a.ros2_topics.topics(&scene.ros2);
    live::stop_on_ctrl_c()?;
    println!(
        "remote: the twin as a ROS 2 robot on domain {} ({}) for {} s: {} and {} published, commands on {} ({} joints: {})",
        graph.domain,
        match graph.discovery {
            teletwin::ros2::Discovery::Localhost => "discovered on this machine only",
            teletwin::ros2::Discovery::Subnet => "discovered on the interfaces' networks",
        },
        a.video.duration,
        topics.full(&topics.joint_states),
        topics.full(&topics.robot_description),
        topics.full(&topics.commands),
        scene.arm.joints.len(),
        scene.arm.joints.join(", ")
    );
    let report = teletwin::session::ros2::run_ros2_robot(
        scene,
        model,
        urdf,
        graph,
        &topics,
        a.video.duration,
        &live::STOP,
        std::time::Instant::now,
    )?;
    println!("{report}");
    Ok(())
}

/// The remote's scene under `--reality` (the scene itself with `none`), its joint offsets set in
/// `remote`, and what was drawn said.
fn remote_reality(v: &VideoArgs, scene: &Scene, remote: &mut RemoteSiteConfig) -> Result<Scene> {
    let (name, reality) = Reality::named_in(&v.reality, scene, &v.scene)?;
    let p = reality.draw(v.reality_seed, scene.arm.joints.len());
    if p.is_none() {
        return Ok(scene.clone());
    }
    let deg: Vec<String> = p
        .joint_offsets_rad
        .iter()
        .map(|o| format!("{:.2}", o.to_degrees()))
        .collect();
    println!(
        "remote: reality `{}` (seed {}): object mass ×{:.2}, friction ×{:.2}, start off by \
         ({:.1}, {:.1}) mm and {:.1}°; joints off by [{}]°; servos' stiffness ×{:.2}, damping \
         ×{:.2}; a payload of {:.3} kg on the hand",
        name,
        v.reality_seed,
        p.mass_factor,
        p.friction_factor,
        1e3 * p.object_offset_m[0],
        1e3 * p.object_offset_m[1],
        p.object_yaw_rad.to_degrees(),
        deg.join(", "),
        p.servo_gain_factor,
        p.servo_damping_factor,
        p.payload_kg
    );
    if p.jitter_ms > 0.0 || !p.pushes.is_empty() {
        println!(
            "remote: the reality's link jitter ({} ms) and pushes ({}) apply to trials only: a \
             live link has its own (`teletwin run --jitter-ms`)",
            p.jitter_ms,
            p.pushes.len()
        );
    }
    remote.joint_offsets_rad = p.joint_offsets_rad.clone();
    Ok(p.apply(scene))
}

/// The operator site's settings and its device.
fn operator_setup(
    side: &OperatorSide,
    video: &VideoArgs,
    scene: &Scene,
    model: &Model,
) -> Result<(OperatorSiteConfig, OperatorDevice, Option<BrowserInput>)> {
    if !(side.latency_ms.is_finite() && side.latency_ms >= 0.0) {
        bail!("--latency-ms must be >= 0");
    }
    let mut input = None;
    // A rate device's hand starts where the arm's home puts it, as the scene maps it.
    let start = teletwin::sim::drive::Drive::new(scene, model)?.home_view();
    let device = if side.operator == teletwin::haptics::DeviceSpec::Browser {
        if side.vr.is_none() {
            return Err(teletwin::haptics::HapticError::NoPage.into());
        }
        let i = BrowserInput::new(Default::default());
        input = Some(i.clone());
        OperatorDevice::Device(Box::new(teletwin::haptics::browser::BrowserDevice::new(
            i, start,
        )))
    } else {
        match side.operator.open(side.libhd.as_deref(), start)? {
            Some(d) => OperatorDevice::Device(d),
            None => {
                let config = side.model.config(side.seed)?;
                OperatorDevice::scripted(scene, model, &config)?
            }
        }
    };
    let fps = OperatorSiteConfig::default().fps;
    let config = OperatorSiteConfig {
        fps,
        filter: side.filter.clone(),
        horizon_s: filters::Horizon::from_latency_ms(side.latency_ms, fps).seconds(),
        horizon_source: side.horizon.into(),
        video: !video.state_only,
        nack: !video.repair.no_nack,
        recovery: video.repair.recovery(),
        liveness_s: side.liveness_s,
        head_filter: side.head_filter.clone(),
        ..Default::default()
    };
    // Check the head's predictor now, not at the first reading.
    filters::build(&config.head_filter, &config.predictors)?;
    Ok((config, device, input))
}

/// The operator station's stages as the flags ask for them (`--display ghost`, `--vr ADDR`),
/// and the server the Cardboard view is published on.
fn station_parts(
    side: &OperatorSide,
    video: &VideoArgs,
    scene: &Scene,
    model: &Model,
    input: Option<BrowserInput>,
) -> Result<(
    StationParts,
    Option<teletwin::vr::server::MjpegServer>,
    Option<HeadSourceBox>,
)> {
    let options = StationOptions {
        display: side.display.into(),
        vr: side.vr.is_some(),
        head: side.head.is_some(),
    };
    let parts = StationParts::build(scene, model, &options, !video.state_only)?;
    let takes_input = input.is_some();
    // Every page may send its head's orientation (`?head`); the hand's input is read only where
    // the session's device is the page.
    let input = input.unwrap_or_else(|| BrowserInput::new(Default::default()));
    let server = match &side.vr {
        Some(addr) => {
            let server = start_server(addr, &side.access, input.clone())?;
            println!("Cardboard view on {}", server.url());
            if takes_input {
                println!("the page operates the arm: arrow keys and W/S (or drag, or tilt the phone), Space to grip");
            }
            Some(server)
        }
        None => None,
    };
    let head: Option<HeadSourceBox> = match side.head.as_deref() {
        None => None,
        Some("page") => {
            let Some(srv) = &server else {
                bail!("--head page reads the VR page's phone: give --vr ADDR too");
            };
            println!(
                "head-tracked view: open {}{}head on the phone (the camera turns where it looks)",
                srv.url(),
                if srv.url().contains('?') { "&" } else { "?" }
            );
            Some(Box::new(teletwin::vr::view::PageHead::new(input)))
        }
        Some(spec) => match spec.strip_prefix("replay:") {
            Some(file) => {
                let trace = teletwin::trace::load(
                    Path::new(file),
                    teletwin::trace::TraceFormat::Auto,
                    &Default::default(),
                )?;
                println!("head-tracked view: the head replayed from {file}");
                Some(Box::new(teletwin::vr::view::ReplayHead::new(&trace)?))
            }
            None => bail!("--head is `page` or `replay:FILE` (got `{spec}`)"),
        },
    };
    if head.is_some() && video.state_only {
        bail!("--head turns the camera of the video; --state-only has none");
    }
    Ok((parts, server, head))
}

/// A head-tracked view's head.
type HeadSourceBox = Box<dyn teletwin::vr::view::HeadSource>;

/// The arm the remote site drives, as `--robot` names it; a ROS 2 robot is its own reality,
/// so `--reality` is refused with it.
fn robot_spec(
    robot: RobotArg,
    topics: &Ros2Args,
    video: &VideoArgs,
    scene: &Scene,
) -> Result<RobotSpec> {
    Ok(match robot {
        RobotArg::Twin => RobotSpec::Twin,
        RobotArg::Ros2 => {
            if Reality::named_in(&video.reality, scene, &video.scene)?.1 != Reality::default() {
                bail!("--reality perturbs the remote's twin; a ROS 2 robot is not one (leave --reality out)");
            }
            let graph = topics.graph(&scene.ros2)?;
            let topics = topics.topics(&scene.ros2);
            println!(
                "remote: driving the ROS 2 robot on domain {}: commands on {} and {}, joint states from {}, camera {}",
                graph.domain,
                topics.full(&topics.commands),
                topics.full(&topics.gripper_commands),
                topics.full(&topics.joint_states),
                topics.full(&topics.camera),
            );
            RobotSpec::Ros2 {
                graph,
                topics: Box::new(topics),
            }
        }
    })
}

pub(crate) fn remote(a: RemoteArgs) -> Result<()> {
    let (scene, model, mut config) = video_setup(&a.video, false)?;
    config.pipelined = !a.video.video_on_tick;
    config.frames_follow_controls = !a.video.frames_on_tick;
    let scene = remote_reality(&a.video, &scene, &mut config)?;
    if a.ros2 {
        return remote_ros2(&a, &scene, &model);
    }
    let robot = robot_spec(a.robot, &a.ros2_topics, &a.video, &scene)?;
    let key = Keying::PreShared(teletwin::net::key::session_key(&a.key_file, true)?);
    let transport = UdpTransport::listen(&a.listen)?;
    live::stop_on_ctrl_c()?;
    let (addr, key_file, secs) = (
        transport.local_addr()?,
        a.key_file.display(),
        a.video.duration,
    );
    println!("remote site listening on {addr} (session key {key_file}) for {secs} s");
    let save = a.save_video.as_deref();
    let report = live::run_remote(
        &scene,
        &model,
        &config,
        transport,
        &key,
        &robot,
        save,
        live::Span::seconds(secs),
        std::time::Instant::now,
        None,
    )?;
    println!("{report}");
    if let Some(p) = &a.save_video {
        println!("wrote {} (HEVC Annex B)", p.display());
    }
    Ok(())
}

pub(crate) fn operator(a: OperatorArgs) -> Result<()> {
    match &a.action {
        Some(OperatorAction::Fit(f)) => return operator_fit(f),
        Some(OperatorAction::Check(c)) => return operator_check(c),
        None => {}
    }
    if a.ros2 {
        // The remote site beside the station, over the emulated link, driving the ROS 2 robot.
        return session(RunArgs {
            jitter_ms: 0.0,
            loss: 0.0,
            burst: 1.0,
            rate_kbps: 0.0,
            save_video: None,
            save_frame: a.save_frame,
            record: None,
            rerun: None,
            rrd: None,
            rerun_rate_hz: 100.0,
            robot: RobotArg::Ros2,
            ros2_topics: a.ros2_topics,
            side: a.side,
            video: a.video,
        });
    }
    let (scene, model, _) = video_setup(&a.video, a.side.head.is_some())?;
    let (config, device, input) = operator_setup(&a.side, &a.video, &scene, &model)?;
    let key = Keying::PreShared(teletwin::net::key::session_key(&a.key_file, false)?);
    let transport = UdpTransport::connect(&a.connect)?;
    live::stop_on_ctrl_c()?;
    println!(
        "operator site sending to {} ({}, predictor {}, horizon {:.0} ms) for {} s",
        a.connect,
        a.side.operator,
        config.filter,
        config.horizon_s * 1e3,
        a.video.duration
    );
    let (parts, vr_server, head) = station_parts(&a.side, &a.video, &scene, &model, input)?;
    let outputs = Outputs {
        parts,
        save_frame: a.save_frame.clone(),
        vr_server: vr_server.as_ref(),
        head,
        vr_on_tick: a.video.vr_on_tick,
        ..Default::default()
    };
    let report = live::run_operator(
        &config,
        device,
        transport,
        &key,
        a.video.duration,
        std::time::Instant::now,
        outputs,
    )?;
    println!("{report}");
    if let Some(p) = &a.save_frame {
        println!("wrote {}", p.display());
    }
    failed_if_silent(&report)
}

/// A session that ended with the remote silent failed: said, and the exit code says so.
fn failed_if_silent(report: &live::OperatorReport) -> Result<()> {
    if report.established_s.is_none() {
        bail!(
            "no session with the remote in {:.1} s: nothing it sent was a welcome under this key",
            report.seconds
        );
    }
    match report.silent_since {
        Some(since) => bail!("the remote went silent at {since:.1} s and did not come back"),
        None => Ok(()),
    }
}

pub(crate) fn session(a: RunArgs) -> Result<()> {
    let (scene, model, mut remote) = video_setup(&a.video, a.side.head.is_some())?;
    remote.pipelined = !a.video.video_on_tick;
    remote.frames_follow_controls = !a.video.frames_on_tick;
    if a.side.display == DisplayArg::GhostModel {
        remote.model_updates.get_or_insert_with(Default::default);
    }
    let remote_scene = remote_reality(&a.video, &scene, &mut remote)?;
    let (config, device, input) = operator_setup(&a.side, &a.video, &scene, &model)?;
    let robot = robot_spec(a.robot, &a.ros2_topics, &a.video, &scene)?;
    let lossy = lossy_link(a.jitter_ms, a.loss, a.burst)?;
    let link = |seed: u64| NetemConfig {
        delay_ms: a.side.latency_ms / 2.0,
        rate_bps: a.rate_kbps * 1000.0,
        seed,
        ..lossy
    };
    let (up, down) = (link(1), link(2));
    up.validate()?;
    let record = match &a.record {
        Some(p) => {
            let f = File::create(p).with_context(|| format!("creating {}", p.display()))?;
            let out: Box<dyn std::io::Write + Send> = Box::new(BufWriter::new(f));
            Some(teletwin::haptics::TraceWriter::new(out, p.clone()))
        }
        None => None,
    };
    let sink = match (&a.rerun, &a.rrd) {
        (Some(url), _) => Some(Sink::Viewer(url.clone())),
        (None, Some(p)) => Some(Sink::File(p.clone())),
        (None, None) => None,
    };
    let name = format!(
        "{} {} ms {}",
        a.side.operator, a.side.latency_ms, a.side.filter
    );
    let tel_config = TelemetryConfig {
        rate_hz: a.rerun_rate_hz,
        ..Default::default()
    };
    let telemetry = sink
        .map(|s| Telemetry::open(&s, &name, &scene, &model, tel_config))
        .transpose()?;
    live::stop_on_ctrl_c()?;
    println!(
        "both sites in one process, {} ms round trip emulated (jitter {} ms, loss {} in bursts of {}), for {} s",
        a.side.latency_ms, a.jitter_ms, a.loss, a.burst, a.video.duration
    );
    if let Some(t) = &telemetry {
        println!("Rerun: logging to {}", t.sink());
    }
    let (parts, vr_server, head) = station_parts(&a.side, &a.video, &scene, &model, input)?;
    let outputs = Outputs {
        parts,
        save_frame: a.save_frame.clone(),
        vr_server: vr_server.as_ref(),
        head,
        vr_on_tick: a.video.vr_on_tick,
        record,
        observer: telemetry
            .as_ref()
            .map(|t| Box::new(OperatorProbe::new(t)) as _),
        judge: None,
    };
    // The remote's probe logs the twin; a ROS 2 robot's side is in the report.
    let remote_probe = telemetry
        .as_ref()
        .filter(|_| robot == RobotSpec::Twin)
        .map(|t| Box::new(RemoteProbe::new(t)) as _);
    let save = a.save_video.as_deref();
    let (r, o) = live::run_session(
        &remote_scene,
        &model,
        &robot,
        &remote,
        &config,
        device,
        &up,
        &down,
        save,
        a.video.duration,
        outputs,
        remote_probe,
    )?;
    println!("{r}\n{o}");
    if let Some(t) = &telemetry {
        if let Some(warning) = t.finish_session()? {
            eprintln!("warning: {warning}");
        }
        match t.sink() {
            Sink::File(p) => println!(
                "Rerun recording: {} (open it with `rerun {}`)",
                p.display(),
                p.display()
            ),
            s => println!("Rerun: streamed to the {s}"),
        }
    }
    if let Some(p) = &a.record {
        println!("recorded the device to {}", p.display());
    }
    failed_if_silent(&o)
}

pub(crate) fn bench(a: BenchArgs) -> Result<()> {
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    let setup = || video_setup(&a.video, false);
    match a.what {
        BenchWhat::Head => bench_head(&a.head)?,
        BenchWhat::Input => println!("{}", benches::input(a.frames)?),
        BenchWhat::Physics => bench_physics(&a)?,
        BenchWhat::Ros2 => {
            let (scene, model) = load_scene(&a.video.scene)?;
            let path = scene.urdf_path();
            let urdf = std::fs::read_to_string(&path)
                .with_context(|| format!("reading {}", path.display()))?;
            let graph = teletwin::ros2::Graph {
                discovery: teletwin::ros2::Discovery::Localhost,
                ..teletwin::ros2::Graph::from_env()?
            };
            println!(
                "the twin as a ROS 2 robot and a client in one process, DDS on loopback, domain {}\n",
                graph.domain
            );
            println!("{}", benches::ros2(&scene, &model, urdf, graph, a.frames)?);
        }
        BenchWhat::Video => {
            let (scene, model, remote) = setup()?;
            let Some(codec) = remote.video else {
                bail!("--state-only has no video to measure")
            };
            println!("{}", benches::video(&scene, &model, &codec, a.frames)?);
        }
        BenchWhat::Vr => {
            let (scene, model, _) = setup()?;
            println!("{}", benches::vr(&scene, &model, a.frames)?)
        }
        BenchWhat::Trials => {
            let (scene, model, _) = setup()?;
            println!("| mode | latency | predictor | sim time (s) | wall time (s) | faster than real time |\n|---|---:|---|---:|---:|---:|");
            for r in trial::bench::trials(&scene, &model)? {
                let (mode, speed) = (format!("{:?}", r.video), r.sim_s / r.wall_s);
                println!(
                    "| {mode} | {} ms | {} | {:.2} | {:.3} | {}× |",
                    r.latency_ms,
                    r.filter,
                    r.sim_s,
                    r.wall_s,
                    teletwin::text::two_significant(speed)
                );
            }
        }
        BenchWhat::Loss => {
            let (scene, model, _) = setup()?;
            let secs = a.frames as f64 / 24.0;
            println!(
                "the emulated link, {}×{} at 24 fps and {} kbit/s, {secs:.0} s a case (virtual clock)\n",
                scene.camera.width, scene.camera.height, a.video.bitrate_kbps
            );
            let mut rows = Vec::new();
            for case in benches::loss_cases() {
                let started = std::time::Instant::now();
                rows.push(benches::loss(&scene, &model, &case, secs)?);
                eprintln!("{}: {:.1} s", case.label, started.elapsed().as_secs_f64());
            }
            print!("{}", benches::loss_table(&rows));
        }
    }
    Ok(())
}

fn bench_physics(a: &BenchArgs) -> Result<()> {
    let (scene, model) = load_scene(&a.video.scene)?;
    let script = teletwin::sim::script::Script::from_file(&a.script)?;
    let rows = benches::physics(&scene, &model, &script, a.repeats)?;
    println!(
        "one simulated second at 1 kHz, best of {} runs, one core\n",
        a.repeats.max(1)
    );
    print!("{}", benches::physics_table(&rows));
    if rows.iter().all(|r| r.stages.is_none()) {
        println!("\n(build with `--features physics-profile` for where a step's time goes)");
    }
    Ok(())
}

pub(crate) fn vr(a: VrArgs) -> Result<()> {
    use teletwin::vr::lens::{LensConfig, Shift};
    if !(a.fps.is_finite() && a.fps > 0.0 && a.fps <= 120.0) {
        bail!("--fps must be in (0, 120]");
    }
    let k: Vec<f64> =
        a.k.split(',')
            .map(|v| v.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("--k `{}`: two numbers, k1,k2", a.k))?;
    let [k1, k2] = k[..] else {
        bail!("--k `{}`: two numbers, k1,k2", a.k)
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
    let mut source = teletwin::media::source::VideoSource::open(&a.input)?;
    let mut view = teletwin::vr::VrView::new(&config, a.quality)?;
    let server = start_server(&a.serve, &a.access, BrowserInput::new(Default::default()))?;
    let local = server.addr();
    println!(
        "serving the Cardboard view of {} on {}",
        a.input,
        server.url()
    );
    if local.ip().is_loopback() {
        println!("(this machine only; pass --serve 0.0.0.0:8080 to reach it from a phone)");
    }
    live::stop_on_ctrl_c()?;
    teletwin::vr::serve(
        &mut source,
        &mut view,
        &server,
        a.fps,
        a.duration,
        live::stopped,
    )?;
    let s = server.stats();
    println!(
        "published {} frames, served {} parts, {} clients at the end",
        s.frames_published, s.frames_served, s.clients
    );
    Ok(())
}

fn operator_fit(a: &FitArgs) -> Result<()> {
    use teletwin::human::fit;
    let raw = trace::load(
        &a.trace,
        teletwin::trace::TraceFormat::Auto,
        &LoadOptions::default(),
    )?;
    let tr = raw.resample(100.0)?;
    let k = fit::measure(&tr, &fit::MeasureConfig::default());
    println!(
        "# {} ({}): {} segments, {:.1} s\n",
        a.trace.display(),
        raw.format,
        tr.segments.len(),
        tr.duration()
    );
    println!("{k}\n");
    let f = fit::Fit::from_kinematics(&k)?;
    println!("{f}");
    if let Some(out) = &a.out {
        std::fs::write(out, f.to_toml()).with_context(|| format!("writing {}", out.display()))?;
        println!("\nwrote {}", out.display());
    }
    Ok(())
}

fn operator_check(a: &CheckArgs) -> Result<()> {
    let (scene, model) = load_scene(&a.scene)?;
    let data = Path::new("../shared/data");
    let humans: Vec<std::path::PathBuf> = if a.human.is_empty() {
        [
            "kinesis_rtg/rtgData_trials00-34.txt",
            "multiviewpoint360/user1_quaternion.txt",
            "multiviewpoint360/user2_quaternion.txt",
            "multiviewpoint360/user3_quaternion.txt",
        ]
        .iter()
        .map(|f| data.join(f))
        .filter(|p| p.exists())
        .collect()
    } else {
        a.human.clone()
    };
    let mut traces = Vec::new();
    for p in &humans {
        let t = trace::load(
            p,
            teletwin::trace::TraceFormat::Auto,
            &LoadOptions::default(),
        )?;
        let name = p.file_stem().map_or_else(
            || p.display().to_string(),
            |s| s.to_string_lossy().into_owned(),
        );
        traces.push((name, t));
    }
    let base = TrialConfig {
        operator: a.model.config(a.seed)?,
        ..TrialConfig::default()
    };
    let seeds: Vec<u64> = (a.seed..a.seed + a.seeds.max(1) as u64).collect();
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let v = trial::validity::check(&scene, &model, &base, &seeds, threads, &traces)?;
    println!("{v}");
    Ok(())
}

/// The VR page's server on `addr`, with the access the flags ask for.
fn start_server(
    addr: &str,
    a: &AccessArgs,
    input: BrowserInput,
) -> Result<teletwin::vr::server::MjpegServer> {
    use teletwin::vr::server::{Access, MjpegServer};
    let access = Access::for_address(addr, a.token.clone(), a.no_token);
    if access == Access::Open && a.no_token {
        eprintln!("warning: the VR page on {addr} is open to anyone who reaches it (--no-token)");
    }
    Ok(MjpegServer::start_with_input(addr, access, Some(input))?)
}

pub(crate) fn robot(a: RobotArgs) -> Result<()> {
    match a.action {
        RobotAction::Check(c) => {
            let opts = teletwin::sim::urdf::LoadOptions {
                package_paths: from_here(&c.package_paths),
                ..teletwin::sim::urdf::LoadOptions::from_env()
            };
            let (report, model) = teletwin::sim::robot_check::check(&c.urdf, &opts);
            print!("{report}");
            if let Some(m) = &model {
                println!(
                    "\nA scene's arm for it, to start from:\n\n{}",
                    report.arm_table(m)
                );
            }
            if !report.usable() {
                bail!("{}: the twin cannot use it as it is", c.urdf.display());
            }
            Ok(())
        }
        RobotAction::Init(a) => robot_init(&a),
    }
}

/// Folders named on the command line, as absolute paths (the loader reads a relative package
/// folder against the URDF's own folder, as a scene's are against the scene's).
fn from_here(paths: &[PathBuf]) -> Vec<PathBuf> {
    paths
        .iter()
        .map(|p| std::path::absolute(p).unwrap_or_else(|_| p.clone()))
        .collect()
}

/// `teletwin robot init`: [`teletwin::sim::onboard::init`], written, then a check trial.
fn robot_init(a: &RobotInitArgs) -> Result<()> {
    let out = a.out.clone().unwrap_or_else(|| {
        let stem = a
            .urdf
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "robot".into());
        PathBuf::from(format!("{stem}_pick_place.toml"))
    });
    if out.exists() && !a.force {
        bail!(
            "{} exists: give another --out, or --force to overwrite it",
            out.display()
        );
    }
    let opts = teletwin::sim::onboard::InitOptions {
        ee: a.ee.clone(),
        gripper: a.gripper.clone(),
        package_paths: from_here(&a.package_paths),
    };
    let made = teletwin::sim::onboard::init(&a.urdf, &out, &opts)?;
    std::fs::write(&out, &made.text).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {}", out.display());
    for n in &made.notes {
        println!("  {n}");
    }
    if a.no_trial {
        return Ok(());
    }
    let model = &made.model;
    let mut placed = 0;
    let seeds = [1u64, 2];
    for seed in seeds {
        let mut cfg = TrialConfig {
            latency_ms: 0.0,
            filter: "hold".into(),
            ..Default::default()
        };
        cfg.operator.seed = seed;
        let r = trial::run_trial(&made.scene, model, &cfg)?;
        match (r.metrics.success, r.metrics.completion_s) {
            (true, Some(t)) => {
                placed += 1;
                println!("  trial at 0 ms, operator seed {seed}: placed in {t:.1} s");
            }
            _ => println!(
                "  trial at 0 ms, operator seed {seed}: not placed ({})",
                r.events
                    .iter()
                    .rev()
                    .take(3)
                    .map(|e| format!("{e:?}"))
                    .collect::<Vec<_>>()
                    .join("; ")
            ),
        }
    }
    if placed < seeds.len() {
        bail!(
            "{}: the scene is written, but {} of {} check trials did not place the cube",
            out.display(),
            seeds.len() - placed,
            seeds.len()
        );
    }
    println!("run the task: teletwin trials --scene {}", out.display());
    Ok(())
}

/// `teletwin bench head`: the head-to-photon table ([`teletwin::vr::head`]).
fn bench_head(a: &HeadBenchArgs) -> Result<()> {
    use teletwin::vr::head::{run, HeadConfig, Technique};
    if a.trace.is_empty() {
        bail!("`bench head` needs at least one --trace (a recorded head-orientation trace)");
    }
    for (name, v) in [
        ("--display-fps", a.display_fps),
        ("--mount-speed-deg-s", a.mount_speed_deg_s),
        ("--fov-deg", a.fov_deg),
    ] {
        if !(v.is_finite() && v > 0.0) {
            bail!("{name} must be > 0 (got {v})");
        }
    }
    if !(a.margin_deg.is_finite() && a.margin_deg >= 0.0 && a.fov_deg + 2.0 * a.margin_deg < 180.0)
    {
        bail!("--margin-deg must be ≥ 0 and the rendered field under 180°");
    }
    let latencies: Vec<f64> = a
        .latency_ms
        .split(',')
        .map(|s| s.trim().parse::<f64>())
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("--latency-ms {:?}: not numbers", a.latency_ms))?;
    if latencies.iter().any(|l| !(l.is_finite() && *l >= 0.0)) {
        bail!("--latency-ms: each must be ≥ 0");
    }
    let traces = a
        .trace
        .iter()
        .map(|p| {
            trace::load(p, trace::TraceFormat::Auto, &LoadOptions::default())
                .and_then(|t| t.resample(a.display_fps))
                .with_context(|| format!("reading {}", p.display()))
        })
        .collect::<Result<Vec<_>>>()?;
    let config = filters::PredictorConfig::default();
    let mut predictor = filters::build(&a.filter, &config)?;
    println!(
        "head-to-photon orientation error (degrees, median / p95) and the view's uncovered share \
         (mean / p95): {} trace(s) at {} fps, mount ≤ {}°/s, {}° margin on a {}° view, \
         prediction by `{}` on {}\n",
        traces.len(),
        a.display_fps,
        a.mount_speed_deg_s,
        a.margin_deg,
        a.fov_deg,
        a.filter,
        match a.coordinates {
            HeadCoordinates::RotationVector => "the rotation vector from a moving anchor",
            HeadCoordinates::Angles => "heading, pitch and roll",
        }
    );
    println!("| latency | none | prediction | reprojection | both |\n|---:|---:|---:|---:|---:|");
    let mut rows = Vec::new();
    for &l in &latencies {
        let cfg = HeadConfig {
            latency_s: l * 1e-3,
            display_fps: a.display_fps,
            mount_speed_rad_s: a.mount_speed_deg_s.to_radians(),
            margin_rad: a.margin_deg.to_radians(),
            fov_rad: [a.fov_deg.to_radians(); 2],
            sensor_age_s: 1.0 / a.display_fps,
            coordinates: match a.coordinates {
                HeadCoordinates::RotationVector => teletwin::vr::head::Coordinates::RotationVector,
                HeadCoordinates::Angles => teletwin::vr::head::Coordinates::Angles,
            },
        };
        let mut cells = Vec::new();
        for tech in Technique::ALL {
            let (mut err, mut bare) = (Vec::new(), Vec::new());
            for t in &traces {
                let r = run(t, predictor.as_mut(), &cfg, tech)?;
                err.extend(r.error_deg);
                bare.extend(r.uncovered);
            }
            let q = teletwin::stats::quantile;
            let mean = bare.iter().sum::<f64>() / bare.len().max(1) as f64;
            cells.push(format!(
                "{:.2}° / {:.2}°, {:.2} % / {:.2} %",
                q(&err, 0.5),
                q(&err, 0.95),
                100.0 * mean,
                100.0 * q(&bare, 0.95)
            ));
            rows.push(serde_json::json!({
                "latency_ms": l,
                "technique": tech.to_string(),
                "error_p50_deg": q(&err, 0.5),
                "error_p95_deg": q(&err, 0.95),
                "uncovered_share": mean,
                "uncovered_p95": q(&bare, 0.95),
                "frames": err.len(),
            }));
        }
        println!("| {l} ms | {} |", cells.join(" | "));
    }
    if let Some(dir) = &a.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let path = dir.join("head.json");
        std::fs::write(&path, serde_json::to_string_pretty(&rows)?)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("\nwrote {}", path.display());
    }
    Ok(())
}

/// `teletwin study`: run participants through a protocol, or report on their records.
pub(crate) fn study(a: StudyArgs) -> Result<()> {
    use teletwin::study::{self, Participant, Protocol};
    match a.action {
        StudyAction::Report(r) => {
            let loaded = study::report::load(&r.dirs)?;
            let report = study::report::report(&loaded)?;
            print!("{}", study::report::markdown(&report));
            let out = r.out.unwrap_or_else(|| r.dirs[0].join("report"));
            study::report::write(&out, &report, &loaded)?;
            println!("\nwrote {}", out.display());
            Ok(())
        }
        StudyAction::Run(r) => {
            let protocol = Protocol::from_file(&r.protocol)?;
            let scene_path = protocol.scene_path(&r.protocol);
            let (scene, model) = load_scene(&scene_path)?;
            let participants = r
                .participants
                .iter()
                .map(|p| Ok(Participant::parse(p)?))
                .collect::<Result<Vec<_>>>()?;
            if let Some(person) = participants
                .iter()
                .find(|p| matches!(p, Participant::Person(_)))
            {
                return study_person(&r, &protocol, person, &scene, &model);
            }
            // Started one after another, so that each takes the next free row of the square.
            let mut started = Vec::new();
            for (i, p) in participants.iter().enumerate() {
                let opts = study::RunOptions {
                    out: r.out.clone(),
                    resume: r.resume,
                    slot: r.slot.map(|s| s + i),
                };
                let s = study::start(&protocol, p, &opts)?;
                println!(
                    "participant {}: order row {}, {} trials, in {}",
                    p.id(),
                    s.plan.slot,
                    s.plan.schedule.len(),
                    s.dir.display()
                );
                started.push(s);
            }
            println!("\n{}\n", protocol.instructions.trim());
            let base = TrialConfig::default();
            let results: Vec<Result<study::RunSummary, study::StudyError>> =
                std::thread::scope(|sc| {
                    let handles: Vec<_> = started
                        .iter()
                        .map(|s| {
                            let (scene, model, base) = (&scene, &model, &base);
                            let mut view = StudyView { unblind: r.unblind };
                            sc.spawn(move || {
                                study::run_virtual(s, scene, model, base, r.max_trials, &mut view)
                            })
                        })
                        .collect();
                    handles
                        .into_iter()
                        .map(|h| {
                            h.join().unwrap_or_else(|_| {
                                Err(study::StudyError::Participant("a trial panicked".into()))
                            })
                        })
                        .collect()
                });
            let mut failed = None;
            for (s, res) in started.iter().zip(results) {
                match res {
                    Ok(sum) => println!(
                        "participant {}: {} of {} trials on record ({} this run)",
                        s.participant.id(),
                        sum.done,
                        sum.of,
                        sum.done - sum.before
                    ),
                    Err(e) => {
                        eprintln!("participant {}: {e}", s.participant.id());
                        failed = Some(e);
                    }
                }
            }
            if let Some(e) = failed {
                return Err(e.into());
            }
            println!("\nreport: teletwin study report {}", r.out.display());
            Ok(())
        }
    }
}

/// `teletwin study run … --participant ID --vr ADDR`: a person through the page.
fn study_person(
    r: &StudyRunArgs,
    protocol: &teletwin::study::Protocol,
    person: &teletwin::study::Participant,
    scene: &Scene,
    model: &Model,
) -> Result<()> {
    use teletwin::study;
    if r.participants.len() > 1 {
        bail!("a person runs alone: give one --participant for them");
    }
    let Some(addr) = &r.vr else {
        bail!(
            "participant {}: a person operates through the VR page: give its address (--vr 127.0.0.1:8091, or 0.0.0.0:8091 for a phone)",
            person.id()
        );
    };
    let input = BrowserInput::new(Default::default());
    let server = start_server(addr, &r.access, input.clone())?;
    let s = study::start(
        protocol,
        person,
        &study::RunOptions {
            out: r.out.clone(),
            resume: r.resume,
            slot: r.slot,
        },
    )?;
    println!(
        "participant {}: order row {}, {} trials, in {}
the participant opens {}",
        person.id(),
        s.plan.slot,
        s.plan.schedule.len(),
        s.dir.display(),
        server.url()
    );
    let codec = teletwin::media::codec::CodecConfig {
        width: scene.camera.width,
        height: scene.camera.height,
        ..Default::default()
    };
    let spec = r.operator.clone();
    if spec == teletwin::haptics::DeviceSpec::Scripted {
        bail!("--operator scripted is a virtual participant: --participant virtual:human:SEED");
    }
    let libhd = r.libhd.clone();
    let make = move |home| -> Result<
        Box<dyn teletwin::haptics::HapticDevice>,
        teletwin::haptics::HapticError,
    > {
        spec.open(libhd.as_deref(), home)?
            .ok_or(teletwin::haptics::HapticError::NoPage)
    };
    let is_browser = r.operator == teletwin::haptics::DeviceSpec::Browser;
    let setup = study::PersonSetup {
        server: &server,
        input: &input,
        device: (!is_browser).then_some(&make as &study::DeviceMaker),
        // A live session's remote: the video on its own thread, each frame after its control.
        remote: RemoteSiteConfig {
            video: Some(codec),
            pipelined: true,
            frames_follow_controls: true,
            ..Default::default()
        },
        operator: OperatorSiteConfig::default(),
    };
    live::stop_on_ctrl_c()?;
    let mut view = StudyView { unblind: r.unblind };
    let sum = study::run_person(&s, scene, model, &setup, r.max_trials, &mut view)?;
    println!(
        "participant {}: {} of {} trials on record ({} this run)

report: teletwin study report {}",
        person.id(),
        sum.done,
        sum.of,
        sum.done - sum.before,
        r.out.display()
    );
    Ok(())
}

/// What a study run prints: the participant's view (trial k of n, practice, break) and, with
/// `--unblind`, the condition for the experimenter.
struct StudyView {
    unblind: bool,
}

impl teletwin::study::Observer for StudyView {
    fn starting(&mut self, plan: &teletwin::study::Plan, t: &teletwin::study::Planned) {
        let who = plan.participant.id();
        if t.break_before {
            println!("{who}: break");
        }
        let what = if t.practice { " (practice)" } else { "" };
        let condition = if self.unblind {
            format!(" [{}]", plan.conditions[t.condition].label())
        } else {
            String::new()
        };
        println!(
            "{who}: trial {} of {}{what}{condition}",
            t.index + 1,
            plan.schedule.len()
        );
    }

    fn finished(&mut self, plan: &teletwin::study::Plan, r: &teletwin::study::StudyRecord) {
        if r.index + 1 == r.of {
            println!("{}: the end, thank you", plan.participant.id());
        }
    }
}
