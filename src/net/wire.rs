//! The wire format: every datagram between the operator site and the remote site.
//!
//! A datagram is at most [`MAX_DATAGRAM`] (1200) bytes: a 40-byte header, the payload, and a
//! 16-byte ChaCha20-Poly1305 tag. The header is authenticated as associated data and the payload
//! encrypted, under a pre-shared 32-byte session key; the 96-bit nonce is the sender's direction
//! byte, the kind, the stream and the sequence number, so no nonce repeats under one key. Header
//! fields, little-endian:
//!
//! | offset | size | field      | meaning                                                        |
//! |-------:|-----:|------------|----------------------------------------------------------------|
//! | 0      | 2    | magic      | 0x5754 ("TW")                                                   |
//! | 2      | 1    | version    | 1                                                               |
//! | 3      | 1    | kind       | 1 video fragment, 2 control (uplink), 3 feedback (downlink), 4 keyframe request, 5 twin state (downlink), 6 hello (uplink), 7 welcome (downlink), 8 repair (downlink), 9 NACK (uplink), 10 loss report (uplink) |
//! | 4      | 2    | stream     | stream id (several cameras or operators)                        |
//! | 6      | 2    | flags      | bit 0 keyframe, bit 1 the fragment continues a NAL unit, bit 2 retransmitted |
//! | 8      | 8    | sequence   | per sender, kind and stream, strictly increasing (repairs share the video fragments' count) |
//! | 16     | 4    | frame id   | video frame number (0 for other kinds)                          |
//! | 20     | 2    | fragment   | index of this fragment in its frame                             |
//! | 22     | 2    | fragments  | number of fragments of the frame (≥ 1)                          |
//! | 24     | 8    | sim time   | the sim time of the state the datagram shows or commands, s (f64) |
//! | 32     | 8    | state id   | id of that state (sim step)                                     |
//!
//! Hello and welcome are the session-start handshake (see `handshake.rs`): sealed under a key
//! derived from the pre-shared key, their sequence numbers start at a random value per process
//! (so that no nonce repeats across sessions under that key), and they are opened without the
//! replay window (their freshness comes from the random values they carry). Every other kind is
//! sealed under the session key the handshake derives.
//!
//! A receiver checks, in this order: length, magic, version, kind, fragment fields, then the tag,
//! then the sequence against a 64-entry replay window; a datagram failing any check is dropped and
//! counted by reason ([`Receiver::rejected`]), and its payload is never parsed. Parsing never
//! panics on any input (property-tested, and fuzzed: `fuzz/` compiles this file on its own, so
//! it must use nothing from the rest of the crate).

use chacha20poly1305::aead::{AeadInPlace, KeyInit};
use chacha20poly1305::{ChaCha20Poly1305, Key, Nonce, Tag};

/// Largest datagram, bytes (fits a 1280-byte IPv6 minimum MTU with room for IP and UDP headers).
pub const MAX_DATAGRAM: usize = 1200;
/// Header length, bytes.
pub const HEADER: usize = 40;
/// Authentication tag length, bytes.
pub const TAG: usize = 16;
/// Largest payload of one datagram, bytes.
pub const MAX_PAYLOAD: usize = MAX_DATAGRAM - HEADER - TAG;
const MAGIC: u16 = 0x5754;
/// The datagram format's version: 3 since the control carries the head's orientation and the
/// state the camera's (2: the gimbal angles).
const VERSION: u8 = 3;

/// Flag: the frame is a keyframe.
pub const FLAG_KEYFRAME: u16 = 1;
/// Flag: the fragment's payload continues a NAL unit begun in the previous fragment.
pub const FLAG_CONTINUES: u16 = 2;
/// Flag: the fragment is sent again, asked for by a [`Nack`].
pub const FLAG_RETRANSMITTED: u16 = 4;

/// What a datagram carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Kind {
    /// A fragment of an encoded video frame (downlink).
    Video = 1,
    /// Joint targets and buttons (uplink).
    Control = 2,
    /// Contacts, vibration, echoed time stamp (downlink).
    Feedback = 3,
    /// The receiver asks for a keyframe (uplink).
    KeyframeRequest = 4,
    /// The twin's state at a frame (downlink): what the frame with the same state id shows, as
    /// numbers (the whole display in state mode; telemetry and the scripted operator's view in
    /// full mode).
    State = 5,
    /// The operator starts a session: its random value ([`Hello`]) (uplink).
    Hello = 6,
    /// The remote answers a hello: the operator's random value echoed and its own ([`Welcome`])
    /// (downlink).
    Welcome = 7,
    /// A Reed–Solomon repair shard over a video frame's fragments (downlink; see
    /// `fec.rs` for its payload: the frame's source count, then the shard).
    Repair = 8,
    /// The operator asks for missing fragments of a frame again ([`Nack`]) (uplink).
    Nack = 9,
    /// The operator's count of video datagrams expected and lost since its last report
    /// ([`LossReport`]), from which the remote sizes its repair (uplink).
    Report = 10,
    /// The operator takes up a welcome: both random values, the remote's a cookie it can check
    /// without having kept anything (laid out as a [`Welcome`]) (uplink).
    Confirm = 11,
    /// What the remote has learned of how it differs from the model ([`ModelUpdate`]), for the
    /// operator's twin to adopt (downlink).
    Model = 12,
}

impl Kind {
    /// The kind whose sequence numbers this kind shares: a frame's repairs are numbered with its
    /// fragments, so that a receiver sees a run of losses across both as one run.
    pub fn counter(self) -> Kind {
        match self {
            Kind::Repair => Kind::Video,
            k => k,
        }
    }

    fn from_u8(v: u8) -> Option<Kind> {
        Some(match v {
            1 => Kind::Video,
            2 => Kind::Control,
            3 => Kind::Feedback,
            4 => Kind::KeyframeRequest,
            5 => Kind::State,
            6 => Kind::Hello,
            7 => Kind::Welcome,
            8 => Kind::Repair,
            9 => Kind::Nack,
            10 => Kind::Report,
            11 => Kind::Confirm,
            12 => Kind::Model,
            _ => return None,
        })
    }
}

/// A datagram's header.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Header {
    /// What it carries.
    pub kind: Kind,
    /// Stream id.
    pub stream: u16,
    /// Flags ([`FLAG_KEYFRAME`], [`FLAG_CONTINUES`]).
    pub flags: u16,
    /// Sequence number (set by the [`Sender`]).
    pub sequence: u64,
    /// Video frame number.
    pub frame_id: u32,
    /// Fragment index within the frame.
    pub fragment: u16,
    /// Fragments in the frame.
    pub fragments: u16,
    /// Sim time of the state shown or commanded, seconds.
    pub sim_time: f64,
    /// Id of that state.
    pub state_id: u64,
}

