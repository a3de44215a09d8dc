//! Running the sites in real time: `teletwin remote`, `teletwin operator` (two processes, over
//! UDP) and `teletwin stream` (both in one process, over the emulated link).
//!
//! Both loops tick at 1 kHz on the wall clock (a [`Pacer`]); each site measures its own stages.

use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use super::codec::CodecConfig;
use super::link::{emulated_pair, NetemConfig, Transport, UdpTransport};
use super::site::{OperatorConfig, OperatorSite, Percentiles, RemoteConfig, RemoteSite, SiteError};
use super::source::{save_png, VideoSource};
use crate::haptics::guard::{GuardConfig, InputGuard};
use crate::haptics::operator::{OperatorConfig as HumanConfig, ScriptedOperator, Shown};
use crate::haptics::{clamp_force, HapticDevice};
use crate::sim::{Model, Scene};
use crate::telemetry::{OperatorProbe, RemoteProbe, Telemetry, TelemetryError};

/// Set when the user asks the loops to stop (Ctrl-C, see [`stop_on_ctrl_c`]); every loop checks
/// it each tick and then ends cleanly: force off, files flushed and closed.
pub static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Make Ctrl-C (SIGINT) stop the loops cleanly instead of killing the process.
pub fn stop_on_ctrl_c() -> Result<(), RunError> {
    ctrlc::set_handler(|| STOP.store(true, std::sync::atomic::Ordering::SeqCst))
        .map_err(|e| RunError::Other(format!("installing the Ctrl-C handler: {e}")))
}

fn stopped() -> bool {
    STOP.load(std::sync::atomic::Ordering::SeqCst)
}

/// Errors of the run loops.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// A site failed.
    #[error(transparent)]
    Site(#[from] SiteError),
    /// The session key.
    #[error("session key {path}: {message}")]
    Key {
        /// The key file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// Telemetry failed.
    #[error(transparent)]
    Telemetry(#[from] TelemetryError),
    /// Anything else, said plainly.
    #[error("{0}")]
    Other(String),
}

/// Ticks a loop at 1 kHz on the wall clock. When the loop falls behind by more than 50 ms it
/// skips ahead instead of running a burst of late ticks.
#[derive(Debug)]
pub struct Pacer {
    start: Instant,
    k: u64,
    /// Ticks skipped because the loop fell behind.
    pub skipped: u64,
}

impl Pacer {
    /// A pacer starting now.
    pub fn new() -> Self {
        Self::from(Instant::now())
    }

    /// A pacer whose time zero is `start`.
    pub fn from(start: Instant) -> Self {
        Pacer {
            start,
            k: 0,
            skipped: 0,
        }
    }

    /// Seconds since the start.
    pub fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Wait for the next tick; returns the time to give the stages (the wall time now).
    pub fn tick(&mut self) -> f64 {
        let target = self.k as f64 * 1e-3;
        let now = self.now();
        if now < target {
            std::thread::sleep(Duration::from_secs_f64(target - now));
        } else if now - target > 0.05 {
            let behind = ((now - target) * 1e3) as u64;
            self.skipped += behind;
            self.k += behind;
        }
        self.k += 1;
        self.now()
    }
}

impl Default for Pacer {
    fn default() -> Self {
        Self::new()
    }
}

/// Read the 32-byte session key (64 hex digits) from `path`; with `create`, make a fresh random
/// one there first if the file does not exist (readable by its owner only).
pub fn session_key(path: &Path, create: bool) -> Result<[u8; 32], RunError> {
    let err = |m: String| RunError::Key {
        path: path.to_path_buf(),
        message: m,
    };
    if create && !path.exists() {
        let mut k = [0u8; 32];
        std::fs::File::open("/dev/urandom")
            .and_then(|mut f| f.read_exact(&mut k))
            .map_err(|e| err(format!("no randomness for a new key: {e}")))?;
        let hex: String = k.iter().map(|b| format!("{b:02x}")).collect();
        let mut opts = std::fs::OpenOptions::new();
        opts.write(true).create_new(true);
        #[cfg(unix)]
        {
            use std::os::unix::fs::OpenOptionsExt;
            opts.mode(0o600);
        }
        let mut f = opts.open(path).map_err(|e| err(e.to_string()))?;
        writeln!(f, "{hex}").map_err(|e| err(e.to_string()))?;
    }
    let text = std::fs::read_to_string(path).map_err(|e| {
        err(format!(
            "{e} (the remote site creates it; give the operator the same file)"
        ))
    })?;
    let hex = text.trim();
    if hex.len() != 64 || !hex.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(err("the key must be 64 hex digits".into()));
    }
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).map_err(|e| err(e.to_string()))?;
    }
    Ok(k)
}

