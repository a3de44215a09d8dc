//! Transports: how datagrams cross between the two sites.
//!
//! A [`Transport`] sends and receives whole datagrams (the bytes of [`super::wire`]); what it
//! carries is the same whichever implementation is used:
//! - [`UdpTransport`]: a real UDP socket (loopback or two hosts), non-blocking;
//! - [`Emulated`]: one end of an emulated duplex link ([`emulated_pair`]), driven by the loop's
//!   clock, each direction a [`Netem`] with one-way delay, jitter, random and bursty
//!   (Gilbert–Elliott) loss, reordering, duplication and a bandwidth cap, from a seed.
//!
//! The emulator follows Linux netem's model (tc-netem(8)): each datagram is delayed by the delay
//! plus a normally distributed jitter; lost with the random-loss probability or by the
//! Gilbert–Elliott chain (Gilbert 1960, Elliott 1963: a good and a bad state with their own loss
//! probabilities and the probabilities of moving between them, so losses come in bursts of mean
//! length 1 / p(bad → good)); with the reorder probability held back by an extra gap so later
//! datagrams overtake it; with the duplicate probability sent twice; and, under a bandwidth cap,
//! serialised one after another at the link's rate, behind a queue of bounded size (tail drop).
//! Time is the loop's (seconds): the same seed and the same sends give the same deliveries.

use std::collections::BinaryHeap;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use super::wire::MAX_DATAGRAM;

/// Errors of transports.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TransportError {
    /// A socket operation failed.
    #[error("{what} {addr}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The address involved.
        addr: String,
        /// The cause.
        source: std::io::Error,
    },
    /// A datagram longer than the wire format allows was offered.
    #[error("datagram of {0} bytes is over the {MAX_DATAGRAM}-byte limit")]
    TooLong(usize),
    /// A network emulator setting is out of its domain.
    #[error("network emulator: {0}")]
    Config(String),
}

/// Sends and receives datagrams at loop time `now` (seconds).
pub trait Transport: Send {
    /// Send one datagram.
    fn send(&mut self, now: f64, datagram: &[u8]) -> Result<(), TransportError>;
    /// Take the next datagram that has arrived by `now` into `buf`; false when there is none.
    fn recv(&mut self, now: f64, buf: &mut Vec<u8>) -> Result<bool, TransportError>;
    /// Send one datagram back to the source of the datagram last received (a transport with one
    /// fixed peer sends it there).
    fn reply(&mut self, now: f64, datagram: &[u8]) -> Result<(), TransportError> {
        self.send(now, datagram)
    }
    /// Whether nothing listens at the peer's address: `probe` sent once more from a connected
    /// socket draws an ICMP port unreachable within `wait`. False where that cannot be told (no
    /// ICMP comes back: something listens, or a firewall drops it; an emulated link).
    fn unreachable(&mut self, _probe: &[u8], _wait: std::time::Duration) -> bool {
        false
    }
    /// The datagram last received authenticated (the wire format's tag and replay window
    /// passed): a transport that learns its peer takes its source as the peer.
    fn authenticated(&mut self) {}
    /// The datagram last received was rejected: a transport counts it by its source.
    fn rejected(&mut self) {}
    /// Datagrams rejected or dropped unread, by source address, most first (at most
    /// [`MAX_SOURCES`] addresses; the rest together as `other`).
    fn rejected_sources(&self) -> Vec<(String, u64)> {
        Vec::new()
    }
    /// Datagrams rejected or dropped unread, all sources together.
    fn rejected_total(&self) -> u64 {
        0
    }
    /// Datagrams the kernel dropped because the socket's receive buffer was full, where it can
    /// be told (a real socket on Linux); None elsewhere.
    fn kernel_drops(&self) -> Option<u64> {
        None
    }
    /// The socket's receive buffer, bytes, where there is one.
    fn receive_buffer(&self) -> Option<usize> {
        None
    }
}

/// The receive buffer a UDP transport asks for, bytes: a second of the stream at 30 Mbit/s, so a
/// burst (a keyframe's fragments and repairs, a late tick) waits in it rather than being dropped.
/// The kernel grants at most `net.core.rmem_max` (Linux doubles what it grants for its own
/// bookkeeping); what was granted is reported.
pub const RECEIVE_BUFFER: usize = 4 << 20;

