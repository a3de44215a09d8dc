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

use std::collections::VecDeque;

use nalgebra::Point3;

use crate::filters::{self, Horizon, PredictorConfig, Sample};
use crate::haptics::operator::{Goal, OperatorConfig, ScriptedOperator, Shown};
use crate::haptics::HapticDevice;
use crate::sim::ik::PointIk;
use crate::sim::physics::{PhysicsError, Twin, DT};
use crate::sim::{Model, Scene};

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
    /// Give up after this much sim time, seconds.
    pub timeout_s: f64,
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
            timeout_s: 60.0,
        }
    }
}

/// What a trial measured.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    /// When the operator saw the task done, seconds; None if it timed out.
    pub completion_s: Option<f64>,
    /// Whether the object ended inside the target region.
    pub success: bool,
    /// Sub-movements the operator made.
    pub submovements: usize,
    /// Frames displayed.
    pub frames: usize,
    /// What happened, in time order: (sim time, event).
    pub events: Vec<(f64, String)>,
    /// Σ over displayed frames of the squared difference between the hand angles the display
    /// implied and the operator's true hand angles at display time, degree² (thesis Table 3).
    pub sse_deg2: f64,
}

/// The task's goals in the arm's joint space for a scene: above the object, down to it, grasp,
/// lift 10 cm, over the target, down, release, up, home (position IK of the grip point).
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
        Goal::Reach(poses[0]),
        Goal::Reach(poses[1]),
        Goal::Grip(true),
        Goal::Reach(poses[2]),
        Goal::Reach(poses[3]),
        Goal::Reach(poses[4]),
        Goal::Grip(false),
        Goal::Reach(poses[3]),
        Goal::Reach(arm.home_rad),
    ])
}

/// Run one trial (see the module docs).
pub fn run_trial(
    scene: &Scene,
    model: &Model,
    cfg: &TrialConfig,
) -> Result<TrialResult, TrialError> {
    let mut twin = Twin::new(scene, model)?;
    let goals = task_goals(scene, model)?;
    let mut predictor = filters::build(&cfg.filter, &cfg.predictors)?;
    let probe = ScriptedOperator::new(&cfg.operator, &scene.mapping, Vec::new(), [0.0; 3]);
    let start_hand = probe.hand_for(&scene.arm.home_rad);
    let mut op = ScriptedOperator::new(&cfg.operator, &scene.mapping, goals, start_hand);
    let latency = cfg.latency_ms.max(0.0) / 1000.0;
    let up_delay = latency * cfg.uplink_share.clamp(0.0, 1.0);
    let down_delay = latency - up_delay;
    let horizon = Horizon::from_latency_ms(cfg.latency_ms, cfg.fps).seconds();
    let frame = 1.0 / cfg.fps;
    let mut uplink: VecDeque<(f64, [f64; 3], u32)> = VecDeque::new();
    let mut downlink: VecDeque<(f64, Shown)> = VecDeque::new();
    let (mut next_up, mut next_frame) = (0.0, 0.0);
    let mut frames = 0;
    let mut sse = 0.0;
    let mut k: u64 = 0;
    let mut done = None;
    let mut events = Vec::new();
    let mut goal_seen = usize::MAX;
    let mut grasp_seen = 0;
    let mut contacts_seen = 0;
    let mut buttons_seen = 0;
    while done.is_none() {
        let t = k as f64 * DT;
        if t > cfg.timeout_s {
            break;
        }
        let hand = op.read(t).map_err(|e| TrialError::Plan(e.to_string()))?;
        if hand.buttons != buttons_seen {
            buttons_seen = hand.buttons;
            events.push((t, format!("operator: buttons {:#04b}", hand.buttons)));
        }
        if t + 1e-9 >= next_up {
            next_up += frame;
            predictor.observe(&Sample::new(t, hand.joints))?;
            let q = predictor.predict(horizon);
            uplink.push_back((t + up_delay, q, hand.buttons));
        }
        while uplink.front().is_some_and(|m| m.0 <= t + 1e-9) {
            if let Some((_, q, buttons)) = uplink.pop_front() {
                twin.set_arm_targets(&scene.mapping.targets(&q));
                twin.set_gripper_closed(buttons & 1 == 1);
            }
        }
        twin.step();
        if t + 1e-9 >= next_frame {
            next_frame += frame;
            let s = twin.arm_state();
            downlink.push_back((
                t + down_delay,
                Shown {
                    t: 0.0,
                    arm_q: [s[0].q, s[1].q, s[2].q],
                    grasped: twin.grasped(),
                },
            ));
        }
        while downlink.front().is_some_and(|m| m.0 <= t + 1e-9) {
            if let Some((arrival, mut shown)) = downlink.pop_front() {
                shown.t = arrival;
                let implied = op.hand_for(&shown.arm_q);
                for i in 0..3 {
                    sse += (implied[i] - hand.joints[i]).to_degrees().powi(2);
                }
                frames += 1;
                op.show(shown);
            }
        }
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
    let tg = &scene.target;
    let success = (o.x - tg.centre_xy_m[0]).abs() <= tg.size_xy_m[0] / 2.0
        && (o.y - tg.centre_xy_m[1]).abs() <= tg.size_xy_m[1] / 2.0;
    Ok(TrialResult {
        completion_s: done,
        success,
        submovements: op.submovements(),
        frames,
        events,
        sse_deg2: sse,
    })
}