impl Header {
    /// A header of `kind` with every other field zero (one fragment).
    pub fn new(kind: Kind) -> Self {
        Header {
            kind,
            stream: 0,
            flags: 0,
            sequence: 0,
            frame_id: 0,
            fragment: 0,
            fragments: 1,
            sim_time: 0.0,
            state_id: 0,
        }
    }

    fn write(&self, out: &mut [u8]) {
        out[0..2].copy_from_slice(&MAGIC.to_le_bytes());
        out[2] = VERSION;
        out[3] = self.kind as u8;
        out[4..6].copy_from_slice(&self.stream.to_le_bytes());
        out[6..8].copy_from_slice(&self.flags.to_le_bytes());
        out[8..16].copy_from_slice(&self.sequence.to_le_bytes());
        out[16..20].copy_from_slice(&self.frame_id.to_le_bytes());
        out[20..22].copy_from_slice(&self.fragment.to_le_bytes());
        out[22..24].copy_from_slice(&self.fragments.to_le_bytes());
        out[24..32].copy_from_slice(&self.sim_time.to_le_bytes());
        out[32..40].copy_from_slice(&self.state_id.to_le_bytes());
    }
}

/// Why a datagram was rejected; each names the field at fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, thiserror::Error)]
#[non_exhaustive]
pub enum WireError {
    /// Shorter than a header and a tag, or longer than [`MAX_DATAGRAM`].
    #[error("datagram length {0} outside {min}..={MAX_DATAGRAM}", min = HEADER + TAG)]
    Length(usize),
    /// Field `magic` is not 0x5754.
    #[error("field `magic`: 0x{0:04x} is not a teletwin datagram")]
    Magic(u16),
    /// Field `version` unknown.
    #[error("field `version`: {0} is not supported (expected {VERSION})")]
    Version(u8),
    /// Field `kind` unknown.
    #[error("field `kind`: {0} is not a datagram kind")]
    Kind(u8),
    /// Fields `fragment` / `fragments` inconsistent.
    #[error("fields `fragment`/`fragments`: {0} of {1}")]
    Fragment(u16, u16),
    /// The tag does not authenticate the datagram under the session key.
    #[error("authentication failed (wrong key or altered datagram)")]
    Auth,
    /// Field `sequence` already seen or too old for the replay window.
    #[error("field `sequence`: {0} is a replay or too old")]
    Replay(u64),
    /// A payload does not fit one datagram.
    #[error("payload of {0} bytes exceeds {MAX_PAYLOAD}")]
    PayloadTooLong(usize),
    /// A payload's own fields are malformed.
    #[error("payload of kind {0:?}: {1}")]
    Payload(Kind, &'static str),
    /// A handshake datagram that authenticates but does not belong (a welcome answering no hello
    /// of ours, a hello sent to the operator).
    #[error("handshake: {0}")]
    Handshake(&'static str),
}

fn nonce(direction: u8, kind: Kind, stream: u16, sequence: u64) -> Nonce {
    let mut n = [0u8; 12];
    n[0] = direction;
    n[1] = kind as u8;
    n[2..4].copy_from_slice(&stream.to_le_bytes());
    n[4..12].copy_from_slice(&sequence.to_le_bytes());
    *Nonce::from_slice(&n)
}

/// Seals datagrams for one direction of a session.
pub struct Sender {
    cipher: ChaCha20Poly1305,
    direction: u8,
    next: std::collections::HashMap<(Kind, u16), u64>,
    first: u64,
}

impl Sender {
    /// A sender with the 32-byte session `key`; `direction` (0 uplink, 1 downlink) keeps the two
    /// directions' nonces apart.
    pub fn new(key: &[u8; 32], direction: u8) -> Self {
        Self::starting_at(key, direction, 1)
    }

    /// A sender whose sequence numbers start at `first` (≥ 1) for every kind and stream: a random
    /// start keeps the nonces of many processes apart under one long-lived key (the handshake's).
    pub fn starting_at(key: &[u8; 32], direction: u8, first: u64) -> Self {
        Sender {
            cipher: ChaCha20Poly1305::new(Key::from_slice(key)),
            direction,
            next: Default::default(),
            first: first.max(1),
        }
    }

    /// Seal `payload` under `header` (its sequence number is assigned here) into `out`.
    pub fn seal(
        &mut self,
        mut header: Header,
        payload: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<Header, WireError> {
        if payload.len() > MAX_PAYLOAD {
            return Err(WireError::PayloadTooLong(payload.len()));
        }
        let seq = self
            .next
            .entry((header.kind.counter(), header.stream))
            .or_insert(self.first);
        header.sequence = *seq;
        *seq = seq.wrapping_add(1).max(1);
        out.clear();
        out.resize(HEADER, 0);
        header.write(out);
        out.extend_from_slice(payload);
        let (head, body) = out.split_at_mut(HEADER);
        let tag = self
            .cipher
            .encrypt_in_place_detached(
                &nonce(self.direction, header.kind, header.stream, header.sequence),
                head,
                body,
            )
            .map_err(|_| WireError::Auth)?;
        out.extend_from_slice(&tag);
        Ok(header)
    }
}

/// Why datagrams were dropped, counted.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Rejected {
    /// By reason (the error's field, as in its message).
    pub by_reason: std::collections::BTreeMap<&'static str, u64>,
}

impl Rejected {
    /// Count one datagram rejected with `e`.
    pub fn count(&mut self, e: &WireError) {
        let key = match e {
            WireError::Length(_) => "length",
            WireError::Magic(_) => "magic",
            WireError::Version(_) => "version",
            WireError::Kind(_) => "kind",
            WireError::Fragment(..) => "fragment",
            WireError::Auth => "auth",
            WireError::Replay(_) => "replay",
            WireError::PayloadTooLong(_) => "payload",
            WireError::Payload(..) => "payload",
            WireError::Handshake(_) => "handshake",
        };
        *self.by_reason.entry(key).or_insert(0) += 1;
    }

    /// Total dropped.
    pub fn total(&self) -> u64 {
        self.by_reason.values().sum()
    }
}

/// A sliding replay window over the last 64 sequence numbers.
#[derive(Debug, Clone, Copy, Default)]
struct Window {
    highest: u64,
    seen: u64,
}

impl Window {
    /// Accept `seq` once; reject repeats and anything 64 or more behind the highest.
    fn accept(&mut self, seq: u64) -> bool {
        if seq == 0 {
            return false;
        }
        if seq > self.highest {
            let shift = seq - self.highest;
            self.seen = if shift >= 64 { 0 } else { self.seen << shift };
            self.seen |= 1;
            self.highest = seq;
            true
        } else {
            let back = self.highest - seq;
            if back >= 64 || self.seen & (1 << back) != 0 {
                false
            } else {
                self.seen |= 1 << back;
                true
            }
        }
    }
}

/// Opens datagrams of one direction: checks, authenticates, rejects replays.
pub struct Receiver {
    cipher: ChaCha20Poly1305,
    direction: u8,
    windows: std::collections::HashMap<(Kind, u16), Window>,
    windowed: bool,
    rejected: Rejected,
}

impl Receiver {
    /// A receiver with the session `key` for datagrams sent in `direction`.
    pub fn new(key: &[u8; 32], direction: u8) -> Self {
        Receiver {
            cipher: ChaCha20Poly1305::new(Key::from_slice(key)),
            direction,
            windows: Default::default(),
            windowed: true,
            rejected: Rejected::default(),
        }
    }

    /// A receiver without the replay window, for the handshake's datagrams: their sequence
    /// numbers start at random, and their freshness is the handshake's to check.
    pub fn unwindowed(key: &[u8; 32], direction: u8) -> Self {
        Receiver {
            windowed: false,
            ..Self::new(key, direction)
        }
    }

    /// Check and open `datagram`; returns its header and decrypted payload. A rejected datagram
    /// is counted and its error returned.
    pub fn open(&mut self, datagram: &[u8]) -> Result<(Header, Vec<u8>), WireError> {
        let r = self.try_open(datagram);
        if let Err(e) = &r {
            self.rejected.count(e);
        }
        r
    }

    /// Datagrams dropped so far, by reason.
    pub fn rejected(&self) -> &Rejected {
        &self.rejected
    }

    /// As [`Receiver::open`], without counting a rejection (for a caller that tries several
    /// keys and counts once).
    pub fn try_open(&mut self, d: &[u8]) -> Result<(Header, Vec<u8>), WireError> {
        let header = parse_header(d)?;
        let (head, rest) = d.split_at(HEADER);
        let (body, tag) = rest.split_at(rest.len() - TAG);
        let mut payload = body.to_vec();
        self.cipher
            .decrypt_in_place_detached(
                &nonce(self.direction, header.kind, header.stream, header.sequence),
                head,
                &mut payload,
                Tag::from_slice(tag),
            )
            .map_err(|_| WireError::Auth)?;
        if self.windowed
            && !self
                .windows
                .entry((header.kind, header.stream))
                .or_default()
                .accept(header.sequence)
        {
            return Err(WireError::Replay(header.sequence));
        }
        Ok((header, payload))
    }
}

/// Parse and check a datagram's header fields (no authentication).
pub fn parse_header(d: &[u8]) -> Result<Header, WireError> {
    if d.len() < HEADER + TAG || d.len() > MAX_DATAGRAM {
        return Err(WireError::Length(d.len()));
    }
    let u16_at = |o: usize| u16::from_le_bytes([d[o], d[o + 1]]);
    let u64_at = |o: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&d[o..o + 8]);
        u64::from_le_bytes(b)
    };
    let magic = u16_at(0);
    if magic != MAGIC {
        return Err(WireError::Magic(magic));
    }
    if d[2] != VERSION {
        return Err(WireError::Version(d[2]));
    }
    let kind = Kind::from_u8(d[3]).ok_or(WireError::Kind(d[3]))?;
    let fragment = u16_at(20);
    let fragments = u16_at(22);
    if fragments == 0 || fragment >= fragments {
        return Err(WireError::Fragment(fragment, fragments));
    }
    Ok(Header {
        kind,
        stream: u16_at(4),
        flags: u16_at(6),
        sequence: u64_at(8),
        frame_id: u32::from_le_bytes([d[16], d[17], d[18], d[19]]),
        fragment,
        fragments,
        sim_time: f64::from_bits(u64_at(24)),
        state_id: u64_at(32),
    })
}

