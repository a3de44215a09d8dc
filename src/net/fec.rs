//! Forward error correction over each video frame's fragments, in-order frame assembly with
//! repair and retransmission, and the receiver's loss count.
//!
//! **Repair.** The remote adds `m` Reed–Solomon repair shards (GF(2⁸), the `reed-solomon-erasure`
//! crate) to a frame's `k` fragments; any `k` of the `k + m` datagrams give the frame back. The
//! code is chosen by measurement (`k = 10, m = 3`, 1 140-byte shards, encode and recover three
//! lost: 41 µs with `reed-solomon-erasure` 6.0, 180 µs with `raptorq` 2.0, 444 µs with the
//! convenience calls of `reed-solomon-simd` 3.1, one core of the project's 2-core VM), and a
//! Reed–Solomon code is maximum-distance separable: it repairs with no reception overhead, where
//! RaptorQ needs a little and fails now and then. A frame has at most [`MAX_SHARDS`] shards.
//!
//! Source shard `j` is fragment `j`'s payload with its length in front (u16, little-endian),
//! padded with zeros to the shard size `S`; `S` is two bytes more than the frame's longest
//! fragment. A repair datagram (kind 8) carries, in the header, the frame's `frame_id`, flags,
//! sim time and state id, `fragment` = the repair's index and `fragments` = `m`; its payload is
//!
//! | offset | size | field                                   |
//! |-------:|-----:|-----------------------------------------|
//! | 0      | 2    | `k`, the frame's source fragments (u16) |
//! | 2      | S    | the repair shard                        |
//!
//! so that with repair on, fragments are at most [`FEC_FRAGMENT`] bytes (a shard then fits).
//!
//! **How much repair.** [`repair_count`] takes the smallest `m` for which the frame is lost with
//! probability at most `residual`: more than `m` of its `k + m` datagrams lost on a
//! Gilbert–Elliott link with the loss and mean burst the operator reports ([`frame_loss`], exact
//! by dynamic programming; independent loss is its special case). Nothing is added while the
//! reports say no loss.
//!
//! **Assembly.** [`Assembler`] gives frames in frame order, each once: a frame completes when its
//! fragments are all there or when repairs make up the rest; a frame that cannot complete is
//! passed over (counted lost) as soon as a later one is complete, unless the operator holds it
//! ([`Assembler::hold`]) while a retransmission it asked for may still come in time.
//!
//! Like `wire.rs`, this file uses nothing of the crate outside `net`, so that the fuzz target can
//! compile it with the wire format alone.

use std::collections::{BTreeMap, HashMap};

use reed_solomon_erasure::galois_8::ReedSolomon;

use super::wire::{Header, Kind, LossReport, WireError, FLAG_RETRANSMITTED, MAX_PAYLOAD};

/// Bytes in front of a repair shard (the source count).
pub const REPAIR_PREFIX: usize = 2;
/// Largest fragment when repair is on: its shard (with the 2-byte length) and the repair prefix
/// fit one payload.
pub const FEC_FRAGMENT: usize = MAX_PAYLOAD - REPAIR_PREFIX - 2;
/// Most shards (source and repair) of one frame (the field GF(2⁸)).
pub const MAX_SHARDS: usize = 256;
/// Reported loss below which no repair is sent.
pub const MIN_LOSS: f64 = 1e-4;
/// Most frames in assembly at once.
const MAX_PENDING_FRAMES: usize = 32;

/// An error of the erasure code (an inconsistent set of shards).
#[derive(Debug, thiserror::Error)]
#[error("Reed–Solomon repair: {0}")]
pub struct FecError(String);

/// How many repair shards to add to a frame of `k` fragments at the reported `loss` (share of
/// datagrams) and mean `burst` (consecutive losses), so that the frame is lost with probability at
/// most `residual` (see the module docs). At most `max(k, 2)` and within [`MAX_SHARDS`].
pub fn repair_count(k: usize, loss: f64, burst: f64, residual: f64) -> usize {
    if k == 0 || k >= MAX_SHARDS || loss.is_nan() || loss < MIN_LOSS {
        return 0;
    }
    let loss = loss.min(0.9);
    let cap = k.max(2).min(MAX_SHARDS - k);
    for m in 0..=cap {
        if frame_loss(k + m, m, loss, burst) <= residual {
            return m;
        }
    }
    cap
}

