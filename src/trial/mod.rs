//! Automated pick-and-place trials (thesis 4.1, Tables 2–4): the scripted operator does the task
//! on the physics twin through the emulated link, with or without a predictor, and the completion
//! time, the angles shown and what else happened are measured.
//!
//! A trial is the session on the virtual clock ([`crate::session::clock::VirtualClock`], 1 kHz,
//! deterministic for a seed, faster than real time): each tick runs the operator
//! [`Station`]'s tick (the scripted operator's hand through the input guard into the operator
//! site: the predictor, the control uplink, the display, the vibration), then the remote site's
//! step (the twin takes the arriving targets through the scene's Omni → arm mapping, steps, and
//! sends its state, video and feedback down). What the frames carry is [`VideoMode::State`] (the
//! twin's state only, fast sweeps) or [`VideoMode::Full`] (rendered, HEVC-encoded, decoded and made
//! into the Cardboard view). The round-trip latency is split between the two directions
//! (`uplink_share`); the prediction horizon is the latency in frames (the thesis's) or the
//! measured delay.
//!
//! The task is done when the operator sees the arm back home after releasing the object.
//! [`sweep::sweep`] runs many trials in parallel; [`report`] tabulates them as thesis Tables 2–4
//! and writes and merges their files (`teletwin trials`, `teletwin trials merge`).

pub mod bench;
pub mod report;
pub mod slurm;
pub mod sweep;
pub mod thesis;
pub mod validity;

pub use report::{summarize, SweepRow, TrialRecord};
pub use sweep::{sweep, SweepSpec};

use crate::filters::{self, Horizon, PredictorConfig};
use crate::haptics::vibration::VibrationConfig;
use crate::human::operator::OperatorConfig;
use crate::media::codec::CodecConfig;
use crate::net::handshake::Keying;
use crate::net::transport::{emulated_pair, Emulated, NetemConfig, TransportError};
use crate::session::clock::{Clock, VirtualClock, WallClock};
use crate::session::ghost::Display;
use crate::session::operator::Recovery;
use crate::session::station::{OperatorDevice, StationOptions, StationParts};
use crate::session::{
    Event, FecMode, HorizonSource, OperatorSite, OperatorSiteConfig, RemoteObserver, RemoteSite,
    RemoteSiteConfig, Robot, Ros2Robot, SessionError, Station, StationObserver,
};
use crate::sim::reality::Reality;
use crate::sim::{Model, Scene, Twin};
use crate::stats::mean_finite;
use crate::telemetry::{OperatorProbe, RemoteProbe, Sink, Telemetry, TelemetryConfig};

