//! The real-time loops: `teletwin remote` and `teletwin operator` (two processes, over UDP) and
//! `teletwin run` (both sites in one process, over the emulated link).
//!
//! Each loop ticks at 1 kHz on the [`WallClock`]; the operator's loop is the [`Station`]'s tick,
//! the same one the trials run on the virtual clock. A real device is read on its own 1 kHz servo
//! thread ([`Served`]); the scripted operator, which must see the display, on the loop's. Ctrl-C
//! ([`stop_on_ctrl_c`]) ends every loop at its next tick, cleanly: force off, files flushed and
//! closed, reports printed.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::clock::{Clock, WallClock};
use super::operator::{OperatorSite, OperatorSiteConfig};
use super::remote::{RemoteSite, RemoteSiteConfig};
use super::robot::{Robot, RobotSpec, Ros2Robot};
use super::station::{OperatorDevice, Recording, Station, StationParts};
use super::{Event, RemoteObserver, SessionError, StationObserver};
use crate::haptics::servo::Served;
use crate::media::source::save_png;
use crate::net::handshake::Keying;
use crate::net::transport::{emulated_pair, Emulated, NetemConfig, Transport};
use crate::sim::{Model, Scene};
use crate::stats::Percentiles;
use crate::vr::server::MjpegServer;

/// Set when the user asks the loops to stop (Ctrl-C, see [`stop_on_ctrl_c`]); every loop checks
/// it each tick and then ends cleanly: force off, files flushed and closed.
pub static STOP: AtomicBool = AtomicBool::new(false);

/// Make Ctrl-C (SIGINT) stop the loops cleanly instead of killing the process.
pub fn stop_on_ctrl_c() -> Result<(), SessionError> {
    Ok(ctrlc::set_handler(|| STOP.store(true, Ordering::SeqCst))?)
}

/// Whether the loops were asked to stop.
pub fn stopped() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// "by reason: auth 3; from 127.0.0.1:5000: 3", or nothing when nothing was rejected.
fn rejections(
    by_reason: &std::collections::BTreeMap<&'static str, u64>,
    sources: &[(String, u64)],
) -> String {
    if by_reason.is_empty() && sources.is_empty() {
        return String::new();
    }
    let r: Vec<String> = by_reason.iter().map(|(k, v)| format!("{k} {v}")).collect();
    let s: Vec<String> = sources
        .iter()
        .take(5)
        .map(|(a, n)| format!("{a} {n}"))
        .collect();
    format!(
        " (by reason: {}; by source: {})",
        if r.is_empty() {
            "–".into()
        } else {
            r.join(", ")
        },
        if s.is_empty() {
            "–".into()
        } else {
            s.join(", ")
        }
    )
}

/// How long the operator waits for the remote to answer the handshake before it gives up,
/// seconds.
pub const ANSWER_TIMEOUT_S: f64 = 5.0;

/// Rate of a real device's servo loop in live sessions, Hz.
pub const SERVO_HZ: f64 = 1000.0;

/// What the remote loop measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RemoteReport {
    /// Seconds run.
    pub seconds: f64,
    /// Times the operator fell silent for longer than the liveness time (live loops).
    pub operator_silences: u64,
    /// The socket's receive buffer and the datagrams the kernel dropped at it (real sockets).
    pub kernel: Option<(usize, u64)>,
    /// Frames sent.
    pub frames: u64,
    /// Keyframes among them.
    pub keyframes: u64,
    /// Keyframe requests received.
    pub keyframe_requests: u64,
    /// Control datagrams applied.
    pub controls: u64,
    /// Sessions established (operators that proved they hold the key; a restart counts again).
    pub sessions: u64,
    /// Hellos answered.
    pub welcomes: u64,
    /// Datagrams rejected.
    pub rejected: u64,
    /// Of which, by reason (the wire format's checks).
    pub rejected_by_reason: std::collections::BTreeMap<&'static str, u64>,
    /// Datagrams rejected or dropped unread, by source address.
    pub rejected_sources: Vec<(String, u64)>,
    /// Render time per frame, ms.
    pub render_ms: Percentiles,
    /// Encode time per frame, ms.
    pub encode_ms: Percentiles,
    /// Encoded video bit rate, kbit/s.
    pub video_kbps: f64,
    /// Repair (forward error correction) bit rate, kbit/s.
    pub repair_kbps: f64,
    /// NACKs received.
    pub nacks: u64,
    /// Fragments sent again for them.
    pub retransmitted: u64,
    /// The newest loss the operator reported (share of video datagrams).
    pub reported_loss: f64,
    /// Ticks skipped because the loop fell behind.
    pub skipped_ticks: u64,
    /// Frames not taken because the last was still being drawn or encoded (pipelined video).
    pub frames_not_taken: u64,
    /// Frames taken late, when the video thread finished the last (pipelined video).
    pub frames_late: u64,
    /// The graphics adapter.
    pub adapter: String,
    /// With a robot it reaches (ROS 2): what the link to it counted.
    pub robot: Option<super::robot::RobotCounts>,
    /// With a camera mount: controls that turned it, and where it pointed at the end (pan,
    /// tilt, roll, degrees).
    pub mount: Option<(u64, [f64; 3])>,
}

