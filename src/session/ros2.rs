//! The twin as a ROS 2 robot (`teletwin remote --ros2`): the remote's twin stepped at 1 kHz in
//! real time, its joints published on `/joint_states` at 100 Hz with stamps from the twin's clock,
//! its object's pose and contact signal with them, its URDF on `/robot_description`, and position commands taken from a forward position
//! controller's topic ([`crate::ros2::RobotNode`]). Any ROS 2 node can watch it or drive it.

use std::time::Instant;

use super::clock::{Clock, WallClock};
use super::live::stopped;
use super::SessionError;
use crate::ros2::{Graph, RobotNode, Topics};
use crate::sim::{Model, Scene, Twin};

/// Joint states a second.
pub const JOINT_STATE_HZ: f64 = 100.0;

/// What a ROS 2 robot session did.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Report {
    /// How long it ran, seconds.
    pub seconds: f64,
    /// Joint state messages published.
    pub published: u64,
    /// Commands applied.
    pub commands: u64,
    /// Commands refused, by reason.
    pub refused: Vec<(&'static str, u64)>,
    /// Physics ticks the loop could not keep up with (skipped, not run late).
    pub ticks_skipped: u64,
}

impl std::fmt::Display for Ros2Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let refused: u64 = self.refused.iter().map(|(_, n)| n).sum();
        write!(
            f,
            "remote (ROS 2): {:.1} s, {} joint states published, {} commands applied, {} refused",
            self.seconds, self.published, self.commands, refused
        )?;
        if refused > 0 {
            let r: Vec<String> = self
                .refused
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            write!(f, " (by reason: {})", r.join(", "))?;
        }
        write!(f, ", {} ticks skipped", self.ticks_skipped)
    }
}

/// The names and values of every joint the robot reports: the servoed arm joints in the scene's
/// order, then the gripper's driving joint.
fn joint_names(scene: &Scene) -> Vec<String> {
    let mut names = scene.arm.joints.clone();
    names.push(scene.arm.gripper_joint.clone());
    names
}

/// Run the twin of `scene` as a ROS 2 robot on `graph` for `seconds` (or until Ctrl-C), its URDF
/// text `urdf` published as its description; its clock starts at `start()`, once the twin and
/// the node are made (as [`super::live::run_remote`]'s does).
pub fn run_ros2_robot(
    scene: &Scene,
    model: &Model,
    urdf: String,
    graph: Graph,
    topics: &Topics,
    seconds: f64,
    start: impl FnOnce() -> Instant,
) -> Result<Ros2Report, SessionError> {
    let mut twin = Twin::new(scene, model)?;
    let mut node = RobotNode::new("teletwin_twin", graph, topics, urdf, scene.arm.joints.len())?;
    let names = joint_names(scene);
    let mut clock = WallClock::from(start());
    let (mut next_state, mut commands) = (0.0, 0u64);
    let (mut q, mut v) = (Vec::new(), Vec::new());
    let mut touching = None;
    loop {
        // One physics step per tick; ticks the loop fell behind on are skipped by the clock
        // (and counted), so a stall never makes the twin race after it.
        let t = clock.tick();
        if t >= seconds || stopped() {
            break;
        }
        if let Some(c) = node.take_command() {
            twin.set_arm_targets(&c);
            commands += 1;
        }
        if let Some(g) = node.take_gripper_command() {
            // The twin's gripper is open or closed: whichever the command is nearer.
            let arm = &scene.arm;
            twin.set_gripper_closed(
                (g - arm.gripper_closed_m).abs() < (g - arm.gripper_open_m).abs(),
            );
            commands += 1;
        }
        twin.step();
        if twin.time() + 1e-9 >= next_state {
            next_state += 1.0 / JOINT_STATE_HZ;
            q.clear();
            v.clear();
            for s in twin.arm_state() {
                q.push(s.q);
                v.push(s.v);
            }
            let g = twin.gripper_state();
            q.push(g.q);
            v.push(g.v);
            node.publish_joint_states(twin.time(), &names, &q, &v);
            let o = twin.object_pose();
            let (p, r) = (o.translation.vector, o.rotation);
            node.publish_object_pose(twin.time(), [p.x, p.y, p.z], [r.i, r.j, r.k, r.w]);
            // The contact signal, when it changes (reliable: no change is lost).
            let now = twin.touching().iter().any(|t| *t);
            if touching != Some(now) {
                touching = Some(now);
                node.publish_contact(now);
            }
        }
    }
    Ok(Ros2Report {
        seconds: clock.now(),
        published: node.published(),
        commands,
        refused: node.refused().iter().map(|(r, n)| (r.name(), *n)).collect(),
        ticks_skipped: clock.skipped(),
    })
}
