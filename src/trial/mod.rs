//! Automated pick-and-place trials (thesis 4.1, Table 2): the scripted operator does the task on
//! the physics twin through a delayed link, with or without a predictor, and the completion time
//! is measured.
//!
//! This first slice runs the loop in **state mode**: the displayed state (the arm's joint angles
//! and the grasp, as the sim had them when the frame was taken) travels back through a delay line
//! without pixels. On a virtual 1 kHz clock:
//! 1. the operator's hand is read (its joint angles and grasp button);
//! 2. once per video frame (24 fps) the predictor observes the hand and predicts it one latency
//!    ahead (the thesis's horizon: the latency in frames, [`crate::filters::Horizon`]); the
//!    prediction is sent on the uplink, delayed by `uplink_share` of the latency;
//! 3. the twin takes the arriving targets through the scene's Omni → arm mapping and steps;
//! 4. once per video frame the twin's state is captured and sent on the downlink (the rest of
//!    the latency); the operator sees each frame when it arrives.
//!
//! The task is done when the operator sees the arm back home after releasing the object.
//! [`sweep`] runs many trials in parallel and tabulates them as thesis Table 2
//! (`teletwin trials`).

use nalgebra::Point3;

pub mod thesis;

use crate::filters::{self, Horizon, PredictorConfig};
use crate::haptics::guard::{GuardConfig, InputGuard};
use crate::haptics::operator::{Accuracy, Goal, OperatorConfig, ScriptedOperator, Shown};
use crate::haptics::vibration::VibrationConfig;
use crate::haptics::{clamp_force, HapticDevice};
use crate::sim::ik::PointIk;
use crate::sim::physics::{PhysicsError, DT};
use crate::sim::{Model, Scene};
use crate::telemetry::{OperatorProbe, RemoteProbe, Sink, Telemetry, TelemetryConfig};
use crate::video::codec::CodecConfig;
use crate::video::link::{emulated_pair, LinkError, NetemConfig};
use crate::video::site::{
    HorizonSource, OperatorConfig as SiteConfig, OperatorSite, RemoteConfig, RemoteSite, SiteError,
};
use crate::video::source::VideoSource;
use crate::vr::VrView;