/// The little-endian f64 at `o` in `b` (the caller has checked the length).
fn f64_at(b: &[u8], o: usize) -> f64 {
    let mut x = [0u8; 8];
    x.copy_from_slice(&b[o..o + 8]);
    f64::from_le_bytes(x)
}

/// The uplink's control message.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Control {
    /// Joint targets (the predicted Omni angles), radians.
    pub joints: [f64; 3],
    /// The stylus's gimbal angles as last read (not predicted), radians: a Cartesian scene may
    /// turn the end-effector by them ([`crate::sim::drive`]).
    pub gimbal: [f64; 3],
    /// Buttons.
    pub buttons: u32,
    /// The operator's time stamp, seconds (echoed in feedback to measure the round trip).
    pub operator_t: f64,
    /// Where the head-tracked camera should look (the head as predicted a round trip ahead):
    /// a unit quaternion `[w, x, y, z]` turning the camera from its rest, in the camera's frame
    /// (x right, y up, z backward); None for a fixed camera (sent as four zeros).
    pub head: Option<[f64; 4]>,
}

/// Write an optional unit quaternion as four f64 (zeros for none).
fn put_quaternion(b: &mut Vec<u8>, q: Option<[f64; 4]>) {
    for v in q.unwrap_or([0.0; 4]) {
        b.extend_from_slice(&v.to_le_bytes());
    }
}

/// Read the optional unit quaternion at `o`: four zeros are none; anything else must be finite
/// and of norm 1 within 1e-6, and is renormalised.
fn quaternion_at(b: &[u8], o: usize, kind: Kind) -> Result<Option<[f64; 4]>, WireError> {
    let q = [
        f64_at(b, o),
        f64_at(b, o + 8),
        f64_at(b, o + 16),
        f64_at(b, o + 24),
    ];
    if q == [0.0; 4] {
        return Ok(None);
    }
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !(n.is_finite() && (n - 1.0).abs() <= 1e-6) {
        return Err(WireError::Payload(
            kind,
            "orientation is not a unit quaternion",
        ));
    }
    Ok(Some(q.map(|v| v / n)))
}

impl Control {
    /// Encoded length, bytes.
    pub const LEN: usize = 6 * 8 + 4 + 8 + 4 * 8;

    /// Encode.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(Self::LEN);
        for j in self.joints.iter().chain(&self.gimbal) {
            b.extend_from_slice(&j.to_le_bytes());
        }
        b.extend_from_slice(&self.buttons.to_le_bytes());
        b.extend_from_slice(&self.operator_t.to_le_bytes());
        put_quaternion(&mut b, self.head);
        b
    }

    /// Decode, rejecting a wrong length, non-finite values or a head that is not a rotation.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != Self::LEN {
            return Err(WireError::Payload(Kind::Control, "length is not 92 bytes"));
        }
        let f = |o| f64_at(b, o);
        let c = Control {
            joints: [f(0), f(8), f(16)],
            gimbal: [f(24), f(32), f(40)],
            buttons: u32::from_le_bytes([b[48], b[49], b[50], b[51]]),
            operator_t: f(52),
            head: quaternion_at(b, 60, Kind::Control)?,
        };
        if c.joints
            .iter()
            .chain(&c.gimbal)
            .chain([&c.operator_t])
            .any(|v| !v.is_finite())
        {
            return Err(WireError::Payload(
                Kind::Control,
                "non-finite joint target, gimbal angle or time stamp",
            ));
        }
        Ok(c)
    }
}

