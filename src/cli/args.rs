//! The command line's arguments (clap) and the mapping of their values onto the library's types.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

use teletwin::haptics::DeviceSpec;
use teletwin::session::ghost::Display;
use teletwin::session::operator::Recovery;
use teletwin::session::{FecMode, HorizonSource};
use teletwin::trace::TraceFormat;
use teletwin::trial::VideoMode;

/// Where the prediction horizon comes from.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum Horizon {
    /// The configured latency in frames (the thesis).
    Latency,
    /// The median glass-to-glass delay of the last second, measured from the echoed time stamps
    /// (the round trip plus the pipeline's own latency).
    Measured,
}

impl From<Frames> for VideoMode {
    fn from(f: Frames) -> Self {
        match f {
            Frames::State => VideoMode::State,
            Frames::Full => VideoMode::Full,
        }
    }
}

impl From<Horizon> for HorizonSource {
    fn from(h: Horizon) -> Self {
        match h {
            Horizon::Latency => HorizonSource::Configured,
            Horizon::Measured => HorizonSource::Measured,
        }
    }
}

/// A trace file's format.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum Format {
    /// Decide from the first line.
    Auto,
    /// `t,q1,q2,q3[,x,y,z][,buttons]`.
    Csv,
    /// MultiViewpoint360 head-orientation quaternions.
    Mvp360,
    /// kinesis reach-to-grasp markers, retargeted to the Omni.
    Kinesis,
}

impl From<Format> for TraceFormat {
    fn from(f: Format) -> Self {
        match f {
            Format::Auto => TraceFormat::Auto,
            Format::Csv => TraceFormat::Csv,
            Format::Mvp360 => TraceFormat::Mvp360,
            Format::Kinesis => TraceFormat::Kinesis,
        }
    }
}

/// What a trial's frames carry.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum Frames {
    /// The twin's state only (fast).
    State,
    /// Rendered, HEVC-encoded, carried, decoded and made into the VR view.
    Full,
}

/// What follows a video frame that never completed.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum, Debug)]
pub(crate) enum RecoveryArg {
    /// The encoder's intra refresh heals the picture; the display keeps going (concealed).
    Refresh,
    /// Ask for a keyframe; the display waits for it.
    Keyframe,
}

/// How the video gets through loss (both sites read the options that concern them).
#[derive(Args, Clone)]
pub(crate) struct RepairArgs {
    /// Forward error correction of the video: `auto` (Reed–Solomon repair sized to the loss the
    /// operator reports), `auto:RESIDUAL` (target share of frames lost after repair, default
    /// 0.01), `off`, or a fixed share of each frame's fragments (e.g. 0.25).
    #[arg(long, default_value = "auto")]
    pub(crate) fec: FecMode,
    /// Do not ask for missing fragments again (NACK), even when the round trip leaves time.
    #[arg(long)]
    pub(crate) no_nack: bool,
    /// What follows a lost frame: `refresh` (the encoder runs intra refresh every
    /// --refresh-frames frames instead of keyframes; the display keeps going) or `keyframe`
    /// (periodic keyframes every --keyint frames; after a loss the display waits for one).
    #[arg(long, value_enum, default_value_t = RecoveryArg::Refresh)]
    pub(crate) recovery: RecoveryArg,
    /// The intra-refresh period, frames (with --recovery refresh).
    #[arg(long, default_value_t = 12)]
    pub(crate) refresh_frames: u32,
}

impl RecoveryArg {
    /// The operator's recovery with an intra-refresh period of `refresh_frames`: healed after
    /// two periods.
    pub(crate) fn recovery(self, refresh_frames: u32) -> Recovery {
        match self {
            RecoveryArg::Keyframe => Recovery::Keyframe,
            RecoveryArg::Refresh => Recovery::Refresh {
                heal_frames: 2 * refresh_frames.max(1),
            },
        }
    }

    /// The codec's keyframe interval and intra refresh: periodic keyframes every `keyint`, or
    /// intra refresh every `refresh_frames`.
    pub(crate) fn keyint_and_refresh(self, keyint: u32, refresh_frames: u32) -> (u32, bool) {
        match self {
            RecoveryArg::Keyframe => (keyint, false),
            RecoveryArg::Refresh => (refresh_frames.max(1), true),
        }
    }
}

impl RepairArgs {
    /// The operator's recovery.
    pub(crate) fn recovery(&self) -> Recovery {
        self.recovery.recovery(self.refresh_frames)
    }

    /// The codec's keyframe interval and intra refresh, given the periodic interval `keyint`.
    pub(crate) fn keyint_and_refresh(&self, keyint: u32) -> (u32, bool) {
        self.recovery
            .keyint_and_refresh(keyint, self.refresh_frames)
    }
}

/// What the operator's display shows.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum DisplayArg {
    /// The delayed video alone (the thesis).
    Video,
    /// The video with the operator-side twin (the ghost) over it: a predictive display.
    Ghost,
    /// The ghost, adopting what the remote estimates of its departure from the model
    /// (model-mediated correction; the remote is asked for its estimates).
    GhostModel,
}

impl From<DisplayArg> for Display {
    fn from(d: DisplayArg) -> Self {
        match d {
            DisplayArg::Video => Display::Video,
            DisplayArg::Ghost => Display::Ghost,
            DisplayArg::GhostModel => Display::GhostModel,
        }
    }
}

/// What `teletwin bench` measures.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum BenchWhat {
    /// Each stage of the video path per frame.
    Video,
    /// The VR stage and the MJPEG server.
    Vr,
    /// Trials against real time.
    Trials,
    /// The video through a lossy link: frames shown, repaired, concealed and lost, their PSNR,
    /// glass-to-glass latency and the repair's bit rate.
    Loss,
    /// The physics twin: one simulated second at rest, with the arm moving, and carrying the
    /// cube, under the former and the scene's solver settings, and the carried cube's creep
    /// (build with `--features physics-profile` for rapier's stage timers).
    Physics,
    /// The ROS 2 link: command → joint state round trips through teletwin's twin as a ROS 2
    /// robot, over DDS on this machine (`--frames` commands).
    Ros2,
    /// The head in the loop: recorded head motion (`--trace`) replayed through prediction, a
    /// camera mount of limited speed and late reprojection, per latency; the head-to-photon
    /// error and the view's uncovered share for none, prediction, reprojection and both.
    Head,
    /// The people's devices, each input to the device's 1 kHz read: the page's over its
    /// WebSocket on loopback, a 3D mouse's events through a pipe, a gamepad's from gilrs's
    /// hand-off (`--frames` grip toggles each).
    Input,
}