impl std::fmt::Display for RemoteReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "remote: {:.1} s, sessions established {} (hellos answered {}), {} frames ({} keyframes, {} requested), {:.0} kbit/s, {} controls applied, {} datagrams rejected{}, {} ticks skipped",
            self.seconds, self.sessions, self.welcomes, self.frames, self.keyframes, self.keyframe_requests, self.video_kbps, self.controls, self.rejected,
            rejections(&self.rejected_by_reason, &self.rejected_sources), self.skipped_ticks
        )?;
        write!(
            f,
            "remote: render median {:.2} ms (p95 {:.2}), encode median {:.2} ms (p95 {:.2}) on {}",
            self.render_ms.median,
            self.render_ms.p95,
            self.encode_ms.median,
            self.encode_ms.p95,
            self.adapter
        )?;
        if self.operator_silences > 0 {
            write!(
                f,
                "\nremote: the operator fell silent {} times",
                self.operator_silences
            )?;
        }
        if self.frames_not_taken + self.frames_late > 0 {
            write!(
                f,
                "\nremote: the video thread was still busy with the last frame: {} frames taken late, {} not taken",
                self.frames_late, self.frames_not_taken
            )?;
        }
        if let Some(r) = &self.robot {
            write!(f, "\nremote: ROS 2 robot: {r}")?;
        }
        if let Some((n, a)) = self.mount {
            write!(
                f,
                "\nremote: the camera mount was turned by {n} controls; at the end pan {:.1}°, tilt {:.1}°, roll {:.1}°",
                a[0], a[1], a[2]
            )?;
        }
        kernel_line(f, "remote", self.kernel)
    }
}

fn remote_report<T: Transport, R: Robot>(
    site: &RemoteSite<T, R>,
    seconds: f64,
    skipped: u64,
    operator_silences: u64,
) -> RemoteReport {
    let s = site.stats();
    RemoteReport {
        seconds,
        operator_silences,
        kernel: kernel_counts(site.transport()),
        frames: s.frames,
        keyframes: s.keyframes,
        keyframe_requests: s.keyframe_requests,
        controls: s.controls,
        sessions: site.sessions(),
        welcomes: s.welcomes,
        // The transport's count (by source) includes what the wire format rejected and what it
        // dropped unread; over the emulated link only the wire format counts.
        rejected: site.rejected().max(site.transport().rejected_total()),
        rejected_by_reason: site.rejected_by_reason().clone(),
        rejected_sources: site.transport().rejected_sources(),
        render_ms: Percentiles::of(&s.render_ms),
        encode_ms: Percentiles::of(&s.encode_ms),
        video_kbps: s.video_bytes as f64 * 8.0 / seconds.max(1e-9) / 1000.0,
        repair_kbps: s.repair_bytes as f64 * 8.0 / seconds.max(1e-9) / 1000.0,
        nacks: s.nacks,
        retransmitted: s.retransmitted,
        reported_loss: s.reported_loss,
        skipped_ticks: skipped,
        frames_not_taken: s.frames_not_taken,
        frames_late: s.frames_late,
        adapter: site.adapter().unwrap_or("none (state mode)").to_string(),
        robot: site.robot().counts(),
        mount: site
            .mount_angles()
            .map(|a| (s.head_controls, a.map(f64::to_degrees))),
    }
}

/// A real socket's receive buffer and the datagrams the kernel dropped at it.
fn kernel_counts<T: Transport>(t: &T) -> Option<(usize, u64)> {
    Some((t.receive_buffer()?, t.kernel_drops()?))
}