/// The downlink's feedback message: what the operator's hand should feel, and the echo that
/// measures the round trip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feedback {
    /// Whether each finger touches the object.
    pub touching: [bool; 2],
    /// Each finger's normal force on the object, newtons.
    pub force_n: [f64; 2],
    /// Whether the object is grasped.
    pub grasped: bool,
    /// The newest control message's operator time stamp the remote site has applied, seconds.
    pub echo_operator_t: f64,
}

impl Feedback {
    /// Encoded length, bytes.
    pub const LEN: usize = 1 + 2 * 8 + 8;

    /// Encode: a flag byte (bit 0, 1 finger contacts, bit 2 grasped), the forces, the echo.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(Self::LEN);
        b.push(self.touching[0] as u8 | (self.touching[1] as u8) << 1 | (self.grasped as u8) << 2);
        for f in self.force_n {
            b.extend_from_slice(&f.to_le_bytes());
        }
        b.extend_from_slice(&self.echo_operator_t.to_le_bytes());
        b
    }

    /// Decode, rejecting a wrong length, unknown flag bits, negative or non-finite values.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != Self::LEN {
            return Err(WireError::Payload(Kind::Feedback, "length is not 25 bytes"));
        }
        if b[0] & !0b111 != 0 {
            return Err(WireError::Payload(Kind::Feedback, "unknown flag bits"));
        }
        let f = |o| f64_at(b, o);
        let fb = Feedback {
            touching: [b[0] & 1 != 0, b[0] & 2 != 0],
            grasped: b[0] & 4 != 0,
            force_n: [f(1), f(9)],
            echo_operator_t: f(17),
        };
        if fb.force_n.iter().any(|v| !(v.is_finite() && *v >= 0.0))
            || !fb.echo_operator_t.is_finite()
        {
            return Err(WireError::Payload(
                Kind::Feedback,
                "negative or non-finite force, or non-finite echo",
            ));
        }
        Ok(fb)
    }
}

/// The downlink's state message: the twin as a frame shows it (the header's sim time and state
/// id say when).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateFrame {
    /// The arm in the operator's view, radians: its three mapped joint angles, or for a
    /// Cartesian scene the hand angles that ask for where its end-effector is
    /// ([`crate::sim::drive::Drive::view`]).
    pub arm_q: [f64; 3],
    /// The gripper's finger joint position, metres.
    pub gripper_q: f64,
    /// Whether the object is grasped.
    pub grasped: bool,
    /// The object's position, metres.
    pub object_m: [f64; 3],
    /// The operator time stamp of the newest control applied to this state, seconds: the
    /// operator subtracts it from the display time to get the glass-to-glass latency.
    pub applied_operator_t: f64,
    /// Sim time from when that control was applied to this state, seconds (≥ 0): the state is
    /// what that control had done after this long, which the operator's own twin can be
    /// compared with (its state that long after it applied the same control).
    pub since_applied_s: f64,
    /// The orientation the frame was rendered at, for a camera that turns (a unit quaternion
    /// `[w, x, y, z]` from the camera's rest, in its frame, as [`Control::head`]); None for a
    /// fixed camera.
    pub camera: Option<[f64; 4]>,
}

impl StateFrame {
    /// Encoded length, bytes.
    pub const LEN: usize = 1 + 9 * 8 + 4 * 8;

    /// Encode: a flag byte (bit 0 grasped), the arm angles, the gripper, the object position,
    /// the applied control's time stamp, the time since it was applied, the camera's
    /// orientation (four zeros for a fixed camera).
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(Self::LEN);
        b.push(self.grasped as u8);
        for v in self
            .arm_q
            .iter()
            .chain([&self.gripper_q])
            .chain(&self.object_m)
            .chain([&self.applied_operator_t, &self.since_applied_s])
        {
            b.extend_from_slice(&v.to_le_bytes());
        }
        put_quaternion(&mut b, self.camera);
        b
    }

    /// Decode, rejecting a wrong length, unknown flag bits or non-finite values.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != Self::LEN {
            return Err(WireError::Payload(Kind::State, "length is not 105 bytes"));
        }
        if b[0] & !1 != 0 {
            return Err(WireError::Payload(Kind::State, "unknown flag bits"));
        }
        let f = |o| f64_at(b, o);
        let s = StateFrame {
            grasped: b[0] & 1 != 0,
            arm_q: [f(1), f(9), f(17)],
            gripper_q: f(25),
            object_m: [f(33), f(41), f(49)],
            applied_operator_t: f(57),
            since_applied_s: f(65),
            camera: quaternion_at(b, 73, Kind::State)?,
        };
        if s.arm_q
            .iter()
            .chain([&s.gripper_q])
            .chain(&s.object_m)
            .chain([&s.applied_operator_t, &s.since_applied_s])
            .any(|v| !v.is_finite())
        {
            return Err(WireError::Payload(Kind::State, "non-finite value"));
        }
        if s.since_applied_s < 0.0 {
            return Err(WireError::Payload(
                Kind::State,
                "negative time since applied",
            ));
        }
        Ok(s)
    }
}

/// Most arm joints a [`ModelUpdate`] carries.
pub const MODEL_MAX_JOINTS: usize = 16;

/// What the remote has measured of its own departure from the model, at rest
/// (the session's `estimate` module): the operator's twin adopts it as its model's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelUpdate {
    /// Numbered from 1 by the remote, a new number for each new estimate: a repeat (it is sent
    /// again, for loss) or an older one overtaken on the way is not adopted twice.
    pub seq: u32,
    /// The instant the estimate describes: the newest control applied then (operator time;
    /// negative before the remote had applied any: the start, which both twins share) ...
    pub applied_operator_t: f64,
    /// ... and the sim time from its application to that instant, seconds (≥ 0), as in a
    /// [`StateFrame`].
    pub since_applied_s: f64,
    /// The arm at rest: per arm joint (the scene's order), where it is seen to be less where it
    /// was told to go, radians (the calibration and the servo's sag together). Empty: no arm
    /// estimate.
    pub rest_offset_rad: Vec<f64>,
    /// Per arm joint, where it is seen to be less what its encoder reads, radians (the
    /// calibration alone); the same length as `rest_offset_rad`.
    pub calibration_rad: Vec<f64>,
    /// The object at rest on its own (not held): its position, metres. None: no object estimate.
    pub object_m: Option<[f64; 3]>,
}

