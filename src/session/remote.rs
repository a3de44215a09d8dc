//! The remote site: the twin, its renderer and HEVC encoder, stepped on a clock over any
//! [`Transport`].
//!
//! Each `step(t)` does one 1 ms tick at loop time `t` (seconds): answer hellos (the handshake,
//! [`crate::net::handshake`]), apply arriving control datagrams (and keyframe requests), step the
//! twin; once per frame (24 fps) send a state datagram (what the
//! frame shows, with the operator time stamp of the newest control applied) and then, with video,
//! render the twin over the background, encode it and send it as NAL-aligned fragments and the
//! Reed–Solomon repairs the reported loss calls for ([`FecMode`], [`crate::net::video::FrameSender`]);
//! send again the fragments a NACK asks for (of the last 16 frames, at most 3 times a frame); at the
//! feedback rate send the contacts and the echo. Nothing is sent, rendered or encoded before a
//! session is established; a new session (an operator that joins or restarts) starts with a
//! keyframe. Time comes from the caller; the site reads no clock: it measures its own compute
//! time with the [`super::clock::Stopwatch`] it is given, and that time is added to the time its
//! output leaves when [`RemoteSiteConfig::charge_compute`] is set (the wall clock's truth).

use std::io::Write;

use super::clock::Stopwatch;
use super::pipeline::{Done, Job, Picture, VideoWorker};
use super::robot::Robot;
use super::SessionError;
use crate::media::codec::{CodecConfig, Encoder};
use crate::media::render::Renderer;
use crate::media::source::VideoSource;
use crate::media::Image;
use crate::net::handshake::{Keying, Link, Opened, Role};
use crate::net::transport::Transport;
pub use crate::net::video::FecMode;
use crate::net::video::FrameSender;
use crate::net::wire::{
    Control, Feedback, Header, Kind, LossReport, Nack, StateFrame, MAX_DATAGRAM,
};
use crate::sim::{Model, Scene, Twin};

/// What the remote site sends and how.
#[derive(Debug, Clone)]
pub struct RemoteSiteConfig {
    /// Video frame rate (default 24).
    pub fps: f64,
    /// Feedback datagrams per second (default 100).
    pub feedback_hz: f64,
    /// Encoder settings; `None` sends states only (state mode, no pixels).
    pub video: Option<CodecConfig>,
    /// Whether a frame leaves when rendering and encoding it is done (the wall clock's truth;
    /// default) or at its tick (a virtual clock, so that the same seed gives the same run).
    pub charge_compute: bool,
    /// Forward error correction of the video (default: sized to the loss the operator reports,
    /// none while it reports none).
    pub fec: FecMode,
    /// Each arm joint's calibration offset, radians (default none): the joint settles this far
    /// from the target the control gives, and the angles the remote reports do not show it (a
    /// real arm's encoder offset; [`crate::sim::reality`]).
    pub joint_offsets_rad: Vec<f64>,
    /// Draw and encode each frame on a thread of its own while the physics goes on stepping,
    /// and send it when it is ready ([`super::pipeline`]; the live loops' choice). Off (the
    /// default), the frame is drawn and encoded on its tick, as the trials need: the same seed
    /// then gives the same run.
    pub pipelined: bool,
    /// Estimate, at each rest, how the robot and the object differ from the model, and send it
    /// to the operator's twin ([`super::estimate`]; default off: nothing is sent that a ghost
    /// without model updates would not use).
    pub model_updates: Option<super::estimate::EstimatorConfig>,
    /// Each frame follows the control it is the answer to: a newer control arriving pulls the
    /// next frame to the tick it is applied on (at most one frame per half interval), and the
    /// fixed ticks only stand in, 1.5 intervals after the last, while no control comes (the live
    /// loops' choice: a control then never waits for the remote's next tick, up to a whole frame
    /// interval depending on how the two sites' ticks happen to fall). Off (the default), frames
    /// come on the fixed 24 fps ticks, as the trials need (the same seed, the same run).
    pub frames_follow_controls: bool,
}

