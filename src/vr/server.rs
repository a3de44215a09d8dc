//! Motion JPEG over HTTP for a phone in a Cardboard (thesis 3.1).
//!
//! - `/` — the page: full screen, no scrolling, the stream filling the screen (letterboxed), and
//!   a button that enters full screen and locks the phone in landscape where the browser allows;
//! - `/stream.mjpg` — `multipart/x-mixed-replace` JPEG parts, one per published frame;
//! - `/frame.jpg` — the newest frame;
//! - `/stats` — JSON: frames published and served, the publishing rate, the newest frame's
//!   glass-to-glass latency, the clients streaming now.
//!
//! Each connection has its own thread. Its request head is parsed with `httparse` (the parser
//! hyper uses) and must arrive whole within [`HEAD_TIMEOUT`]; at most [`MAX_PENDING`] connections
//! may be sending their heads at once, apart from the [`MAX_CLIENTS`] streaming ones, so clients
//! that open a connection and stall cost a slot for two seconds and lock no one out; one source
//! address may hold at most [`MAX_PENDING_PER_SOURCE`] of those slots and
//! [`MAX_CLIENTS_PER_SOURCE`] streams, so a flood of connections from one address (half-open or
//! reconnecting) is closed at once and leaves everyone else served. A streaming
//! client always gets the *newest* frame: a slow client skips frames instead of queueing them, so
//! no client slows another and memory does not grow; a client that stops reading is dropped
//! after a write timeout, one that disconnects costs nothing. The server binds what it is given;
//! the command line gives 127.0.0.1 unless another address is asked for.
//!
//! **Access.** A server bound to a loopback address serves anyone on this machine; one bound to
//! any other address serves only requests that carry its access token (`?token=…` on every path:
//! the page, the stream, the frame and the stats), as notebook servers do — a random one unless
//! one is given, or none when the caller opts out explicitly ([`Access::for_address`]). A
//! request without the right token gets 403 and nothing else.
//!
//! Why not an HTTP server crate: `tiny_http` hands a streaming response a writer without a
//! write timeout, so a phone that stops reading would hold its thread and slot for ever; `hyper`
//! would bring an async runtime for four routes. The part that is easy to get wrong, parsing
//! the request, is `httparse`'s.

use std::collections::{HashMap, VecDeque};
use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::VrFrame;
use crate::haptics::browser::{BrowserInput, InputStats, MAX_MESSAGE};

/// Most clients streaming at once; more are answered 503.
pub const MAX_CLIENTS: usize = 32;
/// Most connections still sending their request head at once; more are closed at once.
pub const MAX_PENDING: usize = 128;
/// Most connections one source address may have sending their heads at once; more from it are
/// closed at once.
pub const MAX_PENDING_PER_SOURCE: usize = 16;
/// Most streams one source address may hold; more from it are answered 503.
pub const MAX_CLIENTS_PER_SOURCE: usize = 8;
/// How long a connection has to send its whole request head.
pub const HEAD_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest request head read.
const MAX_HEAD: usize = 8192;
const BOUNDARY: &str = "teletwinframe";