#[derive(Parser)]
#[command(
    name = "teletwin",
    version,
    about = "A physics-simulated digital twin of a haptic teleoperation system that hides network latency by predicting the operator's motion"
)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub(crate) command: Command,
}

#[derive(Subcommand)]
pub(crate) enum Command {
    /// Evaluate motion predictors on recorded traces (thesis Tables 3 and 4).
    Predict(PredictArgs),
    /// Learn a data-driven predictor's model from recorded traces (`--filter ar`).
    Train(TrainArgs),
    /// Run the physics twin headless on a scripted joint trajectory and report what happened.
    Sim(SimArgs),
    /// Run a haptic device's servo loop on its own: achieved rate, latest state, faults.
    Haptics(HapticsArgs),
    /// Automated pick-and-place trials with the scripted operator (thesis Tables 2–4).
    Trials(TrialsArgs),
    /// The remote site: twin, renderer, HEVC encoder; streams to an operator over UDP.
    Remote(RemoteArgs),
    /// The operator site: device, predictor, HEVC decoder, display; connects to a remote site.
    Operator(OperatorArgs),
    /// A live session: the operator's device, the predictor and both sites in one process, in
    /// real time over an emulated network, optionally with the VR page, a recording of the device
    /// and Rerun; Ctrl-C stops it cleanly.
    #[command(alias = "stream")]
    Run(RunArgs),
    /// Measure a part of teletwin (`video`: each stage of the video path per frame; `vr`: the
    /// VR stage and the MJPEG server; `trials`: trials against real time).
    Bench(BenchArgs),
    /// Serve a video or image as the Cardboard view (stereo, lens correction, MJPEG over HTTP).
    Vr(VrArgs),
    /// Your own robot: `check URDF` says what the twin makes of it, every finding at once.
    Robot(RobotArgs),
    /// User studies: `run` takes participants through a protocol's conditions in a balanced
    /// order, blinded, every trial on disk as it ends; `report` gives the tables and tests.
    Study(StudyArgs),
}

#[derive(Args)]
pub(crate) struct StudyArgs {
    #[command(subcommand)]
    pub(crate) action: StudyAction,
}

#[derive(clap::Subcommand)]
pub(crate) enum StudyAction {
    /// Run participants through a protocol (`studies/*.toml`): the conditions in the order of a
    /// balanced Latin square row, each condition a block (practice first), every finished trial
    /// appended to the participant's records and flushed to disk; Ctrl-C or a crash loses at
    /// most the trial in progress, and `--resume` goes on from the next.
    Run(StudyRunArgs),
    /// Tables per participant and pooled with 95 % intervals, paired t and Wilcoxon tests, order
    /// effects, CSV and JSON for R or pandas, and a plot, from study or participant folders.
    Report(StudyReportArgs),
}

#[derive(Args)]
pub(crate) struct StudyRunArgs {
    /// The protocol file.
    pub(crate) protocol: PathBuf,
    /// Who operates: a person's id (letters, digits, `-`, `_`; they operate through the VR page
    /// at `--vr`), or `virtual:MODEL:SEED`, MODEL a scripted operator (`human` or `calibrated`,
    /// `shaped`, `curved`, `legacy`) or operator parameters (a `.toml` from `teletwin operator
    /// fit --out`). Repeat it to run several virtual participants side by side (their order
    /// rows are given in the order named); a person runs alone.
    #[arg(long = "participant", required = true)]
    pub(crate) participants: Vec<String>,
    /// The study folder: one subfolder per participant.
    #[arg(long, default_value = "study")]
    pub(crate) out: PathBuf,
    /// Go on with participants who have started (without it they are refused).
    #[arg(long)]
    pub(crate) resume: bool,
    /// The (first) participant's row of the balanced Latin square (default: the number of
    /// participants the study folder holds already).
    #[arg(long)]
    pub(crate) slot: Option<usize>,
    /// Stop each participant after this many trials in this run (a session in parts: `--resume`
    /// goes on).
    #[arg(long)]
    pub(crate) max_trials: Option<usize>,
    /// Print each trial's condition for the experimenter (the participant's view never shows
    /// it).
    #[arg(long)]
    pub(crate) unblind: bool,
    /// For a person: serve the page they see and operate through on this address (its keys,
    /// drags or the phone's tilt; the trial, the breaks and the end shown on it).
    #[arg(long, value_name = "ADDR")]
    pub(crate) vr: Option<String>,
    /// For a person: the device they operate with, `browser` (the page), `omni` (OpenHaptics,
    /// libHD from --libhd or TELETWIN_LIBHD), `gamepad[:cartesian][:NAME]` (the first connected,
    /// or the first whose name contains NAME; its sticks driving joint rates, or with
    /// `cartesian` the stylus's velocity), `spacemouse[:PATH]` (a 3Dconnexion 3D mouse, found or at
    /// this evdev node) or `replay:FILE` (a recorded trace).
    #[arg(long, default_value = "browser")]
    pub(crate) operator: DeviceSpec,
    /// OpenHaptics' libHD.so for `--operator omni` (default: $TELETWIN_LIBHD).
    #[arg(long)]
    pub(crate) libhd: Option<PathBuf>,
    /// Who may open the page.
    #[command(flatten)]
    pub(crate) access: AccessArgs,
}

#[derive(Args)]
pub(crate) struct StudyReportArgs {
    /// Study folders (every participant in them) or participant folders.
    #[arg(required = true)]
    pub(crate) dirs: Vec<PathBuf>,
    /// Write report.md, report.json, trials.csv, conditions.csv, comparisons.csv and
    /// completion.png here (default: `report` in the first folder).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
}

#[derive(Args)]
pub(crate) struct RobotArgs {
    #[command(subcommand)]
    pub(crate) action: RobotAction,
}

