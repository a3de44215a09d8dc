//! The scene's pick-and-place task as the scripted operator's goals (thesis 4.1): to the object,
//! grab it, put it at the fixed place, back to the start.

use nalgebra::Point3;

use super::operator::{Accuracy, Goal, OperatorConfig, ScriptedOperator};
use crate::sim::drive::{Drive, DriveError};
use crate::sim::ik::{IkError, PointIk};
use crate::sim::{Model, Scene};

/// Why the task cannot be planned in a scene.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TaskError {
    /// The operator configuration's velocity profile cannot be built.
    #[error("the scripted operator's {which}: {source}")]
    Profile {
        /// Which shape.
        which: &'static str,
        /// Why.
        #[source]
        source: super::profile::ProfileError,
    },
    /// The scene names arm or gripper joints the URDF lacks.
    #[error("planning the task: the URDF has no joint `{0}` that the scene names")]
    NoJoint(String),
    /// A grip point of the task is out of the arm's reach.
    #[error("planning the task: grip point {point:?} m")]
    Unreachable {
        /// The point, metres (world frame).
        point: [f64; 3],
        /// Why the IK failed.
        #[source]
        source: IkError,
    },
    /// A grip point asks the stylus for a position beyond the Omni's reach (a Cartesian
    /// mapping's scale or centre does not fit the task).
    #[error("planning the task: grip point {point:?} m needs the stylus beyond the Omni's reach ({source})")]
    BeyondHand {
        /// The point, metres (world frame).
        point: [f64; 3],
        /// The stylus position asked for.
        #[source]
        source: crate::filters::omni::OutOfReach,
    },
    /// A grip point asks the Omni for a joint angle outside its range (the input guard would
    /// refuse the hand there).
    #[error(
        "planning the task: grip point {point:?} m needs Omni joint {joint} at {angle_rad:.3} rad, \
         outside its range [{lo}, {hi}] (move `cartesian.centre_m` or change `cartesian.scale`)"
    )]
    OutsideDevice {
        /// The point, metres (world frame).
        point: [f64; 3],
        /// The Omni joint (1–3).
        joint: usize,
        /// The angle asked for.
        angle_rad: f64,
        /// The joint's range.
        lo: f64,
        /// The joint's range.
        hi: f64,
    },
    /// A grip point is outside the box the Cartesian mapping keeps the end-effector in.
    #[error("planning the task: grip point {point:?} m is outside `cartesian.bounds_m`")]
    OutsideBounds {
        /// The point, metres (world frame).
        point: [f64; 3],
    },
    /// The scene's drive cannot be built.
    #[error("planning the task: {0}")]
    Drive(#[from] DriveError),
}

/// The task's grip points (world, metres): above the object, at it, 10 cm up, over the target,
/// at the target; the grip point 3/4 of the object's height above the table.
fn grip_points(scene: &Scene) -> [[f64; 3]; 5] {
    let o = &scene.object;
    let top = scene.table.top_z_m;
    let grip_z = top + 0.75 * o.size_m[2];
    let tgt = scene.target.centre_xy_m;
    [
        [o.start_m[0], o.start_m[1], grip_z + 0.07],
        [o.start_m[0], o.start_m[1], grip_z],
        [o.start_m[0], o.start_m[1], grip_z + 0.107],
        [tgt[0], tgt[1], grip_z + 0.107],
        [tgt[0], tgt[1], grip_z + 0.005],
    ]
}

/// The task's goals in the operator's view (see [`crate::sim::drive`]) from the five poses of
/// [`grip_points`] and home.
fn goals_from(poses: [[f64; 3]; 5], home: [f64; 3]) -> Vec<Goal> {
    vec![
        Goal::Via(poses[0]),
        Goal::Reach(poses[1], Accuracy::Fine),
        Goal::Grip(true),
        Goal::Via(poses[2]),
        Goal::Via(poses[3]),
        Goal::Reach(poses[4], Accuracy::Coarse),
        Goal::Grip(false),
        Goal::Via(poses[3]),
        Goal::Reach(home, Accuracy::Coarse),
    ]
}

