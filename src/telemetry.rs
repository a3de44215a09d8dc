//! Rerun telemetry: a session or a trial on one timeline, saved as an `.rrd` file or streamed to a
//! running viewer.
//!
//! What is logged, by entity path (all on the `time` timeline, loop time in seconds):
//!
//! | entity | what | when |
//! |---|---|---|
//! | `world` | view coordinates (right-handed, z up) | once |
//! | `world/table`, `world/target` | boxes | once |
//! | `world/arm/<link>` | the link's world pose (`Transform3D`) | every sample |
//! | `world/arm/<link>/visual_<i>` | the URDF visual: box, cylinder, capsule, sphere or mesh (`Asset3D`), placed in the link frame | once |
//! | `world/object` | the object's pose, and its box once | every sample |
//! | `world/contacts` | the finger–object contact points | every sample |
//! | `twin/arm_q/q<i>` | the twin's joint angles, degrees | every sample |
//! | `twin/finger_force/<finger>`, `twin/grasped` | contact forces (N) and the grasp (0/1) | every sample |
//! | `angles/true/q<i>` | the operator's hand (Omni joints), degrees | every sample |
//! | `angles/predicted/q<i>` | the predicted angles sent on the uplink, degrees | every control |
//! | `angles/displayed/q<i>` | the angles the display shows (the displayed arm mapped back to the Omni's joints), degrees | every displayed frame |
//! | `haptics/vibration_n` | the vibration force the device renders, newtons | every sample |
//! | `video/rendered` | the rendered frames as the HEVC stream sent (`VideoStream`, H.265) | every encoded frame |
//! | `video/decoded` | the decoded frames on the operator's display (JPEG) | every displayed frame |
//! | `vr/view` | the stereo, lens-corrected view (JPEG) | every VR frame |
//! | `world/ghost/<link>`, `world/ghost/object` | with the predictive display: the operator-side twin's poses, its geometry once, translucent | every sample |
//! | `video/ghost` | with the predictive display: the decoded frame with the ghost drawn over it (JPEG) | every displayed frame |
//! | `ghost/divergence_arm_deg`, `ghost/divergence_object_mm` | the ghost's divergence from the remote twin | every remote state compared |
//! | `latency/glass_to_glass_ms`, `latency/rtt_ms`, `latency/horizon_ms` | per-frame latencies | as measured |
//! | `latency/render_ms`, `latency/encode_ms`, `latency/decode_ms` | stage times | per frame |
//! | `net/remote_rejected`, `net/operator_rejected` | datagrams each site has rejected so far (the wire format's checks) | when it changes |
//! | `net/remote_kernel_drops`, `net/operator_kernel_drops` | datagrams the kernel dropped at each site's socket for want of buffer space, so far (real sockets only) | read 4 times a second, logged when it changes |
//! | `video/frames_repaired`, `video/frames_retransmitted`, `video/frames_concealed`, `video/frames_lost`, `video/nacks`, `video/datagram_loss` | the video through the link so far (the operator site's counts) | when one changes |
//! | `events` | operator, twin and guard events (`TextLog`) | as they happen |
//!
//! The remote and the operator side each log through their own probe ([`RemoteProbe`],
//! [`OperatorProbe`]); both share one [`Telemetry`] (a clonable handle on one recording), so a
//! session in one process, with its sites on two threads, lands in one file.
//!
//! Rerun's own URDF importer is not used: the project already parses the URDF
//! ([`crate::sim::Model`]), and logging the links' geometry itself keeps the Rerun build to its
//! SDK and the entity tree the same for every model.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::Isometry3;

use crate::haptics::DeviceState;
use crate::net::transport::Transport;
use crate::session::{
    Event, ObserverError, OperatorSite, RemoteObserver, RemoteSite, Station, StationObserver, Tick,
};
use crate::sim::scene::Mapping;
use crate::sim::urdf::Shape;
use crate::sim::{Model, Scene, Twin};

/// Errors of telemetry.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TelemetryError {
    /// The recording could not be opened (file or viewer).
    #[error("opening the Rerun recording ({target}): {message}")]
    Open {
        /// The file or the viewer's address.
        target: String,
        /// Why.
        message: String,
    },
    /// The viewer could not be reached.
    #[error("opening the Rerun recording ({target}): {source}")]
    Viewer {
        /// The viewer's address, as the sink names it.
        target: String,
        /// Why.
        source: ViewerError,
    },
    /// A mesh of the arm could not be read.
    #[error("link {link}: mesh {}: {message}", path.display())]
    Mesh {
        /// The link.
        link: String,
        /// The mesh file.
        path: PathBuf,
        /// Why.
        message: String,
    },
    /// A frame could not be encoded for the log.
    #[error("encoding a frame for Rerun: {0}")]
    Frame(#[from] crate::media::jpeg::JpegError),
    /// Rerun refused to log or flush.
    #[error("Rerun: {0}")]
    Log(String),
}

