//! The browser as the operator's device, end to end: `teletwin run --operator browser` with the
//! VR page; a headless Chromium opens the page and is driven over its DevTools protocol (key
//! events, a device-orientation override), and what the person does reaches the operator's
//! device, is recorded as the station read it, and moves the hand; bad input over the page's
//! socket (malformed, out of range, oversized, a flood, no token off loopback) is refused and
//! counted.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

const HANG: Duration = Duration::from_secs(120);

/// `teletwin run` with the browser as the device and the VR page on `port`.
fn session(port: u16, record: &std::path::Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        // Longer than any test takes; stopped by Ctrl-C.
        .args([
            "run",
            "--operator",
            "browser",
            "--latency-ms",
            "200",
            "--duration",
            "300",
        ])
        .args(["--vr", &format!("127.0.0.1:{port}")])
        .arg("--record")
        .arg(record)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// `teletwin run` with the scripted operator and the VR page on `port`, and `extra` flags.
fn scripted_session(port: u16, extra: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["run", "--latency-ms", "200", "--duration", "300"])
        .args(["--vr", &format!("127.0.0.1:{port}")])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

fn wait_for_port(port: u16) {
    let t0 = Instant::now();
    while TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t0.elapsed() < HANG, "the VR page did not start");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn http_get(port: u16, path: &str) -> String {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(HANG)).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    // DevTools keeps the connection open whatever the request says: read the head, then the
    // body's Content-Length (or to the end where a server gives none and closes).
    let mut buf = Vec::new();
    let mut byte = [0u8; 1];
    while !buf.ends_with(b"\r\n\r\n") {
        if s.read(&mut byte).unwrap() == 0 {
            break;
        }
        buf.push(byte[0]);
    }
    let head = String::from_utf8_lossy(&buf).to_string();
    let length = head.lines().find_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.eq_ignore_ascii_case("content-length")
            .then(|| v.trim().parse::<usize>().ok())
            .flatten()
    });
    let mut body = Vec::new();
    match length {
        Some(n) => {
            body.resize(n, 0);
            s.read_exact(&mut body).unwrap();
        }
        None => {
            s.read_to_end(&mut body).unwrap();
        }
    }
    head + &String::from_utf8_lossy(&body)
}

fn stats(port: u16) -> Value {
    let r = http_get(port, "/stats");
    let body = r.split("\r\n\r\n").nth(1).unwrap_or_default();
    serde_json::from_str(body).unwrap_or(Value::Null)
}

/// A DevTools protocol connection to one page.
struct Cdp {
    ws: tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>,
    id: u64,
}

impl Cdp {
    fn call(&mut self, method: &str, params: Value) -> Value {
        self.id += 1;
        let id = self.id;
        self.ws
            .send(tungstenite::Message::text(
                json!({"id": id, "method": method, "params": params}).to_string(),
            ))
            .unwrap();
        loop {
            let m = self.ws.read().unwrap();
            if let tungstenite::Message::Text(t) = m {
                let v: Value = serde_json::from_str(t.as_str()).unwrap();
                if v["id"] == id {
                    assert!(v.get("error").is_none(), "{method}: {v}");
                    return v["result"].clone();
                }
            }
        }
    }

    fn key(&mut self, kind: &str, code: &str, vk: u32) {
        let key = if code == "Space" { " " } else { code };
        self.call(
            "Input.dispatchKeyEvent",
            json!({"type": kind, "code": code, "key": key, "windowsVirtualKeyCode": vk}),
        );
    }
}

/// One headless Chromium at a time: each test's timing (a held key restated within the device's
/// staleness, the page's frames) must not depend on another test's browser loading the cores.
static BROWSERS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_browser_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    BROWSERS.lock().unwrap_or_else(|e| e.into_inner())
}

/// A headless Chromium on `url` with its DevTools on a port of its own, and a connection to the
/// page.
fn chromium(url: &str, profile: &std::path::Path) -> (Child, Cdp) {
    chromium_with(url, profile, &["--disable-gpu"])
}

