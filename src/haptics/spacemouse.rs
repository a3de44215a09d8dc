//! A 3D mouse (3Dconnexion SpaceMouse, SpaceNavigator and their kin) as the operator's device
//! (`--operator spacemouse[:PATH]`), read from the Linux kernel's event interface (evdev:
//! `/dev/input/eventN`, a stream of `struct input_event`), with no driver or daemon of its own.
//!
//! **Mapping**: six axes as velocity control. The puck's three translations move the stylus at up
//! to [`SpaceMouseConfig::speed_m_s`] (the Omni's frame: x right, y up, z toward the operator),
//! its three rotations turn the gimbal's angles at up to
//! [`SpaceMouseConfig::gimbal_rate_rad_s`] (twisting the cap turns the first, tilting it forward
//! or back the second, sideways the third). The left button toggles the gripper. The device has
//! no force output.
//!
//! **The device's frame**: as its HID report gives them, a 3Dconnexion puck's axes are X right,
//! Y toward the operator and Z down (pressing the cap is +Z), and likewise for the rotations
//! about them; [`SpaceMouseConfig::axes`] maps them to the Omni's frame and can flip or swap any
//! of them for a device that differs.
//!
//! **Relative axes**: most pucks report their deflection as *relative* axes (`EV_REL`), whose
//! zeros the kernel never passes on: a puck let go goes quiet instead of reporting zero. An axis
//! heard nothing from for [`SpaceMouseConfig::rel_hold_s`] therefore counts as centred (the puck
//! repeats its report every 8–16 ms while deflected). Absolute axes (`EV_ABS`, newer models) are
//! taken as they come, scaled by the range the kernel gives for them.
//!
//! A device that closes or fails reads as a failed device (the input guard holds the arm); a
//! `SYN_DROPPED` (the kernel's buffer overran) centres every axis until the next report.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::rate::{dead_banded, HandLimits, RateHand};
use super::{Capabilities, DeviceState, HapticDevice, HapticError};

/// evdev event types and codes used here (`linux/input-event-codes.h`).
pub mod codes {
    /// Synchronisation events.
    pub const EV_SYN: u16 = 0x00;
    /// Keys and buttons.
    pub const EV_KEY: u16 = 0x01;
    /// Relative axes.
    pub const EV_REL: u16 = 0x02;
    /// Absolute axes.
    pub const EV_ABS: u16 = 0x03;
    /// The end of one report.
    pub const SYN_REPORT: u16 = 0;
    /// The kernel's buffer overran: events were lost.
    pub const SYN_DROPPED: u16 = 3;
    /// The first button (a puck's left one).
    pub const BTN_0: u16 = 0x100;
    /// The second button.
    pub const BTN_1: u16 = 0x101;
}

/// The size of one `struct input_event` as this machine's kernel writes it: a `timeval`, then
/// `u16 type`, `u16 code`, `i32 value`.
pub const EVENT_SIZE: usize = std::mem::size_of::<libc::input_event>();

/// One evdev event (its time stamp is not used: arrival is stamped on the monotonic clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvdevEvent {
    /// `EV_SYN`, `EV_KEY`, `EV_REL`, `EV_ABS`, …
    pub kind: u16,
    /// The axis or button.
    pub code: u16,
    /// The value.
    pub value: i32,
}

impl EvdevEvent {
    /// Decode one `struct input_event` (`bytes` is [`EVENT_SIZE`] long).
    pub fn decode(bytes: &[u8; EVENT_SIZE]) -> Self {
        let at = EVENT_SIZE - 8;
        EvdevEvent {
            kind: u16::from_ne_bytes([bytes[at], bytes[at + 1]]),
            code: u16::from_ne_bytes([bytes[at + 2], bytes[at + 3]]),
            value: i32::from_ne_bytes([bytes[at + 4], bytes[at + 5], bytes[at + 6], bytes[at + 7]]),
        }
    }

    /// The `struct input_event` a kernel would write for this event, its time stamp zero (for
    /// a stand-in at the device's boundary).
    pub fn encode(&self) -> [u8; EVENT_SIZE] {
        let mut b = [0u8; EVENT_SIZE];
        let at = EVENT_SIZE - 8;
        b[at..at + 2].copy_from_slice(&self.kind.to_ne_bytes());
        b[at + 2..at + 4].copy_from_slice(&self.code.to_ne_bytes());
        b[at + 4..].copy_from_slice(&self.value.to_ne_bytes());
        b
    }
}