const PAGE: &str = r#"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1, maximum-scale=1, user-scalable=no">
<meta name="mobile-web-app-capable" content="yes">
<title>teletwin VR</title>
<style>
  html, body { margin: 0; width: 100%; height: 100%; background: #000; overflow: hidden; }
  #view { position: fixed; inset: 0; width: 100vw; height: 100vh; object-fit: contain; }
  #fs { position: fixed; right: 1em; bottom: 1em; z-index: 2; font: 1.1em sans-serif;
        padding: .6em 1em; border: 0; border-radius: .4em; background: #eee; }
  :fullscreen #fs { display: none; }
</style>
</head>
<body>
<img id="view" src="/stream.mjpg{QUERY}" alt="the remote scene, one picture per eye">
<canvas id="eyes" style="position:fixed;inset:0;width:100vw;height:100vh;object-fit:contain;display:none"></canvas>
<button id="fs" type="button">Full screen</button>
<div id="input" style="position:fixed;left:.5em;bottom:.5em;color:#8f8;font:12px sans-serif;z-index:2"></div>
<div id="notice" style="position:fixed;left:0;right:0;top:40%;display:flex;color:#fff;font:1.2em sans-serif;white-space:pre-line;text-shadow:0 0 6px #000;z-index:3;pointer-events:none"><span style="width:50%;text-align:center"></span><span style="width:50%;text-align:center"></span></div>
<script>
document.getElementById("fs").addEventListener("click", async () => {
  try {
    await document.documentElement.requestFullscreen();
    if (screen.orientation && screen.orientation.lock) await screen.orientation.lock("landscape");
  } catch (e) { /* the browser declined; the page still works */ }
});
// What the session asks the page to show (a study's trial k of n, a break, the end), once over
// each eye's half of the view, so that it reads in a Cardboard too.
setInterval(async () => {
  try {
    const s = await (await fetch("/stats{QUERY}")).json();
    for (const eye of document.querySelectorAll('#notice span')) eye.textContent = s.notice || "";
    // The input's status: the head's once its socket is open, the hand's only where the session
    // reads the page's hand.
    const open = window.ttInputOpen === true;
    const hand = s.input && s.input.hand_rad;
    document.getElementById("input").textContent =
      !open ? "" : window.ttHeadMode ? "head: connected" : hand ? "input: connected" : "";
  } catch (e) { /* the session has ended */ }
}, 400);
// The operator's input, where the session takes it (`--operator browser`): the keys held, drags
// and the wheel, and the phone's tilt, over a WebSocket under the page's own token. Opened with
// `?head` (a phone in a Cardboard), the phone's orientation is the head's instead, sent once per
// displayed frame while it changes, and a mouse drag turns it on a desktop.
(() => {
  const headMode = window.ttHeadMode = new URLSearchParams(location.search).has("head");
  const screenAngle = window.ttScreenAngle = () => (screen.orientation ? screen.orientation.angle : window.orientation || 0);
  let head = null, headSent = null;
  const status = document.getElementById("input");
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/input{QUERY}";
  let ws = null, held = new Set(), grip = false, tilt = null, lastSent = 0;
  const send = window.ttSend = (m) => { if (ws && ws.readyState === 1) ws.send(JSON.stringify(m)); };
  const state = () => { send({ keys: [...held], grip }); lastSent = performance.now(); };
  const open = () => {
    ws = new WebSocket(url);
    ws.onopen = () => { window.ttInputOpen = true; state(); };
    ws.onclose = () => { window.ttInputOpen = false; status.textContent = ""; ws = null; };
  };
  open();
  const moving = ["ArrowLeft", "ArrowRight", "ArrowUp", "ArrowDown", "KeyW", "KeyS", "PageUp", "PageDown"];
  addEventListener("keydown", (e) => {
    if (e.code === "Space") { if (!e.repeat) { grip = !grip; state(); } e.preventDefault(); return; }
    if (moving.includes(e.code)) { if (!held.has(e.code)) { held.add(e.code); state(); } e.preventDefault(); }
  });
  addEventListener("keyup", (e) => { if (held.delete(e.code)) state(); });
  addEventListener("blur", () => { held.clear(); state(); });
  let drag = null;
  addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; });
  addEventListener("pointerup", () => { drag = null; });
  addEventListener("pointermove", (e) => {
    if (!drag) return;
    if (headMode) {
      // Without a phone the head starts upright, looking ahead (a phone held in portrait).
      const h = head || [0, 90, 0];
      const alpha = ((h[0] - 0.2 * (e.clientX - drag[0])) % 360 + 360) % 360;
      const beta = Math.max(-179, Math.min(179, h[1] - 0.2 * (e.clientY - drag[1])));
      head = window.ttHeadDeg = [alpha, beta, h[2]];
    } else {
      send({ drag: [e.clientX - drag[0], e.clientY - drag[1], 0] });
    }
    drag = [e.clientX, e.clientY];
  });
  addEventListener("wheel", (e) => { send({ drag: [0, 0, Math.max(-400, Math.min(400, e.deltaY))] }); });
  addEventListener("deviceorientation", (e) => {
    if (e.beta === null || e.gamma === null) return;
    if (headMode) head = window.ttHeadDeg = [e.alpha === null ? 0 : e.alpha % 360, e.beta, e.gamma];
    else tilt = [e.beta, e.gamma];
  });
  const frame = () => {
    if (head && (!headSent || head.some((v, i) => v !== headSent[i]))) {
      send({ head, screen: screenAngle() });
      headSent = head;
    }
    requestAnimationFrame(frame);
  };
  if (headMode) requestAnimationFrame(frame);
  // Held keys and the tilt are restated every 50 ms: a page that stops saying them stops moving.
  setInterval(() => {
    if (tilt) send({ tilt });
    if (held.size > 0 || performance.now() - lastSent > 250) state();
  }, 50);
})();
// A head-tracked view (`?head`): the frames come as rendered, each with its stamp (the camera's
// turn it was rendered at) in its part's X-Teletwin-Frame header. Just before every display the
// page turns the newest frame from its stamp to the head's newest reading and corrects it for
// the lens, both eyes, in a WebGL shader: the map of teletwin::vr::view::source_point, which
// ttSource mirrors for the share of the view left uncovered (said back as "shown").
(() => {
  if (!window.ttHeadMode) return;
  const ID = [1, 0, 0, 0];
  const qmul = (a, b) => [
    a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
    a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
    a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
    a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]];
  const qconj = (a) => [a[0], -a[1], -a[2], -a[3]];
  const qaxis = (ax, deg) => { const h = deg * Math.PI / 360, s = Math.sin(h); return [Math.cos(h), ax[0] * s, ax[1] * s, ax[2] * s]; };
  // Row-major rotation matrix of a unit quaternion.
  const qmat = ([w, x, y, z]) => [
    1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
    2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
    2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)];
  // DeviceOrientation's intrinsic Z-X'-Y'' angles (Earth <- phone), then the view's frame.
  const viewQ = (h, screenDeg) => qmul(qmul(qmul(qaxis([0, 0, 1], h[0]), qaxis([1, 0, 0], h[1])), qaxis([0, 1, 0], h[2])), qaxis([0, 0, 1], -screenDeg));
  const headTurn = (g) => {
    if (window.ttHeadDeg && g.reference) return qmul(qconj(g.reference), viewQ(window.ttHeadDeg, window.ttScreenAngle()));
    return g.head || ID;
  };
  const radius = (k1, k2, inv, rd) => {
    const fwd = (r) => r * (1 + k1 * r * r + k2 * r * r * r * r);
    if (inv) return fwd(rd);
    let r = rd;
    for (let i = 0; i < 30; i++) {
      const d = 1 + 3 * k1 * r * r + 5 * k2 * r * r * r * r;
      if (Math.abs(d) < 1e-9) return null;
      const step = (fwd(r) - rd) / d;
      r -= step;
      if (Math.abs(step) < 1e-12) break;
    }
    return Math.abs(fwd(r) - rd) < 1e-6 && r >= 0 ? r : null;
  };
  const eyeWidth = (g) => Math.floor(Math.max(g.size[0] - Math.round(Math.abs(g.lens[3]) * g.size[0]), 1));
  // Where in the frame pixel (ex, y) of eye `eye` samples, or null (M: the turn, row-major).
  const ttSource = (g, M, eye, ex, y) => {
    const [w, h] = g.size, [k1, k2, inv, cut] = g.lens;
    const cutPx = Math.round(Math.abs(cut) * w), eyeW = eyeWidth(g);
    const x0 = (eye === 0) === (cut >= 0) ? 0 : cutPx;
    const cx = (eyeW - 1) / 2, cy = (h - 1) / 2, norm = Math.max(Math.hypot(cx, cy), 1);
    const dx = ex - cx, dy = y - cy, rd = Math.hypot(dx, dy) / norm;
    let k = 1;
    if (rd > 1e-12) {
      const rs = radius(k1, k2, inv > 0.5, rd);
      if (rs === null) return null;
      k = rs / rd;
    }
    const xv = x0 + cx + dx * k, yv = cy + dy * k;
    const u = (2 * (xv + 0.5) / w - 1) * g.fields.view_tan[0];
    const v = (1 - 2 * (yv + 0.5) / h) * g.fields.view_tan[1];
    const d = [M[0] * u + M[1] * v - M[2], M[3] * u + M[4] * v - M[5], M[6] * u + M[7] * v - M[8]];
    if (d[2] >= -1e-9) return null;
    const xs = (d[0] / -d[2] / g.fields.rendered_tan[0] + 1) * 0.5 * w - 0.5;
    const ys = (1 - d[1] / -d[2] / g.fields.rendered_tan[1]) * 0.5 * h - 0.5;
    return xs >= -0.5 && xs <= w - 0.5 && ys >= -0.5 && ys <= h - 0.5 ? [xs, ys] : null;
  };
  window.ttReproject = (g, turn, eye, ex, y) => ttSource(g, qmat(turn), eye, ex, y);
  const uncovered = (g, M) => {
    const N = 32, eyeW = eyeWidth(g), rest = qmat(ID);
    let bare = 0, seen = 0;
    for (let eye = 0; eye < 2; eye++) for (let i = 0; i < N; i++) for (let j = 0; j < N; j++) {
      const ex = (i + 0.5) / N * eyeW - 0.5, y = (j + 0.5) / N * g.size[1] - 0.5;
      if (ttSource(g, rest, eye, ex, y) === null) continue;
      seen++;
      if (ttSource(g, M, eye, ex, y) === null) bare++;
    }
    return bare / Math.max(seen, 1);
  };
  const view = window.ttView = { frames: 0, shown: 0, frame: null, stamp: null, header: null, uncovered: null, webgl: false };
  const canvas = document.getElementById("eyes");
  const gl = canvas.getContext("webgl", { preserveDrawingBuffer: true });
  if (!gl) return;
  view.webgl = true;
  const shader = (kind, text) => { const s = gl.createShader(kind); gl.shaderSource(s, text); gl.compileShader(s); return s; };
  const prog = gl.createProgram();
  gl.attachShader(prog, shader(gl.VERTEX_SHADER, "attribute vec2 p; void main() { gl_Position = vec4(p, 0.0, 1.0); }"));
  gl.attachShader(prog, shader(gl.FRAGMENT_SHADER, `precision highp float;
uniform sampler2D frame; uniform mat3 turn; uniform vec2 size; uniform vec4 lens; uniform vec4 fields;
uniform float eyeW; uniform float cutPx; uniform float plain;
float fwd(float r) { float r2 = r * r; return r * (1.0 + lens.x * r2 + lens.y * r2 * r2); }
void main() {
  float col = gl_FragCoord.x - 0.5, row = size.y - 0.5 - gl_FragCoord.y;
  if (plain > 0.5) { gl_FragColor = texture2D(frame, vec2((col + 0.5) / (2.0 * eyeW), (row + 0.5) / size.y)); return; }
  float eye = col < eyeW ? 0.0 : 1.0, ex = col - eye * eyeW;
  float x0 = ((eye < 0.5) == (lens.w >= 0.0)) ? 0.0 : cutPx;
  vec2 c = vec2((eyeW - 1.0) / 2.0, (size.y - 1.0) / 2.0);
  vec2 d = vec2(ex, row) - c;
  float rd = length(d) / max(length(c), 1.0), k = 1.0;
  if (rd > 1e-6) {
    float r = rd;
    if (lens.z > 0.5) { r = fwd(rd); } else {
      for (int i = 0; i < 20; i++) { float dr = 1.0 + 3.0 * lens.x * r * r + 5.0 * lens.y * r * r * r * r; r -= (fwd(r) - rd) / dr; }
    }
    k = r / rd;
  }
  vec2 pv = vec2(x0, 0.0) + c + d * k;
  vec3 dir = turn * vec3((2.0 * (pv.x + 0.5) / size.x - 1.0) * fields.x, (1.0 - 2.0 * (pv.y + 0.5) / size.y) * fields.y, -1.0);
  if (dir.z > -1e-6) { gl_FragColor = vec4(0.0, 0.0, 0.0, 1.0); return; }
  vec2 s = vec2((dir.x / -dir.z / fields.z + 1.0) * 0.5, (1.0 - dir.y / -dir.z / fields.w) * 0.5);
  if (s.x < 0.0 || s.x > 1.0 || s.y < 0.0 || s.y > 1.0) { gl_FragColor = vec4(0.0, 0.0, 0.0, 1.0); return; }
  gl_FragColor = texture2D(frame, s);
}`));
  gl.linkProgram(prog);
  gl.useProgram(prog);
  const buf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, buf);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 1, -1, -1, 1, 1, 1]), gl.STATIC_DRAW);
  const loc = gl.getAttribLocation(prog, "p");
  gl.enableVertexAttribArray(loc);
  gl.vertexAttribPointer(loc, 2, gl.FLOAT, false, 0, 0);
  const tex = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_2D, tex);
  for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR], [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE]])
    gl.texParameteri(gl.TEXTURE_2D, k, v);
  const u = (n) => gl.getUniformLocation(prog, n);
  document.getElementById("view").style.display = "none";
  canvas.style.display = "block";
  let pending = null, current = null, fresh = false, drawnHead = null;
  const got = (jpeg, header) => {
    createImageBitmap(new Blob([jpeg], { type: "image/jpeg" })).then((bmp) => {
      if (pending && pending.bmp.close) pending.bmp.close();
      pending = { bmp, header: header ? JSON.parse(header) : null };
      view.frames++;
    }).catch(() => {});
  };
  // The stream read part by part, so that each picture keeps its header.
  (async () => {
    const res = await fetch("/stream.mjpg{QUERY}");
    const reader = res.body.getReader();
    let data = new Uint8Array(0);
    const end = () => {
      for (let i = 0; i + 3 < data.length; i++)
        if (data[i] === 13 && data[i + 1] === 10 && data[i + 2] === 13 && data[i + 3] === 10) return i;
      return -1;
    };
    for (;;) {
      const e = end();
      if (e >= 0) {
        const head = new TextDecoder().decode(data.subarray(0, e));
        const len = parseInt((head.match(/Content-Length: *(\d+)/i) || [])[1], 10);
        const header = (head.match(/X-Teletwin-Frame: *(.*)/i) || [])[1];
        if (len >= 0 && data.length >= e + 4 + len) {
          got(data.slice(e + 4, e + 4 + len), header);
          data = data.slice(e + 4 + len);
          continue;
        }
      }
      const { value, done } = await reader.read();
      if (done) return;
      const n = new Uint8Array(data.length + value.length);
      n.set(data);
      n.set(value, data.length);
      data = n;
    }
  })().catch(() => {});
  const draw = () => {
    requestAnimationFrame(draw);
    view.draws = (view.draws || 0) + 1;
    try { drawNow(); } catch (e) { view.error = String(e); }
  };
  const drawNow = () => {
    // Drawn again when a frame comes or the head has moved since the last drawing (nothing
    // else changes the view).
    const headNow = JSON.stringify([window.ttHeadDeg || null, window.ttScreenAngle()]);
    if (!pending && headNow === drawnHead) return;
    drawnHead = headNow;
    if (pending) {
      current = pending;
      pending = null;
      fresh = true;
      gl.bindTexture(gl.TEXTURE_2D, tex);
      gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA, gl.RGBA, gl.UNSIGNED_BYTE, current.bmp);
    }
    if (!current) return;
    const g = current.header;
    const w = current.bmp.width, h = current.bmp.height;
    const eyeW = g ? eyeWidth(g) : w / 2;
    if (canvas.width !== 2 * eyeW || canvas.height !== h) { canvas.width = 2 * eyeW; canvas.height = h; }
    gl.viewport(0, 0, canvas.width, canvas.height);
    const M = g ? qmat(qmul(qconj(g.stamp || ID), headTurn(g))) : qmat(ID);
    gl.uniformMatrix3fv(u("turn"), false, [M[0], M[3], M[6], M[1], M[4], M[7], M[2], M[5], M[8]]);
    gl.uniform2f(u("size"), w, h);
    gl.uniform1f(u("plain"), g ? 0 : 1);
    gl.uniform1f(u("eyeW"), eyeW);
    if (g) {
      gl.uniform4f(u("lens"), g.lens[0], g.lens[1], g.lens[2], g.lens[3]);
      gl.uniform4f(u("fields"), g.fields.view_tan[0], g.fields.view_tan[1], g.fields.rendered_tan[0], g.fields.rendered_tan[1]);
      gl.uniform1f(u("cutPx"), Math.round(Math.abs(g.lens[3]) * g.size[0]));
    }
    gl.drawArrays(gl.TRIANGLE_STRIP, 0, 4);
    if (fresh && g) {
      fresh = false;
      view.shown++;
      view.frame = g.frame;
      view.stamp = g.stamp;
      view.header = g;
      view.uncovered = uncovered(g, M);
      if (window.ttSend) window.ttSend({ shown: [g.frame, view.uncovered] });
    }
  };
  requestAnimationFrame(draw);
})();
</script>
</body>
</html>
"#;