impl ModelUpdate {
    /// Encode: the sequence number, a flag byte (bit 0: an object estimate), the instant, the
    /// joint count, the rest offsets and calibrations, the object's position (zeros without).
    pub fn encode(&self) -> Vec<u8> {
        let n = self.rest_offset_rad.len().min(MODEL_MAX_JOINTS);
        let mut b = Vec::with_capacity(4 + 1 + 16 + 1 + 16 * n + 24);
        b.extend_from_slice(&self.seq.to_le_bytes());
        b.push(self.object_m.is_some() as u8);
        b.extend_from_slice(&self.applied_operator_t.to_le_bytes());
        b.extend_from_slice(&self.since_applied_s.to_le_bytes());
        b.push(n as u8);
        let zeros = std::iter::repeat(&0.0);
        for v in self.rest_offset_rad[..n]
            .iter()
            .chain(self.calibration_rad.iter().chain(zeros.clone()).take(n))
            .chain(self.object_m.as_ref().map_or([0.0; 3].iter(), |o| o.iter()))
        {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    /// Decode, rejecting a wrong length, unknown flag bits, too many joints or non-finite values.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        let bad = |why| Err(WireError::Payload(Kind::Model, why));
        if b.len() < 22 {
            return bad("shorter than its fixed part");
        }
        let n = b[21] as usize;
        if n > MODEL_MAX_JOINTS {
            return bad("more joints than a model update carries");
        }
        if b.len() != 22 + 16 * n + 24 {
            return bad("length does not match its joint count");
        }
        if b[4] & !1 != 0 {
            return bad("unknown flag bits");
        }
        let f = |o| f64_at(b, o);
        let values: Vec<f64> = (0..2 * n + 3).map(|i| f(22 + 8 * i)).collect();
        let (applied_operator_t, since_applied_s) = (f(5), f(13));
        if values
            .iter()
            .chain([&applied_operator_t, &since_applied_s])
            .any(|v| !v.is_finite())
        {
            return bad("non-finite value");
        }
        if since_applied_s < 0.0 {
            return bad("negative time since applied");
        }
        Ok(ModelUpdate {
            seq: u32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            applied_operator_t,
            since_applied_s,
            rest_offset_rad: values[..n].to_vec(),
            calibration_rad: values[n..2 * n].to_vec(),
            object_m: (b[4] & 1 != 0)
                .then(|| [values[2 * n], values[2 * n + 1], values[2 * n + 2]]),
        })
    }
}

/// Bytes of a handshake random value.
pub const RANDOM_LEN: usize = 16;

/// The operator's hello: a fresh random value, padded so that the welcome answering it is never
/// larger (the remote cannot be used to amplify traffic towards a forged source).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hello {
    /// The operator's random value for this session.
    pub operator_random: [u8; RANDOM_LEN],
}

impl Hello {
    /// Encoded length, bytes: the random value and zero padding.
    pub const LEN: usize = 64;

    /// Encode.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = vec![0u8; Self::LEN];
        b[..RANDOM_LEN].copy_from_slice(&self.operator_random);
        b
    }

    /// Decode, rejecting a wrong length or padding that is not zero.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != Self::LEN {
            return Err(WireError::Payload(Kind::Hello, "length is not 64 bytes"));
        }
        if b[RANDOM_LEN..].iter().any(|&x| x != 0) {
            return Err(WireError::Payload(Kind::Hello, "padding is not zero"));
        }
        let mut operator_random = [0u8; RANDOM_LEN];
        operator_random.copy_from_slice(&b[..RANDOM_LEN]);
        Ok(Hello { operator_random })
    }
}

/// The remote's welcome: the hello's random value echoed (so a replayed welcome answers no hello
/// of a new operator) and the remote's own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Welcome {
    /// The random value of the hello answered.
    pub operator_random: [u8; RANDOM_LEN],
    /// The remote's random value for this session.
    pub remote_random: [u8; RANDOM_LEN],
}

impl Welcome {
    /// Encoded length, bytes.
    pub const LEN: usize = 2 * RANDOM_LEN;

    /// Encode.
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(Self::LEN);
        b.extend_from_slice(&self.operator_random);
        b.extend_from_slice(&self.remote_random);
        b
    }

    /// Decode, rejecting a wrong length.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        Self::decode_as(b, Kind::Welcome)
    }

    /// Decode the same layout carried by `kind` (a [`Kind::Confirm`] echoes both values), an
    /// error naming that kind.
    pub fn decode_as(b: &[u8], kind: Kind) -> Result<Self, WireError> {
        if b.len() != Self::LEN {
            return Err(WireError::Payload(kind, "length is not 32 bytes"));
        }
        let mut w = Welcome {
            operator_random: [0; RANDOM_LEN],
            remote_random: [0; RANDOM_LEN],
        };
        w.operator_random.copy_from_slice(&b[..RANDOM_LEN]);
        w.remote_random.copy_from_slice(&b[RANDOM_LEN..]);
        Ok(w)
    }
}

/// Split an HEVC access unit (Annex B byte stream) into datagram payloads of at most `max` bytes
/// (clamped to 1..=[`MAX_PAYLOAD`]; with forward error correction a little less than a payload,
/// so that a repair shard still fits one), cutting only at NAL-unit boundaries (start codes) where
/// the units fit; a NAL unit longer than a payload is carried in consecutive fragments flagged
/// [`FLAG_CONTINUES`]. Returns (flags, payload) per fragment.
pub fn fragment_nal_aligned(access_unit: &[u8], max: usize) -> Vec<(u16, Vec<u8>)> {
    let max = max.clamp(1, MAX_PAYLOAD);
    // NAL units with their start codes, as byte ranges.
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= access_unit.len() {
        if access_unit[i] == 0 && access_unit[i + 1] == 0 && access_unit[i + 2] == 1 {
            let s = if i > 0 && access_unit[i - 1] == 0 {
                i - 1
            } else {
                i
            };
            starts.push(s);
            i += 3;
        } else {
            i += 1;
        }
    }
    if starts.first() != Some(&0) {
        starts.insert(0, 0);
    }
    let mut units: Vec<&[u8]> = Vec::new();
    for (k, &s) in starts.iter().enumerate() {
        let e = starts.get(k + 1).copied().unwrap_or(access_unit.len());
        if e > s {
            units.push(&access_unit[s..e]);
        }
    }
    let mut out: Vec<(u16, Vec<u8>)> = Vec::new();
    let mut cur: Vec<u8> = Vec::new();
    for u in units {
        if u.len() > max {
            if !cur.is_empty() {
                out.push((0, std::mem::take(&mut cur)));
            }
            for (k, chunk) in u.chunks(max).enumerate() {
                out.push((if k > 0 { FLAG_CONTINUES } else { 0 }, chunk.to_vec()));
            }
        } else {
            if cur.len() + u.len() > max {
                out.push((0, std::mem::take(&mut cur)));
            }
            cur.extend_from_slice(u);
        }
    }
    if !cur.is_empty() || out.is_empty() {
        out.push((0, cur));
    }
    out
}