/// Why a running viewer could not be reached.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ViewerError {
    /// The address is not a Rerun gRPC URL.
    #[error("`{url}` is not a Rerun gRPC URL (rerun+http://HOST:PORT/proxy){}", why.as_deref().map(|w| format!(": {w}")).unwrap_or_default())]
    NotAUrl {
        /// The address given (bounded).
        url: String,
        /// The URL parser's message, where it gave one.
        why: Option<String>,
    },
    /// The host does not resolve.
    #[error("`{authority}`: {source}")]
    Resolve {
        /// `host:port`.
        authority: String,
        /// The resolver's error.
        source: std::io::Error,
    },
    /// Nothing listens at the address.
    #[error(
        "no Rerun viewer is listening at {authority}: start one with `rerun`, or save the \
         session with --rrd FILE"
    )]
    NotListening {
        /// `host:port`.
        authority: String,
    },
    /// The viewer refused or closed the connection before it was made.
    #[error("the viewer at {url} closed the connection ({reason})")]
    Closed {
        /// The address.
        url: String,
        /// What the gRPC client reported.
        reason: String,
    },
    /// The viewer did not take the connection in time ([`CONNECT_TIMEOUT`]).
    #[error("the viewer at {url} did not take the connection within {secs} s")]
    NoConnection {
        /// The address.
        url: String,
        /// How long it was waited for.
        secs: u64,
    },
}

fn log_err(e: impl std::fmt::Display) -> TelemetryError {
    TelemetryError::Log(e.to_string())
}

/// Where the recording goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Sink {
    /// An `.rrd` file.
    File(PathBuf),
    /// A running Rerun viewer, at its gRPC address (None: the viewer's default on this machine,
    /// `rerun+http://127.0.0.1:9876/proxy`).
    Viewer(Option<String>),
}

impl std::fmt::Display for Sink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Sink::File(p) => write!(f, "{}", p.display()),
            Sink::Viewer(Some(u)) => write!(f, "viewer at {u}"),
            Sink::Viewer(None) => write!(f, "viewer at {DEFAULT_VIEWER}"),
        }
    }
}

/// What is logged, and how often.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TelemetryConfig {
    /// Rate of the twin's and the hand's samples (poses, angles, forces), Hz (default 100; the
    /// loop runs at 1 kHz).
    pub rate_hz: f64,
    /// Whether frames are logged (rendered, decoded, VR; default true).
    pub frames: bool,
    /// JPEG quality of the decoded frames (default 80).
    pub jpeg_quality: i32,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        TelemetryConfig {
            rate_hz: 100.0,
            frames: true,
            jpeg_quality: 80,
        }
    }
}

/// One recording, shared by the probes of a session (see the module docs).
#[derive(Clone)]
pub struct Telemetry {
    rec: rerun::RecordingStream,
    config: TelemetryConfig,
    links: Arc<Vec<String>>,
    mapping: Arc<Mapping>,
    model: Arc<Model>,
    object_size: [f64; 3],
    sink: Sink,
}

/// A Rerun viewer's default address on this machine.
pub const DEFAULT_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// The timeline everything is logged on: loop time, seconds.
pub const TIMELINE: &str = "time";

fn quat(p: &Isometry3<f64>) -> rerun::Quaternion {
    let q = p.rotation.quaternion();
    rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32])
}

fn f32s(v: [f64; 3]) -> [f32; 3] {
    [v[0] as f32, v[1] as f32, v[2] as f32]
}

fn transform(p: &Isometry3<f64>) -> rerun::Transform3D {
    let t = p.translation.vector;
    rerun::Transform3D::from_translation_rotation(f32s([t.x, t.y, t.z]), quat(p))
}

fn color(rgba: [f64; 4]) -> rerun::Color {
    let c = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    rerun::Color::from_unmultiplied_rgba(c(rgba[0]), c(rgba[1]), c(rgba[2]), c(rgba[3]))
}

/// Entity path of a URDF link: names are kept where Rerun takes them as they are, other
/// characters become `_`.
fn link_path(name: &str) -> String {
    format!("world/arm/{}", entity_name(name))
}