/// What the remote loop measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RemoteReport {
    /// Seconds run.
    pub seconds: f64,
    /// Frames sent.
    pub frames: u64,
    /// Keyframes among them.
    pub keyframes: u64,
    /// Keyframe requests received.
    pub keyframe_requests: u64,
    /// Control datagrams applied.
    pub controls: u64,
    /// Datagrams rejected.
    pub rejected: u64,
    /// Render time per frame, ms.
    pub render_ms: Percentiles,
    /// Encode time per frame, ms.
    pub encode_ms: Percentiles,
    /// Encoded video bit rate, kbit/s.
    pub video_kbps: f64,
    /// Ticks skipped because the loop fell behind.
    pub skipped_ticks: u64,
    /// The graphics adapter.
    pub adapter: String,
}

impl std::fmt::Display for RemoteReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "remote: {:.1} s, {} frames ({} keyframes, {} requested), {:.0} kbit/s, {} controls applied, {} datagrams rejected, {} ticks skipped",
            self.seconds, self.frames, self.keyframes, self.keyframe_requests, self.video_kbps, self.controls, self.rejected, self.skipped_ticks
        )?;
        write!(
            f,
            "remote: render median {:.2} ms (p95 {:.2}), encode median {:.2} ms (p95 {:.2}) on {}",
            self.render_ms.median,
            self.render_ms.p95,
            self.encode_ms.median,
            self.encode_ms.p95,
            self.adapter
        )
    }
}

fn remote_report<T: Transport>(site: &RemoteSite<T>, seconds: f64, skipped: u64) -> RemoteReport {
    let s = site.stats();
    RemoteReport {
        seconds,
        frames: s.frames,
        keyframes: s.keyframes,
        keyframe_requests: s.keyframe_requests,
        controls: s.controls,
        rejected: site.rejected(),
        render_ms: Percentiles::of(&s.render_ms),
        encode_ms: Percentiles::of(&s.encode_ms),
        video_kbps: s.video_bytes as f64 * 8.0 / seconds.max(1e-9) / 1000.0,
        skipped_ticks: skipped,
        adapter: site.adapter().unwrap_or("none (state mode)").to_string(),
    }
}

/// What the operator loop measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OperatorReport {
    /// Seconds run.
    pub seconds: f64,
    /// Frames displayed.
    pub shown: u64,
    /// Frames skipped (lost, undecodable, waiting for a keyframe).
    pub skipped: u64,
    /// Keyframe requests sent.
    pub keyframe_requests: u64,
    /// Datagrams rejected.
    pub rejected: u64,
    /// Decode time per frame, ms.
    pub decode_ms: Percentiles,
    /// Glass-to-glass latency per displayed frame, ms.
    pub glass_to_glass_ms: Percentiles,
    /// Round trip from the feedback echo, ms.
    pub rtt_ms: Percentiles,
    /// When the scripted operator saw the task done, seconds.
    pub task_done_s: Option<f64>,
    /// Samples the input guard refused.
    pub refused_samples: u64,
    /// VR stage (stereo, distortion, JPEG) per displayed frame, ms.
    pub vr_ms: Percentiles,
    /// JPEG parts the VR page's clients were sent.
    pub vr_served: u64,
}

impl std::fmt::Display for OperatorReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "operator: {:.1} s, {} frames shown, {} skipped, {} keyframe requests, {} datagrams rejected, {} device samples refused",
            self.seconds, self.shown, self.skipped, self.keyframe_requests, self.rejected, self.refused_samples
        )?;
        write!(
            f,
            "operator: decode median {:.2} ms (p95 {:.2}), glass-to-glass median {:.1} ms (p95 {:.1}), round trip median {:.1} ms",
            self.decode_ms.median, self.decode_ms.p95, self.glass_to_glass_ms.median, self.glass_to_glass_ms.p95, self.rtt_ms.median
        )?;
        if self.vr_ms.n > 0 {
            write!(
                f,
                "\noperator: VR stage median {:.2} ms (p95 {:.2}), {} JPEG parts served",
                self.vr_ms.median, self.vr_ms.p95, self.vr_served
            )?;
        }
        if let Some(t) = self.task_done_s {
            write!(
                f,
                "\noperator: the scripted operator finished the task at {t:.2} s"
            )?;
        }
        Ok(())
    }
}

