//! The video path end to end: the twin rendered, HEVC-encoded, fragmented into authenticated
//! datagrams, carried by the emulated link or real UDP, reassembled, decoded and displayed.

use teletwin::haptics::DeviceState;
use teletwin::media::codec::{psnr, CodecConfig, Decoder, Encoder};
use teletwin::media::render::{Poses, Renderer};
use teletwin::net::handshake::Keying;
use teletwin::net::transport::{emulated_pair, Emulated, NetemConfig, Transport, UdpTransport};
use teletwin::session::operator::Recovery;
use teletwin::session::{
    FecMode, OperatorSite, OperatorSiteConfig, RemoteSite, RemoteSiteConfig, RemoteStats,
};
use teletwin::sim::{Model, Scene, Twin};

/// Over UDP the sites shake hands; over the emulated link (one process) they start with the
/// session key shared, as trials do, so that frame timing is the link's alone.
const KEY: Keying = Keying::PreShared([42; 32]);
const SHARED: Keying = Keying::Session([42; 32]);

mod common;
use common::default_scene as scene;

/// The hand at the scene's home pose, sweeping the base joint slowly.
fn hand(scene: &Scene, t: f64) -> DeviceState {
    let mut q = scene.view_mapping().hand_for(&scene.arm.home3());
    q[0] += 0.4 * (t * 1.5).sin();
    DeviceState {
        t,
        device_t: t,
        joints: q,
        ..Default::default()
    }
}

#[test]
fn the_rendered_scene_survives_hevc_at_the_default_bitrate() {
    let (scene, model) = scene();
    let mut twin = Twin::new(&scene, &model).unwrap();
    let cfg = CodecConfig::default();
    let mut r = Renderer::new(&scene, &model, cfg.width, cfg.height).unwrap();
    let mut enc = Encoder::new(&cfg).unwrap();
    let mut dec = Decoder::new().unwrap();
    let mut worst = f64::INFINITY;
    let mut bytes = 0;
    for k in 0..48 {
        twin.set_arm_targets(&[0.5 * (k as f64 / 10.0).sin(), 0.9, -1.6]);
        for _ in 0..42 {
            twin.step();
        }
        let img = r.render(&Poses::of(&twin, &model)).unwrap();
        let au = enc.encode(&img).unwrap().unwrap();
        bytes += au.data.len();
        let out = dec.decode(&au.data).unwrap().unwrap();
        worst = worst.min(psnr(&img, &out).unwrap());
    }
    let kbps = bytes as f64 * 8.0 / 2.0 / 1000.0;
    println!("worst PSNR {worst:.1} dB at {kbps:.0} kbit/s");
    assert!(worst >= 35.0, "PSNR {worst:.1} dB");
}

/// A remote site sending 320×240 video at 800 kbit/s; on a virtual clock (`charge_compute`
/// false) its frames leave at their tick, so that the run does not depend on the machine's load.
fn small_remote<T: Transport>(
    scene: &Scene,
    model: &Model,
    transport: T,
    charge_compute: bool,
    keying: &Keying,
) -> RemoteSite<T> {
    RemoteSite::new(scene, model, &small(charge_compute), transport, keying).unwrap()
}

fn small(charge_compute: bool) -> RemoteSiteConfig {
    RemoteSiteConfig {
        video: Some(CodecConfig {
            width: 320,
            height: 240,
            bitrate_kbps: 800,
            ..Default::default()
        }),
        charge_compute,
        ..Default::default()
    }
}

/// Run both sites over an emulated link on a virtual clock for `secs`; `during(t, up, down)`
/// may reconfigure the link. Returns the operator site and the display times and frame ids.
fn run_emulated(
    secs: f64,
    latency_ms: f64,
    mut during: impl FnMut(f64, &Emulated, &Emulated),
) -> (OperatorSite<Emulated>, Vec<(f64, u32)>) {
    let (scene, model) = scene();
    let (op_end, remote_end) = emulated_pair(
        &NetemConfig::delay(latency_ms / 2.0),
        &NetemConfig::delay(latency_ms / 2.0),
    )
    .unwrap();
    let (up_ctl, down_ctl) = (op_end.clone(), remote_end.clone());
    let mut remote = small_remote(&scene, &model, remote_end, false, &SHARED);
    let op_config = OperatorSiteConfig {
        charge_compute: false,
        ..Default::default()
    };
    let mut op = OperatorSite::new(&op_config, op_end, &SHARED).unwrap();
    let mut shown = Vec::new();
    let mut k = 0u64;
    loop {
        let t = k as f64 * 1e-3;
        if t > secs {
            break;
        }
        during(t, &up_ctl, &down_ctl);
        let h = hand(&scene, t);
        if op.step(t, Some(&h)).unwrap() {
            let d = op.latest().unwrap();
            shown.push((d.shown_at, d.frame_id));
        }
        remote.step(t).unwrap();
        k += 1;
    }
    (op, shown)
}

