//! The session-start handshake, and the keys a site seals and opens its datagrams with.
//!
//! The key file holds a long-lived pre-shared key (PSK). Sealing every session's datagrams with it
//! directly would repeat nonces from one session to the next (each starts its sequence numbers at
//! 1), and a recorded session could be replayed into a freshly started remote, whose replay window
//! is empty. So no datagram of a session is sealed with the PSK itself. Instead, both sites prove
//! they hold it and agree on a fresh session key, in one round trip, before any video flows:
//!
//! 1. The operator picks a 16-byte random value `r_o` and sends a **hello** ([`Kind::Hello`])
//!    sealed under the handshake key `K_h = HKDF-SHA256(salt, PSK, "hello")`, again after
//!    [`HELLO_RETRY_S`], doubling up to [`HELLO_RETRY_MAX_S`], until it is answered (a long
//!    round trip is not flooded with hellos). Its sequence numbers start at a random value, so
//!    hellos of different operator processes never share a nonce under `K_h`.
//! 2. The remote opens it (the tag proves the sender holds the PSK; the hello itself may be a
//!    replay, so nothing is decided on it and **nothing is kept**): its own value is a cookie,
//!    `r_r = HKDF-SHA256(secret, r_o, "cookie")`, under a secret of its own that it replaces
//!    every [`COOKIE_EPOCH_S`] (the one before stays valid for one more epoch). It answers, to
//!    the hello's source only, with a **welcome** ([`Kind::Welcome`]: `r_o` echoed, `r_r`) under
//!    `K_h`. The welcome is smaller than the hello, so the remote amplifies nothing; a repeated
//!    or replayed hello gets the same welcome again and costs one reply, never state — so hellos
//!    recorded from earlier sessions and replayed cannot crowd out a new operator's (what
//!    DTLS's HelloVerifyRequest and WireGuard's cookie reply do for the same reason).
//! 3. The operator opens the welcome, checks the echo (a replayed welcome answers no hello of
//!    this process), derives the session key `K_s = HKDF-SHA256(salt, PSK, "session" ‖ r_o ‖
//!    r_r)`, and sends a **confirm** ([`Kind::Confirm`]: `r_o`, `r_r`) under `K_h`, repeated
//!    like a hello until the remote's first datagram under `K_s` arrives. It seals control under
//!    `K_s` from then on.
//! 4. A confirm whose `r_r` is this remote's cookie for its `r_o` (under the current secret or
//!    the one before) proves that its sender holds the PSK *and* saw a welcome of this remote
//!    within the last two epochs: the session is established, its sender taken as the peer,
//!    and video sent (starting with a keyframe for the new decoder). The remote remembers the
//!    `r_o` of the sessions it made while their cookies are valid (at most [`MAX_CONFIRMED`]),
//!    so a replayed confirm makes no session again; after that the cookie has expired.
//! 5. The operator's session is established with the first datagram of the remote that opens
//!    under `K_s`. One whose confirm gets nothing back within [`CONFIRM_TIMEOUT_S`] (a remote
//!    that restarted, a confirm lost again and again) starts again: a new `r_o`, a new hello.
//!
//! A wrong key therefore gets silence, never a reply (the remote counts the hello as rejected,
//! reason `auth`), and the operator stops after its answer timeout with `operator: the remote did
//! not answer with this session key`. An operator that restarts simply shakes hands again; the
//! remote switches to the new session when its confirm arrives. What the PSK does not give an
//! on-path attacker: reading, forging or replaying datagrams (old sessions' keys open nothing
//! now). What it cannot prevent: dropping and delaying them.
//!
//! Both sites in one process (trials, `teletwin run` over the emulated link) may start with a
//! session key already shared ([`Keying::Session`]); the loop is otherwise the same.

use hkdf::Hkdf;
use sha2::Sha256;

use std::collections::VecDeque;

use super::wire::{
    Header, Hello, Kind, Receiver, Rejected, Sender, Welcome, WireError, RANDOM_LEN,
};

