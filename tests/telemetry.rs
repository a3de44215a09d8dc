//! Rerun telemetry read back with the Rerun SDK for Python of the crate's version
//! (`scripts/setup_rerun_sdk.sh` puts it in `target/rerun-sdk`): `rerun rrd verify` accepts the
//! files, and every entity is there with the number of rows the loop logged.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use serde_json::Value;

fn sdk() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/rerun-sdk/bin");
    assert!(
        venv.join("python").exists(),
        "the Rerun SDK for Python is not installed: run `bash scripts/setup_rerun_sdk.sh` \
         (scripts/test.sh does)"
    );
    venv
}

/// The SDK's Python, analytics off.
fn python() -> Command {
    let mut c = Command::new(sdk().join("python"));
    c.env("RERUN_ANALYTICS", "disabled");
    c
}

/// The Rerun CLI itself (not the Python shim in the venv's bin/, which runs it as a child: a
/// signal to the shim would leave the server running); its path is asked of Python once.
fn rerun_cli() -> Command {
    static CLI: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let cli = CLI.get_or_init(|| {
        let out = python()
            .args([
                "-c",
                "import os, rerun_cli; print(os.path.join(os.path.dirname(rerun_cli.__file__), 'rerun'))",
            ])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        PathBuf::from(String::from_utf8(out.stdout).unwrap().trim())
    });
    let mut c = Command::new(cli);
    c.env("RERUN_ANALYTICS", "disabled");
    c
}

/// A server process, killed when the test ends, however it ends.
struct Server(std::process::Child);

impl Drop for Server {
    fn drop(&mut self) {
        self.0.kill().ok();
        self.0.wait().ok();
    }
}

fn verify(rrd: &Path) {
    let out = rerun_cli()
        .args(["rrd", "verify"])
        .arg(rrd)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rerun rrd verify {}: {}{}",
        rrd.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// What a command that must have succeeded printed (its output, with its errors, if it failed).
fn succeeded(out: &std::process::Output) -> String {
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    text
}

/// Entity path (without the leading slash) → its summary (rows, static_rows, fields).
fn summary(rrd: &Path) -> BTreeMap<String, Value> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/rrd_summary.py");
    let out = python().arg(script).arg(rrd).output().unwrap();
    assert!(
        out.status.success(),
        "reading {} back: {}",
        rrd.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["rerun"], "0.36.3", "the SDK must be the crate's version");
    assert_eq!(v["recordings"], 1);
    v["entities"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.trim_start_matches('/').to_string(), v.clone()))
        .collect()
}

/// A count of `entity`'s summary (`rows` or `static_rows`).
fn count(s: &BTreeMap<String, Value>, entity: &str, key: &str) -> u64 {
    s.get(entity)
        .unwrap_or_else(|| panic!("no entity {entity} in {:?}", s.keys().collect::<Vec<_>>()))[key]
        .as_u64()
        .unwrap()
}

fn rows(s: &BTreeMap<String, Value>, entity: &str) -> u64 {
    count(s, entity, "rows")
}

fn static_rows(s: &BTreeMap<String, Value>, entity: &str) -> u64 {
    count(s, entity, "static_rows")
}

fn has_field(s: &BTreeMap<String, Value>, entity: &str, field: &str) -> bool {
    s[entity]["fields"]
        .as_array()
        .unwrap()
        .iter()
        .any(|f| f.as_str().unwrap().contains(field))
}

