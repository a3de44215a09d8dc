//! The `teletwin bench …` measurements, in one place: each stage of the video path per frame
//! (`video`), the VR stage and its MJPEG server (`vr`), and the video through a lossy link
//! (`loss`), and the physics twin's step, split by what it
//! simulates and by solver settings (`physics`).
//! Trials against real time (`teletwin bench trials`) are measured by `trial::bench`; the
//! criterion benchmarks of the predictors, the physics, the IK and the video's sender and
//! receiver are under `benches/`.

use std::time::Instant;

use crate::haptics::DeviceState;
use crate::media::codec::{psnr, CodecConfig, CodecError, Decoder, Encoder};
use crate::media::render::{Poses, RenderError, Renderer};
use crate::media::source::{SourceError, VideoSource};
use crate::media::Image;
use crate::net::handshake::Keying;
use crate::net::transport::{emulated_pair, NetemConfig, TransportError};
use crate::net::wire::{
    fragment_nal_aligned, Header, Kind, Receiver, Sender, WireError, MAX_PAYLOAD,
};
use crate::session::operator::Recovery;
use crate::session::{
    FecMode, OperatorSite, OperatorSiteConfig, RemoteSite, RemoteSiteConfig, SessionError,
};
use crate::sim::physics::{PhysicsError, StageTimes};
use crate::sim::scene::Physics;
use crate::sim::script::{carry_swing, Script, Swing};
use crate::sim::{Model, Scene, Twin};
use crate::stats::Percentiles;
use crate::vr::lens::LensConfig;
use crate::vr::server::MjpegServer;
use crate::vr::VrView;