/// The probability that more than `m` of `n` consecutive datagrams are lost on a Gilbert–Elliott
/// link whose bad state loses everything, with long-run loss `loss` and mean burst `burst`:
/// p(bad → good) = 1 / burst, p(good → bad) = loss / (burst (1 − loss)), started in its
/// stationary state. Independent loss is the case burst = 1 / (1 − loss), which a shorter
/// reported burst is taken as.
pub fn frame_loss(n: usize, m: usize, loss: f64, burst: f64) -> f64 {
    if m >= n {
        return 0.0;
    }
    let b = if burst.is_finite() { burst } else { 1.0 };
    let b = b.max(1.0 / (1.0 - loss));
    let (to_good, to_bad) = (1.0 / b, loss / (b * (1.0 - loss)));
    // p[j][s]: j lost so far (capped at m + 1), in state s (0 good, 1 bad) after the datagram.
    let mut p = vec![[0.0f64; 2]; m + 2];
    p[0][0] = 1.0 - loss;
    p[1][1] = loss;
    let mut next = p.clone();
    for _ in 1..n {
        next.iter_mut().for_each(|x| *x = [0.0; 2]);
        for j in 0..=m + 1 {
            let [g, bad] = p[j];
            let into_bad = g * to_bad + bad * (1.0 - to_good);
            let into_good = g * (1.0 - to_bad) + bad * to_good;
            next[j][0] += into_good;
            next[(j + 1).min(m + 1)][1] += into_bad;
        }
        std::mem::swap(&mut p, &mut next);
    }
    (p[m + 1][0] + p[m + 1][1]).clamp(0.0, 1.0)
}

/// The codec for `k` source and `m` repair shards, made once.
fn codec(
    cache: &mut HashMap<(usize, usize), ReedSolomon>,
    k: usize,
    m: usize,
) -> Result<&ReedSolomon, FecError> {
    match cache.entry((k, m)) {
        std::collections::hash_map::Entry::Occupied(e) => Ok(e.into_mut()),
        std::collections::hash_map::Entry::Vacant(e) => {
            let rs =
                ReedSolomon::new(k, m).map_err(|x| FecError(format!("{k}+{m} shards: {x:?}")))?;
            Ok(e.insert(rs))
        }
    }
}

/// Writes a fragment's source shard (length, payload, zeros) into `out`, `size` bytes.
fn source_shard(payload: &[u8], size: usize, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    out.extend_from_slice(payload);
    out.resize(size, 0);
}

/// Makes repair payloads for the remote site.
#[derive(Default)]
pub struct Protector {
    cache: HashMap<(usize, usize), ReedSolomon>,
}

impl Protector {
    /// A protector.
    pub fn new() -> Self {
        Self::default()
    }

    /// The `m` repair payloads (prefix and shard) over `fragments` (each at most
    /// [`FEC_FRAGMENT`] bytes); none when `m` is 0 or the frame has too many shards.
    pub fn repairs(&mut self, fragments: &[&[u8]], m: usize) -> Result<Vec<Vec<u8>>, FecError> {
        let k = fragments.len();
        if m == 0 || k == 0 || k + m > MAX_SHARDS {
            return Ok(Vec::new());
        }
        if let Some(f) = fragments.iter().find(|f| f.len() > FEC_FRAGMENT) {
            return Err(FecError(format!(
                "a fragment of {} bytes is longer than {FEC_FRAGMENT}",
                f.len()
            )));
        }
        let size = 2 + fragments.iter().map(|f| f.len()).max().unwrap_or(0);
        let mut shards: Vec<Vec<u8>> = Vec::with_capacity(k + m);
        for f in fragments {
            let mut s = Vec::with_capacity(size);
            source_shard(f, size, &mut s);
            shards.push(s);
        }
        shards.extend((0..m).map(|_| vec![0u8; size]));
        codec(&mut self.cache, k, m)?
            .encode(&mut shards)
            .map_err(|e| FecError(format!("{e:?}")))?;
        Ok(shards
            .drain(k..)
            .map(|s| {
                let mut p = Vec::with_capacity(REPAIR_PREFIX + size);
                p.extend_from_slice(&(k as u16).to_le_bytes());
                p.extend_from_slice(&s);
                p
            })
            .collect())
    }
}

