//! The operator site: the predictor, the HEVC decoder and the display, stepped on a clock over
//! any [`Transport`].
//!
//! Each `step(t, hand)` does one 1 ms tick at loop time `t`: until the session is established,
//! say hello (the handshake, [`crate::net::handshake`]); once per frame predict the hand one
//! horizon ahead and send it up (once the session is established); receive: assemble video
//! frames in order from their fragments and repairs ([`crate::net::video::FrameReceiver`]), ask again
//! (NACK) for what is missing when the measured round trip leaves time before the frame's display
//! deadline, decode, match each frame with its state, and display it; every 250 ms report the
//! video datagrams lost, so the remote sizes its repair. After a frame that never completed,
//! [`Recovery`] says what happens: ask for a keyframe (again every 250 ms until one comes) and
//! show nothing undecodable meanwhile, or keep decoding (the decoder conceals; the encoder's
//! intra refresh heals the picture) and ask for a keyframe only when decoding fails. Render the
//! feedback as vibration. Every displayed frame's glass-to-glass latency — from the operator
//! input it reflects to its display — is measured.

use std::collections::BTreeMap;

use super::clock::Stopwatch;
use super::SessionError;
use crate::filters::{self, Predictor, Sample};
use crate::haptics::vibration::{Vibration, VibrationConfig};
use crate::haptics::DeviceState;
use crate::media::codec::Decoder;
use crate::media::Image;
use crate::net::fec::AssemblyStats;
use crate::net::handshake::{Keying, Link, Opened, Role};
use crate::net::transport::Transport;
pub use crate::net::video::Recovery;
use crate::net::video::{FrameReceiver, ReceiverConfig};
use crate::net::wire::{Control, Feedback, Header, Kind, ModelUpdate, StateFrame, MAX_DATAGRAM};
use crate::text::Invalid;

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
    /// How long the remote may be silent before the site says so and starts a new session,
    /// seconds (default [`LIVENESS_S`]).
    pub liveness_s: f64,
    /// The predictor of the head's turn, for a head-tracked view (default `adaptive`; `hold`:
    /// the camera is sent the head as it was read).
    pub head_filter: String,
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
            liveness_s: LIVENESS_S,
            head_filter: "adaptive".into(),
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

/// The video's frames through the link, as the operator site counted them.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct VideoCounts {
    /// Frames shown.
    pub shown: u64,
    /// Of which repaired by forward error correction.
    pub repaired: u64,
    /// Of which completed by a retransmission.
    pub retransmitted: u64,
    /// Of which shown while a lost frame's damage may show (intra refresh heals it).
    pub concealed: u64,
    /// Frames that never completed.
    pub lost: u64,
    /// NACKs sent.
    pub nacks: u64,
    /// Video datagrams (fragments and repairs) lost, as a share of those sent.
    pub datagram_loss: f64,
}

/// What the operator site has done.
#[derive(Debug, Clone, Default)]
pub struct OperatorStats {
    /// Datagrams received that authenticated under the session key.
    pub authenticated: u64,
    /// Handshake datagrams sent (hellos, and the confirms that take up a welcome).
    pub hellos: u64,
    /// When the session was established (the remote's first datagram under the session key
    /// arrived), loop time, seconds.
    pub established_at: Option<f64>,
    /// Frames displayed.
    pub shown: u64,
    /// Of those, frames replaced by a newer one within the same step (two completed in one
    /// tick): decoded and counted in `shown`, but the picture the VR stage, the telemetry and the
    /// scripted operator see is the newest.
    pub superseded: u64,
    /// Times the remote fell silent for longer than the liveness time
    /// ([`OperatorSiteConfig::liveness_s`]).
    pub silences: u64,
    /// Sessions started again after a silence (a fresh handshake).
    pub restarts: u64,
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
    /// Head readings observed (a head-tracked view).
    pub head_readings: u64,
    /// Controls sent with the head's predicted turn.
    pub head_controls: u64,
}

