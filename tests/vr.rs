//! The VR view: stereo and lens geometry, the MJPEG server with several, slow and vanishing
//! clients, and a real browser showing the page.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use teletwin::media::Image;
use teletwin::vr::lens::{Direction, LensConfig, Shift};
use teletwin::vr::server::MjpegServer;
use teletwin::vr::VrView;

mod common;

use common::HANG;

const W: u32 = 640;
const H: u32 = 480;

fn black() -> Image {
    Image::filled(W, H, [0, 0, 0, 255])
}

fn paint(img: &mut Image, x: u32, y: u32) {
    let i = (y * img.width + x) as usize * 4;
    img.data[i..i + 3].copy_from_slice(&[255, 255, 255]);
}

/// Centroid of bright pixels in columns [x0, x1) of `img`.
fn centroid(img: &Image, x0: u32, x1: u32) -> (f64, f64) {
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0.0);
    for y in 0..img.height {
        for x in x0..x1 {
            let p = img.pixel(x, y).unwrap();
            let v = p[0] as f64;
            if v > 30.0 {
                sx += x as f64 * v;
                sy += y as f64 * v;
                n += v;
            }
        }
    }
    assert!(n > 0.0, "nothing bright");
    (sx / n, sy / n)
}

#[test]
fn a_point_lands_at_the_radial_model() {
    let cfg = LensConfig {
        shift: Shift::Cut(0.0),
        k1: -0.25,
        k2: 0.05,
        direction: Direction::Forward,
        chromatic: None,
    };
    let mut vr = VrView::new(&cfg, 90).unwrap();
    let (cx, cy) = ((W as f64 - 1.0) / 2.0, (H as f64 - 1.0) / 2.0);
    let norm = (cx * cx + cy * cy).sqrt();
    for (dx, dy) in [(150.0, 0.0), (100.0, 120.0), (-200.0, -150.0)] {
        let mut img = black();
        for ox in 0..3 {
            for oy in 0..3 {
                paint(
                    &mut img,
                    (cx + dx) as u32 + ox - 1,
                    (cy + dy) as u32 + oy - 1,
                );
            }
        }
        let pair = vr.pair(&img).unwrap();
        assert_eq!((pair.width, pair.height), (2 * W, H));
        let (x, y) = centroid(&pair, 0, W);
        let r = ((dx + 0.5_f64).hypot(dy + 0.5)) / norm;
        let want = cfg.forward(r) * norm;
        let got = (x - cx).hypot(y - cy);
        assert!(
            (got - want).abs() < 1.5,
            "r {r:.3}: at {got:.1} px, model {want:.1} px"
        );
        // The right eye is the same picture (no cut).
        let (xr, _) = centroid(&pair, W, 2 * W);
        assert!((xr - W as f64 - x).abs() < 0.5);
    }
}

#[test]
fn the_default_cardboard_correction_bows_straight_lines_outward() {
    let mut vr = VrView::new(&LensConfig::default(), 90).unwrap();
    let mut img = black();
    let y0 = 100;
    for x in 0..W {
        for dy in 0..3 {
            paint(&mut img, x, y0 + dy);
        }
    }
    let pair = vr.pair(&img).unwrap();
    let eye = pair.width / 2;
    let line_y = |col: u32| -> f64 {
        let (mut s, mut n) = (0.0, 0.0);
        for y in 0..pair.height {
            let v = pair.pixel(col, y).unwrap()[0] as f64;
            if v > 30.0 {
                s += y as f64 * v;
                n += v;
            }
        }
        if n > 0.0 {
            s / n
        } else {
            f64::NAN
        }
    };
    let cy = (H as f64 - 1.0) / 2.0;
    let mid = line_y(eye / 2);
    // Look where the line still shows, towards the edge.
    let edge = (5..eye / 2)
        .map(line_y)
        .find(|y| y.is_finite())
        .expect("the line shows somewhere left of the centre");
    assert!(
        (cy - mid) > (cy - edge) + 5.0,
        "barrel: the middle of the line ({mid:.1}) is farther from the centre than its end ({edge:.1})"
    );
}