#[derive(clap::Subcommand)]
pub(crate) enum RobotAction {
    /// Load a URDF as a scene would (strictly, then with each inertia repair) and say what the
    /// twin makes of it: the joint tree, limits a servo cannot work with, meshes and where they
    /// were found, the gripper detected, the arm chain it would servo, and every joint that
    /// would hang free, each with its line and what to change; then the scene's `[arm]` lines
    /// for it. Exits non-zero when the twin cannot use the file.
    Check(RobotCheckArgs),
    /// Write a working pick-and-place scene for an unseen arm: the servoed chain, a home pose
    /// solved by IK (the hand above the table pointing down, inside every limit, as far from
    /// them as the task allows), every finger joint driven with the gripper, servo gains from
    /// the links' inertias, the cube, target and table laid out in the arm's reach; then run a
    /// trial at 0 ms on it to show that it places the cube (`--no-trial` skips it).
    Init(RobotInitArgs),
}

#[derive(Args)]
pub(crate) struct RobotInitArgs {
    /// The URDF.
    pub(crate) urdf: std::path::PathBuf,
    /// The scene file to write [default: the URDF's name with `_pick_place.toml`, here].
    #[arg(long)]
    pub(crate) out: Option<std::path::PathBuf>,
    /// The link whose chain from the root is servoed [default: the one the gripper's fingers
    /// hang from]; the gripper must be fixed to it.
    #[arg(long)]
    pub(crate) ee: Option<String>,
    /// The gripper's finger joints, the driving one first, comma-separated [default: as
    /// `robot check` detects them]; the others are driven with it.
    #[arg(long, value_delimiter = ',')]
    pub(crate) gripper: Vec<String>,
    /// A folder that is a package or holds packages, for `package://` meshes (repeatable).
    #[arg(long = "package-path")]
    pub(crate) package_paths: Vec<std::path::PathBuf>,
    /// Overwrite the scene file if it exists.
    #[arg(long)]
    pub(crate) force: bool,
    /// Do not run the check trial.
    #[arg(long)]
    pub(crate) no_trial: bool,
}

#[derive(Args)]
pub(crate) struct RobotCheckArgs {
    /// The URDF.
    pub(crate) urdf: std::path::PathBuf,
    /// A folder that is a package or holds packages, for `package://` meshes (repeatable; the
    /// environment's ROS_PACKAGE_PATH and AMENT_PREFIX_PATH are searched too).
    #[arg(long = "package-path")]
    pub(crate) package_paths: Vec<std::path::PathBuf>,
}

#[derive(Args)]
pub(crate) struct VrArgs {
    /// A video file, `camera:N`, or a PNG or JPEG still (default: the default scene's
    /// background).
    #[arg(long, default_value = "backgrounds/lab.png")]
    pub(crate) input: String,
    /// Address to serve on; 127.0.0.1 (this machine only) unless another is asked for, e.g.
    /// 0.0.0.0:8080 to reach it from a phone on the same network.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub(crate) serve: String,
    /// Frames per second to publish.
    #[arg(long, default_value_t = 24.0)]
    pub(crate) fps: f64,
    /// JPEG quality, 1–100.
    #[arg(long, default_value_t = 80)]
    pub(crate) quality: u8,
    /// Eye shift as a cut of the width (thesis: 0.0625); ignored with --ipd-mm.
    #[arg(long, default_value_t = 1.0 / 16.0)]
    pub(crate) cut: f64,
    /// Compute the shift from the interpupillary distance, mm (with --screen-width-mm).
    #[arg(long)]
    pub(crate) ipd_mm: Option<f64>,
    /// The phone screen's width, mm.
    #[arg(long, default_value_t = 120.0)]
    pub(crate) screen_width_mm: f64,
    /// Lens coefficients k1,k2 (default: Cardboard v1, 0.441,0.156).
    #[arg(long, default_value = "0.441,0.156")]
    pub(crate) k: String,
    /// Seconds to serve (default: until stopped).
    #[arg(long)]
    pub(crate) duration: Option<f64>,
    #[command(flatten)]
    pub(crate) access: AccessArgs,
}

/// Who may open the VR page.
#[derive(Args, Clone)]
pub(crate) struct AccessArgs {
    /// The page's access token (default on an address other than loopback: a random one,
    /// printed in the URL to open).
    #[arg(long, conflicts_with = "no_token")]
    pub(crate) token: Option<String>,
    /// Serve the page to anyone who reaches the address, without a token.
    #[arg(long)]
    pub(crate) no_token: bool,
}

#[derive(Args)]
pub(crate) struct BenchArgs {
    /// What to measure.
    #[arg(value_enum)]
    pub(crate) what: BenchWhat,
    /// Frames to measure.
    #[arg(long, default_value_t = 240)]
    pub(crate) frames: usize,
    /// `physics`: times each case is measured (the best is kept).
    #[arg(long, default_value_t = 10)]
    pub(crate) repeats: usize,
    /// `physics`: the scripted joint trajectory (grasped by 4.3 s, carrying 6.2–7.2 s).
    #[arg(long, default_value = "scenes/pick_place_script.csv")]
    pub(crate) script: PathBuf,
    #[command(flatten)]
    pub(crate) head: HeadBenchArgs,
    #[command(flatten)]
    pub(crate) video: VideoArgs,
}

#[derive(Args)]
pub(crate) struct HeadBenchArgs {
    /// `head`: a recorded head-orientation trace (repeatable; the shared MultiViewpoint360
    /// format among the trace formats, detected).
    #[arg(long)]
    pub(crate) trace: Vec<PathBuf>,
    /// `head`: round trips, milliseconds, comma-separated.
    #[arg(long, default_value = "200,400,800")]
    pub(crate) latency_ms: String,
    /// `head`: the predictor of the prediction techniques.
    #[arg(long, default_value = "adaptive")]
    pub(crate) filter: String,
    /// `head`: the display's rate, frames per second.
    #[arg(long, default_value_t = 60.0)]
    pub(crate) display_fps: f64,
    /// `head`: the camera mount's largest angular speed, degrees per second.
    #[arg(long, default_value_t = 360.0)]
    pub(crate) mount_speed_deg_s: f64,
    /// `head`: the rendered field's margin beyond the view on every side, degrees.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) margin_deg: f64,
    /// `head`: the view's field (square), degrees.
    #[arg(long, default_value_t = 90.0)]
    pub(crate) fov_deg: f64,
    /// `head`: what the predictor predicts: the rotation vector from an anchor that follows the
    /// head (the live loop's), or heading, pitch and roll as three angles.
    #[arg(long, value_enum, default_value_t = HeadCoordinates::RotationVector)]
    pub(crate) coordinates: HeadCoordinates,
    /// `head`: also write the rows as JSON (`head.json`) into this folder.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum HeadCoordinates {
    RotationVector,
    Angles,
}

