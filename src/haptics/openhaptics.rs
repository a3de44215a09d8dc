//! The Phantom Omni (Geomagic Touch) through OpenHaptics' HDAPI, loaded at run time.
//!
//! libHD is opened by path (configuration, or the `TELETWIN_LIBHD` environment variable) with
//! `libloading`; nothing links against it, so teletwin builds and runs everywhere and only
//! `--operator omni` needs OpenHaptics. On x86-64 Linux the HDAPI calls are plain C ABI. Types and
//! constants below are those of SensAble's `hdDefines.h` (OpenHaptics 3.0, build 66; checked
//! against that header): `HHD`, `HDenum`, `HDerror` = unsigned int; `HDboolean` = unsigned char;
//! `HDulong` and `HDSchedulerHandle` = unsigned long; `HDErrorInfo` = { HDerror errorCode; int
//! internalErrorCode; HHD hHD }; `HD_DEFAULT_DEVICE` = NULL; the scheduler callback is
//! `HDCallbackCode (*)(void *)` returning `HD_CALLBACK_DONE` (0) or `HD_CALLBACK_CONTINUE` (1)
//! (hdScheduler.h).
//!
//! **The servo loop.** `hdScheduleAsynchronous` runs `servo_callback` on libHD's 1 kHz servo
//! thread. Each frame it reads the joint angles, gimbal angles, stylus position (mm → m) and
//! buttons between `hdBeginFrame` and `hdEndFrame`, writes the commanded force with
//! `hdSetDoublev(HD_CURRENT_FORCE)`, and checks `hdGetError` after every call. The state and the
//! force command cross between that thread and the rest of teletwin through atomics (a sequence
//! lock for the state): no lock is shared with the servo thread.
//!
//! **Safety.** The force is clamped in the callback itself to the device's nominal maximum
//! continuous force (queried at start), whatever the caller sends. It is zero while no command has
//! been given, after any HDAPI error in the frame, on an implausible sample (NaN or out-of-range
//! angles), from a device fault on (latched: the device is then reported as faulted), and when the
//! device is dropped: the drop zeroes the force, lets a frame apply it, stops the scheduler,
//! unschedules the callback, disables force output and the device.

use std::ffi::{c_char, c_ulong, c_void, CStr};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;

use libloading::Library;

use super::{clamp_force, Capabilities, DeviceState, HapticDevice, HapticError};

/// `HD_SUCCESS`.
pub const HD_SUCCESS: u32 = 0x0000;
/// `HD_DEVICE_FAULT`: errors 0x03xx are device errors.
pub const HD_DEVICE_FAULT: u32 = 0x0300;
/// `HD_CURRENT_BUTTONS`.
pub const HD_CURRENT_BUTTONS: u32 = 0x2000;
/// `HD_CURRENT_POSITION` (millimetres).
pub const HD_CURRENT_POSITION: u32 = 0x2050;
/// `HD_CURRENT_VELOCITY`.
pub const HD_CURRENT_VELOCITY: u32 = 0x2051;
/// `HD_CURRENT_TRANSFORM`.
pub const HD_CURRENT_TRANSFORM: u32 = 0x2052;
/// `HD_CURRENT_JOINT_ANGLES`.
pub const HD_CURRENT_JOINT_ANGLES: u32 = 0x2100;
/// `HD_CURRENT_GIMBAL_ANGLES`.
pub const HD_CURRENT_GIMBAL_ANGLES: u32 = 0x2150;
/// `HD_USABLE_WORKSPACE_DIMENSIONS` (millimetres: min x, y, z, max x, y, z).
pub const HD_USABLE_WORKSPACE_DIMENSIONS: u32 = 0x2551;
/// `HD_UPDATE_RATE` (Hz).
pub const HD_UPDATE_RATE: u32 = 0x2600;
/// `HD_NOMINAL_MAX_FORCE` (N).
pub const HD_NOMINAL_MAX_FORCE: u32 = 0x2603;
/// `HD_NOMINAL_MAX_CONTINUOUS_FORCE` (N).
pub const HD_NOMINAL_MAX_CONTINUOUS_FORCE: u32 = 0x2604;
/// `HD_CURRENT_FORCE` (N).
pub const HD_CURRENT_FORCE: u32 = 0x2700;
/// `HD_FORCE_OUTPUT`.
pub const HD_FORCE_OUTPUT: u32 = 0x4000;
/// `HD_CALLBACK_DONE`.
pub const HD_CALLBACK_DONE: u32 = 0;
/// `HD_CALLBACK_CONTINUE`.
pub const HD_CALLBACK_CONTINUE: u32 = 1;
/// `HD_DEFAULT_SCHEDULER_PRIORITY`: (USHRT_MAX + 0) / 2.
pub const HD_DEFAULT_SCHEDULER_PRIORITY: u16 = u16::MAX / 2;