/// Errors of trials.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrialError {
    /// A predictor could not be built.
    #[error(transparent)]
    Filter(#[from] filters::FilterError),
    /// The emulated link could not be built.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The session (its sites, its station) failed.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// The trial's Rerun log failed.
    #[error(transparent)]
    Telemetry(#[from] crate::telemetry::TelemetryError),
    /// Writing or reading a sweep's files failed.
    #[error(transparent)]
    Report(#[from] report::ReportError),
    /// A trial's worker thread panicked.
    #[error("a trial's worker thread panicked")]
    Panicked,
    /// The URDF text a ROS 2 trial's twin publishes could not be read.
    #[error("reading {path}")]
    Urdf {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The validity check could not run.
    #[error("the operator check: {0}")]
    Check(String),
}

/// One trial's settings.
#[derive(Debug, Clone)]
pub struct TrialConfig {
    /// Round-trip latency added by the link, milliseconds.
    pub latency_ms: f64,
    /// Share of it on the uplink (default 0.5).
    pub uplink_share: f64,
    /// Video frame rate (and predictor rate), frames per second (default 24).
    pub fps: f64,
    /// Predictor name (`hold` = none).
    pub filter: String,
    /// Predictor parameters.
    pub predictors: PredictorConfig,
    /// The operator model.
    pub operator: OperatorConfig,
    /// The rest of the network between the sites (jitter, loss, reordering, duplication, a
    /// bandwidth cap), both directions; its delay is replaced by the latency's share.
    pub network: NetemConfig,
    /// Rate of the downlink's feedback datagrams, Hz (default 100).
    pub feedback_hz: f64,
    /// The vibration the operator's device renders on contact.
    pub vibration: VibrationConfig,
    /// What the frames carry (default: state).
    pub video: VideoMode,
    /// Encoder settings in full mode (its size is the scene camera's).
    pub codec: CodecConfig,
    /// In full mode, also run every displayed frame through the VR stage.
    pub vr: bool,
    /// Give up after this much sim time, seconds.
    pub timeout_s: f64,
    /// Where the prediction horizon comes from (default: the latency in frames, as in the
    /// thesis).
    pub horizon_source: HorizonSource,
    /// Log the trial to this Rerun recording (`.rrd`).
    pub rrd: Option<std::path::PathBuf>,
    /// What the operator's display shows (default: the video, as in the thesis).
    pub display: Display,
    /// A disturbance of the remote twin the operator's model knows nothing of (default none).
    pub push: Option<Push>,
    /// Forward error correction of the video in full mode (default: sized to reported loss).
    pub fec: FecMode,
    /// Retransmission of missing fragments when the round trip leaves time (default on).
    pub nack: bool,
    /// What follows a lost video frame (default: a keyframe request).
    pub recovery: Recovery,
    /// How the remote differs from the operator's model (default: not at all, the thesis's
    /// setup); each trial's perturbation is drawn from its seed and applied to the remote twin
    /// only ([`crate::sim::reality`]).
    pub reality: Reality,
}

/// A push on the remote twin's object: what the operator-side twin cannot foresee.
pub use crate::sim::reality::Push;

impl Default for TrialConfig {
    fn default() -> Self {
        TrialConfig {
            latency_ms: 0.0,
            uplink_share: 0.5,
            fps: 24.0,
            filter: "hold".into(),
            predictors: PredictorConfig::default(),
            operator: OperatorConfig::default(),
            network: NetemConfig::default(),
            feedback_hz: 100.0,
            vibration: VibrationConfig::default(),
            video: VideoMode::State,
            codec: CodecConfig::default(),
            vr: true,
            timeout_s: 60.0,
            horizon_source: HorizonSource::Configured,
            rrd: None,
            display: Display::Video,
            push: None,
            fec: FecMode::default(),
            nack: true,
            recovery: Recovery::default(),
            reality: Reality::default(),
        }
    }
}

/// What a trial measured, in numbers.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrialMetrics {
    /// When the operator saw the task done, seconds; None if it timed out.
    pub completion_s: Option<f64>,
    /// Whether the object ended inside the target region.
    pub success: bool,
    /// Sub-movements the operator made.
    pub submovements: usize,
    /// How often the operator re-aimed its reach at the object where the display showed it,
    /// away from where the scene says it starts ([`crate::human::operator::Aim`]).
    #[serde(default)]
    pub aims: usize,
    /// Frames displayed.
    pub frames: usize,
    /// Frames the operator never saw: lost on the way (a gap in the frame numbers), or, with
    /// video, undecodable or skipped while waiting for a keyframe.
    pub frames_lost: usize,
    /// With video: frames shown after Reed–Solomon repair or a retransmission made them whole.
    #[serde(default)]
    pub frames_repaired: usize,
    /// With video and intra-refresh recovery: frames shown while a lost frame's damage may show.
    #[serde(default)]
    pub frames_concealed: usize,
    /// Mean round trip measured from the feedback's echoed time stamps, milliseconds (it
    /// includes up to a control period of waiting at the remote site).
    pub rtt_ms: f64,
    /// Datagrams rejected by the wire format's checks.
    pub rejected: u64,
    /// Wall time spent in the predictor's observe and predict calls, milliseconds (thesis
    /// Table 4; a measurement of the computer, not part of the simulated loop).
    pub compute_ms: f64,
    /// Σ over displayed frames of the squared difference between the hand angles the display
    /// implied and the operator's true hand angles at display time, degree² (thesis Table 3).
    pub sse_deg2: f64,
    /// Grasps lost before the operator released (the object dropped).
    pub drops: usize,
    /// Whether the object ended tipped over or off the table.
    pub knocked_over: bool,
    /// Mean glass-to-glass latency of the displayed frames, milliseconds.
    pub glass_to_glass_ms: f64,
    /// Mean prediction horizon of the controls sent, milliseconds (the configured one, or the
    /// measured one with [`HorizonSource::Measured`]).
    #[serde(default)]
    pub horizon_ms: f64,
    /// With the ghost: the median of its arm's divergence from the remote twin, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ghost_arm_deg: Option<f64>,
    /// With the ghost: the median of its object's divergence, millimetres.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ghost_object_mm: Option<f64>,
    /// With the ghost: the 95th percentile of its arm's divergence, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ghost_arm_p95_deg: Option<f64>,
    /// With the ghost: how often its object was moved to where the remote twin had it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ghost_corrections: Option<u64>,
    /// With the ghost: how often the operator stopped believing it and fell back to the video
    /// (the video contradicted it: [`crate::human::trust`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ghost_fallbacks: Option<u64>,
    /// With the ghost: the operator's acts (closing or opening the gripper) made while it
    /// believed the ghost, that the video contradicted once it showed them: the first comparison
    /// of the ghost with the remote a round trip after the act fails the trust rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ghost_wrong_acts: Option<u64>,
    /// With the ghost and model updates: the remote's estimates it took up, of the arm and of
    /// the object ([`crate::session::ghost::Adoptions`]), and those it declined.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ghost_adopted: Option<[u64; 3]>,
}

/// The operator's trust in the ghost over a trial: how often it fell back to the video, and how
/// many of its acts (gripper changes) made while believing the ghost the video then contradicted
/// (the first comparison at least one median round trip after the act fails the trust rule).
fn ghost_trust(
    events: &[(f64, Event)],
    divergence: &[crate::session::ghost::Divergence],
    rtt_ms: &[f64],
) -> (u64, u64) {
    use crate::human::trust::trusts_ghost;
    let rtt = crate::stats::quantile(rtt_ms, 0.5) * 1e-3;
    let rtt = if rtt.is_finite() { rtt } else { 0.0 };
    let (mut trusting, mut fallbacks, mut wrong) = (true, 0, 0);
    for (t, e) in events {
        match e {
            Event::GhostTrusted(now) => {
                fallbacks += u64::from(trusting && !now);
                trusting = *now;
            }
            Event::Buttons(_) if trusting => {
                let seen = divergence.iter().find(|d| d.t >= t + rtt);
                let contradicted = seen.is_some_and(|d| !trusts_ghost(Some(d.disagreement())));
                wrong += u64::from(contradicted);
            }
            _ => {}
        }
    }
    (fallbacks, wrong)
}

/// One trial of a sweep.
#[derive(Debug, Clone)]
pub struct TrialRun {
    /// The reality preset the remote was drawn from (`none`: the remote is the model).
    pub reality: String,
    /// What the display showed.
    pub display: Display,
    /// Predictor.
    pub filter: String,
    /// Latency, milliseconds.
    pub latency_ms: f64,
    /// Operator seed.
    pub seed: u64,
    /// What it measured.
    pub result: TrialResult,
}

/// What a trial measured.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    /// The numbers.
    pub metrics: TrialMetrics,
    /// What happened, in time order: (sim time, event).
    pub events: Vec<(f64, Event)>,
    /// The operator's true hand angles and the ones the display implied, per displayed frame
    /// (thesis figures 13–18).
    pub angles: Vec<AngleSample>,
    /// The operator's hand (Omni joint angles, radians) every 10 ms: its motion, to measure.
    pub hand: Vec<(f64, [f64; 3])>,
}

/// One displayed frame's angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AngleSample {
    /// Display time, seconds.
    pub t: f64,
    /// The operator's hand (Omni joint angles), radians.
    pub hand: [f64; 3],
    /// The hand angles the displayed arm implies, radians.
    pub shown: [f64; 3],
}