/// A frame given by the [`Assembler`].
#[derive(Debug, Clone)]
pub struct Frame {
    /// Its header (kind `Video`; frame id, flags, sim time and state id of the frame).
    pub header: Header,
    /// The access unit.
    pub data: Vec<u8>,
    /// Whether repair shards made up missing fragments.
    pub repaired: bool,
    /// Whether a retransmitted fragment was needed.
    pub retransmitted: bool,
    /// Frames passed over (lost) just before this one.
    pub skipped: u32,
}

/// What the assembler has done.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AssemblyStats {
    /// Frames given complete.
    pub complete: u64,
    /// Of which repaired.
    pub repaired: u64,
    /// Of which completed by a retransmission.
    pub retransmitted: u64,
    /// Frames passed over: never complete in time.
    pub lost: u64,
    /// Datagrams of frames already given or passed over.
    pub late: u64,
    /// Repair datagrams that did not fit their frame (refused, counted).
    pub bad_repairs: u64,
}

impl std::ops::Add for AssemblyStats {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        AssemblyStats {
            complete: self.complete + o.complete,
            repaired: self.repaired + o.repaired,
            retransmitted: self.retransmitted + o.retransmitted,
            lost: self.lost + o.lost,
            late: self.late + o.late,
            bad_repairs: self.bad_repairs + o.bad_repairs,
        }
    }
}

#[derive(Debug)]
struct Pending {
    k: Option<usize>,
    sources: Vec<Option<Vec<u8>>>,
    have: usize,
    m: usize,
    shard: usize,
    repairs: BTreeMap<usize, Vec<u8>>,
    header: Option<Header>,
    first_at: f64,
    last_at: f64,
    hold_until: f64,
    retransmitted: bool,
    done: Option<(Vec<u8>, bool)>,
    /// Repairs that came (also after the frame completed), and how many the frame had.
    repairs_seen: std::collections::BTreeSet<usize>,
    repairs_sent: usize,
}

impl Pending {
    fn new(t: f64) -> Self {
        Pending {
            k: None,
            sources: Vec::new(),
            have: 0,
            m: 0,
            shard: 0,
            repairs: BTreeMap::new(),
            header: None,
            first_at: t,
            last_at: t,
            hold_until: f64::NEG_INFINITY,
            retransmitted: false,
            done: None,
            repairs_seen: Default::default(),
            repairs_sent: 0,
        }
    }

    fn set_k(&mut self, k: usize, h: &Header) -> Result<(), WireError> {
        match self.k {
            None => {
                self.k = Some(k);
                self.sources = vec![None; k];
                Ok(())
            }
            Some(have) if have == k => Ok(()),
            Some(_) => Err(WireError::Fragment(h.fragment, h.fragments)),
        }
    }

    /// Add this frame's loss pattern to `tally`: its fragments, then its repairs, in the order
    /// they were sent.
    fn tally(&self, tally: &mut LossReport) {
        let lost: Vec<bool> = self
            .sources
            .iter()
            .map(Option::is_none)
            .chain((0..self.repairs_sent).map(|j| !self.repairs_seen.contains(&j)))
            .collect();
        for w in lost.windows(2) {
            if w[0] {
                tally.followed += 1;
                tally.again += w[1] as u32;
            }
        }
    }
}

/// A frame the operator misses a part of (see [`Assembler::missing`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Missing {
    /// Frame number.
    pub frame_id: u32,
    /// The source fragments missing (None: nothing of the frame came, so it is all missing).
    pub fragments: Option<Vec<u16>>,
    /// When its first datagram came (or, for a frame of which nothing came, the next frame's).
    pub first_at: f64,
    /// When its newest datagram came.
    pub last_at: f64,
}

/// Assembles frames from fragments and repairs, in frame order (see the module docs).
#[derive(Default)]
pub struct Assembler {
    frames: BTreeMap<u32, Pending>,
    delivered: Option<u32>,
    newest_seen: Option<u32>,
    cache: HashMap<(usize, usize), ReedSolomon>,
    stats: AssemblyStats,
    bursts: LossReport,
}