impl Default for RemoteSiteConfig {
    fn default() -> Self {
        RemoteSiteConfig {
            fps: 24.0,
            feedback_hz: 100.0,
            video: Some(CodecConfig::default()),
            charge_compute: true,
            fec: FecMode::default(),
            joint_offsets_rad: Vec::new(),
            pipelined: false,
            model_updates: None,
            frames_follow_controls: false,
        }
    }
}

/// What the remote site has done.
#[derive(Debug, Clone, Default)]
pub struct RemoteStats {
    /// Frames sent.
    pub frames: u64,
    /// Of which keyframes.
    pub keyframes: u64,
    /// Keyframe requests received.
    pub keyframe_requests: u64,
    /// Control datagrams applied.
    pub controls: u64,
    /// Bytes of encoded video.
    pub video_bytes: u64,
    /// Datagrams sent.
    pub datagrams: u64,
    /// Hellos answered with a welcome.
    pub welcomes: u64,
    /// Render time per frame, ms.
    pub render_ms: Vec<f64>,
    /// Encode time per frame, ms.
    pub encode_ms: Vec<f64>,
    /// Repair datagrams sent.
    pub repairs: u64,
    /// Bytes of repair payload sent.
    pub repair_bytes: u64,
    /// NACKs received.
    pub nacks: u64,
    /// Fragments sent again for NACKs.
    pub retransmitted: u64,
    /// Loss reports received.
    pub reports: u64,
    /// The loss the newest report said (share of video datagrams).
    pub reported_loss: f64,
    /// The loss estimate the repair is sized by, and its mean burst.
    pub loss_estimate: (f64, f64),
    /// Frames not taken because the last was still being drawn or encoded (pipelined video).
    pub frames_not_taken: u64,
    /// Frames taken late, when the video thread finished the last (pipelined video).
    pub frames_late: u64,
    /// Model updates sent (each estimate, and its repeats).
    pub model_updates: u64,
    /// Estimates made.
    pub estimates: u64,
    /// Controls that carried the head's orientation (a head-tracked view's camera turns).
    pub head_controls: u64,
}

struct VideoOut {
    renderer: Renderer,
    encoder: Encoder,
}

/// The remote site (see the module docs): the link to the operator over `T`, and the arm it
/// drives, its own twin by default ([`Robot`]).
pub struct RemoteSite<T: Transport, R: Robot = Twin> {
    model: Model,
    /// The hand → arm mapping (joint or Cartesian) and the operator's view of the arm.
    drive: crate::sim::drive::Drive,
    robot: R,
    video: Option<VideoOut>,
    /// The video on its own thread, when pipelined (then `video` is None).
    worker: Option<VideoWorker>,
    /// A keyframe asked for, for the next frame the worker takes.
    keyframe_pending: bool,
    /// A frame's turn came while the worker was busy: it is taken when the worker is done.
    frame_owed: bool,
    transport: T,
    link: Link,
    config: RemoteSiteConfig,
    next_frame: f64,
    /// When the last frame's turn came, and whether a newer control came since.
    last_frame_at: f64,
    control_came: bool,
    next_feedback: f64,
    frame_id: u32,
    applied_operator_t: f64,
    /// Sim time at which the newest control was applied.
    applied_sim_t: f64,
    /// The operator time stamp of the newest control applied, if any.
    newest_control: Option<f64>,
    save: Option<(std::path::PathBuf, Box<dyn Write + Send>)>,
    source: Option<VideoSource>,
    last_encoded: Option<EncodedFrame>,
    sender: FrameSender,
    keep_rendered: bool,
    last_rendered: Option<Image>,
    buf: Vec<u8>,
    rx_buf: Vec<u8>,
    stats: RemoteStats,
    stopwatch: Stopwatch,
    /// Loop time of the operator's last datagram of the session.
    last_heard: Option<f64>,
    /// The arm's targets with the joint offsets added.
    offset_targets: Vec<f64>,
    /// The newest picture from the robot's own camera, sent instead of a rendering.
    camera: Option<Image>,
    /// The remote's estimates of its departure from the model, when asked for.
    estimator: Option<super::estimate::Estimator>,
    /// The arm targets of the newest control (before any calibration offset; the home pose
    /// before the first).
    told: Vec<f64>,
    /// Scratch: what the encoders read.
    encoder: Vec<f64>,
    /// The camera's pan-tilt mount, when the scene has one (the head-tracked view), and the
    /// loop time it was last moved to.
    mount: Option<(crate::vr::view::Mount, f64)>,
}