/// The report's line for [`kernel_counts`].
fn kernel_line(
    f: &mut std::fmt::Formatter<'_>,
    site: &str,
    k: Option<(usize, u64)>,
) -> std::fmt::Result {
    match k {
        Some((buffer, drops)) => write!(
            f,
            "\n{site}: receive buffer {} KiB, {drops} datagrams dropped by the kernel",
            buffer / 1024
        ),
        None => Ok(()),
    }
}

/// What the operator loop measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct OperatorReport {
    /// Seconds run.
    pub seconds: f64,
    /// When the handshake ended (the remote's welcome arrived), seconds.
    pub established_s: Option<f64>,
    /// Hellos sent.
    pub hellos: u64,
    /// Frames displayed.
    pub shown: u64,
    /// Of those, frames replaced by a newer one within the same tick (never on screen).
    pub superseded: u64,
    /// Frames skipped (lost, undecodable, waiting for a keyframe).
    pub skipped: u64,
    /// Keyframe requests sent.
    pub keyframe_requests: u64,
    /// The video through the link: repaired, retransmitted, concealed, lost.
    pub video: super::VideoCounts,
    /// Datagrams rejected.
    pub rejected: u64,
    /// Of which, by reason (the wire format's checks).
    pub rejected_by_reason: std::collections::BTreeMap<&'static str, u64>,
    /// Datagrams rejected or dropped unread, by source address.
    pub rejected_sources: Vec<(String, u64)>,
    /// Decode time per frame, ms.
    pub decode_ms: Percentiles,
    /// Glass-to-glass latency per displayed frame, ms.
    pub glass_to_glass_ms: Percentiles,
    /// Round trip from the feedback echo, ms.
    pub rtt_ms: Percentiles,
    /// When the scripted operator (or, for a person, the task's judge) saw the task done,
    /// seconds.
    pub task_done_s: Option<f64>,
    /// With a judge: whether the last state shown had the object let go in the target.
    pub task_placed: bool,
    /// Samples the input guard refused.
    pub refused_samples: u64,
    /// VR stage (stereo, distortion, JPEG) per displayed frame, ms.
    pub vr_ms: Percentiles,
    /// JPEG parts the VR page's clients were sent.
    pub vr_served: u64,
    /// Times the remote fell silent for longer than the liveness time.
    pub silences: u64,
    /// Since when the remote was silent at the end, if it was: the session failed.
    pub silent_since: Option<f64>,
    /// The socket's receive buffer and the datagrams the kernel dropped at it (real sockets).
    pub kernel: Option<(usize, u64)>,
    /// With the ghost: its arm's divergence from the remote twin, degrees.
    pub ghost_arm_deg: Percentiles,
    /// With the ghost: its object's divergence, millimetres.
    pub ghost_object_mm: Percentiles,
    /// With the ghost adopting the remote's estimates: what it took up.
    pub ghost_adopted: Option<super::ghost::Adoptions>,
    /// A head-tracked view: head readings observed, controls sent with the predicted head.
    pub head: Option<(u64, u64)>,
    /// A head-tracked page's stage: from a frame's publishing to the page's word that it
    /// displayed it, ms.
    pub page_ms: Percentiles,
    /// Ticks the operator's loop skipped (it fell behind real time).
    pub skipped_ticks: u64,
    /// Displayed frames the VR stage on its own thread did not take (busy with the last).
    pub vr_not_taken: u64,
}