/// Who may use the server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Access {
    /// Anyone who reaches the address.
    Open,
    /// Requests that carry `?token=` this.
    Token(String),
}

impl Access {
    /// The access for a server on `addr`: open on a loopback address; else `token` if given,
    /// open if `no_token` (the caller opted out), or a fresh random token.
    pub fn for_address(addr: &str, token: Option<String>, no_token: bool) -> Self {
        let loopback = addr
            .to_socket_addrs()
            .ok()
            .and_then(|mut a| a.next())
            .is_some_and(|a| a.ip().is_loopback());
        match (token, no_token) {
            (Some(t), _) => Access::Token(t),
            (None, true) => Access::Open,
            (None, false) if loopback => Access::Open,
            (None, false) => Access::Token(random_token()),
        }
    }

    /// The query to add to a URL of the server (`?token=…`, or nothing).
    pub fn query(&self) -> String {
        match self {
            Access::Open => String::new(),
            Access::Token(t) => format!("?token={t}"),
        }
    }

    fn allows(&self, query: &str) -> bool {
        let Access::Token(want) = self else {
            return true;
        };
        query.split('&').any(|kv| {
            kv.strip_prefix("token=").is_some_and(|got| {
                // Compared in time independent of where they differ.
                got.len() == want.len()
                    && got
                        .bytes()
                        .zip(want.bytes())
                        .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                        == 0
            })
        })
    }
}