/// Errors of the benchmarks.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BenchError {
    /// The twin could not be built.
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    /// The renderer failed.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The background could not be read.
    #[error(transparent)]
    Source(#[from] SourceError),
    /// The codec failed.
    #[error(transparent)]
    Codec(#[from] CodecError),
    /// A datagram could not be sealed or opened.
    #[error("the wire format")]
    Wire(#[from] WireError),
    /// The VR stage failed.
    #[error("the VR stage")]
    Vr(#[from] crate::vr::VrError),
    /// The emulated link's settings.
    #[error(transparent)]
    Link(#[from] TransportError),
    /// A site failed.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// The MJPEG server could not start.
    #[error(transparent)]
    Server(#[from] crate::vr::server::ServerError),
    /// A stage gave nothing for a frame it was given.
    #[error("{0}")]
    HeldBack(&'static str),
}

/// What `teletwin bench video` measured, per frame.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VideoBench {
    /// Frames measured.
    pub frames: usize,
    /// Frame size.
    pub width: u32,
    /// Frame size.
    pub height: u32,
    /// The graphics adapter.
    pub adapter: String,
    /// Render (draw and read back), ms.
    pub render_ms: Percentiles,
    /// RGBA → YUV and libx265, ms.
    pub encode_ms: Percentiles,
    /// Fragmenting and sealing the datagrams, ms.
    pub send_ms: Percentiles,
    /// Opening the datagrams and reassembling, ms.
    pub receive_ms: Percentiles,
    /// HEVC decode and YUV → RGBA, ms.
    pub decode_ms: Percentiles,
    /// The whole path, all of the above, ms.
    pub total_ms: Percentiles,
    /// Encoded bit rate at the frame rate, kbit/s.
    pub kbps: f64,
    /// Datagrams per frame.
    pub datagrams_per_frame: f64,
    /// Frames per second the whole path could sustain, one frame after another (1000 / mean
    /// total).
    pub sustainable_fps: f64,
    /// Mean PSNR of the decoded frames against the rendered ones, dB.
    pub psnr_db: f64,
    /// Threads each frame's encode was spread over.
    pub encoder_threads: u32,
}

impl std::fmt::Display for VideoBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "video path, {} frames at {}×{} on {}, each encode on {} thread(s):",
            self.frames, self.width, self.height, self.adapter, self.encoder_threads
        )?;
        writeln!(f, "| stage | median (ms) | p95 (ms) |\n|---|---:|---:|")?;
        for (name, p) in [
            ("render", &self.render_ms),
            ("encode (libx265)", &self.encode_ms),
            ("fragment + seal", &self.send_ms),
            ("open + reassemble", &self.receive_ms),
            ("decode (hevc)", &self.decode_ms),
            ("whole path", &self.total_ms),
        ] {
            writeln!(f, "| {name} | {:.2} | {:.2} |", p.median, p.p95)?;
        }
        write!(
            f,
            "{:.0} kbit/s at 24 fps, {:.1} datagrams per frame, PSNR {:.2} dB; the path sustains {:.0} fps, one frame after another",
            self.kbps, self.datagrams_per_frame, self.psnr_db, self.sustainable_fps
        )
    }
}

/// `teletwin bench video`: measure each stage of the video path on `frames` frames of the scene with the arm moving.
pub fn video(
    scene: &Scene,
    model: &Model,
    codec: &CodecConfig,
    frames: usize,
) -> Result<VideoBench, BenchError> {
    let mut twin = Twin::new(scene, model)?;
    let mut renderer = Renderer::new(scene, model, codec.width, codec.height)?;
    let src = VideoSource::open(&scene.background_source())?;
    renderer.set_background(src.frame());
    let mut enc = Encoder::new(codec)?;
    let mut dec = Decoder::new()?;
    let key = [9u8; 32];
    let (mut tx, mut rx) = (Sender::new(&key, 1), Receiver::new(&key, 1));
    let mut reasm = crate::net::fec::Assembler::new();
    let mut lists: [Vec<f64>; 6] = Default::default();
    let (mut bytes, mut datagrams) = (0usize, 0usize);
    let mut buf = Vec::new();
    let mut psnr_sum = 0.0;
    let warmup = 5;
    for k in 0..frames + warmup {
        let a = k as f64 / 24.0;
        twin.set_arm_targets(&[0.6 * (1.3 * a).sin(), 0.9 + 0.2 * a.sin(), -1.6]);
        for _ in 0..42 {
            twin.step();
        }
        let t0 = Instant::now();
        let img = renderer.render(&Poses::of(&twin, model))?;
        let t1 = Instant::now();
        let au = enc
            .encode(&img)?
            .ok_or(BenchError::HeldBack("the encoder held a frame back"))?;
        let t2 = Instant::now();
        let mut sealed = Vec::new();
        let frags = fragment_nal_aligned(&au.data, MAX_PAYLOAD);
        let n = frags.len() as u16;
        for (i, (flags, payload)) in frags.into_iter().enumerate() {
            let mut h = Header::new(Kind::Video);
            h.frame_id = k as u32;
            h.fragment = i as u16;
            h.fragments = n;
            h.flags = flags;
            tx.seal(h, &payload, &mut buf)?;
            sealed.push(buf.clone());
        }
        let t3 = Instant::now();
        for d in &sealed {
            let (h, p) = rx.open(d)?;
            reasm.push(0.0, &h, p)?;
        }
        let whole = reasm
            .pop(0.0)
            .ok_or(BenchError::HeldBack("a frame did not reassemble"))?
            .data;
        let t4 = Instant::now();
        let shown = dec
            .decode(&whole)?
            .ok_or(BenchError::HeldBack("the decoder held a frame back"))?;
        let t5 = Instant::now();
        if k < warmup {
            continue;
        }
        psnr_sum += psnr(&img, &shown).unwrap_or(0.0);
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        for (i, (a, b)) in [(t0, t1), (t1, t2), (t2, t3), (t3, t4), (t4, t5), (t0, t5)]
            .into_iter()
            .enumerate()
        {
            lists[i].push(ms(a, b));
        }
        bytes += au.data.len();
        datagrams += sealed.len();
    }
    let mean_total = lists[5].iter().sum::<f64>() / frames.max(1) as f64;
    Ok(VideoBench {
        frames,
        width: codec.width,
        height: codec.height,
        adapter: renderer.adapter().to_string(),
        render_ms: Percentiles::of(&lists[0]),
        encode_ms: Percentiles::of(&lists[1]),
        send_ms: Percentiles::of(&lists[2]),
        receive_ms: Percentiles::of(&lists[3]),
        decode_ms: Percentiles::of(&lists[4]),
        total_ms: Percentiles::of(&lists[5]),
        kbps: bytes as f64 * 8.0 * codec.fps as f64 / frames.max(1) as f64 / 1000.0,
        datagrams_per_frame: datagrams as f64 / frames.max(1) as f64,
        sustainable_fps: 1000.0 / mean_total.max(1e-9),
        psnr_db: psnr_sum / frames.max(1) as f64,
        encoder_threads: codec.threads,
    })
}

/// `teletwin bench vr`: the VR stage and the MJPEG server on 24 frames of the twin as the
/// operator would see them (rendered over the background, the arm moving), `n` frames measured.
pub fn vr(scene: &Scene, model: &Model, n: usize) -> Result<VrBench, BenchError> {
    let mut twin = Twin::new(scene, model)?;
    let mut r = Renderer::new(scene, model, scene.camera.width, scene.camera.height)?;
    r.set_background(VideoSource::open(&scene.background_source())?.frame());
    let mut frames: Vec<Image> = Vec::new();
    for k in 0..24 {
        twin.set_arm_targets(&[0.6 * (k as f64 / 4.0).sin(), 0.9, -1.6]);
        for _ in 0..42 {
            twin.step();
        }
        frames.push(r.render(&Poses::of(&twin, model))?);
    }
    vr_stage(&frames, n, 5, 5.0)
}

/// What `teletwin bench vr` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VrBench {
    /// Frames processed.
    pub frames: usize,
    /// Input size.
    pub input: (u32, u32),
    /// Output size.
    pub output: (u32, u32),
    /// Stereo + distortion (one remap) per frame, ms: median, p95.
    pub remap_ms: (f64, f64),
    /// The whole stage with JPEG encoding per frame, ms: median, p95.
    pub total_ms: (f64, f64),
    /// Mean JPEG size, bytes.
    pub jpeg_bytes: f64,
    /// Clients of the server test.
    pub clients: usize,
    /// Frames per second each of them received: the lowest and the highest.
    pub client_fps: (f64, f64),
    /// Frames per second published.
    pub published_fps: f64,
}

impl std::fmt::Display for VrBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "VR stage, {} frames of {}×{} → {}×{} (stereo + Cardboard v1 correction, JPEG quality 80):",
            self.frames, self.input.0, self.input.1, self.output.0, self.output.1
        )?;
        writeln!(f, "| stage | median (ms) | p95 (ms) |\n|---|---:|---:|")?;
        writeln!(
            f,
            "| stereo + distortion (one remap) | {:.2} | {:.2} |",
            self.remap_ms.0, self.remap_ms.1
        )?;
        writeln!(
            f,
            "| whole stage (remap + JPEG) | {:.2} | {:.2} |",
            self.total_ms.0, self.total_ms.1
        )?;
        write!(
            f,
            "JPEG {:.0} bytes; server: {:.1} fps published, {} clients received {:.1}–{:.1} fps each",
            self.jpeg_bytes, self.published_fps, self.clients, self.client_fps.0, self.client_fps.1
        )
    }
}