impl std::fmt::Display for OperatorReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if let Some(e) = self.established_s {
            writeln!(
                f,
                "operator: session established at {:.0} ms ({} handshake datagrams sent)",
                e * 1e3,
                self.hellos
            )?;
        }
        writeln!(
            f,
            "operator: {:.1} s, {} frames shown, {} replaced within a tick, {} skipped, {} keyframe requests, {} datagrams rejected{}, {} device samples refused",
            self.seconds, self.shown, self.superseded, self.skipped, self.keyframe_requests, self.rejected,
            rejections(&self.rejected_by_reason, &self.rejected_sources), self.refused_samples
        )?;
        if self.video.repaired + self.video.retransmitted + self.video.lost + self.video.nacks > 0 {
            writeln!(
                f,
                "operator: video datagrams lost {:.1} %; frames repaired {}, completed by retransmission {} ({} NACKs), shown concealed {}, lost {}",
                100.0 * self.video.datagram_loss,
                self.video.repaired,
                self.video.retransmitted,
                self.video.nacks,
                self.video.concealed,
                self.video.lost
            )?;
        }
        write!(
            f,
            "operator: decode median {:.2} ms (p95 {:.2}), glass-to-glass median {:.1} ms (p95 {:.1}), round trip median {:.1} ms",
            self.decode_ms.median, self.decode_ms.p95, self.glass_to_glass_ms.median, self.glass_to_glass_ms.p95, self.rtt_ms.median
        )?;
        if self.vr_ms.n > 0 {
            write!(
                f,
                "\noperator: VR stage {} views, median {:.2} ms (p95 {:.2}), {} JPEG parts served, {} displayed frames not taken (the stage busy)",
                self.vr_ms.n, self.vr_ms.median, self.vr_ms.p95, self.vr_served, self.vr_not_taken
            )?;
        }
        write!(f, "\noperator: {} ticks skipped", self.skipped_ticks)?;
        if self.ghost_arm_deg.n > 0 {
            write!(
                f,
                "\noperator: ghost divergence from the remote twin: arm median {:.2}° (p95 {:.2}°), object median {:.1} mm (p95 {:.1} mm), {} states compared",
                self.ghost_arm_deg.median,
                self.ghost_arm_deg.p95,
                self.ghost_object_mm.median,
                self.ghost_object_mm.p95,
                self.ghost_arm_deg.n
            )?;
        }
        if let Some(a) = self.ghost_adopted {
            write!(
                f,
                "\noperator: the ghost adopted the remote's estimates {} times (the arm {}, the object {}; {} declined, of {} received)",
                a.arm + a.object,
                a.arm,
                a.object,
                a.declined,
                a.received
            )?;
        }
        if let Some((readings, controls)) = self.head {
            write!(
                f,
                "\noperator: head-tracked view: {readings} head readings, {controls} controls carried the predicted head"
            )?;
        }
        if self.page_ms.n > 0 {
            write!(
                f,
                "\noperator: the page displayed {} frames, each {:.1} ms (median; p95 {:.1}) after it was published (stream, decode, the next display, the word back); glass-to-glass to the page ≈ {:.1} ms",
                self.page_ms.n,
                self.page_ms.median,
                self.page_ms.p95,
                self.glass_to_glass_ms.median + self.vr_ms.median + self.page_ms.median
            )?;
        }
        kernel_line(f, "operator", self.kernel)?;
        if self.silences > 0 {
            write!(
                f,
                "\noperator: the remote fell silent {} times",
                self.silences
            )?;
        }
        if let Some(since) = self.silent_since {
            write!(
                f,
                "\noperator: the session failed: nothing from the remote since {since:.1} s"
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

/// How long a live loop runs: `seconds`, or until `ended` is set (the other site of an
/// in-process session has ended), or Ctrl-C.
#[derive(Clone, Copy)]
pub struct Span<'e> {
    seconds: f64,
    ended: Option<&'e AtomicBool>,
}

impl<'e> Span<'e> {
    /// `seconds` of loop time (or Ctrl-C).
    pub fn seconds(seconds: f64) -> Self {
        Span {
            seconds,
            ended: None,
        }
    }

    /// `seconds`, or until `ended` is set.
    pub fn until(seconds: f64, ended: &'e AtomicBool) -> Self {
        Span {
            seconds,
            ended: Some(ended),
        }
    }

    fn over(&self, t: f64) -> bool {
        t > self.seconds || stopped() || self.ended.is_some_and(|e| e.load(Ordering::Acquire))
    }
}

/// Run the remote site on `transport` in real time for as long as `span` says, driving the arm
/// `robot` names; the clock starts at what `start` returns, called once the site is built
/// (building the renderer and encoder takes a while). `observer` looks at the site after every
/// step (the twin's only: it is not called for a robot the site reaches).
#[allow(clippy::too_many_arguments)]
pub fn run_remote<T: Transport>(
    scene: &Scene,
    model: &Model,
    config: &RemoteSiteConfig,
    transport: T,
    keying: &Keying,
    robot: &RobotSpec,
    save_video: Option<&Path>,
    span: Span<'_>,
    start: impl FnOnce() -> Instant,
    observer: Option<Box<dyn RemoteObserver<T> + Send + '_>>,
) -> Result<RemoteReport, SessionError> {
    match robot {
        RobotSpec::Twin => {
            let site = RemoteSite::new(scene, model, config, transport, keying);
            run_remote_site(site, save_video, span, start, observer)
        }
        RobotSpec::Ros2 { graph, topics } => {
            let site = Ros2Robot::new(scene, model, *graph, topics).and_then(|mut robot| {
                // Both sites start once the robot is heard and listens (or the wait is over).
                let r = robot.wait_until_ready(ROS2_READY_S);
                match (r.heard, r.listened_to) {
                    (true, true) => println!(
                        "remote: the ROS 2 robot answered after {:.1} s (its joint states, and a \
                         subscriber to its commands)",
                        r.after_s
                    ),
                    (heard, listened) => eprintln!(
                        "remote: after {ROS2_READY_S} s the ROS 2 robot has {} and {}; going on",
                        if heard {
                            "reported every joint"
                        } else {
                            "not reported every joint"
                        },
                        if listened {
                            "subscribed to its commands"
                        } else {
                            "no subscriber to its commands"
                        }
                    ),
                }
                RemoteSite::with_robot(scene, model, config, transport, keying, robot)
            });
            run_remote_site(site, save_video, span, start, None)
        }
    }
}

/// How long a live session waits for a ROS 2 robot to be heard and to listen before it starts,
/// seconds.
pub const ROS2_READY_S: f64 = 15.0;

/// [`run_remote`] once the site is built (or failed to be).
fn run_remote_site<T: Transport, R: Robot>(
    site: Result<RemoteSite<T, R>, SessionError>,
    save_video: Option<&Path>,
    seconds: Span<'_>,
    start: impl FnOnce() -> Instant,
    mut observer: Option<Box<dyn RemoteObserver<T, R> + Send + '_>>,
) -> Result<RemoteReport, SessionError> {
    let site = site.and_then(|mut site| {
        if let Some(p) = save_video {
            site.save_video(p)?;
        }
        Ok(site)
    });
    // The clock is started even when building failed, so that a partner waiting on it is
    // released.
    let mut clock = WallClock::from(start());
    let mut site = site?;
    site.set_stopwatch(clock.stopwatch());
    let mut silent = None;
    let mut silences = 0;
    let mut sessions_seen = 0;
    let (mut skipped_said, mut next_skip_report) = (0, 0.0);
    loop {
        let t = clock.tick();
        if seconds.over(t) {
            break;
        }
        site.step(t)?;
        let now_silent = site.operator_silent_since(t, super::operator::LIVENESS_S);
        if now_silent.is_some() != silent.is_some() {
            match now_silent {
                Some(since) => {
                    silences += 1;
                    println!("remote: nothing from the operator since {since:.1} s; the arm holds its last target");
                }
                None => println!("remote: the operator is heard again"),
            }
        }
        silent = now_silent;
        if site.sessions() != sessions_seen {
            sessions_seen = site.sessions();
            println!("remote: an operator's session began (session {sessions_seen})");
        }
        if let Some(o) = &mut observer {
            o.remote(t, &site).map_err(SessionError::Observer)?;
        }
        // The twin fell behind real time: said when it happens (once a second at most), not
        // only in the report.
        if clock.skipped() > skipped_said && t >= next_skip_report {
            eprintln!(
                "remote: error: {} physics ticks skipped by {t:.1} s (the loop fell behind real time)",
                clock.skipped()
            );
            skipped_said = clock.skipped();
            next_skip_report = t + 1.0;
        }
    }
    site.finish()?;
    Ok(remote_report(&site, clock.now(), clock.skipped(), silences))
}

/// What the operator loop's station is built with, and where its displayed frames and samples
/// also go.
pub struct Outputs<'a, T: Transport> {
    /// The station's ghost, overlay and VR stage ([`StationParts::build`]).
    pub parts: StationParts,
    /// Write the last displayed frame here (PNG).
    pub save_frame: Option<PathBuf>,
    /// The MJPEG server the VR stage's views are published on.
    pub vr_server: Option<&'a MjpegServer>,
    /// Record every sample the device gives.
    pub record: Option<Recording>,
    /// Looks at the station after every tick and is told every event.
    pub observer: Option<Box<dyn StationObserver<T> + 'a>>,
    /// Ends the session once the display shows the task done (a person's trial).
    pub judge: Option<crate::human::task::TaskJudge>,
    /// A head-tracked view's head ([`Station::with_head`]).
    pub head: Option<Box<dyn crate::vr::view::HeadSource>>,
    /// Make the Cardboard view on the loop's thread, in the tick that displays the frame, instead
    /// of on a thread of its own (the default; [`Station::vr_on_own_thread`]).
    pub vr_on_tick: bool,
}

