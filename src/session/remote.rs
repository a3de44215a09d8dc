//! The remote site: the twin, its renderer and HEVC encoder, stepped on a clock over any
//! [`Transport`].
//!
//! Each `step(t)` does one 1 ms tick at loop time `t` (seconds): answer hellos (the handshake,
//! [`crate::net::handshake`]), apply arriving control datagrams (and keyframe requests), step the
//! twin; once per frame (24 fps) send a state datagram (what the
//! frame shows, with the operator time stamp of the newest control applied) and then, with video,
//! render the twin over the background, encode it and send it as NAL-aligned fragments and the
//! Reed–Solomon repairs the reported loss calls for ([`FecMode`], [`crate::net::fec`]); send
//! again the fragments a NACK asks for (of the last 16 frames, at most 3 times a frame); at the
//! feedback rate send the contacts and the echo. Nothing is sent, rendered or encoded before a
//! session is established; a new session (an operator that joins or restarts) starts with a
//! keyframe. Time comes from the caller; the site reads no
//! clock except to measure its own compute time, which is added to the time its output leaves
//! when [`RemoteSiteConfig::charge_compute`] is set (the wall clock's truth).

use std::collections::VecDeque;
use std::io::Write;
use std::time::Instant;

use super::SessionError;
use crate::media::codec::{CodecConfig, Encoder};
use crate::media::render::{Poses, Renderer};
use crate::media::source::VideoSource;
use crate::media::Image;
use crate::net::fec::{repair_count, Protector, FEC_FRAGMENT};
use crate::net::handshake::{Keying, Link, Opened, Role};
use crate::net::transport::Transport;
use crate::net::wire::{
    fragment_even, fragment_nal_aligned, Control, Feedback, Header, Kind, LossReport, Nack,
    StateFrame, FLAG_KEYFRAME, FLAG_RETRANSMITTED, MAX_DATAGRAM, MAX_PAYLOAD,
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
}

/// How many Reed–Solomon repair datagrams go with each video frame ([`crate::net::fec`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub enum FecMode {
    /// None; fragments fill whole datagrams (the thesis's stream).
    Off,
    /// Sized per frame to the loss and mean burst the operator reports, so that a frame is lost
    /// with probability at most `residual` ([`crate::net::fec::repair_count`]).
    Auto {
        /// Target share of frames lost after repair (default 0.01).
        residual: f64,
    },
    /// A fixed share of each frame's fragment count, rounded up (at least one).
    Fixed(f64),
}

impl Default for FecMode {
    fn default() -> Self {
        FecMode::Auto { residual: 0.01 }
    }
}

impl FecMode {
    /// Check the domain.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            FecMode::Auto { residual } if !(residual > 0.0 && residual < 1.0) => {
                Err(format!("fec residual {residual} is not in (0, 1)"))
            }
            FecMode::Fixed(share) if !(share > 0.0 && share <= 2.0) => {
                Err(format!("fec share {share} is not in (0, 2]"))
            }
            _ => Ok(()),
        }
    }
}

impl std::str::FromStr for FecMode {
    type Err = String;
    /// `off`, `auto`, `auto:RESIDUAL` or a share such as `0.25`.
    fn from_str(s: &str) -> Result<Self, String> {
        let m = match s {
            "off" => FecMode::Off,
            "auto" => FecMode::default(),
            _ => match s.strip_prefix("auto:") {
                Some(r) => FecMode::Auto {
                    residual: r.parse().map_err(|_| format!("`{r}` is not a number"))?,
                },
                None => FecMode::Fixed(s.parse().map_err(|_| {
                    format!("fec `{s}`: expected off, auto, auto:RESIDUAL or a share like 0.25")
                })?),
            },
        };
        m.validate()?;
        Ok(m)
    }
}

/// The loss the repair is sized by until the operator's first report: the first keyframe, the
/// frame most exposed to loss, is sent before any report can have come.
pub const PRIOR_LOSS: f64 = 0.02;

/// Frames kept for retransmission.
const RESEND_FRAMES: usize = 16;
/// Most times one frame is sent again.
const MAX_RESENDS: u8 = 3;