fn in_order(shown: &[(f64, u32)]) {
    for w in shown.windows(2) {
        assert!(w[1].1 > w[0].1, "frame {} shown after {}", w[1].1, w[0].1);
    }
}

/// Compute charged through the stopwatch: with every render + encode measured at 30 ms and every
/// decode at 5 ms, each frame is shown exactly 35 ms (to the 1 ms tick) later than with nothing
/// charged. The sites read no clock of their own, so the charge is what their stopwatch says.
#[test]
fn charged_compute_delays_each_frame_by_what_the_stopwatch_measured() {
    use std::collections::BTreeMap;
    use std::time::Duration;
    use teletwin::session::clock::Stopwatch;
    let run = |charge: bool| -> BTreeMap<u32, f64> {
        let (scene, model) = scene();
        let (op_end, remote_end) =
            emulated_pair(&NetemConfig::delay(50.0), &NetemConfig::delay(50.0)).unwrap();
        let mut remote = small_remote(&scene, &model, remote_end, charge, &SHARED);
        remote.set_stopwatch(Stopwatch::Fixed(Duration::from_millis(30)));
        let config = OperatorSiteConfig {
            charge_compute: charge,
            ..Default::default()
        };
        let mut op = OperatorSite::new(&config, op_end, &SHARED).unwrap();
        op.set_stopwatch(Stopwatch::Fixed(Duration::from_millis(5)));
        let mut shown = BTreeMap::new();
        for k in 0..=2000u64 {
            let t = k as f64 * 1e-3;
            if op.step(t, Some(&hand(&scene, t))).unwrap() {
                let d = op.latest().unwrap();
                shown.insert(d.frame_id, d.shown_at);
            }
            remote.step(t).unwrap();
        }
        shown
    };
    let (free, charged) = (run(false), run(true));
    let mut matched = 0;
    for (id, at) in &charged {
        if let Some(f) = free.get(id) {
            let later_ms = (at - f) * 1e3;
            assert!(
                (later_ms - 35.0).abs() <= 1.0 + 1e-6,
                "frame {id} shown {later_ms:.3} ms later"
            );
            matched += 1;
        }
    }
    assert!(matched >= 30, "{matched} frames in both runs");
}

#[test]
fn frames_stream_over_the_emulated_link_with_their_latency() {
    let (op, shown) = run_emulated(3.0, 200.0, |_, _, _| {});
    let s = op.stats();
    println!(
        "{} frames shown, decode median {:?} ms, glass-to-glass {:?}",
        s.shown,
        teletwin::stats::Percentiles::of(&s.decode_ms),
        teletwin::stats::Percentiles::of(&s.glass_to_glass_ms)
    );
    // 3 s at 24 fps less the 200 ms before the first arrives.
    assert!(s.shown >= 65, "{}", s.shown);
    assert_eq!(s.keyframe_requests, 0);
    in_order(&shown);
    let g2g = teletwin::stats::Percentiles::of(&s.glass_to_glass_ms);
    // The round trip plus up to a frame's wait at each end (a virtual clock: no compute).
    assert!((200.0..290.0).contains(&g2g.median), "{g2g:?}");
    let d = op.latest().unwrap();
    assert!(d.image.is_some() && d.state.is_some());
}

