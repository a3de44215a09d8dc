//! The OpenHaptics backend against a stand-in libHD with the same C ABI (tests/hd_stub/hd_stub.c,
//! built by build.rs): angles and buttons arrive, capabilities are queried, forces are clamped
//! and zeroed on errors, faults and bad samples, HDAPI errors are mapped, and the scheduler stops
//! cleanly with force output off. The stand-in keeps global state, so everything runs in one test,
//! in order.

use std::path::Path;
use std::thread::sleep;
use std::time::{Duration, Instant};

mod common;

use common::{Controls, STUB, STUB_INCOMPLETE};
use teletwin::filters::omni;
use teletwin::haptics::openhaptics::OpenHaptics;
use teletwin::haptics::{ForceClamp, HapticDevice, HapticError};

fn norm(f: [f64; 3]) -> f64 {
    (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt()
}

fn now(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64()
}

#[test]
fn openhaptics_backend_against_the_stand_in_libhd() {
    let c = Controls::load();
    let t0 = Instant::now();

    // --- Opening, capabilities, angles, buttons.
    let mut dev = ForceClamp::new(OpenHaptics::open(Path::new(STUB)).unwrap());
    let caps = dev.capabilities();
    assert_eq!((caps.max_force_n, caps.max_continuous_force_n), (3.3, 0.88));
    assert_eq!(caps.workspace_m, [-0.08, -0.06, -0.035, 0.08, 0.06, 0.035]);
    assert!(unsafe { (c.force_enabled)() } == 1 && unsafe { (c.running)() } == 1);
    c.wait_frames(30);
    let s = dev.read(now(t0)).unwrap();
    assert!(s.device_t > 0.02, "servo frames did not run: {s:?}");
    // The angles are the stand-in's path at one of its recent frames.
    let f = c.frames();
    let on_path = (f - 20..=f).any(|k| {
        let mut q = [0.0; 3];
        unsafe { (c.path)(k as f64 / 1000.0, q.as_mut_ptr()) };
        (0..3).all(|i| (q[i] - s.joints[i]).abs() < 1e-12)
    });
    assert!(on_path, "{:?} is not on the stand-in's path", s.joints);
    // The position arrives in metres, consistent with the Omni's kinematics.
    let fk = omni::forward_kinematics(&s.joints);
    for i in 0..3 {
        assert!(
            (fk[i] - s.stylus_m[i]).abs() < 1e-12,
            "{fk:?} vs {:?}",
            s.stylus_m
        );
    }
    assert_eq!(s.gimbal, [0.1, -0.2, 0.3]);
    unsafe { (c.set_buttons)(2) };
    c.wait_frames(3);
    assert_eq!(dev.read(now(t0)).unwrap().buttons, 2);
    unsafe { (c.set_buttons)(0) };

    // --- Forces: zero until commanded, clamped to the continuous maximum.
    assert_eq!(c.last_force(), [0.0; 3]);
    dev.command_force([0.3, 0.0, 0.0]).unwrap();
    c.wait_frames(3);
    assert_eq!(c.last_force(), [0.3, 0.0, 0.0]);
    dev.command_force([5.0, 0.0, -5.0]).unwrap();
    c.wait_frames(3);
    let f = c.last_force();
    assert!(
        (norm(f) - 0.88).abs() < 1e-9 && f[0] > 0.0 && f[2] < 0.0,
        "{f:?}"
    );
    assert!(unsafe { (c.max_force)() } <= 0.88 + 1e-9);

    // --- A function error in a frame: mapped, recorded, that frame's force zeroed.
    unsafe { (c.fail_next)(0x0100, 7) };
    c.wait_frames(3);
    let h = dev.inner().health();
    assert_eq!(h.last_error, Some((0x0100, 7)));
    assert!(h.bad_frames >= 1);
    assert!(h.fault.is_none());
    assert!(
        dev.read(now(t0)).is_ok(),
        "a transient error does not fault the device"
    );

    // --- A bad sample (NaN angles): reported, force zero while it lasts.
    unsafe { (c.set_nan)(1) };
    c.wait_frames(3);
    assert!(matches!(
        dev.read(now(t0)),
        Err(HapticError::BadSample { .. })
    ));
    assert_eq!(c.last_force(), [0.0; 3]);
    unsafe { (c.set_nan)(0) };
    dev.command_force([0.2, 0.0, 0.0]).unwrap();
    c.wait_frames(3);
    assert_eq!(c.last_force(), [0.2, 0.0, 0.0]);

    // --- A device fault: latched, reported with its code and text, force zero from then on.
    unsafe { (c.fault_at_frame)(c.frames() + 5) };
    c.wait_frames(10);
    match dev.read(now(t0)) {
        Err(HapticError::Hd {
            code,
            internal,
            message,
            ..
        }) => {
            assert_eq!(
                (code, internal, message.as_str()),
                (0x0300, 42, "Device fault")
            );
        }
        other => panic!("expected the device fault, got {other:?}"),
    }
    dev.command_force([0.5, 0.0, 0.0]).unwrap();
    c.wait_frames(3);
    assert_eq!(
        c.last_force(),
        [0.0; 3],
        "force output after a device fault"
    );
    unsafe { (c.fault_at_frame)(-1) };

    // --- Drop: force zeroed, scheduler stopped, callback unscheduled, force output off.
    drop(dev);
    assert_eq!(c.last_force(), [0.0; 3]);
    assert_eq!(unsafe { (c.running)() }, 0);
    assert_eq!(unsafe { (c.active)() }, 0);
    assert_eq!(unsafe { (c.force_enabled)() }, 0);

    // --- A stalled device (scheduler stopped behind our back) is reported, not waited for.
    let mut dev = OpenHaptics::open(Path::new(STUB)).unwrap();
    dev.stall_s = 0.05;
    let t1 = Instant::now();
    c.wait_frames(3);
    dev.read(now(t1)).unwrap();
    // hdStopScheduler from outside: no more frames.
    let stop: libloading::Symbol<unsafe extern "C" fn()> =
        unsafe { c._lib.get(b"hdStopScheduler\0").unwrap() };
    unsafe { stop() };
    sleep(Duration::from_millis(100));
    assert!(matches!(dev.read(now(t1)), Err(HapticError::Stalled(_))));
    drop(dev);

    // --- Errors at start-up name the call.
    unsafe { (c.fail_next)(0x0302, 3) };
    let e = OpenHaptics::open(Path::new(STUB))
        .err()
        .unwrap()
        .to_string();
    assert_eq!(
        e,
        "hdInitDevice: HDAPI error 0x0302 (Communication error), internal code 3"
    );
    assert_eq!(unsafe { (c.force_enabled)() }, 0);

    // --- A library without a needed symbol, and no library at all.
    let e = OpenHaptics::open(Path::new(STUB_INCOMPLETE))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.ends_with("lacks the HDAPI function `hdScheduleAsynchronous`"),
        "{e}"
    );
    let e = OpenHaptics::open(Path::new("/nonexistent/libHD.so"))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.starts_with("cannot load the OpenHaptics library /nonexistent/libHD.so"),
        "{e}"
    );
    if std::env::var_os("TELETWIN_LIBHD").is_none() {
        let e = OpenHaptics::library_path(None).unwrap_err().to_string();
        assert!(
            e.contains("install OpenHaptics") && e.contains("TELETWIN_LIBHD"),
            "{e}"
        );
    }
}