/// A frame's fragments as sent, kept for NACKs.
struct SentFrame {
    header: Header,
    fragments: Vec<(u16, Vec<u8>)>,
    resends: u8,
}

impl Default for RemoteSiteConfig {
    fn default() -> Self {
        RemoteSiteConfig {
            fps: 24.0,
            feedback_hz: 100.0,
            video: Some(CodecConfig::default()),
            charge_compute: true,
            fec: FecMode::default(),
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
}

struct VideoOut {
    renderer: Renderer,
    encoder: Encoder,
}

/// The remote site (see the module docs).
pub struct RemoteSite<T: Transport> {
    model: Model,
    /// The hand → arm mapping (joint or Cartesian) and the operator's view of the arm.
    drive: crate::sim::drive::Drive,
    twin: Twin,
    video: Option<VideoOut>,
    transport: T,
    link: Link,
    config: RemoteSiteConfig,
    next_frame: f64,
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
    protector: Protector,
    sent: VecDeque<SentFrame>,
    keep_rendered: bool,
    last_rendered: Option<Image>,
    /// Loss and mean burst the repair is sized by.
    loss: (f64, f64),
    buf: Vec<u8>,
    rx_buf: Vec<u8>,
    stats: RemoteStats,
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

impl<T: Transport> RemoteSite<T> {
    /// A remote site for `scene` talking through `transport`, keyed by `keying`.
    pub fn new(
        scene: &Scene,
        model: &Model,
        config: &RemoteSiteConfig,
        transport: T,
        keying: &Keying,
    ) -> Result<Self, SessionError> {
        if !(config.fps > 0.0 && config.fps <= 240.0 && config.feedback_hz > 0.0) {
            return Err(SessionError::Config(format!(
                "fps {} and feedback rate {} must be positive (fps ≤ 240)",
                config.fps, config.feedback_hz
            )));
        }
        config.fec.validate().map_err(SessionError::Config)?;
        let (video, source) = match &config.video {
            Some(c) => {
                let mut renderer = Renderer::new(scene, model, c.width, c.height)?;
                let source = VideoSource::open(&scene.background_source())?;
                renderer.set_background(source.frame());
                let video = VideoOut {
                    renderer,
                    encoder: Encoder::new(c)?,
                };
                (Some(video), Some(source))
            }
            None => (None, None),
        };
        Ok(RemoteSite {
            model: model.clone(),
            drive: crate::sim::drive::Drive::new(scene, model)?,
            twin: Twin::new(scene, model)?,
            video,
            transport,
            link: Link::new(keying, Role::Remote).map_err(SessionError::Random)?,
            config: config.clone(),
            next_frame: 0.0,
            next_feedback: 0.0,
            frame_id: 0,
            applied_operator_t: 0.0,
            applied_sim_t: 0.0,
            newest_control: None,
            save: None,
            source,
            last_encoded: None,
            protector: Protector::new(),
            keep_rendered: false,
            last_rendered: None,
            sent: VecDeque::with_capacity(RESEND_FRAMES + 1),
            loss: (PRIOR_LOSS, 1.0),
            buf: Vec::with_capacity(MAX_DATAGRAM),
            rx_buf: Vec::with_capacity(MAX_DATAGRAM),
            stats: RemoteStats::default(),
        })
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

    /// The twin.
    pub fn twin(&self) -> &Twin {
        &self.twin
    }

    /// The twin's arm in the operator's view (the three coordinates the state datagrams carry;
    /// [`crate::sim::drive`]).
    pub fn view(&self) -> [f64; 3] {
        self.drive.view(&self.twin.arm_q())
    }

    /// The hand → arm mapping.
    pub fn drive(&self) -> &crate::sim::drive::Drive {
        &self.drive
    }

    /// Push the twin's object with an impulse (N·s): a disturbance no model on the operator's
    /// side foresees (trials' `--push`).
    pub fn push_object(&mut self, impulse_ns: [f64; 3]) {
        self.twin.push_object(impulse_ns);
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
        self.video.as_ref().map(|v| v.renderer.adapter())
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
        if self.link.seal(header, payload, &mut self.buf)? {
            self.transport.send(t, &self.buf)?;
            self.stats.datagrams += 1;
        }
        Ok(())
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
                        if let Some(v) = &mut self.video {
                            v.encoder.request_keyframe();
                        }
                    }
                    (header, payload)
                }
                Opened::Reply => {
                    self.transport.reply(t, self.link.reply())?;
                    self.stats.welcomes += 1;
                    continue;
                }
                Opened::Established | Opened::Ignored => continue,
                Opened::Rejected(_) => {
                    self.transport.rejected();
                    continue;
                }
            };
            self.transport.authenticated();
            match h.kind {
                Kind::Control => {
                    // Only a newer control than the newest applied: one overtaken on the way
                    // (reordered) would take the arm back.
                    let newer = |c: &Control| self.newest_control.is_none_or(|n| c.operator_t > n);
                    if let Some(c) = Control::decode(&payload).ok().filter(newer) {
                        self.newest_control = Some(c.operator_t);
                        self.twin
                            .set_arm_targets(self.drive.targets_turned(&c.joints, &c.gimbal));
                        self.twin.set_gripper_closed(c.buttons & 1 == 1);
                        self.applied_operator_t = c.operator_t;
                        // Applied from the next step on: the state after that step is the first
                        // this control has acted on.
                        self.applied_sim_t = self.twin.time();
                        self.stats.controls += 1;
                    }
                }
                Kind::KeyframeRequest => {
                    self.stats.keyframe_requests += 1;
                    if let Some(v) = &mut self.video {
                        v.encoder.request_keyframe();
                    }
                }
                Kind::Nack => {
                    if let Ok(n) = Nack::decode(&payload) {
                        self.stats.nacks += 1;
                        self.resend(t, h.frame_id, &n)?;
                    }
                }
                Kind::Report => {
                    if let Ok(r) = LossReport::decode(&payload) {
                        self.stats.reports += 1;
                        self.stats.reported_loss = r.loss();
                        self.take_report(&r);
                    }
                }
                _ => {}
            }
        }
        self.twin.step();
        if t + 1e-9 >= self.next_frame {
            self.next_frame += 1.0 / self.config.fps;
            if self.link.established() {
                self.send_frame(t)?;
            }
        }
        // Before a session, send() seals nothing.
        if t + 1e-9 >= self.next_feedback {
            self.next_feedback += 1.0 / self.config.feedback_hz;
            let fb = Feedback {
                touching: self.twin.touching(),
                force_n: self.twin.finger_forces(),
                grasped: self.twin.grasped(),
                echo_operator_t: self.applied_operator_t,
            };
            self.send(t, Header::new(Kind::Feedback), &fb.encode())?;
        }
        Ok(())
    }

