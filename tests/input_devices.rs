//! The gamepad and the 3D mouse at their device boundaries.
//!
//! The 3D mouse is read from the kernel's event interface: here a named pipe stands in for its
//! `/dev/input/eventN`, fed `struct input_event` records as the kernel writes them (built from
//! libc's definition of the struct, not from teletwin's decoder), through the same open, reader
//! thread and device as a real puck. The gamepad is read through gilrs, which needs a real
//! evdev node: on a machine with none, the real discovery path is run to its clear error and the
//! mapping is tested with injected events (the crate's unit tests).

use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use teletwin::haptics::spacemouse::{SpaceMouseConfig, SpaceMouseDevice};
use teletwin::haptics::HapticDevice;

const EV_SYN: u16 = 0;
const EV_KEY: u16 = 1;
const EV_REL: u16 = 2;
const BTN_0: u16 = 0x100;

/// One `struct input_event`'s bytes, as the kernel writes them.
fn event(kind: u16, code: u16, value: i32) -> Vec<u8> {
    let e = libc::input_event {
        time: libc::timeval {
            tv_sec: 0,
            tv_usec: 0,
        },
        type_: kind,
        code,
        value,
    };
    // SAFETY: the bytes of a plain C struct, read while it lives.
    unsafe {
        std::slice::from_raw_parts(
            (&e as *const libc::input_event).cast::<u8>(),
            std::mem::size_of::<libc::input_event>(),
        )
    }
    .to_vec()
}

fn fifo(dir: &Path) -> std::path::PathBuf {
    let path = dir.join("event-stand-in");
    let c = std::ffi::CString::new(path.to_str().expect("utf-8 temp path")).unwrap();
    // SAFETY: a valid NUL-terminated path.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
    path
}

/// The puck pushed right (relative axis X at +350, repeated every 8 ms as a SpaceNavigator
/// does) for `push`, then let go (silent, as the kernel passes on no zero), the left button
/// clicked, and the device closed.
fn puck(path: std::path::PathBuf, push: Duration) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let mut w = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
        let t0 = Instant::now();
        while t0.elapsed() < push {
            let mut report = event(EV_REL, 0, 350);
            report.extend(event(EV_SYN, 0, 0));
            w.write_all(&report).unwrap();
            std::thread::sleep(Duration::from_millis(8));
        }
        std::thread::sleep(Duration::from_millis(300));
        for v in [1, 0] {
            let mut b = event(EV_KEY, BTN_0, v);
            b.extend(event(EV_SYN, 0, 0));
            w.write_all(&b).unwrap();
        }
        std::thread::sleep(Duration::from_millis(300));
    })
}