impl<T: Transport> Default for Outputs<'_, T> {
    fn default() -> Self {
        Outputs {
            parts: StationParts::default(),
            save_frame: None,
            vr_server: None,
            record: None,
            observer: None,
            judge: None,
            head: None,
            vr_on_tick: false,
        }
    }
}

/// Run the operator station on `transport` in real time for `seconds`.
pub fn run_operator<T: Transport>(
    config: &OperatorSiteConfig,
    device: OperatorDevice,
    transport: T,
    keying: &Keying,
    seconds: f64,
    start: impl FnOnce() -> Instant,
    outputs: Outputs<'_, T>,
) -> Result<OperatorReport, SessionError> {
    let site = OperatorSite::new(config, transport, keying);
    let mut clock = WallClock::from(start());
    let site = site?;
    let device = match device {
        OperatorDevice::Device(d) => OperatorDevice::Device(Box::new(
            Served::spawn(d, SERVO_HZ).map_err(SessionError::Thread)?,
        )),
        scripted => scripted,
    };
    let server = outputs.vr_server;
    let mut station = Station::new(site, device, outputs.parts);
    if let Some(h) = outputs.head {
        station = station.with_head(h);
    }
    if !outputs.vr_on_tick {
        station.vr_on_own_thread()?;
    }
    station.set_stopwatch(clock.stopwatch());
    if let Some(r) = outputs.record {
        station.record(r);
    }
    let mut observer = outputs.observer;
    let mut judge = outputs.judge;
    let mut sessions_seen = None;
    let mut next_kernel_read = 0.0;
    loop {
        let t = clock.tick();
        if t > seconds || stopped() {
            break;
        }
        let tick = station.tick(t)?;
        // Said as it happens: a session (again), a remote gone silent, one heard again.
        let established = station.site().stats().established_at;
        if established != sessions_seen {
            sessions_seen = established;
            if let Some(at) = established {
                println!("operator: connected to the remote at {at:.2} s");
            }
        }
        for (_, ev) in station.events() {
            if matches!(ev, Event::RemoteSilent { .. } | Event::RemoteBack) {
                println!("{ev}");
            }
        }
        if t > ANSWER_TIMEOUT_S && station.site().stats().established_at.is_none() {
            station.finish()?;
            return Err(if station.site_mut().unreachable() {
                SessionError::Unreachable
            } else {
                SessionError::NoAnswer(ANSWER_TIMEOUT_S)
            });
        }
        if let Some(o) = &mut observer {
            o.station(t, &station, &tick)
                .map_err(SessionError::Observer)?;
            for (te, ev) in station.events() {
                o.event(*te, ev).map_err(SessionError::Observer)?;
            }
        }
        if let Some(srv) = &server {
            let site = station.site();
            // The transport's count (by source) includes what the wire format rejected; over the
            // emulated link only the wire format counts.
            srv.note_rejected(site.transport().rejected_total().max(site.rejected()));
            srv.note_video(&site.video_counts());
            // Read from the kernel's table: four times a second, not every tick.
            if t >= next_kernel_read {
                next_kernel_read = t + 0.25;
                srv.note_kernel_drops(site.transport().kernel_drops());
            }
        }
        if let (Some(srv), Some(f)) = (&server, tick.vr) {
            let g2g = station.site().latest().and_then(|d| d.glass_to_glass_s);
            srv.publish(f, g2g.map(|g| g * 1e3));
        }
        if let Some(j) = &mut judge {
            let shown = station.site().latest().and_then(|d| d.state.as_ref());
            if shown.is_some_and(|s| j.observe(t, s)) {
                break;
            }
        }
    }
    station.finish()?;
    let site = station.site();
    let shown = station
        .ghosted()
        .or(site.latest().and_then(|d| d.image.as_ref()));
    if let (Some(p), Some(img)) = (outputs.save_frame.as_deref(), shown) {
        save_png(img, p)?;
    }
    let s = site.stats();
    Ok(OperatorReport {
        seconds: clock.now(),
        established_s: s.established_at,
        hellos: s.hellos,
        shown: s.shown,
        superseded: s.superseded,
        skipped: s.skipped,
        keyframe_requests: s.keyframe_requests,
        video: site.video_counts(),
        // The transport's count (by source) includes what the wire format rejected and what it
        // dropped unread; over the emulated link only the wire format counts.
        rejected: site.rejected().max(site.transport().rejected_total()),
        rejected_by_reason: site.rejected_by_reason().clone(),
        rejected_sources: site.transport().rejected_sources(),
        decode_ms: Percentiles::of(&s.decode_ms),
        glass_to_glass_ms: Percentiles::of(&s.glass_to_glass_ms),
        rtt_ms: Percentiles::of(&s.rtt_ms),
        task_done_s: station
            .scripted()
            .and_then(|op| op.done_at())
            .or(judge.as_ref().and_then(|j| j.done_at())),
        task_placed: judge.as_ref().is_some_and(|j| j.placed()),
        refused_samples: station.refused(),
        vr_ms: Percentiles::of(station.vr_ms()),
        vr_served: server.map(|srv| srv.stats().frames_served).unwrap_or(0),
        silences: s.silences,
        silent_since: site.silent_since(),
        kernel: kernel_counts(site.transport()),
        ghost_arm_deg: Percentiles::of(&divergence(site, |d| d.arm_deg)),
        ghost_object_mm: Percentiles::of(&divergence(site, |d| d.object_mm)),
        ghost_adopted: site.ghost().filter(|g| g.learns()).map(|g| g.adoptions()),
        head: site.head().map(|_| (s.head_readings, s.head_controls)),
        page_ms: Percentiles::of(&server.map(|srv| srv.page_ms()).unwrap_or_default()),
        skipped_ticks: clock.skipped(),
        vr_not_taken: station.vr_not_taken(),
    })
}