/// The task's goals for a Cartesian scene: the hand angles that ask for each grip point, each
/// checked inside the Omni's joint ranges ([`crate::haptics::guard::GuardConfig`]'s, without its slack),
/// inside the mapping's `bounds_m`, and reachable by the arm (the drive's own IK tracking from
/// the previous point, given 50 controls to get there, must put the end-effector within 1 mm of
/// it).
fn cartesian_goals(scene: &Scene, model: &Model, drive: &Drive) -> Result<Vec<Goal>, TaskError> {
    let mut probe = drive.clone();
    let mut poses = [[0.0; 3]; 5];
    for (k, p) in grip_points(scene).into_iter().enumerate() {
        let hand = drive
            .hand_at(&p)
            .unwrap_or(Err(crate::filters::omni::OutOfReach(p)))
            .map_err(|source| TaskError::BeyondHand { point: p, source })?;
        inside_device(p, &hand)?;
        if !drive.within_bounds(&p) {
            return Err(TaskError::OutsideBounds { point: p });
        }
        for _ in 0..49 {
            probe.targets(&hand);
        }
        let reached = probe.targets(&hand).to_vec();
        let off = drive.end_effector(&reached).map_or(f64::INFINITY, |e| {
            (0..3).map(|i| (e[i] - p[i]).powi(2)).sum::<f64>().sqrt()
        });
        if off > 1e-3 {
            // Which joint limits hold the hand back where it came closest.
            let mut q = vec![0.0; model.joints.len()];
            for (&ji, v) in drive.arm_joints().iter().zip(&reached) {
                q[ji] = *v;
            }
            return Err(TaskError::Unreachable {
                point: p,
                source: IkError {
                    tolerance_m: 1e-3,
                    residual_m: off,
                    at_limits: crate::sim::ik::limits_met(model, drive.arm_joints(), &q),
                },
            });
        }
        poses[k] = hand;
    }
    let home = drive.home_view();
    inside_device(drive.end_effector(drive.home()).unwrap_or_default(), &home)?;
    Ok(goals_from(poses, home))
}

/// Whether the hand angles asking for `point` are inside the Omni's joint ranges.
fn inside_device(point: [f64; 3], hand: &[f64; 3]) -> Result<(), TaskError> {
    let ranges = crate::haptics::guard::GuardConfig::default().joint_range_rad;
    for (i, (&a, (lo, hi))) in hand.iter().zip(ranges).enumerate() {
        if !(lo..=hi).contains(&a) {
            return Err(TaskError::OutsideDevice {
                point,
                joint: i + 1,
                angle_rad: a,
                lo,
                hi,
            });
        }
    }
    Ok(())
}

/// The task's goals in the operator's view for a scene: via a point above the object down to
/// it (fine), grasp, via a point 10 cm up and one over the target down to the target (coarse),
/// release, via the point above it home (coarse). The thesis's task (4.1): to the object, grab
/// it, put it at a fixed place, back to the start. With a joint mapping the view is the three
/// arm joints (position IK of the grip point between the finger pads); with a Cartesian one the
/// hand angles that ask for each grip point.
pub fn task_goals(scene: &Scene, model: &Model) -> Result<Vec<Goal>, TaskError> {
    goals_for(scene, model, &Drive::new(scene, model)?)
}

/// [`task_goals`] with the scene's drive already built.
fn goals_for(scene: &Scene, model: &Model, drive: &Drive) -> Result<Vec<Goal>, TaskError> {
    if drive.is_cartesian() {
        return cartesian_goals(scene, model, drive);
    }
    let arm = &scene.arm;
    let joints = [
        model.joint(&arm.joints[0]),
        model.joint(&arm.joints[1]),
        model.joint(&arm.joints[2]),
    ];
    let [Some(j0), Some(j1), Some(j2)] = joints else {
        return Err(TaskError::NoJoint(arm.joints.join(", ")));
    };
    let gripper = model
        .joint(&arm.gripper_joint)
        .ok_or_else(|| TaskError::NoJoint(arm.gripper_joint.clone()))?;
    let link = model.joints[gripper].parent;
    let ik = PointIk {
        model,
        base: crate::sim::scene::base_pose(scene),
        joints: [j0, j1, j2],
        link,
        // The grip point: between the finger pads' centres (the finger joint's origin plus half a
        // finger length along the tool axis).
        point: Point3::from(
            model.joints[gripper].origin.translation.vector
                + nalgebra::Vector3::new(0.025, 0.0, 0.0),
        ),
    };
    let home = arm.home3();
    let mut q = vec![0.0; model.joints.len()];
    q[j0] = home[0];
    q[j1] = home[1];
    q[j2] = home[2];
    let mut poses = [[0.0; 3]; 5];
    for (k, p) in grip_points(scene).into_iter().enumerate() {
        q = ik
            .solve(&q, &Point3::new(p[0], p[1], p[2]), 1e-5)
            .map_err(|source| TaskError::Unreachable { point: p, source })?;
        poses[k] = [q[j0], q[j1], q[j2]];
    }
    Ok(goals_from(poses, home))
}