/// Frames that follow the controls: on a virtual clock, with 10 ms each way, a control sent on
/// the operator's tick reaches the remote 10 ms after the remote's own frame tick, so that on
/// the fixed ticks it waits 31.7 ms for the next one; following the controls, the frame answering
/// it leaves on the tick the control is applied on. The first control comes within half an
/// interval of a tick frame and waits that half out, after which the frames stay locked on.
#[test]
fn frames_that_follow_the_controls_do_not_wait_for_the_remotes_tick() {
    let run = |follow: bool| {
        let (scene, model) = scene();
        let (op_end, remote_end) =
            emulated_pair(&NetemConfig::delay(10.0), &NetemConfig::delay(10.0)).unwrap();
        let config = RemoteSiteConfig {
            video: None,
            charge_compute: false,
            frames_follow_controls: follow,
            ..Default::default()
        };
        let mut remote = RemoteSite::new(&scene, &model, &config, remote_end, &SHARED).unwrap();
        let op_config = OperatorSiteConfig {
            charge_compute: false,
            video: false,
            ..Default::default()
        };
        let mut op = OperatorSite::new(&op_config, op_end, &SHARED).unwrap();
        for k in 0..3000u64 {
            let t = k as f64 * 1e-3;
            op.step(t, Some(&hand(&scene, t))).unwrap();
            remote.step(t).unwrap();
        }
        let s = op.stats();
        (
            teletwin::stats::Percentiles::of(&s.glass_to_glass_ms),
            s.shown,
        )
    };
    let (on_tick, shown_on_tick) = run(false);
    let (follow, shown_follow) = run(true);
    println!("on the tick {on_tick:?} ({shown_on_tick} shown); following {follow:?} ({shown_follow} shown)");
    // 20 ms of link and up to a tick of the loop each way.
    assert!(follow.median <= 22.0 && follow.p95 <= 22.0, "{follow:?}");
    assert!(on_tick.median >= 50.0, "{on_tick:?}");
    // Still 24 frames a second, give or take the lock-on.
    assert!(
        shown_follow.abs_diff(shown_on_tick) <= 2,
        "{shown_follow} vs {shown_on_tick}"
    );
}

#[test]
fn the_stream_recovers_within_a_second_of_random_loss_ending() {
    let lossy = NetemConfig {
        delay_ms: 50.0,
        loss: 0.1,
        seed: 3,
        ..Default::default()
    };
    let clean = NetemConfig::delay(50.0);
    let (op, shown) = run_emulated(5.0, 100.0, |t, _up, down| {
        if (t - 1.0).abs() < 5e-4 {
            down.reconfigure(&lossy).unwrap();
        }
        if (t - 3.0).abs() < 5e-4 {
            down.reconfigure(&clean).unwrap();
        }
    });
    let s = op.stats();
    println!(
        "{} shown, {} skipped, {} keyframe requests, {} of {} video datagrams lost, {} frames repaired",
        s.shown,
        s.skipped,
        s.keyframe_requests,
        s.video_datagrams.lost,
        s.video_datagrams.expected,
        s.assembly.repaired
    );
    in_order(&shown);
    // The losses were noticed; whether the repair datagrams made up for all of them (no keyframe
    // asked for) depends on where they fell.
    assert!(s.video_datagrams.lost > 0, "losses were noticed");
    assert!(s.assembly.repaired + s.keyframe_requests > 0, "{s:?}");
    // After the loss ends (plus the link's delay), frames flow again within a second, and keep
    // flowing to the end.
    let after: Vec<f64> = shown.iter().map(|x| x.0).filter(|t| *t > 3.05).collect();
    let first = after.first().copied().unwrap_or(f64::INFINITY);
    assert!(first < 3.05 + 1.0, "first frame after the loss at {first}");
    assert!(after.len() >= 40, "{} frames in the last 2 s", after.len());
}

#[test]
fn the_stream_recovers_after_a_200_ms_blackout() {
    let blackout = NetemConfig {
        delay_ms: 50.0,
        loss: 1.0,
        ..Default::default()
    };
    let clean = NetemConfig::delay(50.0);
    let (op, shown) = run_emulated(4.0, 100.0, |t, _up, down| {
        if (t - 1.5).abs() < 5e-4 {
            down.reconfigure(&blackout).unwrap();
        }
        if (t - 1.7).abs() < 5e-4 {
            down.reconfigure(&clean).unwrap();
        }
    });
    in_order(&shown);
    let s = op.stats();
    assert!(s.keyframe_requests > 0);
    let first = shown
        .iter()
        .map(|x| x.0)
        .find(|t| *t > 1.75)
        .unwrap_or(f64::INFINITY);
    assert!(
        first < 1.75 + 1.0,
        "first frame after the blackout at {first}"
    );
}

#[test]
fn frames_and_control_round_trip_over_udp_between_threads() {
    udp_round_trip(false);
}

/// The live loops' video: drawn and encoded on a thread of its own while the physics steps on;
/// the frames still arrive in order and decode, and each is sent once it is ready.
#[test]
fn pipelined_frames_round_trip_over_udp_between_threads() {
    let (remote, shown) = udp_round_trip(true);
    assert!(remote.frames >= 30, "{remote:?}");
    // Every frame the video thread finished was sent, with the time it took.
    assert!(remote.render_ms.len() as u64 >= remote.frames, "{remote:?}");
    in_order(&shown);
}