fn median_p95(v: &[f64]) -> (f64, f64) {
    let p = crate::stats::Percentiles::of(v);
    (p.median, p.p95)
}

/// Measure the VR stage on `frames` (cycled) and the server with `clients` readers (Motion JPEG
/// clients that count the parts they get) at 24 fps for `serve_s` seconds.
fn vr_stage(
    frames: &[Image],
    n: usize,
    clients: usize,
    serve_s: f64,
) -> Result<VrBench, BenchError> {
    use std::io::{Read, Write};
    use std::time::{Duration, Instant};
    let first = frames
        .first()
        .ok_or(BenchError::HeldBack("no frames to measure"))?;
    let mut view = VrView::new(&LensConfig::default(), 80)?;
    let (mut remap, mut total, mut bytes) = (Vec::new(), Vec::new(), 0usize);
    let mut out = None;
    for k in 0..n + 5 {
        let f = &frames[k % frames.len()];
        let t0 = Instant::now();
        view.remap(f)?;
        let t1 = Instant::now();
        let v = view.process(f)?;
        let t2 = Instant::now();
        if k >= 5 {
            remap.push((t1 - t0).as_secs_f64() * 1e3);
            // process() is the whole stage: the remap again, then the JPEG.
            total.push((t2 - t1).as_secs_f64() * 1e3);
            bytes += v.jpeg.len();
        }
        out = Some((v.width, v.height));
    }
    // The server: publish at 24 fps, `clients` readers count the parts they get.
    let server = std::sync::Arc::new(MjpegServer::start("127.0.0.1:0")?);
    let addr = server.addr();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let readers: Vec<_> = (0..clients)
        .map(|_| {
            let stop = stop.clone();
            std::thread::spawn(move || -> usize {
                let Ok(mut s) = std::net::TcpStream::connect(addr) else {
                    return 0;
                };
                let _ = s.set_read_timeout(Some(Duration::from_millis(500)));
                if write!(s, "GET /stream.mjpg HTTP/1.1\r\n\r\n").is_err() {
                    return 0;
                }
                let mut buf = vec![0u8; 1 << 16];
                let mut parts = 0;
                let marker = b"--teletwinframe";
                let mut tail: Vec<u8> = Vec::new();
                while !stop.load(std::sync::atomic::Ordering::Acquire) {
                    match s.read(&mut buf) {
                        Ok(0) => break,
                        Ok(k) => {
                            tail.extend_from_slice(&buf[..k]);
                            parts += tail.windows(marker.len()).filter(|w| w == marker).count();
                            let keep = tail.len().saturating_sub(marker.len());
                            tail.drain(..keep);
                        }
                        Err(_) => {}
                    }
                }
                parts
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    let start = Instant::now();
    let mut published = 0usize;
    let mut next = start;
    while start.elapsed().as_secs_f64() < serve_s {
        let frame = view.process(&frames[published % frames.len()])?;
        server.publish(frame, None);
        published += 1;
        next += Duration::from_secs_f64(1.0 / 24.0);
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        }
    }
    let secs = start.elapsed().as_secs_f64();
    std::thread::sleep(Duration::from_millis(100));
    stop.store(true, std::sync::atomic::Ordering::Release);
    let counts: Vec<usize> = readers.into_iter().map(|r| r.join().unwrap_or(0)).collect();
    let fps: Vec<f64> = counts.iter().map(|c| *c as f64 / secs).collect();
    let lo = fps.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = fps.iter().cloned().fold(0.0, f64::max);
    Ok(VrBench {
        frames: n,
        input: (first.width, first.height),
        output: out.unwrap_or((0, 0)),
        remap_ms: median_p95(&remap),
        total_ms: median_p95(&total),
        jpeg_bytes: bytes as f64 / n.max(1) as f64,
        clients,
        client_fps: (lo, hi),
        published_fps: published as f64 / secs,
    })
}

/// One case of `teletwin bench physics`: a simulated second of the pick-and-place scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhysicsCase {
    /// The arm holds its home pose, the cube rests on the table (0.5–1.5 s).
    AtRest,
    /// The script's carry (6.2–7.2 s) with the cube taken out of the scene first: the arm alone.
    ArmMoving,
    /// The script's carry (6.2–7.2 s): the arm moving with the cube grasped.
    Carrying,
}

impl PhysicsCase {
    /// All cases, in the order printed.
    pub const ALL: [PhysicsCase; 3] = [
        PhysicsCase::AtRest,
        PhysicsCase::ArmMoving,
        PhysicsCase::Carrying,
    ];

    /// Its row label.
    pub fn label(&self) -> &'static str {
        match self {
            PhysicsCase::AtRest => "arm at rest, cube on the table",
            PhysicsCase::ArmMoving => "arm moving, no object",
            PhysicsCase::Carrying => "arm moving, cube grasped",
        }
    }
}

/// One solver setting measured by `teletwin bench physics`.
#[derive(Debug, Clone)]
pub struct PhysicsSetting {
    /// Its label.
    pub label: String,
    /// The settings.
    pub physics: Physics,
    /// Wall time of one simulated second of each case (the best of the repeats), seconds, in
    /// [`PhysicsCase::ALL`]'s order.
    pub wall_s: Vec<f64>,
    /// The 10 s carry-swing test ([`carry_swing`]).
    pub swing: Swing,
    /// Where the carry's steps went (built with `physics-profile` only).
    pub stages: Option<StageTimes>,
}

/// `teletwin bench physics`: for the former settings and the scene's, one simulated second of
/// each [`PhysicsCase`] timed `repeats` times (the best kept: the machine's noise only adds), and
/// the swing test's creep. Both settings are measured in the same run, so their ratio holds on
/// a noisy machine.
pub fn physics(
    scene: &Scene,
    model: &Model,
    script: &Script,
    repeats: usize,
) -> Result<Vec<PhysicsSetting>, BenchError> {
    let mut settings = vec![
        (
            "former: 2 substeps × 2 iterations, recycling".to_string(),
            Physics::previous(),
        ),
        (
            format!(
                "scene: {} substep{} × {} iterations{}",
                scene.physics.substeps,
                if scene.physics.substeps == 1 { "" } else { "s" },
                scene.physics.pgs_iterations,
                if scene.physics.contact_recycling {
                    ", recycling"
                } else {
                    ""
                }
            ),
            scene.physics.clone(),
        ),
    ];
    if settings[0].1 == settings[1].1 {
        settings.truncate(1);
    }
    let home = scene.arm.home3();
    let wrist = model.link("wrist_link").ok_or(BenchError::HeldBack(
        "the scene's arm has no link `wrist_link` for the swing test",
    ))?;
    let mut out = Vec::new();
    for (label, physics) in settings {
        let mut sc = scene.clone();
        sc.physics = physics.clone();
        let mut wall_s = vec![f64::INFINITY; PhysicsCase::ALL.len()];
        let mut stages = None;
        for _ in 0..repeats.max(1) {
            for (k, case) in PhysicsCase::ALL.iter().enumerate() {
                let mut t = Twin::new(&sc, model)?;
                let (from, to) = match case {
                    PhysicsCase::AtRest => (0.5, 1.5),
                    PhysicsCase::ArmMoving | PhysicsCase::Carrying => (6.2, 7.2),
                };
                script.drive(&mut t, &home, from);
                if *case == PhysicsCase::ArmMoving {
                    t.shift_object([5.0, 0.0, 0.0]);
                }
                t.take_stage_times();
                let started = Instant::now();
                script.drive(&mut t, &home, to);
                wall_s[k] = wall_s[k].min(started.elapsed().as_secs_f64());
                if *case == PhysicsCase::Carrying {
                    stages = t.take_stage_times();
                }
            }
        }
        let mut t = Twin::new(&sc, model)?;
        let swing = carry_swing(&mut t, script, &home, 4.3, wrist, 10.0);
        out.push(PhysicsSetting {
            label,
            physics,
            wall_s,
            swing,
            stages,
        });
    }
    Ok(out)
}

/// The table of `teletwin bench physics`.
pub fn physics_table(settings: &[PhysicsSetting]) -> String {
    use std::fmt::Write;
    let mut s =
        String::from("| settings | case | µs per 1 ms step | × real time |\n|---|---|---:|---:|\n");
    for set in settings {
        for (case, wall) in PhysicsCase::ALL.iter().zip(&set.wall_s) {
            let _ = writeln!(
                s,
                "| {} | {} | {:.2} | {:.0}× |",
                set.label,
                case.label(),
                wall * 1e3,
                1.0 / wall
            );
        }
    }
    s.push_str("\n| settings | carried 10 s while swinging: creep | turned | held |\n|---|---:|---:|---|\n");
    for set in settings {
        let w = &set.swing;
        let _ = writeln!(
            s,
            "| {} | {:.2} mm/s | {:.3} rad | {} |",
            set.label,
            w.creep_m_per_s() * 1e3,
            w.turned_rad,
            if w.dropped_at_s.is_none() && w.grasped_at_end {
                "yes".to_string()
            } else {
                format!("no (fell at {:?} s)", w.dropped_at_s)
            }
        );
    }
    for set in settings {
        let Some(st) = set.stages else { continue };
        let n = st.steps.max(1) as f64;
        let us = |v: f64| v / n * 1e6;
        let _ = write!(
            s,
            "\nwhere a carrying step goes ({}; rapier's stage timers, µs a step):\n\
             | stage | µs | share |\n|---|---:|---:|\n",
            set.label
        );
        let rows = [
            (
                "velocity assembly (multibody mass matrix, Jacobians, constraint setup)",
                st.assembly_s,
            ),
            (
                "velocity resolution (PGS iterations, integration)",
                st.resolution_s,
            ),
            ("narrow phase (contacts)", st.narrow_phase_s),
            ("broad phase", st.broad_phase_s),
            ("island construction", st.islands_s),
            ("user changes (servo targets)", st.user_changes_s),
            ("CCD", st.ccd_s),
            (
                "rest of rapier's step",
                st.rapier_s
                    - st.assembly_s
                    - st.resolution_s
                    - st.narrow_phase_s
                    - st.broad_phase_s
                    - st.islands_s
                    - st.user_changes_s
                    - st.ccd_s,
            ),
            (
                "teletwin's code around it (servos, contact read-out)",
                st.total_s - st.rapier_s,
            ),
        ];
        for (name, v) in rows {
            let _ = writeln!(
                s,
                "| {name} | {:.2} | {:.0} % |",
                us(v),
                100.0 * v / st.total_s.max(1e-12)
            );
        }
        let _ = writeln!(s, "| total | {:.2} | 100 % |", us(st.total_s));
    }
    s
}

/// One link condition of `teletwin bench loss`.
#[derive(Debug, Clone)]
pub struct LossCase {
    /// What it is, for the table.
    pub label: String,
    /// Round trip, ms (split evenly; the uplink is clean, so reports and NACKs arrive and the
    /// twin moves the same in every case).
    pub rtt_ms: f64,
    /// Downlink loss (long-run share) and mean burst (1: independent).
    pub loss: (f64, f64),
    /// The video's repair.
    pub fec: FecMode,
    /// Retransmission on request.
    pub nack: bool,
    /// What follows a lost frame; `Refresh` runs the encoder with intra refresh.
    pub recovery: Recovery,
}

/// The cases of the guide's table: the emulated link at 640×480, 24 fps, 2 Mbit/s, 200 ms
/// round trip, with 0, 1, 5 and 10 % random loss and 5 % in bursts of mean 3, with the live
/// defaults (repair sized to the reported loss, intra-refresh recovery every 12 frames); then the
/// stream as it was (no repair, keyframe recovery), keyframe recovery with repair, a 2 % residual
/// target, and a 20 ms round trip, where retransmission has time, with and without repair.
pub fn loss_cases() -> Vec<LossCase> {
    let refresh = Recovery::Refresh { heal_frames: 24 };
    let case = |label: &str, rtt_ms, loss, burst| LossCase {
        label: label.into(),
        rtt_ms,
        loss: (loss, burst),
        fec: FecMode::default(),
        nack: true,
        recovery: refresh,
    };
    let mut v = vec![
        case("lossless", 200.0, 0.0, 1.0),
        case("1 % random", 200.0, 0.01, 1.0),
        case("5 % random", 200.0, 0.05, 1.0),
        case("10 % random", 200.0, 0.10, 1.0),
        case("5 % bursts of 3", 200.0, 0.05, 3.0),
    ];
    let keyframes = |c: LossCase| LossCase {
        recovery: Recovery::Keyframe,
        ..c
    };
    v.push(LossCase {
        fec: FecMode::Off,
        nack: false,
        ..keyframes(case(
            "5 % random, as before: no repair, keyframes",
            200.0,
            0.05,
            1.0,
        ))
    });
    v.push(keyframes(case("lossless, keyframes", 200.0, 0.0, 1.0)));
    v.push(keyframes(case("5 % random, keyframes", 200.0, 0.05, 1.0)));
    v.push(keyframes(case(
        "5 % bursts of 3, keyframes",
        200.0,
        0.05,
        3.0,
    )));
    v.push(LossCase {
        fec: FecMode::Auto { residual: 0.02 },
        ..case("5 % random, residual 2 %", 200.0, 0.05, 1.0)
    });
    v.push(case("lossless, 20 ms RTT", 20.0, 0.0, 1.0));
    v.push(LossCase {
        fec: FecMode::Off,
        ..case("5 % random, 20 ms RTT, NACK only", 20.0, 0.05, 1.0)
    });
    v.push(case("5 % bursts of 3, 20 ms RTT", 20.0, 0.05, 3.0));
    v
}

/// What one case of `teletwin bench loss` measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LossRow {
    /// The case.
    pub label: String,
    /// Frames sent (those that had time to arrive before the end).
    pub sent: u64,
    /// Of which shown.
    pub shown: u64,
    /// Shown after repair made up missing fragments.
    pub repaired: u64,
    /// Shown after a retransmission completed them.
    pub retransmitted: u64,
    /// Shown while the picture may carry a lost frame's damage (intra refresh).
    pub concealed: u64,
    /// Never complete.
    pub lost: u64,
    /// Mean PSNR of the shown frames against the rendered picture, dB.
    pub psnr_db: f64,
    /// The same over every frame sent, decoded without loss, dB (the lossless quality).
    pub lossless_psnr_db: f64,
    /// Share of the shown frames identical to the lossless decode.
    pub exact: f64,
    /// Glass-to-glass latency of the shown frames, ms.
    pub glass_to_glass_ms: Percentiles,
    /// Video bit rate as sent (fragments), kbit/s.
    pub video_kbps: f64,
    /// Repair bit rate, kbit/s.
    pub repair_kbps: f64,
    /// NACKs sent by the operator.
    pub nacks: u64,
    /// Fragments sent again.
    pub resent: u64,
    /// Keyframes sent (the first, periodic ones, and requested ones).
    pub keyframes: u64,
}

