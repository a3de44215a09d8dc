//! The two sites of a session as stages stepped on a clock: the remote site (twin, renderer,
//! HEVC encoder) and the operator site (predictor, HEVC decoder, display), talking through any
//! [`Transport`].
//!
//! Each `step(t)` does one 1 ms tick at loop time `t` (seconds). Time comes from the caller: a
//! virtual clock (as fast as the machine goes) or the wall clock (real time); the stages read no
//! clock themselves except to measure their own compute time, which is added to the time their
//! output leaves (so a frame that took 9 ms to render and encode is sent 9 ms after its tick).
//!
//! Remote site, per tick: apply arriving control datagrams (and keyframe requests), step the
//! twin; once per frame (24 fps) send a state datagram (what the frame shows, with the operator
//! time stamp of the newest control applied) and then, with video, render the twin over the
//! background, encode it and send it as NAL-aligned fragments; at the feedback rate send the
//! contacts and the echo.
//!
//! Operator site, per tick: take the hand's sample; once per frame predict it one horizon ahead
//! and send it up; receive: reassemble and decode video frames in order, match each with its
//! state, and display it; after a lost frame or a decoding error ask for a keyframe (again every
//! 250 ms until one comes) and show nothing undecodable meanwhile; render the feedback as
//! vibration. Every displayed frame's glass-to-glass latency — from the operator input it
//! reflects to its display — is measured.

use std::collections::BTreeMap;
use std::io::Write;
use std::time::Instant;

use super::codec::{CodecConfig, CodecError, Decoder, Encoder};
use super::link::{LinkError, Transport};
use super::render::{Poses, RenderError, Renderer};
use super::wire::{
    fragment_nal_aligned, Control, Feedback, Header, Kind, Reassembler, Receiver, Sender,
    StateFrame, WireError, FLAG_KEYFRAME, MAX_DATAGRAM,
};
use super::Image;
use crate::filters::{self, FilterError, Predictor, Sample};
use crate::haptics::vibration::{Vibration, VibrationConfig};
use crate::haptics::DeviceState;
use crate::sim::physics::PhysicsError;
use crate::sim::{Model, Scene, Twin};

/// Errors of the sites.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SiteError {
    /// The transport failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A datagram could not be sealed.
    #[error("sealing a datagram: {0}")]
    Wire(#[from] WireError),
    /// The codec failed.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// The renderer failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The twin could not be built.
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    /// The predictor could not be built or fed.
    #[error(transparent)]
    Filter(#[from] FilterError),
    /// Writing the saved video failed.
    #[error("writing the video file: {0}")]
    Save(std::io::Error),
    /// A setting is out of its domain.
    #[error("{0}")]
    Config(String),
}

/// Median and 95th percentile of a list of samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct Percentiles {
    /// Samples.
    pub n: usize,
    /// Median.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

impl Percentiles {
    /// Of `v` (NaNs left out).
    pub fn of(v: &[f64]) -> Self {
        let mut s: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
        if s.is_empty() {
            return Percentiles::default();
        }
        s.sort_by(f64::total_cmp);
        let at = |q: f64| s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)];
        Percentiles {
            n: s.len(),
            median: at(0.5),
            p95: at(0.95),
            max: s[s.len() - 1],
        }
    }
}

/// What the remote site sends and how.
#[derive(Debug, Clone)]
pub struct RemoteConfig {
    /// Video frame rate (default 24).
    pub fps: f64,
    /// Feedback datagrams per second (default 100).
    pub feedback_hz: f64,
    /// Encoder settings; `None` sends states only (state mode, no pixels).
    pub video: Option<CodecConfig>,
    /// Whether a frame leaves when rendering and encoding it is done (the wall clock's truth;
    /// default) or at its tick (a virtual clock, so that the same seed gives the same run).
    pub charge_compute: bool,
}