/// The ghost's (the operator-side twin's) entity path of a URDF link.
fn ghost_path(name: &str) -> String {
    format!("world/ghost/{}", entity_name(name))
}

/// The ghost's colour in the 3-D view (translucent cyan).
const GHOST_RGBA: [f64; 4] = [0.3, 0.9, 1.0, 0.35];

fn entity_name(name: &str) -> String {
    let clean: String = name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    clean
}

const FINGERS: [&str; 2] = ["driving", "mimicking"];

impl Telemetry {
    /// Open a recording for `scene` (application id `teletwin`, recording `name`) and log the
    /// static parts: the view, the table, the target, the object's box and every link's geometry.
    pub fn open(
        sink: &Sink,
        name: &str,
        scene: &Scene,
        model: &Model,
        config: TelemetryConfig,
    ) -> Result<Self, TelemetryError> {
        if !(config.rate_hz.is_finite() && config.rate_hz > 0.0) {
            return Err(TelemetryError::Open {
                target: sink.to_string(),
                message: format!("sample rate {} Hz must be positive", config.rate_hz),
            });
        }
        let builder = rerun::RecordingStreamBuilder::new("teletwin").recording_name(name);
        let open_err = |e: rerun::RecordingStreamError| TelemetryError::Open {
            target: sink.to_string(),
            message: e.to_string(),
        };
        let rec = match sink {
            Sink::File(p) => {
                if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).map_err(|e| TelemetryError::Open {
                        target: sink.to_string(),
                        message: e.to_string(),
                    })?;
                }
                builder.save(p).map_err(open_err)?
            }
            Sink::Viewer(url) => {
                let url = url.clone().unwrap_or_else(|| DEFAULT_VIEWER.to_string());
                let viewer_err = |source| TelemetryError::Viewer {
                    target: sink.to_string(),
                    source,
                };
                viewer_listening(&url).map_err(viewer_err)?;
                let sink_ = connected_sink(&url).map_err(viewer_err)?;
                let rec = builder.buffered().map_err(open_err)?;
                rec.set_sink(Box::new(sink_));
                rec
            }
        };
        let t = Telemetry {
            rec,
            config,
            links: Arc::new(model.links.iter().map(|l| link_path(&l.name)).collect()),
            mapping: Arc::new(scene.view_mapping()),
            model: Arc::new(model.clone()),
            object_size: scene.object.size_m,
            sink: sink.clone(),
        };
        t.log_static_scene(scene, model)?;
        Ok(t)
    }

    /// Where it goes.
    pub fn sink(&self) -> &Sink {
        &self.sink
    }

    fn log_static_scene(&self, scene: &Scene, model: &Model) -> Result<(), TelemetryError> {
        let r = &self.rec;
        r.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())
            .map_err(log_err)?;
        let fixed_box = |path: &str, centre: [f64; 3], size: [f64; 3], rgba: [f64; 4]| {
            r.log_static(
                path,
                &rerun::Boxes3D::from_centers_and_sizes([f32s(centre)], [f32s(size)])
                    .with_colors([color(rgba)]),
            )
            .map_err(log_err)
        };
        let (tb, tg) = (&scene.table, &scene.target);
        fixed_box(
            "world/table",
            [
                tb.centre_xy_m[0],
                tb.centre_xy_m[1],
                tb.top_z_m - 0.5 * tb.size_m[2],
            ],
            tb.size_m,
            [0.55, 0.42, 0.3, 1.0],
        )?;
        // The target: a thin slab on the table top.
        fixed_box(
            "world/target",
            [tg.centre_xy_m[0], tg.centre_xy_m[1], tb.top_z_m + 0.0005],
            [tg.size_xy_m[0], tg.size_xy_m[1], 0.001],
            [0.2, 0.75, 0.3, 1.0],
        )?;
        r.log_static(
            "world/object/box",
            &rerun::Boxes3D::from_sizes([f32s(scene.object.size_m)])
                .with_colors([color([0.85, 0.2, 0.2, 1.0])]),
        )
        .map_err(log_err)?;
        self.log_links(model, &self.links, None)
    }

    /// Every link's visuals under `paths` (one per link), in their URDF colours or all in `tint`.
    fn log_links(
        &self,
        model: &Model,
        paths: &[String],
        tint: Option<[f64; 4]>,
    ) -> Result<(), TelemetryError> {
        let r = &self.rec;
        for (link, path) in model.links.iter().zip(paths.iter()) {
            for (i, v) in link.visuals.iter().enumerate() {
                let vp = format!("{path}/visual_{i}");
                let col = color(tint.unwrap_or(v.rgba.unwrap_or([0.7, 0.7, 0.75, 1.0])));
                match &v.shape {
                    Shape::Box(size) => r.log_static(
                        vp.as_str(),
                        &rerun::Boxes3D::from_sizes([f32s(*size)]).with_colors([col]),
                    ),
                    Shape::Cylinder { radius, length } => r.log_static(
                        vp.as_str(),
                        &rerun::Cylinders3D::from_lengths_and_radii(
                            [*length as f32],
                            [*radius as f32],
                        )
                        .with_colors([col]),
                    ),
                    Shape::Capsule { radius, length } => r.log_static(
                        vp.as_str(),
                        // Rerun's capsule runs from the origin along +z; the URDF's is centred.
                        &rerun::Capsules3D::from_lengths_and_radii(
                            [*length as f32],
                            [*radius as f32],
                        )
                        .with_translations([[0.0, 0.0, -0.5 * *length as f32]])
                        .with_colors([col]),
                    ),
                    Shape::Sphere(radius) => r.log_static(
                        vp.as_str(),
                        &rerun::Ellipsoids3D::from_radii([*radius as f32]).with_colors([col]),
                    ),
                    Shape::Mesh { path: file, .. } => {
                        let asset = rerun::Asset3D::from_file_path(file).map_err(|e| {
                            TelemetryError::Mesh {
                                link: link.name.clone(),
                                path: file.clone(),
                                message: e.to_string(),
                            }
                        })?;
                        r.log_static(vp.as_str(), &asset.with_albedo_factor(col.0))
                    }
                }
                .map_err(log_err)?;
                let scale = match &v.shape {
                    Shape::Mesh { scale, .. } => f32s(*scale),
                    _ => [1.0; 3],
                };
                let t = v.pose.translation.vector;
                r.log_static(
                    vp.as_str(),
                    &rerun::Transform3D::from_translation_rotation_scale(
                        f32s([t.x, t.y, t.z]),
                        quat(&v.pose),
                        scale,
                    ),
                )
                .map_err(log_err)?;
            }
        }
        Ok(())
    }

    fn at(&self, t: f64) {
        self.rec.set_duration_secs(TIMELINE, t);
    }

    /// The ghost's static parts: its links' geometry and its object's box, translucent.
    fn log_ghost_static(&self) -> Result<(), TelemetryError> {
        let paths: Vec<String> = self
            .model
            .links
            .iter()
            .map(|l| ghost_path(&l.name))
            .collect();
        self.log_links(&self.model, &paths, Some(GHOST_RGBA))?;
        self.rec
            .log_static(
                "world/ghost/object/box",
                &rerun::Boxes3D::from_sizes([f32s(self.object_size)])
                    .with_colors([color(GHOST_RGBA)]),
            )
            .map_err(log_err)
    }

    /// The ghost at loop time `t`: its links' and object's poses.
    fn ghost(&self, t: f64, ghost: &crate::session::ghost::Ghost) -> Result<(), TelemetryError> {
        self.at(t);
        let twin = ghost.twin();
        for (l, link) in self.model.links.iter().enumerate() {
            self.rec
                .log(
                    ghost_path(&link.name).as_str(),
                    &transform(&twin.link_pose(l)),
                )
                .map_err(log_err)?;
        }
        self.rec
            .log("world/ghost/object", &transform(&twin.object_pose()))
            .map_err(log_err)
    }

    fn scalar(&self, path: &str, v: f64) -> Result<(), TelemetryError> {
        self.rec
            .log(path, &rerun::Scalars::new([v]))
            .map_err(log_err)
    }

    fn angles(&self, kind: &str, q: &[f64; 3]) -> Result<(), TelemetryError> {
        for (i, v) in q.iter().enumerate() {
            self.scalar(&format!("angles/{kind}/q{}", i + 1), v.to_degrees())?;
        }
        Ok(())
    }

    /// A head-tracked view's turn (the head read, predicted, or a frame's stamp) as its pan,
    /// tilt and roll, degrees, under `path`.
    fn head(&self, path: &str, turn: &crate::vr::view::Turn) -> Result<(), TelemetryError> {
        let a = crate::vr::view::pan_tilt_roll(turn);
        for (name, v) in ["pan_deg", "tilt_deg", "roll_deg"].iter().zip(a) {
            self.scalar(&format!("{path}/{name}"), v.to_degrees())?;
        }
        Ok(())
    }

    /// Log an event at loop time `t`.
    pub fn event(&self, t: f64, text: &str) -> Result<(), TelemetryError> {
        self.at(t);
        self.rec
            .log("events", &rerun::TextLog::new(text))
            .map_err(log_err)
    }

    /// The twin at loop time `t`: link and object poses, contacts, joint angles, forces, grasp.
    pub fn twin(&self, t: f64, twin: &Twin) -> Result<(), TelemetryError> {
        self.at(t);
        let r = &self.rec;
        for (l, path) in self.links.iter().enumerate() {
            r.log(path.as_str(), &transform(&twin.link_pose(l)))
                .map_err(log_err)?;
        }
        r.log("world/object", &transform(&twin.object_pose()))
            .map_err(log_err)?;
        let points: Vec<[f32; 3]> = twin.contact_points().into_iter().map(f32s).collect();
        r.log(
            "world/contacts",
            &rerun::Points3D::new(points)
                .with_radii([0.003])
                .with_colors([color([1.0, 0.9, 0.1, 1.0])]),
        )
        .map_err(log_err)?;
        for (i, s) in twin.arm_state().iter().enumerate() {
            self.scalar(&format!("twin/arm_q/q{}", i + 1), s.q.to_degrees())?;
        }
        for (name, f) in FINGERS.iter().zip(twin.finger_forces()) {
            self.scalar(&format!("twin/finger_force/{name}"), f)?;
        }
        self.scalar("twin/grasped", twin.grasped() as u8 as f64)
    }

    /// The HEVC stream's codec, logged once before the first encoded frame.
    fn video_codec(&self) -> Result<(), TelemetryError> {
        self.rec
            .log_static(
                "video/rendered",
                &rerun::VideoStream::new(rerun::components::VideoCodec::H265),
            )
            .map_err(log_err)
    }
}