/// One measure of the site's ghost's divergence, every state compared (none without a ghost).
fn divergence<T: Transport>(
    site: &OperatorSite<T>,
    f: impl Fn(&super::ghost::Divergence) -> f64,
) -> Vec<f64> {
    site.ghost()
        .map(|g| g.divergence().iter().map(f).collect())
        .unwrap_or_default()
}

/// Run both sites in one process, on two threads, over an emulated link, in real time: a live
/// session (`teletwin run`; with a ROS 2 robot as `robot`, `teletwin operator --ros2`: the
/// remote site beside the station, the emulated link between them, the robot on the graph).
/// `remote_observer` looks at the remote site from its thread (the twin's only).
#[allow(clippy::too_many_arguments)]
pub fn run_session(
    scene: &Scene,
    model: &Model,
    robot: &RobotSpec,
    remote: &RemoteSiteConfig,
    operator: &OperatorSiteConfig,
    device: OperatorDevice,
    uplink: &NetemConfig,
    downlink: &NetemConfig,
    save_video: Option<&Path>,
    seconds: f64,
    outputs: Outputs<'_, Emulated>,
    remote_observer: Option<Box<dyn RemoteObserver<Emulated> + Send + '_>>,
) -> Result<(RemoteReport, OperatorReport), SessionError> {
    let (op_end, remote_end) = emulated_pair(uplink, downlink)?;
    // A key that never leaves the process; the sites still shake hands over the emulated link,
    // as two processes do.
    let keying = Keying::PreShared([0x5Au8; 32]);
    // One clock for both ends of the emulated link, started when both sites are ready.
    let ready = std::sync::Barrier::new(2);
    let start = std::sync::OnceLock::new();
    let clock = || {
        ready.wait();
        *start.get_or_init(Instant::now)
    };
    // The remote stops when the operator's side ends (at its time, or once a judge sees the
    // task done).
    let ended = AtomicBool::new(false);
    let span = Span::until(seconds, &ended);
    std::thread::scope(|s| {
        let r = s.spawn(|| {
            run_remote(
                scene,
                model,
                remote,
                remote_end,
                &keying,
                robot,
                save_video,
                span,
                clock,
                remote_observer,
            )
        });
        let o = run_operator(operator, device, op_end, &keying, seconds, clock, outputs);
        ended.store(true, Ordering::Release);
        let r = r
            .join()
            .map_err(|_| SessionError::Panicked("remote site"))?;
        Ok((r?, o?))
    })
}