impl Default for RemoteConfig {
    fn default() -> Self {
        RemoteConfig {
            fps: 24.0,
            feedback_hz: 100.0,
            video: Some(CodecConfig::default()),
            charge_compute: true,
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
    /// Render time per frame, ms.
    pub render_ms: Vec<f64>,
    /// Encode time per frame, ms.
    pub encode_ms: Vec<f64>,
}

struct VideoOut {
    renderer: Renderer,
    encoder: Encoder,
}

/// The remote site (see the module docs).
pub struct RemoteSite<T: Transport> {
    model: Model,
    mapping: crate::sim::scene::Mapping,
    twin: Twin,
    video: Option<VideoOut>,
    transport: T,
    tx: Sender,
    rx: Receiver,
    config: RemoteConfig,
    next_frame: f64,
    next_feedback: f64,
    frame_id: u32,
    applied_operator_t: f64,
    save: Option<Box<dyn Write + Send>>,
    source: Option<super::source::VideoSource>,
    last_encoded: Option<EncodedFrame>,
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
    /// A remote site for `scene` talking through `transport` under the session `key`.
    pub fn new(
        scene: &Scene,
        model: &Model,
        config: &RemoteConfig,
        transport: T,
        key: &[u8; 32],
    ) -> Result<Self, SiteError> {
        if !(config.fps > 0.0 && config.fps <= 240.0 && config.feedback_hz > 0.0) {
            return Err(SiteError::Config(format!(
                "fps {} and feedback rate {} must be positive (fps ≤ 240)",
                config.fps, config.feedback_hz
            )));
        }
        let video = match &config.video {
            Some(c) => Some(VideoOut {
                renderer: Renderer::new(scene, model, c.width, c.height)?,
                encoder: Encoder::new(c)?,
            }),
            None => None,
        };
        Ok(RemoteSite {
            model: model.clone(),
            mapping: scene.mapping.clone(),
            twin: Twin::new(scene, model)?,
            video,
            transport,
            tx: Sender::new(key, 1),
            rx: Receiver::new(key, 0),
            config: config.clone(),
            next_frame: 0.0,
            next_feedback: 0.0,
            frame_id: 0,
            applied_operator_t: 0.0,
            save: None,
            source: None,
            last_encoded: None,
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

    /// Take the background from `source` (a live one gives a new frame with every video frame).
    pub fn set_source(&mut self, source: super::source::VideoSource) {
        self.set_background(source.frame());
        self.source = Some(source);
    }

    /// Also write every encoded frame, exactly as sent, to `out` (an Annex-B byte stream that any
    /// HEVC player opens).
    pub fn save_video(&mut self, out: Box<dyn Write + Send>) {
        self.save = Some(out);
    }

    /// The twin.
    pub fn twin(&self) -> &Twin {
        &self.twin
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
        self.rx.rejected().total()
    }

    /// The transport.
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// Flush the saved video.
    pub fn finish(&mut self) -> Result<(), SiteError> {
        if let Some(s) = &mut self.save {
            s.flush().map_err(SiteError::Save)?;
        }
        Ok(())
    }

    fn send(&mut self, t: f64, header: Header, payload: &[u8]) -> Result<(), SiteError> {
        self.tx.seal(header, payload, &mut self.buf)?;
        self.transport.send(t, &self.buf)?;
        self.stats.datagrams += 1;
        Ok(())
    }

    /// One 1 ms tick at loop time `t`.
    pub fn step(&mut self, t: f64) -> Result<(), SiteError> {
        while self.transport.recv(t, &mut self.rx_buf)? {
            let Ok((h, payload)) = self.rx.open(&self.rx_buf) else {
                continue;
            };
            match h.kind {
                Kind::Control => {
                    if let Ok(c) = Control::decode(&payload) {
                        self.twin.set_arm_targets(&self.mapping.targets(&c.joints));
                        self.twin.set_gripper_closed(c.buttons & 1 == 1);
                        self.applied_operator_t = self.applied_operator_t.max(c.operator_t);
                        self.stats.controls += 1;
                    }
                }
                Kind::KeyframeRequest => {
                    self.stats.keyframe_requests += 1;
                    if let Some(v) = &mut self.video {
                        v.encoder.request_keyframe();
                    }
                }
                _ => {}
            }
        }
        self.twin.step();
        if t + 1e-9 >= self.next_frame {
            self.next_frame += 1.0 / self.config.fps;
            self.send_frame(t)?;
        }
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

    fn send_frame(&mut self, t: f64) -> Result<(), SiteError> {
        let s = self.twin.arm_state();
        let o = self.twin.object_pose().translation.vector;
        let state = StateFrame {
            arm_q: [s[0].q, s[1].q, s[2].q],
            gripper_q: self.twin.gripper_state().q,
            grasped: self.twin.grasped(),
            object_m: [o.x, o.y, o.z],
            applied_operator_t: self.applied_operator_t,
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
        if let Some(out) = &mut self.save {
            out.write_all(&au.data).map_err(SiteError::Save)?;
        }
        self.stats.frames += 1;
        self.stats.keyframes += au.keyframe as u64;
        self.stats.video_bytes += au.data.len() as u64;
        let fragments = fragment_nal_aligned(&au.data);
        let n = fragments.len() as u16;
        for (i, (flags, payload)) in fragments.into_iter().enumerate() {
            let mut vh = Header::new(Kind::Video);
            vh.frame_id = frame_id;
            vh.fragment = i as u16;
            vh.fragments = n;
            vh.flags = flags | if au.keyframe { FLAG_KEYFRAME } else { 0 };
            vh.sim_time = h.sim_time;
            vh.state_id = h.state_id;
            self.send(t_out, vh, &payload)?;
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

/// What the operator site sends and how.
#[derive(Debug, Clone)]
pub struct OperatorConfig {
    /// Frame rate of the predictor and the control uplink (default 24).
    pub fps: f64,
    /// Predictor (`hold` = none).
    pub filter: String,
    /// Predictor parameters.
    pub predictors: filters::PredictorConfig,
    /// Prediction horizon, seconds (the thesis's: the latency in frames). With
    /// [`HorizonSource::Measured`] it is the horizon until enough delays have been measured.
    pub horizon_s: f64,
    /// Where the horizon comes from (default: the configured one, as in the thesis).
    pub horizon_source: HorizonSource,
    /// Whether frames carry pixels to decode (false: state mode).
    pub video: bool,
    /// The vibration rendered on contact.
    pub vibration: VibrationConfig,
    /// Whether a frame is displayed when decoding it is done (default) or at its tick (see
    /// [`RemoteConfig::charge_compute`]).
    pub charge_compute: bool,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        OperatorConfig {
            fps: 24.0,
            filter: "hold".into(),
            predictors: Default::default(),
            horizon_s: 0.0,
            horizon_source: HorizonSource::Configured,
            video: true,
            vibration: VibrationConfig::default(),
            charge_compute: true,
        }
    }
}

/// Where the operator site's prediction horizon comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
pub enum HorizonSource {
    /// [`OperatorConfig::horizon_s`], fixed (the thesis: the configured latency in frames).
    #[default]
    #[value(
        name = "latency",
        help = "the configured latency in frames (the thesis)"
    )]
    #[serde(rename = "latency")]
    Configured,
    /// The delay measured from the echoed time stamps: the median glass-to-glass latency of the
    /// last [`MEASURED_WINDOW`] displayed frames — the round trip plus the pipeline's own
    /// latency (waiting for the remote's frame tick, render, encode, decode) — so it follows the
    /// network's jitter and any change of delay. Until [`MEASURED_MIN`] frames have been
    /// measured the configured horizon is used.
    #[value(
        name = "measured",
        help = "the median glass-to-glass delay of the last second, measured"
    )]
    #[serde(rename = "measured")]
    Measured,
}

/// Frames the measured horizon takes its median over (one second at 24 fps).
pub const MEASURED_WINDOW: usize = 24;
/// Frames measured before the measured horizon replaces the configured one.
pub const MEASURED_MIN: usize = 5;

/// A frame on the operator's display.
#[derive(Debug, Clone)]
pub struct Displayed {
    /// Frame number.
    pub frame_id: u32,
    /// When it was displayed (loop time), seconds.
    pub shown_at: f64,
    /// The decoded picture (None in state mode).
    pub image: Option<Image>,
    /// The twin's state it shows, if its state datagram arrived.
    pub state: Option<StateFrame>,
    /// Sim time of the state shown, seconds.
    pub sim_time: f64,
    /// From the operator input it reflects to its display, seconds.
    pub glass_to_glass_s: Option<f64>,
}

/// What the operator site has done.
#[derive(Debug, Clone, Default)]
pub struct OperatorStats {
    /// Frames displayed.
    pub shown: u64,
    /// Frames skipped: lost, undecodable, or waiting for a keyframe.
    pub skipped: u64,
    /// Keyframe requests sent.
    pub keyframe_requests: u64,
    /// Decoding errors.
    pub decode_errors: u64,
    /// Control datagrams sent.
    pub controls: u64,
    /// Decode time per frame, ms.
    pub decode_ms: Vec<f64>,
    /// Glass-to-glass latency per displayed frame, ms.
    pub glass_to_glass_ms: Vec<f64>,
    /// Round trips measured from the feedback echo, ms.
    pub rtt_ms: Vec<f64>,
    /// Wall time spent in the predictor's observe and predict calls (thesis Table 4).
    pub predictor_time: std::time::Duration,
    /// The horizon each control was predicted with, ms.
    pub horizon_ms: Vec<f64>,
}

/// The operator site (see the module docs).
pub struct OperatorSite<T: Transport> {
    transport: T,
    tx: Sender,
    rx: Receiver,
    config: OperatorConfig,
    predictor: Box<dyn Predictor>,
    reassembler: Reassembler,
    decoder: Option<Decoder>,
    states: BTreeMap<u32, StateFrame>,
    last_frame: Option<u32>,
    need_keyframe: bool,
    last_request: f64,
    next_up: f64,
    vibration: Vibration,
    latest: Option<Displayed>,
    last_feedback: Option<Feedback>,
    last_control: Option<Control>,
    buf: Vec<u8>,
    rx_buf: Vec<u8>,
    stats: OperatorStats,
}

/// How often a keyframe request is repeated while none comes, seconds.
const KEYFRAME_RETRY_S: f64 = 0.25;

impl<T: Transport> OperatorSite<T> {
    /// An operator site talking through `transport` under the session `key`.
    pub fn new(config: &OperatorConfig, transport: T, key: &[u8; 32]) -> Result<Self, SiteError> {
        if !(config.fps > 0.0 && config.horizon_s.is_finite() && config.horizon_s >= 0.0) {
            return Err(SiteError::Config(format!(
                "fps {} must be positive and the horizon {} s ≥ 0",
                config.fps, config.horizon_s
            )));
        }
        Ok(OperatorSite {
            transport,
            tx: Sender::new(key, 0),
            rx: Receiver::new(key, 1),
            predictor: filters::build(&config.filter, &config.predictors)?,
            reassembler: Reassembler::new(),
            decoder: if config.video {
                Some(Decoder::new()?)
            } else {
                None
            },
            states: BTreeMap::new(),
            last_frame: None,
            need_keyframe: false,
            last_request: f64::NEG_INFINITY,
            next_up: 0.0,
            vibration: Vibration::new(&config.vibration).map_err(SiteError::Config)?,
            latest: None,
            last_feedback: None,
            last_control: None,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            rx_buf: Vec::with_capacity(MAX_DATAGRAM),
            stats: OperatorStats::default(),
            config: config.clone(),
        })
    }

    /// What it has done.
    pub fn stats(&self) -> &OperatorStats {
        &self.stats
    }

    /// Datagrams it rejected.
    pub fn rejected(&self) -> u64 {
        self.rx.rejected().total()
    }

    /// The frame on the display.
    pub fn latest(&self) -> Option<&Displayed> {
        self.latest.as_ref()
    }

    /// The newest control sent: the predicted angles, the buttons and its time stamp.
    pub fn last_control(&self) -> Option<&Control> {
        self.last_control.as_ref()
    }

    /// The horizon the next prediction is made with, seconds.
    pub fn horizon_s(&self) -> f64 {
        let g = &self.stats.glass_to_glass_ms;
        if self.config.horizon_source == HorizonSource::Configured || g.len() < MEASURED_MIN {
            return self.config.horizon_s;
        }
        let mut w = g[g.len().saturating_sub(MEASURED_WINDOW)..].to_vec();
        w.sort_by(f64::total_cmp);
        let n = w.len();
        let median = if n % 2 == 1 {
            w[n / 2]
        } else {
            0.5 * (w[n / 2 - 1] + w[n / 2])
        };
        median.max(0.0) * 1e-3
    }

    /// The newest feedback.
    pub fn feedback(&self) -> Option<&Feedback> {
        self.last_feedback.as_ref()
    }

    /// Whether the feedback says the fingers touch the object (the vibration is on).
    pub fn vibrating(&self) -> bool {
        self.vibration.active()
    }

    /// The vibration force to render at `t`, newtons (device frame, before clamping).
    pub fn vibration_force(&self, t: f64) -> [f64; 3] {
        self.vibration.force(t)
    }

    /// The transport.
    pub fn transport(&self) -> &T {
        &self.transport
    }

    fn send(&mut self, t: f64, header: Header, payload: &[u8]) -> Result<(), SiteError> {
        self.tx.seal(header, payload, &mut self.buf)?;
        self.transport.send(t, &self.buf)?;
        Ok(())
    }

    fn request_keyframe(&mut self, t: f64) -> Result<(), SiteError> {
        self.need_keyframe = true;
        if t - self.last_request >= KEYFRAME_RETRY_S {
            self.last_request = t;
            self.stats.keyframe_requests += 1;
            self.send(t, Header::new(Kind::KeyframeRequest), &[])?;
        }
        Ok(())
    }

    /// One 1 ms tick at loop time `t` with the hand's latest sound sample (None: hold, send
    /// nothing). Returns whether a new frame was displayed.
    pub fn step(&mut self, t: f64, hand: Option<&DeviceState>) -> Result<bool, SiteError> {
        if t + 1e-9 >= self.next_up {
            self.next_up += 1.0 / self.config.fps;
            if let Some(h) = hand {
                let horizon = self.horizon_s();
                let started = Instant::now();
                self.predictor.observe(&Sample::new(t, h.joints))?;
                let q = self.predictor.predict(horizon);
                self.stats.predictor_time += started.elapsed();
                self.stats.horizon_ms.push(horizon * 1e3);
                let c = Control {
                    joints: q,
                    buttons: h.buttons,
                    operator_t: t,
                };
                let mut hd = Header::new(Kind::Control);
                hd.sim_time = t;
                self.send(t, hd, &c.encode())?;
                self.stats.controls += 1;
                self.last_control = Some(c);
            }
        }
        let mut shown = false;
        while self.transport.recv(t, &mut self.rx_buf)? {
            let Ok((h, payload)) = self.rx.open(&self.rx_buf) else {
                continue;
            };
            match h.kind {
                Kind::State => {
                    let Ok(st) = StateFrame::decode(&payload) else {
                        continue;
                    };
                    if self.decoder.is_none() {
                        // State mode: a gap in the frame numbers is frames lost on the way.
                        if let Some(l) = &self.latest {
                            let gap = h.frame_id.wrapping_sub(l.frame_id);
                            if gap > 1 && (gap as i32) > 0 {
                                self.stats.skipped += (gap - 1) as u64;
                            }
                        }
                        shown |= self.display(t, h.frame_id, h.sim_time, None, Some(st))?;
                    } else {
                        self.states.insert(h.frame_id, st);
                        while self.states.len() > 64 {
                            self.states.pop_first();
                        }
                    }
                }
                Kind::Video => {
                    if let Some((fh, au)) = self.reassembler.push(&h, payload) {
                        shown |= self.video_frame(t, &fh, &au)?;
                    }
                }
                Kind::Feedback => {
                    let Ok(fb) = Feedback::decode(&payload) else {
                        continue;
                    };
                    let touching = fb.touching[0] || fb.touching[1];
                    self.vibration
                        .set_contact(t, touching, fb.force_n[0].max(fb.force_n[1]));
                    if fb.echo_operator_t > 0.0 {
                        self.stats.rtt_ms.push((t - fb.echo_operator_t) * 1e3);
                    }
                    self.last_feedback = Some(fb);
                }
                _ => {}
            }
        }
        // Still waiting for a keyframe: ask again now and then.
        if self.need_keyframe && self.decoder.is_some() {
            self.request_keyframe(t)?;
        }
        Ok(shown)
    }

    fn video_frame(&mut self, t: f64, h: &Header, au: &[u8]) -> Result<bool, SiteError> {
        let keyframe = h.flags & FLAG_KEYFRAME != 0;
        if let Some(last) = self.last_frame {
            if h.frame_id != last.wrapping_add(1) {
                // A frame was lost: what follows references it.
                self.stats.skipped += h.frame_id.wrapping_sub(last).saturating_sub(1) as u64;
                if !keyframe {
                    self.request_keyframe(t)?;
                }
            }
        }
        self.last_frame = Some(h.frame_id);
        if self.need_keyframe && !keyframe {
            self.stats.skipped += 1;
            return Ok(false);
        }
        let Some(dec) = &mut self.decoder else {
            return Ok(false);
        };
        let started = Instant::now();
        let image = match dec.decode(au) {
            Ok(Some(img)) => img,
            Ok(None) => return Ok(false),
            Err(_) => {
                self.stats.decode_errors += 1;
                self.stats.skipped += 1;
                self.request_keyframe(t)?;
                return Ok(false);
            }
        };
        let spent = started.elapsed().as_secs_f64();
        self.stats.decode_ms.push(spent * 1e3);
        if keyframe {
            self.need_keyframe = false;
        }
        let state = self.states.remove(&h.frame_id);
        let at = if self.config.charge_compute {
            t + spent
        } else {
            t
        };
        self.display(at, h.frame_id, h.sim_time, Some(image), state)
    }

    fn display(
        &mut self,
        at: f64,
        frame_id: u32,
        sim_time: f64,
        image: Option<Image>,
        state: Option<StateFrame>,
    ) -> Result<bool, SiteError> {
        // Never out of order.
        if self
            .latest
            .as_ref()
            .is_some_and(|l| frame_id.wrapping_sub(l.frame_id) as i32 <= 0)
        {
            return Ok(false);
        }
        let g2g = state
            .filter(|s| s.applied_operator_t > 0.0)
            .map(|s| at - s.applied_operator_t);
        if let Some(g) = g2g {
            self.stats.glass_to_glass_ms.push(g * 1e3);
        }
        self.stats.shown += 1;
        self.latest = Some(Displayed {
            frame_id,
            shown_at: at,
            image,
            state,
            sim_time,
            glass_to_glass_s: g2g,
        });
        Ok(true)
    }
}
