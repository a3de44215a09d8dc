//! The remote site: the twin, its renderer and HEVC encoder, stepped on a clock over any
//! [`Transport`].
//!
//! Each `step(t)` does one 1 ms tick at loop time `t` (seconds): answer hellos (the handshake,
//! [`crate::net::handshake`]), apply arriving control datagrams (and keyframe requests), step the
//! twin; once per frame (24 fps) send a state datagram (what the
//! frame shows, with the operator time stamp of the newest control applied) and then, with video,
//! render the twin over the background, encode it and send it as NAL-aligned fragments; at the
//! feedback rate send the contacts and the echo. Nothing is sent, rendered or encoded before a
//! session is established; a new session (an operator that joins or restarts) starts with a
//! keyframe. Time comes from the caller; the site reads no
//! clock except to measure its own compute time, which is added to the time its output leaves
//! when [`RemoteSiteConfig::charge_compute`] is set (the wall clock's truth).

use std::io::Write;
use std::time::Instant;

use super::SessionError;
use crate::media::codec::{CodecConfig, Encoder};
use crate::media::render::{Poses, Renderer};
use crate::media::source::VideoSource;
use crate::media::Image;
use crate::net::handshake::{Keying, Link, Opened, Role};
use crate::net::transport::Transport;
use crate::net::wire::{
    fragment_nal_aligned, Control, Feedback, Header, Kind, StateFrame, FLAG_KEYFRAME, MAX_DATAGRAM,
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
}

impl Default for RemoteSiteConfig {
    fn default() -> Self {
        RemoteSiteConfig {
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
    /// Hellos answered with a welcome.
    pub welcomes: u64,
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
            mapping: scene.mapping.clone(),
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

    /// Push the twin's object with an impulse (N·s): a disturbance no model on the operator's
    /// side foresees (trials' `--push`).
    pub fn push_object(&mut self, impulse_ns: [f64; 3]) {
        self.twin.push_object(impulse_ns);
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
                        self.twin.set_arm_targets(&self.mapping.targets(&c.joints));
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

    fn send_frame(&mut self, t: f64) -> Result<(), SessionError> {
        let s = self.twin.arm_state();
        let o = self.twin.object_pose().translation.vector;
        let state = StateFrame {
            arm_q: [s[0].q, s[1].q, s[2].q],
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