/// The scripted operator doing `scene`'s task ([`task_goals`]) with `config`, its hand where the
/// arm's home pose is seen ([`Drive::home_view`]).
pub fn scripted_operator(
    scene: &Scene,
    model: &Model,
    config: &OperatorConfig,
) -> Result<ScriptedOperator, TaskError> {
    let drive = Drive::new(scene, model)?;
    let goals = goals_for(scene, model, &drive)?;
    let mapping = scene.view_mapping();
    let start_hand = mapping.hand_for(&drive.home_view());
    let op = ScriptedOperator::new(config, &mapping, goals, start_hand)
        .map_err(|(which, source)| TaskError::Profile { which, source })?;
    // Where the object is seen elsewhere than the scene says, the same task planned for there.
    let (scene, model) = (scene.clone(), model.clone());
    let planned_xy = [scene.object.start_m[0], scene.object.start_m[1]];
    let replan = move |xy: [f64; 2]| {
        let mut seen = scene.clone();
        seen.object.start_m[0] = xy[0];
        seen.object.start_m[1] = xy[1];
        let g = goals_for(&seen, &model, &drive).ok()?;
        Some([*g.first()?, *g.get(1)?, *g.get(3)?])
    };
    Ok(op.with_aim(crate::human::operator::Aim {
        planned_xy,
        replan: std::sync::Arc::new(replan),
    }))
}

/// Whether a person has done the task, judged on what their display shows (the state frames), as
/// the scripted operator judges its own: the object resting inside the target region, let go,
/// and the arm back at its home pose. A person's trial ends when it says so.
#[derive(Debug, Clone)]
pub struct TaskJudge {
    target: crate::sim::scene::Target,
    resting_z_m: f64,
    home: [f64; 3],
    home_tolerance_rad: f64,
    done_at: Option<f64>,
    placed: bool,
}

impl TaskJudge {
    /// The judge of `scene`'s task; the arm is home within `home_tolerance_rad` of each of its
    /// three mapped angles (the operator's view, [`Drive::view`]).
    pub fn new(scene: &Scene, model: &Model, home_tolerance_rad: f64) -> Result<Self, DriveError> {
        let drive = Drive::new(scene, model)?;
        Ok(TaskJudge {
            target: scene.target.clone(),
            resting_z_m: scene.table.top_z_m + scene.object.size_m[2] / 2.0,
            home: drive.home_view(),
            home_tolerance_rad,
            done_at: None,
            placed: false,
        })
    }

    /// Look at the state shown at `t`; true once the task is done.
    pub fn observe(&mut self, t: f64, s: &crate::net::wire::StateFrame) -> bool {
        let o = s.object_m;
        let tg = &self.target;
        self.placed = !s.grasped
            && (o[0] - tg.centre_xy_m[0]).abs() <= tg.size_xy_m[0] / 2.0
            && (o[1] - tg.centre_xy_m[1]).abs() <= tg.size_xy_m[1] / 2.0
            && (o[2] - self.resting_z_m).abs() < 0.01;
        let home = s
            .arm_q
            .iter()
            .zip(&self.home)
            .all(|(q, h)| (q - h).abs() <= self.home_tolerance_rad);
        if self.done_at.is_none() && self.placed && home {
            self.done_at = Some(t);
        }
        self.done_at.is_some()
    }

    /// When the task was seen done.
    pub fn done_at(&self) -> Option<f64> {
        self.done_at
    }

    /// Whether the last state shown had the object resting in the target, let go.
    pub fn placed(&self) -> bool {
        self.placed
    }
}