/// Run the remote site on `transport` in real time for `seconds`; the clock starts at what
/// `start` returns, called once the site is built.
#[allow(clippy::too_many_arguments)]
pub fn run_remote<T: Transport>(
    scene: &Scene,
    model: &Model,
    config: &RemoteConfig,
    transport: T,
    key: &[u8; 32],
    save_video: Option<&Path>,
    seconds: f64,
    start: impl FnOnce() -> Instant,
    telemetry: Option<&Telemetry>,
) -> Result<RemoteReport, RunError> {
    let site = (|| {
        let mut site = RemoteSite::new(scene, model, config, transport, key)?;
        if config.video.is_some() {
            let src = VideoSource::open(&scene.background_source())
                .map_err(|e| RunError::Other(e.to_string()))?;
            site.set_source(src);
        }
        if let Some(p) = save_video {
            let f = std::fs::File::create(p)
                .map_err(|e| RunError::Other(format!("creating {}: {e}", p.display())))?;
            site.save_video(Box::new(BufWriter::new(f)));
        }
        Ok::<_, RunError>(site)
    })();
    // The clock starts once the site is ready (building the renderer and encoder takes a while);
    // it is started even when building failed, so that a partner waiting on it is released.
    let mut pacer = Pacer::from(start());
    let mut site = site?;
    let mut probe = telemetry.map(RemoteProbe::new);
    loop {
        let t = pacer.tick();
        if t > seconds || stopped() {
            break;
        }
        site.step(t)?;
        if let Some(p) = &mut probe {
            p.record(t, &site)?;
        }
    }
    site.finish()?;
    Ok(remote_report(&site, pacer.now(), pacer.skipped))
}

/// Which device the operator loop reads.
pub enum OperatorDevice {
    /// The scripted operator doing the scene's task, looking at the displayed frames' states.
    Scripted(Box<ScriptedOperator>),
    /// Any other device (an Omni, a replayed trace).
    Device(Box<dyn HapticDevice>),
}

impl OperatorDevice {
    /// The scripted operator doing `scene`'s task.
    pub fn scripted(scene: &Scene, model: &Model, seed: u64) -> Result<Self, RunError> {
        let config = HumanConfig {
            seed,
            ..Default::default()
        };
        let op = crate::trial::scripted_operator(scene, model, &config)
            .map_err(|e| RunError::Other(e.to_string()))?;
        Ok(OperatorDevice::Scripted(Box::new(op)))
    }

    fn device(&mut self) -> &mut dyn HapticDevice {
        match self {
            OperatorDevice::Scripted(op) => op.as_mut(),
            OperatorDevice::Device(d) => d.as_mut(),
        }
    }
}