/// Says when a sample is due at a fixed rate of loop time.
struct Every {
    period: f64,
    next: f64,
}

impl Every {
    fn new(rate_hz: f64) -> Self {
        Every {
            period: 1.0 / rate_hz,
            next: 0.0,
        }
    }

    /// Whether a sample is due at `t`; a loop that fell behind resumes from `t`.
    fn due(&mut self, t: f64) -> bool {
        if t + 1e-9 < self.next {
            return false;
        }
        self.next += self.period;
        if self.next <= t {
            self.next = t + self.period;
        }
        true
    }
}

/// How often the kernel's drop count at a site's socket is read (it is a scan of
/// `/proc/net/udp`, too dear for every tick).
const KERNEL_DROPS_HZ: f64 = 4.0;

/// A site's kernel drops, logged under `path` when they change.
struct KernelDrops {
    path: &'static str,
    every: Every,
    logged: Option<u64>,
}

impl KernelDrops {
    fn new(path: &'static str) -> Self {
        KernelDrops {
            path,
            every: Every::new(KERNEL_DROPS_HZ),
            logged: None,
        }
    }

    fn record(
        &mut self,
        tel: &Telemetry,
        t: f64,
        transport: &impl Transport,
    ) -> Result<(), TelemetryError> {
        if !self.every.due(t) {
            return Ok(());
        }
        let Some(n) = transport.kernel_drops() else {
            return Ok(());
        };
        if self.logged != Some(n) {
            self.logged = Some(n);
            tel.at(t);
            tel.scalar(self.path, n as f64)?;
        }
        Ok(())
    }
}