/// Both sites in real time over UDP until 30 frames were shown and 30 controls applied; the
/// remote's stats and the frames shown (display time, frame id).
fn udp_round_trip(pipelined: bool) -> (teletwin::session::RemoteStats, Vec<(f64, u32)>) {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    let (scene, model) = scene();
    let remote_sock = UdpTransport::listen("127.0.0.1:0").unwrap();
    let addr = remote_sock.local_addr().unwrap().to_string();
    let op_sock = UdpTransport::connect(&addr).unwrap();
    let start = std::time::Instant::now();
    // Both sites run in real time until the operator has shown 30 frames and the remote has
    // applied 30 controls: how long that takes depends on the machine's load, what is asserted
    // does not. `HANG` only stops a run that would never get there.
    const WANTED: u64 = 30;
    let stop = Arc::new(AtomicBool::new(false));
    let applied = Arc::new(AtomicU64::new(0));
    let remote = std::thread::spawn({
        let (scene, model) = (scene.clone(), model.clone());
        let (stop, applied) = (stop.clone(), applied.clone());
        move || {
            let config = RemoteSiteConfig {
                pipelined,
                ..small(true)
            };
            let mut remote = RemoteSite::new(&scene, &model, &config, remote_sock, &KEY).unwrap();
            pace(start, |t| {
                remote.step(t).unwrap();
                applied.store(remote.stats().controls, Ordering::Release);
                !stop.load(Ordering::Acquire)
            });
            remote.stats().clone()
        }
    });
    let mut op = OperatorSite::new(&OperatorSiteConfig::default(), op_sock, &KEY).unwrap();
    let mut shown = Vec::new();
    pace(start, |t| {
        let h = hand(&scene, t);
        if op.step(t, Some(&h)).unwrap() {
            let d = op.latest().unwrap();
            assert!(d.image.is_some());
            shown.push((d.shown_at, d.frame_id));
        }
        op.stats().shown < WANTED || applied.load(Ordering::Acquire) < WANTED
    });
    stop.store(true, Ordering::Release);
    let remote_stats = remote.join().unwrap();
    let controls = remote_stats.controls;
    let s = op.stats();
    println!(
        "{} shown, {controls} controls applied in {:.1} s, rtt {:?}",
        s.shown,
        start.elapsed().as_secs_f64(),
        teletwin::stats::Percentiles::of(&s.rtt_ms)
    );
    assert!(s.shown >= WANTED, "{}", s.shown);
    assert!(controls >= WANTED, "{controls}");
    assert!(!s.rtt_ms.is_empty());
    (remote_stats, shown)
}

/// Call `f` at every millisecond of wall time since `start` until it returns false (at most
/// `common::HANG`, which only a hang reaches).
fn pace(start: std::time::Instant, mut f: impl FnMut(f64) -> bool) {
    let mut k = 0u64;
    loop {
        assert!(start.elapsed() < common::HANG, "hung");
        let target = k as f64 * 1e-3;
        let now = start.elapsed().as_secs_f64();
        if now < target {
            std::thread::sleep(std::time::Duration::from_secs_f64(target - now));
        }
        if !f(start.elapsed().as_secs_f64()) {
            break;
        }
        k += 1;
    }
}

#[test]
fn a_transport_is_a_trait_object() {
    let (a, _b) = emulated_pair(&NetemConfig::default(), &NetemConfig::default()).unwrap();
    let mut t: Box<dyn Transport> = Box::new(a);
    t.send(0.0, b"x").unwrap();
}

/// Both sites at 320×240 over a 200 ms round trip whose downlink loses `loss` in bursts of mean
/// `burst`, for `secs` on a virtual clock, with the remote's repair and the operator's
/// recovery; returns the operator site and the frames the remote sent in time to arrive.
fn through_loss(
    secs: f64,
    loss: f64,
    burst: f64,
    fec: FecMode,
    recovery: Recovery,
) -> (OperatorSite<Emulated>, RemoteStats, u64) {
    let (scene, model) = scene();
    let down = NetemConfig {
        seed: 11,
        ..NetemConfig::delay(100.0)
    }
    .with_loss(loss, burst)
    .unwrap();
    let (op_end, remote_end) = emulated_pair(&NetemConfig::delay(100.0), &down).unwrap();
    let refresh = matches!(recovery, Recovery::Refresh { .. });
    let config = RemoteSiteConfig {
        video: Some(CodecConfig {
            width: 320,
            height: 240,
            bitrate_kbps: 800,
            intra_refresh: refresh,
            keyint: if refresh { 12 } else { 48 },
            ..Default::default()
        }),
        charge_compute: false,
        fec,
        ..Default::default()
    };
    let mut remote = RemoteSite::new(&scene, &model, &config, remote_end, &SHARED).unwrap();
    let op_config = OperatorSiteConfig {
        charge_compute: false,
        recovery,
        ..Default::default()
    };
    let mut op = OperatorSite::new(&op_config, op_end, &SHARED).unwrap();
    // The remote stops at `secs`; the operator goes on until what it sent has arrived.
    for k in 0..=((secs + 0.3) * 1000.0) as u64 {
        let t = k as f64 * 1e-3;
        op.step(t, Some(&hand(&scene, t))).unwrap();
        if t <= secs {
            remote.step(t).unwrap();
        }
    }
    let sent = remote.stats().frames;
    (op, remote.stats().clone(), sent)
}