/// What the displayed frames carry in a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum VideoMode {
    /// The twin's state only, through the same link: fast sweeps.
    #[default]
    State,
    /// Every frame rendered, HEVC-encoded, carried, decoded (and, with `vr`, made into the
    /// Cardboard view).
    Full,
}

/// The session key of a trial's datagrams (state mode needs authentication no less than a live
/// session: the same code path runs).
fn trial_key(seed: u64) -> [u8; 32] {
    let mut k = [0u8; 32];
    let mut r = crate::rng::SplitMix::new(seed ^ 0x7472_6961_6C6B_6579);
    for c in k.chunks_mut(8) {
        c.copy_from_slice(&r.next_u64().to_le_bytes());
    }
    k
}

/// With the ghost, how long the trial runs on after the remote twin has had the operator's last
/// control, seconds (the arm returns home and the object comes to rest).
pub const SETTLE_S: f64 = 0.5;

/// Run one trial (see the module docs).
pub fn run_trial(
    scene: &Scene,
    model: &Model,
    cfg: &TrialConfig,
) -> Result<TrialResult, TrialError> {
    let (clock, remote, station, pushes) = trial_loop(scene, model, cfg)?;
    let telemetry = trial_telemetry(scene, model, cfg)?;
    let probes = std::cell::RefCell::new(
        telemetry
            .as_ref()
            .map(|t| (RemoteProbe::new(t), OperatorProbe::new(t))),
    );
    let observed = |e| TrialError::Session(SessionError::Observer(e));
    let result = run_loop(
        scene,
        cfg,
        &pushes,
        clock,
        remote,
        station,
        |t, station, tick| match &mut *probes.borrow_mut() {
            Some((_, p)) => p.station(t, station, tick).map_err(observed),
            None => Ok(()),
        },
        |t, remote| match &mut *probes.borrow_mut() {
            Some((p, _)) => p.remote(t, remote).map_err(observed),
            None => Ok(()),
        },
    )?;
    if let Some(tel) = &telemetry {
        for (t, e) in &result.events {
            tel.event(*t, &e.to_string())?;
        }
        tel.finish()?;
    }
    Ok(result)
}