/// The remote site's side of the log: the twin at the sample rate and every encoded frame.
pub struct RemoteProbe {
    tel: Telemetry,
    every: Every,
    frame: Option<u32>,
    codec_logged: bool,
    stage_times: usize,
    rejected: u64,
    kernel_drops: KernelDrops,
}

impl RemoteProbe {
    /// A probe logging to `tel`.
    pub fn new(tel: &Telemetry) -> Self {
        RemoteProbe {
            tel: tel.clone(),
            every: Every::new(tel.config.rate_hz),
            frame: None,
            codec_logged: false,
            stage_times: 0,
            rejected: 0,
            kernel_drops: KernelDrops::new("net/remote_kernel_drops"),
        }
    }

    /// Log what is new at the remote site at loop time `t` (call after each step).
    pub fn record<T: Transport>(
        &mut self,
        t: f64,
        site: &RemoteSite<T>,
    ) -> Result<(), TelemetryError> {
        if self.every.due(t) {
            self.tel.twin(t, site.twin())?;
        }
        if site.rejected() != self.rejected {
            self.rejected = site.rejected();
            self.tel.at(t);
            self.tel
                .scalar("net/remote_rejected", self.rejected as f64)?;
        }
        self.kernel_drops.record(&self.tel, t, site.transport())?;
        let s = site.stats();
        if s.render_ms.len() > self.stage_times {
            self.tel.at(t);
            for (r, e) in s.render_ms[self.stage_times..]
                .iter()
                .zip(&s.encode_ms[self.stage_times..])
            {
                self.tel.scalar("latency/render_ms", *r)?;
                self.tel.scalar("latency/encode_ms", *e)?;
            }
            self.stage_times = s.render_ms.len();
        }
        let Some(f) = site.last_encoded().filter(|_| self.tel.config.frames) else {
            return Ok(());
        };
        if self.frame == Some(f.frame_id) {
            return Ok(());
        }
        // The viewer's decoder starts at a keyframe.
        if !self.codec_logged && !f.keyframe {
            return Ok(());
        }
        if !self.codec_logged {
            self.tel.video_codec()?;
            self.codec_logged = true;
        }
        self.frame = Some(f.frame_id);
        self.tel.at(f.t);
        self.tel
            .rec
            .log(
                "video/rendered",
                &rerun::VideoStream::update_fields()
                    .with_sample(f.data.clone())
                    .with_is_keyframe(f.keyframe),
            )
            .map_err(log_err)
    }
}