/// Run the operator site on `transport` in real time for `seconds`.
#[allow(clippy::too_many_arguments)]
pub fn run_operator<T: Transport>(
    config: &OperatorConfig,
    mut device: OperatorDevice,
    transport: T,
    key: &[u8; 32],
    seconds: f64,
    start: impl FnOnce() -> Instant,
    mut outputs: Outputs,
) -> Result<OperatorReport, RunError> {
    let site = OperatorSite::new(config, transport, key);
    let mut pacer = Pacer::from(start());
    let mut site = site?;
    let mut vr_ms = Vec::new();
    let mut guard = InputGuard::new(GuardConfig::default());
    let limit = device.device().capabilities().max_continuous_force_n;
    let mut probe = outputs.telemetry.as_ref().map(OperatorProbe::new);
    let mut guard_seen = 0;
    loop {
        let t = pacer.tick();
        if t > seconds || stopped() {
            break;
        }
        let read = device.device().read(t);
        if let (Some(w), Ok(s)) = (&mut outputs.record, &read) {
            w.write(s).map_err(|e| RunError::Other(e.to_string()))?;
        }
        let hand = guard.accept(t, read).copied();
        let hand = hand.filter(|_| !guard.holding());
        let mut vr_jpeg = None;
        if site.step(t, hand.as_ref())? {
            if let (OperatorDevice::Scripted(op), Some(d)) = (&mut device, site.latest()) {
                if let Some(s) = d.state {
                    op.show(Shown {
                        t: d.shown_at,
                        arm_q: s.arm_q,
                        grasped: s.grasped,
                    });
                }
            }
            // The VR stage consumes every displayed frame.
            if let (Some((view, server)), Some(d)) = (&mut outputs.vr, site.latest()) {
                if let Some(img) = &d.image {
                    let started = Instant::now();
                    let f = view
                        .process(img)
                        .map_err(|e| RunError::Other(e.to_string()))?;
                    vr_ms.push(started.elapsed().as_secs_f64() * 1e3);
                    if probe.is_some() {
                        vr_jpeg = Some(f.jpeg.clone());
                    }
                    server.publish(f, d.glass_to_glass_s.map(|g| g * 1e3));
                }
            }
        }
        if let (Some(p), Some(tel)) = (&mut probe, &outputs.telemetry) {
            p.record(t, &site, hand.as_ref(), vr_jpeg.as_deref())?;
            for ev in &guard.events()[guard_seen..] {
                tel.event(t, &format!("operator input: {ev:?}"))?;
            }
            guard_seen = guard.events().len();
        }
        let f = clamp_force(site.vibration_force(t), limit);
        // A device that cannot take a force is told to stop forcing; the loop goes on.
        if device.device().command_force(f).is_err() {
            device.device().zero_force();
        }
    }
    device.device().zero_force();
    if let Some(w) = outputs.record.take() {
        w.finish().map_err(|e| RunError::Other(e.to_string()))?;
    }
    if let (Some(p), Some(img)) = (
        outputs.save_frame.as_deref(),
        site.latest().and_then(|d| d.image.as_ref()),
    ) {
        save_png(img, p).map_err(|e| RunError::Other(e.to_string()))?;
    }
    let s = site.stats();
    Ok(OperatorReport {
        seconds: pacer.now(),
        shown: s.shown,
        skipped: s.skipped,
        keyframe_requests: s.keyframe_requests,
        rejected: site.rejected(),
        decode_ms: Percentiles::of(&s.decode_ms),
        glass_to_glass_ms: Percentiles::of(&s.glass_to_glass_ms),
        rtt_ms: Percentiles::of(&s.rtt_ms),
        task_done_s: match &device {
            OperatorDevice::Scripted(op) => op.done_at(),
            OperatorDevice::Device(_) => None,
        },
        refused_samples: guard.refused(),
        vr_ms: Percentiles::of(&vr_ms),
        vr_served: outputs
            .vr
            .as_ref()
            .map(|(_, srv)| srv.stats().frames_served)
            .unwrap_or(0),
    })
}

/// Where the operator loop's displayed frames also go.
#[derive(Default)]
pub struct Outputs {
    /// Write the last displayed frame here (PNG).
    pub save_frame: Option<PathBuf>,
    /// The VR stage and its MJPEG server.
    pub vr: Option<(crate::vr::VrView, crate::vr::server::MjpegServer)>,
    /// Record every state the device gives (the project's CSV trace).
    pub record: Option<crate::haptics::TraceWriter<BufWriter<std::fs::File>>>,
    /// Log the session to Rerun (in [`run_stream`], both sites log to it).
    pub telemetry: Option<Telemetry>,
}

/// Run both sites in one process, on two threads, over an emulated link, in real time.
#[allow(clippy::too_many_arguments)]
pub fn run_stream(
    scene: &Scene,
    model: &Model,
    remote: &RemoteConfig,
    operator: &OperatorConfig,
    device: OperatorDevice,
    uplink: &NetemConfig,
    downlink: &NetemConfig,
    save_video: Option<&Path>,
    seconds: f64,
    outputs: Outputs,
) -> Result<(RemoteReport, OperatorReport), RunError> {
    let (op_end, remote_end) =
        emulated_pair(uplink, downlink).map_err(|e| RunError::Other(e.to_string()))?;
    let key = [0x5Au8; 32];
    let tel = outputs.telemetry.clone();
    // One clock for both ends of the emulated link, started when both sites are ready.
    let ready = std::sync::Barrier::new(2);
    let start = std::sync::OnceLock::new();
    let clock = || {
        ready.wait();
        *start.get_or_init(Instant::now)
    };
    std::thread::scope(|s| {
        let r = s.spawn(|| {
            run_remote(
                scene,
                model,
                remote,
                remote_end,
                &key,
                save_video,
                seconds,
                clock,
                tel.as_ref(),
            )
        });
        let o = run_operator(operator, device, op_end, &key, seconds, clock, outputs);
        let r = r
            .join()
            .map_err(|_| RunError::Other("the remote thread panicked".into()))?;
        Ok((r?, o?))
    })
}