/// Split an access unit into the fewest fragments of at most `max` bytes (clamped to
/// 1..=[`MAX_PAYLOAD`]), all of one size but the last, which is at most one byte shorter: with
/// forward error correction a repair shard is as long as the frame's longest fragment, so even
/// fragments make the least repair. A fragment that does not begin at a start code is flagged
/// [`FLAG_CONTINUES`]. Returns (flags, payload) per fragment.
pub fn fragment_even(access_unit: &[u8], max: usize) -> Vec<(u16, Vec<u8>)> {
    let max = max.clamp(1, MAX_PAYLOAD);
    let k = access_unit.len().div_ceil(max).max(1);
    let size = access_unit.len().div_ceil(k).max(1);
    let starts = |p: &[u8]| p.starts_with(&[0, 0, 1]) || p.starts_with(&[0, 0, 0, 1]);
    let mut out: Vec<(u16, Vec<u8>)> = access_unit
        .chunks(size)
        .map(|c| (if starts(c) { 0 } else { FLAG_CONTINUES }, c.to_vec()))
        .collect();
    if out.is_empty() {
        out.push((0, Vec::new()));
    }
    out[0].0 = 0;
    out
}

/// Most fragment indices one NACK names.
pub const MAX_NACKED: usize = 256;

/// A retransmission request: the fragments of the frame named in the header's `frame_id` that
/// the operator misses. Payload: the count (u16), then that many fragment indices (u16 each); a
/// count of 0 asks for the whole frame (none of it arrived, so its fragment count is unknown).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Nack {
    /// Missing fragment indices, ascending (empty: the whole frame).
    pub missing: Vec<u16>,
}

impl Nack {
    /// Its payload bytes.
    pub fn encode(&self) -> Vec<u8> {
        let n = self.missing.len().min(MAX_NACKED);
        let mut b = Vec::with_capacity(2 + 2 * n);
        b.extend_from_slice(&(n as u16).to_le_bytes());
        for i in &self.missing[..n] {
            b.extend_from_slice(&i.to_le_bytes());
        }
        b
    }

    /// Parse a payload.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() < 2 {
            return Err(WireError::Payload(Kind::Nack, "shorter than its count"));
        }
        let n = u16::from_le_bytes([b[0], b[1]]) as usize;
        if n > MAX_NACKED {
            return Err(WireError::Payload(Kind::Nack, "more than 256 indices"));
        }
        if b.len() != 2 + 2 * n {
            return Err(WireError::Payload(
                Kind::Nack,
                "length is not 2 + 2·count bytes",
            ));
        }
        let missing: Vec<u16> = b[2..]
            .chunks_exact(2)
            .map(|c| u16::from_le_bytes([c[0], c[1]]))
            .collect();
        if missing.windows(2).any(|w| w[1] <= w[0]) {
            return Err(WireError::Payload(Kind::Nack, "indices not ascending"));
        }
        Ok(Nack { missing })
    }
}

/// The operator's loss report over the video datagrams (fragments and repairs) since its last
/// one: how many the sequence numbers say were sent and how many of those never came; and, within
/// the frames given since, how many lost datagrams had a next one in their frame (`followed`)
/// and how often that next one was lost too (`again`), from which the mean run of losses follows.
/// Payload: the four counts, u32 each (16 bytes); `lost ≤ expected` and `again ≤ followed`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LossReport {
    /// Datagrams expected (sequence numbers spanned).
    pub expected: u32,
    /// Of which lost.
    pub lost: u32,
    /// Lost datagrams with a next datagram in their frame.
    pub followed: u32,
    /// Of which the next was lost too.
    pub again: u32,
}

impl LossReport {
    /// Its payload bytes (16).
    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(16);
        for v in [self.expected, self.lost, self.followed, self.again] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    /// Parse a payload.
    pub fn decode(b: &[u8]) -> Result<Self, WireError> {
        if b.len() != 16 {
            return Err(WireError::Payload(Kind::Report, "length is not 16 bytes"));
        }
        let at = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
        let r = LossReport {
            expected: at(0),
            lost: at(4),
            followed: at(8),
            again: at(12),
        };
        if r.lost > r.expected || r.again > r.followed {
            return Err(WireError::Payload(
                Kind::Report,
                "lost exceeds expected, or again exceeds followed",
            ));
        }
        Ok(r)
    }

    /// The share lost (0 when nothing was expected).
    pub fn loss(&self) -> f64 {
        if self.expected == 0 {
            0.0
        } else {
            self.lost as f64 / self.expected as f64
        }
    }