impl<T: Transport> RemoteObserver<T> for RemoteProbe {
    fn remote(&mut self, t: f64, site: &RemoteSite<T>) -> Result<(), ObserverError> {
        Ok(self.record(t, site)?)
    }
}

/// The operator site's side of the log: the hand, the predictions, the displayed frames, the
/// vibration and the latencies.
pub struct OperatorProbe {
    tel: Telemetry,
    every: Every,
    controls: u64,
    shown: u64,
    rtt: usize,
    rejected: u64,
    kernel_drops: KernelDrops,
    video: crate::session::VideoCounts,
    ghost_static: bool,
    divergence: usize,
}

impl OperatorProbe {
    /// A probe logging to `tel`.
    pub fn new(tel: &Telemetry) -> Self {
        OperatorProbe {
            tel: tel.clone(),
            every: Every::new(tel.config.rate_hz),
            controls: 0,
            shown: 0,
            rtt: 0,
            rejected: 0,
            kernel_drops: KernelDrops::new("net/operator_kernel_drops"),
            video: Default::default(),
            ghost_static: false,
            divergence: 0,
        }
    }

    /// Log what is new at the operator site at loop time `t` (call after each step), with the
    /// hand as read and the newest displayed frame with the ghost drawn over it, if it is (the
    /// VR stage's view is logged by the station's observer, when the stage gives it back).
    pub fn record<T: Transport>(
        &mut self,
        t: f64,
        site: &OperatorSite<T>,
        hand: Option<&DeviceState>,
        ghosted: Option<&crate::media::Image>,
    ) -> Result<(), TelemetryError> {
        let tel = &self.tel;
        if let Some(g) = site.ghost() {
            if !self.ghost_static {
                self.ghost_static = true;
                tel.log_ghost_static()?;
            }
            let new = &g.divergence()[self.divergence.min(g.divergence().len())..];
            for d in new {
                tel.at(d.t);
                tel.scalar("ghost/divergence_arm_deg", d.arm_deg)?;
                tel.scalar("ghost/divergence_object_mm", d.object_mm)?;
            }
            self.divergence = g.divergence().len();
        }
        if self.every.due(t) {
            if let Some(g) = site.ghost() {
                tel.ghost(t, g)?;
            }
            tel.at(t);
            if let Some(h) = hand {
                tel.angles("true", &h.joints)?;
            }
            if let Some(turn) = site.head() {
                tel.head("head/read", &turn)?;
            }
            let f = site.vibration_force(t);
            tel.scalar(
                "haptics/vibration_n",
                (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt(),
            )?;
        }
        let s = site.stats();
        if s.controls != self.controls {
            self.controls = s.controls;
            if let Some(c) = site.last_control() {
                tel.at(c.operator_t);
                tel.angles("predicted", &c.joints)?;
                if let Some(q) = c.head {
                    tel.head("head/predicted", &crate::vr::view::from_wire(q))?;
                }
                if let Some(h) = s.horizon_ms.last() {
                    tel.scalar("latency/horizon_ms", *h)?;
                }
            }
        }
        if site.rejected() != self.rejected {
            self.rejected = site.rejected();
            tel.at(t);
            tel.scalar("net/operator_rejected", self.rejected as f64)?;
        }
        self.kernel_drops.record(tel, t, site.transport())?;
        let mut v = site.video_counts();
        v.shown = self.video.shown;
        if v != self.video {
            self.video = v;
            tel.at(t);
            for (name, x) in [
                ("video/frames_repaired", v.repaired as f64),
                ("video/frames_retransmitted", v.retransmitted as f64),
                ("video/frames_concealed", v.concealed as f64),
                ("video/frames_lost", v.lost as f64),
                ("video/nacks", v.nacks as f64),
                ("video/datagram_loss", v.datagram_loss),
            ] {
                tel.scalar(name, x)?;
            }
        }
        if s.rtt_ms.len() > self.rtt {
            tel.at(t);
            for r in &s.rtt_ms[self.rtt..] {
                tel.scalar("latency/rtt_ms", *r)?;
            }
            self.rtt = s.rtt_ms.len();
        }
        if s.shown == self.shown {
            return Ok(());
        }
        self.shown = s.shown;
        let Some(d) = site.latest() else {
            return Ok(());
        };
        tel.at(d.shown_at);
        if let Some(st) = &d.state {
            tel.angles("displayed", &tel.mapping.hand_for(&st.arm_q))?;
            if let Some(q) = st.camera {
                tel.head("head/frame", &crate::vr::view::from_wire(q))?;
            }
        }
        if let Some(g) = d.glass_to_glass_s {
            tel.scalar("latency/glass_to_glass_ms", g * 1e3)?;
        }
        if d.image.is_some() {
            if let Some(ms) = s.decode_ms.last() {
                tel.scalar("latency/decode_ms", *ms)?;
            }
        }
        if !tel.config.frames {
            return Ok(());
        }
        if let Some(img) = &d.image {
            let jpeg = crate::media::jpeg::encode(img, tel.config.jpeg_quality)?;
            tel.rec
                .log(
                    "video/decoded",
                    &rerun::EncodedImage::from_file_contents(jpeg)
                        .with_media_type(rerun::MediaType::jpeg()),
                )
                .map_err(log_err)?;
        }
        if let Some(img) = ghosted {
            let jpeg = crate::media::jpeg::encode(img, tel.config.jpeg_quality)?;
            tel.rec
                .log(
                    "video/ghost",
                    &rerun::EncodedImage::from_file_contents(jpeg)
                        .with_media_type(rerun::MediaType::jpeg()),
                )
                .map_err(log_err)?;
        }
        Ok(())
    }
}

impl<T: Transport> StationObserver<T> for OperatorProbe {
    fn station(&mut self, t: f64, station: &Station<T>, tick: &Tick) -> Result<(), ObserverError> {
        let ghosted = station.ghosted().filter(|_| tick.shown);
        self.record(t, station.site(), tick.hand.as_ref(), ghosted)?;
        // The view the VR stage made (this tick, or on its own thread since a frame was shown)
        // and its time (stereo and lens correction and JPEG; for a head-tracked page, the JPEG of
        // the frame as rendered).
        if let Some(f) = &tick.vr {
            let tel = &self.tel;
            tel.at(t);
            if let Some(ms) = station.vr_ms().last() {
                tel.scalar("latency/vr_ms", *ms)?;
            }
            if tel.config.frames {
                tel.rec
                    .log(
                        "vr/view",
                        &rerun::EncodedImage::from_file_contents(f.jpeg.clone())
                            .with_media_type(rerun::MediaType::jpeg()),
                    )
                    .map_err(log_err)?;
            }
        }
        Ok(())
    }

