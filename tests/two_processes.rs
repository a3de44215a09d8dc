//! `teletwin remote` and `teletwin operator` as two processes over loopback UDP: the operator
//! shows the rendered twin, the remote applies the operator's control, and the saved stream is
//! standard HEVC that FFmpeg's own tools read.

mod common;

use std::process::{Command, Stdio};

/// What a process printed on its standard output.
fn stdout(o: &std::process::Output) -> String {
    String::from_utf8_lossy(&o.stdout).to_string()
}

fn number_after(text: &str, before: &str) -> f64 {
    let i = text
        .find(before)
        .unwrap_or_else(|| panic!("no `{before}` in {text}"));
    text[i + before.len()..]
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

/// Start `teletwin remote` on `addr` with the key file `key` and `args` (then `last`, a path),
/// its output piped, and wait until it has written the key (it does before it listens).
fn spawn_remote(
    addr: &str,
    key: &std::path::Path,
    args: &[&str],
    last: Option<&std::path::Path>,
) -> std::process::Child {
    let mut c = Command::new(env!("CARGO_BIN_EXE_teletwin"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["remote", "--listen", addr])
        .arg("--key-file")
        .arg(key)
        .args(args);
    if let Some(p) = last {
        c.arg(p);
    }
    let child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    common::wait_until("the remote's key file", || key.exists());
    child
}

/// Stop a live process with Ctrl-C (SIGINT) and take its output: the sites run until told, so
/// that a loaded machine's slow start never finds one of them already gone.
fn interrupt(child: std::process::Child) -> std::process::Output {
    let ok = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    child.wait_with_output().unwrap()
}

#[test]
fn remote_and_operator_stream_to_each_other_over_loopback() {
    let dir = tempfile::tempdir().unwrap();
    let key = dir.path().join("session.key");
    let video = dir.path().join("remote.hevc");
    let frame = dir.path().join("last.png");
    let addr = format!("127.0.0.1:{}", common::free_udp_port());
    let bin = env!("CARGO_BIN_EXE_teletwin");
    let remote = spawn_remote(
        &addr,
        &key,
        &["--duration", "300", "--save-video"],
        Some(&video),
    );
    let op = Command::new(bin)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["operator", "--connect", &addr, "--duration", "4"])
        .args(["--filter", "lkf", "--latency-ms", "0"])
        .arg("--key-file")
        .arg(&key)
        .arg("--save-frame")
        .arg(&frame)
        .output()
        .unwrap();
    let remote = interrupt(remote);
    let (op_out, remote_out) = (stdout(&op), stdout(&remote));
    assert!(
        op.status.success(),
        "{op_out}{}",
        String::from_utf8_lossy(&op.stderr)
    );
    assert!(
        remote.status.success(),
        "{remote_out}{}",
        String::from_utf8_lossy(&remote.stderr)
    );
    println!("{remote_out}\n{op_out}");
    // Video flowed, and (nearly) every frame the remote sent was shown: counted, not timed, so
    // that a loaded machine, whose remote sends fewer frames in the operator's 4 s, passes too.
    let shown = number_after(&op_out, "s, ");
    let sent = number_after(&remote_out, "), ");
    assert!(shown >= 10.0, "{op_out}");
    assert!(
        shown >= 0.8 * sent - 5.0,
        "{shown} frames shown of {sent} sent\n{remote_out}\n{op_out}"
    );
    let applied = number_after(&remote_out, "kbit/s, ");
    assert!(applied >= 10.0, "{remote_out}");
    // Both sockets' receive buffers and the kernel's drops at them are reported (the buffer
    // asked for is 4 MiB; the kernel grants at most net.core.rmem_max, doubled).
    for (site, out) in [("remote", &remote_out), ("operator", &op_out)] {
        let buffer = number_after(out, &format!("{site}: receive buffer "));
        assert!(buffer >= 200.0, "{out}");
        assert!(out.contains("datagrams dropped by the kernel"), "{out}");
    }
    // Measured and plausible: how long it is depends on the machine's load (the guide reports
    // it measured on a quiet machine).
    let g2g = number_after(&op_out, "glass-to-glass median ");
    assert!(
        g2g > 0.0 && g2g < 1000.0,
        "loopback glass-to-glass {g2g} ms"
    );
    assert!(frame.exists());
    // The saved stream: HEVC, 640×480, every frame the remote sent.
    let probe = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-show_entries"])
        .arg("stream=codec_name,width,height,nb_read_frames")
        .args(["-of", "csv=p=0"])
        .arg(&video)
        .output()
        .expect("ffprobe (scripts/setup.sh installs ffmpeg)");
    let p = String::from_utf8_lossy(&probe.stdout);
    let fields: Vec<&str> = p.trim().split(',').collect();
    assert_eq!(&fields[..3], ["hevc", "640", "480"], "{p}");
    let read: f64 = fields[3].parse().unwrap();
    assert_eq!(read, sent, "ffprobe read {read} frames of {sent}");
}

/// `teletwin operator` in state mode for 7 s against `addr` with the key file `key`.
fn state_only_operator(addr: &str, key: &std::path::Path) -> std::process::Output {
    live_operator(addr, key, "7").wait_with_output().unwrap()
}

#[test]
fn an_operator_with_another_key_is_told_so_and_the_remote_counts_it() {
    let dir = tempfile::tempdir().unwrap();
    let (key, other) = (dir.path().join("remote.key"), dir.path().join("other.key"));
    std::fs::write(&other, format!("{}\n", "ab".repeat(32))).unwrap();
    let addr = format!("127.0.0.1:{}", common::free_udp_port());
    let remote = spawn_remote(&addr, &key, &["--duration", "300", "--state-only"], None);
    let op = state_only_operator(&addr, &other);
    let err = String::from_utf8_lossy(&op.stderr).to_string();
    assert!(!op.status.success());
    assert!(
        err.contains("the remote did not answer with this session key"),
        "{err}"
    );
    let remote = interrupt(remote);
    let out = String::from_utf8_lossy(&remote.stdout).to_string();
    assert!(remote.status.success(), "{out}");
    // Every hello the operator sent (7 in 5 s: after 0.25, 0.5, then every 1 s) failed
    // authentication, counted by reason and source; the remote answered none and never took the
    // operator as its peer.
    assert!(number_after(&out, "controls applied, ") >= 6.0, "{out}");
    assert!(out.contains("by reason: auth "), "{out}");
    assert!(out.contains(" 0 controls applied"), "{out}");
    assert!(
        out.contains("sessions established 0 (hellos answered 0)"),
        "{out}"
    );
}

#[test]
fn an_operator_whose_remote_is_not_running_is_told_so() {
    let dir = tempfile::tempdir().unwrap();
    let key = dir.path().join("k");
    std::fs::write(&key, format!("{}\n", "cd".repeat(32))).unwrap();
    let addr = format!("127.0.0.1:{}", common::free_udp_port());
    let op = state_only_operator(&addr, &key);
    let err = String::from_utf8_lossy(&op.stderr).to_string();
    assert!(!op.status.success());
    assert!(
        err.contains("nothing listens at the remote's address"),
        "{err}"
    );
}

#[test]
fn an_operator_without_the_key_file_is_told_what_to_do() {
    let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "operator",
            "--key-file",
            "/nonexistent/teletwin.key",
            "--duration",
            "1",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("remote site creates it"), "{e}");
}