#[test]
fn the_eyes_are_cut_by_the_configured_shift() {
    let mut vr = VrView::new(&LensConfig::stereo_only(), 90).unwrap();
    let mut img = black();
    let x0 = 200;
    for y in 0..H {
        paint(&mut img, x0, y);
    }
    let pair = vr.pair(&img).unwrap();
    let cut = W / 16;
    let eye = W - cut;
    assert_eq!(pair.width, 2 * eye);
    let (xl, _) = centroid(&pair, 0, eye);
    let (xr, _) = centroid(&pair, eye, 2 * eye);
    assert!(
        (xl - x0 as f64).abs() < 0.5,
        "left eye keeps the left part: {xl}"
    );
    assert!(
        (xr - eye as f64 - (x0 - cut) as f64).abs() < 0.5,
        "right eye is cut by {cut} from the left: {xr}"
    );
}

#[test]
fn the_tables_are_built_once_per_size() {
    let mut vr = VrView::new(&LensConfig::default(), 80).unwrap();
    for _ in 0..3 {
        let f = vr.process(&black()).unwrap();
        assert_eq!((f.width, f.height), (2 * (W - W / 16), H));
        assert_eq!(&f.jpeg[..2], &[0xFF, 0xD8], "a JPEG");
    }
    assert_eq!(vr.tables_built(), 1);
    vr.process(&Image::filled(320, 240, [9, 9, 9, 255]))
        .unwrap();
    assert_eq!(vr.tables_built(), 2);
    assert!(VrView::new(&LensConfig::default(), 0).is_err());
    assert!(vr
        .process(&Image {
            width: 10,
            height: 10,
            data: vec![0; 7]
        })
        .is_err());
}

/// A test scene: a gradient with a bright square, as a VR pair.
fn scene_frame(k: u32) -> Image {
    let mut img = Image::filled(W, H, [0, 0, 0, 255]);
    for y in 0..H {
        for x in 0..W {
            let i = ((y * W + x) * 4) as usize;
            let on = (x + 4 * k) % W / 80 == 3 && y / 80 == 2;
            img.data[i] = if on { 250 } else { (x / 4) as u8 };
            img.data[i + 1] = (y / 3) as u8;
            img.data[i + 2] = 120;
        }
    }
    img
}

/// Publishes VR frames at about 24 fps on a thread until it is told to stop (or, should the test
/// hang, a deadline no healthy run comes near). How long the machine takes to read them does not
/// decide what the test sees: the readers stop it once they have what they need.
struct Publisher {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<u64>,
}

impl Publisher {
    fn start(server: std::sync::Arc<MjpegServer>) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread = std::thread::spawn({
            let stop = stop.clone();
            move || {
                let mut vr = VrView::new(&LensConfig::default(), 80).unwrap();
                let start = Instant::now();
                let mut k = 0;
                while !stop.load(std::sync::atomic::Ordering::Acquire) && start.elapsed() < HANG {
                    let f = vr.process(&scene_frame(k)).unwrap();
                    server.publish(f, Some(42.0));
                    k += 1;
                    std::thread::sleep(Duration::from_millis(41));
                }
                k as u64
            }
        });
        Publisher { stop, thread }
    }

    /// Stop publishing; returns how many frames were published.
    fn stop(self) -> u64 {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        self.thread.join().unwrap()
    }
}

fn get(addr: std::net::SocketAddr, path: &str) -> (String, Vec<u8>) {
    request(TcpStream::connect(addr).unwrap(), path)
}

/// GET `path` on `s`: the response's head and body.
fn request(mut s: TcpStream, path: &str) -> (String, Vec<u8>) {
    s.set_read_timeout(Some(HANG)).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let mut all = Vec::new();
    s.read_to_end(&mut all).unwrap();
    let split = all.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
    (
        String::from_utf8_lossy(&all[..split]).to_string(),
        all[split + 4..].to_vec(),
    )
}