    /// The mean run of consecutive losses within frames, `1 / P(a run ends)` (None without a
    /// lost datagram that had a next one).
    pub fn mean_burst(&self) -> Option<f64> {
        (self.followed > 0)
            .then(|| self.followed as f64 / (self.followed - self.again).max(1) as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const KEY: [u8; 32] = [7; 32];

    #[test]
    fn control_round_trip_tamper_and_replay() {
        let mut tx = Sender::new(&KEY, 0);
        let mut rx = Receiver::new(&KEY, 0);
        let c = Control {
            joints: [0.1, -0.2, 0.3],
            gimbal: [0.4, -0.5, 0.6],
            buttons: 1,
            operator_t: 12.5,
            head: Some([0.5f64.sqrt(), 0.0, 0.5f64.sqrt(), 0.0]),
        };
        let mut d = Vec::new();
        let mut h = Header::new(Kind::Control);
        h.sim_time = 1.25;
        tx.seal(h, &c.encode(), &mut d).unwrap();
        assert!(d.len() <= MAX_DATAGRAM);
        let (hh, p) = rx.open(&d).unwrap();
        assert_eq!(
            (hh.kind, hh.sequence, hh.sim_time),
            (Kind::Control, 1, 1.25)
        );
        assert_eq!(Control::decode(&p).unwrap(), c);
        // The same datagram again: a replay.
        assert_eq!(rx.open(&d).unwrap_err(), WireError::Replay(1));
        // Any altered byte fails authentication (or an earlier check), never parses.
        for i in 0..d.len() {
            let mut bad = d.clone();
            bad[i] ^= 0x40;
            assert!(rx.open(&bad).is_err(), "byte {i}");
        }
        // The wrong key, or the other direction's nonces: authentication fails.
        let mut other = Receiver::new(&[8; 32], 0);
        let mut d2 = Vec::new();
        tx.seal(h, &c.encode(), &mut d2).unwrap();
        assert_eq!(other.open(&d2).unwrap_err(), WireError::Auth);
        let mut wrong_dir = Receiver::new(&KEY, 1);
        assert_eq!(wrong_dir.open(&d2).unwrap_err(), WireError::Auth);
        assert!(rx.rejected().by_reason["replay"] == 1 && rx.rejected().total() >= 2);
    }

    #[test]
    fn feedback_round_trip_and_bad_payloads() {
        let fb = Feedback {
            touching: [true, false],
            force_n: [3.5, 0.0],
            grasped: false,
            echo_operator_t: 2.25,
        };
        assert_eq!(Feedback::decode(&fb.encode()).unwrap(), fb);
        let mut bad = fb.encode();
        bad[0] |= 0x80;
        assert!(Feedback::decode(&bad)
            .unwrap_err()
            .to_string()
            .contains("unknown flag bits"));
        let neg = Feedback {
            force_n: [-1.0, 0.0],
            ..fb
        };
        assert!(Feedback::decode(&neg.encode()).is_err());
        assert!(Feedback::decode(&[0u8; 3]).is_err());
        let c = Control {
            joints: [f64::NAN, 0.0, 0.0],
            gimbal: [0.0; 3],
            buttons: 0,
            operator_t: 0.0,
            head: None,
        };
        assert!(Control::decode(&c.encode()).is_err());
        let c = Control {
            joints: [0.0; 3],
            gimbal: [0.0, f64::INFINITY, 0.0],
            buttons: 0,
            operator_t: 0.0,
            head: None,
        };
        assert!(Control::decode(&c.encode()).is_err());
        // A head that is not a rotation: refused, whatever its values.
        let c = Control {
            gimbal: [0.0; 3],
            ..c
        };
        for q in [
            [2.0, 0.0, 0.0, 0.0],
            [f64::NAN, 0.0, 0.0, 0.0],
            [0.5, 0.5, 0.5, 0.4],
            [0.0, 0.0, 1e-9, 0.0],
        ] {
            let bad = Control { head: Some(q), ..c };
            let e = Control::decode(&bad.encode()).unwrap_err();
            assert!(e.to_string().contains("unit quaternion"), "{q:?}: {e}");
        }
        let none = Control { head: None, ..c };
        assert_eq!(Control::decode(&none.encode()).unwrap().head, None);
    }

    #[test]
    fn model_update_round_trip_and_bad_payloads() {
        let u = ModelUpdate {
            seq: 7,
            applied_operator_t: 3.25,
            since_applied_s: 0.4,
            rest_offset_rad: vec![0.01, -0.02, 0.003],
            calibration_rad: vec![0.009, -0.017, 0.0],
            object_m: Some([0.5, -0.1, 0.025]),
        };
        let b = u.encode();
        assert_eq!(ModelUpdate::decode(&b).unwrap(), u);
        let none = ModelUpdate {
            object_m: None,
            rest_offset_rad: Vec::new(),
            calibration_rad: Vec::new(),
            ..u.clone()
        };
        assert_eq!(ModelUpdate::decode(&none.encode()).unwrap(), none);
        // Cut short, a joint count that does not match, unknown flags, NaN, negative age.
        assert!(ModelUpdate::decode(&b[..b.len() - 1]).is_err());
        assert!(ModelUpdate::decode(&b[..10]).is_err());
        let mut more = b.clone();
        more[21] = 4;
        assert!(ModelUpdate::decode(&more).is_err());
        let mut many = b.clone();
        many[21] = 200;
        assert!(ModelUpdate::decode(&many).is_err());
        let mut flags = b.clone();
        flags[4] |= 2;
        assert!(ModelUpdate::decode(&flags).is_err());
        let nan = ModelUpdate {
            rest_offset_rad: vec![f64::NAN, 0.0, 0.0],
            ..u.clone()
        };
        assert!(ModelUpdate::decode(&nan.encode()).is_err());
        let past = ModelUpdate {
            since_applied_s: -1.0,
            ..u
        };
        assert!(ModelUpdate::decode(&past.encode()).is_err());
        assert_eq!(Kind::from_u8(12), Some(Kind::Model));
    }

    #[test]
    fn state_round_trip_and_bad_payloads() {
        let s = StateFrame {
            arm_q: [0.1, -0.2, 1.5],
            gripper_q: 0.017,
            grasped: true,
            object_m: [0.25, 0.0, 0.02],
            applied_operator_t: 3.5,
            since_applied_s: 0.02,
            camera: Some([0.0, 0.0, 0.0, 1.0]),
        };
        assert_eq!(StateFrame::decode(&s.encode()).unwrap(), s);
        let fixed = StateFrame { camera: None, ..s };
        assert_eq!(StateFrame::decode(&fixed.encode()).unwrap(), fixed);
        let skew = StateFrame {
            camera: Some([0.9, 0.0, 0.0, 0.0]),
            ..s
        };
        assert!(StateFrame::decode(&skew.encode()).is_err());
        let back = StateFrame {
            since_applied_s: -0.001,
            ..s
        };
        assert!(StateFrame::decode(&back.encode()).is_err());
        let mut bad = s.encode();
        bad[0] = 2;
        assert!(StateFrame::decode(&bad).is_err());
        let nan = StateFrame {
            gripper_q: f64::NAN,
            ..s
        };
        assert!(StateFrame::decode(&nan.encode()).is_err());
        assert!(StateFrame::decode(&s.encode()[1..]).is_err());
    }

    #[test]
    fn replay_window_accepts_reordering_within_64() {
        let mut w = Window::default();
        assert!(w.accept(10) && w.accept(5) && !w.accept(5) && w.accept(100));
        assert!(!w.accept(36) && w.accept(37) && !w.accept(37));
    }

    #[test]
    fn handshake_payloads_round_trip_and_open_without_the_window() {
        let h = Hello {
            operator_random: [3; RANDOM_LEN],
        };
        assert_eq!(Hello::decode(&h.encode()).unwrap(), h);
        let mut padded = h.encode();
        padded[40] = 1;
        assert!(Hello::decode(&padded).is_err());
        assert!(Hello::decode(&padded[..32]).is_err());
        let w = Welcome {
            operator_random: [3; RANDOM_LEN],
            remote_random: [4; RANDOM_LEN],
        };
        assert_eq!(Welcome::decode(&w.encode()).unwrap(), w);
        assert!(Welcome::decode(&[0; 31]).is_err());
        // A welcome never amplifies: sealed, it is shorter than the hello it answers.
        const { assert!(Welcome::LEN < Hello::LEN) };
        // Two processes under one key with random starts: any order opens, a repeat too.
        let key = [5u8; 32];
        let mut rx = Receiver::unwindowed(&key, 0);
        let mut d = Vec::new();
        for first in [1u64 << 40, 7, 1 << 20] {
            let mut tx = Sender::starting_at(&key, 0, first);
            let sealed = tx
                .seal(Header::new(Kind::Hello), &h.encode(), &mut d)
                .unwrap();
            assert_eq!(sealed.sequence, first);
            assert!(rx.try_open(&d).is_ok());
            assert!(rx.try_open(&d).is_ok());
        }
        assert_eq!(rx.rejected().total(), 0);
    }

    #[test]
    fn fragments_are_nal_aligned() {
        // Three NAL units: small, one larger than a datagram, small.
        let mut au = vec![0, 0, 0, 1, 0x40, 1, 2, 3];
        au.extend_from_slice(&[0, 0, 1, 0x26]);
        au.extend((0..3000).map(|i| (i % 251) as u8 | 1));
        au.extend_from_slice(&[0, 0, 0, 1, 0x02, 9, 9]);
        for max in [MAX_PAYLOAD, 1000] {
            let frags = fragment_nal_aligned(&au, max);
            assert!(frags.iter().all(|(_, p)| p.len() <= max));
            assert!(frags.iter().any(|(f, _)| f & FLAG_CONTINUES != 0));
            // Fragments without the continuation flag start at a start code.
            for (f, p) in &frags {
                if f & FLAG_CONTINUES == 0 {
                    assert!(p.starts_with(&[0, 0, 1]) || p.starts_with(&[0, 0, 0, 1]));
                }
            }
            let joined: Vec<u8> = frags.into_iter().flat_map(|(_, p)| p).collect();
            assert_eq!(joined, au);
        }
        // Even fragments: as few as `max` allows, sizes within one byte.
        let even = fragment_even(&au, 1000);
        assert_eq!(even.len(), au.len().div_ceil(1000));
        let sizes: Vec<usize> = even.iter().map(|(_, p)| p.len()).collect();
        assert!(
            sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1,
            "{sizes:?}"
        );
        assert_eq!(even.concat_payloads(), au);
        assert_eq!(fragment_even(&[], 1000).len(), 1);
    }

    trait Concat {
        fn concat_payloads(&self) -> Vec<u8>;
    }
    impl Concat for Vec<(u16, Vec<u8>)> {
        fn concat_payloads(&self) -> Vec<u8> {
            self.iter().flat_map(|(_, p)| p.iter().copied()).collect()
        }
    }

    #[test]
    fn nack_and_report_payloads_round_trip_and_refuse_nonsense() {
        for n in [
            Nack::default(),
            Nack {
                missing: vec![0, 3, 9],
            },
        ] {
            assert_eq!(Nack::decode(&n.encode()).unwrap(), n);
        }
        assert!(Nack::decode(&[1]).is_err());
        assert!(Nack::decode(&[2, 0, 5, 0, 5, 0]).is_err(), "not ascending");
        assert!(Nack::decode(&[1, 0, 5, 0, 6]).is_err(), "length");
        assert!(Nack::decode(&[0xff, 0xff]).is_err(), "too many");
        let r = LossReport {
            expected: 200,
            lost: 10,
            followed: 8,
            again: 4,
        };
        assert_eq!(LossReport::decode(&r.encode()).unwrap(), r);
        assert!((r.loss() - 0.05).abs() < 1e-12 && r.mean_burst() == Some(2.0));
        assert_eq!(LossReport::default().mean_burst(), None);
        let bad = LossReport {
            expected: 1,
            lost: 2,
            ..Default::default()
        };
        let e = LossReport::decode(&bad.encode()).unwrap_err();
        assert!(e.to_string().contains("lost exceeds expected"), "{e}");
        assert!(LossReport::decode(&[0; 12]).is_err());
    }

    #[test]
    fn bad_headers_name_their_field() {
        let mut tx = Sender::new(&KEY, 0);
        let mut d = Vec::new();
        tx.seal(Header::new(Kind::Feedback), &[1, 2, 3], &mut d)
            .unwrap();
        assert_eq!(parse_header(&d[..10]).unwrap_err(), WireError::Length(10));
        let mut b = d.clone();
        b[0] = 0;
        assert!(parse_header(&b)
            .unwrap_err()
            .to_string()
            .starts_with("field `magic`"));
        let mut b = d.clone();
        b[2] = 9;
        assert_eq!(
            parse_header(&b).unwrap_err().to_string(),
            "field `version`: 9 is not supported (expected 3)"
        );
        let mut b = d.clone();
        b[3] = 77;
        assert_eq!(
            parse_header(&b).unwrap_err().to_string(),
            "field `kind`: 77 is not a datagram kind"
        );
        let mut b = d.clone();
        b[20] = 5;
        assert_eq!(parse_header(&b).unwrap_err(), WireError::Fragment(5, 1));
        assert_eq!(
            tx.seal(Header::new(Kind::Video), &vec![0; MAX_PAYLOAD + 1], &mut d)
                .unwrap_err(),
            WireError::PayloadTooLong(MAX_PAYLOAD + 1)
        );
    }

    proptest! {
        #[test]
        fn opening_arbitrary_bytes_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..1400)) {
            let mut rx = Receiver::new(&KEY, 0);
            let _ = rx.open(&bytes);
            let _ = Control::decode(&bytes);
            let _ = Feedback::decode(&bytes);
            let _ = StateFrame::decode(&bytes);
            let _ = Nack::decode(&bytes);
            let _ = LossReport::decode(&bytes);
            let _ = fragment_nal_aligned(&bytes, MAX_PAYLOAD);
            let even = fragment_even(&bytes, 700);
            prop_assert!(even.iter().all(|(_, p)| p.len() <= 700));
            prop_assert_eq!(even.concat_payloads(), bytes);
        }

        #[test]
        fn altered_datagrams_are_never_accepted(payload in prop::collection::vec(any::<u8>(), 0..200), flips in prop::collection::vec((0usize..300, 1u8..=255), 1..4)) {
            let mut tx = Sender::new(&KEY, 1);
            let mut d = Vec::new();
            tx.seal(Header::new(Kind::Feedback), &payload, &mut d).unwrap();
            let original = d.clone();
            for (i, x) in flips {
                let n = d.len();
                d[i % n] ^= x;
            }
            // Two flips of one byte by the same value cancel: that is no alteration.
            prop_assume!(d != original);
            let mut rx = Receiver::new(&KEY, 1);
            prop_assert!(rx.open(&d).is_err());
        }
    }
}