/// Open a UDP socket for the remote site.
pub fn listen(addr: &str) -> Result<UdpTransport, RunError> {
    UdpTransport::listen(addr).map_err(|e| RunError::Other(e.to_string()))
}

/// Open a UDP socket for the operator site.
pub fn connect(addr: &str) -> Result<UdpTransport, RunError> {
    UdpTransport::connect(addr).map_err(|e| RunError::Other(e.to_string()))
}

/// The default codec settings at the scene camera's size.
pub fn codec_for(scene: &Scene) -> CodecConfig {
    CodecConfig {
        width: scene.camera.width,
        height: scene.camera.height,
        ..Default::default()
    }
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
    /// Frames per second the whole path could sustain on one core (1000 / mean total).
    pub sustainable_fps: f64,
}

impl std::fmt::Display for VideoBench {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "video path, {} frames at {}×{} on {}:",
            self.frames, self.width, self.height, self.adapter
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
            "{:.0} kbit/s at 24 fps, {:.1} datagrams per frame; the path sustains {:.0} fps on one core",
            self.kbps, self.datagrams_per_frame, self.sustainable_fps
        )
    }
}

/// Measure each stage of the video path on `frames` frames of the scene with the arm moving.
pub fn bench_video(
    scene: &Scene,
    model: &Model,
    codec: &CodecConfig,
    frames: usize,
) -> Result<VideoBench, RunError> {
    use super::codec::{Decoder, Encoder};
    use super::render::{Poses, Renderer};
    use super::wire::{fragment_nal_aligned, Header, Kind, Reassembler, Receiver, Sender};
    let err = |e: String| RunError::Other(e);
    let mut twin = crate::sim::Twin::new(scene, model).map_err(|e| err(e.to_string()))?;
    let mut renderer =
        Renderer::new(scene, model, codec.width, codec.height).map_err(|e| err(e.to_string()))?;
    let src = VideoSource::open(&scene.background_source()).map_err(|e| err(e.to_string()))?;
    renderer.set_background(src.frame());
    let mut enc = Encoder::new(codec).map_err(|e| err(e.to_string()))?;
    let mut dec = Decoder::new().map_err(|e| err(e.to_string()))?;
    let key = [9u8; 32];
    let (mut tx, mut rx) = (Sender::new(&key, 1), Receiver::new(&key, 1));
    let mut reasm = Reassembler::new();
    let mut lists: [Vec<f64>; 6] = Default::default();
    let (mut bytes, mut datagrams) = (0usize, 0usize);
    let mut buf = Vec::new();
    let warmup = 5;
    for k in 0..frames + warmup {
        let a = k as f64 / 24.0;
        twin.set_arm_targets(&[0.6 * (1.3 * a).sin(), 0.9 + 0.2 * a.sin(), -1.6]);
        for _ in 0..42 {
            twin.step();
        }
        let t0 = Instant::now();
        let img = renderer
            .render(&Poses::of(&twin, model))
            .map_err(|e| err(e.to_string()))?;
        let t1 = Instant::now();
        let au = enc
            .encode(&img)
            .map_err(|e| err(e.to_string()))?
            .ok_or_else(|| err("the encoder held a frame back".into()))?;
        let t2 = Instant::now();
        let mut sealed = Vec::new();
        let frags = fragment_nal_aligned(&au.data);
        let n = frags.len() as u16;
        for (i, (flags, payload)) in frags.into_iter().enumerate() {
            let mut h = Header::new(Kind::Video);
            h.frame_id = k as u32;
            h.fragment = i as u16;
            h.fragments = n;
            h.flags = flags;
            tx.seal(h, &payload, &mut buf)
                .map_err(|e| err(e.to_string()))?;
            sealed.push(buf.clone());
        }
        let t3 = Instant::now();
        let mut whole = None;
        for d in &sealed {
            let (h, p) = rx.open(d).map_err(|e| err(e.to_string()))?;
            if let Some(f) = reasm.push(&h, p) {
                whole = Some(f.1);
            }
        }
        let whole = whole.ok_or_else(|| err("a frame did not reassemble".into()))?;
        let t4 = Instant::now();
        dec.decode(&whole)
            .map_err(|e| err(e.to_string()))?
            .ok_or_else(|| err("the decoder held a frame back".into()))?;
        let t5 = Instant::now();
        if k < warmup {
            continue;
        }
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
    })
}