/// Seal `payload` under `header` and send it at `t`, counted (before a session, nothing is
/// sealed or sent).
fn seal<T: Transport>(
    link: &mut Link,
    transport: &mut T,
    buf: &mut Vec<u8>,
    stats: &mut RemoteStats,
    t: f64,
    header: Header,
    payload: &[u8],
) -> Result<(), SessionError> {
    if link.seal(header, payload, buf)? {
        transport.send(t, buf)?;
        stats.datagrams += 1;
    }
    Ok(())
}

/// A frame as the remote site encoded and sent it.
#[derive(Debug, Clone)]
pub struct EncodedFrame {
    /// Frame number.
    pub frame_id: u32,
    /// Loop time it was taken at, seconds.
    pub t: f64,
    /// The HEVC access unit (Annex B), exactly as sent.
    pub data: Vec<u8>,
    /// Whether it is a keyframe (IDR).
    pub keyframe: bool,
}

impl<T: Transport> RemoteSite<T, Twin> {
    /// A remote site for `scene` talking through `transport`, keyed by `keying`, driving its
    /// own twin.
    pub fn new(
        scene: &Scene,
        model: &Model,
        config: &RemoteSiteConfig,
        transport: T,
        keying: &Keying,
    ) -> Result<Self, SessionError> {
        let twin = Twin::new(scene, model)?;
        Self::with_robot(scene, model, config, transport, keying, twin)
    }

    /// The twin.
    pub fn twin(&self) -> &Twin {
        &self.robot
    }
}