    fn event(&mut self, t: f64, event: &Event) -> Result<(), ObserverError> {
        Ok(self.tel.event(t, &event.to_string())?)
    }
}

/// How long [`Telemetry::finish`] waits for a viewer to take what is still queued.
pub const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(5);

impl Telemetry {
    /// Flush everything to the file or the viewer. A viewer that does not take it within
    /// [`FLUSH_TIMEOUT`] (gone, or stalled) is disconnected and the rest dropped, with an error
    /// that says so, rather than holding the session open.
    pub fn finish(&self) -> Result<(), TelemetryError> {
        match self.rec.flush_with_timeout(FLUSH_TIMEOUT) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.rec.disconnect();
                Err(TelemetryError::Log(format!(
                    "the end of the recording did not reach the {} (waited up to {} s: {e}); \
                     the rest is dropped",
                    self.sink,
                    FLUSH_TIMEOUT.as_secs()
                )))
            }
        }
    }
}

impl Telemetry {
    /// Finish a live session's recording: a file that cannot be completed is an error; a viewer
    /// that went away during the session is a warning (returned), and the session's results
    /// stand.
    pub fn finish_session(&self) -> Result<Option<TelemetryError>, TelemetryError> {
        match (self.finish(), &self.sink) {
            (Err(e), Sink::File(_)) => Err(e),
            (Err(e), _) => Ok(Some(e)),
            (Ok(()), _) => Ok(None),
        }
    }
}