/// The head of a head-tracked view at the operator site: its predictor and its newest reading.
struct Head {
    predictor: crate::vr::view::HeadPredictor,
    /// Loop time of the newest reading, and the reading.
    at: f64,
    newest: crate::vr::view::Turn,
}

/// Seal `payload` under `header` and send it at `t`; false (nothing sent) before the session.
fn seal<T: Transport>(
    link: &mut Link,
    transport: &mut T,
    buf: &mut Vec<u8>,
    t: f64,
    header: Header,
    payload: &[u8],
) -> Result<bool, SessionError> {
    if !link.seal(header, payload, buf)? {
        return Ok(false);
    }
    transport.send(t, buf)?;
    Ok(true)
}

/// The operator site (see the module docs).
pub struct OperatorSite<T: Transport> {
    transport: T,
    link: Link,
    hello_sent: Vec<u8>,
    config: OperatorSiteConfig,
    predictor: Box<dyn Predictor>,
    /// With video: the receiver and the decoder.
    receiver: Option<FrameReceiver>,
    decoder: Option<Decoder>,
    states: BTreeMap<u32, StateFrame>,
    next_up: f64,
    vibration: Vibration,
    latest: Option<Displayed>,
    last_feedback: Option<Feedback>,
    last_control: Option<Control>,
    ghost: Option<super::ghost::Ghost>,
    buf: Vec<u8>,
    rx_buf: Vec<u8>,
    stats: OperatorStats,
    stopwatch: Stopwatch,
    /// Loop time of the last datagram of the session heard from the remote.
    last_heard: Option<f64>,
    /// Since when the remote has been silent, while it is.
    silent_since: Option<f64>,
    liveness_s: f64,
    head: Option<Head>,
}

/// How long the remote may be silent before the operator site says so and starts a new session,
/// seconds, by default (the remote sends a frame every 42 ms and feedback every 10 ms).
pub const LIVENESS_S: f64 = 2.0;

impl<T: Transport> OperatorSite<T> {
    /// An operator site talking through `transport`, keyed by `keying`.
    pub fn new(
        config: &OperatorSiteConfig,
        transport: T,
        keying: &Keying,
    ) -> Result<Self, SessionError> {
        if !(config.liveness_s.is_finite() && config.liveness_s > 0.0) {
            return Err(Invalid::new(
                "the liveness time",
                format!("must be positive (got {} s)", config.liveness_s),
            )
            .into());
        }
        if !(config.fps > 0.0 && config.horizon_s.is_finite() && config.horizon_s >= 0.0) {
            return Err(Invalid::new(
                "fps and horizon",
                format!(
                    "must be positive and ≥ 0 (got {} fps, {} s)",
                    config.fps, config.horizon_s
                ),
            )
            .into());
        }
        Ok(OperatorSite {
            transport,
            link: Link::new(keying, Role::Operator).map_err(SessionError::Random)?,
            hello_sent: Vec::new(),
            predictor: filters::build(&config.filter, &config.predictors)?,
            receiver: config.video.then(|| {
                FrameReceiver::new(ReceiverConfig {
                    fps: config.fps,
                    nack: config.nack,
                    nack_budget_s: config.nack_budget_s,
                    recovery: config.recovery,
                })
            }),
            decoder: if config.video {
                Some(Decoder::new()?)
            } else {
                None
            },
            states: BTreeMap::new(),
            next_up: 0.0,
            vibration: Vibration::new(&config.vibration)?,
            latest: None,
            last_feedback: None,
            last_control: None,
            ghost: None,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            rx_buf: Vec::with_capacity(MAX_DATAGRAM),
            stats: OperatorStats::default(),
            config: config.clone(),
            stopwatch: Stopwatch::Real,
            last_heard: None,
            silent_since: None,
            liveness_s: config.liveness_s,
            head: None,
        })
    }

