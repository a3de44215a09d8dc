//! The UDP session against unauthenticated traffic, with real sockets on loopback: the sites shake
//! hands before anything flows, the remote site learns and follows its peer only from datagrams
//! that authenticate under the session's key, the operator takes datagrams only from the address
//! it connected to, and what either rejects is counted by reason and by source.

use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use teletwin::haptics::DeviceState;
use teletwin::net::handshake::{Keying, Link, Opened, Role};
use teletwin::net::transport::{Transport, UdpTransport};
use teletwin::net::wire::{Control, Header, Kind, Sender};
use teletwin::session::{OperatorSite, OperatorSiteConfig, RemoteSite, RemoteSiteConfig};
use teletwin::sim::Scene;

mod common;
use common::default_scene as scene;

const KEY: [u8; 32] = [7; 32];
const PSK: Keying = Keying::PreShared(KEY);

fn hand(scene: &Scene, t: f64) -> DeviceState {
    let mut q = scene.view_mapping().hand_for(&scene.arm.home3());
    q[0] += 0.3 * (t * 2.0).sin();
    DeviceState {
        t,
        device_t: t,
        joints: q,
        ..Default::default()
    }
}

fn state_mode() -> (RemoteSiteConfig, OperatorSiteConfig) {
    (
        RemoteSiteConfig {
            video: None,
            ..Default::default()
        },
        OperatorSiteConfig {
            video: false,
            ..Default::default()
        },
    )
}

/// Run both sites over real sockets for `ticks` ms of loop time (as fast as they go), the
/// remote listening: `around(addr, run)` is given the remote's address once it is bound and
/// calls `run` to run the session (sending what it likes before or while).
fn session(
    ticks: u64,
    around: impl FnOnce(&str, &mut dyn FnMut()),
) -> (RemoteSite<UdpTransport>, OperatorSite<UdpTransport>) {
    session_keyed(&PSK, ticks, around)
}