/// 128 random bits as 32 hex digits.
fn random_token() -> String {
    let mut b = [0u8; 16];
    let filled = std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b));
    if filled.is_err() {
        // No system randomness: fall back on the clock and the process (still unguessable
        // from the network in practice, and said so by being rare).
        let n = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0)
            ^ ((std::process::id() as u128) << 64);
        b = n.to_le_bytes();
    }
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// A frame as published.
#[derive(Debug)]
struct Published {
    jpeg: Vec<u8>,
    g2g_ms: Option<f64>,
    /// A head-tracked view's frame header (JSON, one line), sent as the part's
    /// `X-Teletwin-Frame` header.
    header: Option<String>,
}

#[derive(Debug, Default)]
struct Latest {
    seq: u64,
    frame: Option<Arc<Published>>,
}

#[derive(Debug)]
struct Shared {
    access: Access,
    latest: Mutex<Latest>,
    changed: Condvar,
    stop: AtomicBool,
    clients: AtomicUsize,
    pending: AtomicUsize,
    forbidden: AtomicU64,
    datagrams_rejected: AtomicU64,
    kernel_drops: Mutex<Option<u64>>,
    video: Mutex<serde_json::Value>,
    served: AtomicU64,
    published: AtomicU64,
    refused: AtomicU64,
    recent: Mutex<VecDeque<Instant>>,
    /// Per source address: connections sending their heads, and streams.
    sources: Mutex<HashMap<IpAddr, [usize; 2]>>,
    /// Where the page's input goes (`/input`), when the session takes it.
    input: Option<BrowserInput>,
    /// What the page shows over the view (a study's "trial k of n", a break, the end).
    notice: Mutex<String>,
    /// Head-tracked frames published lately: their numbers and when.
    published_at: Mutex<VecDeque<(u32, Instant)>>,
    /// From a head-tracked frame's publishing to the page's word that it displayed it, ms (the
    /// page's stage; at most [`PAGE_SAMPLES`] kept).
    page_ms: Mutex<Vec<f64>>,
}