/// One trial with the twin as a ROS 2 robot (`teletwin trials --ros2`): the twin (the remote's
/// scene, as `cfg.reality` draws it) runs on a thread of its own as a ROS 2 node on `graph`
/// ([`crate::session::ros2::run_ros2_robot`]), the remote site drives it through `topics`
/// ([`crate::session::Ros2Robot`]), and the trial runs on the wall clock, since a DDS graph keeps
/// no virtual time: the same seed gives about, not exactly, the same trial.
pub fn run_ros2_trial(
    scene: &Scene,
    model: &Model,
    cfg: &TrialConfig,
    graph: crate::ros2::Graph,
    topics: &crate::ros2::Topics,
) -> Result<TrialResult, TrialError> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let path = scene.urdf_path();
    let urdf =
        std::fs::read_to_string(&path).map_err(|source| TrialError::Urdf { path, source })?;
    let perturbation = cfg.reality.draw(cfg.operator.seed, scene.arm.joints.len());
    let remote_scene = perturbation.apply(scene);
    let stop = AtomicBool::new(false);
    std::thread::scope(|s| {
        let node = s.spawn(|| {
            crate::session::ros2::run_ros2_robot(
                &remote_scene,
                model,
                urdf,
                graph,
                topics,
                cfg.timeout_s + 60.0,
                &stop,
                std::time::Instant::now,
            )
        });
        let result = (|| {
            let mut robot = Ros2Robot::new(scene, model, graph, topics)?;
            if !robot.wait_until_ready(ROS2_DISCOVERY_S).heard {
                return Err(TrialError::Session(SessionError::Config(
                    crate::text::Invalid::new(
                        "the ROS 2 robot",
                        format!("published no joint state within {ROS2_DISCOVERY_S} s"),
                    ),
                )));
            }
            let (remote, station) = trial_sites(
                (scene, &remote_scene),
                model,
                cfg,
                robot,
                true,
                &perturbation,
            )?;
            let clock = WallClock::from(std::time::Instant::now());
            run_loop(
                scene,
                cfg,
                &perturbation.pushes,
                clock,
                remote,
                station,
                |_, _, _| Ok(()),
                |_, _| Ok(()),
            )
        })();
        stop.store(true, Ordering::SeqCst);
        let node = node
            .join()
            .map_err(|_| TrialError::Session(SessionError::Panicked("the ROS 2 twin")))?;
        node?;
        result
    })
}

