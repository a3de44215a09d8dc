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
//!    replay, so nothing is decided on it), picks its own `r_r`, derives the session key
//!    `K_s = HKDF-SHA256(salt, PSK, "session" ‖ r_o ‖ r_r)`, and answers, to the hello's source
//!    only, with a **welcome** ([`Kind::Welcome`]: `r_o` echoed, `r_r`) under `K_h`. The welcome is
//!    smaller than the hello, so the remote amplifies nothing. It keeps at most
//!    [`MAX_PENDING`] such offers and does not yet take the sender as its peer.
//! 3. The operator opens the welcome, checks the echo (a replayed welcome answers no hello of
//!    this process), derives `K_s` and from then on seals control under it.
//! 4. The first datagram that opens under an offered `K_s` proves the operator holds the PSK *and*
//!    saw this remote's fresh `r_r`: only then is the session established, its sender taken as
//!    the peer, and video sent (starting with a keyframe for the new decoder).
//!
//! A wrong key therefore gets silence, never a reply (the remote counts the hello as rejected,
//! reason `auth`), and the operator stops after its answer timeout with `operator: the remote did
//! not answer with this session key`. An operator that restarts simply shakes hands again; the
//! remote switches to the new session when its first datagram authenticates. What the PSK does
//! not give an on-path attacker: reading, forging or replaying datagrams (old sessions' keys
//! open nothing now). What it cannot prevent: dropping and delaying them.
//!
//! Both sites in one process (trials, `teletwin run` over the emulated link) may start with a
//! session key already shared ([`Keying::Session`]); the loop is otherwise the same.

use hkdf::Hkdf;
use sha2::Sha256;

use super::wire::{
    Header, Hello, Kind, Receiver, Rejected, Sender, Welcome, WireError, RANDOM_LEN,
};

/// How long the operator waits before it repeats an unanswered hello the first time, seconds.
pub const HELLO_RETRY_S: f64 = 0.25;
/// The longest wait between hellos, seconds.
pub const HELLO_RETRY_MAX_S: f64 = 1.0;
/// Offers (answered hellos not yet followed by a session datagram) the remote keeps; an
/// unauthenticated datagram costs at most this many tag checks more than one.
pub const MAX_PENDING: usize = 4;
/// The least time between two welcomes answering the same hello, seconds.
const WELCOME_GAP_S: f64 = 0.05;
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

struct Offer {
    operator_random: [u8; RANDOM_LEN],
    welcome: Vec<u8>,
    sent_at: f64,
    keys: Keys,
}

