//! The operator site: the predictor, the HEVC decoder and the display, stepped on a clock over
//! any [`Transport`].
//!
//! Each `step(t, hand)` does one 1 ms tick at loop time `t`: until the session is established,
//! say hello (the handshake, [`crate::net::handshake`]); once per frame predict the hand one
//! horizon ahead and send it up (once the session is established); receive: assemble video
//! frames in order from their fragments and repairs ([`crate::net::fec::Assembler`]), ask again
//! (NACK) for what is missing when the measured round trip leaves time before the frame's display
//! deadline, decode, match each frame with its state, and display it; every 250 ms report the
//! video datagrams lost, so the remote sizes its repair. After a frame that never completed,
//! [`Recovery`] says what happens: ask for a keyframe (again every 250 ms until one comes) and
//! show nothing undecodable meanwhile, or keep decoding (the decoder conceals; the encoder's
//! intra refresh heals the picture) and ask for a keyframe only when decoding fails. Render the
//! feedback as vibration. Every displayed frame's glass-to-glass latency — from the operator
//! input it reflects to its display — is measured.

use std::collections::BTreeMap;
use std::time::Instant;

use super::SessionError;
use crate::filters::{self, Predictor, Sample};
use crate::haptics::vibration::{Vibration, VibrationConfig};
use crate::haptics::DeviceState;
use crate::media::codec::Decoder;
use crate::media::Image;
use crate::net::fec::{Assembler, AssemblyStats, Frame, LossMeter};
use crate::net::handshake::{Keying, Link, Opened, Role};
use crate::net::transport::Transport;
use crate::net::wire::{
    Control, Feedback, Header, Kind, LossReport, Nack, StateFrame, FLAG_KEYFRAME, MAX_DATAGRAM,
};

/// What the operator site sends and how.
#[derive(Debug, Clone)]
pub struct OperatorSiteConfig {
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
    /// [`super::RemoteSiteConfig::charge_compute`]).
    pub charge_compute: bool,
    /// Ask again for missing fragments when the round trip leaves time (default true).
    pub nack: bool,
    /// How long after a frame's first datagram it may still be shown, seconds: the display
    /// deadline a retransmission must meet (default: one frame interval).
    pub nack_budget_s: Option<f64>,
    /// What follows a frame that never completed (default: ask for a keyframe).
    pub recovery: Recovery,
}

/// What the operator site does after a video frame that never completed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Recovery {
    /// Ask for a keyframe and show nothing until it comes (a clean picture, a frozen display).
    #[default]
    #[serde(rename = "keyframe")]
    Keyframe,
    /// Keep decoding the frames that follow: the decoder conceals what they reference of the
    /// lost one, and the encoder's intra refresh (which the remote must run) heals the picture
    /// within `heal_frames`; the frames until then are shown and counted concealed. A keyframe
    /// is asked for only when decoding fails.
    #[serde(rename = "refresh")]
    Refresh {
        /// Frames after the loss until the picture is taken as healed (two refresh periods).
        heal_frames: u32,
    },
}

impl Default for OperatorSiteConfig {
    fn default() -> Self {
        OperatorSiteConfig {
            fps: 24.0,
            filter: "hold".into(),
            predictors: Default::default(),
            horizon_s: 0.0,
            horizon_source: HorizonSource::Configured,
            video: true,
            vibration: VibrationConfig::default(),
            charge_compute: true,
            nack: true,
            nack_budget_s: None,
            recovery: Recovery::default(),
        }
    }
}

