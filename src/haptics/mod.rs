//! The operator's side: haptic devices and their servo loop.
//!
//! A [`HapticDevice`] reports the state of the operator's stylus (the three arm joint angles and
//! three gimbal angles, the stylus position, the buttons, the device's time stamp) and takes a
//! force command. Implementations:
//! - [`openhaptics::OpenHaptics`]: a real Phantom Omni / Geomagic Touch through OpenHaptics' HDAPI
//!   (libHD), loaded at run time by path, no link-time dependency;
//! - [`replay::Replay`]: plays a recorded trace;
//! - [`browser::BrowserDevice`], [`gamepad::GamepadDevice`] and [`spacemouse::SpaceMouseDevice`]:
//!   a person without an Omni, through the VR page, a gamepad or a 3D mouse, each moving a
//!   [`rate::RateHand`] (they report how far they are pushed, not where the hand is);
//! - the scripted operator, a model of a person, is a device too; it lives in [`crate::human`]
//!   (it plans on the scene, which no device here knows of);
//!
//! decorators that wrap any device: [`ForceClamp`] (the safety clamp every session uses),
//! [`Recorder`] (writes the device's trace as the project's CSV) and [`servo::Served`] (the
//! device on its own 1 kHz servo thread); the [`guard`] that holds the arm when a device
//! misbehaves; and the [`vibration`] rendered on contact.
//!
//! Time is given to devices (`now`, seconds on the loop's clock); the OpenHaptics device also has
//! its own clock (its servo frames), reported as the state's `device_t`.

pub mod browser;
pub mod gamepad;
pub mod guard;
pub mod openhaptics;
pub mod rate;
pub mod replay;
pub mod servo;
pub mod spacemouse;
pub mod vibration;

use std::io::Write;
use std::path::PathBuf;

/// Everything the device reports at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DeviceState {
    /// The loop time at which this state was read, seconds.
    pub t: f64,
    /// The device's own time stamp, seconds (servo frames / update rate for OpenHaptics).
    pub device_t: f64,
    /// The three arm joint angles, radians (HDAPI: θ3 absolute).
    pub joints: [f64; 3],
    /// The three gimbal angles, radians.
    pub gimbal: [f64; 3],
    /// Stylus position in the device frame, metres.
    pub stylus_m: [f64; 3],
    /// Button bit mask (bit 0: button 1, bit 1: button 2).
    pub buttons: u32,
}

impl DeviceState {
    /// Whether every value is finite and the angles are within ±2π.
    pub fn is_plausible(&self) -> bool {
        let angles_ok = self
            .joints
            .iter()
            .chain(&self.gimbal)
            .all(|a| a.is_finite() && a.abs() <= std::f64::consts::TAU);
        angles_ok
            && self.stylus_m.iter().all(|v| v.is_finite())
            && self.t.is_finite()
            && self.device_t.is_finite()
    }
}

/// What a device can do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capabilities {
    /// Nominal peak force, N.
    pub max_force_n: f64,
    /// Nominal force it can sustain, N: every command is clamped to this.
    pub max_continuous_force_n: f64,
    /// Usable workspace, metres: (min x, min y, min z, max x, max y, max z).
    pub workspace_m: [f64; 6],
    /// Whether it outputs force at all.
    pub force_output: bool,
}

impl Capabilities {
    /// The Omni's usable workspace, metres (min x, y, z, max x, y, z).
    pub const OMNI_WORKSPACE_M: [f64; 6] = [-0.08, -0.06, -0.035, 0.08, 0.06, 0.035];

    /// An input with the Omni's workspace and no force output (a replayed trace, the browser).
    pub const INPUT_ONLY: Capabilities = Capabilities {
        max_force_n: 0.0,
        max_continuous_force_n: 0.0,
        workspace_m: Self::OMNI_WORKSPACE_M,
        force_output: false,
    };
}