impl Assembler {
    /// An assembler with nothing pending.
    pub fn new() -> Self {
        Self::default()
    }

    /// What it has done.
    pub fn stats(&self) -> &AssemblyStats {
        &self.stats
    }

    /// The loss runs within the frames given or passed over since the last call (`followed`
    /// and `again` of a [`LossReport`]).
    pub fn take_bursts(&mut self) -> LossReport {
        std::mem::take(&mut self.bursts)
    }

    /// The newest frame any datagram came for, if any.
    pub fn newest_seen(&self) -> Option<u32> {
        self.newest_seen
    }

    /// The newest frame given, if any.
    pub fn delivered(&self) -> Option<u32> {
        self.delivered
    }

    /// Add a video fragment or a repair that arrived at `t`. Other kinds are ignored; a repair or
    /// fragment that contradicts what came before for its frame is refused.
    pub fn push(&mut self, t: f64, h: &Header, payload: Vec<u8>) -> Result<(), WireError> {
        if h.kind != Kind::Video && h.kind != Kind::Repair {
            return Ok(());
        }
        if self.delivered.is_some_and(|d| h.frame_id <= d) {
            self.stats.late += 1;
            return Ok(());
        }
        self.newest_seen = Some(self.newest_seen.map_or(h.frame_id, |n| n.max(h.frame_id)));
        let p = self
            .frames
            .entry(h.frame_id)
            .or_insert_with(|| Pending::new(t));
        p.last_at = t;
        if h.kind == Kind::Repair && (h.fragments as usize) < MAX_SHARDS {
            p.repairs_sent = h.fragments as usize;
            p.repairs_seen.insert(h.fragment as usize);
        }
        if p.done.is_some() {
            return Ok(());
        }
        if p.header.is_none() {
            let mut fh = *h;
            fh.kind = Kind::Video;
            fh.flags &= !FLAG_RETRANSMITTED;
            p.header = Some(fh);
        }
        if h.kind == Kind::Video {
            p.set_k(h.fragments as usize, h)?;
            let slot = &mut p.sources[h.fragment as usize];
            if slot.is_none() {
                *slot = Some(payload);
                p.have += 1;
                p.retransmitted |= h.flags & FLAG_RETRANSMITTED != 0;
            }
        } else {
            let r = |why| WireError::Payload(Kind::Repair, why);
            if payload.len() < REPAIR_PREFIX + 2 {
                self.stats.bad_repairs += 1;
                return Err(r("shorter than its prefix and a shard"));
            }
            let k = u16::from_le_bytes([payload[0], payload[1]]) as usize;
            let m = h.fragments as usize;
            if k == 0 || k + m > MAX_SHARDS {
                self.stats.bad_repairs += 1;
                return Err(r("source and repair counts exceed 256 shards"));
            }
            let size = payload.len() - REPAIR_PREFIX;
            if (p.m != 0 && p.m != m) || (p.shard != 0 && p.shard != size) {
                self.stats.bad_repairs += 1;
                return Err(r(
                    "repair count or shard size differs from the frame's others",
                ));
            }
            if let Err(e) = p.set_k(k, h) {
                self.stats.bad_repairs += 1;
                return Err(e);
            }
            p.m = m;
            p.shard = size;
            p.repairs
                .entry(h.fragment as usize)
                .or_insert_with(|| payload[REPAIR_PREFIX..].to_vec());
        }
        let id = h.frame_id;
        self.try_complete(id);
        // Bounded: the oldest frames make way.
        while self.frames.len() > MAX_PENDING_FRAMES {
            self.frames.pop_first();
        }
        Ok(())
    }

    fn try_complete(&mut self, id: u32) {
        let Some(p) = self.frames.get_mut(&id) else {
            return;
        };
        let Some(k) = p.k else { return };
        if p.have == k {
            let data = p.sources.iter().flatten().flatten().copied().collect();
            p.done = Some((data, false));
            return;
        }
        if p.repairs.is_empty() || p.have + p.repairs.len() < k {
            return;
        }
        match recover(&mut self.cache, p) {
            Some(data) => p.done = Some((data, true)),
            None => self.stats.bad_repairs += 1,
        }
    }