/// How long a ROS 2 trial waits for the robot's first joint states (discovery), seconds.
pub const ROS2_DISCOVERY_S: f64 = 10.0;

/// The trial's loop on `clock` until the task is done (and, with the ghost, the remote has
/// settled) or the timeout, the remote's object pushed by `cfg.push` and the reality's drawn
/// `pushes`; `on_station` and `on_remote` look at the sites after each tick.
#[allow(clippy::too_many_arguments)]
fn run_loop<C: Clock, R: Robot>(
    scene: &Scene,
    cfg: &TrialConfig,
    pushes: &[Push],
    mut clock: C,
    mut remote: RemoteSite<Emulated, R>,
    mut station: Station<Emulated>,
    mut on_station: impl FnMut(f64, &Station<Emulated>, &crate::session::Tick) -> Result<(), TrialError>,
    mut on_remote: impl FnMut(f64, &RemoteSite<Emulated, R>) -> Result<(), TrialError>,
) -> Result<TrialResult, TrialError> {
    let mut log = TrialLog::new();
    let mut done = None;
    // The pushes: the one asked for, and those the reality drew for this trial.
    let mut pushes: std::collections::VecDeque<Push> =
        cfg.push.iter().chain(pushes).copied().collect();
    pushes
        .make_contiguous()
        .sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    // With the ghost the operator finishes on its own twin, ahead of the remote one: the trial
    // runs on until the remote has had the last control for SETTLE_S (success is the remote's).
    let uplink_s = cfg.latency_ms.max(0.0) * cfg.uplink_share.clamp(0.0, 1.0) * 1e-3;
    let mut end_at = f64::INFINITY;
    let view = scene.view_mapping();
    loop {
        let t = clock.tick();
        if t > cfg.timeout_s || t >= end_at {
            break;
        }
        // The operator station: hand → guard → operator site → display → VR → force.
        let tick = station.tick(t)?;
        log.station(t, &station, &tick, &view);
        on_station(t, &station, &tick)?;
        // The remote site: apply control, step the twin, send state, video and feedback.
        remote.step(t)?;
        while let Some(p) = pushes.front().filter(|p| remote.robot().time() >= p.at_s) {
            remote.push_object(p.impulse_ns);
            pushes.pop_front();
        }
        on_remote(t, &remote)?;
        let done_at = log.remote(t, &remote, &station);
        if done.is_none() && done_at.is_some() {
            done = done_at;
            end_at = match cfg.display {
                Display::Video => t,
                Display::Ghost | Display::GhostModel => t + uplink_s + SETTLE_S,
            };
        }
    }
    station.finish()?;
    let robot = remote.robot();
    let o = robot.object_pose().translation.vector;
    log.events.push((
        clock.now(),
        Event::Finished {
            object_m: [o.x, o.y, o.z],
            finger_forces_n: robot.finger_forces(),
        },
    ));
    Ok(measure(scene, &station, &remote, log, done))
}

/// A trial's two sites over the emulated link of its latency, and its virtual clock.
fn trial_loop(scene: &Scene, model: &Model, cfg: &TrialConfig) -> Result<TrialSites, TrialError> {
    let clock = VirtualClock::new();
    // The remote as it differs from the model the operator's side keeps (none by default: then
    // the remote's scene is the operator's, untouched).
    let perturbation = cfg.reality.draw(cfg.operator.seed, scene.arm.joints.len());
    let perturbed = (!perturbation.is_none()).then(|| perturbation.apply(scene));
    let remote_scene = perturbed.as_ref().unwrap_or(scene);
    let twin = Twin::new(remote_scene, model).map_err(SessionError::from)?;
    let (mut remote, mut station) = trial_sites(
        (scene, remote_scene),
        model,
        cfg,
        twin,
        clock.is_real(),
        &perturbation,
    )?;
    station.set_stopwatch(clock.stopwatch());
    remote.set_stopwatch(clock.stopwatch());
    Ok((clock, remote, station, perturbation.pushes))
}