/// `HDErrorInfo`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HdErrorInfo {
    /// The HD_ error code.
    pub error_code: u32,
    /// The device's internal error code.
    pub internal_error_code: i32,
    /// The device handle.
    pub hhd: u32,
}

type Callback = unsafe extern "C" fn(*mut c_void) -> u32;

/// The HDAPI functions teletwin calls, resolved from the library.
#[derive(Clone, Copy)]
struct Api {
    init_device: unsafe extern "C" fn(*const c_char) -> u32,
    disable_device: unsafe extern "C" fn(u32),
    get_current_device: unsafe extern "C" fn() -> u32,
    begin_frame: unsafe extern "C" fn(u32),
    end_frame: unsafe extern "C" fn(u32),
    enable: unsafe extern "C" fn(u32),
    disable: unsafe extern "C" fn(u32),
    get_doublev: unsafe extern "C" fn(u32, *mut f64),
    get_integerv: unsafe extern "C" fn(u32, *mut i32),
    set_doublev: unsafe extern "C" fn(u32, *const f64),
    get_error: unsafe extern "C" fn() -> HdErrorInfo,
    get_error_string: unsafe extern "C" fn(u32) -> *const c_char,
    start_scheduler: unsafe extern "C" fn(),
    stop_scheduler: unsafe extern "C" fn(),
    schedule_asynchronous: unsafe extern "C" fn(Callback, *mut c_void, u16) -> c_ulong,
    unschedule: unsafe extern "C" fn(c_ulong),
}

impl Api {
    fn load(lib: &Library, path: &Path) -> Result<Self, HapticError> {
        macro_rules! sym {
            ($name:literal) => {{
                // SAFETY: the symbol is looked up by its HDAPI name and given its HDAPI signature
                // (hdDefines.h / hd.h); the pointer is copied out and used only while `lib` stays
                // loaded, which `OpenHaptics` guarantees by owning it.
                let s = unsafe { lib.get(concat!($name, "\0").as_bytes()) };
                *s.map_err(|_| HapticError::Symbol {
                    path: path.to_path_buf(),
                    symbol: $name,
                })?
            }};
        }
        Ok(Api {
            init_device: sym!("hdInitDevice"),
            disable_device: sym!("hdDisableDevice"),
            get_current_device: sym!("hdGetCurrentDevice"),
            begin_frame: sym!("hdBeginFrame"),
            end_frame: sym!("hdEndFrame"),
            enable: sym!("hdEnable"),
            disable: sym!("hdDisable"),
            get_doublev: sym!("hdGetDoublev"),
            get_integerv: sym!("hdGetIntegerv"),
            set_doublev: sym!("hdSetDoublev"),
            get_error: sym!("hdGetError"),
            get_error_string: sym!("hdGetErrorString"),
            start_scheduler: sym!("hdStartScheduler"),
            stop_scheduler: sym!("hdStopScheduler"),
            schedule_asynchronous: sym!("hdScheduleAsynchronous"),
            unschedule: sym!("hdUnschedule"),
        })
    }