#[test]
fn a_full_trial_logs_every_entity_with_the_counts_the_loop_made() {
    use teletwin::trial::{run_trial, TrialConfig, VideoMode};
    let (scene, model) = common::default_scene();
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("trial.rrd");
    let cfg = TrialConfig {
        latency_ms: 200.0,
        filter: "sg-lkf".into(),
        video: VideoMode::Full,
        rrd: Some(rrd.clone()),
        ..Default::default()
    };
    let r = run_trial(&scene, &model, &cfg).unwrap();
    let done = r.metrics.completion_s.expect("the trial finishes");
    verify(&rrd);
    let s = summary(&rrd);

    // The twin, sampled at 100 Hz of loop time until the operator saw the task done.
    let samples = rows(&s, "twin/grasped");
    let expected = (done * 100.0).round() as u64;
    assert!(
        samples.abs_diff(expected) <= 2,
        "{samples} twin samples for {done} s at 100 Hz"
    );
    for link in &model.links {
        let e = format!("world/arm/{}", link.name);
        assert_eq!(rows(&s, &e), samples, "{e}");
        assert!(has_field(&s, &e, "Transform3D"), "{e}: {:?}", s[&e]);
        for i in 0..link.visuals.len() {
            let v = format!("{e}/visual_{i}");
            assert!(static_rows(&s, &v) >= 1, "{v} has its geometry");
        }
    }
    for e in ["world/object", "world/contacts", "twin/arm_q/q1"] {
        assert_eq!(rows(&s, e), samples, "{e}");
    }
    for e in ["world", "world/table", "world/target", "world/object/box"] {
        assert!(static_rows(&s, e) >= 1, "{e} is logged once");
    }
    // The fingers held the cube for a while, not always: some samples have contact points.
    let touching = s["world/contacts"]["nonempty_rows"]["Points3D:positions"]
        .as_u64()
        .unwrap();
    assert!(
        (20..samples / 2).contains(&touching),
        "{touching} of {samples} samples with contacts"
    );
    // One displayed-angle row per displayed frame that carried its state (Table 3's frames).
    assert_eq!(rows(&s, "angles/displayed/q1"), r.metrics.frames as u64);
    // Glass-to-glass from the first frame that shows a control applied.
    let g2g = rows(&s, "latency/glass_to_glass_ms");
    assert!(g2g <= r.metrics.frames as u64 && g2g + 8 >= r.metrics.frames as u64);
    // The hand at 100 Hz, the predictions at the 24 Hz control rate.
    assert!(rows(&s, "angles/true/q3").abs_diff(samples) <= 1);
    let controls = rows(&s, "angles/predicted/q2");
    assert!(
        controls.abs_diff((done * 24.0).round() as u64) <= 2,
        "{controls} predictions in {done} s"
    );
    assert!(rows(&s, "haptics/vibration_n") > 0);
    // Frames: the HEVC stream as sent, the decoded ones, and the VR view of each decoded one.
    let sent = rows(&s, "video/rendered");
    assert!(has_field(&s, "video/rendered", "VideoStream"));
    assert!(static_rows(&s, "video/rendered") >= 1, "the codec");
    let decoded = rows(&s, "video/decoded");
    assert!(
        sent + 2 >= decoded && decoded > 0,
        "{sent} sent, {decoded} decoded"
    );
    assert_eq!(rows(&s, "vr/view"), decoded);
    assert_eq!(rows(&s, "latency/decode_ms"), decoded);
    assert!(rows(&s, "latency/render_ms") >= sent);
    // Every event the trial reports is in the log.
    assert_eq!(rows(&s, "events"), r.events.len() as u64);
}

#[test]
fn a_full_trial_with_the_ghost_logs_it_over_the_video_and_in_the_world() {
    use teletwin::session::ghost::Display;
    use teletwin::trial::{run_trial, TrialConfig, VideoMode};
    let (scene, model) = common::default_scene();
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("ghost.rrd");
    let cfg = TrialConfig {
        latency_ms: 400.0,
        video: VideoMode::Full,
        display: Display::Ghost,
        rrd: Some(rrd.clone()),
        ..Default::default()
    };
    let r = run_trial(&scene, &model, &cfg).unwrap();
    assert!(r.metrics.success);
    verify(&rrd);
    let s = summary(&rrd);
    let samples = rows(&s, "twin/grasped");
    for link in &model.links {
        let e = format!("world/ghost/{}", link.name);
        assert_eq!(rows(&s, &e), samples, "{e}");
        for i in 0..link.visuals.len() {
            assert!(static_rows(&s, &format!("{e}/visual_{i}")) >= 1);
        }
    }
    assert_eq!(rows(&s, "world/ghost/object"), samples);
    assert!(static_rows(&s, "world/ghost/object/box") >= 1);
    // Every decoded frame also with the ghost drawn over it, and the VR view made of that.
    let decoded = rows(&s, "video/decoded");
    assert!(decoded > 0);
    assert_eq!(rows(&s, "video/ghost"), decoded);
    assert_eq!(rows(&s, "vr/view"), decoded);
    // The divergence at every remote state compared.
    let compared = rows(&s, "ghost/divergence_arm_deg");
    assert!(compared > 100, "{compared}");
    assert_eq!(rows(&s, "ghost/divergence_object_mm"), compared);
}