    /// Fold a loss report into the estimate the repair is sized by: a report over too few
    /// datagrams (or too few losses, for the burst) to say much moves it less.
    fn take_report(&mut self, r: &LossReport) {
        if r.expected == 0 {
            return;
        }
        let weight = (r.expected as f64 / 50.0).min(1.0) * 0.5;
        let (loss, burst) = &mut self.loss;
        *loss += weight * (r.loss() - *loss);
        if let Some(b) = r.mean_burst() {
            let weight = (r.followed as f64 / 10.0).min(1.0) * 0.5;
            *burst += weight * (b - *burst);
        }
        self.stats.loss_estimate = self.loss;
    }

    /// Send again the fragments of `frame_id` a NACK names (all of them for an empty list), if
    /// the frame is still kept and has not been sent again too often.
    fn resend(&mut self, t: f64, frame_id: u32, nack: &Nack) -> Result<(), SessionError> {
        let Some(i) = self.sent.iter().position(|f| f.header.frame_id == frame_id) else {
            return Ok(());
        };
        let f = &mut self.sent[i];
        if f.resends >= MAX_RESENDS {
            return Ok(());
        }
        f.resends += 1;
        let n = f.fragments.len();
        let wanted: Vec<usize> = if nack.missing.is_empty() {
            (0..n).collect()
        } else {
            nack.missing
                .iter()
                .map(|&x| x as usize)
                .filter(|&x| x < n)
                .collect()
        };
        let base = f.header;
        let mut out = Vec::with_capacity(wanted.len());
        for j in wanted {
            let (flags, payload) = &self.sent[i].fragments[j];
            let mut vh = base;
            vh.fragment = j as u16;
            vh.fragments = n as u16;
            vh.flags = base.flags | flags | FLAG_RETRANSMITTED;
            out.push((vh, payload.clone()));
        }
        for (vh, payload) in out {
            self.send(t, vh, &payload)?;
            self.stats.retransmitted += 1;
        }
        Ok(())
    }