/// Errors of haptic devices.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HapticError {
    /// No OpenHaptics library was configured.
    #[error("no OpenHaptics library: install OpenHaptics (or the Geomagic Touch device drivers) and set TELETWIN_LIBHD to the path of libHD.so (or pass --libhd PATH)")]
    NoLibrary,
    /// The library could not be loaded.
    #[error("cannot load the OpenHaptics library {path}: {message}")]
    Load {
        /// The path tried.
        path: PathBuf,
        /// The loader's message.
        message: String,
    },
    /// A required HDAPI symbol is missing from the library.
    #[error("the OpenHaptics library {path} lacks the HDAPI function `{symbol}`")]
    Symbol {
        /// The library.
        path: PathBuf,
        /// The missing function.
        symbol: &'static str,
    },
    /// An HDAPI call reported an error.
    #[error("{call}: HDAPI error 0x{code:04x} ({message}), internal code {internal}")]
    Hd {
        /// The call that failed.
        call: &'static str,
        /// The HD_ error code.
        code: u32,
        /// The device's internal error code.
        internal: i32,
        /// hdGetErrorString's text.
        message: String,
    },
    /// The device gave a sample that cannot be real (NaN, out-of-range angles).
    #[error("implausible device sample at t = {t} s")]
    BadSample {
        /// When.
        t: f64,
    },
    /// The device stopped answering.
    #[error("the device stopped answering ({0})")]
    Stalled(String),
    /// The servo loop saw a fault reading the device.
    #[error("the servo loop: {0}")]
    Servo(String),
    /// The browser device was asked for where no page server takes its input.
    #[error("the browser device reads the VR page's input: give the page's address (--vr ADDR) and open the page")]
    NoPage,
    /// A gamepad or 3D mouse asked for is not there (or cannot be opened).
    #[error("{0}")]
    NoDevice(String),
    /// A trace to replay could not be read.
    #[error(transparent)]
    Trace(#[from] crate::trace::TraceError),
    /// Writing a recording failed.
    #[error("recording {path}: {source}")]
    Record {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

/// Which device a command reads, as written on the command line: `omni` (OpenHaptics),
/// `scripted` (the scripted operator doing the scene's task), `replay:FILE` (a recorded trace),
/// `browser` (the VR page's input), `gamepad[:MODE][:NAME]` (MODE `joints` or `cartesian`) or
/// `spacemouse[:PATH]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceSpec {
    /// A Phantom Omni / Geomagic Touch through OpenHaptics.
    Omni,
    /// The scripted operator.
    Scripted,
    /// A recorded trace, replayed.
    Replay(PathBuf),
    /// The VR page's input (keys, drags, the phone's tilt) over its WebSocket
    /// ([`browser::BrowserDevice`]); the session's page server must take it.
    Browser,
    /// A gamepad ([`gamepad::GamepadDevice`]) driving joint rates or the stylus's velocity: the
    /// first connected, or the first whose name contains this.
    Gamepad(gamepad::PadMode, Option<String>),
    /// A 3D mouse ([`spacemouse::SpaceMouseDevice`]): the first 3Dconnexion device found, or this
    /// evdev node.
    SpaceMouse(Option<PathBuf>),
}

impl std::str::FromStr for DeviceSpec {
    type Err = crate::text::Unknown;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "omni" => Ok(DeviceSpec::Omni),
            "scripted" => Ok(DeviceSpec::Scripted),
            "browser" => Ok(DeviceSpec::Browser),
            "gamepad" => Ok(DeviceSpec::Gamepad(gamepad::PadMode::Joints, None)),
            "spacemouse" => Ok(DeviceSpec::SpaceMouse(None)),
            _ => {
                let (kind, arg) = s.split_once(':').unwrap_or((s, ""));
                match kind {
                    "replay" if !arg.is_empty() => Ok(DeviceSpec::Replay(PathBuf::from(arg))),
                    "gamepad" if !arg.is_empty() => {
                        // A mode first, if the first part names one; then the pad's name.
                        let (first, rest) = arg.split_once(':').unwrap_or((arg, ""));
                        let (mode, name) = match first.parse::<gamepad::PadMode>() {
                            Ok(mode) => (mode, rest),
                            Err(_) => (gamepad::PadMode::Joints, arg),
                        };
                        Ok(DeviceSpec::Gamepad(
                            mode,
                            (!name.is_empty()).then(|| name.to_owned()),
                        ))
                    }
                    "spacemouse" if !arg.is_empty() => {
                        Ok(DeviceSpec::SpaceMouse(Some(PathBuf::from(arg))))
                    }
                    _ => Err(crate::text::Unknown::new(
                        "device",
                        s,
                        "`omni`, `scripted`, `browser`, `gamepad[:joints|cartesian][:NAME]`, `spacemouse[:PATH]` or `replay:FILE`",
                    )),
                }
            }
        }
    }
}

impl std::fmt::Display for DeviceSpec {
    /// As written on the command line.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeviceSpec::Omni => f.write_str("omni"),
            DeviceSpec::Scripted => f.write_str("scripted"),
            DeviceSpec::Browser => f.write_str("browser"),
            DeviceSpec::Replay(p) => write!(f, "replay:{}", p.display()),
            DeviceSpec::Gamepad(mode, name) => {
                f.write_str("gamepad")?;
                if *mode == gamepad::PadMode::Cartesian {
                    f.write_str(":cartesian")?;
                }
                match name {
                    Some(n) => write!(f, ":{n}"),
                    None => Ok(()),
                }
            }
            DeviceSpec::SpaceMouse(None) => f.write_str("spacemouse"),
            DeviceSpec::SpaceMouse(Some(p)) => write!(f, "spacemouse:{}", p.display()),
        }
    }
}