/// Most page-stage samples kept (an hour at 24 fps).
pub const PAGE_SAMPLES: usize = 86_400;

impl Shared {
    /// A head-tracked page said it displayed `frame`, its word arriving `at`.
    fn displayed(&self, frame: u32, at: Instant) {
        let published = self
            .published_at
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .find(|(f, _)| *f == frame)
            .map(|(_, t)| *t);
        let Some(p) = published else { return };
        let mut ms = self.page_ms.lock().unwrap_or_else(|e| e.into_inner());
        if ms.len() < PAGE_SAMPLES {
            ms.push(at.saturating_duration_since(p).as_secs_f64() * 1e3);
        }
    }
}

/// What a source address holds a slot of.
#[derive(Clone, Copy)]
enum Slot {
    Pending = 0,
    Stream = 1,
}

impl Shared {
    /// A streaming connection's slot for `ip` (the MJPEG stream, the page's input socket), held
    /// while the returned guard lives; or, counted as refused, why not: [`MAX_CLIENTS`] streams
    /// in all, or [`MAX_CLIENTS_PER_SOURCE`] from `ip`.
    fn stream_slot(&self, ip: IpAddr) -> Result<Held<'_>, &'static [u8]> {
        let why: &'static [u8] = if self.clients.load(Ordering::Acquire) >= MAX_CLIENTS {
            b"too many clients\n"
        } else if !self.take(ip, Slot::Stream, MAX_CLIENTS_PER_SOURCE) {
            b"too many streams from this address\n"
        } else {
            return Ok(Held {
                sh: self,
                ip,
                slot: Some(Slot::Stream),
            });
        };
        self.refused.fetch_add(1, Ordering::AcqRel);
        Err(why)
    }

    /// Take a `slot` for `ip` if it holds fewer than `most`; false if it holds that many.
    fn take(&self, ip: IpAddr, slot: Slot, most: usize) -> bool {
        let mut m = self.sources.lock().unwrap_or_else(|e| e.into_inner());
        let held = m.entry(ip).or_default();
        if held[slot as usize] >= most {
            return false;
        }
        held[slot as usize] += 1;
        true
    }

    /// Give back a `slot` of `ip`.
    fn give_back(&self, ip: IpAddr, slot: Slot) {
        let mut m = self.sources.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(held) = m.get_mut(&ip) {
            held[slot as usize] = held[slot as usize].saturating_sub(1);
            if *held == [0, 0] {
                m.remove(&ip);
            }
        }
    }
}

/// A slot held by a source address until released or dropped; a pending one also holds one of
/// the [`MAX_PENDING`] slots of all sources.
struct Held<'a> {
    sh: &'a Shared,
    ip: IpAddr,
    slot: Option<Slot>,
}

impl Held<'_> {
    fn release(&mut self) {
        if let Some(s) = self.slot.take() {
            self.sh.give_back(self.ip, s);
            if matches!(s, Slot::Pending) {
                self.sh.pending.fetch_sub(1, Ordering::AcqRel);
            }
        }
    }
}

impl Drop for Held<'_> {
    fn drop(&mut self) {
        self.release();
    }
}

/// What `/stats` reports.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ServerStats {
    /// Frames published.
    pub frames_published: u64,
    /// JPEG parts written to clients, all clients together.
    pub frames_served: u64,
    /// Publishing rate over the last two seconds, frames per second.
    pub fps: f64,
    /// The newest frame's glass-to-glass latency, milliseconds.
    pub glass_to_glass_ms: Option<f64>,
    /// Clients streaming now.
    pub clients: usize,
    /// Connections refused: streams beyond [`MAX_CLIENTS`], connections beyond [`MAX_PENDING`].
    pub refused: u64,
    /// Requests refused for a missing or wrong access token.
    pub forbidden: u64,
    /// Datagrams the session's operator site has rejected or dropped unread (its wire format's
    /// checks, strangers' datagrams), as the session reports them ([`MjpegServer::note_rejected`]).
    pub datagrams_rejected: u64,
    /// Datagrams the kernel dropped at the session's socket for want of buffer space, as the
    /// session reports them ([`MjpegServer::note_kernel_drops`]; absent over an emulated link).
    pub datagrams_dropped_by_kernel: Option<u64>,
    /// The video through the link, as the session reports it ([`MjpegServer::note_video`]):
    /// whatever counts the session keeps (an empty object until it reports).
    pub video: serde_json::Value,
    /// The page's input, when the session takes it (`--operator browser`).
    pub input: Option<InputStats>,
    /// What the page shows over the view ([`MjpegServer::set_notice`]; empty: nothing).
    pub notice: String,
    /// A head-tracked page's stage ([`MjpegServer::page_ms`]): median and p95, ms, and how many
    /// frames.
    pub page_ms: Option<[f64; 3]>,
}