    /// The head's turn read at `t` (a head-tracked view, [`crate::vr::view`]): observed by the
    /// head's predictor; every control from now on carries the turn predicted one horizon ahead
    /// of the control ([`OperatorSite::horizon_s`], as the hand's), for the remote's camera.
    pub fn observe_head(
        &mut self,
        t: f64,
        turn: &crate::vr::view::Turn,
    ) -> Result<(), SessionError> {
        if self.head.is_none() {
            let p = filters::build(&self.config.head_filter, &self.config.predictors)?;
            self.head = Some(Head {
                predictor: crate::vr::view::HeadPredictor::new(p),
                at: t,
                newest: *turn,
            });
        }
        if let Some(h) = &mut self.head {
            let lap = self.stopwatch.start();
            h.predictor.observe(t, turn)?;
            self.stats.predictor_time += lap.elapsed();
            h.at = t;
            h.newest = *turn;
            self.stats.head_readings += 1;
        }
        Ok(())
    }

    /// The head's newest turn read, if a head is read.
    pub fn head(&self) -> Option<crate::vr::view::Turn> {
        self.head.as_ref().map(|h| h.newest)
    }

    /// Since when the remote has been silent (the loop time of the last datagram heard), while it
    /// is silent for longer than the liveness time.
    pub fn silent_since(&self) -> Option<f64> {
        self.silent_since
    }