#[test]
fn a_live_session_stops_cleanly_on_ctrl_c_with_its_recording_flushed() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("session.csv");
    let child = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "run",
            "--latency-ms",
            "200",
            "--filter",
            "adaptive",
            "--duration",
            "600",
        ])
        .arg("--record")
        .arg(&rec)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Interrupted once it has recorded more than a second of the device (the recording is
    // buffered, so the file grows in steps), however long a loaded machine took to start it.
    let lines = || std::fs::read_to_string(&rec).map_or(0, |t| t.lines().count());
    common::wait_until("a second of recording", || lines() > 1100);
    let t0 = std::time::Instant::now();
    let out = interrupt(child);
    // Promptly: within a minute of the 10-minute session's start, not at its end.
    assert!(t0.elapsed().as_secs() < 60, "it stopped promptly");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("operator:") && text.contains("recorded the device"),
        "{text}"
    );
    // The recording is whole: a header and a line per tick, the last one complete.
    let csv = std::fs::read_to_string(&rec).unwrap();
    assert!(csv.starts_with("t,q1,q2,q3,x,y,z,buttons\n"));
    assert!(csv.lines().count() > 1000, "{} lines", csv.lines().count());
    assert!(csv.ends_with('\n'));
    let trace = teletwin::trace::load(&rec, teletwin::trace::TraceFormat::Csv, &Default::default());
    assert!(trace.is_ok(), "{:?}", trace.err());
}

/// Read `out` into `text` line by line until `needle` has appeared `times` times in all (or the
/// process ends: then it panics with what it said).
fn read_until(out: &mut impl std::io::BufRead, text: &mut String, needle: &str, times: usize) {
    while text.matches(needle).count() < times {
        let n = out.read_line(text).unwrap();
        assert!(n > 0, "it ended before `{needle}` ×{times}: {text}");
    }
}

/// An operator in state mode on `addr` for `secs`, its stdout piped to read as it goes.
fn live_operator(addr: &str, key: &std::path::Path, secs: &str) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "operator",
            "--connect",
            addr,
            "--duration",
            secs,
            "--state-only",
        ])
        .arg("--key-file")
        .arg(key)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A [`live_operator`] once it has said it is connected: the process, its stdout and what it