impl LossRow {
    /// Shown frames as a share of those sent.
    pub fn shown_share(&self) -> f64 {
        self.shown as f64 / self.sent.max(1) as f64
    }

    /// Repair as a share of the video's bit rate.
    pub fn overhead(&self) -> f64 {
        self.repair_kbps / self.video_kbps.max(1e-9)
    }
}

/// The guide's table of `teletwin bench loss`.
pub fn loss_table(rows: &[LossRow]) -> String {
    use std::fmt::Write as _;
    let mut s = String::from(
        "| link | shown | repaired | resent | concealed | lost | PSNR dB (lossless) | exact | glass-to-glass p50 / p95 ms | kbit/s video + repair | overhead | keyframes |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {}/{} ({:.1} %) | {} | {} | {} | {} | {:.1} ({:.1}) | {:.1} % | {:.0} / {:.0} | {:.0} + {:.0} | {:.1} % | {} |",
            r.label,
            r.shown,
            r.sent,
            100.0 * r.shown_share(),
            r.repaired,
            r.retransmitted,
            r.concealed,
            r.lost,
            r.psnr_db,
            r.lossless_psnr_db,
            100.0 * r.exact,
            r.glass_to_glass_ms.median,
            r.glass_to_glass_ms.p95,
            r.video_kbps,
            r.repair_kbps,
            100.0 * r.overhead(),
            r.keyframes,
        );
    }
    s
}