fn shown_share(op: &OperatorSite<Emulated>, sent: u64) -> f64 {
    op.stats().shown as f64 / sent as f64
}

#[test]
fn repair_and_intra_refresh_keep_the_video_going_through_loss() {
    let refresh = Recovery::Refresh { heal_frames: 24 };
    // Without repair, with keyframe recovery (the stream as it was): most frames are lost.
    let (op, _, sent) = through_loss(10.0, 0.05, 1.0, FecMode::Off, Recovery::Keyframe);
    let before = shown_share(&op, sent);
    // With repair sized to the reported loss and intra refresh: almost every frame is shown,
    // at 5 % random loss and at 5 % in bursts of mean 3.
    let (op, r, sent) = through_loss(10.0, 0.05, 1.0, FecMode::default(), refresh);
    let random = shown_share(&op, sent);
    let a = &op.stats().assembly;
    println!(
        "5 % random: {before:.3} shown without repair, {random:.3} with ({} repaired, {} concealed, {} lost; {} repair datagrams, loss estimate {:.3}, measured {:?})",
        a.repaired, op.stats().concealed, a.lost, r.repairs, r.loss_estimate.0, op.stats().video_datagrams
    );
    assert!(before < 0.5, "{before}");
    assert!(random >= 0.95, "{random}");
    assert!(a.repaired > 10, "{a:?}");
    assert!(r.repairs > 0 && r.reports > 0);
    // The operator measured the loss from the sequence numbers, and the remote was told.
    let measured = op.stats().video_datagrams;
    assert!((0.03..0.07).contains(&measured.loss()), "{measured:?}");
    assert!(r.loss_estimate.0 > 0.01, "{:?}", r.loss_estimate);
    assert_eq!(
        op.stats().keyframe_requests,
        0,
        "intra refresh heals without keyframes"
    );
    let (op, r, sent) = through_loss(10.0, 0.05, 3.0, FecMode::default(), refresh);
    let bursty = shown_share(&op, sent);
    println!(
        "5 % in bursts of 3: {bursty:.3} shown ({:?}, burst estimate {:.2})",
        op.stats().assembly,
        r.loss_estimate.1
    );
    assert!(bursty >= 0.90, "{bursty}");
    assert!(r.loss_estimate.1 > 1.5, "{:?}", r.loss_estimate);
}

#[test]
fn a_lost_fragment_is_sent_again_when_the_round_trip_leaves_time() {
    let (scene, model) = scene();
    let lossy = NetemConfig {
        seed: 5,
        ..NetemConfig::delay(5.0)
    }
    .with_loss(0.05, 1.0)
    .unwrap();
    let (op_end, remote_end) = emulated_pair(&NetemConfig::delay(5.0), &lossy).unwrap();
    let mut remote = RemoteSite::new(
        &scene,
        &model,
        &RemoteSiteConfig {
            fec: FecMode::Off,
            ..small(false)
        },
        remote_end,
        &SHARED,
    )
    .unwrap();
    let config = OperatorSiteConfig {
        charge_compute: false,
        ..Default::default()
    };
    let mut op = OperatorSite::new(&config, op_end, &SHARED).unwrap();
    for k in 0..=5000u64 {
        let t = k as f64 * 1e-3;
        op.step(t, Some(&hand(&scene, t))).unwrap();
        remote.step(t).unwrap();
    }
    let s = op.stats();
    println!(
        "{} shown, {} NACKs, {:?}, {} fragments sent again",
        s.shown,
        s.nacks,
        s.assembly,
        remote.stats().retransmitted
    );
    assert!(s.nacks > 0 && remote.stats().retransmitted > 0);
    assert!(s.assembly.retransmitted > 5, "{:?}", s.assembly);
    // A retransmitted frame is shown within its deadline: a frame interval after it began.
    let g2g = teletwin::stats::Percentiles::of(&s.glass_to_glass_ms);
    assert!(g2g.max < 10.0 + 2.0 * 41.7 + 42.0 + 5.0, "{g2g:?}");
}