#[test]
fn a_3d_mouse_at_its_event_node_moves_the_stylus_holds_when_let_go_and_fails_when_unplugged() {
    let dir = tempfile::tempdir().unwrap();
    let path = fifo(dir.path());
    let writer = puck(path.clone(), Duration::from_millis(400));
    let mut d =
        SpaceMouseDevice::open(Some(&path), SpaceMouseConfig::default(), [0.0, 0.8, 0.0]).unwrap();
    assert!(d.name().contains("3D mouse"), "{}", d.name());
    let t0 = Instant::now();
    let mut states = Vec::new();
    let failed = loop {
        match d.read(t0.elapsed().as_secs_f64()) {
            Ok(s) => states.push(s),
            Err(e) => break e.to_string(),
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "the device never closed"
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    writer.join().unwrap();
    assert!(
        failed.contains("3D mouse") && failed.contains("closed"),
        "{failed}"
    );
    let x0 = states[0].stylus_m[0];
    let max_x = states
        .iter()
        .map(|s| s.stylus_m[0])
        .fold(f64::MIN, f64::max);
    // 0.4 s at full deflection is 4 cm at 0.1 m/s; a busy machine reads less of it.
    assert!(max_x - x0 > 0.015, "moved {:.4} m", max_x - x0);
    assert!(max_x - x0 < 0.05, "moved {:.4} m", max_x - x0);
    // Let go: the last 200 ms before the click hold still (the relative axis went quiet).
    let last = states.last().unwrap();
    let quiet: Vec<_> = states
        .iter()
        .filter(|s| s.t > last.t - 0.45 && s.t < last.t - 0.35)
        .collect();
    assert!(!quiet.is_empty());
    for s in &quiet {
        assert!(
            (s.stylus_m[0] - last.stylus_m[0]).abs() < 1e-9,
            "{s:?} vs {last:?}"
        );
    }
    // The click closed the gripper; the y and z stayed put (pushed right only).
    assert_eq!(last.buttons, 1);
    assert!(
        (last.stylus_m[1] - states[0].stylus_m[1]).abs() < 2e-3,
        "{last:?}"
    );
    let c = d.input().counts();
    assert!(c.reports >= 20 && c.events >= 2 * c.reports, "{c:?}");
}

#[test]
fn the_recorder_command_takes_a_3d_mouse_and_writes_its_trace() {
    let dir = tempfile::tempdir().unwrap();
    let path = fifo(dir.path());
    let trace = dir.path().join("trace.csv");
    let writer = puck(path.clone(), Duration::from_millis(300));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .args(["haptics", "--duration", "0.6", "--record"])
        .arg(&trace)
        .arg("--device")
        .arg(format!("spacemouse:{}", path.display()))
        .output()
        .unwrap();
    let _ = writer.join();
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    assert!(
        text.contains("3D mouse") && text.contains("no force output"),
        "{text}"
    );
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(&trace)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert!(rows.len() > 100, "{} rows", rows.len());
    let x = |r: &Vec<f64>| r[4];
    assert!(
        x(rows.last().unwrap()) - x(&rows[0]) > 0.01,
        "{:?} → {:?}",
        rows[0],
        rows.last()
    );
}

#[test]
fn a_missing_or_unreadable_3d_mouse_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let e = SpaceMouseDevice::open(
        Some(&dir.path().join("event99")),
        SpaceMouseConfig::default(),
        [0.0; 3],
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("3D mouse") && e.contains("event99"), "{e}");
    // Discovery: this machine's input devices searched, the way out named.
    if let Err(e) = SpaceMouseDevice::open(None, SpaceMouseConfig::default(), [0.0; 3]) {
        let e = e.to_string();
        assert!(
            e.contains("no 3D mouse") && e.contains("spacemouse:"),
            "{e}"
        );
    } else {
        eprintln!("a 3D mouse is connected here: discovery found it");
    }
}

#[test]
fn gilrs_starts_and_says_clearly_when_no_gamepad_is_there() {
    use teletwin::haptics::gamepad::{GamepadDevice, PadConfig};
    match GamepadDevice::open(None, PadConfig::default(), [0.0, 0.8, 0.0]) {
        Err(e) => {
            let e = e.to_string();
            assert!(
                e.contains("no gamepad is connected") && e.contains("/dev/input"),
                "{e}"
            );
            eprintln!("no gamepad here: gilrs's discovery run to its error; the mapping is tested with injected events");
            // A name asked for that no pad has says so too.
            let e = GamepadDevice::open(Some("no such pad"), PadConfig::default(), [0.0; 3])
                .err()
                .unwrap()
                .to_string();
            assert!(e.contains("`no such pad`"), "{e}");
        }
        Ok(d) => eprintln!(
            "a gamepad is connected here ({}): skipping the no-pad check",
            d.name()
        ),
    }
}

#[test]
fn the_input_bench_times_every_devices_input_to_the_device_read() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["bench", "input", "--frames", "40"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    for row in [
        "| page input → device read (WebSocket on loopback, 1 kHz reads) | 40 |",
        "| 3D mouse event → device read (evdev records through a pipe, 1 kHz reads) | 40 |",
        "| gamepad event → device read (from gilrs's hand-off, 1 kHz reads) | 40 |",
    ] {
        assert!(text.contains(row), "{row}\n{text}");
    }
    assert!(text.contains("0 inputs unseen within 1 s"), "{text}");
}

#[test]
fn the_command_line_says_why_a_gamepad_cannot_be_opened() {
    use teletwin::haptics::gamepad::{GamepadDevice, PadConfig};
    if GamepadDevice::open(None, PadConfig::default(), [0.0; 3]).is_ok() {
        eprintln!("a gamepad is connected here: skipping");
        return;
    }
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "haptics",
            "--device",
            "gamepad:cartesian",
            "--duration",
            "0.2",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("no gamepad is connected"), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}