/// `teletwin bench loss`: both sites over the emulated link on a virtual clock for `secs`, the
/// hand sweeping the base joint (the same motion in every case), every shown frame compared with
/// the rendered picture and with the lossless decode of the same frame.
pub fn loss(
    scene: &Scene,
    model: &Model,
    case: &LossCase,
    secs: f64,
) -> Result<LossRow, BenchError> {
    let refresh = matches!(case.recovery, Recovery::Refresh { .. });
    let codec = CodecConfig {
        width: scene.camera.width,
        height: scene.camera.height,
        intra_refresh: refresh,
        keyint: match case.recovery {
            Recovery::Refresh { heal_frames } => heal_frames / 2,
            Recovery::Keyframe => 48,
        },
        ..Default::default()
    };
    let half = case.rtt_ms / 2.0;
    let down = NetemConfig {
        seed: 7,
        ..NetemConfig::delay(half)
    }
    .with_loss(case.loss.0, case.loss.1)?;
    let (op_end, remote_end) = emulated_pair(&NetemConfig::delay(half), &down)?;
    let key = Keying::Session([5; 32]);
    let mut remote = RemoteSite::new(
        scene,
        model,
        &RemoteSiteConfig {
            video: Some(codec),
            charge_compute: false,
            fec: case.fec,
            ..Default::default()
        },
        remote_end,
        &key,
    )?;
    remote.keep_rendered(true);
    let mut op = OperatorSite::new(
        &OperatorSiteConfig {
            charge_compute: false,
            nack: case.nack,
            recovery: case.recovery,
            ..Default::default()
        },
        op_end,
        &key,
    )?;
    let mut reference = Decoder::new()?;
    // Rendered and lossless-decoded pictures of the frames in flight, by frame number.
    let mut refs: std::collections::BTreeMap<u32, (Image, Image)> = Default::default();
    let mut last_sent: Option<u32> = None;
    let mut counted_until: Option<u32> = None;
    let (mut psnr_sum, mut exact, mut shown) = (0.0, 0u64, 0u64);
    let (mut lossless_sum, mut lossless_n) = (0.0, 0u64);
    let home = scene.view_mapping().hand_for(&scene.arm.home3());
    let ticks = (secs * 1000.0).round() as u64;
    for k in 0..=ticks {
        let t = k as f64 * 1e-3;
        let mut q = home;
        q[0] += 0.4 * (t * 1.5).sin();
        let hand = DeviceState {
            t,
            device_t: t,
            joints: q,
            ..Default::default()
        };
        if op.step(t, Some(&hand))? {
            let d = op
                .latest()
                .ok_or(BenchError::HeldBack("a shown frame is missing"))?;
            if let (Some(img), Some((src, clean))) = (&d.image, refs.get(&d.frame_id)) {
                if counted_until.is_none_or(|c| d.frame_id <= c) {
                    shown += 1;
                    psnr_sum += psnr(src, img).unwrap_or(0.0).min(99.0);
                    exact += (img.data == clean.data) as u64;
                }
            }
        }
        remote.step(t)?;
        if let Some(e) = remote
            .last_encoded()
            .filter(|e| Some(e.frame_id) != last_sent)
        {
            last_sent = Some(e.frame_id);
            let clean = reference.decode(&e.data)?.ok_or(BenchError::HeldBack(
                "the reference decoder held a frame back",
            ))?;
            let src = remote
                .last_rendered()
                .cloned()
                .ok_or(BenchError::HeldBack("no rendered picture kept"))?;
            lossless_sum += psnr(&src, &clean).unwrap_or(0.0).min(99.0);
            lossless_n += 1;
            // Frames sent later than a round trip and a frame before the end may not arrive.
            if t <= secs - (case.rtt_ms * 1e-3 + 0.1) {
                counted_until = Some(e.frame_id);
            }
            refs.insert(e.frame_id, (src, clean));
            while refs.len() > 64 {
                refs.pop_first();
            }
        }
    }
    let s = op.stats();
    let a = &s.assembly;
    let r = remote.stats();
    let sent = counted_until.map_or(0, |c| c as u64 + 1);
    Ok(LossRow {
        label: case.label.clone(),
        sent,
        shown,
        repaired: a.repaired,
        retransmitted: a.retransmitted,
        concealed: s.concealed,
        lost: a.lost,
        psnr_db: psnr_sum / shown.max(1) as f64,
        lossless_psnr_db: lossless_sum / lossless_n.max(1) as f64,
        exact: exact as f64 / shown.max(1) as f64,
        glass_to_glass_ms: Percentiles::of(&s.glass_to_glass_ms),
        video_kbps: r.video_bytes as f64 * 8.0 / secs / 1000.0,
        repair_kbps: r.repair_bytes as f64 * 8.0 / secs / 1000.0,
        nacks: s.nacks,
        resent: r.retransmitted,
        keyframes: r.keyframes,
    })
}