#[derive(Args, Clone)]
pub(crate) struct VideoArgs {
    /// The scene file.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    pub(crate) scene: PathBuf,
    /// Video bit rate, kbit/s.
    #[arg(long, default_value_t = 2000)]
    pub(crate) bitrate_kbps: u32,
    /// Threads each frame's HEVC encode is spread over (x265's wavefront parallelism; frames
    /// themselves are encoded one after another, never held back for parallelism).
    #[arg(long, default_value_t = 2)]
    pub(crate) encoder_threads: u32,
    /// Frames between keyframes (with --recovery keyframe).
    #[arg(long, default_value_t = 48)]
    pub(crate) keyint: u32,
    #[command(flatten)]
    pub(crate) repair: RepairArgs,
    /// Send the twin's state only, no pixels.
    #[arg(long)]
    pub(crate) state_only: bool,
    /// How the remote twin differs from the operator's model: `none`, `mild`, `realistic`,
    /// `severe`, a FILE.toml with a `[reality]` table of one's own bounds, or `scene` (the
    /// scene file's own `[reality]` table); drawn with --reality-seed, the remote side only.
    #[arg(long, default_value = "none")]
    pub(crate) reality: String,
    /// Live sessions: draw and encode each frame on the physics tick, as the trials do, instead
    /// of on the video's own thread (for comparison: the physics then waits for each frame).
    #[arg(long)]
    pub(crate) video_on_tick: bool,
    /// Live sessions: send frames on the remote's fixed 24 fps ticks, as the trials do, instead
    /// of each right after the control it answers (for comparison: a control then waits for the
    /// remote's next tick, up to a frame interval, depending on how the two sites' ticks fall).
    #[arg(long)]
    pub(crate) frames_on_tick: bool,
    /// Put the camera on a pan-tilt mount that turns where the operator's head looks (the
    /// scene's `[camera.mount]`, or where it has none the default: pan ±90°, tilt ±45°, 360°/s,
    /// frames rendered 10° wider than the view on every side). The operator's `--head` implies
    /// it; a remote in its own process needs it to turn its camera.
    #[arg(long)]
    pub(crate) camera_mount: bool,
    /// Live sessions: make the Cardboard view in the operator loop's tick that displays the
    /// frame, as the trials do, instead of on a thread of its own (for comparison: the loop then
    /// waits for the stereo, lens correction and JPEG of every frame).
    #[arg(long)]
    pub(crate) vr_on_tick: bool,
    /// The seed the --reality perturbation is drawn with.
    #[arg(long, default_value_t = 1)]
    pub(crate) reality_seed: u64,
    /// The remote estimates, at each rest, how the robot and the object differ from the model
    /// and sends it, for an operator whose display is `ghost-model` to adopt (`teletwin run
    /// --display ghost-model` asks for it itself).
    #[arg(long)]
    pub(crate) model_updates: bool,
    /// Seconds to run.
    #[arg(long, default_value_t = 10.0)]
    pub(crate) duration: f64,
}

#[derive(Args)]
pub(crate) struct RemoteArgs {
    /// Address to listen on (UDP).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub(crate) listen: String,
    /// The session key file (64 hex digits; created if missing). Give the operator the same.
    #[arg(long, default_value = "teletwin.key")]
    pub(crate) key_file: PathBuf,
    /// Also write the encoded stream, exactly as sent, to this Annex-B file (.hevc).
    #[arg(long)]
    pub(crate) save_video: Option<PathBuf>,
    /// Be a ROS 2 robot instead of a datagram site: publish `/joint_states` and
    /// `/robot_description`, take position commands on `/forward_position_controller/commands`
    /// (`std_msgs/msg/Float64MultiArray`), on the domain `ROS_DOMAIN_ID` names (default 0).
    #[arg(long, conflicts_with = "robot")]
    pub(crate) ros2: bool,
    /// The arm the site drives: `twin` (its own) or `ros2` (an arm on the ROS 2 graph, through
    /// its controllers' topics; the link to the operator unchanged).
    #[arg(long, value_enum, default_value_t = RobotArg::Twin)]
    pub(crate) robot: RobotArg,
    #[command(flatten)]
    pub(crate) ros2_topics: Ros2Args,
    #[command(flatten)]
    pub(crate) video: VideoArgs,
}

/// Which arm the remote site drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub(crate) enum RobotArg {
    /// Its own twin.
    Twin,
    /// An arm on the ROS 2 graph.
    Ros2,
}

/// The ROS 2 names of a robot's topics: each flag overrides the scene's `[ros2]` table, which
/// overrides ROS 2's usual name (shown). The domain is `ROS_DOMAIN_ID`'s; discovery stays on
/// this machine unless `ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`.
#[derive(Args, Clone, Debug)]
pub(crate) struct Ros2Args {
    /// The DDS domain (0-232) [default: the scene's, else ROS_DOMAIN_ID's, else 0].
    #[arg(long)]
    pub(crate) ros2_domain: Option<u16>,
    /// The namespace of the robot's topics [default: /].
    #[arg(long)]
    pub(crate) ros2_namespace: Option<String>,
    /// The arm's forward position controller: commands on `<controller>/commands`, one value a
    /// servoed joint in the scene's order [default: forward_position_controller].
    #[arg(long)]
    pub(crate) ros2_controller: Option<String>,
    /// The gripper's position controller: one value on `<controller>/commands` [default:
    /// gripper_controller].
    #[arg(long)]
    pub(crate) ros2_gripper_controller: Option<String>,
    /// The joint state topic [default: joint_states].
    #[arg(long)]
    pub(crate) ros2_joint_states: Option<String>,
    /// The camera: raw frames on this topic, JPEG on `<topic>/compressed`, the calibration on
    /// `camera_info` beside it [default: camera/image_raw].
    #[arg(long)]
    pub(crate) ros2_camera: Option<String>,
    /// The contact signal (`std_msgs/msg/Bool`) [default: contact].
    #[arg(long)]
    pub(crate) ros2_contact: Option<String>,
    /// The object's pose (`geometry_msgs/msg/PoseStamped`) [default: object_pose].
    #[arg(long)]
    pub(crate) ros2_object_pose: Option<String>,
}