impl<T: Transport, R: Robot> RemoteSite<T, R> {
    /// A remote site for `scene` talking through `transport`, keyed by `keying`, driving
    /// `robot`.
    pub fn with_robot(
        scene: &Scene,
        model: &Model,
        config: &RemoteSiteConfig,
        transport: T,
        keying: &Keying,
        robot: R,
    ) -> Result<Self, SessionError> {
        if !(config.fps > 0.0 && config.fps <= 240.0 && config.feedback_hz > 0.0) {
            return Err(crate::text::Invalid::new(
                "fps and feedback rate",
                format!(
                    "must be positive, fps ≤ 240 (got {} fps, {} Hz)",
                    config.fps, config.feedback_hz
                ),
            )
            .into());
        }
        config.fec.validate()?;
        if config.joint_offsets_rad.iter().any(|o| !o.is_finite()) {
            return Err(crate::text::Invalid::new(
                "the joint offsets",
                format!("must be finite (got {:?})", config.joint_offsets_rad),
            )
            .into());
        }
        let (video, source, worker) = match &config.video {
            Some(c) if config.pipelined => (None, None, Some(VideoWorker::spawn(scene, model, c)?)),
            Some(c) => {
                let mut renderer = Renderer::new(scene, model, c.width, c.height)?;
                let source = VideoSource::open(&scene.background_source())?;
                renderer.set_background(source.frame());
                let video = VideoOut {
                    renderer,
                    encoder: Encoder::new(c)?,
                };
                (Some(video), Some(source), None)
            }
            None => (None, None, None),
        };
        let drive = crate::sim::drive::Drive::new(scene, model)?;
        let mut robot = robot;
        let told = drive.home().to_vec();
        if !config.joint_offsets_rad.is_empty() {
            // An arm holds its home pose by its encoders from the start: off by its calibration.
            let held: Vec<f64> = told
                .iter()
                .zip(
                    config
                        .joint_offsets_rad
                        .iter()
                        .chain(std::iter::repeat(&0.0)),
                )
                .map(|(h, o)| h + o)
                .collect();
            robot.set_arm_targets(&held);
        }
        Ok(RemoteSite {
            model: model.clone(),
            drive,
            robot,
            video,
            worker,
            keyframe_pending: false,
            frame_owed: false,
            transport,
            link: Link::new(keying, Role::Remote).map_err(SessionError::Random)?,
            config: config.clone(),
            next_frame: 0.0,
            last_frame_at: f64::NEG_INFINITY,
            control_came: false,
            next_feedback: 0.0,
            frame_id: 0,
            applied_operator_t: 0.0,
            applied_sim_t: 0.0,
            newest_control: None,
            save: None,
            source,
            last_encoded: None,
            sender: FrameSender::new(config.fec),
            keep_rendered: false,
            last_rendered: None,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            rx_buf: Vec::with_capacity(MAX_DATAGRAM),
            stats: RemoteStats::default(),
            stopwatch: Stopwatch::Real,
            last_heard: None,
            offset_targets: Vec::new(),
            camera: None,
            estimator: config
                .model_updates
                .as_ref()
                .map(super::estimate::Estimator::new),
            told,
            encoder: Vec::new(),
            mount: match &scene.camera.mount {
                Some(m) => Some((crate::vr::view::Mount::new(m)?, 0.0)),
                None => None,
            },
        })
    }

    /// The camera mount's pan, tilt and roll now, radians (None: a fixed camera).
    pub fn mount_angles(&self) -> Option<[f64; 3]> {
        self.mount.as_ref().map(|(m, _)| m.angles())
    }

    /// Since when the operator has been silent (the loop time of its last datagram of the
    /// session), if it has for longer than `liveness_s`: the arm holds its last target meanwhile.
    pub fn operator_silent_since(&self, t: f64, liveness_s: f64) -> Option<f64> {
        self.last_heard.filter(|h| t - h > liveness_s)
    }

    /// Measure rendering and encoding with `stopwatch` (the loop's clock's,
    /// [`super::clock::Clock::stopwatch`]; real time until set).
    pub fn set_stopwatch(&mut self, stopwatch: Stopwatch) {
        self.stopwatch = stopwatch;
    }

    /// Show `image` behind the twin from now on.
    pub fn set_background(&mut self, image: &Image) {
        if let Some(v) = &mut self.video {
            v.renderer.set_background(image);
        }
    }

    /// Take the background from `source` instead of the scene's (a live one gives a new frame
    /// with every video frame).
    pub fn set_source(&mut self, source: VideoSource) {
        self.set_background(source.frame());
        self.source = Some(source);
    }

    /// Also write every encoded frame, exactly as sent, to `path` (an Annex-B byte stream that
    /// any HEVC player opens).
    pub fn save_video(&mut self, path: &std::path::Path) -> Result<(), SessionError> {
        let save_err = |source| SessionError::Save {
            path: path.to_path_buf(),
            source,
        };
        let f = std::fs::File::create(path).map_err(save_err)?;
        self.save = Some((path.to_path_buf(), Box::new(std::io::BufWriter::new(f))));
        Ok(())
    }

    /// The arm it drives.
    pub fn robot(&self) -> &R {
        &self.robot
    }

    /// Push the robot's object with an impulse (N·s): a disturbance no model on the operator's
    /// side foresees (trials' `--push`); false where the robot cannot be pushed.
    pub fn push_object(&mut self, impulse_ns: [f64; 3]) -> bool {
        self.robot.push_object(impulse_ns)
    }