/// What `teletwin bench ros2` measured: teletwin's twin as a ROS 2 robot and a ROS 2 client in
/// one process, over DDS on loopback.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Ros2Bench {
    /// From publishing a position command to receiving the joint state published on the tick
    /// that applied it, ms.
    pub round_trip_ms: Percentiles,
    /// Commands whose joint state did not come within a second.
    pub lost: usize,
}

impl std::fmt::Display for Ros2Bench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "| measure | n | median (ms) | p95 (ms) | max (ms) |\n|---|---:|---:|---:|---:|"
        )?;
        let p = &self.round_trip_ms;
        writeln!(
            f,
            "| command → joint state (round trip) | {} | {:.3} | {:.3} | {:.3} |",
            p.n, p.median, p.p95, p.max
        )?;
        write!(f, "\n{} commands unanswered within 1 s", self.lost)
    }
}

/// Measure the ROS 2 link: the twin of `scene` as a ROS 2 robot ([`crate::session::ros2`]) on
/// one thread, a [`crate::ros2::client::RobotClient`] on this one, on `graph` (kept on this
/// machine), `n` commands, each sent just after a periodic joint state so that the next state to
/// arrive is the one that answers it.
pub fn ros2(
    scene: &Scene,
    model: &Model,
    urdf: String,
    graph: crate::ros2::Graph,
    n: usize,
) -> Result<Ros2Bench, BenchError> {
    use std::sync::atomic::{AtomicBool, Ordering};

    let topics = crate::ros2::Topics::default();
    let stop = AtomicBool::new(false);
    let started = std::sync::OnceLock::new();
    let mut client = crate::ros2::client::RobotClient::new(
        "teletwin_bench",
        graph,
        &topics,
        &scene.arm.joints,
        &scene.arm.gripper_joint,
    )
    .map_err(SessionError::from)?;
    std::thread::scope(|s| {
        let robot = s.spawn(|| {
            crate::session::ros2::run_ros2_robot(
                scene,
                model,
                urdf,
                graph,
                &topics,
                3600.0,
                &stop,
                || *started.get_or_init(Instant::now),
            )
        });
        let measured = measure_ros2(scene, &mut client, n);
        stop.store(true, Ordering::SeqCst);
        let robot = robot
            .join()
            .map_err(|_| SessionError::Panicked("the ROS 2 robot"))?;
        robot?;
        measured
    })
}