/// The `host:port` of a Rerun gRPC URL (`rerun+http://127.0.0.1:9876/proxy`).
fn grpc_authority(url: &str) -> Option<&str> {
    let rest = url.split_once("://")?.1;
    let authority = rest.split('/').next()?;
    (!authority.is_empty()).then_some(authority)
}

/// Whether something listens at the viewer's address (checked before a session starts, so that
/// a viewer that is not running is a clear error, not a session logging into the void).
fn viewer_listening(url: &str) -> Result<(), ViewerError> {
    use std::net::ToSocketAddrs;
    let Some(authority) = grpc_authority(url) else {
        return Err(ViewerError::NotAUrl {
            url: crate::text::excerpt(url),
            why: None,
        });
    };
    let addrs: Vec<_> = authority
        .to_socket_addrs()
        .map_err(|source| ViewerError::Resolve {
            authority: authority.to_string(),
            source,
        })?
        .collect();
    for a in &addrs {
        if std::net::TcpStream::connect_timeout(a, std::time::Duration::from_secs(2)).is_ok() {
            return Ok(());
        }
    }
    Err(ViewerError::NotListening {
        authority: authority.to_string(),
    })
}

/// How long [`Telemetry::open`] waits for the viewer to take the gRPC connection.
pub const CONNECT_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// A gRPC sink to the viewer at `url`, once it is connected. The SDK's client retries a
/// connection for ever and queues what is logged meanwhile; a viewer that went away before it
/// connected would leave every later log and the final flush waiting on that queue. Waiting here
/// makes it a clear error before the session starts; once connected, a viewer that goes away
/// ends the connection and what is logged after is dropped at once.
fn connected_sink(url: &str) -> Result<rerun::sink::GrpcSink, ViewerError> {
    use rerun::sink::GrpcSinkConnectionState as State;
    let uri: rerun::external::re_uri::ProxyUri =
        url.parse()
            .map_err(|e: rerun::external::re_uri::Error| ViewerError::NotAUrl {
                url: crate::text::excerpt(url),
                why: Some(e.to_string()),
            })?;
    let sink = rerun::sink::GrpcSink::new(uri);
    let asked = std::time::Instant::now();
    loop {
        match sink.status() {
            State::Connected => return Ok(sink),
            State::Disconnected(r) => {
                return Err(ViewerError::Closed {
                    url: url.to_string(),
                    reason: format!("{r:?}"),
                });
            }
            State::Connecting { .. } if asked.elapsed() > CONNECT_TIMEOUT => {
                return Err(ViewerError::NoConnection {
                    url: url.to_string(),
                    secs: CONNECT_TIMEOUT.as_secs(),
                });
            }
            State::Connecting { .. } => std::thread::sleep(std::time::Duration::from_millis(10)),
        }
    }
}

/// A recording file's name for a trial.
pub fn trial_file(dir: &Path, filter: &str, latency_ms: f64, seed: u64) -> PathBuf {
    dir.join(format!("trial_{filter}_{latency_ms}ms_seed{seed}.rrd"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viewer_urls_give_their_address() {
        assert_eq!(grpc_authority(DEFAULT_VIEWER), Some("127.0.0.1:9876"));
        assert_eq!(
            grpc_authority("rerun+https://example.org:443/proxy"),
            Some("example.org:443")
        );
        assert_eq!(grpc_authority("127.0.0.1:9876"), None);
        assert!(viewer_listening("nonsense").is_err());
    }

    #[test]
    fn a_viewer_that_is_not_running_is_a_clear_error() {
        // A port nothing listens on: bind one, note it, close it.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .unwrap();
        let e = viewer_listening(&format!("rerun+http://127.0.0.1:{port}/proxy")).unwrap_err();
        assert!(matches!(e, ViewerError::NotListening { .. }), "{e}");
        assert!(
            e.to_string().contains("no Rerun viewer is listening"),
            "{e}"
        );
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("rerun+http://{}/proxy", l.local_addr().unwrap());
        assert!(viewer_listening(&url).is_ok());
    }
}