/// A trial's clock, its two sites, and the pushes its reality drew.
type TrialSites = (
    VirtualClock,
    RemoteSite<Emulated>,
    Station<Emulated>,
    Vec<Push>,
);

/// A trial's two sites over the emulated link of its latency: the operator's on `scene`, the
/// remote's on `remote_scene` driving `robot` (with `perturbation`'s joint offsets); `real`: on
/// the wall clock, compute charged (on a virtual one a seed gives one run).
fn trial_sites<R: Robot>(
    (scene, remote_scene): (&Scene, &Scene),
    model: &Model,
    cfg: &TrialConfig,
    robot: R,
    real: bool,
    perturbation: &crate::sim::reality::Perturbation,
) -> Result<(RemoteSite<Emulated, R>, Station<Emulated>), TrialError> {
    let latency = cfg.latency_ms.max(0.0);
    let share = cfg.uplink_share.clamp(0.0, 1.0);
    let seed = cfg.operator.seed;
    // The reality's jitter on top of the network's own.
    let jitter_ms = cfg.network.jitter_ms.hypot(perturbation.jitter_ms);
    let up_cfg = NetemConfig {
        delay_ms: latency * share,
        seed: seed.wrapping_mul(2),
        jitter_ms,
        ..cfg.network
    };
    let down_cfg = NetemConfig {
        delay_ms: latency * (1.0 - share),
        seed: seed.wrapping_mul(2).wrapping_add(1),
        jitter_ms,
        ..cfg.network
    };
    let (op_end, remote_end) = emulated_pair(&up_cfg, &down_cfg)?;
    let key = trial_key(seed);
    let full = cfg.video == VideoMode::Full;
    let codec = CodecConfig {
        width: scene.camera.width,
        height: scene.camera.height,
        fps: cfg.fps.round().max(1.0) as u32,
        ..cfg.codec.clone()
    };
    let remote = RemoteSite::with_robot(
        remote_scene,
        model,
        &RemoteSiteConfig {
            fps: cfg.fps,
            feedback_hz: cfg.feedback_hz,
            video: full.then_some(codec),
            charge_compute: real,
            fec: cfg.fec,
            joint_offsets_rad: match perturbation.is_none() {
                true => Vec::new(),
                false => perturbation.joint_offsets_rad.clone(),
            },
            // On the tick, frames on the fixed ticks: the same seed gives the same trial.
            pipelined: false,
            frames_follow_controls: false,
            // The remote's estimates, for a ghost that adopts them.
            model_updates: (cfg.display == Display::GhostModel).then(|| {
                crate::session::estimate::EstimatorConfig {
                    seed: seed.wrapping_mul(3),
                    ..Default::default()
                }
            }),
        },
        remote_end,
        &Keying::Session(key),
        robot,
    )?;
    let site = OperatorSite::new(
        &OperatorSiteConfig {
            fps: cfg.fps,
            filter: cfg.filter.clone(),
            predictors: cfg.predictors,
            horizon_s: Horizon::from_latency_ms(cfg.latency_ms, cfg.fps).seconds(),
            horizon_source: cfg.horizon_source,
            video: full,
            vibration: cfg.vibration,
            charge_compute: real,
            nack: cfg.nack,
            nack_budget_s: None,
            recovery: cfg.recovery,
            liveness_s: crate::session::operator::LIVENESS_S,
            head_filter: "hold".into(),
        },
        op_end,
        &Keying::Session(key),
    )?;
    let options = StationOptions {
        display: cfg.display,
        vr: cfg.vr,
        head: false,
    };
    let parts = StationParts::build(scene, model, &options, full)?;
    let device = OperatorDevice::scripted(scene, model, &cfg.operator)?;
    Ok((remote, Station::new(site, device, parts)))
}

/// The trial's recording, when it asks for one.
fn trial_telemetry(
    scene: &Scene,
    model: &Model,
    cfg: &TrialConfig,
) -> Result<Option<Telemetry>, TrialError> {
    Ok(match &cfg.rrd {
        Some(p) => Some(Telemetry::open(
            &Sink::File(p.clone()),
            &format!(
                "trial {} {} ms seed {}",
                cfg.filter, cfg.latency_ms, cfg.operator.seed
            ),
            scene,
            model,
            TelemetryConfig::default(),
        )?),
        None => None,
    })
}