    /// hdGetError after `call`, as a Rust error.
    fn check(&self, call: &'static str) -> Result<(), HapticError> {
        // SAFETY: hdGetError and hdGetErrorString take no pointers we own; the string returned is
        // static in libHD and copied at once.
        let e = unsafe { (self.get_error)() };
        if e.error_code == HD_SUCCESS {
            return Ok(());
        }
        Err(HapticError::Hd {
            call,
            code: e.error_code,
            internal: e.internal_error_code,
            message: self.error_string(e.error_code),
        })
    }

    fn error_string(&self, code: u32) -> String {
        // SAFETY: see `check`.
        let p = unsafe { (self.get_error_string)(code) };
        if p.is_null() {
            return "no description".into();
        }
        // SAFETY: libHD returns a NUL-terminated static string.
        unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
    }
}

/// Number of f64 slots of a published state: joints 3, gimbal 3, position 3, frame 1.
const SLOTS: usize = 10;

/// What the servo callback shares with the rest of teletwin. Only atomics: the callback never
/// blocks.
struct Shared {
    api: Api,
    /// Sequence lock over `state` and `buttons`: odd while the callback writes.
    seq: AtomicU64,
    state: [AtomicU64; SLOTS],
    buttons: AtomicU32,
    /// The commanded force, f64 bits, already clamped by the caller and clamped again here.
    force: [AtomicU64; 3],
    limit_bits: AtomicU64,
    /// True from the first command on; until then the force is zero.
    commanded: AtomicBool,
    /// Force forced to zero (drop, fault).
    zero: AtomicBool,
    stop: AtomicBool,
    frames: AtomicU64,
    /// Frames whose force was zeroed because of an error or a bad sample.
    bad_frames: AtomicU64,
    /// Latched device fault: (code << 32) | internal code as u32; 0 if none.
    fault: AtomicU64,
    /// The last non-fatal HDAPI error seen in the callback, same packing.
    last_error: AtomicU64,
}

fn pack(e: &HdErrorInfo) -> u64 {
    ((e.error_code as u64) << 32) | (e.internal_error_code as u32 as u64)
}

fn unpack(v: u64) -> (u32, i32) {
    ((v >> 32) as u32, v as u32 as i32)
}

fn plausible(a: &[f64; 3]) -> bool {
    a.iter()
        .all(|v| v.is_finite() && v.abs() <= std::f64::consts::TAU)
}