impl Ros2Args {
    /// The graph: the domain of --ros2-domain, else the scene's, else `ROS_DOMAIN_ID`'s (and the
    /// discovery range `ROS_AUTOMATIC_DISCOVERY_RANGE` names).
    pub(crate) fn graph(
        &self,
        scene: &teletwin::sim::scene::Ros2Names,
    ) -> anyhow::Result<teletwin::ros2::Graph> {
        let env = teletwin::ros2::Graph::from_env()?;
        let domain = self.ros2_domain.or(scene.domain).unwrap_or(env.domain);
        if domain > 232 {
            anyhow::bail!("the ROS 2 domain {domain} is not a domain id (0-232)");
        }
        Ok(teletwin::ros2::Graph { domain, ..env })
    }

    /// The topics: these flags over the scene's `[ros2]` names over ROS 2's usual ones.
    pub(crate) fn topics(&self, scene: &teletwin::sim::scene::Ros2Names) -> teletwin::ros2::Topics {
        let pick = |flag: &Option<String>, table: &Option<String>, usual: &str| {
            flag.clone()
                .or_else(|| table.clone())
                .unwrap_or_else(|| usual.to_string())
        };
        let commands = |c: String| format!("{}/commands", c.trim_end_matches('/'));
        let camera = pick(&self.ros2_camera, &scene.camera, "camera/image_raw");
        let camera = camera.trim_end_matches('/').to_string();
        let dir = camera.rsplit_once('/').map(|(d, _)| d.to_string());
        teletwin::ros2::Topics {
            namespace: pick(&self.ros2_namespace, &scene.namespace, "/"),
            joint_states: pick(&self.ros2_joint_states, &scene.joint_states, "joint_states"),
            commands: commands(pick(
                &self.ros2_controller,
                &scene.controller,
                "forward_position_controller",
            )),
            gripper_commands: commands(pick(
                &self.ros2_gripper_controller,
                &scene.gripper_controller,
                "gripper_controller",
            )),
            camera: format!("{camera}/compressed"),
            camera_info: match dir {
                Some(d) => format!("{d}/camera_info"),
                None => "camera_info".into(),
            },
            camera_raw: camera,
            contact: pick(&self.ros2_contact, &scene.contact, "contact"),
            object_pose: pick(&self.ros2_object_pose, &scene.object_pose, "object_pose"),
            ..Default::default()
        }
    }
}

#[derive(Args, Clone)]
pub(crate) struct OperatorSide {
    /// `scripted` (the scripted operator doing the task), `omni` (OpenHaptics), `browser` (the VR
    /// page's keys, drags and tilt; needs `--vr`), `gamepad[:cartesian][:NAME]` (joint rates, or
    /// the stylus's velocity), `spacemouse[:PATH]` (a 3D mouse's evdev node) or `replay:FILE`.
    #[arg(long, default_value = "scripted")]
    pub(crate) operator: DeviceSpec,
    /// Path of OpenHaptics' libHD.so for `--operator omni` (default: $TELETWIN_LIBHD).
    #[arg(long)]
    pub(crate) libhd: Option<PathBuf>,
    /// Predictor (`hold` = none).
    #[arg(long, default_value = "hold")]
    pub(crate) filter: String,
    /// Seconds without a datagram from the remote before the operator says it is silent and
    /// starts a new session (a session that ends with the remote silent fails).
    #[arg(long, default_value_t = teletwin::session::operator::LIVENESS_S)]
    pub(crate) liveness_s: f64,
    /// The latency the predictor hides, milliseconds (its horizon in frames, as in the thesis).
    #[arg(long, default_value_t = 0.0)]
    pub(crate) latency_ms: f64,
    /// Where the prediction horizon comes from.
    #[arg(long, value_enum, default_value_t = Horizon::Latency)]
    pub(crate) horizon: Horizon,
    /// The scripted operator's seed.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// The scripted operator model.
    #[command(flatten)]
    pub(crate) model: OperatorModelArgs,
    /// Also serve the Cardboard view of the displayed frames here (e.g. 127.0.0.1:8080).
    #[arg(long)]
    pub(crate) vr: Option<String>,
    /// What the display shows: `video` (the thesis), `ghost` (the operator-side twin drawn
    /// over the video: a predictive display) or `ghost-model` (the ghost adopting what the
    /// remote estimates of its departure from the model; the remote must send its estimates:
    /// `teletwin remote --model-updates`, or `teletwin run`, which asks for them itself).
    #[arg(long, value_enum, default_value_t = DisplayArg::Video)]
    pub(crate) display: DisplayArg,
    /// A head-tracked view: `page` (the Cardboard page's phone, or a mouse drag on a desktop;
    /// open the page with `?head`; needs `--vr`) or `replay:FILE` (a recorded head trace: the
    /// MultiViewpoint360 format, or the project's CSV of heading, pitch and roll). The remote's
    /// camera turns where the head is predicted to look a round trip ahead, and the page turns
    /// each frame to the head's newest reading just before showing it.
    #[arg(long)]
    pub(crate) head: Option<String>,
    /// The head's predictor (`hold`: none).
    #[arg(long, default_value = "adaptive")]
    pub(crate) head_filter: String,
    #[command(flatten)]
    pub(crate) access: AccessArgs,
}

#[derive(Args)]
pub(crate) struct OperatorArgs {
    /// The remote site's address (UDP).
    #[arg(long, default_value = "127.0.0.1:7878")]
    pub(crate) connect: String,
    /// The session key file the remote site made.
    #[arg(long, default_value = "teletwin.key")]
    pub(crate) key_file: PathBuf,
    /// Write the last displayed frame here (PNG).
    #[arg(long)]
    pub(crate) save_frame: Option<PathBuf>,
    /// Drive an arm on the ROS 2 graph instead of a remote site at --connect: the remote site
    /// runs in this process beside the station, the emulated link (`--latency-ms`) between
    /// them, and speaks ROS 2 to the robot (as `teletwin run --robot ros2`).
    #[arg(long)]
    pub(crate) ros2: bool,
    #[command(flatten)]
    pub(crate) ros2_topics: Ros2Args,
    #[command(flatten)]
    pub(crate) side: OperatorSide,
    #[command(flatten)]
    pub(crate) video: VideoArgs,
    #[command(subcommand)]
    pub(crate) action: Option<OperatorAction>,
}

