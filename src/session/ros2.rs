//! The twin as a ROS 2 robot (`teletwin remote --ros2`): the remote's twin stepped at 1 kHz in
//! real time, its joints published on `/joint_states` at 100 Hz with stamps from the twin's clock,
//! its object's pose and contact signal with them, its URDF on `/robot_description`, and position commands taken from a forward position
//! controller's topic ([`crate::ros2::RobotNode`]). Any ROS 2 node can watch it or drive it.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::clock::{Clock, Stopwatch, WallClock};
use super::SessionError;
use crate::media::render::{Poses, Renderer};
use crate::media::source::VideoSource;
use crate::ros2::msg::CameraInfo;
use crate::ros2::{CameraOut, Graph, RobotNode, Topics};
use crate::sim::{Model, Scene, Twin};

/// Joint states a second.
pub const JOINT_STATE_HZ: f64 = 100.0;

/// Camera frames a second (the thesis's video rate).
pub const CAMERA_FPS: f64 = 24.0;

/// JPEG quality of the camera's frames.
pub const CAMERA_JPEG_QUALITY: i32 = 85;

/// The twin's camera on a thread of its own, so that rendering never holds up the 1 kHz
/// physics: the loop hands it the poses to draw ([`Camera::shoot`]); a frame whose turn comes
/// while the last is still being drawn is dropped and counted, never queued.
struct Camera {
    poses: Option<std::sync::mpsc::SyncSender<(f64, Poses)>>,
    thread: Option<std::thread::JoinHandle<Result<Vec<f64>, SessionError>>>,
    sent: u64,
    dropped: u64,
}

impl Camera {
    fn spawn(
        scene: &Scene,
        model: &Model,
        mut out: CameraOut,
        stopwatch: Stopwatch,
    ) -> Result<Self, SessionError> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<(f64, Poses)>(1);
        let (scene, model) = (scene.clone(), model.clone());
        let thread = std::thread::Builder::new()
            .name("ros2-camera".into())
            .spawn(move || {
                let c = &scene.camera;
                let mut renderer = Renderer::new(&scene, &model, c.width, c.height)?;
                let source = VideoSource::open(&scene.background_source())?;
                renderer.set_background(source.frame());
                let mut ms = Vec::new();
                for (t, poses) in rx {
                    let lap = stopwatch.start();
                    let image = renderer.render(&poses)?;
                    let jpeg = crate::media::jpeg::encode(&image, CAMERA_JPEG_QUALITY)?;
                    ms.push(lap.secs() * 1e3);
                    out.publish(t, jpeg);
                }
                Ok(ms)
            })
            .map_err(SessionError::Thread)?;
        Ok(Camera {
            poses: Some(tx),
            thread: Some(thread),
            sent: 0,
            dropped: 0,
        })
    }

    /// Draw and publish the twin at `poses`, taken at `t`, unless the last frame is still
    /// being drawn.
    fn shoot(&mut self, t: f64, poses: Poses) {
        match self.poses.as_ref().map(|tx| tx.try_send((t, poses))) {
            Some(Ok(())) => self.sent += 1,
            _ => self.dropped += 1,
        }
    }

    /// Stop the thread: frames published, dropped, and the time each took.
    fn finish(mut self) -> Result<(u64, u64, crate::stats::Percentiles), SessionError> {
        self.poses = None;
        let ms = match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r?,
            Some(Err(_)) => return Err(SessionError::Panicked("the ROS 2 camera")),
            None => Vec::new(),
        };
        Ok((
            ms.len() as u64,
            self.dropped,
            crate::stats::Percentiles::of(&ms),
        ))
    }
}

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
    /// Camera frames published.
    pub camera_frames: u64,
    /// Camera frames not rendered because the camera thread was still busy with the last.
    pub camera_dropped: u64,
    /// Render and JPEG time per camera frame, ms.
    pub camera_ms: crate::stats::Percentiles,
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
        write!(f, ", {} ticks skipped", self.ticks_skipped)?;
        write!(
            f,
            "\nremote (ROS 2): camera {} frames published, {} dropped (its thread busy), render and JPEG median {:.2} ms (p95 {:.2})",
            self.camera_frames, self.camera_dropped, self.camera_ms.median, self.camera_ms.p95
        )
    }
}

/// The names and values of every joint the robot reports: the servoed arm joints in the scene's
/// order, then the gripper's driving joint.
fn joint_names(scene: &Scene) -> Vec<String> {
    let mut names = scene.arm.joints.clone();
    names.push(scene.arm.gripper_joint.clone());
    names
}

/// Run the twin of `scene` as a ROS 2 robot on `graph` for `seconds` (or until `stop` is set:
/// [`super::live::STOP`] for Ctrl-C), its URDF text `urdf` published as its description; its
/// clock starts at `start()`, once the twin and the node are made (as
/// [`super::live::run_remote`]'s does). Besides the joint states at [`JOINT_STATE_HZ`], one is
/// published on the tick that applied each command: the state the command acted on first, so a
/// controller sees its command's effect without waiting for the next period.
#[allow(clippy::too_many_arguments)]
pub fn run_ros2_robot(
    scene: &Scene,
    model: &Model,
    urdf: String,
    graph: Graph,
    topics: &Topics,
    seconds: f64,
    stop: &AtomicBool,
    start: impl FnOnce() -> Instant,
) -> Result<Ros2Report, SessionError> {
    let mut twin = Twin::new(scene, model)?;
    let mut node = RobotNode::new("teletwin_twin", graph, topics, urdf, scene.arm.joints.len())?;
    let c = &scene.camera;
    let info = CameraInfo::pinhole(c.width, c.height, c.fov_y_deg, "camera");
    let camera_out = node.camera(topics, info)?;
    let mut next_frame = 0.0;
    let names = joint_names(scene);
    let mut clock = WallClock::from(start());
    // The camera's drawing measured with the loop's clock, as every stage's is.
    let mut camera = Camera::spawn(scene, model, camera_out, clock.stopwatch())?;
    let (mut next_state, mut commands) = (0.0, 0u64);
    let (mut q, mut v) = (Vec::new(), Vec::new());
    let mut touching = None;
    loop {
        // One physics step per tick; ticks the loop fell behind on are skipped by the clock
        // (and counted), so a stall never makes the twin race after it.
        let t = clock.tick();
        if t >= seconds || stop.load(Ordering::SeqCst) {
            break;
        }
        let mut commanded = false;
        if let Some(c) = node.take_command() {
            twin.set_arm_targets(&c);
            commands += 1;
            commanded = true;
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
        let periodic = twin.time() + 1e-9 >= next_state;
        if periodic {
            next_state += 1.0 / JOINT_STATE_HZ;
        }
        if periodic || commanded {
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
        }
        if twin.time() + 1e-9 >= next_frame {
            next_frame += 1.0 / CAMERA_FPS;
            camera.shoot(twin.time(), Poses::of(&twin, model));
        }
        if periodic {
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
    let (camera_frames, camera_dropped, camera_ms) = camera.finish()?;
    Ok(Ros2Report {
        camera_frames,
        camera_dropped,
        camera_ms,
        seconds: clock.now(),
        published: node.published(),
        commands,
        refused: node.refused().iter().map(|(r, n)| (r.name(), *n)).collect(),
        ticks_skipped: clock.skipped(),
    })
}