    /// The arm's in the operator's view (the three coordinates the state datagrams carry;
    /// [`crate::sim::drive`]).
    pub fn view(&self) -> [f64; 3] {
        let mut q = self.robot.arm_q();
        for (qi, o) in q.iter_mut().zip(&self.config.joint_offsets_rad) {
            // What the encoders read.
            *qi -= o;
        }
        self.drive.view(&q)
    }

    /// Watch the robot for a rest and send what it shows of the departure from the model
    /// ([`super::estimate`]), when asked to.
    fn estimate(&mut self, t: f64) -> Result<(), SessionError> {
        let Some(e) = &mut self.estimator else {
            return Ok(());
        };
        let actual = self.robot.arm_q();
        self.encoder.clear();
        self.encoder.extend(
            actual
                .iter()
                .zip(
                    self.config
                        .joint_offsets_rad
                        .iter()
                        .chain(std::iter::repeat(&0.0)),
                )
                // What the encoders read.
                .map(|(q, o)| q - o),
        );
        let since = (self.robot.time() - self.applied_sim_t).max(0.0);
        let update = e.observe(&super::estimate::Observation {
            t: self.robot.time(),
            told: Some(&self.told),
            encoder: &self.encoder,
            actual: &actual,
            object_m: self.robot.object_position(),
            grasped: self.robot.grasped(),
            // Before any control, a time no control has: the ghost compares with its start.
            instant: match self.newest_control {
                Some(_) => (self.applied_operator_t, since),
                None => (-1.0, since),
            },
        });
        let payload = update.map(|u| u.encode());
        self.stats.estimates = e.estimates();
        let Some(payload) = payload else {
            return Ok(());
        };
        if self.link.established() {
            self.stats.model_updates += 1;
            let mut h = Header::new(Kind::Model);
            h.sim_time = self.robot.time();
            h.state_id = self.robot.steps();
            self.send(t, h, &payload)?;
        }
        Ok(())
    }

    /// The hand → arm mapping.
    pub fn drive(&self) -> &crate::sim::drive::Drive {
        &self.drive
    }

    /// Keep each frame's rendered picture before encoding ([`RemoteSite::last_rendered`]), for
    /// measuring what the codec and the link did to it.
    pub fn keep_rendered(&mut self, keep: bool) {
        self.keep_rendered = keep;
    }

    /// The newest frame's rendered picture, if [`RemoteSite::keep_rendered`] is on.
    pub fn last_rendered(&self) -> Option<&Image> {
        self.last_rendered.as_ref()
    }

    /// The newest frame encoded and sent (None in state mode).
    pub fn last_encoded(&self) -> Option<&EncodedFrame> {
        self.last_encoded.as_ref()
    }

    /// The renderer's adapter, if rendering.
    pub fn adapter(&self) -> Option<&str> {
        match (&self.video, &self.worker) {
            (Some(v), _) => Some(v.renderer.adapter()),
            (None, Some(w)) => Some(w.adapter()),
            (None, None) => None,
        }
    }

    /// What it has done.
    pub fn stats(&self) -> &RemoteStats {
        &self.stats
    }

    /// Datagrams it rejected.
    pub fn rejected(&self) -> u64 {
        self.link.rejected().total()
    }