/// Errors of trials.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrialError {
    /// The twin could not be built.
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    /// A predictor could not be built.
    #[error(transparent)]
    Filter(#[from] filters::FilterError),
    /// The task cannot be planned in this scene.
    #[error("planning the task: {0}")]
    Plan(String),
    /// The emulated link could not be built or used.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A site of the loop failed.
    #[error(transparent)]
    Site(#[from] SiteError),
    /// The trial's Rerun log failed.
    #[error(transparent)]
    Telemetry(#[from] crate::telemetry::TelemetryError),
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
}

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
    /// Frames displayed.
    pub frames: usize,
    /// Frames the operator never saw: lost on the way (a gap in the frame numbers), or, with
    /// video, undecodable or skipped while waiting for a keyframe.
    pub frames_lost: usize,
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
}

/// What a trial measured.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    /// The numbers.
    pub metrics: TrialMetrics,
    /// What happened, in time order: (sim time, event).
    pub events: Vec<(f64, String)>,
    /// The operator's true hand angles and the ones the display implied, per displayed frame
    /// (thesis figures 13–18).
    pub angles: Vec<AngleSample>,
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum VideoMode {
    /// The twin's state only, through the same link: fast sweeps.
    #[default]
    State,
    /// Every frame rendered, HEVC-encoded, carried, decoded (and, with `vr`, made into the
    /// Cardboard view).
    Full,
}

/// The task's goals in the arm's joint space for a scene (position IK of the grip point): via
/// a point above the object down to it (fine), grasp, via a point 10 cm up and one over the
/// target down to the target (coarse), release, via the point above it home (coarse). The
/// thesis's task (4.1): to the object, grab it, put it at a fixed place, back to the start.
pub fn task_goals(scene: &Scene, model: &Model) -> Result<Vec<Goal>, TrialError> {
    let arm = &scene.arm;
    let joints = [
        model.joint(&arm.joints[0]),
        model.joint(&arm.joints[1]),
        model.joint(&arm.joints[2]),
    ];
    let [Some(j0), Some(j1), Some(j2)] = joints else {
        return Err(TrialError::Plan(
            "the scene's arm joints are not in the URDF".into(),
        ));
    };
    let gripper = model
        .joint(&arm.gripper_joint)
        .ok_or_else(|| TrialError::Plan("no gripper joint".into()))?;
    let link = model.joints[gripper].parent;
    let base = nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(arm.base_m[0], arm.base_m[1], arm.base_m[2]),
        nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, arm.base_yaw_rad),
    );
    let ik = PointIk {
        model,
        base,
        joints: [j0, j1, j2],
        link,
        // The grip point: between the finger pads' centres (the finger joint's origin plus half a
        // finger length along the tool axis).
        point: Point3::from(
            model.joints[gripper].origin.translation.vector
                + nalgebra::Vector3::new(0.025, 0.0, 0.0),
        ),
    };
    let mut q = vec![0.0; model.joints.len()];
    q[j0] = arm.home_rad[0];
    q[j1] = arm.home_rad[1];
    q[j2] = arm.home_rad[2];
    let o = &scene.object;
    let top = scene.table.top_z_m;
    let grip_z = top + 0.75 * o.size_m[2];
    let tgt = scene.target.centre_xy_m;
    let points = [
        [o.start_m[0], o.start_m[1], grip_z + 0.07],
        [o.start_m[0], o.start_m[1], grip_z],
        [o.start_m[0], o.start_m[1], grip_z + 0.107],
        [tgt[0], tgt[1], grip_z + 0.107],
        [tgt[0], tgt[1], grip_z + 0.005],
    ];
    let mut poses = Vec::new();
    for p in points {
        q = ik
            .solve(&q, &Point3::new(p[0], p[1], p[2]), 1e-5)
            .map_err(|e| TrialError::Plan(format!("grip point {p:?}: {e}")))?;
        poses.push([q[j0], q[j1], q[j2]]);
    }
    Ok(vec![
        Goal::Via(poses[0]),
        Goal::Reach(poses[1], Accuracy::Fine),
        Goal::Grip(true),
        Goal::Via(poses[2]),
        Goal::Via(poses[3]),
        Goal::Reach(poses[4], Accuracy::Coarse),
        Goal::Grip(false),
        Goal::Via(poses[3]),
        Goal::Reach(arm.home_rad, Accuracy::Coarse),
    ])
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

/// The scripted operator doing `scene`'s task ([`task_goals`]) with `config`, its hand at the
/// arm's home pose.
pub fn scripted_operator(
    scene: &Scene,
    model: &Model,
    config: &OperatorConfig,
) -> Result<ScriptedOperator, TrialError> {
    let goals = task_goals(scene, model)?;
    let start_hand = scene.mapping.hand_for(&scene.arm.home_rad);
    Ok(ScriptedOperator::new(
        config,
        &scene.mapping,
        goals,
        start_hand,
    ))
}