/// Non-blocking, with [`RECEIVE_BUFFER`] asked for; the buffer granted.
fn configure(socket: &UdpSocket) -> std::io::Result<usize> {
    socket.set_nonblocking(true)?;
    let s = socket2::SockRef::from(socket);
    s.set_recv_buffer_size(RECEIVE_BUFFER)?;
    s.recv_buffer_size()
}

/// The kernel's count of datagrams dropped at `socket` for want of buffer space: the `drops`
/// column of its line in `/proc/net/udp` or `udp6`, found by the socket's inode.
fn kernel_drops_of(socket: &UdpSocket) -> Option<u64> {
    use std::os::fd::AsRawFd;
    let link = std::fs::read_link(format!("/proc/self/fd/{}", socket.as_raw_fd())).ok()?;
    let inode = link
        .to_str()?
        .strip_prefix("socket:[")?
        .strip_suffix(']')?
        .to_string();
    ["/proc/net/udp", "/proc/net/udp6"]
        .iter()
        .find_map(|table| {
            let text = std::fs::read_to_string(table).ok()?;
            text.lines().skip(1).find_map(|line| {
                let f: Vec<&str> = line.split_whitespace().collect();
                // sl local rem st tx:rx tr:when retrnsmt uid timeout inode ref pointer drops
                (f.get(9) == Some(&inode.as_str()))
                    .then(|| f.last()?.parse().ok())
                    .flatten()
            })
        })
}

/// Source addresses a transport counts rejected datagrams of one by one.
pub const MAX_SOURCES: usize = 64;

/// One direction of an emulated network.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetemConfig {
    /// One-way delay, milliseconds.
    pub delay_ms: f64,
    /// Standard deviation of a normal jitter added to it, milliseconds (the delay never goes
    /// below zero).
    pub jitter_ms: f64,
    /// Probability that a datagram is lost, independently of the others.
    pub loss: f64,
    /// Gilbert–Elliott: probability per datagram of going from the good state to the bad one.
    pub ge_good_to_bad: f64,
    /// Gilbert–Elliott: probability per datagram of going from the bad state back to good.
    pub ge_bad_to_good: f64,
    /// Gilbert–Elliott: loss probability in the bad state (in the good state `loss` applies).
    pub ge_bad_loss: f64,
    /// Probability that a datagram is held back by `reorder_gap_ms`.
    pub reorder: f64,
    /// The extra delay of a held-back datagram, milliseconds.
    pub reorder_gap_ms: f64,
    /// Probability that a datagram is delivered twice.
    pub duplicate: f64,
    /// Bandwidth cap, bits per second (0: none).
    pub rate_bps: f64,
    /// Most bytes waiting for the capped link before new datagrams are dropped.
    pub queue_bytes: usize,
    /// Seed of the link's random choices.
    pub seed: u64,
}

impl Default for NetemConfig {
    fn default() -> Self {
        NetemConfig {
            delay_ms: 0.0,
            jitter_ms: 0.0,
            loss: 0.0,
            ge_good_to_bad: 0.0,
            ge_bad_to_good: 1.0,
            ge_bad_loss: 1.0,
            reorder: 0.0,
            reorder_gap_ms: 10.0,
            duplicate: 0.0,
            rate_bps: 0.0,
            queue_bytes: 1 << 20,
            seed: 1,
        }
    }
}

impl NetemConfig {
    /// A plain delay line of `delay_ms`.
    pub fn delay(delay_ms: f64) -> Self {
        NetemConfig {
            delay_ms,
            ..Default::default()
        }
    }

    /// This link with loss `loss` (a long-run share, in [0, 1)): independent losses for `burst`
    /// 1, else in bursts of mean length `burst` — a Gilbert–Elliott chain whose bad state loses
    /// everything, p(good → bad) = loss / burst / (1 − loss), p(bad → good) = 1 / burst.
    pub fn with_loss(mut self, loss: f64, burst: f64) -> Result<Self, TransportError> {
        if !(burst.is_finite() && burst >= 1.0) {
            return Err(TransportError::Config(format!(
                "the mean loss burst must be ≥ 1 (got {burst})"
            )));
        }
        if !(0.0..1.0).contains(&loss) {
            return Err(TransportError::Config(format!(
                "loss must be in [0, 1) (got {loss})"
            )));
        }
        if burst > 1.0 && loss > 0.0 {
            self.ge_bad_to_good = 1.0 / burst;
            self.ge_good_to_bad = loss / burst / (1.0 - loss);
            self.ge_bad_loss = 1.0;
            self.loss = 0.0;
        } else {
            self.loss = loss;
        }
        self.validate()?;
        Ok(self)
    }