/// [`chromium`] with `extra` flags.
fn chromium_with(url: &str, profile: &std::path::Path, extra: &[&str]) -> (Child, Cdp) {
    let devtools = common::free_tcp_port();
    let child = Command::new("chromium")
        .args(extra)
        .args([
            "--headless",
            "--no-sandbox",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--window-size=1200,480",
        ])
        .arg(format!("--remote-debugging-port={devtools}"))
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(url)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromium (scripts/setup.sh installs it)");
    let t0 = Instant::now();
    let page = loop {
        assert!(t0.elapsed() < HANG, "Chromium's DevTools did not answer");
        if TcpStream::connect(("127.0.0.1", devtools)).is_ok() {
            let r = http_get(devtools, "/json/list");
            let body = r.split("\r\n\r\n").nth(1).unwrap_or_default();
            let list: Value = serde_json::from_str(body).unwrap_or(Value::Null);
            let found = list.as_array().and_then(|a| {
                a.iter()
                    .find(|t| {
                        t["type"] == "page" && t["url"].as_str().is_some_and(|u| u.starts_with(url))
                    })
                    .and_then(|t| t["webSocketDebuggerUrl"].as_str().map(str::to_string))
            });
            if let Some(ws) = found {
                break ws;
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let (ws, _) = tungstenite::connect(page.as_str()).unwrap();
    (child, Cdp { ws, id: 0 })
}

fn stop(mut child: Child) {
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > HANG {
            let _ = child.kill();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Hold ← on the page until the hand the device read satisfies `moved` (or [`HANG`] passes, or
/// `going` says the trial the hold is for is over), then let go: what a fixed hold would do on an
/// idle machine, whatever the load.
fn hold_left_until(
    cdp: &mut Cdp,
    port: u16,
    moved: impl Fn([f64; 3]) -> bool,
    mut going: impl FnMut(&mut Cdp) -> bool,
) {
    cdp.key("keyDown", "ArrowLeft", 37);
    let t0 = Instant::now();
    // Until it has moved, or the session has ended (its server gone).
    while TcpStream::connect(("127.0.0.1", port)).is_ok()
        && going(cdp)
        && !moved(hand(port))
        && t0.elapsed() < HANG
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    cdp.key("keyUp", "ArrowLeft", 37);
}

fn hand(port: u16) -> [f64; 3] {
    let s = stats(port);
    let h = &s["input"]["hand_rad"];
    std::array::from_fn(|i| h[i].as_f64().unwrap_or(f64::NAN))
}

#[test]
fn keys_and_tilt_in_a_real_browser_move_the_operators_hand() {
    let _browser = one_browser_at_a_time();
    let port = common::free_tcp_port();
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("hand.csv");
    let run = session(port, &record);
    wait_for_port(port);
    let url = format!("http://127.0.0.1:{port}/");
    let (browser, mut cdp) = chromium(&url, &dir.path().join("profile"));
    // The page's socket opens.
    common::wait_until("the page to connect its input", || {
        stats(port)["input"]["connections"].as_u64().unwrap_or(0) >= 1
    });
    common::wait_until("the device to be read", || hand(port)[0].is_finite());
    let start = hand(port);

    // ← held (until joint 1 has turned, at 0.8 rad/s: about half a second on an idle machine,
    // longer where a busy one delays the page), then let go: it stops.
    hold_left_until(&mut cdp, port, |h| h[0] - start[0] > 0.35, |_| true);
    std::thread::sleep(Duration::from_millis(300));
    let turned = hand(port);
    assert!(
        turned[0] - start[0] > 0.3,
        "joint 1 {} → {}",
        start[0],
        turned[0]
    );
    std::thread::sleep(Duration::from_millis(400));
    assert!(
        (hand(port)[0] - turned[0]).abs() < 1e-9,
        "the hand went on moving"
    );

    // Space closes the gripper (button 1).
    cdp.key("keyDown", "Space", 32);
    cdp.key("keyUp", "Space", 32);

    // The phone tilted forward past the dead band: joint 2 moves.
    let set = |cdp: &mut Cdp, beta: f64| {
        cdp.call(
            "DeviceOrientation.setDeviceOrientationOverride",
            json!({"alpha": 0.0, "beta": beta, "gamma": 0.0}),
        );
    };
    set(&mut cdp, 10.0);
    std::thread::sleep(Duration::from_millis(300));
    let before_tilt = hand(port);
    set(&mut cdp, 45.0);
    std::thread::sleep(Duration::from_millis(800));
    set(&mut cdp, 10.0);
    std::thread::sleep(Duration::from_millis(300));
    let tilted = hand(port);
    assert!(
        (tilted[1] - before_tilt[1]).abs() > 0.1,
        "joint 2 {} → {}",
        before_tilt[1],
        tilted[1]
    );
    let s = stats(port);
    assert_eq!(s["input"]["refused"], 0, "{s}");
    assert!(s["input"]["messages"].as_u64().unwrap() > 10, "{s}");
    stop(browser);
    stop(run);

    // The station read the hand the page moved, gripper closed: the recorded device trace.
    let trace = std::fs::read_to_string(&record).unwrap();
    let rows: Vec<Vec<f64>> = trace
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    assert!(rows.len() > 100, "{} rows", rows.len());
    let q1: Vec<f64> = rows.iter().map(|r| r[1]).collect();
    let span =
        q1.iter().cloned().fold(f64::MIN, f64::max) - q1.iter().cloned().fold(f64::MAX, f64::min);
    assert!(span > 0.3, "the recorded joint 1 spans {span} rad");
    assert!(
        rows.iter().any(|r| r[r.len() - 1] == 1.0),
        "the grip never shows"
    );
}

/// A raw WebSocket to `/input` on `port`, with the query `q`.
fn input_socket(
    port: u16,
    q: &str,
) -> tungstenite::WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>> {
    tungstenite::connect(format!("ws://127.0.0.1:{port}/input{q}"))
        .unwrap()
        .0
}

#[test]
fn bad_input_from_a_page_is_refused_and_counted_and_moves_nothing() {
    use teletwin::haptics::browser::{BrowserConfig, BrowserDevice, BrowserInput};
    use teletwin::haptics::HapticDevice;
    use teletwin::vr::server::{Access, MjpegServer};
    let input = BrowserInput::new(BrowserConfig::default());
    let mut device = BrowserDevice::new(input.clone(), [0.0, 0.8, 0.0]);
    let server = MjpegServer::start_with_input(
        "127.0.0.1:0",
        Access::Token("secret".into()),
        Some(input.clone()),
    )
    .unwrap();
    let port = server.addr().port();
    // Without the token: refused before any upgrade.
    assert!(tungstenite::connect(format!("ws://127.0.0.1:{port}/input")).is_err());
    assert!(server.stats().forbidden >= 1);
    let mut ws = input_socket(port, "?token=secret");
    for m in [
        "{\"drag\": [1e999, 0, 0]}",
        "{\"drag\": [NaN, 0, 0]}",
        "{\"tilt\": [0, 400]}",
        "{\"keys\": 7}",
        "{\"launch\": true}",
        "[]",
    ] {
        ws.send(tungstenite::Message::text(m)).unwrap();
    }
    ws.send(tungstenite::Message::binary(vec![0u8; 16]))
        .unwrap();
    // A flood at once: most refused.
    for _ in 0..1000 {
        ws.send(tungstenite::Message::text("{\"keys\": [\"ArrowUp\"]}"))
            .unwrap();
    }
    common::wait_until("the server to take every message", || {
        let c = input.counts();
        c.messages + c.refused >= 1007
    });
    let c = input.counts();
    assert!(c.refused >= 7 + 500, "{c:?}");
    assert!(c.flood >= 500, "{c:?}");
    // An oversized message ends the connection and is counted.
    ws.send(tungstenite::Message::text(format!(
        "{{\"keys\": [\"{}\"]}}",
        "x".repeat(5000)
    )))
    .unwrap();
    common::wait_until("the oversized message to be refused", || {
        input.counts().refused > c.refused
    });
    // The bad messages moved nothing; the up arrows that got through move joint 2 only.
    device.read(0.0).unwrap();
    let s = device.read(0.02).unwrap();
    assert_eq!(s.joints[0], 0.0);
    assert_eq!(s.joints[2], 0.0);
    assert!(s.joints.iter().all(|q| q.is_finite()));
    // A plain GET of the socket's path is told to upgrade; a server without input has none.
    let r = http_get(port, "/input?token=secret");
    assert!(r.starts_with("HTTP/1.1 426"), "{r}");
    let plain = MjpegServer::start("127.0.0.1:0").unwrap();
    let r = http_get(plain.addr().port(), "/input");
    assert!(r.starts_with("HTTP/1.1 404"), "{r}");
}

/// What the page shows over the view now (a study's notice).
fn notice(cdp: &mut Cdp) -> String {
    let r = cdp.call(
        "Runtime.evaluate",
        json!({"expression": "[...document.querySelectorAll('#notice span')].map(e => e.textContent).join(' / ')", "returnByValue": true}),
    );
    r["result"]["value"]
        .as_str()
        .unwrap_or_default()
        .to_string()
}

/// A person's study of one participant, `PARTICIPANT` in `dir/study`, with the protocol `keys`
/// (over the default scene) and `extra` arguments, its page on a port of its own: the running
/// command, the port and the study folder.
fn person_study(
    dir: &std::path::Path,
    participant: &str,
    keys: &str,
    extra: &[String],
) -> (Child, u16, std::path::PathBuf) {
    let protocol = dir.join("p.toml");
    let scene = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml");
    std::fs::write(
        &protocol,
        format!("scene = \"{}\"\n{keys}", scene.display()),
    )
    .unwrap();
    let port = common::free_tcp_port();
    let out = dir.join("study");
    let study = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["study", "run"])
        .arg(&protocol)
        .args([
            "--participant",
            participant,
            "--vr",
            &format!("127.0.0.1:{port}"),
        ])
        .args(extra)
        .arg("--out")
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    (study, port, out)
}

#[test]
fn a_person_runs_a_study_from_the_page_alone() {
    let _browser = one_browser_at_a_time();
    let dir = tempfile::tempdir().unwrap();
    let (mut study, port, out) = person_study(
        dir.path(),
        "P01",
        "name = \"page\"\nrepeats = 1\npractice = 0\ntrial_timeout_s = 6\nready_s = 2\nbreak_s = 0\ninstructions = \"Pick the cube and place it.\"\n[conditions]\nlatency_ms = [0, 200]\npredictor = [\"hold\"]\n",
        &[],
    );
    wait_for_port(port);
    let (browser, mut cdp) = chromium(
        &format!("http://127.0.0.1:{port}/"),
        &dir.path().join("profile"),
    );
    let mut seen: Vec<String> = Vec::new();
    let t0 = Instant::now();
    let mut pressed = false;
    while study.try_wait().unwrap().is_none() {
        assert!(
            t0.elapsed() < HANG,
            "the study did not end; the page showed {seen:?}"
        );
        let n = notice(&mut cdp);
        // Each eye's half of the view shows the same notice.
        let halves: Vec<&str> = n.split(" / ").collect();
        assert!(
            n.is_empty() || (halves.len() == 2 && halves[0] == halves[1]),
            "{n}"
        );
        let n = halves[0].to_string();
        if !n.is_empty() && seen.last() != Some(&n) {
            seen.push(n.clone());
        }
        if n.contains("Trial 1 of 2: go") && !pressed {
            let from = hand(port);
            // While the first trial lasts: a hold that outlived it would miss the second.
            hold_left_until(
                &mut cdp,
                port,
                |h| (h[0] - from[0]).abs() > 0.15,
                |c| notice(c).contains("Trial 1 of 2: go"),
            );
            pressed = true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let o = study.wait_with_output().unwrap();
    stop(browser);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The participant saw the instructions, each trial by its number only, and the end.
    let all = seen.join(" | ");
    assert!(all.contains("Pick the cube and place it."), "{all}");
    assert!(
        all.contains("Trial 1 of 2") && all.contains("Trial 2 of 2"),
        "{all}"
    );
    assert!(
        !all.contains("200") && !all.contains("hold"),
        "the condition shows: {all}"
    );
    // Both trials on record: live, timed out (nobody did the task), the page's keys traced.
    let records = std::fs::read_to_string(out.join("P01/records.jsonl")).unwrap();
    let rows: Vec<Value> = records
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(rows.len(), 2);
    for r in &rows {
        assert_eq!(r["virtual_participant"], false);
        assert_eq!(r["metrics"]["completion_s"], Value::Null);
        assert_eq!(r["metrics"]["success"], false);
        assert!(r["metrics"]["frames"].as_u64().unwrap() > 10, "{r}");
    }
    let first = rows.iter().find(|r| r["index"] == 0).unwrap();
    let trace =
        std::fs::read_to_string(out.join("P01").join(first["trace"].as_str().unwrap())).unwrap();
    let q1: Vec<f64> = trace
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(1)?.parse().ok())
        .collect();
    let span =
        q1.iter().cloned().fold(f64::MIN, f64::max) - q1.iter().cloned().fold(f64::MAX, f64::min);
    assert!(
        span > 0.1,
        "the first trial's trace: joint 1 spans {span} rad"
    );
}

#[test]
fn a_persons_study_takes_another_device_and_waits_for_the_page() {
    let dir = tempfile::tempdir().unwrap();
    // A recorded hand: a slow turn of joint 1 with the gripper closing half way.
    let trace = dir.path().join("hand.csv");
    let mut csv = String::from("t,q1,q2,q3,x,y,z,buttons\n");
    for k in 0..=400 {
        let t = k as f64 * 0.01;
        csv.push_str(&format!(
            "{t},{},0.6,0.6,0,0.1,0.05,{}\n",
            0.1 * t,
            u8::from(k > 200)
        ));
    }
    std::fs::write(&trace, csv).unwrap();
    let (mut study, port, out) = person_study(
        dir.path(),
        "R01",
        // A remote that is not its model, as for virtual participants.
        "name = \"replay\"\nrepeats = 1\npractice = 0\ntrial_timeout_s = 3\nready_s = 0\nbreak_s = 0\nreality = \"severe\"\n[conditions]\nlatency_ms = [0]\npredictor = [\"hold\"]\n",
        &[format!("--operator=replay:{}", trace.display())],
    );
    wait_for_port(port);
    // No trial starts before the participant's page is there.
    std::thread::sleep(Duration::from_millis(1500));
    assert!(
        !out.join("R01/records.jsonl").exists()
            || std::fs::read_to_string(out.join("R01/records.jsonl"))
                .unwrap()
                .is_empty()
    );
    assert!(study.try_wait().unwrap().is_none());
    let page = input_socket(port, "");
    let o = study.wait_with_output().unwrap();
    drop(page);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let records = std::fs::read_to_string(out.join("R01/records.jsonl")).unwrap();
    let r: Value = serde_json::from_str(records.lines().next().unwrap()).unwrap();
    assert!(r["metrics"]["frames"].as_u64().unwrap() > 10, "{r}");
    assert!(r["metrics"]["sse_deg2"].as_f64().unwrap() > 0.0, "{r}");
    // The remote was drawn for the repeat (the seed on record draws it again).
    assert!(r["seed"].as_u64().unwrap() > 0, "{r}");
    let traced =
        std::fs::read_to_string(out.join("R01").join(r["trace"].as_str().unwrap())).unwrap();
    let last: Vec<f64> = traced
        .lines()
        .last()
        .unwrap()
        .split(',')
        .map(|v| v.parse().unwrap())
        .collect();
    assert!(
        last[1] > 0.15,
        "the replayed turn is not in the trace: {last:?}"
    );
    assert_eq!(
        last[7], 1.0,
        "the replayed grip is not in the trace: {last:?}"
    );
}

/// A Cardboard page opened with `?head`: the phone's orientation (a device-orientation override
/// over CDP) reaches the operator's side as the head's, each change, while the hand stays the
/// session's own (the scripted operator's here).
#[test]
fn a_cardboard_pages_head_orientation_reaches_the_operator() {
    let _browser = one_browser_at_a_time();
    let port = common::free_tcp_port();
    let dir = tempfile::tempdir().unwrap();
    let run = scripted_session(port, &[]);
    wait_for_port(port);
    let (browser, mut cdp) = chromium(
        &format!("http://127.0.0.1:{port}/?head"),
        &dir.path().join("profile"),
    );
    common::wait_until("the page to connect its input", || {
        stats(port)["input"]["connections"].as_u64().unwrap_or(0) >= 1
    });
    let head = |port: u16| -> [f64; 3] {
        let s = stats(port);
        std::array::from_fn(|i| s["input"]["head_deg"][i].as_f64().unwrap_or(f64::NAN))
    };
    for (alpha, beta, gamma) in [(30.0, 80.0, -10.0), (120.0, 85.0, 5.0)] {
        cdp.call(
            "DeviceOrientation.setDeviceOrientationOverride",
            json!({"alpha": alpha, "beta": beta, "gamma": gamma}),
        );
        common::wait_until("the head's orientation to arrive", || {
            let h = head(port);
            (h[0] - alpha).abs() < 1e-6 && (h[1] - beta).abs() < 1e-6 && (h[2] - gamma).abs() < 1e-6
        });
    }
    let s = stats(port);
    assert_eq!(s["input"]["refused"], 0, "{s}");
    assert!(s["input"]["head"].as_u64().unwrap() >= 2, "{s}");
    // The page's hand is not the session's: no device reads it.
    assert!(s["input"]["hand_rad"].is_null(), "{s}");
    stop(browser);
    stop(run);
}

/// What the page's script says, evaluated in it (`Runtime.evaluate`, the value returned).
fn eval(cdp: &mut Cdp, expression: &str) -> Value {
    let r = cdp.call(
        "Runtime.evaluate",
        json!({"expression": expression, "returnByValue": true}),
    );
    r["result"]["value"].clone()
}

/// The pan of a frame's stamp (`[w, x, y, z]`), degrees.
fn pan_deg(stamp: &Value) -> f64 {
    let q: [f64; 4] = std::array::from_fn(|i| stamp[i].as_f64().unwrap_or(f64::NAN));
    teletwin::vr::view::pan_tilt_roll(&teletwin::vr::view::from_wire(q))[0].to_degrees()
}

/// The head-tracked view end to end (`teletwin run --head page`): a headless Chromium (WebGL on
/// SwiftShader) opens the Cardboard page with `?head`; a device-orientation override turns the
/// "head" 40° to the left; the orientation reaches the operator, goes up in the controls
/// (predicted a round trip ahead), turns the remote's camera mount, and the frames that come
/// back are stamped with the camera's new pan; the page draws each one reprojected to the head's
/// newest reading (lit pixels on its canvas), says back what it displayed and how much of the
/// view was left uncovered; and the page's reprojection map agrees with the Rust one at sample
/// points of the frame's own geometry.
#[test]
fn a_head_tracked_page_steers_the_remote_camera_and_reprojects_each_frame() {
    let _browser = one_browser_at_a_time();
    let port = common::free_tcp_port();
    let dir = tempfile::tempdir().unwrap();
    let run = scripted_session(port, &["--head", "page"]);
    wait_for_port(port);
    let (browser, mut cdp) = chromium_with(
        &format!("http://127.0.0.1:{port}/?head"),
        &dir.path().join("profile"),
        &["--use-angle=swiftshader", "--enable-unsafe-swiftshader"],
    );
    common::wait_until("the page to connect its input", || {
        stats(port)["input"]["connections"].as_u64().unwrap_or(0) >= 1
    });
    let turn_head = |cdp: &mut Cdp, alpha: f64| {
        cdp.call(
            "DeviceOrientation.setDeviceOrientationOverride",
            json!({"alpha": alpha, "beta": 90.0, "gamma": 0.0}),
        );
    };
    // Upright, looking ahead: the reference. The page draws stamped frames with WebGL.
    turn_head(&mut cdp, 0.0);
    common::wait_until("the page to display stamped frames", || {
        let v = eval(&mut cdp, "window.ttView");
        v["webgl"] == true && v["shown"].as_u64().unwrap_or(0) >= 3 && v["stamp"].is_array()
    });
    let v = eval(&mut cdp, "window.ttView");
    assert!(pan_deg(&v["stamp"]).abs() < 1.0, "{v}");
    // The head turns 40° to the left: the camera follows, and the stamps say so.
    turn_head(&mut cdp, 40.0);
    common::wait_until("the camera's stamps to pan 40°", || {
        let v = eval(&mut cdp, "window.ttView");
        (pan_deg(&v["stamp"]) - 40.0).abs() < 1.0
    });
    let s = stats(port);
    assert_eq!(s["input"]["refused"], 0, "{s}");
    assert!(s["input"]["head_deg"][0].as_f64().unwrap() == 40.0, "{s}");
    assert!(s["input"]["displayed"].as_u64().unwrap() >= 3, "{s}");
    let uncovered = s["input"]["uncovered_mean"].as_f64().unwrap();
    assert!((0.0..0.5).contains(&uncovered), "{s}");
    // The page's stage, timed by the server from each frame's publishing to the page's word.
    let page = &s["page_ms"];
    assert!(page[2].as_f64().unwrap() >= 3.0, "{s}");
    assert!(
        page[0].as_f64().unwrap() > 0.0 && page[1].as_f64().unwrap() < 10_000.0,
        "{s}"
    );
    // The canvas shows the scene: most of both eyes lit (the lens leaves the corners black).
    let lit = eval(
        &mut cdp,
        "(() => { const c = document.getElementById('eyes'); const gl = c.getContext('webgl'); \
         const px = new Uint8Array(4 * c.width * c.height); \
         gl.readPixels(0, 0, c.width, c.height, gl.RGBA, gl.UNSIGNED_BYTE, px); let lit = 0; \
         for (let i = 0; i < px.length; i += 4) lit += px[i] + px[i + 1] + px[i + 2] > 30 ? 1 : 0; \
         return lit / (px.length / 4); })()",
    );
    assert!(lit.as_f64().unwrap() > 0.4, "lit share {lit}");
    let v = eval(&mut cdp, "window.ttView");
    assert!(v["error"].is_null(), "the page's drawing failed: {v}");
    // The page's map and the Rust one, at points of the frame's geometry, for a turn of the head
    // from the stamp.
    let g = eval(&mut cdp, "window.ttView.header");
    let num = |v: &Value| v.as_f64().unwrap();
    let fields = teletwin::vr::view::Fields {
        view_tan: [
            num(&g["fields"]["view_tan"][0]),
            num(&g["fields"]["view_tan"][1]),
        ],
        rendered_tan: [
            num(&g["fields"]["rendered_tan"][0]),
            num(&g["fields"]["rendered_tan"][1]),
        ],
    };
    let lens = teletwin::vr::lens::LensConfig {
        shift: teletwin::vr::lens::Shift::Cut(num(&g["lens"][3])),
        k1: num(&g["lens"][0]),
        k2: num(&g["lens"][1]),
        ..Default::default()
    };
    assert_eq!(num(&g["lens"][2]), 1.0, "the Cardboard's inverse model");
    let size = (
        g["size"][0].as_u64().unwrap() as u32,
        g["size"][1].as_u64().unwrap() as u32,
    );
    let turn = teletwin::vr::view::turn_of([0.2, -0.1, 0.05]);
    let q = teletwin::vr::view::to_wire(&turn);
    let mut compared = 0;
    for eye in 0..2 {
        for (fx, fy) in [(0.5, 0.5), (0.1, 0.2), (0.9, 0.8), (0.3, 0.95), (0.02, 0.5)] {
            let p = (fx * size.0 as f64 * 0.9, fy * size.1 as f64);
            let want = teletwin::vr::view::source_point(&lens, size, &fields, &turn, eye, p);
            let got = eval(
                &mut cdp,
                &format!(
                    "window.ttReproject(window.ttView.header, {q:?}, {eye}, {}, {})",
                    p.0, p.1
                ),
            );
            match want {
                Some((x, y)) => {
                    assert!(
                        (num(&got[0]) - x).abs() < 1e-6 && (num(&got[1]) - y).abs() < 1e-6,
                        "eye {eye} at {p:?}: the page {got}, Rust ({x}, {y})"
                    );
                    compared += 1;
                }
                None => assert!(
                    got.is_null(),
                    "eye {eye} at {p:?}: the page {got}, Rust none"
                ),
            }
        }
    }
    assert!(compared >= 6, "{compared}");
    stop(browser);
    stop(run);
}