#[test]
fn rejected_datagrams_are_logged_as_they_are_counted() {
    use teletwin::trial::{run_trial, TrialConfig};
    let (scene, model) = common::default_scene();
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("dup.rrd");
    let mut cfg = TrialConfig {
        latency_ms: 200.0,
        rrd: Some(rrd.clone()),
        ..Default::default()
    };
    // Duplicates are replays: the wire format rejects them, on both sites.
    cfg.network.duplicate = 0.05;
    let r = run_trial(&scene, &model, &cfg).unwrap();
    verify(&rrd);
    let s = summary(&rrd);
    let logged = rows(&s, "net/remote_rejected") + rows(&s, "net/operator_rejected");
    assert!(r.metrics.rejected > 0);
    assert!(
        logged > 0 && logged <= r.metrics.rejected,
        "{logged} rows for {} rejected",
        r.metrics.rejected
    );
}

#[test]
fn kernel_drops_at_a_real_socket_are_logged() {
    use teletwin::net::handshake::Keying;
    use teletwin::net::transport::{Transport, UdpTransport};
    use teletwin::session::{RemoteSite, RemoteSiteConfig};
    use teletwin::telemetry::{RemoteProbe, Sink, Telemetry};
    let (scene, model) = common::default_scene();
    let listen = UdpTransport::listen("127.0.0.1:0").unwrap();
    let addr = listen.local_addr().unwrap();
    let buffer = listen.receive_buffer().expect("a real socket has a buffer");
    let cfg = RemoteSiteConfig {
        video: None,
        ..Default::default()
    };
    let site = RemoteSite::new(&scene, &model, &cfg, listen, &Keying::PreShared([7; 32])).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("drops.rrd");
    let tel = Telemetry::open(
        &Sink::File(rrd.clone()),
        "drops",
        &scene,
        &model,
        Default::default(),
    )
    .unwrap();
    let mut probe = RemoteProbe::new(&tel);
    probe.record(0.0, &site).unwrap();
    // Four buffers' worth of datagrams the site does not read: the kernel drops the rest.
    let sender = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let datagram = [0u8; 1200];
    for _ in 0..(4 * buffer / datagram.len()).max(1) {
        sender.send_to(&datagram, addr).unwrap();
    }
    let mut drops = 0;
    common::wait_until("the kernel's drops", || {
        drops = site.transport().kernel_drops().unwrap_or(0);
        drops > 0
    });
    probe.record(0.5, &site).unwrap();
    tel.finish().unwrap();
    drop((probe, tel));
    verify(&rrd);
    let s = summary(&rrd);
    // Read at 0 s (none) and at 0.5 s (some): two rows.
    assert_eq!(rows(&s, "net/remote_kernel_drops"), 2, "{drops} dropped");
}

#[test]
fn trials_rrd_records_the_first_repeat_of_each_cell() {
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "trials",
            "--latency-ms",
            "0,400",
            "--filter",
            "hold",
            "--repeats",
            "2",
            "--rrd",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut files: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    assert_eq!(
        files,
        ["trial_hold_0ms_seed1.rrd", "trial_hold_400ms_seed1.rrd"]
    );
    let s = summary(&dir.path().join(&files[1]));
    // State mode: poses and angles, no pixels.
    assert!(rows(&s, "world/object") > 100);
    assert!(!s.contains_key("video/decoded"));
    // The printed tables carry the thesis's numbers beside ours.
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("| ↳ thesis | 2850 (dt 0) |"), "{text}");
    assert!(text.contains("| ↳ thesis | 3351 (dt 501) |"), "{text}");
}

/// A headless Rerun server on loopback that writes what it receives to `saved`, once it listens.
fn rerun_server(port: u16, saved: &Path) -> Server {
    let server = rerun_cli()
        .args(["--bind", "127.0.0.1", "--port", &port.to_string(), "--save"])
        .arg(saved)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until it listens.
    let started = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            started.elapsed() < common::HANG,
            "the Rerun server did not start"
        );
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    Server(server)
}