    fn send_frame(&mut self, t: f64) -> Result<(), SessionError> {
        let o = self.twin.object_pose().translation.vector;
        let state = StateFrame {
            arm_q: self.view(),
            gripper_q: self.twin.gripper_state().q,
            grasped: self.twin.grasped(),
            object_m: [o.x, o.y, o.z],
            applied_operator_t: self.applied_operator_t,
            since_applied_s: (self.twin.time() - self.applied_sim_t).max(0.0),
        };
        let frame_id = self.frame_id;
        self.frame_id = self.frame_id.wrapping_add(1);
        let mut h = Header::new(Kind::State);
        h.sim_time = self.twin.time();
        h.state_id = self.twin.steps();
        h.frame_id = frame_id;
        let Some(v) = &mut self.video else {
            self.stats.frames += 1;
            return self.send(t, h, &state.encode());
        };
        let started = Instant::now();
        if let Some(src) = self.source.as_mut().filter(|s| s.is_live()) {
            // A camera that stops giving frames leaves the last one behind the twin.
            if let Ok(img) = src.next_frame() {
                v.renderer.set_background(img);
            }
        }
        let image = v.renderer.render(&Poses::of(&self.twin, &self.model))?;
        let rendered = started.elapsed().as_secs_f64();
        let au = v.encoder.encode(&image)?;
        let spent = started.elapsed().as_secs_f64();
        if self.keep_rendered {
            self.last_rendered = Some(image);
        }
        self.stats.render_ms.push(rendered * 1e3);
        self.stats.encode_ms.push((spent - rendered) * 1e3);
        // The frame leaves when it is ready.
        let t_out = if self.config.charge_compute {
            t + spent
        } else {
            t
        };
        // The state goes first, so it is there when the frame completes.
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
        // With repair, even fragments: a repair shard is as long as the longest.
        let fragments = if self.config.fec == FecMode::Off {
            fragment_nal_aligned(&au.data, MAX_PAYLOAD)
        } else {
            fragment_even(&au.data, FEC_FRAGMENT)
        };
        let n = fragments.len() as u16;
        let mut base = Header::new(Kind::Video);
        base.frame_id = frame_id;
        base.fragments = n;
        base.flags = if au.keyframe { FLAG_KEYFRAME } else { 0 };
        base.sim_time = h.sim_time;
        base.state_id = h.state_id;
        for (i, (flags, payload)) in fragments.iter().enumerate() {
            let mut vh = base;
            vh.fragment = i as u16;
            vh.flags |= flags;
            self.send(t_out, vh, payload)?;
        }
        let k = fragments.len();
        let m = match self.config.fec {
            FecMode::Off => 0,
            FecMode::Auto { residual } => repair_count(k, self.loss.0, self.loss.1, residual),
            FecMode::Fixed(share) => ((k as f64 * share).ceil() as usize).max(1),
        };
        if m > 0 {
            let refs: Vec<&[u8]> = fragments.iter().map(|(_, p)| p.as_slice()).collect();
            let repairs = self.protector.repairs(&refs, m)?;
            let count = repairs.len() as u16;
            for (j, r) in repairs.into_iter().enumerate() {
                let mut rh = base;
                rh.kind = Kind::Repair;
                rh.fragment = j as u16;
                rh.fragments = count;
                self.stats.repairs += 1;
                self.stats.repair_bytes += r.len() as u64;
                self.send(t_out, rh, &r)?;
            }
        }
        self.sent.push_back(SentFrame {
            header: base,
            fragments,
            resends: 0,
        });
        while self.sent.len() > RESEND_FRAMES {
            self.sent.pop_front();
        }
        // Kept (moved, not copied) as the newest frame sent, for whoever logs the stream.
        self.last_encoded = Some(EncodedFrame {
            frame_id,
            t: t_out,
            data: au.data,
            keyframe: au.keyframe,
        });
        Ok(())
    }
}