/// Read `n` multipart JPEG parts from `/stream.mjpg`: returns the parts' JPEG bytes, decoded by
/// the caller once the reading is done, so that a reader's own speed does not make it skip frames.
/// The read timeout is the hang deadline: a loaded machine may be slow, never that slow.
fn read_parts(addr: std::net::SocketAddr, n: usize) -> Vec<Vec<u8>> {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(HANG)).unwrap();
    write!(s, "GET /stream.mjpg HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
    let mut buf = Vec::new();
    let mut chunk = [0u8; 65536];
    let head_end = loop {
        let k = s.read(&mut chunk).unwrap();
        assert!(k > 0);
        buf.extend_from_slice(&chunk[..k]);
        if let Some(p) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break p + 4;
        }
    };
    let head = String::from_utf8_lossy(&buf[..head_end]).to_string();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(
        head.contains("multipart/x-mixed-replace; boundary=teletwinframe"),
        "{head}"
    );
    let mut rest = buf[head_end..].to_vec();
    let mut parts = Vec::new();
    while parts.len() < n {
        // A part: boundary line, headers, blank line, Content-Length bytes, CRLF.
        if let Some(p) = rest.windows(4).position(|w| w == b"\r\n\r\n") {
            let h = String::from_utf8_lossy(&rest[..p]).to_string();
            assert!(h.starts_with("--teletwinframe"), "{h}");
            let len: usize = h
                .lines()
                .find_map(|l| l.strip_prefix("Content-Length: "))
                .unwrap()
                .trim()
                .parse()
                .unwrap();
            if rest.len() >= p + 4 + len + 2 {
                parts.push(rest[p + 4..p + 4 + len].to_vec());
                rest.drain(..p + 4 + len + 2);
                continue;
            }
        }
        let k = s.read(&mut chunk).unwrap();
        assert!(k > 0, "the stream ended");
        rest.extend_from_slice(&chunk[..k]);
    }
    parts
}

/// The size of a JPEG, which must decode.
fn jpeg_size(jpeg: &[u8]) -> (u32, u32) {
    let img =
        image::load_from_memory_with_format(jpeg, image::ImageFormat::Jpeg).expect("a valid JPEG");
    (img.width(), img.height())
}

#[test]
fn several_clients_get_valid_jpeg_parts_and_slow_ones_do_not_hold_others_back() {
    let server = std::sync::Arc::new(MjpegServer::start("127.0.0.1:0").unwrap());
    let addr = server.addr();
    let publisher = Publisher::start(server.clone());
    // A client that connects and never reads, and one that vanishes at once.
    let mut stalled = TcpStream::connect(addr).unwrap();
    write!(stalled, "GET /stream.mjpg HTTP/1.1\r\n\r\n").unwrap();
    {
        let mut gone = TcpStream::connect(addr).unwrap();
        write!(gone, "GET /stream.mjpg HTTP/1.1\r\n\r\n").unwrap();
    }
    const PARTS: usize = 36;
    let readers: Vec<_> = (0..3)
        .map(|_| {
            let server = server.clone();
            std::thread::spawn(move || {
                let before = server.stats().frames_published;
                let parts = read_parts(addr, PARTS);
                (parts, server.stats().frames_published - before)
            })
        })
        .collect();
    let results: Vec<_> = readers.into_iter().map(|r| r.join().unwrap()).collect();
    let published_total = publisher.stop();
    for (parts, published) in results {
        let sizes: Vec<_> = parts.iter().map(|j| jpeg_size(j)).collect();
        assert!(
            sizes.iter().all(|s| *s == (2 * (W - W / 16), H)),
            "{sizes:?}"
        );
        // The stalled client did not hold this one back: it got (nearly) every frame published
        // while it read (the newest at connecting, then each new one), rather than skipping frames
        // while waiting. Counted, not timed: the publisher ran for as long as the readers needed.
        assert!(
            PARTS as f64 >= 0.8 * published as f64 - 2.0,
            "{PARTS} frames received while {published} were published"
        );
    }
    let (head, body) = get(addr, "/frame.jpg");
    assert!(head.contains("image/jpeg"));
    assert_eq!(&body[..2], &[0xFF, 0xD8]);
    let (head, body) = get(addr, "/stats");
    assert!(head.contains("application/json"));
    let stats: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(
        stats["frames_published"].as_u64(),
        Some(published_total),
        "{stats}"
    );
    assert!(published_total >= PARTS as u64, "{stats}");
    // A rate is reported (its value depends on how fast this machine makes the frames).
    let fps = stats["fps"].as_f64().unwrap();
    assert!(fps > 0.0 && fps.is_finite(), "{stats}");
    assert_eq!(stats["glass_to_glass_ms"].as_f64(), Some(42.0));
    let (head, _) = get(addr, "/nothing");
    assert!(head.starts_with("HTTP/1.1 404"), "{head}");
    let (head, body) = get(addr, "/");
    assert!(head.contains("text/html"));
    assert!(String::from_utf8_lossy(&body).contains("/stream.mjpg"));
    drop(stalled);
    // The vanished and the stalled clients are gone once the stream notices (a write to them
    // fails or times out): new frames make it try.
    let t0 = Instant::now();
    while server.stats().clients > 0 && t0.elapsed() < HANG {
        std::thread::sleep(Duration::from_millis(50));
        server.publish(
            VrView::new(&LensConfig::default(), 50)
                .unwrap()
                .process(&black())
                .unwrap(),
            None,
        );
    }
    assert_eq!(server.stats().clients, 0);
}