    /// Keep frame `frame_id` (creating its entry if nothing of it came) from being passed over
    /// until `until`: a retransmission of it was asked for.
    pub fn hold(&mut self, t: f64, frame_id: u32, until: f64) {
        if self.delivered.is_some_and(|d| frame_id <= d) {
            return;
        }
        let p = self
            .frames
            .entry(frame_id)
            .or_insert_with(|| Pending::new(t));
        p.hold_until = p.hold_until.max(until);
    }

    /// The frames after the newest given, up to the newest seen, that cannot complete with what
    /// came: what a NACK could ask for.
    pub fn missing(&self) -> Vec<Missing> {
        let (Some(newest), first) = (self.newest_seen, self.delivered.map(|d| d.wrapping_add(1)))
        else {
            return Vec::new();
        };
        let first = first.unwrap_or_else(|| self.frames.keys().next().copied().unwrap_or(newest));
        let mut out = Vec::new();
        let mut id = first;
        while id <= newest && out.len() < MAX_PENDING_FRAMES {
            match self.frames.get(&id) {
                None => {
                    // Nothing came: timed by the next frame that did.
                    let next = self.frames.range(id..).next().map(|(_, p)| p.first_at);
                    if let Some(at) = next {
                        out.push(Missing {
                            frame_id: id,
                            fragments: None,
                            first_at: at,
                            last_at: at,
                        });
                    }
                }
                Some(p) if p.done.is_none() => {
                    let fragments = p.k.map(|_| {
                        p.sources
                            .iter()
                            .enumerate()
                            .filter(|(_, s)| s.is_none())
                            .map(|(i, _)| i as u16)
                            .collect()
                    });
                    out.push(Missing {
                        frame_id: id,
                        fragments,
                        first_at: p.first_at,
                        last_at: p.last_at,
                    });
                }
                Some(_) => {}
            }
            id = match id.checked_add(1) {
                Some(n) => n,
                None => break,
            };
        }
        out
    }

    /// The next frame in order, if one is ready at `t`: the frame after the newest given when it
    /// is complete; else the oldest complete one, passing over the frames before it unless one of
    /// them is held.
    pub fn pop(&mut self, t: f64) -> Option<Frame> {
        let id = *self.frames.iter().find(|(_, p)| p.done.is_some())?.0;
        let expected = self.delivered.map(|d| d.wrapping_add(1));
        if let Some(e) = expected.filter(|e| id > *e) {
            if self.frames.range(e..id).any(|(_, p)| p.hold_until > t) {
                return None;
            }
        }
        let skipped = expected.map_or(0, |e| id.saturating_sub(e));
        let older: Vec<u32> = self.frames.range(..id).map(|(k, _)| *k).collect();
        for k in older {
            if let Some(p) = self.frames.remove(&k) {
                p.tally(&mut self.bursts);
            }
        }
        let p = self.frames.remove(&id)?;
        p.tally(&mut self.bursts);
        let (data, repaired) = p.done?;
        let header = p.header?;
        self.delivered = Some(id);
        self.stats.complete += 1;
        self.stats.repaired += repaired as u64;
        self.stats.retransmitted += p.retransmitted as u64;
        self.stats.lost += skipped as u64;
        Some(Frame {
            header,
            data,
            repaired,
            retransmitted: p.retransmitted,
            skipped,
        })
    }
}

/// Recover a frame's missing sources from its repairs; None if the shards are inconsistent.
fn recover(cache: &mut HashMap<(usize, usize), ReedSolomon>, p: &Pending) -> Option<Vec<u8>> {
    let (k, m, size) = (p.k?, p.m, p.shard);
    if p.sources.iter().flatten().any(|s| s.len() + 2 > size) {
        return None;
    }
    let mut shards: Vec<Option<Vec<u8>>> = Vec::with_capacity(k + m);
    for s in &p.sources {
        shards.push(s.as_ref().map(|s| {
            let mut v = Vec::with_capacity(size);
            source_shard(s, size, &mut v);
            v
        }));
    }
    for j in 0..m {
        shards.push(p.repairs.get(&j).cloned());
    }
    codec(cache, k, m)
        .ok()?
        .reconstruct_data(&mut shards)
        .ok()?;
    let mut data = Vec::new();
    for s in shards.iter().take(k) {
        let s = s.as_ref()?;
        let len = u16::from_le_bytes([s[0], s[1]]) as usize;
        if len + 2 > size {
            return None;
        }
        data.extend_from_slice(&s[2..2 + len]);
    }
    Some(data)
}