#[derive(Subcommand)]
pub(crate) enum OperatorAction {
    /// Measure recorded human motion (reach-to-grasp, retargeted to the Omni): movement times
    /// against difficulty (Fitts' law), velocity profiles, blending, dwell; and the scripted
    /// operator's parameters that follow from them.
    Fit(FitArgs),
    /// Check the scripted operator as a measuring instrument: its motion's predictability,
    /// speed and slowdown under delay beside real human motion and the published figures.
    Check(CheckArgs),
}

#[derive(Args)]
pub(crate) struct CheckArgs {
    /// The scene whose task the operator does.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    pub(crate) scene: PathBuf,
    /// The first seed.
    #[arg(long, default_value_t = 101)]
    pub(crate) seed: u64,
    /// Seeds (consecutive from --seed).
    #[arg(long, default_value_t = 10)]
    pub(crate) seeds: usize,
    /// The scripted operator model.
    #[command(flatten)]
    pub(crate) model: OperatorModelArgs,
    /// Real recordings to score beside the operator (repeatable; default: the shared
    /// reach-to-grasp and head-motion recordings where they are).
    #[arg(long)]
    pub(crate) human: Vec<PathBuf>,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
}

/// Which scripted operator, and parameters over it.
#[derive(Args, Clone)]
pub(crate) struct OperatorModelArgs {
    /// The scripted operator model.
    #[arg(long, value_enum, default_value_t = OperatorModel::Human)]
    pub(crate) operator_model: OperatorModel,
    /// Operator parameters (TOML, e.g. from `teletwin operator fit --out`) over the model's.
    #[arg(long, value_name = "FILE")]
    pub(crate) operator_params: Option<PathBuf>,
}

impl OperatorModelArgs {
    /// The operator's parameters with `seed`.
    pub(crate) fn config(
        &self,
        seed: u64,
    ) -> anyhow::Result<teletwin::human::operator::OperatorConfig> {
        use anyhow::Context;
        let base = self.operator_model.config(seed);
        let Some(path) = &self.operator_params else {
            return Ok(base);
        };
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("--operator-params {}", path.display()))?;
        let c = base
            .with_params(&text)
            .with_context(|| format!("--operator-params {}", path.display()))?;
        Ok(teletwin::human::operator::OperatorConfig { seed, ..c })
    }
}

/// Which scripted operator.
#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum OperatorModel {
    /// Calibrated on human motion (Fitts' law, blended via points, the dwell at the object).
    Human,
    /// Calibrated, with the person's velocity profiles and Fitts' law timing whole strokes.
    Shaped,
    /// Shaped, each stroke through via points one sub-movement along a curve.
    Curved,
    /// The first model: a constant 3 rad/s, stopping at every via point.
    Legacy,
}

impl OperatorModel {
    /// The model's parameters with `seed`.
    pub(crate) fn config(self, seed: u64) -> teletwin::human::operator::OperatorConfig {
        use teletwin::human::operator::OperatorConfig;
        let base = match self {
            OperatorModel::Human => OperatorConfig::default(),
            OperatorModel::Shaped => OperatorConfig::shaped(),
            OperatorModel::Curved => OperatorConfig::curved(),
            OperatorModel::Legacy => OperatorConfig::legacy(),
        };
        OperatorConfig { seed, ..base }
    }
}

#[derive(Args)]
pub(crate) struct FitArgs {
    /// The recording (kinesis reach-to-grasp, or any trace of Omni joint angles).
    #[arg(
        long,
        default_value = "../shared/data/kinesis_rtg/rtgData_trials00-34.txt"
    )]
    pub(crate) trace: PathBuf,
    /// Write the fitted operator parameters here (TOML).
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
}

#[derive(Args)]
pub(crate) struct RunArgs {
    /// One-way jitter (normal, standard deviation), milliseconds.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) jitter_ms: f64,
    /// Random loss probability, each direction.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) loss: f64,
    /// Mean length of a loss burst, datagrams (with --loss: a Gilbert–Elliott chain with that
    /// mean burst and `--loss` as its long-run loss; 1: independent losses).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) burst: f64,
    /// Bandwidth cap per direction, kbit/s (0: none).
    #[arg(long, default_value_t = 0.0)]
    pub(crate) rate_kbps: f64,
    /// Also write the encoded stream to this Annex-B file (.hevc).
    #[arg(long)]
    pub(crate) save_video: Option<PathBuf>,
    /// Write the last displayed frame here (PNG; with `--display ghost`, with the ghost on it).
    #[arg(long)]
    pub(crate) save_frame: Option<PathBuf>,
    /// Record the operator's device to this CSV trace (replay it with `--operator replay:FILE`).
    #[arg(long)]
    pub(crate) record: Option<PathBuf>,
    /// Stream the session to a running Rerun viewer (`rerun` in another terminal), at its
    /// default address or at URL (e.g. rerun+http://127.0.0.1:9876/proxy).
    #[arg(long, value_name = "URL", num_args = 0..=1, conflicts_with = "rrd")]
    pub(crate) rerun: Option<Option<String>>,
    /// Save the session's Rerun recording to this .rrd file (open it with `rerun FILE`).
    #[arg(long, value_name = "FILE")]
    pub(crate) rrd: Option<PathBuf>,
    /// Rerun: samples of the twin and the hand per second.
    #[arg(long, default_value_t = 100.0)]
    pub(crate) rerun_rate_hz: f64,
    /// The arm the remote site drives: `twin` (its own) or `ros2` (an arm on the ROS 2 graph).
    #[arg(long, value_enum, default_value_t = RobotArg::Twin)]
    pub(crate) robot: RobotArg,
    #[command(flatten)]
    pub(crate) ros2_topics: Ros2Args,
    #[command(flatten)]
    pub(crate) side: OperatorSide,
    #[command(flatten)]
    pub(crate) video: VideoArgs,
}