/// How long the operator waits before it repeats an unanswered hello the first time, seconds.
pub const HELLO_RETRY_S: f64 = 0.25;
/// The longest wait between hellos, seconds.
pub const HELLO_RETRY_MAX_S: f64 = 1.0;
/// How long the remote's cookie secret is used before it is replaced, seconds: a welcome can be
/// confirmed for between one and two of these.
pub const COOKIE_EPOCH_S: f64 = 30.0;
/// How long the operator waits for the remote's first datagram after its first confirm before
/// it starts again with a new hello, seconds.
pub const CONFIRM_TIMEOUT_S: f64 = 1.0;
/// Sessions whose operator values the remote remembers to refuse their confirms replayed
/// (those of the last two cookie epochs; beyond this many, the oldest are forgotten).
pub const MAX_CONFIRMED: usize = 256;
const SALT: &[u8] = b"teletwin handshake v1";

/// How a site gets its session key.
#[derive(Clone)]
pub enum Keying {
    /// From the pre-shared key (the key file), by the handshake: two processes, over a network.
    PreShared([u8; 32]),
    /// Already shared: both sites in one process.
    Session([u8; 32]),
}

impl std::fmt::Debug for Keying {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print a key.
        f.write_str(match self {
            Keying::PreShared(_) => "Keying::PreShared(..)",
            Keying::Session(_) => "Keying::Session(..)",
        })
    }
}

/// Which end of the session a [`Link`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Sends control (uplink, direction 0), starts the handshake.
    Operator,
    /// Sends video, state and feedback (downlink, direction 1), answers hellos.
    Remote,
}

impl Role {
    fn sends(self) -> u8 {
        match self {
            Role::Operator => 0,
            Role::Remote => 1,
        }
    }
}

fn derive(psk: &[u8; 32], info: &[&[u8]]) -> [u8; 32] {
    let mut out = [0u8; 32];
    let info: Vec<u8> = info.concat();
    // 32 bytes is far below HKDF-SHA256's 8160-byte limit: expanding cannot fail.
    let _ = Hkdf::<Sha256>::new(Some(SALT), psk).expand(&info, &mut out);
    out
}

/// The handshake key derived from the pre-shared key.
pub fn handshake_key(psk: &[u8; 32]) -> [u8; 32] {
    derive(psk, &[b"hello"])
}

/// The session key of the hello with `operator_random` and the welcome with `remote_random`.
pub fn session_key(
    psk: &[u8; 32],
    operator_random: &[u8; RANDOM_LEN],
    remote_random: &[u8; RANDOM_LEN],
) -> [u8; 32] {
    derive(psk, &[b"session", operator_random, remote_random])
}

fn random<const N: usize>() -> std::io::Result<[u8; N]> {
    let mut b = [0u8; N];
    super::key::random_bytes(&mut b)?;
    Ok(b)
}

/// A random first sequence number in 1..2^63 (far from wrapping).
fn random_sequence() -> std::io::Result<u64> {
    Ok((u64::from_le_bytes(random::<8>()?) >> 1).max(1))
}

struct Keys {
    tx: Sender,
    rx: Receiver,
}

impl Keys {
    fn new(key: &[u8; 32], role: Role) -> Self {
        Keys {
            tx: Sender::new(key, role.sends()),
            rx: Receiver::new(key, 1 - role.sends()),
        }
    }
}

/// The remote's cookie secrets: the current epoch's and the one before.
struct Cookies {
    epoch: i64,
    current: [u8; 32],
    previous: Option<[u8; 32]>,
}

impl Cookies {
    fn new() -> std::io::Result<Self> {
        Ok(Cookies {
            epoch: 0,
            current: random()?,
            previous: None,
        })
    }

    /// Move to the epoch of loop time `t`: a new secret, the current one kept as the previous
    /// when it is the epoch just before.
    fn at(&mut self, t: f64) -> std::io::Result<()> {
        let epoch = (t / COOKIE_EPOCH_S).floor() as i64;
        if epoch > self.epoch {
            let fresh = random()?;
            self.previous = (epoch == self.epoch + 1).then_some(self.current);
            self.current = fresh;
            self.epoch = epoch;
        }
        Ok(())
    }

    fn cookie(secret: &[u8; 32], operator_random: &[u8; RANDOM_LEN]) -> [u8; RANDOM_LEN] {
        let mut out = [0u8; RANDOM_LEN];
        // 16 bytes is far below HKDF-SHA256's limit: expanding cannot fail.
        let _ = Hkdf::<Sha256>::new(Some(secret), operator_random).expand(b"cookie", &mut out);
        out
    }

    /// This epoch's value for a hello with `operator_random`.
    fn issue(&self, operator_random: &[u8; RANDOM_LEN]) -> [u8; RANDOM_LEN] {
        Self::cookie(&self.current, operator_random)
    }