/// The servo-loop callback run by libHD's scheduler at 1 kHz (see the module docs).
///
/// # Safety
/// `data` must point to the `Shared` of a live `OpenHaptics`, which keeps it alive until the
/// scheduler has stopped and the callback is unscheduled.
unsafe extern "C" fn servo_callback(data: *mut c_void) -> u32 {
    // SAFETY: guaranteed by the caller (OpenHaptics::open passes its Arc<Shared>'s pointer and
    // stops the scheduler before dropping it).
    let sh = unsafe { &*(data as *const Shared) };
    if sh.stop.load(Ordering::Acquire) {
        return HD_CALLBACK_DONE;
    }
    let api = &sh.api;
    let mut failed = false;
    // Record an error of the frame: device errors (0x03xx) latch the fault.
    let note = |e: HdErrorInfo| -> bool {
        if e.error_code == HD_SUCCESS {
            return false;
        }
        if e.error_code & 0xff00 == HD_DEVICE_FAULT {
            sh.fault.store(pack(&e), Ordering::Release);
        } else {
            sh.last_error.store(pack(&e), Ordering::Release);
        }
        true
    };
    let (mut q, mut g, mut p) = ([0.0f64; 3], [0.0f64; 3], [0.0f64; 3]);
    let mut buttons: i32 = 0;
    // SAFETY: HDAPI calls with pointers to local arrays of the sizes HDAPI writes (3 doubles for
    // angles and position, one int for the buttons), on the servo thread inside a frame.
    unsafe {
        let h = (api.get_current_device)();
        failed |= note((api.get_error)());
        (api.begin_frame)(h);
        failed |= note((api.get_error)());
        (api.get_doublev)(HD_CURRENT_JOINT_ANGLES, q.as_mut_ptr());
        failed |= note((api.get_error)());
        (api.get_doublev)(HD_CURRENT_GIMBAL_ANGLES, g.as_mut_ptr());
        failed |= note((api.get_error)());
        (api.get_doublev)(HD_CURRENT_POSITION, p.as_mut_ptr());
        failed |= note((api.get_error)());
        (api.get_integerv)(HD_CURRENT_BUTTONS, &mut buttons);
        failed |= note((api.get_error)());
        let good = plausible(&q) && plausible(&g) && p.iter().all(|v| v.is_finite());
        let off = failed
            || !good
            || sh.zero.load(Ordering::Acquire)
            || sh.fault.load(Ordering::Acquire) != 0
            || !sh.commanded.load(Ordering::Acquire);
        let force = if off {
            [0.0; 3]
        } else {
            let f = [
                f64::from_bits(sh.force[0].load(Ordering::Acquire)),
                f64::from_bits(sh.force[1].load(Ordering::Acquire)),
                f64::from_bits(sh.force[2].load(Ordering::Acquire)),
            ];
            clamp_force(f, f64::from_bits(sh.limit_bits.load(Ordering::Acquire)))
        };
        if failed || !good {
            sh.bad_frames.fetch_add(1, Ordering::AcqRel);
        }
        (api.set_doublev)(HD_CURRENT_FORCE, force.as_ptr());
        // Errors from here on are recorded (a device fault latches, zeroing the next frames).
        note((api.get_error)());
        (api.end_frame)(h);
        note((api.get_error)());
    }
    // Publish the state under the sequence lock.
    let frame = sh.frames.fetch_add(1, Ordering::AcqRel) + 1;
    sh.seq.fetch_add(1, Ordering::AcqRel);
    let vals = [
        q[0],
        q[1],
        q[2],
        g[0],
        g[1],
        g[2],
        p[0] / 1000.0,
        p[1] / 1000.0,
        p[2] / 1000.0,
        frame as f64,
    ];
    for (slot, v) in sh.state.iter().zip(vals) {
        slot.store(v.to_bits(), Ordering::Release);
    }
    sh.buttons.store(buttons as u32, Ordering::Release);
    sh.seq.fetch_add(1, Ordering::AcqRel);
    HD_CALLBACK_CONTINUE
}

/// Health of the servo loop, for `teletwin haptics` and logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoHealth {
    /// Frames the callback has run.
    pub frames: u64,
    /// Frames whose force was zeroed by an error or an implausible sample.
    pub bad_frames: u64,
    /// The latched device fault (code, internal), if any.
    pub fault: Option<(u32, i32)>,
    /// The last non-fatal HDAPI error (code, internal), if any.
    pub last_error: Option<(u32, i32)>,
}

/// A Phantom Omni through libHD (see the module docs).
pub struct OpenHaptics {
    shared: Arc<Shared>,
    hhd: u32,
    handle: c_ulong,
    caps: Capabilities,
    update_rate: f64,
    /// Loop time of the last read that saw a new servo frame, and that frame.
    last_frame: (f64, u64),
    /// A read that sees no new frame for this long reports the device stalled, seconds.
    pub stall_s: f64,
    // Declared last: dropped after `Drop::drop` has stopped the scheduler.
    _lib: Library,
}

impl OpenHaptics {
    /// The library path from `configured`, or else the `TELETWIN_LIBHD` environment variable.
    pub fn library_path(configured: Option<&Path>) -> Result<PathBuf, HapticError> {
        match configured {
            Some(p) => Ok(p.to_path_buf()),
            None => std::env::var_os("TELETWIN_LIBHD")
                .map(PathBuf::from)
                .ok_or(HapticError::NoLibrary),
        }
    }