fn session_keyed(
    operator_key: &Keying,
    ticks: u64,
    around: impl FnOnce(&str, &mut dyn FnMut()),
) -> (RemoteSite<UdpTransport>, OperatorSite<UdpTransport>) {
    let (scene, model) = scene();
    let (rc, oc) = state_mode();
    let listen = UdpTransport::listen("127.0.0.1:0").unwrap();
    let addr = listen.local_addr().unwrap().to_string();
    let mut remote = RemoteSite::new(&scene, &model, &rc, listen, &PSK).unwrap();
    let mut op = None;
    around(&addr, &mut || {
        // Let whatever was sent arrive, and the remote see it, before the operator starts.
        std::thread::sleep(std::time::Duration::from_millis(20));
        remote.step(0.0).unwrap();
        let transport = UdpTransport::connect(&addr).unwrap();
        let o = op.insert(OperatorSite::new(&oc, transport, operator_key).unwrap());
        for k in 1..=ticks {
            let t = k as f64 * 1e-3;
            o.step(t, Some(&hand(&scene, t))).unwrap();
            remote.step(t).unwrap();
            if k % 50 == 0 {
                // Loopback delivers within microseconds; a little wall time keeps the two
                // sockets' queues as they would be at 1 kHz.
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
        }
    });
    (remote, op.expect("the session ran"))
}

#[test]
fn a_garbage_datagram_before_the_operator_does_not_take_the_session() {
    let attacker = UdpSocket::bind("127.0.0.1:0").unwrap();
    let attacker_addr = attacker.local_addr().unwrap().to_string();
    let (remote, op) = session(2000, |addr, run| {
        let junk: Vec<u8> = (0..100u32).map(|i| (i * 37 % 251) as u8).collect();
        attacker.send_to(&junk, addr).unwrap();
        run();
    });
    // The operator binds the wildcard address: its port says who it is.
    let op_port = op.transport().local_addr().unwrap().port();
    assert_eq!(
        remote.transport().peer().map(|a| a.port()),
        Some(op_port),
        "the peer is the operator"
    );
    assert!(op.stats().shown >= 40, "{} frames shown", op.stats().shown);
    assert!(remote.stats().controls >= 40, "{}", remote.stats().controls);
    assert_eq!(remote.rejected(), 1);
    let sources = remote.transport().rejected_sources();
    assert_eq!(sources, vec![(attacker_addr, 1)]);
    assert_eq!(remote.rejected_by_reason().values().sum::<u64>(), 1);
}

/// Forged datagrams from another port at full speed while `f` runs: half sealed under another
/// key (they pass the header checks and fail authentication), half garbage.
fn flood<R>(target: &str, f: impl FnOnce() -> R) -> (R, u64) {
    let stop = Arc::new(AtomicBool::new(false));
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let target = target.to_string();
    let s2 = stop.clone();
    let t = std::thread::spawn(move || {
        let mut forger = Sender::new(&[9; 32], 0);
        let mut buf = Vec::new();
        let mut n = 0u64;
        while !s2.load(Ordering::Relaxed) {
            let c = Control {
                joints: [1.0, 1.0, 1.0],
                gimbal: [0.0; 3],
                buttons: 1,
                operator_t: 1.0,
                head: None,
            };
            forger
                .seal(Header::new(Kind::Control), &c.encode(), &mut buf)
                .unwrap();
            let _ = sock.send_to(&buf, &target);
            let _ = sock.send_to(&[0xAB; 64], &target);
            n += 2;
            if n.is_multiple_of(64) {
                std::thread::yield_now();
            }
        }
        n
    });
    let r = f();
    stop.store(true, Ordering::Relaxed);
    (r, t.join().unwrap())
}

#[test]
fn a_forged_flood_is_counted_and_leaves_the_session_as_it_was() {
    let (clean_remote, clean_op) = session(3000, |_, run| run());
    let (clean_shown, clean_controls) = (clean_op.stats().shown, clean_remote.stats().controls);
    let mut sent = 0;
    let (remote, op) = session(3000, |addr, run| sent = flood(addr, run).1);
    let (shown, controls) = (op.stats().shown, remote.stats().controls);
    println!(
        "clean: {clean_shown} shown, {clean_controls} controls; flood of {sent}: {shown} shown, {controls} controls, {} rejected {:?}",
        remote.rejected(),
        remote.rejected_by_reason()
    );
    let within = |a: u64, b: u64| (a as f64 - b as f64).abs() <= 0.1 * b as f64;
    assert!(within(shown, clean_shown), "{shown} vs {clean_shown}");
    assert!(
        within(controls, clean_controls),
        "{controls} vs {clean_controls}"
    );
    assert!(remote.rejected() > 100, "{}", remote.rejected());
    let by = remote.rejected_by_reason();
    assert!(
        by.get("auth").copied().unwrap_or(0) > 0 && by.get("magic").copied().unwrap_or(0) > 0,
        "{by:?}"
    );
    let sources = remote.transport().rejected_sources();
    assert_eq!(sources.len(), 1, "{sources:?}");
    assert_eq!(sources[0].1, remote.rejected());
    assert_eq!(
        remote.transport().peer().map(|a| a.port()),
        Some(op.transport().local_addr().unwrap().port())
    );
}

#[test]
fn a_peer_that_moves_is_followed_once_it_authenticates() {
    let (scene, model) = scene();
    let (rc, _) = state_mode();
    let listen = UdpTransport::listen("127.0.0.1:0").unwrap();
    let addr = listen.local_addr().unwrap();
    let mut remote = RemoteSite::new(&scene, &model, &rc, listen, &PSK).unwrap();
    let (a, b, c) = (
        UdpSocket::bind("127.0.0.1:0").unwrap(),
        UdpSocket::bind("127.0.0.1:0").unwrap(),
        UdpSocket::bind("127.0.0.1:0").unwrap(),
    );
    for s in [&a, &b] {
        s.set_nonblocking(true).unwrap();
    }
    // The operator's end of the session, shaken hands by hand from socket a.
    let mut op = Link::new(&PSK, Role::Operator).unwrap();
    let mut buf = Vec::new();
    assert!(op.hello(0.0, &mut buf).unwrap());
    a.send_to(&buf, addr).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(5));
    remote.step(0.0).unwrap();
    assert!(!remote.established(), "a hello alone establishes nothing");
    assert_eq!(
        remote.transport().peer(),
        None,
        "nor makes its sender the peer"
    );
    std::thread::sleep(std::time::Duration::from_millis(5));
    let mut b2 = [0u8; 2048];
    let n = a
        .recv(&mut b2)
        .expect("the welcome comes back to the hello's source");
    assert!(matches!(op.open(0.0, &b2[..n]), Opened::Welcomed));
    // The confirm: the remote takes the session, and its sender as the peer, on it.
    assert!(op.hello(0.0, &mut buf).unwrap());
    a.send_to(&buf, addr).unwrap();
    let control = |t: f64| Control {
        joints: hand(&scene, t).joints,
        gimbal: [0.0; 3],
        buttons: 0,
        operator_t: t,
        head: None,
    };
    let received = |s: &UdpSocket| {
        let mut n = 0;
        let mut b = [0u8; 2048];
        while s.recv(&mut b).is_ok() {
            n += 1;
        }
        n
    };
    let mut forger = Sender::new(&[1; 32], 0);
    let mut k = 1u64;
    let mut run =
        |from: &UdpSocket, forged: bool, ticks: u64, remote: &mut RemoteSite<UdpTransport>| {
            for _ in 0..ticks {
                let t = k as f64 * 1e-3;
                if k.is_multiple_of(40) {
                    let h = Header::new(Kind::Control);
                    let p = control(t).encode();
                    if forged {
                        forger.seal(h, &p, &mut buf).unwrap();
                    } else {
                        assert!(op.seal(h, &p, &mut buf).unwrap());
                    }
                    from.send_to(&buf, addr).unwrap();
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                remote.step(t).unwrap();
                k += 1;
            }
        };
    run(&a, false, 500, &mut remote);
    assert!(remote.established());
    assert_eq!(remote.transport().peer(), Some(a.local_addr().unwrap()));
    assert!(received(&a) > 5);
    // A datagram under another key from a third address moves nothing.
    run(&c, true, 100, &mut remote);
    assert_eq!(remote.transport().peer(), Some(a.local_addr().unwrap()));
    // The operator's traffic now comes from b (a new port, as after a NAT rebinding).
    run(&b, false, 500, &mut remote);
    assert_eq!(remote.transport().peer(), Some(b.local_addr().unwrap()));
    assert_eq!(remote.transport().peer_changes(), 1);
    let _ = received(&a);
    run(&b, false, 300, &mut remote);
    assert!(received(&b) > 5, "the remote sends to the new address");
    assert_eq!(received(&a), 0, "and no longer to the old one");
    assert!(remote.rejected() >= 1);
    assert_eq!(remote.sessions(), 1);
}

/// Handshakes made by hand with `remote` from `sock` at `t`: the hello and the confirm sent,
/// as a recording of the session start would hold them.
fn recorded_start(
    remote: &mut RemoteSite<UdpTransport>,
    sock: &UdpSocket,
    t: f64,
) -> (Vec<u8>, Vec<u8>) {
    let addr = remote.transport().local_addr().unwrap();
    let mut op = Link::new(&PSK, Role::Operator).unwrap();
    let (mut hello, mut confirm) = (Vec::new(), Vec::new());
    assert!(op.hello(t, &mut hello).unwrap());
    sock.send_to(&hello, addr).unwrap();
    let mut b = [0u8; 2048];
    let mut n = 0;
    common::wait_until("the welcome", || {
        remote.step(t).unwrap();
        sock.recv(&mut b).map(|len| n = len).is_ok()
    });
    assert!(matches!(op.open(t, &b[..n]), Opened::Welcomed));
    assert!(op.hello(t, &mut confirm).unwrap());
    sock.send_to(&confirm, addr).unwrap();
    let sessions = remote.sessions();
    common::wait_until("the session", || {
        remote.step(t).unwrap();
        remote.sessions() > sessions
    });
    (hello, confirm)
}

#[test]
fn recorded_session_starts_replayed_deny_no_new_session() {
    let (scene, model) = scene();
    let (rc, oc) = state_mode();
    for k in 1..=8usize {
        let listen = UdpTransport::listen("127.0.0.1:0").unwrap();
        let addr = listen.local_addr().unwrap();
        let mut remote = RemoteSite::new(&scene, &model, &rc, listen, &PSK).unwrap();
        // K earlier operator processes' session starts, recorded.
        let earlier = UdpSocket::bind("127.0.0.1:0").unwrap();
        earlier.set_nonblocking(true).unwrap();
        let recorded: Vec<(Vec<u8>, Vec<u8>)> = (0..k)
            .map(|_| recorded_start(&mut remote, &earlier, 0.0))
            .collect();
        assert_eq!(remote.sessions(), k as u64);
        // Replayed round-robin at 200 a second from another address while a new operator starts.
        let stop = Arc::new(AtomicBool::new(false));
        let replayer = {
            let stop = stop.clone();
            std::thread::spawn(move || {
                let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
                let mut sent = 0u64;
                for (hello, confirm) in recorded.iter().cycle() {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    for d in [hello, confirm] {
                        sock.send_to(d, addr).unwrap();
                        sent += 1;
                        std::thread::sleep(std::time::Duration::from_millis(5));
                    }
                }
                sent
            })
        };
        std::thread::sleep(std::time::Duration::from_millis(50));
        let transport = UdpTransport::connect(&addr.to_string()).unwrap();
        let mut op = OperatorSite::new(&oc, transport, &PSK).unwrap();
        // Until the operator has shown 10 frames, at least 1.5 s of loop time (300 replays).
        let mut t = 0.0;
        let mut k_tick = 0u64;
        while t < 1.5 || op.stats().shown < 10 {
            k_tick += 1;
            t = k_tick as f64 * 1e-3;
            op.step(t, Some(&hand(&scene, t))).unwrap();
            remote.step(t).unwrap();
            std::thread::sleep(std::time::Duration::from_micros(200));
            assert!(t < 120.0, "K = {k}: the operator never got its video");
        }
        stop.store(true, Ordering::Relaxed);
        let replayed = replayer.join().unwrap();
        assert!(replayed >= 100, "K = {k}: {replayed} replayed");
        let at = op.stats().established_at.expect("established");
        assert!(at < 0.5, "K = {k}: established at {at} s");
        assert_eq!(
            remote.sessions(),
            k as u64 + 1,
            "K = {k}: no old session made again"
        );
        assert!(
            remote.stats().controls >= 10,
            "K = {k}: {}",
            remote.stats().controls
        );
        // The operator binds the wildcard address: its port says who it is.
        assert_eq!(
            remote.transport().peer().map(|a| a.port()),
            Some(op.transport().local_addr().unwrap().port()),
            "K = {k}: the peer is the new operator"
        );
    }
}

#[test]
fn a_wrong_key_gets_silence_and_a_dead_address_is_told_apart() {
    // A remote with another key: the hellos are rejected and counted, nothing comes back.
    let (remote, op) = session_keyed(&Keying::PreShared([8; 32]), 1500, |_, run| run());
    assert!(!op.established() && !remote.established());
    assert!(op.stats().hellos >= 3, "{}", op.stats().hellos);
    assert_eq!(
        remote.rejected_by_reason().get("auth").copied(),
        Some(op.stats().hellos),
        "{:?}",
        remote.rejected_by_reason()
    );
    assert_eq!(remote.stats().datagrams + remote.stats().welcomes, 0);
    assert_eq!((op.stats().shown, op.stats().authenticated), (0, 0));
    assert_eq!(remote.transport().peer(), None);
    // Something listens there: not "unreachable".
    let (remote, mut op) = session_keyed(&Keying::PreShared([8; 32]), 300, |_, run| run());
    assert!(!op.unreachable());
    drop(remote);
    // Nothing listens at the address any more: the ICMP port unreachable says so.
    assert!(op.unreachable());
}

#[test]
fn the_handshake_ends_within_a_round_trip_and_video_follows() {
    let (remote, op) = session(400, |_, run| run());
    let at = op.stats().established_at.expect("established");
    assert!(at < 0.05, "established at {at} s");
    assert_eq!(remote.sessions(), 1);
    assert!(op.stats().hellos <= 2, "{}", op.stats().hellos);
    assert!(op.stats().shown >= 5, "{}", op.stats().shown);
}

#[test]
fn the_operator_drops_datagrams_from_other_addresses_unread_and_counts_them() {
    let listen = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut op = UdpTransport::connect(&listen.local_addr().unwrap().to_string()).unwrap();
    let op_addr = op.local_addr().unwrap();
    let stranger = UdpSocket::bind("127.0.0.1:0").unwrap();
    for _ in 0..3 {
        stranger.send_to(b"hello", op_addr).unwrap();
    }
    listen.send_to(b"from the remote", op_addr).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    let mut buf = Vec::new();
    assert!(op.recv(0.0, &mut buf).unwrap());
    assert_eq!(buf, b"from the remote");
    assert!(!op.recv(0.0, &mut buf).unwrap());
    assert_eq!(
        op.rejected_sources(),
        vec![(stranger.local_addr().unwrap().to_string(), 3)]
    );
}