    /// Check the domain of every value.
    pub fn validate(&self) -> Result<(), TransportError> {
        let ms = [
            ("delay_ms", self.delay_ms),
            ("jitter_ms", self.jitter_ms),
            ("reorder_gap_ms", self.reorder_gap_ms),
            ("rate_bps", self.rate_bps),
        ];
        for (name, v) in ms {
            if !(v.is_finite() && v >= 0.0) {
                return Err(TransportError::Config(format!(
                    "{name} must be finite and ≥ 0, not {v}"
                )));
            }
        }
        let p = [
            ("loss", self.loss),
            ("ge_good_to_bad", self.ge_good_to_bad),
            ("ge_bad_to_good", self.ge_bad_to_good),
            ("ge_bad_loss", self.ge_bad_loss),
            ("reorder", self.reorder),
            ("duplicate", self.duplicate),
        ];
        for (name, v) in p {
            if !(0.0..=1.0).contains(&v) {
                return Err(TransportError::Config(format!(
                    "{name} is a probability, not {v}"
                )));
            }
        }
        if self.ge_good_to_bad > 0.0 && self.ge_bad_to_good == 0.0 {
            return Err(TransportError::Config(
                "ge_bad_to_good = 0 would never leave the bad state".into(),
            ));
        }
        Ok(())
    }
}

/// What a link did, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    /// Datagrams offered.
    pub sent: u64,
    /// Datagrams handed to the receiver (duplicates included).
    pub delivered: u64,
    /// Lost by random or Gilbert–Elliott loss.
    pub lost: u64,
    /// Dropped at the bandwidth cap's full queue.
    pub queue_dropped: u64,
    /// Extra copies made.
    pub duplicated: u64,
    /// Held back to be reordered.
    pub reordered: u64,
    /// Bytes offered.
    pub bytes: u64,
}

#[derive(Debug, PartialEq, Eq)]
struct InFlight {
    /// Delivery time in nanoseconds (integer so the heap orders exactly).
    at_ns: i64,
    order: u64,
    bytes: Vec<u8>,
}

impl Ord for InFlight {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // A min-heap on (time, order): reverse.
        (other.at_ns, other.order).cmp(&(self.at_ns, self.order))
    }
}