/// [`ros2`]'s measuring loop, once the robot's clock started.
fn measure_ros2(
    scene: &Scene,
    client: &mut crate::ros2::client::RobotClient,
    n: usize,
) -> Result<Ros2Bench, BenchError> {
    let spin = |client: &mut crate::ros2::client::RobotClient, within: f64| {
        let (from, seen) = (Instant::now(), client.states());
        while client.states() == seen && from.elapsed().as_secs_f64() < within {
            client.poll();
            std::hint::spin_loop();
        }
        (client.states() > seen).then(Instant::now)
    };
    // Discovery: the first joint state heard.
    if spin(client, 10.0).is_none() {
        return Err(BenchError::HeldBack("no joint state from the twin in 10 s"));
    }
    let (mut round_trip, mut lost) = (Vec::new(), 0);
    let gripper = scene.arm.gripper_open_m;
    for k in 0..n {
        // Just after a periodic state, so the next one is the command's.
        if spin(client, 1.0).is_none() {
            lost += 1;
            continue;
        }
        let wiggle = if k % 2 == 0 { 0.01 } else { -0.01 };
        let targets: Vec<f64> = scene.arm.home_rad.iter().map(|q| q + wiggle).collect();
        let sent = Instant::now();
        client.command(&targets, gripper);
        match spin(client, 1.0) {
            Some(back) => round_trip.push(back.duration_since(sent).as_secs_f64() * 1e3),
            None => lost += 1,
        }
    }
    Ok(Ros2Bench {
        round_trip_ms: Percentiles::of(&round_trip),
        lost,
    })
}

/// What `teletwin bench input` measured: each person's device, from the input leaving its
/// source to the device's 1 kHz read showing it.
#[derive(Debug, Clone, serde::Serialize)]
pub struct InputBench {
    /// The page: from a message leaving a WebSocket client on loopback, ms.
    pub input_to_device_ms: Percentiles,
    /// The 3D mouse: from a button's `struct input_event` written into the stand-in for its
    /// event node (a named pipe) to the read, through the device's reader thread, ms.
    pub spacemouse_ms: Percentiles,
    /// The gamepad: from a button press handed to its input, as gilrs's thread hands it, to the
    /// read, ms (what gilrs itself takes from the kernel is not in it: no pad is here).
    pub gamepad_ms: Percentiles,
    /// Inputs a device never showed within a second (all three).
    pub lost: usize,
}

impl std::fmt::Display for InputBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "| measure | n | median (ms) | p95 (ms) | max (ms) |\n|---|---:|---:|---:|---:|"
        )?;
        for (what, p) in [
            (
                "page input → device read (WebSocket on loopback, 1 kHz reads)",
                &self.input_to_device_ms,
            ),
            (
                "3D mouse event → device read (evdev records through a pipe, 1 kHz reads)",
                &self.spacemouse_ms,
            ),
            (
                "gamepad event → device read (from gilrs's hand-off, 1 kHz reads)",
                &self.gamepad_ms,
            ),
        ] {
            writeln!(
                f,
                "| {what} | {} | {:.3} | {:.3} | {:.3} |",
                p.n, p.median, p.p95, p.max
            )?;
        }
        write!(f, "\n{} inputs unseen within 1 s", self.lost)
    }
}