#[derive(Args)]
pub(crate) struct TrialsArgs {
    /// The scene file.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    pub(crate) scene: PathBuf,
    /// Latencies, milliseconds, comma-separated.
    #[arg(long, default_value = "0,200,400,800", value_delimiter = ',')]
    pub(crate) latency_ms: Vec<f64>,
    /// Predictors, comma-separated (`hold` = no prediction).
    #[arg(long, default_value = "hold,sg-lkf,sg-ukf")]
    pub(crate) filter: String,
    /// Trials per predictor × latency (thesis: 10).
    #[arg(long, default_value_t = 10)]
    pub(crate) repeats: usize,
    /// Displays, comma-separated: `video` (the thesis), `ghost` (the predictive display: the
    /// operator-side twin over the video, trusted by the scripted operator) and `ghost-model`
    /// (the ghost adopting the remote's estimates of its departure from the model).
    #[arg(long, value_enum, default_value = "video", value_delimiter = ',')]
    pub(crate) display: Vec<DisplayArg>,
    /// How the remote differs from the operator's model, comma-separated presets: `none` (the
    /// thesis: the remote is the model), `mild`, `realistic`, `severe` (the object's mass,
    /// friction and start pose, the joints' calibration and the servos' gains, drawn per seed
    /// and applied to the remote twin only), a FILE.toml with a `[reality]` table of one's own
    /// bounds (named by its stem), or `scene` (the scene file's own `[reality]` table); the
    /// tables get a block per preset.
    #[arg(long, default_value = "none", value_delimiter = ',')]
    pub(crate) reality: Vec<String>,
    /// Push the remote twin's object at a sim time: `T:IX,IY,IZ` (seconds; impulse in N·s, world
    /// frame), a disturbance the operator-side twin cannot foresee.
    #[arg(long, value_name = "T:IX,IY,IZ")]
    pub(crate) push: Option<String>,
    /// One-way jitter (normal, standard deviation), milliseconds, each direction.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) jitter_ms: f64,
    /// Datagram loss probability, each direction.
    #[arg(long, default_value_t = 0.0)]
    pub(crate) loss: f64,
    /// Mean length of a loss burst, datagrams (with --loss: a Gilbert–Elliott chain with that
    /// mean burst and `--loss` as its long-run loss; 1: independent losses).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) burst: f64,
    /// Forward error correction of the video in full mode (as `run --fec`).
    #[arg(long, default_value = "auto")]
    pub(crate) fec: FecMode,
    /// Do not ask for missing fragments again.
    #[arg(long)]
    pub(crate) no_nack: bool,
    /// What follows a lost frame in full mode: `keyframe` (the thesis's stream, periodic
    /// keyframes) or `refresh` (intra refresh every 12 frames; the display keeps going).
    #[arg(long, value_enum, default_value_t = RecoveryArg::Keyframe)]
    pub(crate) recovery: RecoveryArg,
    /// Seed of the first repeat.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Worker threads (default: the number of cores).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Predictor configuration (TOML).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Write summary.json, summary.md, trials.csv, trials.json, the plot and the angle traces
    /// here.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// What the displayed frames carry: `state` (fast) or `full` (render, HEVC, decode, VR).
    #[arg(long, value_enum, default_value_t = Frames::State)]
    pub(crate) video: Frames,
    /// Run only shard I of N (e.g. 0/8) of the sweep; `teletwin trials merge` joins them.
    #[arg(long, conflicts_with = "slurm")]
    pub(crate) shard: Option<String>,
    /// Submit the sweep to Slurm as N shards (one job array) and a merge job that runs when all
    /// succeeded, writing under --out; prints the job ids (`teletwin trials status OUT`,
    /// `teletwin trials resume OUT` afterwards).
    #[arg(long, value_name = "N", requires = "out")]
    pub(crate) slurm: Option<usize>,
    /// With --slurm: sbatch's --partition.
    #[arg(long, requires = "slurm")]
    pub(crate) partition: Option<String>,
    /// With --slurm: sbatch's --account.
    #[arg(long, requires = "slurm")]
    pub(crate) account: Option<String>,
    /// With --slurm: sbatch's --time for each shard and the merge (e.g. 00:30:00).
    #[arg(long, requires = "slurm")]
    pub(crate) time: Option<String>,
    /// With --slurm: CPUs per shard (its trials run on as many threads).
    #[arg(long, requires = "slurm")]
    pub(crate) cpus_per_task: Option<usize>,
    /// Where the prediction horizon comes from.
    #[arg(long, value_enum, default_value_t = Horizon::Latency)]
    pub(crate) horizon: Horizon,
    /// Run each trial with the twin as a ROS 2 robot (on this machine), the remote site driving
    /// it over DDS: in real time, one trial after another.
    #[arg(long)]
    pub(crate) ros2: bool,
    #[command(flatten)]
    pub(crate) ros2_topics: Ros2Args,
    /// The scripted operator model.
    #[command(flatten)]
    pub(crate) model: OperatorModelArgs,
    /// Log the first repeat of each predictor × latency to a Rerun recording (.rrd) in this
    /// folder.
    #[arg(long, value_name = "DIR")]
    pub(crate) rrd: Option<PathBuf>,
    #[command(subcommand)]
    pub(crate) action: Option<TrialsAction>,
}

#[derive(Subcommand)]
pub(crate) enum TrialsAction {
    /// Merge the shards' output folders (their trials.json) into one sweep's files.
    Merge(MergeArgs),
    /// Where each shard of a sweep submitted with --slurm stands: done, queued or failed.
    Status(SweepDirArgs),
    /// Submit again, alone, the shards of a --slurm sweep that failed or were pre-empted, and a
    /// merge job for the sweep.
    Resume(SweepDirArgs),
}

#[derive(Args)]
pub(crate) struct SweepDirArgs {
    /// The sweep's --out folder.
    pub(crate) dir: PathBuf,
}

#[derive(Args)]
pub(crate) struct MergeArgs {
    /// The shards' --out folders.
    #[arg(required = true)]
    pub(crate) dirs: Vec<PathBuf>,
    /// Where to write the merged files.
    #[arg(long)]
    pub(crate) out: PathBuf,
}

#[derive(Args)]
pub(crate) struct HapticsArgs {
    /// `omni` (OpenHaptics: libHD from --libhd or TELETWIN_LIBHD), `scripted` (the scripted
    /// operator doing the scene's task in front of an ideal display), `gamepad[:cartesian][:NAME]`,
    /// `spacemouse[:PATH]` (a 3D mouse's evdev node) or `replay:FILE` (a trace).
    #[arg(long, default_value = "omni")]
    pub(crate) device: DeviceSpec,
    /// The scene whose task the scripted operator does.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    pub(crate) scene: PathBuf,
    /// The scripted operator's seed.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// The scripted operator model.
    #[command(flatten)]
    pub(crate) model: OperatorModelArgs,
    /// Path of OpenHaptics' libHD.so (default: $TELETWIN_LIBHD).
    #[arg(long)]
    pub(crate) libhd: Option<PathBuf>,
    /// Seconds to run.
    #[arg(long, default_value_t = 5.0)]
    pub(crate) duration: f64,
    /// Record the device's trace to this CSV (t,q1,q2,q3,x,y,z,buttons).
    #[arg(long)]
    pub(crate) record: Option<PathBuf>,
    /// Servo rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    pub(crate) rate_hz: f64,
}

