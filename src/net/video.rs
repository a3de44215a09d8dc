//! The video's policy on the link, apart from the sites: how a frame is sent and how it is
//! received.
//!
//! - [`FrameSender`] (the remote site's): an encoded frame into NAL-aligned fragments (or even
//!   ones, when repair goes with them), the Reed–Solomon repairs the reported loss calls for
//!   ([`FecMode`], [`super::fec`]), the last [`RESEND_FRAMES`] frames kept to send again what a
//!   NACK names (at most [`MAX_RESENDS`] times a frame), and the loss estimate the operator's
//!   reports move.
//! - [`FrameReceiver`] (the operator site's): frames assembled in order from their fragments and
//!   repairs, a NACK for what is missing when the round trip leaves time before the frame's
//!   display deadline, the loss reported every [`REPORT_INTERVAL_S`], and after a frame that never
//!   completed the [`Recovery`]: a keyframe asked for (again every [`KEYFRAME_RETRY_S`] until one
//!   comes) and nothing undecodable passed on meanwhile, or decoding on through intra refresh.
//!
//! Both are driven by loop time and datagrams alone: no socket, no codec, no clock, so that they
//! are unit-tested and benchmarked (`benches/video.rs`) without a session.

use std::collections::{BTreeMap, VecDeque};

use super::fec::{
    repair_count, Assembler, AssemblyStats, FecError, Frame, LossMeter, Protector, FEC_FRAGMENT,
};
use super::wire::{
    fragment_even, fragment_nal_aligned, Header, Kind, LossReport, Nack, FLAG_KEYFRAME,
    FLAG_RETRANSMITTED, MAX_PAYLOAD,
};
use crate::text::{excerpt, Invalid};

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
    pub fn validate(&self) -> Result<(), Invalid> {
        match *self {
            FecMode::Auto { residual } if !(residual > 0.0 && residual < 1.0) => Err(Invalid::new(
                "fec residual",
                format!("must be in (0, 1) (got {residual})"),
            )),
            FecMode::Fixed(share) if !(share > 0.0 && share <= 2.0) => Err(Invalid::new(
                "fec share",
                format!("must be in (0, 2] (got {share})"),
            )),
            _ => Ok(()),
        }
    }
}