/// How a 3D mouse moves the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpaceMouseConfig {
    /// Stylus speed at full deflection, m/s (default 0.1).
    pub speed_m_s: f64,
    /// Gimbal rate at full deflection, rad/s (default 1.0).
    pub gimbal_rate_rad_s: f64,
    /// Full deflection of an axis whose range the kernel does not give (relative axes), counts
    /// (default 350, as 3Dconnexion pucks report).
    pub full_scale: f64,
    /// Deflection left unanswered, of full (default 0.06).
    pub dead_band: f64,
    /// A relative axis heard nothing from for this long counts as centred, seconds (default
    /// 0.05).
    pub rel_hold_s: f64,
    /// For each of the Omni's six velocities (stylus x, y, z; gimbal 1, 2, 3), the device axis
    /// (0–5: X, Y, Z, RX, RY, RZ) and its sign. Default: x = X, y = −Z, z = Y; gimbal 1 = −RZ,
    /// 2 = RX, 3 = RY.
    pub axes: [(usize, f64); 6],
    /// How far the hand may go.
    pub limits: HandLimits,
}

impl Default for SpaceMouseConfig {
    fn default() -> Self {
        SpaceMouseConfig {
            speed_m_s: 0.1,
            gimbal_rate_rad_s: 1.0,
            full_scale: 350.0,
            dead_band: 0.06,
            rel_hold_s: 0.05,
            axes: [(0, 1.0), (2, -1.0), (1, 1.0), (5, -1.0), (3, 1.0), (4, 1.0)],
            limits: HandLimits::default(),
        }
    }
}

/// What a 3D mouse's events have come to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct SixAxisCounts {
    /// Events read.
    pub events: u64,
    /// Reports (`SYN_REPORT`) read.
    pub reports: u64,
    /// Times the kernel said events were lost (`SYN_DROPPED`).
    pub dropped: u64,
    /// Axis values beyond full deflection (taken as full).
    pub beyond_full: u64,
}

#[derive(Debug, Default)]
struct SixAxisState {
    /// Each axis's deflection, of full, and when it was last heard of (relative axes only).
    axes: [f64; 6],
    heard: [Option<Instant>; 6],
    /// Full deflection of the absolute axes, as the kernel gives it (0: not known).
    abs_full: [f64; 6],
    buttons: u32,
    grip: bool,
    gone: Option<String>,
    counts: SixAxisCounts,
}

/// A 3D mouse's events, shared between what reads them (the device's reader thread, a test) and
/// the device. Cloning shares it.
#[derive(Debug, Clone, Default)]
pub struct SixAxisInput {
    state: Arc<Mutex<SixAxisState>>,
    config: SpaceMouseConfig,
}