#[test]
fn the_page_off_loopback_needs_its_token() {
    use teletwin::vr::server::Access;
    assert_eq!(
        Access::for_address("127.0.0.1:8080", None, false),
        Access::Open
    );
    let Access::Token(t) = Access::for_address("0.0.0.0:8080", None, false) else {
        panic!("a token off loopback");
    };
    assert!(
        t.len() == 32 && t.chars().all(|c| c.is_ascii_hexdigit()),
        "{t}"
    );
    assert_ne!(
        Access::for_address("0.0.0.0:8080", None, false),
        Access::Token(t)
    );
    assert_eq!(
        Access::for_address("0.0.0.0:8080", None, true),
        Access::Open
    );
    let server = MjpegServer::start_with("127.0.0.1:0", Access::Token("s3cret".into())).unwrap();
    let addr = server.addr();
    assert!(server.url().ends_with("/?token=s3cret"), "{}", server.url());
    for path in [
        "/",
        "/stream.mjpg",
        "/frame.jpg",
        "/stats",
        "/?token=wrong",
        "/stats?token=s3cre",
    ] {
        let (head, _) = get(addr, path);
        assert!(head.starts_with("HTTP/1.1 403"), "{path}: {head}");
    }
    let (head, body) = get(addr, "/?token=s3cret");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(String::from_utf8_lossy(&body).contains("/stream.mjpg?token=s3cret"));
    let (_, body) = get(addr, "/stats?token=s3cret");
    let stats: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert!(
        stats["datagrams_dropped_by_kernel"].is_null(),
        "not reported yet"
    );
    server.note_rejected(12);
    server.note_kernel_drops(Some(7));
    let (head, body) = get(addr, "/stats?x=1&token=s3cret");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let stats: serde_json::Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(stats["datagrams_rejected"], 12);
    assert_eq!(stats["datagrams_dropped_by_kernel"], 7);
    assert_eq!(stats["forbidden"], 6);
    assert_eq!(server.stats().forbidden, 6);
    let open = MjpegServer::start_with("127.0.0.1:0", Access::Open).unwrap();
    let (head, _) = get(open.addr(), "/");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
}

/// A TCP connection to `to` from the loopback address `from` (any of 127/8).
fn connect_from(from: [u8; 4], to: std::net::SocketAddr) -> std::io::Result<TcpStream> {
    let s = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None)?;
    s.bind(&std::net::SocketAddr::from((from, 0)).into())?;
    s.connect(&to.into())?;
    Ok(s.into())
}

/// A GET of `path` from the loopback address `from`.
fn get_from(from: [u8; 4], addr: std::net::SocketAddr, path: &str) -> (String, Vec<u8>) {
    request(connect_from(from, addr).unwrap(), path)
}

/// How many of `conns` the server still holds open (a non-blocking read would block).
fn held_open(conns: &[TcpStream]) -> usize {
    conns
        .iter()
        .filter(|s| {
            let mut s: &TcpStream = s;
            s.set_nonblocking(true).unwrap();
            let open = matches!(s.read(&mut [0u8; 1]), Err(e) if e.kind() == std::io::ErrorKind::WouldBlock);
            s.set_nonblocking(false).unwrap();
            open
        })
        .count()
}