/// Counts the video datagrams (fragments and repairs, which share one sequence count) expected
/// and lost from their sequence numbers, for the operator's loss reports (the runs of losses come
/// from the frames, [`Assembler::take_bursts`]: a run that goes on into the state and feedback
/// datagrams between two frames looks shorter in the sequence numbers).
#[derive(Debug, Default, Clone)]
pub struct LossMeter {
    highest: HashMap<Kind, u64>,
    window: LossReport,
    total: LossReport,
}

impl LossMeter {
    /// A meter with nothing counted.
    pub fn new() -> Self {
        Self::default()
    }

    /// A datagram of `kind` with sequence number `seq` arrived (authenticated; only video
    /// fragments and repairs should be given).
    pub fn observe(&mut self, kind: Kind, seq: u64) {
        let (w, tot) = (&mut self.window, &mut self.total);
        let kind = kind.counter();
        match self.highest.get_mut(&kind) {
            None => {
                self.highest.insert(kind, seq);
                w.expected += 1;
                tot.expected += 1;
            }
            Some(h) if seq > *h => {
                let gap = (seq - *h - 1).min(u32::MAX as u64 / 4) as u32;
                let span = gap + 1;
                *h = seq;
                for r in [&mut *w, &mut *tot] {
                    r.expected = r.expected.saturating_add(span);
                    r.lost = r.lost.saturating_add(gap);
                }
            }
            Some(_) => {
                // A late arrival counted lost when it was passed.
                for r in [&mut *w, &mut *tot] {
                    r.lost = r.lost.saturating_sub(1);
                }
            }
        }
    }

    /// The report since the last one, and start a new window.
    pub fn take(&mut self) -> LossReport {
        std::mem::take(&mut self.window)
    }

    /// Everything counted.
    pub fn total(&self) -> LossReport {
        self.total
    }
}

#[cfg(test)]
mod tests {
    use super::super::wire::{fragment_even, FLAG_KEYFRAME};
    use super::*;

    fn access_unit(n: usize) -> Vec<u8> {
        let mut au = vec![0, 0, 0, 1, 0x26, 1];
        au.extend((0..n).map(|i| (i * 7 % 253) as u8 | 1));
        au
    }

    /// The datagrams of frame `id`: fragments, then `m` repairs (header, payload).
    fn frame(id: u32, au: &[u8], m: usize) -> Vec<(Header, Vec<u8>)> {
        let frags = fragment_even(au, FEC_FRAGMENT);
        let n = frags.len() as u16;
        let mut out = Vec::new();
        for (i, (f, p)) in frags.iter().enumerate() {
            let mut h = Header::new(Kind::Video);
            h.frame_id = id;
            h.fragment = i as u16;
            h.fragments = n;
            h.flags = *f | FLAG_KEYFRAME;
            out.push((h, p.clone()));
        }
        let refs: Vec<&[u8]> = frags.iter().map(|(_, p)| p.as_slice()).collect();
        for (j, r) in Protector::new()
            .repairs(&refs, m)
            .unwrap()
            .into_iter()
            .enumerate()
        {
            let mut h = Header::new(Kind::Repair);
            h.frame_id = id;
            h.fragment = j as u16;
            h.fragments = m as u16;
            h.flags = FLAG_KEYFRAME;
            out.push((h, r));
        }
        out
    }