impl SixAxisInput {
    /// Input scaled as `config` says.
    pub fn new(config: SpaceMouseConfig) -> Self {
        SixAxisInput {
            state: Arc::default(),
            config,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, SixAxisState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Take one event that arrived `at`.
    pub fn apply(&self, ev: EvdevEvent, at: Instant) {
        use codes::*;
        let mut g = self.lock();
        g.counts.events += 1;
        let full = self.config.full_scale.max(1.0);
        let code = usize::from(ev.code);
        match ev.kind {
            EV_REL | EV_ABS if code < 6 => {
                let scale = if ev.kind == EV_ABS && g.abs_full[code] > 0.0 {
                    g.abs_full[code]
                } else {
                    full
                };
                let v = f64::from(ev.value) / scale;
                if v.abs() > 1.0 {
                    g.counts.beyond_full += 1;
                }
                g.axes[code] = v.clamp(-1.0, 1.0);
                g.heard[code] = (ev.kind == EV_REL).then_some(at);
            }
            EV_KEY if ev.code == BTN_0 || ev.code == BTN_1 => {
                let bit = 1 << (ev.code - BTN_0);
                let was = g.buttons & bit != 0;
                if ev.value != 0 {
                    g.buttons |= bit;
                } else {
                    g.buttons &= !bit;
                }
                if ev.code == BTN_0 && ev.value == 1 && !was {
                    g.grip = !g.grip;
                }
            }
            EV_SYN if ev.code == SYN_REPORT => g.counts.reports += 1,
            EV_SYN if ev.code == SYN_DROPPED => {
                g.counts.dropped += 1;
                g.axes = [0.0; 6];
            }
            _ => {}
        }
    }

    /// The kernel's full deflection for absolute axis `axis` (0–5).
    pub fn set_abs_full(&self, axis: usize, full: f64) {
        if axis < 6 && full.is_finite() && full > 0.0 {
            self.lock().abs_full[axis] = full;
        }
    }

    /// The device is gone (`why`: unplugged, its reader failed).
    pub fn gone(&self, why: impl Into<String>) {
        self.lock().gone.get_or_insert(why.into());
    }

    /// What the events have come to.
    pub fn counts(&self) -> SixAxisCounts {
        self.lock().counts
    }

    /// The six deflections now (relative axes quiet past the hold count as centred), of full,
    /// after the dead band; the gripper; or why the device is gone.
    fn now(&self) -> Result<([f64; 6], bool), HapticError> {
        let c = self.config;
        let g = self.lock();
        if let Some(why) = &g.gone {
            return Err(HapticError::Stalled(format!("the 3D mouse: {why}")));
        }
        let axes = std::array::from_fn(|i| {
            let quiet = g.heard[i].is_some_and(|t| t.elapsed().as_secs_f64() > c.rel_hold_s);
            if quiet {
                0.0
            } else {
                dead_banded(g.axes[i], c.dead_band)
            }
        });
        Ok((axes, g.grip))
    }
}

/// A 3D mouse as an operator's device (see the module docs).
pub struct SpaceMouseDevice {
    input: SixAxisInput,
    hand: RateHand,
    name: String,
    reader: Option<EventReader>,
}

impl SpaceMouseDevice {
    /// The 3D mouse at `path` (an evdev node; `None`: the first `/dev/input/event*` whose name
    /// is a 3Dconnexion device's), read on a thread of its own, the hand starting at the joint
    /// angles `start`.
    pub fn open(
        path: Option<&Path>,
        config: SpaceMouseConfig,
        start: [f64; 3],
    ) -> Result<Self, HapticError> {
        let (path, file, name) = match path {
            Some(p) => {
                // Opened once: a stand-in at the same boundary may be a pipe.
                let file = std::fs::File::open(p).map_err(|e| {
                    HapticError::NoDevice(format!("the 3D mouse {}: {e}", p.display()))
                })?;
                let name = device_name(&file).unwrap_or_default();
                (p.to_path_buf(), file, name)
            }
            None => find()?,
        };
        let input = SixAxisInput::new(config);
        for axis in 0..6usize {
            if let Some(full) = abs_full(&file, axis as u64) {
                input.set_abs_full(axis, full);
            }
        }
        let reader = EventReader::start(file, input.clone())?;
        let mut d = Self::with_input(input, start);
        d.name = if name.is_empty() {
            format!("3D mouse ({})", path.display())
        } else {
            format!("3D mouse ({name})")
        };
        d.reader = Some(reader);
        Ok(d)
    }

    /// A device reading `input`, which the caller feeds.
    pub fn with_input(input: SixAxisInput, start: [f64; 3]) -> Self {
        SpaceMouseDevice {
            hand: RateHand::new(start, input.config.limits),
            input,
            name: "3D mouse".into(),
            reader: None,
        }
    }

    /// The device's input.
    pub fn input(&self) -> &SixAxisInput {
        &self.input
    }
}

impl HapticDevice for SpaceMouseDevice {
    fn name(&self) -> &str {
        &self.name
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities::INPUT_ONLY
    }

    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        let c = self.input.config;
        let dt = self.hand.since_last(now);
        let (axes, grip) = self.input.now()?;
        let v: [f64; 6] = std::array::from_fn(|i| {
            let (axis, sign) = c.axes[i];
            axes.get(axis).copied().unwrap_or(0.0) * sign
        });
        self.hand
            .translate([v[0], v[1], v[2]].map(|v| v * c.speed_m_s), dt);
        self.hand
            .twist([v[3], v[4], v[5]].map(|v| v * c.gimbal_rate_rad_s), dt);
        Ok(self.hand.state(now, u32::from(grip)))
    }

    fn command_force(&mut self, _force_n: [f64; 3]) -> Result<(), HapticError> {
        Ok(())
    }
}

/// The thread that reads a device's events into its [`SixAxisInput`].
struct EventReader {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl EventReader {
    fn start(file: std::fs::File, input: SixAxisInput) -> Result<Self, HapticError> {
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("3d-mouse".into())
                .spawn(move || read_events(file, &input, &stop))
                .map_err(|e| HapticError::NoDevice(format!("the 3D mouse's thread: {e}")))?
        };
        Ok(EventReader {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for EventReader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Read whole events until the device closes or fails or `stop` is set; a read waits at most
/// 50 ms (so that a stop is seen).
fn read_events(mut file: std::fs::File, input: &SixAxisInput, stop: &AtomicBool) {
    let mut buf = Vec::with_capacity(EVENT_SIZE * 64);
    let mut chunk = [0u8; EVENT_SIZE * 64];
    while !stop.load(Ordering::Acquire) {
        match readable(&file, 50) {
            Ok(false) => continue,
            Ok(true) => {}
            Err(e) => {
                input.gone(format!("waiting for its events: {e}"));
                return;
            }
        }
        match file.read(&mut chunk) {
            Ok(0) => {
                input.gone("the device closed (unplugged?)");
                return;
            }
            Ok(n) => {
                let at = Instant::now();
                buf.extend_from_slice(&chunk[..n]);
                let whole = buf.len() / EVENT_SIZE * EVENT_SIZE;
                for rec in buf[..whole].chunks_exact(EVENT_SIZE) {
                    if let Ok(rec) = <&[u8; EVENT_SIZE]>::try_from(rec) {
                        input.apply(EvdevEvent::decode(rec), at);
                    }
                }
                buf.drain(..whole);
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => {
                input.gone(format!("reading its events: {e}"));
                return;
            }
        }
    }
}

/// Whether `file` has data (or an end) to read within `ms` milliseconds.
fn readable(file: &std::fs::File, ms: i32) -> std::io::Result<bool> {
    use std::os::fd::AsRawFd;
    let mut fd = libc::pollfd {
        fd: file.as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd for the duration of the call.
    let r = unsafe { libc::poll(&mut fd, 1, ms) };
    match r {
        0 => Ok(false),
        r if r > 0 => Ok(true),
        _ => {
            let e = std::io::Error::last_os_error();
            if e.kind() == std::io::ErrorKind::Interrupted {
                Ok(false)
            } else {
                Err(e)
            }
        }
    }
}

/// `_IOC(_IOC_READ, 'E', nr, size)`, the generic ioctl encoding (x86, ARM, RISC-V).
const fn evdev_read_ioctl(nr: u64, size: u64) -> u64 {
    (2 << 30) | (size << 16) | ((b'E' as u64) << 8) | nr
}

/// The device's name (`EVIOCGNAME`), if it is an evdev node.
fn device_name(file: &std::fs::File) -> Option<String> {
    use std::os::fd::AsRawFd;
    let mut name = [0u8; 256];
    // SAFETY: EVIOCGNAME writes at most the 256 bytes the request's size names.
    let n = unsafe {
        libc::ioctl(
            file.as_raw_fd(),
            evdev_read_ioctl(0x06, 256) as _,
            name.as_mut_ptr(),
        )
    };
    if n <= 0 {
        return None;
    }
    let end = name.iter().position(|b| *b == 0).unwrap_or(name.len());
    Some(String::from_utf8_lossy(&name[..end]).trim().to_owned())
}

/// The kernel's full deflection of absolute axis `axis` (`EVIOCGABS`), if it has one.
fn abs_full(file: &std::fs::File, axis: u64) -> Option<f64> {
    use std::os::fd::AsRawFd;
    // struct input_absinfo: value, minimum, maximum, fuzz, flat, resolution.
    let mut info = [0i32; 6];
    // SAFETY: EVIOCGABS writes one struct input_absinfo (24 bytes) into `info`.
    let r = unsafe {
        libc::ioctl(
            file.as_raw_fd(),
            evdev_read_ioctl(0x40 + axis, 24) as _,
            info.as_mut_ptr(),
        )
    };
    let full = f64::from(info[1].unsigned_abs().max(info[2].unsigned_abs()));
    (r == 0 && full > 0.0).then_some(full)
}

/// Whether a device's name is a 3Dconnexion puck's.
pub fn is_3d_mouse(name: &str) -> bool {
    let n = name.to_lowercase();
    [
        "3dconnexion",
        "spacemouse",
        "spacenavigator",
        "space navigator",
        "spacepilot",
        "spaceexplorer",
        "spaceball",
    ]
    .iter()
    .any(|k| n.contains(k))
}

/// The first evdev node whose name is a 3D mouse's, opened.
fn find() -> Result<(PathBuf, std::fs::File, String), HapticError> {
    let dir = Path::new("/dev/input");
    let mut nodes: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("event"))
                })
                .collect()
        })
        .unwrap_or_default();
    nodes.sort();
    let mut unreadable = 0;
    for p in &nodes {
        let Ok(file) = std::fs::File::open(p) else {
            unreadable += 1;
            continue;
        };
        match device_name(&file) {
            Some(name) if is_3d_mouse(&name) => return Ok((p.clone(), file, name)),
            Some(_) => {}
            None => unreadable += 1,
        }
    }
    Err(HapticError::NoDevice(format!(
        "no 3D mouse: none of the {} input devices under {} is a 3Dconnexion one{}; plug it in, or \
         name its node (spacemouse:/dev/input/eventN)",
        nodes.len(),
        dir.display(),
        if unreadable > 0 {
            format!(" ({unreadable} could not be read by this user)")
        } else {
            String::new()
        }
    )))
}

#[cfg(test)]
mod tests {
    use super::codes::*;
    use super::*;