/// Errors of the server.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServerError {
    /// The address could not be bound.
    #[error("serving on {addr}: {source}")]
    Bind {
        /// The address.
        addr: String,
        /// The cause.
        source: std::io::Error,
    },
}

/// The MJPEG server (see the module docs). Dropping it stops it.
pub struct MjpegServer {
    shared: Arc<Shared>,
    addr: SocketAddr,
    accept: Option<JoinHandle<()>>,
}

impl MjpegServer {
    /// Bind `addr` and start serving.
    pub fn start(addr: &str) -> Result<Self, ServerError> {
        Self::start_with(addr, Access::for_address(addr, None, false))
    }

    /// Bind `addr` and start serving to those `access` lets in.
    pub fn start_with(addr: &str, access: Access) -> Result<Self, ServerError> {
        Self::start_with_input(addr, access, None)
    }

    /// [`MjpegServer::start_with`], the page's input (`/input`, a WebSocket) going to `input`.
    pub fn start_with_input(
        addr: &str,
        access: Access,
        input: Option<BrowserInput>,
    ) -> Result<Self, ServerError> {
        let bind_err = |source| ServerError::Bind {
            addr: addr.to_string(),
            source,
        };
        let listener = TcpListener::bind(addr).map_err(bind_err)?;
        let local = listener.local_addr().map_err(bind_err)?;
        listener.set_nonblocking(true).map_err(bind_err)?;
        let shared = Arc::new(Shared {
            access,
            latest: Mutex::new(Latest::default()),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
            clients: AtomicUsize::new(0),
            pending: AtomicUsize::new(0),
            forbidden: AtomicU64::new(0),
            datagrams_rejected: AtomicU64::new(0),
            kernel_drops: Mutex::new(None),
            video: Mutex::new(serde_json::Value::Object(Default::default())),
            served: AtomicU64::new(0),
            published: AtomicU64::new(0),
            refused: AtomicU64::new(0),
            recent: Mutex::new(VecDeque::new()),
            sources: Mutex::new(HashMap::new()),
            input,
            notice: Mutex::new(String::new()),
            published_at: Mutex::new(VecDeque::new()),
            page_ms: Mutex::new(Vec::new()),
        });
        let sh = Arc::clone(&shared);
        let accept = std::thread::Builder::new()
            .name("mjpeg-accept".into())
            .spawn(move || accept_loop(listener, sh))
            .map_err(bind_err)?;
        Ok(MjpegServer {
            shared,
            addr: local,
            accept: Some(accept),
        })
    }

    /// Show `text` over the view on every open page (within half a second; empty: nothing). A
    /// study shows the participant the trial, the breaks and the end this way.
    pub fn set_notice(&self, text: &str) {
        *self.shared.notice.lock().unwrap_or_else(|e| e.into_inner()) = text.to_string();
    }

    /// The address served.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// The URL of the page, with the access token if there is one.
    pub fn url(&self) -> String {
        format!("http://{}/{}", self.addr, self.shared.access.query())
    }

    /// Make `frame` the newest; `g2g_ms` is its glass-to-glass latency where known.
    pub fn publish(&self, frame: VrFrame, g2g_ms: Option<f64>) {
        if let Some(id) = frame.frame_id {
            let mut p = self
                .shared
                .published_at
                .lock()
                .unwrap_or_else(|e| e.into_inner());
            p.push_back((id, Instant::now()));
            while p.len() > 256 {
                p.pop_front();
            }
        }
        let p = Arc::new(Published {
            jpeg: frame.jpeg,
            g2g_ms,
            header: frame.header.filter(|h| !h.contains(['\r', '\n'])),
        });
        {
            let mut l = self.shared.latest.lock().unwrap_or_else(|e| e.into_inner());
            l.seq += 1;
            l.frame = Some(p);
        }
        self.shared.published.fetch_add(1, Ordering::AcqRel);
        {
            let mut r = self.shared.recent.lock().unwrap_or_else(|e| e.into_inner());
            let now = Instant::now();
            r.push_back(now);
            while r
                .front()
                .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(2))
            {
                r.pop_front();
            }
        }
        self.shared.changed.notify_all();
    }

    /// Tell `/stats` how many datagrams the kernel has dropped at the session's socket so far.
    pub fn note_kernel_drops(&self, n: Option<u64>) {
        *self
            .shared
            .kernel_drops
            .lock()
            .unwrap_or_else(|e| e.into_inner()) = n;
    }

    /// Tell `/stats` how many datagrams the session has rejected so far.
    pub fn note_rejected(&self, n: u64) {
        self.shared.datagrams_rejected.store(n, Ordering::Release);
    }

    /// Tell `/stats` what the video's frames met on the link so far: the session's counts, as it
    /// serializes them (the server shows them; it does not read them).
    pub fn note_video(&self, counts: &impl serde::Serialize) {
        let v = serde_json::to_value(counts).unwrap_or(serde_json::Value::Null);
        *self.shared.video.lock().unwrap_or_else(|e| e.into_inner()) = v;
    }

    /// The page's stage of a head-tracked view, per frame a page said it displayed: from the
    /// frame's publishing here to the page's word that it displayed it, ms (the stream to the
    /// page, its decoding, the wait for its next display, and the word back).
    pub fn page_ms(&self) -> Vec<f64> {
        self.shared
            .page_ms
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// The numbers `/stats` gives.
    pub fn stats(&self) -> ServerStats {
        stats(&self.shared)
    }
}