#[test]
fn stalled_half_open_connections_lock_no_one_out() {
    use teletwin::vr::server::{MAX_CLIENTS, MAX_PENDING_PER_SOURCE};
    let server = MjpegServer::start("127.0.0.1:0").unwrap();
    let addr = server.addr();
    // More connections than there are streaming slots, each sending a request line and then
    // nothing (slowloris clients), from three addresses, each as many as one may hold.
    let sources = MAX_CLIENTS / MAX_PENDING_PER_SOURCE + 1;
    let stalled: Vec<TcpStream> = (0..sources * MAX_PENDING_PER_SOURCE)
        .map(|k| {
            let mut s =
                connect_from([127, 0, 0, 1 + (k / MAX_PENDING_PER_SOURCE) as u8], addr).unwrap();
            write!(s, "GET /stream.mjpg HTTP/1.1\r\n").unwrap();
            s
        })
        .collect();
    assert!(stalled.len() > MAX_CLIENTS);
    let (head, body) = get_from([127, 0, 0, 9], addr, "/");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(String::from_utf8_lossy(&body).contains("/stream.mjpg"));
    // Served at once, not after the stalled ones time out: when the page came, the server still
    // held every stalled connection open (it closes them when their time to send a head is up).
    // Observed, not timed.
    assert_eq!(
        held_open(&stalled),
        stalled.len(),
        "the page waited for the stalled clients"
    );
    // The stalled ones are closed once their time to send a head is up.
    for mut s in stalled {
        s.set_read_timeout(Some(HANG)).unwrap();
        let mut buf = Vec::new();
        let _ = s.read_to_end(&mut buf);
        let text = String::from_utf8_lossy(&buf);
        assert!(
            text.is_empty() || text.starts_with("HTTP/1.1 400"),
            "{text}"
        );
    }
    assert_eq!(server.stats().clients, 0);
}

/// 500 half-open connections from one address and another address reconnecting as fast as it
/// can leave a client from a third served while the flood goes on: one address holds at most
/// its share of the slots, the rest of its connections are closed at once.
#[test]
fn a_connection_flood_from_one_address_leaves_others_served() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use teletwin::vr::server::{MAX_CLIENTS_PER_SOURCE, MAX_PENDING_PER_SOURCE};
    let server = MjpegServer::start("127.0.0.1:0").unwrap();
    let addr = server.addr();
    let flood: Vec<TcpStream> = (0..500)
        .filter_map(|_| {
            let mut s = connect_from([127, 0, 0, 1], addr).ok()?;
            let _ = write!(s, "GET /stream.mjpg HTTP/1.1\r\n");
            Some(s)
        })
        .collect();
    let stop = AtomicBool::new(false);
    std::thread::scope(|sc| {
        sc.spawn(|| {
            while !stop.load(Ordering::Acquire) {
                if let Ok(mut s) = connect_from([127, 0, 0, 2], addr) {
                    let _ = write!(s, "GET / HTTP/1.1\r\n");
                }
            }
        });
        // A legitimate client, its page and a stream, while both go on.
        for _ in 0..10 {
            let (head, _) = get_from([127, 0, 0, 3], addr, "/");
            assert!(head.starts_with("HTTP/1.1 200"), "{head}");
        }
        stop.store(true, Ordering::Release);
    });
    // The flood still held: its share, the rest closed on arrival. The server's accept loop
    // counts a refusal when it reaches that connection, which on a loaded machine can be after
    // the client's connect returned: wait for it (bounded), then check.
    let want = (500 - MAX_PENDING_PER_SOURCE) as u64;
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while server.stats().refused < want && std::time::Instant::now() < deadline {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let held = held_open(&flood);
    assert!(held <= MAX_PENDING_PER_SOURCE, "{held} held open");
    let refused = server.stats().refused;
    assert!(refused >= want, "{refused} refused, {want} expected");
    drop(flood);
    // Streams: one address gets its share, then 503; another still streams.
    server.publish(
        teletwin::vr::VrFrame {
            jpeg: vec![0xFF, 0xD8, 0xFF, 0xD9],
            width: 1,
            height: 1,
            header: None,
            frame_id: None,
        },
        None,
    );
    let streams: Vec<TcpStream> = (0..MAX_CLIENTS_PER_SOURCE)
        .map(|_| {
            let mut s = connect_from([127, 0, 0, 4], addr).unwrap();
            write!(s, "GET /stream.mjpg HTTP/1.1\r\n\r\n").unwrap();
            s
        })
        .collect();
    common::wait_until("the streams to start", || {
        server.stats().clients == MAX_CLIENTS_PER_SOURCE
    });
    let (head, _) = get_from([127, 0, 0, 4], addr, "/stream.mjpg");
    assert!(head.starts_with("HTTP/1.1 503"), "{head}");
    let mut other = connect_from([127, 0, 0, 5], addr).unwrap();
    write!(other, "GET /stream.mjpg HTTP/1.1\r\n\r\n").unwrap();
    other.set_read_timeout(Some(HANG)).unwrap();
    let mut first = [0u8; 15];
    other.read_exact(&mut first).unwrap();
    assert_eq!(&first, b"HTTP/1.1 200 OK");
    drop(streams);
}