    fn ev(kind: u16, code: u16, value: i32) -> EvdevEvent {
        EvdevEvent { kind, code, value }
    }

    #[test]
    fn the_decoder_reads_the_kernels_struct() {
        let e = libc::input_event {
            time: libc::timeval {
                tv_sec: 12,
                tv_usec: 34,
            },
            type_: EV_REL,
            code: 5,
            value: -350,
        };
        // SAFETY: reading a plain C struct's bytes.
        let bytes: &[u8; EVENT_SIZE] = unsafe { &*(&e as *const libc::input_event).cast() };
        assert_eq!(EvdevEvent::decode(bytes), ev(EV_REL, 5, -350));
        // And the encoder writes that struct, its time stamp zero.
        let zero = libc::input_event {
            time: libc::timeval {
                tv_sec: 0,
                tv_usec: 0,
            },
            ..e
        };
        // SAFETY: as above.
        let zero: &[u8; EVENT_SIZE] = unsafe { &*(&zero as *const libc::input_event).cast() };
        assert_eq!(ev(EV_REL, 5, -350).encode(), *zero);
    }

    #[test]
    fn the_puck_moves_the_stylus_and_a_quiet_relative_axis_centres() {
        let input = SixAxisInput::new(SpaceMouseConfig::default());
        let mut d = SpaceMouseDevice::with_input(input.clone(), [0.0, 0.8, 0.0]);
        let p0 = d.read(0.0).unwrap().stylus_m;
        // Pushed right, absolute axes: x grows at the speed.
        input.apply(ev(EV_ABS, 0, 350), Instant::now());
        input.apply(ev(EV_SYN, SYN_REPORT, 0), Instant::now());
        let mut p = p0;
        for k in 1..=100 {
            p = d.read(f64::from(k) * 0.001).unwrap().stylus_m;
        }
        assert!((p[0] - p0[0] - 0.01).abs() < 5e-4, "{p0:?} → {p:?}");
        // Centred again.
        input.apply(ev(EV_ABS, 0, 0), Instant::now());
        let a = d.read(0.2).unwrap().stylus_m;
        let b = d.read(0.25).unwrap().stylus_m;
        assert_eq!(a, b);
        // Pressed down (+Z) on a relative axis: the stylus goes down, then, quiet, holds.
        input.apply(ev(EV_REL, 2, 700), Instant::now());
        d.read(0.30).unwrap();
        let down = d.read(0.31).unwrap().stylus_m;
        assert!(down[1] < b[1], "{b:?} → {down:?}");
        assert_eq!(input.counts().beyond_full, 1);
        std::thread::sleep(std::time::Duration::from_millis(60));
        let c = d.read(0.33).unwrap().stylus_m;
        let e = d.read(0.34).unwrap().stylus_m;
        assert_eq!(c, e);
        // The left button toggles the grip on its press; the right one does not.
        for (code, v) in [(BTN_0, 1), (BTN_0, 0), (BTN_1, 1)] {
            input.apply(ev(EV_KEY, code, v), Instant::now());
        }
        assert_eq!(d.read(0.35).unwrap().buttons, 1);
        // The kernel lost events: centred until the next report.
        input.apply(ev(EV_ABS, 1, 200), Instant::now());
        input.apply(ev(EV_SYN, SYN_DROPPED, 0), Instant::now());
        let f = d.read(0.36).unwrap().stylus_m;
        assert_eq!(f, d.read(0.37).unwrap().stylus_m);
        assert_eq!(input.counts().dropped, 1);
        input.gone("the device closed (unplugged?)");
        let msg = d.read(0.4).unwrap_err().to_string();
        assert!(
            msg.contains("3D mouse") && msg.contains("unplugged"),
            "{msg}"
        );
        // Twisting the cap (RZ) turns the gimbal's first angle, the other way round.
        let input = SixAxisInput::new(SpaceMouseConfig::default());
        let mut d = SpaceMouseDevice::with_input(input.clone(), [0.0, 0.8, 0.0]);
        d.read(0.0).unwrap();
        input.apply(ev(EV_ABS, 5, 350), Instant::now());
        let g = d.read(0.05).unwrap().gimbal;
        assert!(
            (g[0] + 0.05).abs() < 1e-9 && g[1] == 0.0 && g[2] == 0.0,
            "{g:?}"
        );
        assert!(is_3d_mouse("3Dconnexion SpaceMouse Compact"));
        assert!(!is_3d_mouse("Logitech USB Receiver"));
    }
}