/// said so far.
fn connected_operator(
    addr: &str,
    key: &std::path::Path,
    secs: &str,
) -> (
    std::process::Child,
    std::io::BufReader<std::process::ChildStdout>,
    String,
) {
    let mut op = live_operator(addr, key, secs);
    let mut out = std::io::BufReader::new(op.stdout.take().unwrap());
    let mut text = String::new();
    read_until(
        &mut out,
        &mut text,
        "operator: connected to the remote at",
        1,
    );
    (op, out, text)
}

#[test]
fn an_operator_notices_a_dead_remote_and_takes_up_with_a_restarted_one() {
    let dir = tempfile::tempdir().unwrap();
    let key = dir.path().join("session.key");
    let addr = format!("127.0.0.1:{}", common::free_udp_port());
    let remote_args = ["--duration", "300", "--state-only"];
    let mut first = spawn_remote(&addr, &key, &remote_args, None);
    let (mut op, mut out, mut text) = connected_operator(&addr, &key, "300");
    // The remote dies (SIGKILL: no goodbye): the operator says so within the liveness time.
    first.kill().unwrap();
    first.wait().unwrap();
    read_until(&mut out, &mut text, "nothing from the remote since", 1);
    // A remote started again on the same address with the same key takes the operator back:
    // a new session, whose datagrams the remote takes.
    let mut second = spawn_remote(&addr, &key, &remote_args, None);
    let mut second_out = std::io::BufReader::new(second.stdout.take().unwrap());
    let mut second_text = String::new();
    read_until(
        &mut out,
        &mut text,
        "operator: connected to the remote at",
        2,
    );
    read_until(&mut out, &mut text, "operator: the remote answers again", 1);
    read_until(
        &mut second_out,
        &mut second_text,
        "remote: an operator's session began (session 1)",
        1,
    );
    let ok = Command::new("kill")
        .args(["-INT", &op.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    std::io::Read::read_to_string(&mut out, &mut text).unwrap();
    let status = op.wait().unwrap();
    assert!(status.success(), "{text}");
    assert!(text.contains("the remote fell silent 1 times"), "{text}");
    let r = interrupt(second);
    std::io::Read::read_to_string(&mut second_out, &mut second_text).unwrap();
    assert!(r.status.success(), "{second_text}");
    assert!(
        second_text.contains("sessions established 1"),
        "{second_text}"
    );
    // A remote that does not come back: the session fails, and the exit code says so.
    let third = spawn_remote(&addr, &key, &remote_args, None);
    let (op, mut out, mut text) = connected_operator(&addr, &key, "10");
    let mut third = third;
    third.kill().unwrap();
    third.wait().unwrap();
    let o = op.wait_with_output().unwrap();
    std::io::Read::read_to_string(&mut out, &mut text).unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{text}");
    assert!(err.contains("did not come back"), "{err}");
    assert!(
        text.contains("the session failed: nothing from the remote since"),
        "{text}"
    );
}

/// The head-tracked view over real UDP: `teletwin remote --camera-mount` and `teletwin operator
/// --head replay:FILE` (a recorded viewer's head): every control carries the head predicted a
/// round trip ahead (the wire format's version 3), the remote's mount is turned by them, and
/// the frames the operator shows come stamped with where the camera looked.
#[test]
fn a_replayed_head_turns_the_remote_camera_over_udp() {
    let dir = tempfile::tempdir().unwrap();
    let key = dir.path().join("session.key");
    let addr = format!("127.0.0.1:{}", common::free_udp_port());
    let trace = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/multiviewpoint360/user2_quaternion.txt");
    let remote = spawn_remote(&addr, &key, &["--duration", "300", "--camera-mount"], None);
    let op = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["operator", "--connect", &addr, "--duration", "5"])
        .args(["--latency-ms", "100", "--head"])
        .arg(format!("replay:{}", trace.display()))
        .arg("--key-file")
        .arg(&key)
        .output()
        .unwrap();
    let remote = interrupt(remote);
    let (op_out, remote_out) = (stdout(&op), stdout(&remote));
    assert!(
        op.status.success(),
        "{op_out}{}",
        String::from_utf8_lossy(&op.stderr)
    );
    let controls = number_after(&op_out, "head readings, ");
    assert!(controls >= 20.0, "{op_out}");
    let turned = number_after(&remote_out, "the camera mount was turned by ");
    assert!(
        turned >= 20.0 && turned <= controls,
        "{remote_out}\n{op_out}"
    );
    // The mount followed the recorded viewer somewhere other than straight ahead.
    let angle = |before: &str| -> f64 {
        let i = remote_out.find(before).unwrap() + before.len();
        remote_out[i..].split('°').next().unwrap().parse().unwrap()
    };
    let off = angle("at the end pan ").abs() + angle("°, tilt ").abs();
    assert!(off > 0.0, "{remote_out}");
}