/// A headless Chromium's screenshot of `url` into `shot`, `timeout_ms` after it starts loading.
fn chromium_screenshot(
    url: &str,
    shot: &std::path::Path,
    profile: &std::path::Path,
    timeout_ms: u32,
) -> std::process::Output {
    std::process::Command::new("chromium")
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            "--window-size=1200,480",
        ])
        .arg(format!("--timeout={timeout_ms}"))
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", shot.display()))
        .arg(url)
        .output()
        .expect("chromium (scripts/setup.sh installs it)")
}

#[test]
fn a_real_browser_shows_two_eye_images_side_by_side() {
    let server = std::sync::Arc::new(MjpegServer::start("127.0.0.1:0").unwrap());
    let addr = server.addr();
    // Frames keep coming for as long as the browser takes, however loaded the machine.
    let publisher = Publisher::start(server.clone());
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("page.png");
    let profile = dir.path().join("profile");
    let o = chromium_screenshot(&format!("http://{addr}/"), &shot, &profile, 4000);
    publisher.stop();
    assert!(
        shot.exists(),
        "no screenshot: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let img = image::open(&shot).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    let lit = |x0: u32, x1: u32| {
        let mut n = 0;
        for y in 0..h {
            for x in x0..x1 {
                let p = img.get_pixel(x, y);
                if p[0] as u32 + p[1] as u32 + p[2] as u32 > 60 {
                    n += 1;
                }
            }
        }
        n as f64 / ((x1 - x0) * h) as f64
    };
    let (left, right) = (lit(0, w / 2), lit(w / 2, w));
    println!("lit: left {left:.2}, right {right:.2}");
    assert!(
        left > 0.3 && right > 0.3,
        "left {left:.2}, right {right:.2}"
    );
    assert!(server.stats().frames_served > 0);
}

/// `teletwin run` at 800 ms with the VR page, and a headless Chromium's screenshot of the page a
/// few seconds in: the share of each eye's pixels in the ghost's cyan (green and blue well above
/// red).
fn cyan_in_each_eye(display: &str) -> (f64, f64) {
    let port = common::free_tcp_port();
    let mut run = std::process::Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        // Longer than any screenshot takes; stopped by Ctrl-C once the screenshot is taken, so
        // that a slow browser start on a loaded machine never finds the session over.
        .args(["run", "--latency-ms", "800", "--duration", "300"])
        .args(["--display", display, "--vr", &format!("127.0.0.1:{port}")])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(started.elapsed() < HANG, "the VR page did not start");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    let dir = tempfile::tempdir().unwrap();
    let shot = dir.path().join("page.png");
    let url = format!("http://127.0.0.1:{port}/");
    let o = chromium_screenshot(&url, &shot, &dir.path().join("profile"), 5000);
    let stopped = std::process::Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .unwrap();
    assert!(stopped.success());
    assert!(run.wait().unwrap().success());
    assert!(
        shot.exists(),
        "no screenshot: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let img = image::open(&shot).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    let cyan = |x0: u32, x1: u32| {
        let mut n = 0;
        for y in 0..h {
            for x in x0..x1 {
                let p = img.get_pixel(x, y);
                let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
                if g > r + 25 && b > r + 15 {
                    n += 1;
                }
            }
        }
        n as f64 / ((x1 - x0) * h) as f64
    };
    (cyan(0, w / 2), cyan(w / 2, w))
}