impl Drop for MjpegServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        self.shared.changed.notify_all();
        if let Some(t) = self.accept.take() {
            let _ = t.join();
        }
    }
}

fn stats(sh: &Shared) -> ServerStats {
    let fps = {
        let r = sh.recent.lock().unwrap_or_else(|e| e.into_inner());
        match (r.front(), r.back()) {
            (Some(a), Some(b)) if r.len() > 1 => {
                (r.len() - 1) as f64 / b.duration_since(*a).as_secs_f64().max(1e-9)
            }
            _ => 0.0,
        }
    };
    let g2g = sh
        .latest
        .lock()
        .unwrap_or_else(|e| e.into_inner())
        .frame
        .as_ref()
        .and_then(|f| f.g2g_ms);
    ServerStats {
        frames_published: sh.published.load(Ordering::Acquire),
        frames_served: sh.served.load(Ordering::Acquire),
        fps,
        glass_to_glass_ms: g2g,
        clients: sh.clients.load(Ordering::Acquire),
        refused: sh.refused.load(Ordering::Acquire),
        forbidden: sh.forbidden.load(Ordering::Acquire),
        datagrams_rejected: sh.datagrams_rejected.load(Ordering::Acquire),
        datagrams_dropped_by_kernel: *sh.kernel_drops.lock().unwrap_or_else(|e| e.into_inner()),
        video: sh.video.lock().unwrap_or_else(|e| e.into_inner()).clone(),
        input: sh.input.as_ref().map(BrowserInput::stats),
        notice: sh.notice.lock().unwrap_or_else(|e| e.into_inner()).clone(),
        page_ms: {
            let ms = sh.page_ms.lock().unwrap_or_else(|e| e.into_inner());
            (!ms.is_empty()).then(|| {
                let p = crate::stats::Percentiles::of(&ms);
                [p.median, p.p95, ms.len() as f64]
            })
        },
    }
}