/// Where the operator site's prediction horizon comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum HorizonSource {
    /// [`OperatorSiteConfig::horizon_s`], fixed (the thesis: the configured latency in frames).
    #[default]
    #[serde(rename = "latency")]
    Configured,
    /// The delay measured from the echoed time stamps: the median glass-to-glass latency of the
    /// last [`MEASURED_WINDOW`] displayed frames — the round trip plus the pipeline's own
    /// latency (waiting for the remote's frame tick, render, encode, decode) — so it follows the
    /// network's jitter and any change of delay. Until [`MEASURED_MIN`] frames have been
    /// measured the configured horizon is used.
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
    /// Datagrams received that authenticated under the session key.
    pub authenticated: u64,
    /// Hellos sent (the handshake).
    pub hellos: u64,
    /// When the session was established (the welcome arrived), loop time, seconds.
    pub established_at: Option<f64>,
    /// Frames displayed.
    pub shown: u64,
    /// Frames skipped: lost, undecodable, or waiting for a keyframe.
    pub skipped: u64,
    /// Frames shown while the picture may still show a lost frame's damage
    /// ([`Recovery::Refresh`]).
    pub concealed: u64,
    /// The frame assembly: frames complete, repaired, completed by retransmission, lost.
    pub assembly: AssemblyStats,
    /// NACKs sent.
    pub nacks: u64,
    /// Loss reports sent.
    pub reports: u64,
    /// Video datagrams (fragments and repairs) expected and lost, from their sequence numbers.
    pub video_datagrams: crate::net::wire::LossReport,
    /// Keyframe requests sent.
    pub keyframe_requests: u64,
    /// Decoding errors.
    pub decode_errors: u64,
    /// Control datagrams sent (none before the session is established).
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
    link: Link,
    hello_sent: Vec<u8>,
    config: OperatorSiteConfig,
    predictor: Box<dyn Predictor>,
    assembler: Assembler,
    meter: LossMeter,
    next_report: f64,
    nacked: BTreeMap<u32, f64>,
    concealing_until: Option<u32>,
    decoder: Option<Decoder>,
    states: BTreeMap<u32, StateFrame>,
    need_keyframe: bool,
    last_request: f64,
    next_up: f64,
    vibration: Vibration,
    latest: Option<Displayed>,
    last_feedback: Option<Feedback>,
    last_control: Option<Control>,
    ghost: Option<super::ghost::Ghost>,
    buf: Vec<u8>,
    rx_buf: Vec<u8>,
    stats: OperatorStats,
}

/// How often a keyframe request is repeated while none comes, seconds.
const KEYFRAME_RETRY_S: f64 = 0.25;
/// How often the operator reports the video's loss, seconds.
const REPORT_INTERVAL_S: f64 = 0.25;
/// How long the newest frame must have been quiet before its gaps count as losses, seconds.
const NACK_QUIET_S: f64 = 0.002;
/// Time allowed beyond the round trip for a retransmission to be sent and arrive, seconds.
const NACK_MARGIN_S: f64 = 0.003;

impl<T: Transport> OperatorSite<T> {
    /// An operator site talking through `transport`, keyed by `keying`.
    pub fn new(
        config: &OperatorSiteConfig,
        transport: T,
        keying: &Keying,
    ) -> Result<Self, SessionError> {
        if !(config.fps > 0.0 && config.horizon_s.is_finite() && config.horizon_s >= 0.0) {
            return Err(SessionError::Config(format!(
                "fps {} must be positive and the horizon {} s ≥ 0",
                config.fps, config.horizon_s
            )));
        }
        Ok(OperatorSite {
            transport,
            link: Link::new(keying, Role::Operator).map_err(SessionError::Random)?,
            hello_sent: Vec::new(),
            predictor: filters::build(&config.filter, &config.predictors)?,
            assembler: Assembler::new(),
            meter: LossMeter::new(),
            next_report: REPORT_INTERVAL_S,
            nacked: BTreeMap::new(),
            concealing_until: None,
            decoder: if config.video {
                Some(Decoder::new()?)
            } else {
                None
            },
            states: BTreeMap::new(),
            need_keyframe: false,
            last_request: f64::NEG_INFINITY,
            next_up: 0.0,
            vibration: Vibration::new(&config.vibration).map_err(SessionError::Config)?,
            latest: None,
            last_feedback: None,
            last_control: None,
            ghost: None,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            rx_buf: Vec::with_capacity(MAX_DATAGRAM),
            stats: OperatorStats::default(),
            config: config.clone(),
        })
    }

    /// Run the operator-side twin (the predictive display's ghost): every control sent is
    /// applied to it at once, every remote state that arrives corrects it.
    pub fn with_ghost(mut self, ghost: super::ghost::Ghost) -> Self {
        self.ghost = Some(ghost);
        self
    }