impl DeviceSpec {
    /// Open a real device: the Omni (libHD from `libhd`, else `$TELETWIN_LIBHD`) behind the force
    /// clamp, a gamepad or a 3D mouse (its hand starting at the joint angles `home`, the arm's
    /// home as the scene maps it), or the replayed trace. `None` for the scripted operator, which
    /// needs a scene and is built by [`crate::human::task::scripted_operator`].
    pub fn open(
        &self,
        libhd: Option<&std::path::Path>,
        home: [f64; 3],
    ) -> Result<Option<Box<dyn HapticDevice>>, HapticError> {
        Ok(match self {
            DeviceSpec::Omni => {
                let path = openhaptics::OpenHaptics::library_path(libhd)?;
                Some(Box::new(ForceClamp::new(openhaptics::OpenHaptics::open(
                    &path,
                )?)))
            }
            DeviceSpec::Replay(file) => Some(Box::new(replay::Replay::from_file(file)?)),
            DeviceSpec::Gamepad(mode, name) => Some(Box::new(gamepad::GamepadDevice::open(
                name.as_deref(),
                gamepad::PadConfig {
                    mode: *mode,
                    ..Default::default()
                },
                home,
            )?)),
            DeviceSpec::SpaceMouse(path) => Some(Box::new(spacemouse::SpaceMouseDevice::open(
                path.as_deref(),
                spacemouse::SpaceMouseConfig::default(),
                home,
            )?)),
            DeviceSpec::Scripted => None,
            // Made with the page's server, which feeds it: `BrowserDevice::new`.
            DeviceSpec::Browser => return Err(HapticError::NoPage),
        })
    }
}

/// A haptic input device with force output.
pub trait HapticDevice: Send {
    /// A short name for messages.
    fn name(&self) -> &str;
    /// What the device can do.
    fn capabilities(&self) -> Capabilities;
    /// The device's current state, read at loop time `now` (seconds).
    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError>;
    /// Command a force in the device frame, newtons (implementations clamp it again).
    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError>;
    /// Stop any force output at once (also done on drop and on faults).
    fn zero_force(&mut self) {
        let _ = self.command_force([0.0; 3]);
    }
}

impl<D: HapticDevice + ?Sized> HapticDevice for Box<D> {
    fn name(&self) -> &str {
        (**self).name()
    }
    fn capabilities(&self) -> Capabilities {
        (**self).capabilities()
    }
    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        (**self).read(now)
    }
    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        (**self).command_force(force_n)
    }
    fn zero_force(&mut self) {
        (**self).zero_force()
    }
}

/// Scale a force so that its magnitude is at most `limit` (NaN components become zero force).
pub fn clamp_force(f: [f64; 3], limit: f64) -> [f64; 3] {
    if f.iter().any(|v| !v.is_finite()) || limit.is_nan() || limit <= 0.0 {
        return [0.0; 3];
    }
    let m = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
    if m <= limit {
        f
    } else {
        let s = limit / m;
        [f[0] * s, f[1] * s, f[2] * s]
    }
}

/// The safety decorator every session puts around its device: forces are clamped to the
/// device's nominal maximum continuous force, and a failed read or an implausible sample zeroes
/// the force before the error is returned.
pub struct ForceClamp<D: HapticDevice> {
    inner: D,
    limit: f64,
}

impl<D: HapticDevice> ForceClamp<D> {
    /// Wrap `inner`, clamping to its reported continuous force.
    pub fn new(inner: D) -> Self {
        let limit = inner.capabilities().max_continuous_force_n;
        ForceClamp { inner, limit }
    }

    /// The clamp, newtons.
    pub fn limit(&self) -> f64 {
        self.limit
    }

    /// The wrapped device.
    pub fn inner(&self) -> &D {
        &self.inner
    }
}

impl<D: HapticDevice> HapticDevice for ForceClamp<D> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        match self.inner.read(now) {
            Ok(s) if s.is_plausible() => Ok(s),
            Ok(s) => {
                self.inner.zero_force();
                Err(HapticError::BadSample { t: s.t })
            }
            Err(e) => {
                self.inner.zero_force();
                Err(e)
            }
        }
    }
    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        self.inner.command_force(clamp_force(force_n, self.limit))
    }
    fn zero_force(&mut self) {
        self.inner.zero_force()
    }
}

/// Writes device states as the project's CSV trace (`t,q1,q2,q3,x,y,z,buttons`); `{}` on f64
/// prints the shortest text that parses back to the same value, so a recording round-trips
/// exactly.
pub struct TraceWriter<W: Write + Send> {
    out: W,
    path: PathBuf,
    header_written: bool,
}