impl PartialOrd for InFlight {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

/// One direction of an emulated network (see the module docs).
#[derive(Debug)]
pub struct Netem {
    config: NetemConfig,
    rng: crate::rng::SplitMix,
    bad: bool,
    /// When the capped link finishes sending what it has, seconds.
    busy_until: f64,
    /// Bytes waiting for the capped link, with the time each finishes.
    backlog: std::collections::VecDeque<(f64, usize)>,
    backlog_bytes: usize,
    heap: BinaryHeap<InFlight>,
    order: u64,
    stats: LinkStats,
}

impl Netem {
    /// A link with `config` (validated).
    pub fn new(config: &NetemConfig) -> Result<Self, TransportError> {
        config.validate()?;
        Ok(Netem {
            config: *config,
            rng: crate::rng::SplitMix::new(config.seed ^ 0x6E65_7465_6D00_0001),
            bad: false,
            busy_until: f64::NEG_INFINITY,
            backlog: Default::default(),
            backlog_bytes: 0,
            heap: BinaryHeap::new(),
            order: 0,
            stats: LinkStats::default(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &NetemConfig {
        &self.config
    }

    /// What it has done so far.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Datagrams in flight.
    pub fn in_flight(&self) -> usize {
        self.heap.len()
    }

    /// Offer a datagram at `now`.
    pub fn send(&mut self, now: f64, datagram: &[u8]) {
        let c = self.config;
        self.stats.sent += 1;
        self.stats.bytes += datagram.len() as u64;
        // Gilbert–Elliott state moves once per datagram, then the state's loss applies.
        if c.ge_good_to_bad > 0.0 {
            let u = self.rng.uniform();
            self.bad = if self.bad {
                u >= c.ge_bad_to_good
            } else {
                u < c.ge_good_to_bad
            };
        }
        let p_loss = if self.bad { c.ge_bad_loss } else { c.loss };
        if p_loss > 0.0 && self.rng.uniform() < p_loss {
            self.stats.lost += 1;
            return;
        }
        // The bandwidth cap: serialise behind what is already queued.
        let mut depart = now;
        if c.rate_bps > 0.0 {
            while self.backlog.front().is_some_and(|b| b.0 <= now) {
                if let Some((_, n)) = self.backlog.pop_front() {
                    self.backlog_bytes -= n;
                }
            }
            if self.backlog_bytes + datagram.len() > c.queue_bytes {
                self.stats.queue_dropped += 1;
                return;
            }
            depart = self.busy_until.max(now) + datagram.len() as f64 * 8.0 / c.rate_bps;
            self.busy_until = depart;
            self.backlog.push_back((depart, datagram.len()));
            self.backlog_bytes += datagram.len();
        }
        let copies = if c.duplicate > 0.0 && self.rng.uniform() < c.duplicate {
            self.stats.duplicated += 1;
            2
        } else {
            1
        };
        for _ in 0..copies {
            let mut delay = c.delay_ms;
            if c.jitter_ms > 0.0 {
                delay += c.jitter_ms * self.rng.normal();
            }
            if c.reorder > 0.0 && self.rng.uniform() < c.reorder {
                self.stats.reordered += 1;
                delay += c.reorder_gap_ms;
            }
            let at = depart + delay.max(0.0) / 1000.0;
            self.order += 1;
            self.heap.push(InFlight {
                at_ns: (at * 1e9).round() as i64,
                order: self.order,
                bytes: datagram.to_vec(),
            });
        }
    }

    /// Take the next datagram delivered by `now`, if any.
    pub fn recv(&mut self, now: f64) -> Option<Vec<u8>> {
        let now_ns = (now * 1e9).round() as i64;
        if self.heap.peek().is_some_and(|d| d.at_ns <= now_ns) {
            self.stats.delivered += 1;
            self.heap.pop().map(|d| d.bytes)
        } else {
            None
        }
    }
}

/// One end of an emulated duplex link: sends on one [`Netem`], receives from the other. The two
/// ends may live on different threads.
#[derive(Debug, Clone)]
pub struct Emulated {
    tx: Arc<Mutex<Netem>>,
    rx: Arc<Mutex<Netem>>,
}

/// An emulated duplex link: (the operator's end, the remote end). `uplink` carries what the
/// operator sends, `downlink` what the remote site sends.
pub fn emulated_pair(
    uplink: &NetemConfig,
    downlink: &NetemConfig,
) -> Result<(Emulated, Emulated), TransportError> {
    let up = Arc::new(Mutex::new(Netem::new(uplink)?));
    let down = Arc::new(Mutex::new(Netem::new(downlink)?));
    Ok((
        Emulated {
            tx: Arc::clone(&up),
            rx: Arc::clone(&down),
        },
        Emulated { tx: down, rx: up },
    ))
}

impl Emulated {
    /// What the sending direction has done so far.
    pub fn sent_stats(&self) -> LinkStats {
        self.tx.lock().map(|n| n.stats()).unwrap_or_default()
    }

    /// Change the sending direction's behaviour from now on (a loss burst starting or ending);
    /// what is in flight keeps its delivery time.
    pub fn reconfigure(&self, config: &NetemConfig) -> Result<(), TransportError> {
        config.validate()?;
        let mut n = self.tx.lock().unwrap_or_else(|e| e.into_inner());
        n.config = *config;
        Ok(())
    }
}

impl Transport for Emulated {
    fn send(&mut self, now: f64, datagram: &[u8]) -> Result<(), TransportError> {
        if datagram.len() > MAX_DATAGRAM {
            return Err(TransportError::TooLong(datagram.len()));
        }
        // A poisoned lock means the other end panicked; its state is still sound data.
        let mut n = self.tx.lock().unwrap_or_else(|e| e.into_inner());
        n.send(now, datagram);
        Ok(())
    }

    fn recv(&mut self, now: f64, buf: &mut Vec<u8>) -> Result<bool, TransportError> {
        let mut n = self.rx.lock().unwrap_or_else(|e| e.into_inner());
        match n.recv(now) {
            Some(d) => {
                *buf = d;
                Ok(true)
            }
            None => Ok(false),
        }
    }
}

/// A real UDP socket. The remote site binds and learns its peer only from datagrams that
/// authenticate ([`Transport::authenticated`]), following a peer that moves to a new address
/// once a datagram from there authenticates (roaming, as WireGuard's endpoints do); the operator
/// site connects to the remote's address and drops, unread, whatever comes from elsewhere. Both
/// count what they reject by source.
#[derive(Debug)]
pub struct UdpTransport {
    socket: UdpSocket,
    receive_buffer: usize,
    peer: Option<SocketAddr>,
    /// Whether the peer is learned (the remote) rather than fixed (the operator).
    learns: bool,
    last_from: Option<SocketAddr>,
    by_source: std::collections::BTreeMap<SocketAddr, u64>,
    other_sources: u64,
    rejected_total: u64,
    peer_changes: u64,
    buf: Vec<u8>,
}

impl UdpTransport {
    /// Bind `addr` and wait for a peer (the remote site).
    pub fn listen(addr: &str) -> Result<Self, TransportError> {
        let io = |what, source| TransportError::Io {
            what,
            addr: addr.to_string(),
            source,
        };
        let socket = UdpSocket::bind(addr).map_err(|e| io("binding", e))?;
        let receive_buffer = configure(&socket).map_err(|e| io("configuring", e))?;
        Ok(UdpTransport {
            socket,
            receive_buffer,
            peer: None,
            learns: true,
            last_from: None,
            by_source: Default::default(),
            other_sources: 0,
            rejected_total: 0,
            peer_changes: 0,
            buf: vec![0; 2048],
        })
    }

    /// Bind an ephemeral port and send to `addr` (the operator site).
    pub fn connect(addr: &str) -> Result<Self, TransportError> {
        let io = |what, source| TransportError::Io {
            what,
            addr: addr.to_string(),
            source,
        };
        let peer = addr
            .to_socket_addrs()
            .map_err(|e| io("resolving", e))?
            .next()
            .ok_or_else(|| {
                io(
                    "resolving",
                    std::io::Error::new(std::io::ErrorKind::NotFound, "no address"),
                )
            })?;
        let local = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(local).map_err(|e| io("binding", e))?;
        let receive_buffer = configure(&socket).map_err(|e| io("configuring", e))?;
        Ok(UdpTransport {
            socket,
            receive_buffer,
            peer: Some(peer),
            learns: false,
            last_from: None,
            by_source: Default::default(),
            other_sources: 0,
            rejected_total: 0,
            peer_changes: 0,
            buf: vec![0; 2048],
        })
    }

    /// The local address.
    pub fn local_addr(&self) -> Result<SocketAddr, TransportError> {
        self.socket
            .local_addr()
            .map_err(|source| TransportError::Io {
                what: "reading the address of",
                addr: "the socket".into(),
                source,
            })
    }

    /// The peer, once known.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// How often the learned peer moved to a new address.
    pub fn peer_changes(&self) -> u64 {
        self.peer_changes
    }

    fn count_rejected(&mut self, from: SocketAddr) {
        self.rejected_total += 1;
        let known = self.by_source.len();
        match self.by_source.get_mut(&from) {
            Some(n) => *n += 1,
            None if known < MAX_SOURCES => {
                self.by_source.insert(from, 1);
            }
            None => self.other_sources += 1,
        }
    }
}

impl UdpTransport {
    fn send_to(&mut self, datagram: &[u8], to: Option<SocketAddr>) -> Result<(), TransportError> {
        if datagram.len() > MAX_DATAGRAM {
            return Err(TransportError::TooLong(datagram.len()));
        }
        let Some(peer) = to else {
            // No peer yet: nobody to send to (the remote site before the operator's first
            // datagram). Like a network with nobody listening, the datagram is gone.
            return Ok(());
        };
        match self.socket.send_to(datagram, peer) {
            Ok(_) => Ok(()),
            // A full socket buffer or a peer not yet listening loses the datagram, as a network
            // would; the protocol above recovers.
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused
                ) =>
            {
                Ok(())
            }
            Err(source) => Err(TransportError::Io {
                what: "sending to",
                addr: peer.to_string(),
                source,
            }),
        }
    }
}

impl Transport for UdpTransport {
    fn send(&mut self, _now: f64, datagram: &[u8]) -> Result<(), TransportError> {
        self.send_to(datagram, self.peer)
    }

    fn reply(&mut self, _now: f64, datagram: &[u8]) -> Result<(), TransportError> {
        self.send_to(datagram, self.last_from)
    }

    fn unreachable(&mut self, probe: &[u8], wait: std::time::Duration) -> bool {
        // The site's own socket is not connected (so that it sees, and counts, datagrams from
        // strangers), and Linux reports ICMP errors to connected sockets only.
        let Some(peer) = self.peer else { return false };
        let local = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let Ok(s) = UdpSocket::bind(local) else {
            return false;
        };
        if s.connect(peer).is_err() || s.set_read_timeout(Some(wait)).is_err() {
            return false;
        }
        if let Err(e) = s.send(probe) {
            return e.kind() == std::io::ErrorKind::ConnectionRefused;
        }
        let mut b = [0u8; 64];
        matches!(s.recv(&mut b), Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused)
    }

    fn recv(&mut self, _now: f64, buf: &mut Vec<u8>) -> Result<bool, TransportError> {
        loop {
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => {
                    if !self.learns && self.peer != Some(from) {
                        // Not the address connected to: dropped unread, counted.
                        self.count_rejected(from);
                        continue;
                    }
                    self.last_from = Some(from);
                    buf.clear();
                    buf.extend_from_slice(&self.buf[..n]);
                    return Ok(true);
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return Ok(false),
                // An ICMP port-unreachable from an earlier send: the peer is not there yet.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => continue,
                Err(source) => {
                    return Err(TransportError::Io {
                        what: "receiving on",
                        addr: self
                            .socket
                            .local_addr()
                            .map(|a| a.to_string())
                            .unwrap_or_default(),
                        source,
                    })
                }
            }
        }
    }

    fn authenticated(&mut self) {
        if let (true, Some(from)) = (self.learns, self.last_from) {
            if self.peer != Some(from) {
                if self.peer.is_some() {
                    self.peer_changes += 1;
                }
                self.peer = Some(from);
            }
        }
    }

    fn rejected(&mut self) {
        if let Some(from) = self.last_from {
            self.count_rejected(from);
        }
    }

    fn rejected_total(&self) -> u64 {
        self.rejected_total
    }

    fn kernel_drops(&self) -> Option<u64> {
        kernel_drops_of(&self.socket)
    }

    fn receive_buffer(&self) -> Option<usize> {
        Some(self.receive_buffer)
    }

    fn rejected_sources(&self) -> Vec<(String, u64)> {
        let mut v: Vec<(String, u64)> = self
            .by_source
            .iter()
            .map(|(a, n)| (a.to_string(), *n))
            .collect();
        v.sort_by_key(|b| std::cmp::Reverse(b.1));
        if self.other_sources > 0 {
            v.push(("other".into(), self.other_sources));
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kernels_drops_at_a_full_receive_buffer_are_counted() {
        let mut rx = UdpTransport::listen("127.0.0.1:0").unwrap();
        assert!(rx.receive_buffer().unwrap() >= 200_000);
        assert_eq!(rx.kernel_drops(), Some(0));
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let to = rx.local_addr().unwrap();
        // Far more than the buffer holds, none read meanwhile.
        let d = [7u8; 1200];
        let n = 4 * rx.receive_buffer().unwrap() / d.len() + 2000;
        let mut sent = 0u64;
        for _ in 0..n {
            sent += tx.send_to(&d, to).is_ok() as u64;
        }
        let mut got = 0u64;
        let mut buf = Vec::new();
        while rx.recv(0.0, &mut buf).unwrap() {
            got += 1;
        }
        let drops = rx.kernel_drops().unwrap();
        assert!(drops > 0, "{sent} sent, {got} read");
        assert_eq!(got + drops, sent, "every datagram read or counted dropped");
    }

    fn drain(n: &mut Netem, until: f64) -> Vec<(f64, Vec<u8>)> {
        let mut out = Vec::new();
        let mut t = 0.0;
        while t <= until {
            while let Some(d) = n.recv(t) {
                out.push((t, d));
            }
            t += 1e-4;
        }
        out
    }

    #[test]
    fn a_delay_line_delivers_in_order_after_the_delay() {
        let mut n = Netem::new(&NetemConfig::delay(100.0)).unwrap();
        for k in 0..10u8 {
            n.send(k as f64 * 0.01, &[k]);
        }
        let got = drain(&mut n, 1.0);
        assert_eq!(got.len(), 10);
        for (k, (t, d)) in got.iter().enumerate() {
            assert_eq!(d, &vec![k as u8]);
            assert!((t - (k as f64 * 0.01 + 0.1)).abs() < 2e-4, "{t}");
        }
    }

    #[test]
    fn random_loss_is_near_its_rate_and_seeded() {
        let cfg = NetemConfig {
            loss: 0.1,
            ..Default::default()
        };
        let mut a = Netem::new(&cfg).unwrap();
        let mut b = Netem::new(&cfg).unwrap();
        for k in 0..20_000u32 {
            a.send(0.0, &k.to_le_bytes());
            b.send(0.0, &k.to_le_bytes());
        }
        let lost = a.stats().lost as f64 / 20_000.0;
        assert!((lost - 0.1).abs() < 0.01, "{lost}");
        assert_eq!(a.stats(), b.stats());
    }

    #[test]
    fn gilbert_elliott_losses_come_in_bursts() {
        // Mean burst length 1 / 0.2 = 5 datagrams, steady-state bad share 0.02 / 0.22.
        let cfg = NetemConfig {
            ge_good_to_bad: 0.02,
            ge_bad_to_good: 0.2,
            ge_bad_loss: 1.0,
            ..Default::default()
        };
        let mut n = Netem::new(&cfg).unwrap();
        let mut lost_runs = Vec::new();
        let mut run = 0;
        let mut prev_lost = n.stats().lost;
        for k in 0..50_000u32 {
            n.send(0.0, &k.to_le_bytes());
            let l = n.stats().lost;
            if l > prev_lost {
                run += 1;
            } else if run > 0 {
                lost_runs.push(run);
                run = 0;
            }
            prev_lost = l;
        }
        let mean_run = lost_runs.iter().sum::<usize>() as f64 / lost_runs.len() as f64;
        assert!((4.0..6.0).contains(&mean_run), "{mean_run}");
        let share = n.stats().lost as f64 / 50_000.0;
        assert!((share - 0.02 / 0.22).abs() < 0.015, "{share}");
    }

    #[test]
    fn jitter_and_reordering_change_the_order_duplicates_add_copies() {
        let cfg = NetemConfig {
            delay_ms: 20.0,
            reorder: 0.2,
            reorder_gap_ms: 15.0,
            duplicate: 0.1,
            ..Default::default()
        };
        let mut n = Netem::new(&cfg).unwrap();
        for k in 0..200u8 {
            n.send(k as f64 * 0.002, &[k]);
        }
        let got = drain(&mut n, 1.0);
        let s = n.stats();
        assert_eq!(got.len() as u64, 200 + s.duplicated);
        assert!(s.duplicated > 5 && s.reordered > 20, "{s:?}");
        let inversions = got.windows(2).filter(|w| w[1].1[0] < w[0].1[0]).count();
        assert!(inversions > 10, "{inversions}");
    }

    #[test]
    fn a_bandwidth_cap_serialises_and_drops_at_a_full_queue() {
        // 1000-byte datagrams at 800 kbit/s: 10 ms each.
        let cfg = NetemConfig {
            rate_bps: 800_000.0,
            queue_bytes: 5_000,
            ..Default::default()
        };
        let mut n = Netem::new(&cfg).unwrap();
        for _ in 0..10 {
            n.send(0.0, &[0u8; 1000]);
        }
        assert_eq!(n.stats().queue_dropped, 5);
        let got = drain(&mut n, 1.0);
        assert_eq!(got.len(), 5);
        for (k, (t, _)) in got.iter().enumerate() {
            assert!((t - 0.01 * (k + 1) as f64).abs() < 2e-4, "{t}");
        }
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let e = Netem::new(&NetemConfig {
            loss: 1.5,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("loss"), "{e}");
        let e = Netem::new(&NetemConfig {
            delay_ms: f64::NAN,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("delay_ms"), "{e}");
    }

    #[test]
    fn emulated_ends_carry_both_directions() {
        let (mut op, mut remote) =
            emulated_pair(&NetemConfig::delay(10.0), &NetemConfig::delay(20.0)).unwrap();
        op.send(0.0, b"up").unwrap();
        remote.send(0.0, b"down").unwrap();
        let mut buf = Vec::new();
        assert!(!remote.recv(0.009, &mut buf).unwrap());
        assert!(remote.recv(0.010, &mut buf).unwrap());
        assert_eq!(buf, b"up");
        assert!(!op.recv(0.019, &mut buf).unwrap());
        assert!(op.recv(0.020, &mut buf).unwrap());
        assert_eq!(buf, b"down");
        assert!(op.send(0.0, &[0u8; MAX_DATAGRAM + 1]).is_err());
    }
}