    #[test]
    fn any_k_of_k_plus_m_datagrams_give_the_frame_back() {
        let au = access_unit(9000);
        let dgs = frame(5, &au, 3);
        let k = dgs.len() - 3;
        assert!(k >= 8, "{k} fragments");
        // Lose every combination of three among the first fragments, the repairs, or a mix.
        for lost in [[0, 1, 2], [0, k - 1, k], [k, k + 1, k + 2], [2, 5, k + 1]] {
            let mut a = Assembler::new();
            for (i, (h, p)) in dgs.iter().enumerate() {
                if !lost.contains(&i) {
                    a.push(0.0, h, p.clone()).unwrap();
                }
            }
            let f = a.pop(0.0).expect("repaired");
            assert_eq!(f.data, au, "lost {lost:?}");
            assert_eq!(f.repaired, lost.iter().any(|&i| i < k));
            assert_eq!(f.header.kind, Kind::Video);
            assert!(f.header.flags & FLAG_KEYFRAME != 0);
        }
        // Four lost: not enough.
        let mut a = Assembler::new();
        for (h, p) in dgs.iter().skip(4) {
            a.push(0.0, h, p.clone()).unwrap();
        }
        assert!(a.pop(0.0).is_none());
        assert_eq!(a.missing()[0].fragments, Some(vec![0, 1, 2, 3]));
    }

    #[test]
    fn frames_come_in_order_and_a_held_frame_waits_for_its_retransmission() {
        let (a1, a2, a3) = (access_unit(3000), access_unit(100), access_unit(2000));
        let f1 = frame(1, &a1, 0);
        let f2 = frame(2, &a2, 0);
        let f3 = frame(3, &a3, 0);
        let mut a = Assembler::new();
        for (h, p) in &f1 {
            a.push(0.0, h, p.clone()).unwrap();
        }
        assert_eq!(a.pop(0.0).unwrap().header.frame_id, 1);
        // Frame 2 never comes; frame 3's first fragment is lost.
        for (h, p) in f3.iter().skip(1) {
            a.push(0.04, h, p.clone()).unwrap();
        }
        let missing = a.missing();
        assert_eq!(missing.len(), 2);
        assert_eq!(missing[0].frame_id, 2);
        assert_eq!(missing[0].fragments, None);
        assert_eq!(missing[1].fragments, Some(vec![0]));
        // Frame 3 arrives whole by retransmission while frame 2 is held: 3 waits for 2.
        a.hold(0.04, 2, 0.1);
        let mut h = f3[0].0;
        h.flags |= FLAG_RETRANSMITTED;
        a.push(0.05, &h, f3[0].1.clone()).unwrap();
        assert!(a.pop(0.05).is_none(), "held for frame 2");
        for (h, p) in &f2 {
            a.push(0.06, h, p.clone()).unwrap();
        }
        assert_eq!(a.pop(0.06).unwrap().header.frame_id, 2);
        let f = a.pop(0.06).unwrap();
        assert_eq!(
            (f.header.frame_id, f.retransmitted, f.skipped),
            (3, true, 0)
        );
        assert_eq!(f.data, a3);
        // A late fragment of a given frame is counted and dropped.
        a.push(0.07, &f1[0].0, f1[0].1.clone()).unwrap();
        assert_eq!(a.stats().late, 1);
        assert_eq!(a.stats().retransmitted, 1);
    }

    #[test]
    fn an_unheld_gap_is_passed_over_and_counted() {
        let mut a = Assembler::new();
        for (h, p) in frame(1, &access_unit(50), 0) {
            a.push(0.0, &h, p).unwrap();
        }
        a.pop(0.0).unwrap();
        for (h, p) in frame(4, &access_unit(50), 0) {
            a.push(0.1, &h, p).unwrap();
        }
        // Frame 3 held until 0.2: not passed over before.
        a.hold(0.1, 3, 0.2);
        assert!(a.pop(0.15).is_none());
        let f = a.pop(0.2).unwrap();
        assert_eq!((f.header.frame_id, f.skipped), (4, 2));
        assert_eq!(a.stats().lost, 2);
    }