    /// Whether `remote_random` is the value this remote gave `operator_random` in this epoch or
    /// the one before.
    fn valid(&self, operator_random: &[u8; RANDOM_LEN], remote_random: &[u8; RANDOM_LEN]) -> bool {
        use subtle::ConstantTimeEq;
        std::iter::once(&self.current)
            .chain(&self.previous)
            .any(|s| bool::from(Self::cookie(s, operator_random).ct_eq(remote_random)))
    }
}

struct Handshake {
    psk: [u8; 32],
    tx: Sender,
    rx: Receiver,
    /// The operator's random value.
    random: [u8; RANDOM_LEN],
    next_hello: f64,
    retry_s: f64,
    /// The operator: the welcome's value, and when the first confirm went, while it waits for
    /// the remote's first datagram.
    welcomed: Option<([u8; RANDOM_LEN], f64)>,
    /// The remote's cookie secrets.
    cookies: Option<Cookies>,
    /// The remote: the operator values of the sessions made while their cookies are valid, and
    /// when, oldest first.
    confirmed: VecDeque<([u8; RANDOM_LEN], f64)>,
}

/// What [`Link::open`] made of a datagram.
#[derive(Debug)]
pub enum Opened {
    /// A datagram of the session, opened.
    Data {
        /// Its header.
        header: Header,
        /// Its decrypted payload.
        payload: Vec<u8>,
        /// Whether it established a new session (the remote: a confirm, from a new operator;
        /// its sender is the peer now. The operator: the remote's first datagram).
        new_session: bool,
    },
    /// A hello, answered: send [`Link::reply`] back to the datagram's source (the remote).
    Reply,
    /// The welcome: the operator holds the session key and confirms it ([`Link::hello`] gives
    /// the confirm); its session is established with the remote's first datagram.
    Welcomed,
    /// A handshake datagram that authenticates and needs nothing more (a repeated welcome).
    Ignored,
    /// Rejected, and counted ([`Link::rejected`]).
    Rejected(WireError),
}

/// One site's end of the session's keys: the handshake, then the session key's sealing and
/// opening (see the module docs).
pub struct Link {
    role: Role,
    handshake: Option<Handshake>,
    session: Option<Keys>,
    /// The session's operator value (the remote), to tell a repeated confirm from a replay.
    session_random: Option<[u8; RANDOM_LEN]>,
    /// Whether the other end has shown it holds the session key.
    confirmed: bool,
    rejected: Rejected,
    sessions: u64,
    reply: Vec<u8>,
}

impl Link {
    /// A link for `role`; with [`Keying::PreShared`] it starts with the handshake, with
    /// [`Keying::Session`] established. Fails only when the system gives no randomness.
    pub fn new(keying: &Keying, role: Role) -> std::io::Result<Self> {
        let (handshake, session) = match keying {
            Keying::Session(k) => (None, Some(Keys::new(k, role))),
            Keying::PreShared(psk) => {
                let kh = handshake_key(psk);
                let hs = Handshake {
                    psk: *psk,
                    tx: Sender::starting_at(&kh, role.sends(), random_sequence()?),
                    rx: Receiver::unwindowed(&kh, 1 - role.sends()),
                    random: random()?,
                    next_hello: f64::NEG_INFINITY,
                    retry_s: HELLO_RETRY_S,
                    welcomed: None,
                    cookies: match role {
                        Role::Remote => Some(Cookies::new()?),
                        Role::Operator => None,
                    },
                    confirmed: VecDeque::new(),
                };
                (Some(hs), None)
            }
        };
        Ok(Link {
            role,
            sessions: session.is_some() as u64,
            confirmed: session.is_some(),
            session_random: None,
            handshake,
            session,
            rejected: Rejected::default(),
            reply: Vec::new(),
        })
    }

    /// The operator: give up the session and start a new one — a fresh random value, hellos
    /// again from `t` on. For a remote that went silent (gone, restarted, or no longer taking
    /// this session's datagrams). False, and nothing changes, without a handshake (a session
    /// key given) or for the remote.
    pub fn restart(&mut self, t: f64) -> std::io::Result<bool> {
        let Some(hs) = self
            .handshake
            .as_mut()
            .filter(|_| self.role == Role::Operator)
        else {
            return Ok(false);
        };
        hs.random = random()?;
        hs.next_hello = t;
        hs.retry_s = HELLO_RETRY_S;
        hs.welcomed = None;
        self.session = None;
        self.confirmed = false;
        Ok(true)
    }