    /// Its settings.
    pub fn config(&self) -> &OperatorSiteConfig {
        &self.config
    }

    /// The operator-side twin, if it runs.
    pub fn ghost(&self) -> Option<&super::ghost::Ghost> {
        self.ghost.as_ref()
    }

    /// What it has done.
    pub fn stats(&self) -> &OperatorStats {
        &self.stats
    }

    /// The video's frames through the link so far.
    pub fn video_counts(&self) -> crate::vr::server::VideoCounts {
        let s = &self.stats;
        crate::vr::server::VideoCounts {
            shown: s.shown,
            repaired: s.assembly.repaired,
            retransmitted: s.assembly.retransmitted,
            concealed: s.concealed,
            lost: s.assembly.lost,
            nacks: s.nacks,
            datagram_loss: s.video_datagrams.loss(),
        }
    }

    /// Datagrams it rejected.
    pub fn rejected(&self) -> u64 {
        self.link.rejected().total()
    }

    /// Datagrams it rejected, by reason (the wire format's checks).
    pub fn rejected_by_reason(&self) -> &std::collections::BTreeMap<&'static str, u64> {
        &self.link.rejected().by_reason
    }

    /// Whether the session is established (the remote answered the handshake under the key).
    pub fn established(&self) -> bool {
        self.link.established()
    }

    /// Whether nothing listens at the remote's address (asked of the transport with the last
    /// hello; see [`Transport::unreachable`]).
    pub fn unreachable(&mut self) -> bool {
        !self.hello_sent.is_empty()
            && self
                .transport
                .unreachable(&self.hello_sent, std::time::Duration::from_millis(300))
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
        let median = crate::stats::quantile(&g[g.len().saturating_sub(MEASURED_WINDOW)..], 0.5);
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

    /// Seal and send; false (nothing sent) before the session.
    fn send(&mut self, t: f64, header: Header, payload: &[u8]) -> Result<bool, SessionError> {
        if !self.link.seal(header, payload, &mut self.buf)? {
            return Ok(false);
        }
        self.transport.send(t, &self.buf)?;
        Ok(true)
    }

    fn request_keyframe(&mut self, t: f64) -> Result<(), SessionError> {
        self.need_keyframe = true;
        if t - self.last_request >= KEYFRAME_RETRY_S {
            self.last_request = t;
            self.stats.keyframe_requests +=
                self.send(t, Header::new(Kind::KeyframeRequest), &[])? as u64;
        }
        Ok(())
    }

    /// One 1 ms tick at loop time `t` with the hand's latest sound sample (None: hold, send
    /// nothing). Returns whether a new frame was displayed.
    pub fn step(&mut self, t: f64, hand: Option<&DeviceState>) -> Result<bool, SessionError> {
        if self.link.hello(t, &mut self.buf)? {
            self.transport.send(t, &self.buf)?;
            self.hello_sent.clone_from(&self.buf);
            self.stats.hellos += 1;
        }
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
                    gimbal: h.gimbal,
                    buttons: h.buttons,
                    operator_t: t,
                };
                let mut hd = Header::new(Kind::Control);
                hd.sim_time = t;
                if self.send(t, hd, &c.encode())? {
                    self.stats.controls += 1;
                    self.last_control = Some(c);
                    if let Some(g) = &mut self.ghost {
                        g.command(&c);
                    }
                }
            }
        }
        if let Some(g) = &mut self.ghost {
            g.step_to(t);
        }
        let mut shown = false;
        while self.transport.recv(t, &mut self.rx_buf)? {
            let (h, payload) = match self.link.open(t, &self.rx_buf) {
                Opened::Data {
                    header, payload, ..
                } => (header, payload),
                Opened::Established => {
                    self.stats.established_at = Some(t);
                    continue;
                }
                Opened::Reply | Opened::Ignored => continue,
                Opened::Rejected(_) => {
                    self.transport.rejected();
                    continue;
                }
            };
            self.transport.authenticated();
            self.stats.authenticated += 1;
            match h.kind {
                Kind::State => {
                    let Ok(st) = StateFrame::decode(&payload) else {
                        continue;
                    };
                    if let Some(g) = &mut self.ghost {
                        g.correct(t, &st);
                    }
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
                Kind::Video | Kind::Repair => {
                    self.meter.observe(h.kind, h.sequence);
                    // A fragment or repair that contradicts its frame is dropped (counted by the
                    // assembler); the frame may still complete from the rest.
                    let _ = self.assembler.push(t, &h, payload);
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
        if self.decoder.is_some() {
            self.ask_again(t)?;
            while let Some(f) = self.assembler.pop(t) {
                shown |= self.video_frame(t, f)?;
            }
            self.stats.assembly = self.assembler.stats().clone();
            if t + 1e-9 >= self.next_report {
                self.next_report += REPORT_INTERVAL_S;
                let b = self.assembler.take_bursts();
                let r = LossReport {
                    followed: b.followed,
                    again: b.again,
                    ..self.meter.take()
                };
                if r.expected > 0 {
                    self.stats.reports +=
                        self.send(t, Header::new(Kind::Report), &r.encode())? as u64;
                }
                let total = &mut self.stats.video_datagrams;
                *total = LossReport {
                    followed: total.followed + b.followed,
                    again: total.again + b.again,
                    ..self.meter.total()
                };
            }
        }
        // Still waiting for a keyframe: ask again now and then.
        if self.need_keyframe && self.decoder.is_some() {
            self.request_keyframe(t)?;
        }
        Ok(shown)
    }

    /// The round trip, seconds: the smallest of the last second's echoes (an echo is late by
    /// up to a control interval, as it carries the newest control applied).
    fn round_trip_s(&self) -> Option<f64> {
        let r = &self.stats.rtt_ms;
        let recent = &r[r.len().saturating_sub(100)..];
        recent.iter().copied().reduce(f64::min).map(|ms| ms * 1e-3)
    }

    /// Send a NACK for each frame that cannot complete, once per round trip, when the
    /// retransmission can arrive before the frame's display deadline; hold the frame until then.
    fn ask_again(&mut self, t: f64) -> Result<(), SessionError> {
        let Some(rtt) = self.round_trip_s().filter(|_| self.config.nack) else {
            return Ok(());
        };
        let budget = self.config.nack_budget_s.unwrap_or(1.0 / self.config.fps);
        if let Some(d) = self.assembler.delivered() {
            self.nacked = self.nacked.split_off(&d.wrapping_add(1));
        }
        for m in self.assembler.missing() {
            let deadline = m.first_at + budget;
            let newest = self.assembler.newest_seen() == Some(m.frame_id);
            if (newest && t - m.last_at < NACK_QUIET_S) || t + rtt + NACK_MARGIN_S > deadline {
                continue;
            }
            if self
                .nacked
                .get(&m.frame_id)
                .is_some_and(|&at| t - at < rtt + NACK_MARGIN_S)
            {
                continue;
            }
            let nack = Nack {
                missing: m.fragments.unwrap_or_default(),
            };
            let mut h = Header::new(Kind::Nack);
            h.frame_id = m.frame_id;
            if self.send(t, h, &nack.encode())? {
                self.stats.nacks += 1;
                self.nacked.insert(m.frame_id, t);
                self.assembler.hold(t, m.frame_id, deadline);
            }
        }
        Ok(())
    }

    fn video_frame(&mut self, t: f64, f: Frame) -> Result<bool, SessionError> {
        let (h, au) = (&f.header, &f.data[..]);
        let keyframe = h.flags & FLAG_KEYFRAME != 0;
        if f.skipped > 0 {
            // A frame was lost: what follows references it.
            self.stats.skipped += f.skipped as u64;
            if !keyframe {
                match self.config.recovery {
                    Recovery::Keyframe => self.request_keyframe(t)?,
                    Recovery::Refresh { heal_frames } => {
                        self.concealing_until = Some(h.frame_id.saturating_add(heal_frames))
                    }
                }
            }
        }
        if keyframe {
            self.concealing_until = None;
        }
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
        match self.concealing_until {
            Some(u) if h.frame_id <= u => self.stats.concealed += 1,
            Some(_) => self.concealing_until = None,
            None => {}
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
    ) -> Result<bool, SessionError> {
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