impl<W: Write + Send> TraceWriter<W> {
    /// Write to `out` (`path` names it in errors).
    pub fn new(out: W, path: PathBuf) -> Self {
        TraceWriter {
            out,
            path,
            header_written: false,
        }
    }

    /// Append one state.
    pub fn write(&mut self, s: &DeviceState) -> Result<(), HapticError> {
        let path = &self.path;
        let err = |source| HapticError::Record {
            path: path.clone(),
            source,
        };
        if !self.header_written {
            writeln!(self.out, "t,q1,q2,q3,x,y,z,buttons").map_err(err)?;
            self.header_written = true;
        }
        writeln!(
            self.out,
            "{},{},{},{},{},{},{},{}",
            s.t,
            s.joints[0],
            s.joints[1],
            s.joints[2],
            s.stylus_m[0],
            s.stylus_m[1],
            s.stylus_m[2],
            s.buttons
        )
        .map_err(err)
    }

    /// Flush and return the writer.
    pub fn finish(mut self) -> Result<W, HapticError> {
        let path = self.path.clone();
        self.out
            .flush()
            .map_err(|source| HapticError::Record { path, source })?;
        Ok(self.out)
    }
}

/// A decorator that records every state read to the project's CSV trace format
/// ([`TraceWriter`]), so a session with a real device becomes a dataset.
pub struct Recorder<D: HapticDevice, W: Write + Send> {
    inner: D,
    trace: TraceWriter<W>,
}

impl<D: HapticDevice, W: Write + Send> Recorder<D, W> {
    /// Record `inner`'s states to `out` (`path` names it in errors).
    pub fn new(inner: D, out: W, path: PathBuf) -> Self {
        Recorder {
            inner,
            trace: TraceWriter::new(out, path),
        }
    }

    /// Flush and return the writer.
    pub fn finish(self) -> Result<W, HapticError> {
        self.trace.finish()
    }
}

impl<D: HapticDevice, W: Write + Send> HapticDevice for Recorder<D, W> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn capabilities(&self) -> Capabilities {
        self.inner.capabilities()
    }
    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        let s = self.inner.read(now)?;
        self.trace.write(&s)?;
        Ok(s)
    }
    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        self.inner.command_force(force_n)
    }
    fn zero_force(&mut self) {
        self.inner.zero_force()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamp_keeps_direction_and_kills_nan() {
        let f = clamp_force([3.0, 4.0, 0.0], 1.0);
        assert!((f[0] - 0.6).abs() < 1e-12 && (f[1] - 0.8).abs() < 1e-12);
        assert_eq!(clamp_force([0.1, 0.0, 0.0], 1.0), [0.1, 0.0, 0.0]);
        assert_eq!(clamp_force([f64::NAN, 0.0, 0.0], 1.0), [0.0; 3]);
    }

    #[test]
    fn device_specs_parse_and_bad_ones_say_what_is_accepted() {
        assert_eq!("omni".parse::<DeviceSpec>(), Ok(DeviceSpec::Omni));
        assert_eq!("scripted".parse::<DeviceSpec>(), Ok(DeviceSpec::Scripted));
        assert_eq!(
            "replay:a/b.csv".parse::<DeviceSpec>(),
            Ok(DeviceSpec::Replay(PathBuf::from("a/b.csv")))
        );
        assert_eq!(
            "gamepad:xbox".parse::<DeviceSpec>(),
            Ok(DeviceSpec::Gamepad(
                gamepad::PadMode::Joints,
                Some("xbox".into())
            ))
        );
        assert_eq!(
            "gamepad:cartesian:xbox".parse::<DeviceSpec>(),
            Ok(DeviceSpec::Gamepad(
                gamepad::PadMode::Cartesian,
                Some("xbox".into())
            ))
        );
        assert_eq!(
            "gamepad:cartesian".parse::<DeviceSpec>(),
            Ok(DeviceSpec::Gamepad(gamepad::PadMode::Cartesian, None))
        );
        assert_eq!(
            "spacemouse:/dev/input/event7".parse::<DeviceSpec>(),
            Ok(DeviceSpec::SpaceMouse(Some("/dev/input/event7".into())))
        );
        for s in [
            "gamepad",
            "spacemouse",
            "gamepad:pad 1",
            "gamepad:cartesian:pad 1",
            "browser",
            "replay:x.csv",
        ] {
            assert_eq!(s.parse::<DeviceSpec>().unwrap().to_string(), s);
        }
        for bad in ["replay:", "omni2", "", "gamepad:", "joystick:x"] {
            let e = bad.parse::<DeviceSpec>().unwrap_err();
            assert_eq!(e.what, "device");
            assert!(e.to_string().contains("replay:FILE"), "{e}");
        }
    }
}