    /// Whether the session is established: a session key is in use and the other end has
    /// shown it holds it (the remote: a valid confirm; the operator: a datagram of the remote
    /// under the key).
    pub fn established(&self) -> bool {
        self.session.is_some() && self.confirmed
    }

    /// Sessions established so far (the remote: operators that joined).
    pub fn sessions(&self) -> u64 {
        self.sessions
    }

    /// Datagrams rejected, by reason.
    pub fn rejected(&self) -> &Rejected {
        &self.rejected
    }

    /// The datagram to send back to the source of the hello just opened.
    pub fn reply(&self) -> &[u8] {
        &self.reply
    }

    /// The operator, before its session: the handshake datagram to send at loop time `t` into
    /// `out`, when one is due — a hello until it is welcomed, then a confirm until the remote's
    /// first datagram (see the module docs). A confirm unanswered for [`CONFIRM_TIMEOUT_S`]
    /// starts the handshake again. False when none is due.
    pub fn hello(&mut self, t: f64, out: &mut Vec<u8>) -> Result<bool, WireError> {
        let Some(hs) = self
            .handshake
            .as_mut()
            .filter(|_| self.role == Role::Operator && !self.confirmed)
        else {
            return Ok(false);
        };
        if let Some((_, first)) = hs.welcomed {
            if t - first > CONFIRM_TIMEOUT_S {
                // Welcomed, but the remote never answered under the key: a new session.
                hs.random = random().map_err(|_| WireError::Handshake("no randomness"))?;
                hs.welcomed = None;
                hs.next_hello = t;
                hs.retry_s = HELLO_RETRY_S;
                self.session = None;
            }
        }
        if t < hs.next_hello {
            return Ok(false);
        }
        hs.next_hello = t + hs.retry_s;
        hs.retry_s = (2.0 * hs.retry_s).min(HELLO_RETRY_MAX_S);
        match hs.welcomed {
            None => {
                let hello = Hello {
                    operator_random: hs.random,
                };
                hs.tx.seal(Header::new(Kind::Hello), &hello.encode(), out)?;
            }
            Some((remote_random, _)) => {
                let confirm = Welcome {
                    operator_random: hs.random,
                    remote_random,
                };
                hs.tx
                    .seal(Header::new(Kind::Confirm), &confirm.encode(), out)?;
            }
        }
        Ok(true)
    }