/// Run one trial (see the module docs).
pub fn run_trial(
    scene: &Scene,
    model: &Model,
    cfg: &TrialConfig,
) -> Result<TrialResult, TrialError> {
    let mut op = scripted_operator(scene, model, &cfg.operator)?;
    let caps = op.capabilities();
    let mut guard = InputGuard::new(GuardConfig::default());
    let latency = cfg.latency_ms.max(0.0);
    let share = cfg.uplink_share.clamp(0.0, 1.0);
    let seed = cfg.operator.seed;
    let up_cfg = NetemConfig {
        delay_ms: latency * share,
        seed: seed.wrapping_mul(2),
        ..cfg.network
    };
    let down_cfg = NetemConfig {
        delay_ms: latency * (1.0 - share),
        seed: seed.wrapping_mul(2).wrapping_add(1),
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
    // A virtual clock: stages are not charged their compute time, so a seed gives one run.
    let mut remote = RemoteSite::new(
        scene,
        model,
        &RemoteConfig {
            fps: cfg.fps,
            feedback_hz: cfg.feedback_hz,
            video: full.then_some(codec),
            charge_compute: false,
        },
        remote_end,
        &key,
    )?;
    if full {
        let src = VideoSource::open(&scene.background_source())
            .map_err(|e| TrialError::Plan(e.to_string()))?;
        remote.set_source(src);
    }
    let mut site = OperatorSite::new(
        &SiteConfig {
            fps: cfg.fps,
            filter: cfg.filter.clone(),
            predictors: cfg.predictors,
            horizon_s: Horizon::from_latency_ms(cfg.latency_ms, cfg.fps).seconds(),
            horizon_source: cfg.horizon_source,
            video: full,
            vibration: cfg.vibration,
            charge_compute: false,
        },
        op_end,
        &key,
    )?;
    let mut vr = match (full, cfg.vr) {
        (true, true) => Some(
            VrView::new(&Default::default(), 80).map_err(|e| TrialError::Plan(e.to_string()))?,
        ),
        _ => None,
    };
    let mut frames = 0;
    let mut sse = 0.0;
    let mut k: u64 = 0;
    let mut done = None;
    let mut events = Vec::new();
    let mut goal_seen = usize::MAX;
    let mut grasp_seen = 0;
    let mut contacts_seen = 0;
    let mut guard_seen = 0;
    let mut buttons_seen = 0;
    let mut vibrating = false;
    let mut trace = Vec::new();
    let telemetry = match &cfg.rrd {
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
    };
    let mut probes = telemetry
        .as_ref()
        .map(|t| (RemoteProbe::new(t), OperatorProbe::new(t)));
    while done.is_none() {
        let t = k as f64 * DT;
        if t > cfg.timeout_s {
            break;
        }
        // Operator site: read the hand (through the guard); while the guard holds, nothing new
        // is sent and the arm keeps its last target.
        let read = op.read(t);
        let hand = guard.accept(t, read).copied();
        if let Some(ev) = guard.events().get(guard_seen) {
            events.push((t, format!("operator input: {ev:?}")));
            guard_seen = guard.events().len();
        }
        if let Some(h) = hand.filter(|h| h.buttons != buttons_seen) {
            buttons_seen = h.buttons;
            events.push((t, format!("operator: buttons {:#04b}", h.buttons)));
        }
        let sound = hand.filter(|_| !guard.holding());
        let mut vr_jpeg = None;
        if site.step(t, sound.as_ref())? {
            if let Some(d) = site.latest() {
                if let (Some(st), Some(h)) = (d.state, hand) {
                    let implied = op.hand_for(&st.arm_q);
                    for i in 0..3 {
                        sse += (implied[i] - h.joints[i]).to_degrees().powi(2);
                    }
                    frames += 1;
                    trace.push(AngleSample {
                        t: d.shown_at,
                        hand: h.joints,
                        shown: implied,
                    });
                    op.show(Shown {
                        t: d.shown_at,
                        arm_q: st.arm_q,
                        grasped: st.grasped,
                    });
                }
                if let (Some(v), Some(img)) = (&mut vr, &d.image) {
                    let f = v
                        .process(img)
                        .map_err(|e| TrialError::Plan(e.to_string()))?;
                    if probes.is_some() {
                        vr_jpeg = Some(f.jpeg);
                    }
                }
            }
        }
        if site.vibrating() != vibrating {
            vibrating = site.vibrating();
            events.push((
                t,
                format!(
                    "operator: vibration {}",
                    if vibrating { "starts" } else { "stops" }
                ),
            ));
        }
        // The device renders the vibration, clamped like every force.
        op.command_force(clamp_force(
            site.vibration_force(t),
            caps.max_continuous_force_n,
        ))
        .map_err(|e| TrialError::Plan(e.to_string()))?;
        if let Some((_, p)) = &mut probes {
            p.record(t, &site, hand.as_ref(), vr_jpeg.as_deref())?;
        }
        // Remote site: apply control, step the twin, send state, video and feedback.
        remote.step(t)?;
        if let Some((p, _)) = &mut probes {
            p.record(t, &remote)?;
        }
        let twin = remote.twin();
        if op.goal_index() != goal_seen {
            goal_seen = op.goal_index();
            let a = twin.arm_state();
            events.push((
                t,
                format!(
                    "operator works on goal {goal_seen}; arm at [{:.3} {:.3} {:.3}], gripper {:.4} m",
                    a[0].q,
                    a[1].q,
                    a[2].q,
                    twin.gripper_state().q
                ),
            ));
        }
        for (tg, g) in &twin.grasp_events()[grasp_seen..] {
            events.push((
                *tg,
                format!("twin: grasp {}", if *g { "on" } else { "off" }),
            ));
        }
        grasp_seen = twin.grasp_events().len();
        for c in &twin.events()[contacts_seen..] {
            events.push((
                c.t,
                format!(
                    "twin: finger {} contact {} ({:.1} N)",
                    c.finger,
                    if c.started { "start" } else { "stop" },
                    c.force_n
                ),
            ));
        }
        contacts_seen = twin.events().len();
        done = op.done_at();
        k += 1;
    }
    let twin = remote.twin();
    let o = twin.object_pose().translation.vector;
    events.push((
        k as f64 * DT,
        format!(
            "object at ({:.3}, {:.3}, {:.3}) m; finger forces {:?} N",
            o.x,
            o.y,
            o.z,
            twin.finger_forces()
        ),
    ));
    if let Some(tel) = &telemetry {
        for (t, e) in &events {
            tel.event(*t, e)?;
        }
        tel.finish()?;
    }
    let tg = &scene.target;
    let success = (o.x - tg.centre_xy_m[0]).abs() <= tg.size_xy_m[0] / 2.0
        && (o.y - tg.centre_xy_m[1]).abs() <= tg.size_xy_m[1] / 2.0;
    let s = site.stats();
    let rtt = mean_finite(s.rtt_ms.iter().copied());
    // Drops: grasps lost while the operator still held the button and not regained within
    // 0.2 s (a brief loss of contact force while carrying is not a drop).
    let releases: Vec<f64> = events
        .iter()
        .filter(|(_, e)| e == "operator: buttons 0b00")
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
    Ok(TrialResult {
        metrics: TrialMetrics {
            completion_s: done,
            success,
            submovements: op.submovements(),
            frames,
            frames_lost: s.skipped as usize,
            rtt_ms: rtt,
            rejected: site.rejected() + remote.rejected(),
            compute_ms: s.predictor_time.as_secs_f64() * 1e3,
            sse_deg2: sse,
            drops,
            knocked_over,
            glass_to_glass_ms: mean_finite(s.glass_to_glass_ms.iter().copied()),
            horizon_ms: mean_finite(s.horizon_ms.iter().copied()),
        },
        events,
        angles: trace,
    })
}

/// One row of the sweep's table: a predictor at a latency over all repeats (thesis Table 2, with
/// Tables 3 and 4's measures).
#[derive(Debug, Clone, serde::Serialize)]
pub struct SweepRow {
    /// Predictor.
    pub filter: String,
    /// Latency, milliseconds.
    pub latency_ms: f64,
    /// Trials run.
    pub repeats: usize,
    /// Trials that finished with the object in the target.
    pub successes: usize,
    /// Trials that finished at all (the rest timed out).
    pub finished: usize,
    /// Mean completion time of the finished trials, milliseconds.
    pub completion_ms_mean: f64,
    /// Its standard deviation across repeats, milliseconds.
    pub completion_ms_sd: f64,
    /// Mean completion time minus that of hold-last at 0 ms (or, without that row, of the same
    /// predictor's lowest latency), milliseconds (thesis Table 2's "dt").
    pub deviation_ms: f64,
    /// Mean SSE per trial between displayed and true hand angles, degree².
    pub sse_deg2: f64,
    /// SSE per displayed frame, degree² (comparable across predictors whose trials show
    /// different numbers of frames).
    pub sse_per_frame_deg2: f64,
    /// Mean frames displayed per trial.
    pub frames: f64,
    /// Mean frames lost (or dropped as out of order) per trial.
    pub frames_lost: f64,
    /// Mean measured round trip, milliseconds.
    pub rtt_ms: f64,
    /// Mean glass-to-glass latency of the displayed frames, milliseconds.
    pub glass_to_glass_ms: f64,
    /// Mean prediction horizon, milliseconds.
    pub horizon_ms: f64,
    /// Grasps lost before release, all trials together.
    pub drops: usize,
    /// Trials that ended with the object tipped or off the table.
    pub knock_overs: usize,
    /// Mean predictor compute time per trial, milliseconds.
    pub compute_ms: f64,
    /// Mean sub-movements per trial.
    pub submovements: f64,
}

/// What a sweep runs.
#[derive(Debug, Clone)]
pub struct SweepSpec {
    /// Predictors.
    pub filters: Vec<String>,
    /// Latencies, milliseconds.
    pub latencies_ms: Vec<f64>,
    /// Trials per predictor × latency.
    pub repeats: usize,
    /// Seed of the first repeat; repeat r uses seed + r.
    pub seed: u64,
    /// Worker threads.
    pub threads: usize,
    /// Run only shard `I` of `N` (trials whose index in the full sweep is I modulo N), so that a
    /// sweep can run as a job array; [`summarize`] merges the shards' records.
    pub shard: Option<(usize, usize)>,
    /// Report progress on standard error as trials finish.
    pub progress: bool,
    /// Log the first repeat of each predictor × latency to a Rerun recording in this folder
    /// ([`crate::telemetry::trial_file`]).
    pub rrd_dir: Option<std::path::PathBuf>,
}

/// One trial of a sweep.
#[derive(Debug, Clone)]
pub struct TrialRun {
    /// Predictor.
    pub filter: String,
    /// Latency, milliseconds.
    pub latency_ms: f64,
    /// Operator seed.
    pub seed: u64,
    /// What it measured.
    pub result: TrialResult,
}

/// Run `spec.repeats` trials (seeds `seed`, `seed + 1`, …) for every filter × latency, on
/// `spec.threads` threads. The same seeds give the same numbers whatever the thread count.
pub fn sweep(
    scene: &Scene,
    model: &Model,
    base: &TrialConfig,
    spec: &SweepSpec,
) -> Result<(Vec<SweepRow>, Vec<TrialRun>), TrialError> {
    let (filters, latencies_ms, repeats, seed, threads) = (
        &spec.filters,
        &spec.latencies_ms,
        spec.repeats,
        spec.seed,
        spec.threads,
    );
    let mut jobs = Vec::new();
    let mut index = 0usize;
    for f in filters {
        for &l in latencies_ms {
            for r in 0..repeats as u64 {
                if spec.shard.is_none_or(|(i, n)| index % n.max(1) == i) {
                    jobs.push((f.clone(), l, seed + r));
                }
                index += 1;
            }
        }
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let finished = std::sync::atomic::AtomicUsize::new(0);
    let total = jobs.len();
    let results: std::sync::Mutex<Vec<Option<Result<TrialResult, TrialError>>>> =
        std::sync::Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((f, l, sd)) = jobs.get(i) else { break };
                let mut cfg = base.clone();
                cfg.filter = f.clone();
                cfg.latency_ms = *l;
                cfg.operator.seed = *sd;
                if let Some(dir) = spec.rrd_dir.as_deref().filter(|_| *sd == seed) {
                    cfg.rrd = Some(crate::telemetry::trial_file(dir, f, *l, *sd));
                }
                let r = run_trial(scene, model, &cfg);
                let n = finished.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
                if spec.progress {
                    let width = 30;
                    let filled = width * n / total.max(1);
                    eprint!(
                        "\r[{}{}] {n}/{total} trials",
                        "#".repeat(filled),
                        ".".repeat(width - filled)
                    );
                    if n == total {
                        eprintln!();
                    }
                }
                if let Ok(mut v) = results.lock() {
                    v[i] = Some(r);
                }
            });
        }
    });
    let results = results
        .into_inner()
        .map_err(|_| TrialError::Plan("a trial thread panicked".into()))?;
    let mut all = Vec::with_capacity(jobs.len());
    for ((filter, latency_ms, seed), r) in jobs.into_iter().zip(results) {
        let result = r.ok_or_else(|| TrialError::Plan("a trial did not run".into()))??;
        all.push(TrialRun {
            filter,
            latency_ms,
            seed,
            result,
        });
    }
    let records: Vec<TrialRecord> = all.iter().map(TrialRecord::of).collect();
    let rows = summarize(&records, filters, latencies_ms);
    Ok((rows, all))
}