    /// Measure prediction and decoding with `stopwatch` (the loop's clock's,
    /// [`super::clock::Clock::stopwatch`]; real time until set).
    pub fn set_stopwatch(&mut self, stopwatch: Stopwatch) {
        self.stopwatch = stopwatch;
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
    pub fn video_counts(&self) -> VideoCounts {
        let s = &self.stats;
        VideoCounts {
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
        seal(
            &mut self.link,
            &mut self.transport,
            &mut self.buf,
            t,
            header,
            payload,
        )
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
                let lap = self.stopwatch.start();
                self.predictor.observe(&Sample::new(t, h.joints))?;
                let q = self.predictor.predict(horizon);
                self.stats.predictor_time += lap.elapsed();
                self.stats.horizon_ms.push(horizon * 1e3);
                let head = self.head.as_ref().map(|hd| {
                    crate::vr::view::to_wire(&hd.predictor.predict(horizon + (t - hd.at)))
                });
                let c = Control {
                    joints: q,
                    gimbal: h.gimbal,
                    buttons: h.buttons,
                    operator_t: t,
                    head,
                };
                let mut hd = Header::new(Kind::Control);
                hd.sim_time = t;
                if self.send(t, hd, &c.encode())? {
                    self.stats.controls += 1;
                    self.stats.head_controls += c.head.is_some() as u64;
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
        let shown_before = self.stats.shown;
        while self.transport.recv(t, &mut self.rx_buf)? {
            let (h, payload) = match self.link.open(t, &self.rx_buf) {
                Opened::Data {
                    header,
                    payload,
                    new_session,
                } => {
                    if new_session {
                        if self.stats.established_at.is_some() {
                            // A session after a silence: the remote's frames start again from 0.
                            self.new_session()?;
                        }
                        self.stats.established_at = Some(t);
                    }
                    (header, payload)
                }
                Opened::Reply | Opened::Welcomed | Opened::Ignored => continue,
                Opened::Rejected(_) => {
                    self.transport.rejected();
                    continue;
                }
            };
            self.transport.authenticated();
            self.last_heard = Some(t);
            self.silent_since = None;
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
                Kind::Model => {
                    // The remote's estimate of its departure from the model: the ghost adopts
                    // it if it learns (a malformed one is dropped, as any payload).
                    if let (Some(g), Ok(u)) = (&mut self.ghost, ModelUpdate::decode(&payload)) {
                        g.adopt(&u);
                    }
                }
                Kind::Video | Kind::Repair => {
                    if let Some(rx) = &mut self.receiver {
                        rx.push(t, &h, payload);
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
        if self.decoder.is_some() {
            shown |= self.receive_video(t)?;
        }
        self.stats.superseded += (self.stats.shown - shown_before).saturating_sub(1);
        self.check_liveness(t)?;
        Ok(shown)
    }

    /// After `liveness_s` without a datagram of the session: the remote is silent (counted, and
    /// said by [`OperatorSite::silent_since`]), and with a handshake the session starts again, so
    /// that a remote that restarted, or lost this session, takes the operator back.
    fn check_liveness(&mut self, t: f64) -> Result<(), SessionError> {
        let Some(heard) = self.last_heard.filter(|_| self.silent_since.is_none()) else {
            return Ok(());
        };
        if t - heard <= self.liveness_s {
            return Ok(());
        }
        self.silent_since = Some(heard);
        self.stats.silences += 1;
        if self.link.restart(t).map_err(SessionError::Random)? {
            self.stats.restarts += 1;
        }
        Ok(())
    }

    /// What a new session with a remote starts from: its frames are numbered from 0 again and
    /// begin with a keyframe.
    fn new_session(&mut self) -> Result<(), SessionError> {
        if self.decoder.is_some() {
            self.decoder = Some(Decoder::new()?);
        }
        if let Some(rx) = &mut self.receiver {
            rx.restart();
        }
        self.states.clear();
        self.latest = None;
        Ok(())
    }

    /// The round trip, seconds: the smallest of the last second's echoes (an echo is late by
    /// up to a control interval, as it carries the newest control applied).
    fn round_trip_s(&self) -> Option<f64> {
        let r = &self.stats.rtt_ms;
        let recent = &r[r.len().saturating_sub(100)..];
        recent.iter().copied().reduce(f64::min).map(|ms| ms * 1e-3)
    }

    /// The video's part of a tick: NACKs, the frames that are ready decoded and displayed, the
    /// loss report and the keyframe requests ([`FrameReceiver`]). Returns whether a frame was
    /// displayed.
    fn receive_video(&mut self, t: f64) -> Result<bool, SessionError> {
        let rtt = self.round_trip_s();
        let (link, transport, buf) = (&mut self.link, &mut self.transport, &mut self.buf);
        let Some(rx) = &mut self.receiver else {
            return Ok(false);
        };
        rx.ask_again(t, rtt, |h, p| seal(link, transport, buf, t, h, p))?;
        let mut shown = false;
        loop {
            let (link, transport, buf) = (&mut self.link, &mut self.transport, &mut self.buf);
            let Some(rx) = &mut self.receiver else {
                break;
            };
            let Some(f) = rx.next(t, |h, p| seal(link, transport, buf, t, h, p))? else {
                break;
            };
            let Some(dec) = &mut self.decoder else {
                break;
            };
            let lap = self.stopwatch.start();
            let decoded = dec.decode(&f.data);
            let spent = lap.secs();
            shown |= self.video_frame(t, &f.header, decoded, spent)?;
        }
        let (link, transport, buf) = (&mut self.link, &mut self.transport, &mut self.buf);
        if let Some(rx) = &mut self.receiver {
            rx.end_tick(t, |h, p| seal(link, transport, buf, t, h, p))?;
            let r = rx.stats();
            let s = &mut self.stats;
            s.skipped = r.skipped;
            s.concealed = r.concealed;
            s.assembly = r.assembly;
            s.nacks = r.nacks;
            s.reports = r.reports;
            s.keyframe_requests = r.keyframe_requests;
            s.video_datagrams = r.video_datagrams;
        }
        Ok(shown)
    }

    /// A frame the receiver gave, decoded (`decoded`, in `spent` seconds): displayed with its
    /// state, or skipped if it could not be decoded.
    fn video_frame(
        &mut self,
        t: f64,
        h: &Header,
        decoded: Result<Option<Image>, crate::media::codec::CodecError>,
        spent: f64,
    ) -> Result<bool, SessionError> {
        let Some(rx) = &mut self.receiver else {
            return Ok(false);
        };
        let image = match decoded {
            Ok(Some(img)) => img,
            Ok(None) => return Ok(false),
            Err(_) => {
                self.stats.decode_errors += 1;
                let (link, transport, buf) = (&mut self.link, &mut self.transport, &mut self.buf);
                rx.undecodable(t, |h, p| seal(link, transport, buf, t, h, p))?;
                return Ok(false);
            }
        };
        self.stats.decode_ms.push(spent * 1e3);
        rx.decoded(h);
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