/// Time `n` toggles of a device's grip: `device` is read every millisecond on a thread of its
/// own (as a live session's servo thread reads it); `toggle(k)` sends the k-th, and each is timed
/// from its send to the first read that shows it. Returns the times, ms, and how many were never
/// seen within a second.
fn toggle_times(
    mut device: Box<dyn crate::haptics::HapticDevice>,
    n: usize,
    mut toggle: impl FnMut(usize) -> Result<(), BenchError>,
) -> Result<(Vec<f64>, usize), BenchError> {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};
    use std::time::{Duration, Instant};
    // (the grip seen, when it was first seen)
    let seen: Arc<Mutex<(u32, Instant)>> = Arc::new(Mutex::new((0, Instant::now())));
    let stop = Arc::new(AtomicBool::new(false));
    let reader = {
        let (seen, stop) = (Arc::clone(&seen), Arc::clone(&stop));
        std::thread::spawn(move || {
            let t0 = Instant::now();
            while !stop.load(Ordering::Acquire) {
                if let Ok(s) = device.read(t0.elapsed().as_secs_f64()) {
                    let mut g = seen.lock().unwrap_or_else(|e| e.into_inner());
                    if g.0 != s.buttons {
                        *g = (s.buttons, Instant::now());
                    }
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    };
    let mut times = Vec::with_capacity(n);
    let mut lost = 0;
    let mut result = Ok(());
    for k in 0..n {
        let grip = u32::from(k % 2 == 0);
        let sent = Instant::now();
        if let Err(e) = toggle(k) {
            result = Err(e);
            break;
        }
        let got = loop {
            let (b, at) = *seen.lock().unwrap_or_else(|e| e.into_inner());
            if b == grip && at >= sent {
                break Some(at);
            }
            if sent.elapsed() > Duration::from_secs(1) {
                break None;
            }
            std::thread::sleep(Duration::from_micros(100));
        };
        match got {
            Some(at) => times.push((at - sent).as_secs_f64() * 1e3),
            None => lost += 1,
        }
        // Well under the page socket's rate limit.
        std::thread::sleep(Duration::from_millis(10));
    }
    stop.store(true, Ordering::Release);
    let _ = reader.join();
    result.map(|()| (times, lost))
}

/// Measure each person's device path (see [`InputBench`]): `n` grip toggles each. The page's
/// server runs with its input socket on loopback; the 3D mouse reads a named pipe fed the
/// kernel's event records; the gamepad's input is fed as gilrs's thread feeds it. What the
/// station then does with the state is every device's alike (the control goes up at the next
/// frame tick).
pub fn input(n: usize) -> Result<InputBench, BenchError> {
    use crate::haptics::browser::{BrowserConfig, BrowserDevice, BrowserInput};
    use crate::haptics::gamepad::{Button, GamepadDevice, PadConfig, PadInput};
    use crate::haptics::spacemouse::{codes, SpaceMouseConfig, SpaceMouseDevice};
    use std::io::Write;
    let home = [0.0, 0.8, 0.0];
    // The page.
    let input = BrowserInput::new(BrowserConfig::default());
    let server = crate::vr::server::MjpegServer::start_with_input(
        "127.0.0.1:0",
        crate::vr::server::Access::Open,
        Some(input.clone()),
    )?;
    let url = format!("ws://{}/input", server.addr());
    let (mut ws, _) = tungstenite::connect(url.as_str())
        .map_err(|_| BenchError::HeldBack("the input socket did not open"))?;
    let (page, mut lost) = toggle_times(Box::new(BrowserDevice::new(input, home)), n, |k| {
        ws.send(tungstenite::Message::text(format!(
            "{{\"grip\":{}}}",
            k % 2 == 0
        )))
        .map_err(|_| BenchError::HeldBack("the input socket closed"))
    })?;
    // The 3D mouse: a named pipe as its event node.
    let dir = std::env::temp_dir().join(format!("teletwin-bench-input-{}", std::process::id()));
    let pipe = dir.join("event");
    let made = std::fs::create_dir_all(&dir).is_ok()
        && std::ffi::CString::new(pipe.as_os_str().as_encoded_bytes())
            .ok()
            // SAFETY: a valid NUL-terminated path.
            .is_some_and(|c| unsafe { libc::mkfifo(c.as_ptr(), 0o600) } == 0);
    if !made {
        return Err(BenchError::HeldBack(
            "the 3D mouse's stand-in pipe could not be made",
        ));
    }
    let writer = {
        let pipe = pipe.clone();
        std::thread::spawn(move || std::fs::OpenOptions::new().write(true).open(pipe))
    };
    let device = SpaceMouseDevice::open(Some(&pipe), SpaceMouseConfig::default(), home)
        .map_err(|_| BenchError::HeldBack("the 3D mouse's stand-in did not open"))?;
    let mut w = writer
        .join()
        .ok()
        .and_then(Result::ok)
        .ok_or(BenchError::HeldBack("the 3D mouse's stand-in did not open"))?;
    // A click: the button pressed and released, each report closed.
    let click: Vec<u8> = [
        (codes::EV_KEY, codes::BTN_0, 1),
        (codes::EV_SYN, codes::SYN_REPORT, 0),
        (codes::EV_KEY, codes::BTN_0, 0),
        (codes::EV_SYN, codes::SYN_REPORT, 0),
    ]
    .into_iter()
    .flat_map(|(kind, code, value)| {
        crate::haptics::spacemouse::EvdevEvent { kind, code, value }.encode()
    })
    .collect();
    let (mouse, l) = toggle_times(Box::new(device), n, |_| {
        w.write_all(&click)
            .map_err(|_| BenchError::HeldBack("the 3D mouse's stand-in closed"))
    })?;
    lost += l;
    drop(w);
    let _ = std::fs::remove_dir_all(&dir);
    // The gamepad.
    let pad = PadInput::default();
    let device = GamepadDevice::with_input(pad.clone(), PadConfig::default(), home);
    let (gamepad, l) = toggle_times(Box::new(device), n, |_| {
        pad.pressed(Button::South);
        Ok(())
    })?;
    lost += l;
    Ok(InputBench {
        input_to_device_ms: Percentiles::of(&page),
        spacemouse_ms: Percentiles::of(&mouse),
        gamepad_ms: Percentiles::of(&gamepad),
        lost,
    })
}