    /// Seal a datagram of the session into `out`; false (nothing sealed) before the session.
    pub fn seal(
        &mut self,
        header: Header,
        payload: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<bool, WireError> {
        match &mut self.session {
            Some(k) => k.tx.seal(header, payload, out).map(|_| true),
            None => Ok(false),
        }
    }

    /// Check and open the datagram `d` that arrived at loop time `t`.
    pub fn open(&mut self, t: f64, d: &[u8]) -> Opened {
        let r = self.open_inner(t, d);
        if let Opened::Rejected(e) = &r {
            self.rejected.count(e);
        }
        r
    }

    fn open_inner(&mut self, t: f64, d: &[u8]) -> Opened {
        let kind = match super::wire::parse_header(d) {
            Ok(h) => h.kind,
            Err(e) => return Opened::Rejected(e),
        };
        match (kind, self.role) {
            (Kind::Hello, Role::Remote) => return self.answer(t, d),
            (Kind::Confirm, Role::Remote) => return self.confirm(t, d),
            (Kind::Welcome, Role::Operator) => return self.welcomed(t, d),
            (Kind::Hello | Kind::Welcome | Kind::Confirm, _) => {
                return Opened::Rejected(WireError::Handshake("sent the wrong way"))
            }
            _ => {}
        }
        let Some(k) = &mut self.session else {
            return Opened::Rejected(WireError::Handshake("no session yet"));
        };
        match k.rx.try_open(d) {
            Ok((header, payload)) => {
                // The operator: the remote's first datagram under the key establishes it.
                let new_session = !self.confirmed;
                if new_session {
                    self.confirmed = true;
                    self.sessions += 1;
                    if let Some(hs) = &mut self.handshake {
                        hs.welcomed = None;
                    }
                }
                Opened::Data {
                    header,
                    payload,
                    new_session,
                }
            }
            Err(e) => Opened::Rejected(e),
        }
    }

    /// The remote: a hello, answered with this epoch's cookie; nothing is kept.
    fn answer(&mut self, t: f64, d: &[u8]) -> Opened {
        let Some(hs) = &mut self.handshake else {
            return Opened::Rejected(WireError::Handshake("this session needs no handshake"));
        };
        let hello = match hs.rx.try_open(d).and_then(|(_, p)| Hello::decode(&p)) {
            Ok(h) => h,
            Err(e) => return Opened::Rejected(e),
        };
        let Some(cookies) = &mut hs.cookies else {
            return Opened::Rejected(WireError::Handshake("sent the wrong way"));
        };
        if cookies.at(t).is_err() {
            return Opened::Ignored;
        }
        let welcome = Welcome {
            operator_random: hello.operator_random,
            remote_random: cookies.issue(&hello.operator_random),
        };
        match hs.tx.seal(
            Header::new(Kind::Welcome),
            &welcome.encode(),
            &mut self.reply,
        ) {
            Ok(_) => Opened::Reply,
            Err(e) => Opened::Rejected(e),
        }
    }

    /// The remote: a confirm; a valid cookie not confirmed before makes the session.
    fn confirm(&mut self, t: f64, d: &[u8]) -> Opened {
        let Some(hs) = &mut self.handshake else {
            return Opened::Rejected(WireError::Handshake("this session needs no handshake"));
        };
        let (header, c) = match hs
            .rx
            .try_open(d)
            .and_then(|(h, p)| Ok((h, Welcome::decode_as(&p, Kind::Confirm)?)))
        {
            Ok(c) => c,
            Err(e) => return Opened::Rejected(e),
        };
        if self.session_random == Some(c.operator_random) {
            // The confirm repeated while the remote's first datagrams were on their way.
            return Opened::Ignored;
        }
        let Some(cookies) = &mut hs.cookies else {
            return Opened::Rejected(WireError::Handshake("sent the wrong way"));
        };
        if cookies.at(t).is_err() {
            return Opened::Ignored;
        }
        if !cookies.valid(&c.operator_random, &c.remote_random) {
            return Opened::Rejected(WireError::Handshake("a confirm with no valid cookie"));
        }
        let forget_before = t - 2.0 * COOKIE_EPOCH_S;
        while hs
            .confirmed
            .front()
            .is_some_and(|(_, at)| *at < forget_before)
            || hs.confirmed.len() >= MAX_CONFIRMED
        {
            hs.confirmed.pop_front();
        }
        if hs.confirmed.iter().any(|(r, _)| *r == c.operator_random) {
            return Opened::Rejected(WireError::Handshake("a confirm replayed"));
        }
        hs.confirmed.push_back((c.operator_random, t));
        let key = session_key(&hs.psk, &c.operator_random, &c.remote_random);
        self.session = Some(Keys::new(&key, Role::Remote));
        self.session_random = Some(c.operator_random);
        self.confirmed = true;
        self.sessions += 1;
        Opened::Data {
            header,
            payload: Vec::new(),
            new_session: true,
        }
    }

    /// The operator: the welcome answering its hello gives the session key.
    fn welcomed(&mut self, t: f64, d: &[u8]) -> Opened {
        let Some(hs) = &mut self.handshake else {
            return Opened::Rejected(WireError::Handshake("this session needs no handshake"));
        };
        let w = match hs.rx.try_open(d).and_then(|(_, p)| Welcome::decode(&p)) {
            Ok(w) => w,
            Err(e) => return Opened::Rejected(e),
        };
        if w.operator_random != hs.random {
            return Opened::Rejected(WireError::Handshake("a welcome answering another hello"));
        }
        if self.session.is_some() {
            return Opened::Ignored;
        }
        let key = session_key(&hs.psk, &hs.random, &w.remote_random);
        self.session = Some(Keys::new(&key, Role::Operator));
        // The confirm goes at once, then as the hellos went.
        hs.welcomed = Some((w.remote_random, t));
        hs.next_hello = t;
        hs.retry_s = HELLO_RETRY_S;
        Opened::Welcomed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::wire::{parse_header, Control, MAX_DATAGRAM};

    const PSK: [u8; 32] = [7; 32];

    fn control(link: &mut Link) -> Vec<u8> {
        let mut out = Vec::with_capacity(MAX_DATAGRAM);
        let c = Control {
            joints: [0.1, 0.2, 0.3],
            gimbal: [0.0; 3],
            buttons: 0,
            operator_t: 1.0,
            head: None,
        };
        assert!(link
            .seal(Header::new(Kind::Control), &c.encode(), &mut out)
            .unwrap());
        out
    }

    fn feedback(link: &mut Link) -> Vec<u8> {
        let mut out = Vec::new();
        assert!(link
            .seal(Header::new(Kind::Feedback), &[1, 2, 3], &mut out)
            .unwrap());
        out
    }

    fn kind(d: &[u8]) -> Kind {
        parse_header(d).unwrap().kind
    }

    /// The operator's handshake datagram due at `t`, if one is.
    fn due(op: &mut Link, t: f64) -> Option<Vec<u8>> {
        let mut out = Vec::new();
        op.hello(t, &mut out).unwrap().then_some(out)
    }

    /// Hello → welcome → confirm (the remote's session) → the remote's first datagram (the
    /// operator's), at `t`: both ends established. Returns the hello and the confirm sent.
    fn shake_at(t: f64, op: &mut Link, remote: &mut Link) -> Option<(Vec<u8>, Vec<u8>)> {
        let hello = due(op, t).expect("a hello");
        assert_eq!(kind(&hello), Kind::Hello);
        let sessions = remote.sessions();
        match remote.open(t, &hello) {
            Opened::Reply => {}
            Opened::Rejected(_) => return None,
            o => panic!("{o:?}"),
        }
        let welcome = remote.reply().to_vec();
        assert!(welcome.len() < hello.len(), "no amplification");
        assert_eq!(
            remote.sessions(),
            sessions,
            "a hello alone proves no freshness"
        );
        assert!(matches!(op.open(t, &welcome), Opened::Welcomed));
        assert!(matches!(op.open(t, &welcome), Opened::Ignored));
        assert!(!op.established(), "not before the remote has taken the key");
        let confirm = due(op, t).expect("the confirm at once");
        assert_eq!(kind(&confirm), Kind::Confirm);
        match remote.open(t, &confirm) {
            Opened::Data { new_session, .. } => assert!(new_session),
            o => panic!("{o:?}"),
        }
        assert!(remote.established());
        let fb = feedback(remote);
        match op.open(t, &fb) {
            Opened::Data { new_session, .. } => assert!(new_session),
            o => panic!("{o:?}"),
        }
        assert!(op.established());
        assert!(due(op, t + 5.0).is_none(), "nothing more to send");
        Some((hello, confirm))
    }

    fn shake(psk_op: &[u8; 32], psk_remote: &[u8; 32]) -> (Link, Link, bool) {
        let mut op = Link::new(&Keying::PreShared(*psk_op), Role::Operator).unwrap();
        let mut remote = Link::new(&Keying::PreShared(*psk_remote), Role::Remote).unwrap();
        let ok = shake_at(0.0, &mut op, &mut remote).is_some();
        (op, remote, ok)
    }

    #[test]
    fn unanswered_hellos_space_out() {
        // 0.25 s, then 0.5 s, then at most 1 s.
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        let sent: Vec<f64> = (0..5000)
            .map(|k| k as f64 * 1e-3)
            .filter(|&s| op.hello(s, &mut Vec::new()).unwrap())
            .collect();
        let want = [0.0, 0.25, 0.75, 1.75, 2.75, 3.75, 4.75];
        assert_eq!(sent.len(), want.len(), "{sent:?}");
        assert!(
            sent.iter().zip(want).all(|(s, w)| (s - w).abs() < 1.5e-3),
            "{sent:?}"
        );
    }

    #[test]
    fn both_ends_agree_on_a_fresh_key_in_one_round_trip() {
        let (mut op, mut remote, ok) = shake(&PSK, &PSK);
        assert!(ok && op.established() && remote.established());
        assert_eq!((op.sessions(), remote.sessions()), (1, 1));
        // Replaying a control is refused by the session's window.
        let c = control(&mut op);
        assert!(matches!(
            remote.open(0.3, &c),
            Opened::Data {
                new_session: false,
                ..
            }
        ));
        assert!(matches!(
            remote.open(0.3, &c),
            Opened::Rejected(WireError::Replay(_))
        ));
    }

    #[test]
    fn a_lost_confirm_is_repeated_and_a_repeat_is_no_new_session() {
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        let mut remote = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        let hello = due(&mut op, 0.0).unwrap();
        remote.open(0.0, &hello);
        // A repeated hello gets the same welcome, and the remote keeps nothing for it.
        let w = remote.reply().to_vec();
        assert!(matches!(remote.open(0.01, &hello), Opened::Reply));
        assert_eq!(kind(remote.reply()), Kind::Welcome);
        op.open(0.02, &w);
        let lost = due(&mut op, 0.02).unwrap();
        assert!(due(&mut op, 0.1).is_none());
        let again = due(&mut op, 0.3).expect("the confirm again after 0.25 s");
        assert_eq!(kind(&again), Kind::Confirm);
        assert!(matches!(
            remote.open(0.3, &again),
            Opened::Data {
                new_session: true,
                ..
            }
        ));
        // The first one arriving late changes nothing.
        assert!(matches!(remote.open(0.31, &lost), Opened::Ignored));
        assert_eq!(remote.sessions(), 1);
    }

    #[test]
    fn a_confirm_unanswered_starts_again_with_a_new_hello() {
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        let mut remote = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        let hello = due(&mut op, 0.0).unwrap();
        remote.open(0.0, &hello);
        let w = remote.reply().to_vec();
        op.open(0.0, &w);
        // The remote never answers under the key (it restarted, or the confirms are lost).
        let mut kinds = Vec::new();
        for k in 0..1500 {
            if let Some(d) = due(&mut op, k as f64 * 1e-3) {
                kinds.push((k, kind(&d), d));
            }
        }
        let (k, _, fresh) = kinds
            .iter()
            .find(|(_, kd, _)| *kd == Kind::Hello)
            .expect("a new hello");
        assert!(
            (1000..=1002).contains(k),
            "after {CONFIRM_TIMEOUT_S} s: {k} ms"
        );
        assert!(
            kinds
                .iter()
                .take_while(|(_, kd, _)| *kd == Kind::Confirm)
                .count()
                >= 2
        );
        assert!(!op.established());
        // A new random value: the remote's welcome to it differs from the old one.
        remote.open(1.1, fresh);
        assert_ne!(remote.reply(), &w[..]);
        assert!(matches!(op.open(1.1, remote.reply()), Opened::Welcomed));
    }

    #[test]
    fn an_operator_that_restarts_shakes_hands_with_a_new_remote() {
        let (mut op, _old, ok) = shake(&PSK, &PSK);
        assert!(ok && op.established());
        // The remote is gone; a new one (a restarted process) knows nothing of the session.
        let mut remote = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        let c = control(&mut op);
        assert!(matches!(remote.open(5.0, &c), Opened::Rejected(_)));
        assert!(op.restart(5.0).unwrap());
        assert!(!op.established());
        assert!(shake_at(5.0, &mut op, &mut remote).is_some());
        assert_eq!(op.sessions(), 2);
        // A remote, or a link keyed for one session, does not restart.
        assert!(!remote.restart(6.0).unwrap());
        let mut keyed = Link::new(&Keying::Session([1; 32]), Role::Operator).unwrap();
        assert!(!keyed.restart(6.0).unwrap() && keyed.established());
    }

    #[test]
    fn a_wrong_key_gets_no_answer_and_is_counted() {
        let (op, remote, ok) = shake(&PSK, &[8; 32]);
        assert!(!ok && !op.established() && !remote.established());
        assert_eq!(remote.rejected().by_reason.get("auth"), Some(&1));
    }

    #[test]
    fn recorded_hellos_replayed_keep_nothing_and_a_new_operator_gets_through() {
        // Hellos and confirms recorded from eight earlier sessions with one remote.
        let mut remote = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        let mut recorded = Vec::new();
        for i in 0..8 {
            let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
            recorded.push(shake_at(i as f64, &mut op, &mut remote).unwrap());
        }
        assert_eq!(remote.sessions(), 8);
        // Replayed round-robin, 200 a second, while a new operator starts.
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        let mut t = 10.0;
        for (hello, confirm) in recorded.iter().cycle().take(400) {
            t += 0.005;
            assert!(
                matches!(remote.open(t, hello), Opened::Reply),
                "one reply each"
            );
            // The last is the session's own confirm repeated: ignored; the others refused.
            assert!(matches!(
                remote.open(t, confirm),
                Opened::Rejected(_) | Opened::Ignored
            ));
        }
        assert_eq!(remote.sessions(), 8, "no old session made again");
        assert!(shake_at(t, &mut op, &mut remote).is_some());
        assert_eq!(remote.sessions(), 9);
        // And the old sessions' confirms stay refused while their cookies could be valid.
        for (_, confirm) in &recorded {
            assert!(matches!(
                remote.open(t + 1.0, confirm),
                Opened::Rejected(WireError::Handshake(_))
            ));
        }
        let c = control(&mut op);
        assert!(matches!(remote.open(t + 1.0, &c), Opened::Data { .. }));
    }

    #[test]
    fn a_cookie_is_good_for_one_to_two_epochs() {
        let mut remote = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        let welcomed_confirm = |remote: &mut Link, t: f64| {
            let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
            let hello = due(&mut op, t).unwrap();
            remote.open(t, &hello);
            let w = remote.reply().to_vec();
            op.open(t, &w);
            due(&mut op, t).unwrap()
        };
        // Issued late in epoch 0: still good in epoch 1, no longer in epoch 2.
        let late = welcomed_confirm(&mut remote, COOKIE_EPOCH_S - 1.0);
        let stale = late.clone();
        assert!(matches!(
            remote.open(COOKIE_EPOCH_S + 1.0, &late),
            Opened::Data { .. }
        ));
        let old = welcomed_confirm(&mut remote, COOKIE_EPOCH_S + 2.0);
        assert!(matches!(
            remote.open(3.0 * COOKIE_EPOCH_S + 0.5, &old),
            Opened::Rejected(WireError::Handshake(_))
        ));
        // Long after (another session in between), a replayed confirm fails on its cookie,
        // whatever was forgotten.
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        assert!(shake_at(9.0 * COOKIE_EPOCH_S, &mut op, &mut remote).is_some());
        assert!(matches!(
            remote.open(10.0 * COOKIE_EPOCH_S, &stale),
            Opened::Rejected(WireError::Handshake(_))
        ));
    }

    #[test]
    fn a_recorded_session_replayed_into_a_new_remote_opens_nothing() {
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        let mut remote = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        let (hello, confirm) = shake_at(0.0, &mut op, &mut remote).unwrap();
        let welcome = remote.reply().to_vec();
        let c = control(&mut op);
        // A fresh remote answers the replayed hello (it cannot tell), but its cookie secret is
        // new: the recorded confirm and control open nothing.
        let mut fresh = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        assert!(matches!(fresh.open(0.0, &hello), Opened::Reply));
        assert!(matches!(
            fresh.open(0.1, &confirm),
            Opened::Rejected(WireError::Handshake(_))
        ));
        assert!(matches!(fresh.open(0.1, &c), Opened::Rejected(_)));
        assert!(!fresh.established());
        // And a replayed welcome is refused by a new operator.
        let mut op2 = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        assert!(matches!(
            op2.open(0.0, &welcome),
            Opened::Rejected(WireError::Handshake(_))
        ));
    }

    #[test]
    fn two_sessions_under_one_key_never_share_a_key() {
        let (mut a, _, _) = shake(&PSK, &PSK);
        let (mut b, mut rb, _) = shake(&PSK, &PSK);
        // The same first control sealed in both sessions differs, and a's does not open in b's.
        let (ca, cb) = (control(&mut a), control(&mut b));
        assert_ne!(ca, cb);
        assert!(matches!(
            rb.open(1.0, &ca),
            Opened::Rejected(WireError::Auth)
        ));
    }

    #[test]
    fn a_restarted_operator_takes_over() {
        let (_, mut remote, _) = shake(&PSK, &PSK);
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        assert!(shake_at(10.0, &mut op, &mut remote).is_some());
        assert_eq!(remote.sessions(), 2);
        let c = control(&mut op);
        assert!(matches!(
            remote.open(10.4, &c),
            Opened::Data {
                new_session: false,
                ..
            }
        ));
    }

    #[test]
    fn a_shared_session_key_needs_no_handshake() {
        let mut op = Link::new(&Keying::Session(PSK), Role::Operator).unwrap();
        let mut remote = Link::new(&Keying::Session(PSK), Role::Remote).unwrap();
        assert!(!op.hello(0.0, &mut Vec::new()).unwrap());
        let c = control(&mut op);
        assert!(matches!(
            remote.open(0.0, &c),
            Opened::Data {
                new_session: false,
                ..
            }
        ));
        assert_eq!(format!("{:?}", Keying::Session(PSK)), "Keying::Session(..)");
    }
}