    #[test]
    fn inconsistent_repairs_are_refused_not_trusted() {
        let au = access_unit(4000);
        let dgs = frame(9, &au, 2);
        let k = dgs.len() - 2;
        let mut a = Assembler::new();
        // A repair claiming a different source count than the fragments.
        let (mut h, mut p) = dgs[k].clone();
        p[0] = 1;
        p[1] = 0;
        a.push(0.0, &dgs[0].0, dgs[0].1.clone()).unwrap();
        assert!(a.push(0.0, &h, p.clone()).is_err());
        // Too many shards.
        h.fragments = 300;
        assert!(a.push(0.0, &h, dgs[k].1.clone()).is_err());
        // Too short.
        assert!(a.push(0.0, &dgs[k].0, vec![1]).is_err());
        // A corrupted repair shard with a lost fragment: reconstruction gives a different frame,
        // which the length prefixes usually catch; it never panics.
        let mut b = Assembler::new();
        let (rh, mut rp) = dgs[k].clone();
        for x in rp.iter_mut().skip(2) {
            *x ^= 0x5a;
        }
        for (h, p) in dgs.iter().skip(1).take(k - 1) {
            b.push(0.0, h, p.clone()).unwrap();
        }
        let _ = b.push(0.0, &rh, rp);
        let _ = b.pop(0.0);
        assert_eq!(a.stats().bad_repairs, 3);
    }

    #[test]
    fn loss_runs_are_counted_within_frames_across_fragments_and_repairs() {
        let dgs = frame(3, &access_unit(5000), 2);
        let k = dgs.len() - 2;
        let mut a = Assembler::new();
        // The last fragment and the first repair lost: one run of two.
        for (i, (h, p)) in dgs.iter().enumerate() {
            if i != k - 1 && i != k {
                a.push(0.0, h, p.clone()).unwrap();
            }
        }
        a.pop(0.0).unwrap();
        let b = a.take_bursts();
        assert_eq!((b.followed, b.again), (2, 1));
        assert_eq!(b.mean_burst(), Some(2.0));
        assert_eq!(a.take_bursts(), LossReport::default());
    }

    #[test]
    fn repair_grows_with_loss_and_burst_and_is_zero_without_loss() {
        assert_eq!(repair_count(10, 0.0, 1.0, 0.01), 0);
        assert_eq!(repair_count(10, f64::NAN, 1.0, 0.01), 0);
        let m1 = repair_count(10, 0.01, 1.0, 0.01);
        let m5 = repair_count(10, 0.05, 1.0, 0.01);
        let m10 = repair_count(10, 0.10, 1.0, 0.01);
        let b5 = repair_count(10, 0.05, 3.0, 0.01);
        assert!(1 <= m1 && m1 < m5 && m5 < m10, "{m1} {m5} {m10}");
        assert!(b5 > m5, "bursts need more: {b5} vs {m5}");
        // At 5 % independent loss, 10 fragments and 3 repairs: P[more than 3 of 13 lost] =
        // 0.0031 (binomial), with 2: 0.0196.
        assert_eq!(m5, 3);
        assert!((frame_loss(13, 3, 0.05, 1.0) - 0.003_103).abs() < 1e-5);
        assert!((frame_loss(12, 2, 0.05, 1.0) - 0.019_568).abs() < 1e-5);
        // Bursts: a frame of 1 datagram is lost with the loss rate whatever the bursts.
        assert!((frame_loss(1, 0, 0.05, 3.0) - 0.05).abs() < 1e-12);
        // All of 4 lost in one burst of mean 3: 0.05 · (2/3)³.
        assert!((frame_loss(4, 3, 0.05, 3.0) - 0.05 * (2.0f64 / 3.0).powi(3)).abs() < 1e-9);
        assert!(repair_count(255, 0.5, 1.0, 0.01) <= 1);
        assert_eq!(repair_count(300, 0.5, 1.0, 0.01), 0);
    }

    #[test]
    fn the_meter_counts_losses_and_late_arrivals() {
        let mut m = LossMeter::new();
        // Fragments 1–7 and repairs 8–10 of one count: 3–4 lost, and 7–8 (a fragment and a
        // repair: one run).
        for s in [1u64, 2, 5, 6] {
            m.observe(Kind::Video, s);
        }
        m.observe(Kind::Repair, 9);
        m.observe(Kind::Repair, 10);
        let r = m.take();
        assert_eq!((r.expected, r.lost), (10, 4));
        m.observe(Kind::Video, 7); // late: was counted lost
        m.observe(Kind::Video, 11);
        let r = m.take();
        assert_eq!((r.expected, r.lost), (1, 0));
        assert_eq!(m.total().lost, 3);
        assert!(LossReport::decode(&m.total().encode()).is_ok());
    }
}