/// One trial's numbers, as written to `trials.json` and read back to merge shards.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrialRecord {
    /// Predictor.
    pub filter: String,
    /// Latency, milliseconds.
    pub latency_ms: f64,
    /// Operator seed.
    pub seed: u64,
    /// What it measured.
    #[serde(flatten)]
    pub metrics: TrialMetrics,
}

impl TrialRecord {
    /// The numbers of a run.
    pub fn of(run: &TrialRun) -> Self {
        TrialRecord {
            filter: run.filter.clone(),
            latency_ms: run.latency_ms,
            seed: run.seed,
            metrics: run.result.metrics.clone(),
        }
    }
}

/// Mean of the finite values, NaN if none.
fn mean_finite(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v
        .filter(|x| x.is_finite())
        .fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Tabulate trial records per predictor × latency (in the order given); the deviation "dt" is
/// taken from the hold-last 0 ms row when there is one (the thesis's "standard spending time",
/// the task without latency), else from each predictor's lowest latency.
pub fn summarize(
    records: &[TrialRecord],
    filters: &[String],
    latencies_ms: &[f64],
) -> Vec<SweepRow> {
    let mut rows: Vec<SweepRow> = Vec::new();
    for f in filters {
        for &l in latencies_ms {
            let trials: Vec<&TrialMetrics> = records
                .iter()
                .filter(|x| &x.filter == f && x.latency_ms == l)
                .map(|x| &x.metrics)
                .collect();
            if trials.is_empty() {
                continue;
            }
            let times: Vec<f64> = trials
                .iter()
                .filter_map(|r| r.completion_s)
                .map(|t| t * 1e3)
                .collect();
            let n = trials.len().max(1) as f64;
            let mean = if times.is_empty() {
                f64::NAN
            } else {
                times.iter().sum::<f64>() / times.len() as f64
            };
            let sd = if times.len() > 1 {
                (times.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / (times.len() - 1) as f64)
                    .sqrt()
            } else {
                0.0
            };
            rows.push(SweepRow {
                filter: f.clone(),
                latency_ms: l,
                repeats: trials.len(),
                successes: trials
                    .iter()
                    .filter(|r| r.success && r.completion_s.is_some())
                    .count(),
                finished: times.len(),
                completion_ms_mean: mean,
                completion_ms_sd: sd,
                deviation_ms: f64::NAN,
                sse_deg2: trials.iter().map(|r| r.sse_deg2).sum::<f64>() / n,
                sse_per_frame_deg2: trials.iter().map(|r| r.sse_deg2).sum::<f64>()
                    / trials.iter().map(|r| r.frames).sum::<usize>().max(1) as f64,
                frames: trials.iter().map(|r| r.frames as f64).sum::<f64>() / n,
                frames_lost: trials.iter().map(|r| r.frames_lost as f64).sum::<f64>() / n,
                rtt_ms: mean_finite(trials.iter().map(|r| r.rtt_ms)),
                glass_to_glass_ms: mean_finite(trials.iter().map(|r| r.glass_to_glass_ms)),
                horizon_ms: mean_finite(trials.iter().map(|r| r.horizon_ms)),
                compute_ms: trials.iter().map(|r| r.compute_ms).sum::<f64>() / n,
                submovements: trials.iter().map(|r| r.submovements as f64).sum::<f64>() / n,
                drops: trials.iter().map(|r| r.drops).sum(),
                knock_overs: trials.iter().filter(|r| r.knocked_over).count(),
            });
        }
    }
    // Deviation from the no-latency time: the hold-last 0 ms row if there is one, else the
    // predictor's own lowest latency.
    let reference = rows
        .iter()
        .find(|r| r.filter == "hold" && r.latency_ms == 0.0)
        .map(|r| r.completion_ms_mean);
    let own: Vec<(String, f64)> = filters
        .iter()
        .filter_map(|f| {
            rows.iter()
                .filter(|r| &r.filter == f)
                .min_by(|a, b| a.latency_ms.total_cmp(&b.latency_ms))
                .map(|r| (f.clone(), r.completion_ms_mean))
        })
        .collect();
    for r in &mut rows {
        let base = reference.or_else(|| own.iter().find(|(f, _)| *f == r.filter).map(|x| x.1));
        r.deviation_ms = base.map(|b| r.completion_ms_mean - b).unwrap_or(f64::NAN);
    }
    rows
}

/// The sweep as thesis Table 2 (Markdown), with success rates and Tables 3–4's measures.
pub fn markdown_table(rows: &[SweepRow]) -> String {
    let mut s = String::from(
        "| latency | filter | completion (ms) | ± sd | deviation (ms) | success | sub-movements | SSE/trial (deg²) | compute/trial (ms) | RTT (ms) |\n|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let ms = |v: f64| {
        if v.is_finite() {
            format!("{v:.0}")
        } else {
            "–".into()
        }
    };
    for r in rows {
        s.push_str(&format!(
            "| {} ms | {} | {} | {} | {} | {}/{} | {:.1} | {:.0} | {:.3} | {:.0} |\n",
            r.latency_ms,
            r.filter,
            ms(r.completion_ms_mean),
            ms(r.completion_ms_sd),
            ms(r.deviation_ms),
            r.successes,
            r.repeats,
            r.submovements,
            r.sse_deg2,
            r.compute_ms,
            r.rtt_ms
        ));
    }
    s
}

/// The sweep as the thesis's three tables (Markdown): Table 2, completion time and its deviation
/// per latency × predictor with the spread and the success rate; Table 3, the SSE between the
/// angles shown and the true ones at display time, per displayed frame and scaled to 100 frames;
/// Table 4, the predictor's compute time per trial and per frame. Then what else happened:
/// drops, knock-overs, frames lost, measured round trip and glass-to-glass latency.
pub fn thesis_tables(rows: &[SweepRow]) -> String {
    let mut filters: Vec<&str> = Vec::new();
    let mut latencies: Vec<f64> = Vec::new();
    for r in rows {
        if !filters.contains(&r.filter.as_str()) {
            filters.push(&r.filter);
        }
        if !latencies.contains(&r.latency_ms) {
            latencies.push(r.latency_ms);
        }
    }
    let num = |v: f64, d: usize| {
        if v.is_finite() {
            format!("{v:.d$}")
        } else {
            "–".into()
        }
    };
    // One table: a row per latency, a column per predictor, `show` filling each cell; below a
    // latency's row, the thesis's numbers for the same cells where it has them.
    type Thesis<'a> = &'a dyn Fn(&str, f64) -> Option<String>;
    let table = |title: &str, show: &dyn Fn(&SweepRow) -> String, thesis: Thesis| {
        let mut t = format!("{title}\n\n| latency |");
        for f in &filters {
            t.push_str(&format!(" {f} |"));
        }
        t.push_str("\n|---:|");
        for _ in &filters {
            t.push_str("---:|");
        }
        t.push('\n');
        for &l in &latencies {
            t.push_str(&format!("| {l} ms |"));
            for f in &filters {
                match rows.iter().find(|r| r.filter == *f && r.latency_ms == l) {
                    Some(r) => t.push_str(&format!(" {} |", show(r))),
                    None => t.push_str(" |"),
                }
            }
            t.push('\n');
            let theirs: Vec<Option<String>> = filters.iter().map(|f| thesis(f, l)).collect();
            if theirs.iter().any(|c| c.is_some()) {
                t.push_str("| ↳ thesis |");
                for c in theirs {
                    t.push_str(&format!(" {} |", c.unwrap_or_default()));
                }
                t.push('\n');
            }
        }
        t
    };
    let none: Thesis = &|_, _| None;
    [
        table(
            "Table 2 — mean completion time, ms (± sd across repeats), deviation dt from the no-latency time, placed/trials; ↳ thesis: its mean and dt",
            &|r| {
                format!(
                    "{} ± {} (dt {}), {}/{}",
                    num(r.completion_ms_mean, 0),
                    num(r.completion_ms_sd, 0),
                    num(r.deviation_ms, 0),
                    r.successes,
                    r.repeats
                )
            },
            &|f, l| thesis::table2(f, l).map(|(m, d)| format!("{m:.0} (dt {d:.0})")),
        ),
        table(
            "Table 3 — SSE between the hand angles shown and the true ones at display time, degree² per 340 frames (the thesis's count)",
            &|r| num(thesis::FRAMES * r.sse_per_frame_deg2, 0),
            &|f, l| thesis::table3(f, l).map(|v| format!("{v:.0}")),
        ),
        table(
            "Table 4 — predictor compute time per trial, ms (per displayed frame, µs)",
            &|r| {
                format!(
                    "{} ({})",
                    num(r.compute_ms, 3),
                    num(1e3 * r.compute_ms / r.frames.max(1.0), 2)
                )
            },
            &|f, l| {
                thesis::table4(f, l)
                    .map(|v| format!("{v:.0} per 340 frames ({:.0})", 1e3 * v / thesis::FRAMES))
            },
        ),
        table(
            "What else happened — drops / knock-overs (all trials), frames lost per trial, round trip, glass-to-glass latency and prediction horizon, ms",
            &|r| {
                format!(
                    "{} / {}, {} lost, rtt {}, g2g {}, horizon {}",
                    r.drops,
                    r.knock_overs,
                    num(r.frames_lost, 1),
                    num(r.rtt_ms, 0),
                    num(r.glass_to_glass_ms, 0),
                    num(r.horizon_ms, 0)
                )
            },
            none,
        ),
    ]
    .join("\n")
}