/// What a trial's loop gathers, tick by tick.
struct TrialLog {
    frames: usize,
    sse: f64,
    events: Vec<(f64, Event)>,
    goal_seen: usize,
    grasp_seen: usize,
    contacts_seen: usize,
    angles: Vec<AngleSample>,
    hand: Vec<(f64, [f64; 3])>,
    ticks: u64,
}

impl TrialLog {
    fn new() -> Self {
        TrialLog {
            frames: 0,
            sse: 0.0,
            events: Vec::new(),
            goal_seen: usize::MAX,
            grasp_seen: 0,
            contacts_seen: 0,
            angles: Vec::new(),
            hand: Vec::new(),
            ticks: 0,
        }
    }

    /// After the station's tick: its events, the hand every 10 ms, and on a displayed frame the
    /// angles it implies against the hand's (the SSE, thesis Table 3).
    fn station(
        &mut self,
        t: f64,
        station: &Station<Emulated>,
        tick: &crate::session::Tick,
        view: &crate::sim::scene::Mapping,
    ) {
        self.events.extend_from_slice(station.events());
        if let Some(h) = tick.hand.filter(|_| self.ticks.is_multiple_of(10)) {
            self.hand.push((t, h.joints));
        }
        self.ticks += 1;
        if let (Some(d), true) = (station.site().latest(), tick.shown) {
            if let (Some(st), Some(h)) = (d.state, tick.hand) {
                let implied = view.hand_for(&st.arm_q);
                for i in 0..3 {
                    self.sse += (implied[i] - h.joints[i]).to_degrees().powi(2);
                }
                self.frames += 1;
                self.angles.push(AngleSample {
                    t: d.shown_at,
                    hand: h.joints,
                    shown: implied,
                });
            }
        }
    }

    /// After the remote's step: the operator's new goal, the twin's grasps and contacts as
    /// events. Returns when the scripted operator saw the task done, if it has.
    fn remote<R: Robot>(
        &mut self,
        t: f64,
        remote: &RemoteSite<Emulated, R>,
        station: &Station<Emulated>,
    ) -> Option<f64> {
        let twin = remote.robot();
        let (goal, done_at) = station
            .scripted()
            .map_or((0, None), |op| (op.goal_index(), op.done_at()));
        if goal != self.goal_seen {
            self.goal_seen = goal;
            self.events.push((
                t,
                Event::Goal {
                    index: goal,
                    arm_q: remote.view(),
                    gripper_m: twin.gripper_q(),
                },
            ));
        }
        for (tg, g) in &twin.grasp_events()[self.grasp_seen..] {
            self.events.push((*tg, Event::Grasp(*g)));
        }
        self.grasp_seen = twin.grasp_events().len();
        for c in &twin.contact_events()[self.contacts_seen..] {
            self.events.push((
                c.t,
                Event::Contact {
                    finger: c.finger,
                    started: c.started,
                    force_n: c.force_n,
                },
            ));
        }
        self.contacts_seen = twin.contact_events().len();
        done_at
    }
}