    /// Load libHD from `path`, initialise the default device, enable force output, query its
    /// capabilities, schedule the servo callback and start the scheduler.
    pub fn open(path: &Path) -> Result<Self, HapticError> {
        // SAFETY: loading a shared library runs its initialisers; the path is the operator's
        // configured libHD.
        let lib = unsafe { Library::new(path) }.map_err(|e| HapticError::Load {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let api = Api::load(&lib, path)?;
        // SAFETY: HD_DEFAULT_DEVICE is NULL; hdInitDevice takes no other pointer.
        let hhd = unsafe { (api.init_device)(std::ptr::null()) };
        api.check("hdInitDevice")?;
        // From here on, a failure must give the device back.
        let fail = |e: HapticError| {
            // SAFETY: plain HDAPI calls on the handle hdInitDevice returned.
            unsafe {
                (api.disable)(HD_FORCE_OUTPUT);
                (api.disable_device)(hhd);
            }
            e
        };
        // SAFETY: plain HDAPI call.
        unsafe { (api.enable)(HD_FORCE_OUTPUT) };
        api.check("hdEnable(HD_FORCE_OUTPUT)").map_err(fail)?;
        let mut max_force = 0.0f64;
        let mut max_cont = 0.0f64;
        let mut ws = [0.0f64; 6];
        let mut rate: i32 = 0;
        // SAFETY: each query writes the number of values HDAPI documents for it (1, 1, 6, 1).
        unsafe { (api.get_doublev)(HD_NOMINAL_MAX_FORCE, &mut max_force) };
        api.check("hdGetDoublev(HD_NOMINAL_MAX_FORCE)")
            .map_err(fail)?;
        unsafe { (api.get_doublev)(HD_NOMINAL_MAX_CONTINUOUS_FORCE, &mut max_cont) };
        api.check("hdGetDoublev(HD_NOMINAL_MAX_CONTINUOUS_FORCE)")
            .map_err(fail)?;
        unsafe { (api.get_doublev)(HD_USABLE_WORKSPACE_DIMENSIONS, ws.as_mut_ptr()) };
        api.check("hdGetDoublev(HD_USABLE_WORKSPACE_DIMENSIONS)")
            .map_err(fail)?;
        unsafe { (api.get_integerv)(HD_UPDATE_RATE, &mut rate) };
        api.check("hdGetIntegerv(HD_UPDATE_RATE)").map_err(fail)?;
        if !(max_cont.is_finite() && max_cont > 0.0) {
            return Err(fail(HapticError::Hd {
                call: "hdGetDoublev(HD_NOMINAL_MAX_CONTINUOUS_FORCE)",
                code: HD_SUCCESS,
                internal: 0,
                message: format!("implausible continuous force limit {max_cont} N"),
            }));
        }
        let caps = Capabilities {
            max_force_n: max_force,
            max_continuous_force_n: max_cont,
            workspace_m: ws.map(|v| v / 1000.0),
            force_output: true,
        };
        let shared = Arc::new(Shared {
            api,
            seq: AtomicU64::new(0),
            state: Default::default(),
            buttons: AtomicU32::new(0),
            force: Default::default(),
            limit_bits: AtomicU64::new(max_cont.to_bits()),
            commanded: AtomicBool::new(false),
            zero: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            frames: AtomicU64::new(0),
            bad_frames: AtomicU64::new(0),
            fault: AtomicU64::new(0),
            last_error: AtomicU64::new(0),
        });
        let data = Arc::as_ptr(&shared) as *mut c_void;
        // SAFETY: `data` points to `shared`, which this OpenHaptics owns and keeps alive until
        // Drop has stopped the scheduler and unscheduled the callback.
        let handle = unsafe {
            (api.schedule_asynchronous)(servo_callback, data, HD_DEFAULT_SCHEDULER_PRIORITY)
        };
        api.check("hdScheduleAsynchronous").map_err(fail)?;
        // SAFETY: plain HDAPI call.
        unsafe { (api.start_scheduler)() };
        if let Err(e) = api.check("hdStartScheduler") {
            // SAFETY: the callback is ours; unscheduling it before `shared` can be dropped.
            unsafe { (api.unschedule)(handle) };
            return Err(fail(e));
        }
        Ok(OpenHaptics {
            shared,
            hhd,
            handle,
            caps,
            update_rate: if rate > 0 { rate as f64 } else { 1000.0 },
            last_frame: (f64::NEG_INFINITY, 0),
            stall_s: 0.1,
            _lib: lib,
        })
    }

    /// The servo loop's health.
    pub fn health(&self) -> ServoHealth {
        let f = self.shared.fault.load(Ordering::Acquire);
        let e = self.shared.last_error.load(Ordering::Acquire);
        ServoHealth {
            frames: self.shared.frames.load(Ordering::Acquire),
            bad_frames: self.shared.bad_frames.load(Ordering::Acquire),
            fault: (f != 0).then(|| unpack(f)),
            last_error: (e != 0).then(|| unpack(e)),
        }
    }

    fn snapshot(&self) -> ([f64; SLOTS], u32) {
        loop {
            let s0 = self.shared.seq.load(Ordering::Acquire);
            if s0 % 2 == 1 {
                std::hint::spin_loop();
                continue;
            }
            let mut v = [0.0; SLOTS];
            for (out, slot) in v.iter_mut().zip(&self.shared.state) {
                *out = f64::from_bits(slot.load(Ordering::Acquire));
            }
            let b = self.shared.buttons.load(Ordering::Acquire);
            if self.shared.seq.load(Ordering::Acquire) == s0 {
                return (v, b);
            }
        }
    }
}

impl HapticDevice for OpenHaptics {
    fn name(&self) -> &str {
        "omni"
    }

    fn capabilities(&self) -> Capabilities {
        self.caps
    }

    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        let f = self.shared.fault.load(Ordering::Acquire);
        if f != 0 {
            let (code, internal) = unpack(f);
            return Err(HapticError::Hd {
                call: "servo loop",
                code,
                internal,
                message: self.shared.api.error_string(code),
            });
        }
        let (v, buttons) = self.snapshot();
        let frame = v[9] as u64;
        if frame != self.last_frame.1 || self.last_frame.0 == f64::NEG_INFINITY {
            self.last_frame = (now, frame);
        } else if now - self.last_frame.0 > self.stall_s {
            return Err(HapticError::Stalled(format!(
                "no servo frame for {:.0} ms (last frame {frame})",
                (now - self.last_frame.0) * 1e3
            )));
        }
        Ok(DeviceState {
            t: now,
            device_t: frame as f64 / self.update_rate,
            joints: [v[0], v[1], v[2]],
            gimbal: [v[3], v[4], v[5]],
            stylus_m: [v[6], v[7], v[8]],
            buttons,
        })
    }

    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        let f = clamp_force(force_n, self.caps.max_continuous_force_n);
        for (slot, v) in self.shared.force.iter().zip(f) {
            slot.store(v.to_bits(), Ordering::Release);
        }
        self.shared.commanded.store(true, Ordering::Release);
        Ok(())
    }

    fn zero_force(&mut self) {
        for slot in &self.shared.force {
            slot.store(0f64.to_bits(), Ordering::Release);
        }
    }
}

impl Drop for OpenHaptics {
    fn drop(&mut self) {
        let sh = &self.shared;
        sh.zero.store(true, Ordering::Release);
        // Let the servo thread apply the zero force (at most ~50 ms, in case it is stalled).
        let start = sh.frames.load(Ordering::Acquire);
        let t0 = std::time::Instant::now();
        while sh.frames.load(Ordering::Acquire) < start + 2
            && t0.elapsed() < std::time::Duration::from_millis(50)
        {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        sh.stop.store(true, Ordering::Release);
        let api = sh.api;
        // SAFETY: plain HDAPI calls on our device and our callback handle; after
        // hdStopScheduler returns the callback no longer runs, so `shared` may be dropped.
        unsafe {
            (api.stop_scheduler)();
            (api.unschedule)(self.handle);
            (api.disable)(HD_FORCE_OUTPUT);
            (api.disable_device)(self.hhd);
        }
        let _ = api.check("shutdown");
    }
}