#[derive(Args)]
pub(crate) struct SimArgs {
    /// The scene file.
    #[arg(long, default_value = "scenes/pick_place.toml")]
    pub(crate) scene: PathBuf,
    /// Waypoints CSV: t,q1,q2,q3,gripper (see scenes/pick_place_script.csv).
    #[arg(long)]
    pub(crate) script: PathBuf,
    /// Seconds simulated after the last waypoint.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) settle_s: f64,
}

#[derive(Args)]
pub(crate) struct PredictArgs {
    /// Trace file(s) to evaluate on; repeat for several (a combined `all` table follows).
    #[arg(long, required_unless_present_any = ["list", "print_config"])]
    pub(crate) trace: Vec<PathBuf>,
    /// Trace format.
    #[arg(long, value_enum, default_value_t = Format::Auto)]
    pub(crate) format: Format,
    /// Predictors, comma-separated (`all` for every one; `--list` names them).
    #[arg(long, default_value = "hold,sg-lkf,sg-ukf")]
    pub(crate) filter: String,
    /// Latencies to compensate, milliseconds, comma-separated.
    #[arg(long, default_value = "200,400,800", value_delimiter = ',')]
    pub(crate) latency_ms: Vec<f64>,
    /// Frame rate the traces are resampled to (thesis: 24).
    #[arg(long, default_value_t = 24.0)]
    pub(crate) fps: f64,
    /// Longest step between samples before a trace is split, milliseconds.
    #[arg(long, default_value_t = 100.0)]
    pub(crate) max_gap_ms: f64,
    /// Predictor configuration (TOML, as printed by --print-config).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Write summary.json, predictions CSV and PNG plots here.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Frames shown in each plot (thesis: 340).
    #[arg(long, default_value_t = 340)]
    pub(crate) plot_frames: usize,
    /// Predictors drawn in the plots, comma-separated (default: those of hold, sg-lkf, sg-ukf,
    /// adaptive that were evaluated, else the first six evaluated).
    #[arg(long)]
    pub(crate) plot_filters: Option<String>,
    /// List the predictors and exit.
    #[arg(long)]
    pub(crate) list: bool,
    /// Print the complete predictor configuration as TOML and exit.
    #[arg(long)]
    pub(crate) print_config: bool,
    /// The `ar` or `nn` predictor's model (as `teletwin train` writes it; default: the shipped
    /// ones).
    #[arg(long)]
    pub(crate) model: Option<PathBuf>,
    /// Score `ar` and `nn` on each trace with models trained on the other traces only (leave one
    /// trace out), instead of the configured models (`nn` with the configured model's steps).
    #[arg(long)]
    pub(crate) leave_one_out: bool,
}

#[derive(Args)]
pub(crate) struct TrainArgs {
    /// Trace file(s) to learn from.
    #[arg(long, required = true)]
    pub(crate) trace: Vec<PathBuf>,
    /// Trace format.
    #[arg(long, value_enum, default_value_t = Format::Auto)]
    pub(crate) format: Format,
    /// The predictor to train (`ar` or `nn`).
    #[arg(long, default_value = "ar")]
    pub(crate) filter: String,
    /// `nn`: training steps (mini-batches of 512 rows).
    #[arg(long, default_value_t = 20000)]
    pub(crate) steps: usize,
    /// `nn`: seed of the initial weights and the batches.
    #[arg(long, default_value_t = 1)]
    pub(crate) seed: u64,
    /// Frame rate the traces are resampled to, and the model's.
    #[arg(long, default_value_t = 24.0)]
    pub(crate) fps: f64,
    /// Longest step between samples before a trace is split, milliseconds.
    #[arg(long, default_value_t = 100.0)]
    pub(crate) max_gap_ms: f64,
    /// Ridge penalty per training row.
    #[arg(long, default_value_t = 1e-4)]
    pub(crate) lambda: f64,
    /// Write the model here (TOML; `teletwin predict --model FILE`, or an `[ar]` table of a
    /// predictor configuration).
    #[arg(long)]
    pub(crate) out: PathBuf,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ros2_flag_overrides_the_scenes_name_which_overrides_the_usual_one() {
        let cli = Cli::try_parse_from([
            "teletwin",
            "remote",
            "--robot",
            "ros2",
            "--ros2-controller",
            "arm_controller",
        ])
        .unwrap();
        let Command::Remote(a) = cli.command else {
            panic!("not remote")
        };
        let scene = teletwin::sim::scene::Ros2Names {
            controller: Some("scene_controller".into()),
            camera: Some("wrist/color/image_raw".into()),
            namespace: Some("/panda".into()),
            ..Default::default()
        };
        let t = a.ros2_topics.topics(&scene);
        assert_eq!(t.commands, "arm_controller/commands");
        assert_eq!(t.namespace, "/panda");
        assert_eq!(t.camera, "wrist/color/image_raw/compressed");
        assert_eq!(t.camera_info, "wrist/color/camera_info");
        assert_eq!(t.full(&t.joint_states), "/panda/joint_states");
        // The domain: the flag, else the scene's.
        let env = teletwin::ros2::Graph::from_env().unwrap().domain;
        assert_eq!(a.ros2_topics.graph(&scene).unwrap().domain, env);
        let with_domain = teletwin::sim::scene::Ros2Names {
            domain: Some(42),
            ..Default::default()
        };
        assert_eq!(a.ros2_topics.graph(&with_domain).unwrap().domain, 42);
        let flagged = Cli::try_parse_from(["teletwin", "remote", "--ros2-domain", "7"]).unwrap();
        let Command::Remote(f) = flagged.command else {
            panic!("not remote")
        };
        assert_eq!(f.ros2_topics.graph(&with_domain).unwrap().domain, 7);
        let usual = a.ros2_topics.topics(&Default::default());
        assert_eq!(usual.gripper_commands, "gripper_controller/commands");
        assert_eq!(usual.camera_info, "camera/camera_info");
        assert_eq!(usual.full(&usual.commands), "/arm_controller/commands");
    }
}