/// The trial's numbers from where the loop left the sites and what it gathered.
fn measure<R: Robot>(
    scene: &Scene,
    station: &Station<Emulated>,
    remote: &RemoteSite<Emulated, R>,
    log: TrialLog,
    done: Option<f64>,
) -> TrialResult {
    let twin = remote.robot();
    let o = twin.object_pose().translation.vector;
    let events = log.events;
    let tg = &scene.target;
    let success = (o.x - tg.centre_xy_m[0]).abs() <= tg.size_xy_m[0] / 2.0
        && (o.y - tg.centre_xy_m[1]).abs() <= tg.size_xy_m[1] / 2.0;
    let site = station.site();
    let s = site.stats();
    // Drops: grasps lost while the operator still held the button and not regained within
    // 0.2 s (a brief loss of contact force while carrying is not a drop).
    let releases: Vec<f64> = events
        .iter()
        .filter(|(_, e)| *e == Event::Buttons(0))
        .map(|(t, _)| *t)
        .collect();
    let grasps = twin.grasp_events();
    let drops = grasps
        .iter()
        .enumerate()
        .filter(|(i, (tg, on))| {
            let released = releases.iter().any(|r| *r <= *tg && *tg - *r < 1.0);
            let regained = grasps[i + 1..]
                .iter()
                .any(|(t2, on2)| *on2 && *t2 - *tg < 0.2);
            !*on && !released && !regained
        })
        .count();
    // A cube rests on any face: it is tipped when none of its axes is within 30° of vertical.
    let r = twin.object_pose().rotation;
    let upright = [
        nalgebra::Vector3::x(),
        nalgebra::Vector3::y(),
        nalgebra::Vector3::z(),
    ]
    .iter()
    .any(|a| (r * a).z.abs() > 30f64.to_radians().cos());
    let knocked_over = !upright || o.z < scene.table.top_z_m - 0.01;
    let submovements = station.scripted().map_or(0, |op| op.submovements());
    let aims = station.scripted().map_or(0, |op| op.aims());
    let ghost = site.ghost().map(|g| {
        let arm: Vec<f64> = g.divergence().iter().map(|d| d.arm_deg).collect();
        let obj: Vec<f64> = g.divergence().iter().map(|d| d.object_mm).collect();
        (
            crate::stats::quantile(&arm, 0.5),
            crate::stats::quantile(&obj, 0.5),
            crate::stats::quantile(&arm, 0.95),
            g.corrections(),
            ghost_trust(&events, g.divergence(), &s.rtt_ms),
        )
    });
    TrialResult {
        metrics: TrialMetrics {
            completion_s: done,
            success,
            submovements,
            aims,
            frames: log.frames,
            frames_lost: s.skipped as usize,
            frames_repaired: (s.assembly.repaired + s.assembly.retransmitted) as usize,
            frames_concealed: s.concealed as usize,
            rtt_ms: mean_finite(s.rtt_ms.iter().copied()),
            rejected: site.rejected() + remote.rejected(),
            compute_ms: s.predictor_time.as_secs_f64() * 1e3,
            sse_deg2: log.sse,
            drops,
            knocked_over,
            glass_to_glass_ms: mean_finite(s.glass_to_glass_ms.iter().copied()),
            horizon_ms: mean_finite(s.horizon_ms.iter().copied()),
            ghost_arm_deg: ghost.map(|g| g.0),
            ghost_object_mm: ghost.map(|g| g.1),
            ghost_arm_p95_deg: ghost.map(|g| g.2),
            ghost_corrections: ghost.map(|g| g.3),
            ghost_fallbacks: ghost.map(|g| g.4 .0),
            ghost_wrong_acts: ghost.map(|g| g.4 .1),
            ghost_adopted: site.ghost().filter(|g| g.learns()).map(|g| {
                let a = g.adoptions();
                [a.arm, a.object, a.declined]
            }),
        },
        events,
        angles: log.angles,
        hand: log.hand,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::ghost::Divergence;

    #[test]
    fn trust_counts_fallbacks_and_acts_the_video_then_contradicts() {
        let seen = |t: f64, arm_deg: f64| Divergence {
            t,
            arm_deg,
            object_mm: 0.0,
            grasp_agrees: true,
        };
        let rtt = [100.0; 5];
        // A grip at 1 s on the ghost; the comparison a round trip later shows the arm 5° off.
        let events = [(1.0, Event::Buttons(1))];
        let off = [seen(1.05, 9.0), seen(1.12, 5.0)];
        assert_eq!(ghost_trust(&events, &off, &rtt), (0, 1));
        // The same act, the video agreeing: no wrong act.
        let on = [seen(1.12, 0.5)];
        assert_eq!(ghost_trust(&events, &on, &rtt), (0, 0));
        // Acting on the video (after a fallback) is no act on the ghost; a fallback is counted
        // once, however long it lasts.
        let events = [
            (0.5, Event::GhostTrusted(false)),
            (1.0, Event::Buttons(1)),
            (2.0, Event::GhostTrusted(true)),
            (3.0, Event::GhostTrusted(false)),
        ];
        assert_eq!(ghost_trust(&events, &off, &rtt), (2, 0));
    }
}