fn accept_loop(listener: TcpListener, sh: Arc<Shared>) {
    let mut workers: Vec<JoinHandle<()>> = Vec::new();
    while !sh.stop.load(Ordering::Acquire) {
        match listener.accept() {
            Ok((stream, peer)) => {
                workers.retain(|w| !w.is_finished());
                let ip = peer.ip();
                if sh.pending.load(Ordering::Acquire) >= MAX_PENDING
                    || !sh.take(ip, Slot::Pending, MAX_PENDING_PER_SOURCE)
                {
                    // Too many connections that have not said what they want, in all or from
                    // this address: this one is dropped unread (bounded work per connection).
                    sh.refused.fetch_add(1, Ordering::AcqRel);
                    continue;
                }
                sh.pending.fetch_add(1, Ordering::AcqRel);
                let sh2 = Arc::clone(&sh);
                match std::thread::Builder::new()
                    .name("mjpeg-client".into())
                    .spawn(move || {
                        let _ = serve(stream, ip, &sh2);
                    }) {
                    Ok(h) => workers.push(h),
                    Err(_) => {
                        sh.pending.fetch_sub(1, Ordering::AcqRel);
                        sh.give_back(ip, Slot::Pending);
                    }
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
    for w in workers {
        let _ = w.join();
    }
}

/// Read the request head (at most [`MAX_HEAD`] bytes, whole within [`HEAD_TIMEOUT`]) and return
/// its method, path and query, or None for a bad or incomplete request.
/// A request's head: its method, path, query, and the WebSocket key of an upgrade request.
struct Head {
    method: String,
    path: String,
    query: String,
    websocket_key: Option<String>,
}

fn request_path(stream: &mut TcpStream) -> std::io::Result<Option<Head>> {
    let deadline = Instant::now() + HEAD_TIMEOUT;
    let mut head = Vec::with_capacity(512);
    let mut buf = [0u8; 1024];
    loop {
        let mut headers = [httparse::EMPTY_HEADER; 32];
        let mut req = httparse::Request::new(&mut headers);
        match req.parse(&head) {
            Ok(httparse::Status::Complete(_)) => {
                let (Some(method), Some(target)) = (req.method, req.path) else {
                    return Ok(None);
                };
                let (path, query) = target.split_once('?').unwrap_or((target, ""));
                let header = |name: &str| {
                    req.headers
                        .iter()
                        .find(|h| h.name.eq_ignore_ascii_case(name))
                        .and_then(|h| std::str::from_utf8(h.value).ok())
                };
                let upgrade =
                    header("upgrade").is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
                return Ok(Some(Head {
                    method: method.to_string(),
                    path: path.to_string(),
                    query: query.to_string(),
                    websocket_key: header("sec-websocket-key")
                        .filter(|_| upgrade)
                        .map(str::to_string),
                }));
            }
            Ok(httparse::Status::Partial) if head.len() <= MAX_HEAD => {}
            _ => return Ok(None),
        }
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        stream.set_read_timeout(Some(left))?;
        let n = stream.read(&mut buf)?;
        if n == 0 {
            return Ok(None);
        }
        head.extend_from_slice(&buf[..n]);
    }
}

fn respond(stream: &mut TcpStream, status: &str, kind: &str, body: &[u8]) -> std::io::Result<()> {
    write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-cache, no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    stream.write_all(body)
}

fn serve(mut stream: TcpStream, ip: IpAddr, sh: &Shared) -> std::io::Result<()> {
    let mut head_slot = Held {
        sh,
        ip,
        slot: Some(Slot::Pending),
    };
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let _ = stream.set_nodelay(true);
    let request = request_path(&mut stream);
    head_slot.release();
    let Some(Head {
        method,
        path,
        query,
        websocket_key,
    }) = request?
    else {
        return respond(
            &mut stream,
            "400 Bad Request",
            "text/plain",
            b"bad request\n",
        );
    };
    if method != "GET" && method != "HEAD" {
        return respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"only GET\n",
        );
    }
    if !sh.access.allows(&query) {
        sh.forbidden.fetch_add(1, Ordering::AcqRel);
        return respond(
            &mut stream,
            "403 Forbidden",
            "text/plain",
            b"forbidden: open the URL with the access token the server printed (?token=...)\n",
        );
    }
    match path.as_str() {
        "/" | "/index.html" => respond(
            &mut stream,
            "200 OK",
            "text/html; charset=utf-8",
            PAGE.replace("{QUERY}", &sh.access.query()).as_bytes(),
        ),
        "/frame.jpg" => {
            let f = sh
                .latest
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .frame
                .clone();
            match f {
                Some(f) => respond(&mut stream, "200 OK", "image/jpeg", &f.jpeg),
                None => respond(
                    &mut stream,
                    "503 Service Unavailable",
                    "text/plain",
                    b"no frame yet\n",
                ),
            }
        }
        "/stats" => {
            let body = serde_json::to_vec(&stats(sh)).unwrap_or_default();
            respond(&mut stream, "200 OK", "application/json", &body)
        }
        "/input" => match (&sh.input, websocket_key) {
            (Some(input), Some(key)) => match sh.stream_slot(ip) {
                Ok(_slot) => input_socket(stream, &key, input, sh),
                Err(why) => respond(&mut stream, "503 Service Unavailable", "text/plain", why),
            },
            (Some(_), None) => respond(
                &mut stream,
                "426 Upgrade Required",
                "text/plain",
                b"/input is a WebSocket\n",
            ),
            (None, _) => respond(
                &mut stream,
                "404 Not Found",
                "text/plain",
                b"this session takes no input from the page\n",
            ),
        },
        "/stream.mjpg" => match sh.stream_slot(ip) {
            Ok(_slot) => stream_frames(stream, sh),
            Err(why) => respond(&mut stream, "503 Service Unavailable", "text/plain", why),
        },
        _ => respond(&mut stream, "404 Not Found", "text/plain", b"not found\n"),
    }
}

struct ClientCount<'a>(&'a AtomicUsize);

impl Drop for ClientCount<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

fn stream_frames(mut stream: TcpStream, sh: &Shared) -> std::io::Result<()> {
    sh.clients.fetch_add(1, Ordering::AcqRel);
    let _count = ClientCount(&sh.clients);
    write!(
        stream,
        "HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary={BOUNDARY}\r\nCache-Control: no-cache, no-store\r\nPragma: no-cache\r\nConnection: close\r\n\r\n"
    )?;
    let mut sent = 0u64;
    loop {
        let frame = {
            let mut l = sh.latest.lock().unwrap_or_else(|e| e.into_inner());
            while l.seq == sent && !sh.stop.load(Ordering::Acquire) {
                let (g, _) = sh
                    .changed
                    .wait_timeout(l, Duration::from_millis(500))
                    .unwrap_or_else(|e| e.into_inner());
                l = g;
            }
            if sh.stop.load(Ordering::Acquire) {
                return Ok(());
            }
            sent = l.seq;
            l.frame.clone()
        };
        let Some(f) = frame else { continue };
        write!(
            stream,
            "--{BOUNDARY}\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n",
            f.jpeg.len()
        )?;
        if let Some(h) = &f.header {
            write!(stream, "X-Teletwin-Frame: {h}\r\n")?;
        }
        stream.write_all(b"\r\n")?;
        stream.write_all(&f.jpeg)?;
        stream.write_all(b"\r\n")?;
        sh.served.fetch_add(1, Ordering::AcqRel);
    }
}

/// The page's input over a WebSocket: the handshake answered, then each text message applied
/// (or refused and counted) until the page closes, the server stops or the page goes quiet for
/// [`INPUT_IDLE`].
fn input_socket(
    mut stream: TcpStream,
    key: &str,
    input: &BrowserInput,
    sh: &Shared,
) -> std::io::Result<()> {
    use tungstenite::protocol::{Role, WebSocketConfig};
    let accept = tungstenite::handshake::derive_accept_key(key.as_bytes());
    write!(
        stream,
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
    )?;
    stream.set_read_timeout(Some(Duration::from_millis(500)))?;
    let config = WebSocketConfig::default()
        .max_message_size(Some(4 * MAX_MESSAGE))
        .max_frame_size(Some(4 * MAX_MESSAGE));
    let mut ws = tungstenite::WebSocket::from_raw_socket(stream, Role::Server, Some(config));
    input.connected();
    let mut heard = Instant::now();
    while !sh.stop.load(Ordering::Acquire) && heard.elapsed() < INPUT_IDLE {
        match ws.read() {
            Ok(tungstenite::Message::Text(t)) => {
                heard = Instant::now();
                let _ = input.apply(t.as_str(), heard);
                if let Some((frame, at)) = input.take_shown() {
                    sh.displayed(frame, at);
                }
            }
            Ok(tungstenite::Message::Binary(_)) => {
                heard = Instant::now();
                input.refuse();
            }
            Ok(tungstenite::Message::Close(_)) => break,
            Ok(_) => heard = Instant::now(),
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            // A message beyond the size limit, a protocol error, a reset: the page is gone.
            Err(_) => {
                input.refuse();
                break;
            }
        }
    }
    let _ = ws.close(None);
    Ok(())
}

/// A page's input socket that says nothing for this long is closed.
pub const INPUT_IDLE: Duration = Duration::from_secs(30);