#[test]
fn a_live_run_streams_to_a_rerun_server_and_to_the_vr_page() {
    // A headless Rerun server that writes what it receives (`rerun --save`), the viewer's end
    // of `teletwin run --rerun URL`.
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().join("received.rrd");
    let port = common::free_tcp_port();
    let mut server = rerun_server(port, &saved);
    let out = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "run",
            "--operator",
            "scripted",
            "--latency-ms",
            "200",
            "--filter",
            "sg-lkf",
            "--duration",
            "3",
            "--vr",
            "127.0.0.1:0",
            "--rerun",
            &format!("rerun+http://127.0.0.1:{port}/proxy"),
        ])
        .output()
        .unwrap();
    let text = succeeded(&out);
    assert!(
        text.contains("Cardboard view on http://127.0.0.1:"),
        "{text}"
    );
    assert!(
        text.contains("Rerun: logging to viewer at rerun+http://127.0.0.1:"),
        "{text}"
    );
    // Stop the server; it closes its file. SIGINT first; a process started as a background job
    // of a shell without job control ignores SIGINT (POSIX), so SIGTERM after 10 s.
    let ok = Command::new("kill")
        .args(["-INT", &server.0.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let asked = std::time::Instant::now();
    let status = loop {
        if let Some(st) = server.0.try_wait().unwrap() {
            break st;
        }
        if asked.elapsed().as_secs() >= 10 {
            Command::new("kill")
                .args(["-TERM", &server.0.id().to_string()])
                .status()
                .unwrap();
            break server.0.wait().unwrap();
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let mut err = String::new();
    if let Some(mut e) = server.0.stderr.take() {
        std::io::Read::read_to_string(&mut e, &mut err).unwrap();
    }
    assert!(saved.exists(), "the server saved nothing ({status}): {err}");
    let s = summary(&saved);
    for e in [
        "world/arm/base_link",
        "world/object",
        "angles/true/q1",
        "angles/predicted/q1",
        "angles/displayed/q1",
        "video/rendered",
        "video/decoded",
        "vr/view",
        "latency/glass_to_glass_ms",
    ] {
        assert!(rows(&s, e) > 0, "{e} streamed");
    }
    // Frames kept coming, and every one on the operator's screen reached the viewer as a VR view
    // or was not taken by the VR stage (on its own thread, busy with the last): counted against
    // the session's own report (how many there are in three seconds depends on the machine's
    // load; the wall clock runs this session). Two frames that complete in one tick are both
    // decoded and counted shown, but only the newer is on screen and handed to the VR stage; the
    // last one handed over may still be in the stage when the session ends.
    let count = |prefix: &str, suffix: &str| -> u64 {
        text.lines()
            .filter_map(|l| l.strip_prefix("operator: "))
            .flat_map(|l| l.split(", "))
            .find_map(|f| f.strip_prefix(prefix)?.strip_suffix(suffix)?.parse().ok())
            .unwrap_or_else(|| panic!("no '{prefix}N{suffix}' in {text}"))
    };
    let shown = count("", " frames shown");
    let replaced = count("", " replaced within a tick");
    let views = count("VR stage ", " views");
    let not_taken = count("", " displayed frames not taken (the stage busy)");
    assert!(shown >= 2, "{text}");
    let on_screen = shown - replaced;
    assert!(
        views + not_taken <= on_screen && on_screen <= views + not_taken + 1,
        "{text}"
    );
    assert_eq!(rows(&s, "vr/view"), views, "{:?}\n{text}", s["vr/view"]);
}

#[test]
fn a_bad_recording_path_is_refused_before_the_session_starts() {
    let dir = tempfile::tempdir().unwrap();
    let blocker = dir.path().join("file");
    std::fs::write(&blocker, "not a folder").unwrap();
    let started = std::time::Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["run", "--duration", "30", "--rrd"])
        .arg(blocker.join("session.rrd"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("opening the Rerun recording"), "{err}");
    assert!(err.contains("session.rrd"), "{err}");
    // Refused at once, not after the 30 s session.
    assert!(started.elapsed().as_secs() < 20);
}

#[test]
fn mesh_visuals_are_logged_as_assets_with_their_scale() {
    // The default arm with its first finger's visual given as an STL mesh, scaled.
    let dir = tempfile::tempdir().unwrap();
    let urdf = common::arm_with_finger_mesh(dir.path(), "visual", " scale=\"2 1 1\"");
    let (mut scene, _) = common::default_scene();
    scene.arm.urdf = urdf;
    let model = teletwin::sim::Model::from_file(&scene.urdf_path()).unwrap();
    let meshed_link = model
        .links
        .iter()
        .find(|l| {
            l.visuals
                .iter()
                .any(|v| matches!(v.shape, teletwin::sim::urdf::Shape::Mesh { .. }))
        })
        .expect("a link with a mesh visual")
        .name
        .clone();
    let rrd = dir.path().join("static.rrd");
    let tel = teletwin::telemetry::Telemetry::open(
        &teletwin::telemetry::Sink::File(rrd.clone()),
        "mesh",
        &scene,
        &model,
        Default::default(),
    )
    .unwrap();
    let twin = teletwin::sim::Twin::new(&scene, &model).unwrap();
    tel.twin(0.0, &twin).unwrap();
    tel.finish().unwrap();
    drop(tel);
    verify(&rrd);
    let s = summary(&rrd);
    let e = format!("world/arm/{meshed_link}/visual_0");
    assert!(has_field(&s, &e, "Asset3D:blob"), "{:?}", s[&e]);
    assert!(has_field(&s, &e, "Transform3D:scale"), "{:?}", s[&e]);
    // The other links keep their primitives.
    assert!(
        has_field(&s, "world/arm/forearm/visual_0", "Boxes3D")
            || has_field(&s, "world/arm/forearm/visual_0", "Cylinders3D")
    );
    assert_eq!(rows(&s, "world/object"), 1);
}

#[test]
fn a_session_outlives_a_viewer_that_goes_away_and_refuses_one_that_is_not_there() {
    let dir = tempfile::tempdir().unwrap();
    let port = common::free_tcp_port();
    let server = rerun_server(port, &dir.path().join("r.rrd"));
    let url = format!("rerun+http://127.0.0.1:{port}/proxy");
    let mut session = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "run",
            "--duration",
            "4",
            "--latency-ms",
            "200",
            "--rerun",
            &url,
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The viewer goes away as soon as the session logs to it: the stderr is read on a thread
    // (a full pipe would stall the session), the stdout up to the line that says so.
    let stderr = session.stderr.take().unwrap();
    let err_reader = std::thread::spawn(move || {
        let mut e = String::new();
        std::io::Read::read_to_string(&mut { stderr }, &mut e).map(|_| e)
    });
    let mut stdout = std::io::BufReader::new(session.stdout.take().unwrap());
    let mut text = String::new();
    while !text.contains("Rerun: logging to") {
        let n = std::io::BufRead::read_line(&mut stdout, &mut text).unwrap();
        assert!(n > 0, "the session ended before it logged: {text}");
    }
    drop(server);
    // It ends on its own (a session that hung on the vanished viewer is killed and reported).
    let asked = std::time::Instant::now();
    let status = loop {
        if let Some(st) = session.try_wait().unwrap() {
            break st;
        }
        if asked.elapsed() > common::HANG {
            session.kill().unwrap();
            panic!("the session hung after its viewer went away: {text}");
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    };
    std::io::Read::read_to_string(&mut stdout, &mut text).unwrap();
    let err = err_reader.join().unwrap().unwrap();
    assert!(status.success(), "{text}{err}");
    assert!(text.contains("operator:"), "{text}");
    // What could not be delivered is reported, not fatal.
    assert!(
        !err.contains("warning:") || err.contains("did not reach the viewer"),
        "{err}"
    );
    // Now nothing listens there: refused before the session starts.
    let out = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["run", "--duration", "30", "--rerun", &url])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no Rerun viewer is listening"), "{err}");
}

/// A live session with a replayed head (`teletwin run --head replay:FILE --rrd`): the head as
/// read, as predicted in the controls and as each displayed frame's stamp are logged, and the
/// stamps follow the head (the mount turns; the replayed viewer looks around).
#[test]
fn a_head_tracked_session_logs_the_head_read_predicted_and_stamped() {
    let trace = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/multiviewpoint360/user1_quaternion.txt");
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("head.rrd");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "run",
            "--latency-ms",
            "200",
            "--duration",
            "6",
            "--vr",
            "127.0.0.1:0",
            "--head",
        ])
        .arg(format!("replay:{}", trace.display()))
        .arg("--rrd")
        .arg(&rrd)
        .output()
        .unwrap();
    let text = succeeded(&out);
    assert!(
        text.contains("controls carried the predicted head"),
        "{text}"
    );
    assert!(text.contains("the camera mount was turned by"), "{text}");
    verify(&rrd);
    let s = summary(&rrd);
    // The VR stage's time for each view it made, beside the other stages.
    for stage in [
        "render_ms",
        "encode_ms",
        "decode_ms",
        "vr_ms",
        "glass_to_glass_ms",
    ] {
        assert!(
            rows(&s, &format!("latency/{stage}")) > 10,
            "latency/{stage}"
        );
    }
    for path in ["head/read", "head/predicted", "head/frame"] {
        for axis in ["pan_deg", "tilt_deg", "roll_deg"] {
            assert!(rows(&s, &format!("{path}/{axis}")) > 10, "{path}/{axis}");
        }
    }
}