struct Handshake {
    psk: [u8; 32],
    tx: Sender,
    rx: Receiver,
    /// The operator's random value.
    random: [u8; RANDOM_LEN],
    next_hello: f64,
    retry_s: f64,
    /// The remote's offers, oldest first.
    offers: Vec<Offer>,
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
        /// Whether it established a new session (the remote: a new operator; its sender is the
        /// peer now).
        new_session: bool,
    },
    /// A hello, answered: send [`Link::reply`] back to the datagram's source (the remote).
    Reply,
    /// The welcome: the session is established (the operator).
    Established,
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
                    offers: Vec::new(),
                };
                (Some(hs), None)
            }
        };
        Ok(Link {
            role,
            sessions: session.is_some() as u64,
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
        self.session = None;
        Ok(true)
    }

    /// Whether a session key is in use (datagrams other than the handshake's can be sealed).
    pub fn established(&self) -> bool {
        self.session.is_some()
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

    /// The operator, before its session: the hello to send at loop time `t` into `out`, when one
    /// is due. False when none is.
    pub fn hello(&mut self, t: f64, out: &mut Vec<u8>) -> Result<bool, WireError> {
        let Some(hs) = self
            .handshake
            .as_mut()
            .filter(|_| self.role == Role::Operator && self.session.is_none())
        else {
            return Ok(false);
        };
        if t < hs.next_hello {
            return Ok(false);
        }
        hs.next_hello = t + hs.retry_s;
        hs.retry_s = (2.0 * hs.retry_s).min(HELLO_RETRY_MAX_S);
        let hello = Hello {
            operator_random: hs.random,
        };
        hs.tx.seal(Header::new(Kind::Hello), &hello.encode(), out)?;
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
            (Kind::Welcome, Role::Operator) => return self.welcomed(d),
            (Kind::Hello | Kind::Welcome, _) => {
                return Opened::Rejected(WireError::Handshake("sent the wrong way"))
            }
            _ => {}
        }
        let first = match &mut self.session {
            Some(k) => match k.rx.try_open(d) {
                Ok((header, payload)) => {
                    return Opened::Data {
                        header,
                        payload,
                        new_session: false,
                    }
                }
                Err(e) => e,
            },
            None => WireError::Handshake("no session yet"),
        };
        // An offer taken up: the operator holds the key and saw our random value.
        if let Some(hs) = &mut self.handshake {
            for i in 0..hs.offers.len() {
                if let Ok((header, payload)) = hs.offers[i].keys.rx.try_open(d) {
                    let offer = hs.offers.remove(i);
                    hs.offers.clear();
                    self.session = Some(offer.keys);
                    self.sessions += 1;
                    return Opened::Data {
                        header,
                        payload,
                        new_session: true,
                    };
                }
            }
        }
        Opened::Rejected(first)
    }

    fn answer(&mut self, t: f64, d: &[u8]) -> Opened {
        let Some(hs) = &mut self.handshake else {
            return Opened::Rejected(WireError::Handshake("this session needs no handshake"));
        };
        let hello = match hs.rx.try_open(d).and_then(|(_, p)| Hello::decode(&p)) {
            Ok(h) => h,
            Err(e) => return Opened::Rejected(e),
        };
        if let Some(o) = hs
            .offers
            .iter_mut()
            .find(|o| o.operator_random == hello.operator_random)
        {
            // The welcome was lost (or the hello is repeated): the same welcome again, at most
            // every WELCOME_GAP_S.
            if t - o.sent_at < WELCOME_GAP_S {
                return Opened::Ignored;
            }
            o.sent_at = t;
            self.reply.clone_from(&o.welcome);
            return Opened::Reply;
        }
        let Ok(remote_random) = random::<RANDOM_LEN>() else {
            return Opened::Ignored;
        };
        let welcome = Welcome {
            operator_random: hello.operator_random,
            remote_random,
        };
        if let Err(e) = hs.tx.seal(
            Header::new(Kind::Welcome),
            &welcome.encode(),
            &mut self.reply,
        ) {
            return Opened::Rejected(e);
        }
        let key = session_key(&hs.psk, &hello.operator_random, &remote_random);
        if hs.offers.len() >= MAX_PENDING {
            hs.offers.remove(0);
        }
        hs.offers.push(Offer {
            operator_random: hello.operator_random,
            welcome: self.reply.clone(),
            sent_at: t,
            keys: Keys::new(&key, Role::Remote),
        });
        Opened::Reply
    }

    fn welcomed(&mut self, d: &[u8]) -> Opened {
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
        self.sessions += 1;
        Opened::Established
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::wire::{Control, MAX_DATAGRAM};

    const PSK: [u8; 32] = [7; 32];

    fn control(link: &mut Link) -> Vec<u8> {
        let mut out = Vec::with_capacity(MAX_DATAGRAM);
        let c = Control {
            joints: [0.1, 0.2, 0.3],
            gimbal: [0.0; 3],
            buttons: 0,
            operator_t: 1.0,
        };
        assert!(link
            .seal(Header::new(Kind::Control), &c.encode(), &mut out)
            .unwrap());
        out
    }

    /// Hello → welcome → the first control: returns both ends established.
    fn shake(psk_op: &[u8; 32], psk_remote: &[u8; 32]) -> (Link, Link, bool) {
        let mut op = Link::new(&Keying::PreShared(*psk_op), Role::Operator).unwrap();
        let mut remote = Link::new(&Keying::PreShared(*psk_remote), Role::Remote).unwrap();
        let mut hello = Vec::new();
        assert!(op.hello(0.0, &mut hello).unwrap());
        assert!(!op.hello(0.1, &mut hello).unwrap(), "not due yet");
        // Unanswered, the hellos space out: 0.25 s, then 0.5 s, then at most 1 s.
        let mut t = Link::new(&Keying::PreShared(*psk_op), Role::Operator).unwrap();
        let sent: Vec<f64> = (0..5000)
            .map(|k| k as f64 * 1e-3)
            .filter(|&s| t.hello(s, &mut Vec::new()).unwrap())
            .collect();
        let want = [0.0, 0.25, 0.75, 1.75, 2.75, 3.75, 4.75];
        assert_eq!(sent.len(), want.len(), "{sent:?}");
        assert!(
            sent.iter().zip(want).all(|(s, w)| (s - w).abs() < 1.5e-3),
            "{sent:?}"
        );
        match remote.open(0.0, &hello) {
            Opened::Reply => {}
            Opened::Rejected(_) => return (op, remote, false),
            o => panic!("{o:?}"),
        }
        let welcome = remote.reply().to_vec();
        assert!(welcome.len() < hello.len(), "no amplification");
        assert!(!remote.established(), "a hello alone proves no freshness");
        assert!(matches!(op.open(0.1, &welcome), Opened::Established));
        assert!(matches!(op.open(0.1, &welcome), Opened::Ignored));
        let c = control(&mut op);
        match remote.open(0.2, &c) {
            Opened::Data { new_session, .. } => assert!(new_session),
            o => panic!("{o:?}"),
        }
        (op, remote, true)
    }

    #[test]
    fn both_ends_agree_on_a_fresh_key_in_one_round_trip() {
        let (mut op, mut remote, ok) = shake(&PSK, &PSK);
        assert!(ok && op.established() && remote.established());
        // Downlink too.
        let mut out = Vec::new();
        assert!(remote
            .seal(Header::new(Kind::Feedback), &[1, 2, 3], &mut out)
            .unwrap());
        assert!(matches!(
            op.open(0.3, &out),
            Opened::Data {
                new_session: false,
                ..
            }
        ));
        // Replaying the control is refused by the session's window.
        let c = control(&mut op);
        assert!(matches!(remote.open(0.3, &c), Opened::Data { .. }));
        assert!(matches!(
            remote.open(0.3, &c),
            Opened::Rejected(WireError::Replay(_))
        ));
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
        let mut hello = Vec::new();
        assert!(op.hello(5.0, &mut hello).unwrap(), "a hello at once");
        assert!(matches!(remote.open(5.0, &hello), Opened::Reply));
        let welcome = remote.reply().to_vec();
        assert!(matches!(op.open(5.1, &welcome), Opened::Established));
        let c = control(&mut op);
        assert!(matches!(
            remote.open(5.2, &c),
            Opened::Data {
                new_session: true,
                ..
            }
        ));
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
    fn a_recorded_session_replayed_into_a_new_remote_opens_nothing() {
        // Record one session's hello and first control.
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        let mut remote = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        let mut hello = Vec::new();
        op.hello(0.0, &mut hello).unwrap();
        remote.open(0.0, &hello);
        let welcome = remote.reply().to_vec();
        op.open(0.1, &welcome);
        let c = control(&mut op);
        // A fresh remote answers the replayed hello (it cannot tell), but the recorded control
        // was sealed under the old session's key: it opens under no offer.
        let mut fresh = Link::new(&Keying::PreShared(PSK), Role::Remote).unwrap();
        assert!(matches!(fresh.open(0.0, &hello), Opened::Reply));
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
    fn a_restarted_operator_takes_over_and_offers_are_bounded() {
        let (_, mut remote, _) = shake(&PSK, &PSK);
        for i in 0..(MAX_PENDING + 3) {
            let mut other = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
            let mut h = Vec::new();
            other.hello(0.0, &mut h).unwrap();
            assert!(matches!(remote.open(i as f64, &h), Opened::Reply));
        }
        assert_eq!(remote.handshake.as_ref().unwrap().offers.len(), MAX_PENDING);
        let mut op = Link::new(&Keying::PreShared(PSK), Role::Operator).unwrap();
        let mut h = Vec::new();
        op.hello(0.0, &mut h).unwrap();
        remote.open(10.0, &h);
        // A lost welcome: the repeated hello gets the same welcome, not within the gap.
        let w = remote.reply().to_vec();
        assert!(matches!(remote.open(10.01, &h), Opened::Ignored));
        assert!(matches!(remote.open(10.3, &h), Opened::Reply));
        assert_eq!(remote.reply(), &w[..]);
        op.open(10.3, &w);
        let c = control(&mut op);
        assert!(matches!(
            remote.open(10.4, &c),
            Opened::Data {
                new_session: true,
                ..
            }
        ));
        assert_eq!(remote.sessions(), 2);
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