impl std::str::FromStr for FecMode {
    type Err = Invalid;
    /// `off`, `auto`, `auto:RESIDUAL` or a share such as `0.25`.
    fn from_str(s: &str) -> Result<Self, Invalid> {
        let m = match s {
            "off" => FecMode::Off,
            "auto" => FecMode::default(),
            _ => match s.strip_prefix("auto:") {
                Some(r) => FecMode::Auto {
                    residual: r.parse().map_err(|_| {
                        Invalid::new(
                            "fec residual",
                            format!("must be a number (got `{}`)", excerpt(r)),
                        )
                    })?,
                },
                None => FecMode::Fixed(s.parse().map_err(|_| {
                    Invalid::new(
                        "fec",
                        format!(
                            "must be off, auto, auto:RESIDUAL or a share like 0.25 (got `{}`)",
                            excerpt(s)
                        ),
                    )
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
pub const RESEND_FRAMES: usize = 16;
/// Most times one frame is sent again.
pub const MAX_RESENDS: u8 = 3;

/// A frame's fragments as sent, kept for NACKs.
struct SentFrame {
    header: Header,
    fragments: Vec<(u16, Vec<u8>)>,
    resends: u8,
}

/// What [`FrameSender::send`] sent of one frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameSent {
    /// Fragments.
    pub fragments: usize,
    /// Repair datagrams.
    pub repairs: usize,
    /// Bytes of repair payload.
    pub repair_bytes: usize,
}

/// The remote site's video sender (see the module docs).
pub struct FrameSender {
    fec: FecMode,
    protector: Protector,
    sent: VecDeque<SentFrame>,
    /// Loss and mean burst the repair is sized by.
    loss: (f64, f64),
}

impl FrameSender {
    /// A sender with repair `fec`, its loss estimate at [`PRIOR_LOSS`], bursts of 1.
    pub fn new(fec: FecMode) -> Self {
        FrameSender {
            fec,
            protector: Protector::new(),
            sent: VecDeque::with_capacity(RESEND_FRAMES + 1),
            loss: (PRIOR_LOSS, 1.0),
        }
    }

    /// The loss estimate the repair is sized by, and its mean burst.
    pub fn loss_estimate(&self) -> (f64, f64) {
        self.loss
    }

    /// Send the access unit `au` of frame `base.frame_id` (its time stamps in `base`): every
    /// fragment, then the repairs, each through `emit` as (header, payload). The frame is kept
    /// for NACKs.
    pub fn send<E: From<FecError>>(
        &mut self,
        base: Header,
        au: &[u8],
        keyframe: bool,
        mut emit: impl FnMut(Header, &[u8]) -> Result<(), E>,
    ) -> Result<FrameSent, E> {
        // With repair, even fragments: a repair shard is as long as the longest.
        let fragments = if self.fec == FecMode::Off {
            fragment_nal_aligned(au, MAX_PAYLOAD)
        } else {
            fragment_even(au, FEC_FRAGMENT)
        };
        let mut base = base;
        base.kind = Kind::Video;
        base.fragments = fragments.len() as u16;
        base.flags = if keyframe { FLAG_KEYFRAME } else { 0 };
        for (i, (flags, payload)) in fragments.iter().enumerate() {
            let mut vh = base;
            vh.fragment = i as u16;
            vh.flags |= flags;
            emit(vh, payload)?;
        }
        let k = fragments.len();
        let m = match self.fec {
            FecMode::Off => 0,
            FecMode::Auto { residual } => repair_count(k, self.loss.0, self.loss.1, residual),
            FecMode::Fixed(share) => ((k as f64 * share).ceil() as usize).max(1),
        };
        let mut done = FrameSent {
            fragments: k,
            ..Default::default()
        };
        if m > 0 {
            let refs: Vec<&[u8]> = fragments.iter().map(|(_, p)| p.as_slice()).collect();
            let repairs = self.protector.repairs(&refs, m)?;
            let count = repairs.len() as u16;
            for (j, r) in repairs.iter().enumerate() {
                let mut rh = base;
                rh.kind = Kind::Repair;
                rh.fragment = j as u16;
                rh.fragments = count;
                done.repairs += 1;
                done.repair_bytes += r.len();
                emit(rh, r)?;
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
        Ok(done)
    }

    /// Send again through `emit` the fragments of `frame_id` a NACK names (all of them for an
    /// empty list), if the frame is still kept and has not been sent again too often. Returns
    /// how many fragments went.
    pub fn resend<E>(
        &mut self,
        frame_id: u32,
        nack: &Nack,
        mut emit: impl FnMut(Header, &[u8]) -> Result<(), E>,
    ) -> Result<usize, E> {
        let Some(f) = self.sent.iter_mut().find(|f| f.header.frame_id == frame_id) else {
            return Ok(0);
        };
        if f.resends >= MAX_RESENDS {
            return Ok(0);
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
        let mut sent = 0;
        for j in wanted {
            let (flags, payload) = &f.fragments[j];
            let mut vh = f.header;
            vh.fragment = j as u16;
            vh.fragments = n as u16;
            vh.flags = f.header.flags | flags | FLAG_RETRANSMITTED;
            emit(vh, payload)?;
            sent += 1;
        }
        Ok(sent)
    }

    /// Fold a loss report into the estimate the repair is sized by: a report over too few
    /// datagrams (or too few losses, for the burst) to say much moves it less.
    pub fn take_report(&mut self, r: &LossReport) {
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
    }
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

/// How often a keyframe request is repeated while none comes, seconds.
pub const KEYFRAME_RETRY_S: f64 = 0.25;
/// How often the operator reports the video's loss, seconds.
pub const REPORT_INTERVAL_S: f64 = 0.25;
/// How long the newest frame must have been quiet before its gaps count as losses, seconds.
const NACK_QUIET_S: f64 = 0.002;
/// Time allowed beyond the round trip for a retransmission to be sent and arrive, seconds.
const NACK_MARGIN_S: f64 = 0.003;

/// The receiver's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceiverConfig {
    /// Frames per second (the default display deadline is one frame interval).
    pub fps: f64,
    /// Ask again for missing fragments when the round trip leaves time.
    pub nack: bool,
    /// How long after a frame's first datagram it may still be shown, seconds (default: one
    /// frame interval).
    pub nack_budget_s: Option<f64>,
    /// What follows a frame that never completed.
    pub recovery: Recovery,
}

/// What the receiver has done.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReceiverStats {
    /// Frames skipped: lost, undecodable, or passed over while waiting for a keyframe.
    pub skipped: u64,
    /// Frames decoded while the picture may still show a lost frame's damage
    /// ([`Recovery::Refresh`]).
    pub concealed: u64,
    /// The frame assembly: frames complete, repaired, completed by retransmission, lost.
    pub assembly: AssemblyStats,
    /// NACKs sent.
    pub nacks: u64,
    /// Loss reports sent.
    pub reports: u64,
    /// Keyframe requests sent.
    pub keyframe_requests: u64,
    /// Video datagrams (fragments and repairs) expected and lost, from their sequence numbers.
    pub video_datagrams: LossReport,
}

/// The operator site's video receiver (see the module docs). What it asks to send goes through
/// the caller's `emit(header, payload)`, which says whether the datagram went (nothing goes
/// before a session is established); only what went is counted.
pub struct FrameReceiver {
    config: ReceiverConfig,
    assembler: Assembler,
    meter: LossMeter,
    next_report: f64,
    nacked: BTreeMap<u32, f64>,
    concealing_until: Option<u32>,
    need_keyframe: bool,
    last_request: f64,
    stats: ReceiverStats,
    /// What earlier streams' assemblers and meters counted ([`FrameReceiver::restart`]).
    assembly_before: AssemblyStats,
    datagrams_before: LossReport,
}

impl FrameReceiver {
    /// A receiver with `config`; its first loss report is due at [`REPORT_INTERVAL_S`].
    pub fn new(config: ReceiverConfig) -> Self {
        FrameReceiver {
            config,
            assembler: Assembler::new(),
            meter: LossMeter::new(),
            next_report: REPORT_INTERVAL_S,
            nacked: BTreeMap::new(),
            concealing_until: None,
            need_keyframe: false,
            last_request: f64::NEG_INFINITY,
            stats: ReceiverStats::default(),
            assembly_before: AssemblyStats::default(),
            datagrams_before: LossReport::default(),
        }
    }

    /// A new stream begins (a new session: its frames are numbered from 0 again, its datagrams
    /// under new sequence numbers): what was being assembled, asked for and metered is dropped;
    /// the counts go on.
    pub fn restart(&mut self) {
        self.assembly_before = self.assembly_before + *self.assembler.stats();
        let m = self.meter.total();
        self.datagrams_before.expected += m.expected;
        self.datagrams_before.lost += m.lost;
        self.assembler = Assembler::new();
        self.meter = LossMeter::new();
        self.nacked.clear();
        self.concealing_until = None;
        self.need_keyframe = false;
        self.last_request = f64::NEG_INFINITY;
    }

    /// What it has done.
    pub fn stats(&self) -> &ReceiverStats {
        &self.stats
    }

    /// Whether it waits for a keyframe.
    pub fn needs_keyframe(&self) -> bool {
        self.need_keyframe
    }

    /// A video fragment or repair arrived at `t`. One that contradicts its frame is dropped
    /// (counted by the assembler); the frame may still complete from the rest.
    pub fn push(&mut self, t: f64, h: &Header, payload: Vec<u8>) {
        self.meter.observe(h.kind, h.sequence);
        let _ = self.assembler.push(t, h, payload);
    }

    /// Send a NACK for each frame that cannot complete, once per round trip `rtt` (seconds; none
    /// measured yet: no NACKs), when the retransmission can arrive before the frame's display
    /// deadline; hold the frame until then.
    pub fn ask_again<E>(
        &mut self,
        t: f64,
        rtt: Option<f64>,
        mut emit: impl FnMut(Header, &[u8]) -> Result<bool, E>,
    ) -> Result<(), E> {
        let Some(rtt) = rtt.filter(|_| self.config.nack) else {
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
            if emit(h, &nack.encode())? {
                self.stats.nacks += 1;
                self.nacked.insert(m.frame_id, t);
                self.assembler.hold(t, m.frame_id, deadline);
            }
        }
        Ok(())
    }

    /// The next frame to decode at `t`, in order, or None. Frames lost before it are counted and
    /// start the recovery ([`Recovery`]); while a keyframe is awaited, the frames that are not
    /// one are passed over (counted skipped).
    pub fn next<E>(
        &mut self,
        t: f64,
        mut emit: impl FnMut(Header, &[u8]) -> Result<bool, E>,
    ) -> Result<Option<Frame>, E> {
        while let Some(f) = self.assembler.pop(t) {
            let h = &f.header;
            let keyframe = h.flags & FLAG_KEYFRAME != 0;
            if f.skipped > 0 {
                // A frame was lost: what follows references it.
                self.stats.skipped += f.skipped as u64;
                if !keyframe {
                    match self.config.recovery {
                        Recovery::Keyframe => self.request_keyframe(t, &mut emit)?,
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
                continue;
            }
            return Ok(Some(f));
        }
        Ok(None)
    }

    /// The frame [`FrameReceiver::next`] gave (its header `h`) was decoded into a picture.
    pub fn decoded(&mut self, h: &Header) {
        if h.flags & FLAG_KEYFRAME != 0 {
            self.need_keyframe = false;
        }
        match self.concealing_until {
            Some(u) if h.frame_id <= u => self.stats.concealed += 1,
            Some(_) => self.concealing_until = None,
            None => {}
        }
    }

    /// The frame [`FrameReceiver::next`] gave could not be decoded: it is skipped and a keyframe
    /// asked for.
    pub fn undecodable<E>(
        &mut self,
        t: f64,
        mut emit: impl FnMut(Header, &[u8]) -> Result<bool, E>,
    ) -> Result<(), E> {
        self.stats.skipped += 1;
        self.request_keyframe(t, &mut emit)
    }

    /// The end of a tick at `t`: the assembly's counts, the loss report when one is due, and the
    /// keyframe request again while one is awaited.
    pub fn end_tick<E>(
        &mut self,
        t: f64,
        mut emit: impl FnMut(Header, &[u8]) -> Result<bool, E>,
    ) -> Result<(), E> {
        self.stats.assembly = self.assembly_before + *self.assembler.stats();
        if t + 1e-9 >= self.next_report {
            self.next_report += REPORT_INTERVAL_S;
            let b = self.assembler.take_bursts();
            let r = LossReport {
                followed: b.followed,
                again: b.again,
                ..self.meter.take()
            };
            if r.expected > 0 {
                self.stats.reports += emit(Header::new(Kind::Report), &r.encode())? as u64;
            }
            let (m, before) = (self.meter.total(), self.datagrams_before);
            let total = &mut self.stats.video_datagrams;
            *total = LossReport {
                followed: total.followed + b.followed,
                again: total.again + b.again,
                expected: before.expected + m.expected,
                lost: before.lost + m.lost,
            };
        }
        if self.need_keyframe {
            self.request_keyframe(t, &mut emit)?;
        }
        Ok(())
    }

    fn request_keyframe<E>(
        &mut self,
        t: f64,
        emit: &mut impl FnMut(Header, &[u8]) -> Result<bool, E>,
    ) -> Result<(), E> {
        self.need_keyframe = true;
        if t - self.last_request >= KEYFRAME_RETRY_S {
            self.last_request = t;
            self.stats.keyframe_requests += emit(Header::new(Kind::KeyframeRequest), &[])? as u64;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::fec::Assembler;
    use crate::rng::SplitMix as Rng;
    use std::convert::Infallible;

    /// An access unit of `n` bytes: NAL units of varied length behind start codes.
    fn access_unit(n: usize, seed: u64) -> Vec<u8> {
        let mut rng = Rng::new(seed);
        let mut au = Vec::with_capacity(n);
        while au.len() < n {
            au.extend_from_slice(&[0, 0, 0, 1]);
            let len = 200 + (rng.uniform() * 3000.0) as usize;
            au.extend((0..len).map(|_| 1 + (rng.uniform() * 254.0) as u8));
        }
        au.truncate(n);
        au
    }

    fn base(frame_id: u32) -> Header {
        let mut h = Header::new(Kind::Video);
        h.frame_id = frame_id;
        h.sim_time = frame_id as f64 / 24.0;
        h.state_id = 41 * frame_id as u64;
        h
    }

    /// Send one frame; the datagrams as they went.
    fn send(s: &mut FrameSender, id: u32, au: &[u8], key: bool) -> Vec<(Header, Vec<u8>)> {
        let mut out = Vec::new();
        let sent = s
            .send::<FecError>(base(id), au, key, |h, p| {
                out.push((h, p.to_vec()));
                Ok(())
            })
            .unwrap();
        assert_eq!(sent.fragments + sent.repairs, out.len());
        out
    }

    #[test]
    fn without_repair_a_frame_goes_as_nal_aligned_fragments_that_make_it_up() {
        let mut s = FrameSender::new(FecMode::Off);
        let au = access_unit(20_000, 1);
        let out = send(&mut s, 7, &au, true);
        assert!(out.len() >= 20_000 / MAX_PAYLOAD);
        let mut joined = Vec::new();
        for (i, (h, p)) in out.iter().enumerate() {
            assert_eq!(h.kind, Kind::Video);
            assert_eq!((h.frame_id, h.fragment as usize), (7, i));
            assert_eq!(h.fragments as usize, out.len());
            assert_eq!((h.sim_time, h.state_id), (7.0 / 24.0, 287));
            assert!(h.flags & FLAG_KEYFRAME != 0);
            assert!(p.len() <= MAX_PAYLOAD);
            joined.extend_from_slice(p);
        }
        assert_eq!(joined, au);
    }

    #[test]
    fn with_repair_a_frame_survives_the_loss_of_as_many_fragments_as_repairs() {
        let mut s = FrameSender::new(FecMode::Fixed(0.25));
        let au = access_unit(30_000, 2);
        let out = send(&mut s, 3, &au, false);
        let repairs: Vec<_> = out.iter().filter(|(h, _)| h.kind == Kind::Repair).collect();
        let k = out.len() - repairs.len();
        assert_eq!(repairs.len(), (k as f64 * 0.25).ceil() as usize);
        // Drop the first `m` fragments: the assembler rebuilds the frame from the repairs.
        let mut a = Assembler::new();
        for (h, p) in out.iter().skip(repairs.len()) {
            a.push(0.0, h, p.clone()).unwrap();
        }
        let f = a.pop(0.0).expect("the frame is rebuilt");
        assert!(f.repaired);
        assert_eq!(f.data, au);
        assert_eq!(f.header.frame_id, 3);
    }

    #[test]
    fn repair_follows_the_reported_loss() {
        let mut s = FrameSender::new(FecMode::default());
        let au = access_unit(30_000, 3);
        let count = |s: &mut FrameSender, id| {
            send(s, id, &au, false)
                .iter()
                .filter(|(h, _)| h.kind == Kind::Repair)
                .count()
        };
        let prior = count(&mut s, 0);
        assert_eq!(s.loss_estimate(), (PRIOR_LOSS, 1.0));
        // A report over nothing says nothing.
        s.take_report(&LossReport::default());
        assert_eq!(s.loss_estimate(), (PRIOR_LOSS, 1.0));
        // 20 % loss in bursts, reported again and again: the estimate and the repair rise.
        let r = LossReport {
            expected: 500,
            lost: 100,
            followed: 60,
            again: 40,
        };
        for _ in 0..10 {
            s.take_report(&r);
        }
        let (loss, burst) = s.loss_estimate();
        assert!((loss - 0.2).abs() < 0.01, "{loss}");
        assert!(burst > 2.0, "{burst}");
        assert!(count(&mut s, 1) > prior);
        // No loss: it falls back to nearly none.
        for _ in 0..20 {
            s.take_report(&LossReport {
                expected: 500,
                ..Default::default()
            });
        }
        assert!(s.loss_estimate().0 < 1e-3);
    }

    #[test]
    fn a_nack_is_answered_with_what_it_names_a_few_times_and_only_for_recent_frames() {
        let mut s = FrameSender::new(FecMode::Off);
        let au = access_unit(10_000, 4);
        let out = send(&mut s, 0, &au, false);
        let resend = |s: &mut FrameSender, id, missing: Vec<u16>| {
            let mut got = Vec::new();
            let n = s
                .resend::<Infallible>(id, &Nack { missing }, |h, p| {
                    got.push((h, p.to_vec()));
                    Ok(())
                })
                .unwrap();
            assert_eq!(n, got.len());
            got
        };
        let got = resend(&mut s, 0, vec![1, 3, 999]);
        assert_eq!(got.len(), 2, "fragment 999 does not exist");
        for (h, p) in &got {
            assert!(h.flags & FLAG_RETRANSMITTED != 0);
            assert_eq!(p, &out[h.fragment as usize].1);
            assert_eq!(h.fragments, out[0].0.fragments);
        }
        assert_eq!(
            resend(&mut s, 0, vec![]).len(),
            out.len(),
            "an empty list: all"
        );
        assert_eq!(resend(&mut s, 0, vec![0]).len(), 1);
        assert!(
            resend(&mut s, 0, vec![0]).is_empty(),
            "sent again {MAX_RESENDS} times"
        );
        assert!(resend(&mut s, 5, vec![0]).is_empty(), "never sent");
        for id in 1..=RESEND_FRAMES as u32 {
            send(&mut s, id, &au, false);
        }
        assert_eq!(resend(&mut s, RESEND_FRAMES as u32, vec![0]).len(), 1);
        assert!(resend(&mut s, 1, vec![]).len() == out.len());
        send(&mut s, 100, &au, false);
        assert!(resend(&mut s, 1, vec![]).is_empty(), "no longer kept");
    }
}