#[test]
fn a_real_browser_shows_the_ghost_in_both_eyes() {
    let (vl, vr) = cyan_in_each_eye("video");
    let (gl, gr) = cyan_in_each_eye("ghost");
    println!("cyan share: video {vl:.4} / {vr:.4}, ghost {gl:.4} / {gr:.4}");
    assert!(gl > 0.005 && gr > 0.005, "ghost: {gl:.4} / {gr:.4}");
    assert!(
        gl > 3.0 * vl && gr > 3.0 * vr,
        "video {vl:.4} / {vr:.4}, ghost {gl:.4} / {gr:.4}"
    );
}

/// `teletwin vr` serves with the same access rule as `run --vr`: bound off loopback it makes a
/// token (or takes `--token`) and prints the URL with it, and the page answers only with it;
/// `--no-token` opens it (with a warning).
#[test]
fn teletwin_vr_honours_its_token_off_loopback() {
    use std::io::BufRead;
    let serve = |extra: &[&str]| -> (std::process::Child, String, String) {
        let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_teletwin"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args([
                "vr",
                "--input",
                "backgrounds/lab.png",
                "--serve",
                "0.0.0.0:0",
            ])
            .args(["--duration", "300"])
            .args(extra)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        while !line.contains(" on http://") {
            line.clear();
            assert!(out.read_line(&mut line).unwrap() > 0, "no address printed");
        }
        let url = line.trim().rsplit(" on ").next().unwrap().to_string();
        let mut err = String::new();
        let stderr = child.stderr.take().unwrap();
        // The warning, if any, comes before the address.
        let mut e = std::io::BufReader::new(stderr);
        if extra.contains(&"--no-token") {
            e.read_line(&mut err).unwrap();
        }
        (child, url, err)
    };
    let port = |url: &str| -> std::net::SocketAddr {
        let hostport = url.trim_start_matches("http://").split('/').next().unwrap();
        let p: u16 = hostport.rsplit(':').next().unwrap().parse().unwrap();
        std::net::SocketAddr::from(([127, 0, 0, 1], p))
    };
    let stop = |mut c: std::process::Child| {
        std::process::Command::new("kill")
            .args(["-INT", &c.id().to_string()])
            .status()
            .unwrap();
        common::wait_until("teletwin vr to stop", || c.try_wait().unwrap().is_some());
    };
    // A token of its own, printed with the address.
    let (child, url, _) = serve(&[]);
    let token = url.split("?token=").nth(1).unwrap_or_default().to_string();
    assert!(token.len() >= 16, "{url}");
    let addr = port(&url);
    assert!(get(addr, "/stats").0.starts_with("HTTP/1.1 403"));
    assert!(get(addr, &format!("/stats?token={token}x"))
        .0
        .starts_with("HTTP/1.1 403"));
    assert!(get(addr, &format!("/stats?token={token}"))
        .0
        .starts_with("HTTP/1.1 200"));
    stop(child);
    // The one given.
    let (child, url, _) = serve(&["--token", "s3cret-s3cret-s3cret"]);
    assert!(url.ends_with("/?token=s3cret-s3cret-s3cret"), "{url}");
    let addr = port(&url);
    assert!(get(addr, "/stats?token=s3cret-s3cret-s3cret")
        .0
        .starts_with("HTTP/1.1 200"));
    assert!(get(addr, "/stats").0.starts_with("HTTP/1.1 403"));
    stop(child);
    // None, said so.
    let (child, url, err) = serve(&["--no-token"]);
    assert!(!url.contains("token"), "{url}");
    assert!(err.contains("open to anyone"), "{err}");
    assert!(get(port(&url), "/stats").0.starts_with("HTTP/1.1 200"));
    stop(child);
}