    /// Datagrams it rejected, by reason (the wire format's checks).
    pub fn rejected_by_reason(&self) -> &std::collections::BTreeMap<&'static str, u64> {
        &self.link.rejected().by_reason
    }

    /// Whether a session is established (an operator proved it holds the key).
    pub fn established(&self) -> bool {
        self.link.established()
    }

    /// Sessions established so far: operators that joined (a restart counts again).
    pub fn sessions(&self) -> u64 {
        self.link.sessions()
    }

    /// The transport.
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// Flush the saved video.
    pub fn finish(&mut self) -> Result<(), SessionError> {
        if let Some((path, s)) = &mut self.save {
            s.flush().map_err(|source| SessionError::Save {
                path: path.clone(),
                source,
            })?;
        }
        Ok(())
    }

    fn send(&mut self, t: f64, header: Header, payload: &[u8]) -> Result<(), SessionError> {
        let stats = &mut self.stats;
        seal(
            &mut self.link,
            &mut self.transport,
            &mut self.buf,
            stats,
            t,
            header,
            payload,
        )
    }

    /// One 1 ms tick at loop time `t`.
    pub fn step(&mut self, t: f64) -> Result<(), SessionError> {
        while self.transport.recv(t, &mut self.rx_buf)? {
            let (h, payload) = match self.link.open(t, &self.rx_buf) {
                Opened::Data {
                    header,
                    payload,
                    new_session,
                } => {
                    if new_session {
                        // A new operator: its clock and its decoder start afresh.
                        self.applied_operator_t = 0.0;
                        self.newest_control = None;
                        self.request_keyframe();
                    }
                    (header, payload)
                }
                Opened::Reply => {
                    self.transport.reply(t, self.link.reply())?;
                    self.stats.welcomes += 1;
                    continue;
                }
                Opened::Welcomed | Opened::Ignored => continue,
                Opened::Rejected(_) => {
                    self.transport.rejected();
                    continue;
                }
            };
            self.transport.authenticated();
            self.last_heard = Some(t);
            match h.kind {
                Kind::Control => {
                    // Only a newer control than the newest applied: one overtaken on the way
                    // (reordered) would take the arm back.
                    let newer = |c: &Control| self.newest_control.is_none_or(|n| c.operator_t > n);
                    if let Some(c) = Control::decode(&payload).ok().filter(newer) {
                        self.newest_control = Some(c.operator_t);
                        let targets = self.drive.targets_turned(&c.joints, &c.gimbal);
                        self.told.clear();
                        self.told.extend_from_slice(targets);
                        let offsets = &self.config.joint_offsets_rad;
                        if offsets.is_empty() {
                            self.robot.set_arm_targets(targets);
                        } else {
                            // Where the joints really go: off by their calibration.
                            self.offset_targets.clear();
                            self.offset_targets.extend(
                                targets
                                    .iter()
                                    .zip(offsets.iter().chain(std::iter::repeat(&0.0)))
                                    .map(|(t, o)| t + o),
                            );
                            self.robot.set_arm_targets(&self.offset_targets);
                        }
                        self.robot.set_gripper_closed(c.buttons & 1 == 1);
                        if let (Some((m, _)), Some(q)) = (&mut self.mount, c.head) {
                            m.command(&crate::vr::view::from_wire(q));
                            self.stats.head_controls += 1;
                        }
                        self.applied_operator_t = c.operator_t;
                        // Applied from the next step on: the state after that step is the first
                        // this control has acted on.
                        self.applied_sim_t = self.robot.time();
                        self.stats.controls += 1;
                        self.control_came = true;
                    }
                }
                Kind::KeyframeRequest => {
                    self.stats.keyframe_requests += 1;
                    self.request_keyframe();
                }
                Kind::Nack => {
                    if let Ok(n) = Nack::decode(&payload) {
                        self.stats.nacks += 1;
                        let (link, transport, buf, stats) = (
                            &mut self.link,
                            &mut self.transport,
                            &mut self.buf,
                            &mut self.stats,
                        );
                        let sent = self.sender.resend(h.frame_id, &n, |h, p| {
                            seal(link, transport, buf, stats, t, h, p)
                        })?;
                        self.stats.retransmitted += sent as u64;
                    }
                }
                Kind::Report => {
                    if let Ok(r) = LossReport::decode(&payload) {
                        self.stats.reports += 1;
                        self.stats.reported_loss = r.loss();
                        self.sender.take_report(&r);
                        self.stats.loss_estimate = self.sender.loss_estimate();
                    }
                }
                _ => {}
            }
        }
        self.robot.step();
        if let Some((m, at)) = &mut self.mount {
            m.step(t - *at);
            *at = t;
        }
        self.estimate(t)?;
        // A frame the video thread finished leaves now; a frame whose turn came while it was
        // busy is taken now, late, rather than not at all.
        if let Some(done) = self
            .worker
            .as_mut()
            .map(|w| w.poll())
            .transpose()?
            .flatten()
        {
            self.send_encoded(t, done)?;
            if std::mem::take(&mut self.frame_owed) && self.link.established() {
                self.stats.frames_late += 1;
                self.send_frame(t)?;
            }
        }
        // A robot's own camera sets the frames' pace: each picture is sent as it comes (the
        // ticks' pace only while none comes for two frame intervals), so that no picture waits
        // for a tick of ours; otherwise the frames come at the configured rate.
        let interval = 1.0 / self.config.fps;
        let busy = self.worker.as_ref().is_some_and(|w| w.busy());
        let picture = self.camera.is_some() && self.robot.camera_ready() && !busy;
        let paced_by_camera = self.camera.is_some() && t < self.next_frame + interval;
        let ticked = !paced_by_camera && t + 1e-9 >= self.next_frame;
        // A control that comes within half an interval of the last frame waits for that half
        // to pass (then the frames have locked on to the controls).
        let pulled = self.config.frames_follow_controls
            && self.camera.is_none()
            && self.control_came
            && t - self.last_frame_at >= 0.5 * interval;
        if picture || ticked || pulled {
            self.next_frame = if picture {
                // The fallback tick counts from the last picture.
                t + interval
            } else if pulled {
                // The fixed tick stands in only while no control comes.
                t + 1.5 * interval
            } else {
                // The thesis's 24 fps exactly: the next frame's time, not this tick's plus one.
                self.next_frame + interval
            };
            self.last_frame_at = t;
            self.control_came = false;
            if self.link.established() {
                self.send_frame(t)?;
            }
        }
        // Before a session, send() seals nothing.
        if t + 1e-9 >= self.next_feedback {
            self.next_feedback += 1.0 / self.config.feedback_hz;
            let fb = Feedback {
                touching: self.robot.touching(),
                force_n: self.robot.finger_forces(),
                grasped: self.robot.grasped(),
                echo_operator_t: self.applied_operator_t,
            };
            self.send(t, Header::new(Kind::Feedback), &fb.encode())?;
        }
        Ok(())
    }

    fn request_keyframe(&mut self) {
        match &mut self.video {
            Some(v) => v.encoder.request_keyframe(),
            None => self.keyframe_pending = true,
        }
    }

    fn send_frame(&mut self, t: f64) -> Result<(), SessionError> {
        if self.worker.as_ref().is_some_and(|w| w.busy()) {
            // The last frame is still being drawn or encoded: this one is taken when it is
            // done; a second turn meanwhile is not taken at all (and gets no number, so the
            // operator sees no gap).
            if std::mem::replace(&mut self.frame_owed, true) {
                self.stats.frames_not_taken += 1;
            }
            return Ok(());
        }
        let o = self.robot.object_position();
        let state = StateFrame {
            arm_q: self.view(),
            gripper_q: self.robot.gripper_q(),
            grasped: self.robot.grasped(),
            object_m: o,
            applied_operator_t: self.applied_operator_t,
            since_applied_s: (self.robot.time() - self.applied_sim_t).max(0.0),
            // A rendered frame is drawn where the mount looks now (a robot's own camera's
            // picture is not: it has no stamp).
            camera: self
                .mount
                .as_ref()
                .filter(|_| self.camera.is_none())
                .map(|(m, _)| crate::vr::view::to_wire(&m.turn())),
        };
        let frame_id = self.frame_id;
        self.frame_id = self.frame_id.wrapping_add(1);
        let mut h = Header::new(Kind::State);
        h.sim_time = self.robot.time();
        h.state_id = self.robot.steps();
        h.frame_id = frame_id;
        // The robot camera's newest picture, if it has one.
        if let Some(c) = &self.config.video {
            if let Some(picture) = self.robot.take_camera(c.width, c.height) {
                self.camera = Some(picture);
            }
        }
        if let Some(w) = &mut self.worker {
            let picture = match &self.camera {
                Some(p) => Picture::Camera(p.clone()),
                None => Picture::Draw(self.robot.poses(&self.model)),
            };
            let keyframe = std::mem::take(&mut self.keyframe_pending);
            w.submit(Job {
                header: h,
                state,
                picture,
                keyframe,
                stopwatch: self.stopwatch,
            })?;
            return Ok(());
        }
        let Some(v) = &mut self.video else {
            self.stats.frames += 1;
            return self.send(t, h, &state.encode());
        };
        let lap = self.stopwatch.start();
        if let Some(src) = self.source.as_mut().filter(|s| s.is_live()) {
            // A camera that stops giving frames leaves the last one behind the twin.
            if let Ok(img) = src.next_frame() {
                v.renderer.set_background(img);
            }
        }
        // The robot's own camera once it has given a picture (the newest, again if none came
        // since), else the model drawn at the robot's pose.
        let rendering;
        let image = match &self.camera {
            Some(picture) => picture,
            None => {
                if let Some(q) = state.camera {
                    v.renderer.set_turn(&crate::vr::view::from_wire(q));
                }
                rendering = v.renderer.render(&self.robot.poses(&self.model))?;
                &rendering
            }
        };
        let rendered = lap.secs();
        let au = v.encoder.encode(image)?;
        let spent = lap.secs();
        if self.keep_rendered {
            self.last_rendered = Some(image.clone());
        }
        // The frame leaves when it is ready.
        let t_out = if self.config.charge_compute {
            t + spent
        } else {
            t
        };
        self.send_encoded(
            t_out,
            Done {
                header: h,
                state,
                au,
                render_ms: rendered * 1e3,
                encode_ms: (spent - rendered) * 1e3,
            },
        )
    }

    /// Send a frame drawn and encoded (its state first, so that it is there when the frame
    /// completes) at `t_out`.
    fn send_encoded(&mut self, t_out: f64, done: Done) -> Result<(), SessionError> {
        let Done {
            header: h,
            state,
            au,
            render_ms,
            encode_ms,
        } = done;
        self.stats.render_ms.push(render_ms);
        self.stats.encode_ms.push(encode_ms);
        self.send(t_out, h, &state.encode())?;
        let Some(au) = au else { return Ok(()) };
        if let Some((path, out)) = &mut self.save {
            out.write_all(&au.data)
                .map_err(|source| SessionError::Save {
                    path: path.clone(),
                    source,
                })?;
        }
        self.stats.frames += 1;
        self.stats.keyframes += au.keyframe as u64;
        self.stats.video_bytes += au.data.len() as u64;
        let mut base = Header::new(Kind::Video);
        base.frame_id = h.frame_id;
        base.sim_time = h.sim_time;
        base.state_id = h.state_id;
        let (link, transport, buf, stats) = (
            &mut self.link,
            &mut self.transport,
            &mut self.buf,
            &mut self.stats,
        );
        let sent = self.sender.send(base, &au.data, au.keyframe, |h, p| {
            seal(link, transport, buf, stats, t_out, h, p)
        })?;
        self.stats.repairs += sent.repairs as u64;
        self.stats.repair_bytes += sent.repair_bytes as u64;
        // Kept (moved, not copied) as the newest frame sent, for whoever logs the stream.
        self.last_encoded = Some(EncodedFrame {
            frame_id: h.frame_id,
            t: t_out,
            data: au.data,
            keyframe: au.keyframe,
        });
        Ok(())
    }
}
