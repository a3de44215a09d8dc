//! The browser as the operator's input device (`--operator browser`): the VR page (a phone in a
//! Cardboard, or a laptop's browser) sends what its person does over a WebSocket of the page's
//! own server (`/input`, under the page's access token), and [`BrowserDevice`] turns it into the
//! Omni's three joint angles and a button, as any other device gives them, for the scene's joint
//! or Cartesian mapping and the input guard.
//!
//! **Messages** (JSON text, at most [`MAX_MESSAGE`] bytes, at most [`MAX_RATE_HZ`] a second from
//! a page; anything else is refused and counted, never applied):
//! - `{"keys": ["ArrowLeft", …], "grip": true}` — the keys held now and whether the gripper is
//!   closed: sent on every change and every 50 ms while a key is held. Held keys move the hand at
//!   [`BrowserConfig::key_rate_rad_s`]: ←/→ joint 1, ↑/↓ joint 2, W/S (or PageUp/PageDown)
//!   joint 3. A page that goes quiet for [`BrowserConfig::stale_s`] holds still: its keys and tilt
//!   count as released (a closed tab or a dropped link never leaves the arm moving).
//! - `{"drag": [dx, dy, dz]}` — a mouse or touch drag (and the wheel as dz), in CSS pixels:
//!   moves joints 1–3 by [`BrowserConfig::drag_rad_per_px`] per pixel at once.
//! - `{"tilt": [beta, gamma]}` — the phone's orientation (DeviceOrientation, degrees): tilting
//!   it away from where it was held at the first message moves joints 2 and 1 at a rate growing
//!   from zero past a dead band to `key_rate_rad_s` at 30° more.
//!
//! - `{"head": [alpha, beta, gamma]}` — the head's orientation, from a page opened with `?head`
//!   in its address (a phone in a Cardboard: DeviceOrientation, degrees, alpha in [0, 360), beta
//!   in [−180, 180), gamma in [−90, 90)), sent once per displayed frame while it changes; it does
//!   not move the hand (such a page sends no tilt) and is kept as a rotation
//!   ([`BrowserInput::head`], [`head_rotation`]) for the head in the loop; with `"screen":
//!   angle` (the screen's orientation angle, degrees: 90 in landscape) the view's frame is the
//!   phone's turned by it ([`BrowserInput::head_view`]).
//! - `{"shown": [frame, uncovered]}` — a head-tracked page displayed that frame, reprojected,
//!   with that share of its view uncovered ([`InputStats::uncovered_mean`]); it does not move
//!   the hand either.
//!
//! The angles stay inside the guard's joint ranges, less a margin. The device has no force
//! output. A message's arrival is stamped on the monotonic clock (a device meets the world on its
//! own clock, as the Omni's servo loop does).

use std::sync::{Arc, Mutex};
use std::time::Instant;

use super::{Capabilities, DeviceState, HapticDevice, HapticError};

/// Longest message taken, bytes.
pub const MAX_MESSAGE: usize = 512;
/// Most messages a second taken from one page; more are refused and counted.
pub const MAX_RATE_HZ: f64 = 240.0;

/// How the page's input moves the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrowserConfig {
    /// Joint rate of a held key, rad/s (default 0.8).
    pub key_rate_rad_s: f64,
    /// Joint change per pixel dragged, radians (default 0.004).
    pub drag_rad_per_px: f64,
    /// Tilt left unanswered, degrees (default 5).
    pub tilt_dead_band_deg: f64,
    /// After this long without a message the page's keys and tilt count as released, seconds
    /// (default 0.3).
    pub stale_s: f64,
    /// The joint ranges the hand stays in, radians (default: the input guard's, less 0.02).
    pub joint_range_rad: [(f64, f64); 3],
}

impl Default for BrowserConfig {
    fn default() -> Self {
        BrowserConfig {
            key_rate_rad_s: 0.8,
            drag_rad_per_px: 0.004,
            tilt_dead_band_deg: 5.0,
            stale_s: 0.3,
            joint_range_rad: super::rate::HandLimits::default().joint_range_rad,
        }
    }
}

/// Why a message was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputRefused {
    /// Longer than [`MAX_MESSAGE`].
    #[error("a message of {0} bytes (at most {MAX_MESSAGE})")]
    TooLong(usize),
    /// Not a message of the format.
    #[error("not an input message: {0}")]
    Malformed(String),
    /// A number that is not finite or is out of its range.
    #[error("{0}")]
    OutOfRange(String),
    /// Beyond [`MAX_RATE_HZ`].
    #[error("more than {MAX_RATE_HZ} messages a second")]
    Flood,
}

/// The keys that move the hand (any other key in a message is ignored).
const KEYS: [(&str, usize, f64); 10] = [
    ("ArrowLeft", 0, 1.0),
    ("ArrowRight", 0, -1.0),
    ("ArrowUp", 1, 1.0),
    ("ArrowDown", 1, -1.0),
    ("KeyW", 2, 1.0),
    ("KeyS", 2, -1.0),
    ("w", 2, 1.0),
    ("s", 2, -1.0),
    ("PageUp", 2, 1.0),
    ("PageDown", 2, -1.0),
];

/// What the page has said, as the device reads it.
#[derive(Debug, Default)]
struct Inner {
    /// The direction held on each joint (−1, 0, 1 sums of the keys held).
    held: [f64; 3],
    grip: bool,
    /// Drag not yet applied, radians per joint.
    drag: [f64; 3],
    /// The tilt now and where it was at the first tilt message, degrees.
    tilt: Option<[f64; 2]>,
    tilt_zero: Option<[f64; 2]>,
    /// The head's orientation as the page last said it (degrees), the screen's orientation
    /// angle with it (degrees), and when.
    head: Option<([f64; 3], f64, Instant)>,
    last: Option<Instant>,
    counts: InputCounts,
    /// A head-tracked page's displayed frames: the newest frame's number, and the sum of the
    /// uncovered shares it reported.
    shown: Option<u32>,
    uncovered_sum: f64,
    /// The newest `shown` message not yet taken: its frame and when it arrived.
    shown_untaken: Option<(u32, Instant)>,
    /// The hand angles the device read last.
    hand: Option<[f64; 3]>,
    /// The rate limit's bucket: tokens, and when it was last filled.
    bucket: (f64, Option<Instant>),
}

/// What the page's input has come to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct InputCounts {
    /// Messages applied.
    pub messages: u64,
    /// Messages refused (too long, malformed, out of range, a flood).
    pub refused: u64,
    /// Of them, refused for coming too fast.
    pub flood: u64,
    /// Times the page went quiet with a key or tilt held, and was taken as released.
    pub stale: u64,
    /// Pages connected so far.
    pub connections: u64,
    /// Head orientations taken (pages opened with `?head`).
    pub head: u64,
    /// Frames a head-tracked page said it displayed (reprojected to the head's newest reading).
    pub displayed: u64,
}

/// The input's counts and where it has put the hand, as `/stats` gives them.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct InputStats {
    /// What the input has come to.
    #[serde(flatten)]
    pub counts: InputCounts,
    /// The hand angles (the Omni's three joints, radians) the device read last.
    pub hand_rad: Option<[f64; 3]>,
    /// The head's orientation the page said last: DeviceOrientation's alpha, beta, gamma,
    /// degrees.
    pub head_deg: Option<[f64; 3]>,
    /// The newest frame a head-tracked page displayed.
    pub displayed_frame: Option<u32>,
    /// The mean share of the view its frames left uncovered after the reprojection.
    pub uncovered_mean: Option<f64>,
}

/// The input a page sends, shared between the page's server (which applies messages) and the
/// device (which reads them). Cloning shares it.
#[derive(Debug, Clone, Default)]
pub struct BrowserInput {
    inner: Arc<Mutex<Inner>>,
    config: BrowserConfig,
}

impl BrowserInput {
    /// Input moving the hand as `config` says.
    pub fn new(config: BrowserConfig) -> Self {
        BrowserInput {
            inner: Arc::default(),
            config,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A page connected.
    pub fn connected(&self) {
        self.lock().counts.connections += 1;
    }

    /// Count a message refused before it could be read as text (binary, beyond the socket's size
    /// limit, broken framing).
    pub fn refuse(&self) {
        self.lock().counts.refused += 1;
    }

    /// What the input has come to so far.
    pub fn counts(&self) -> InputCounts {
        self.lock().counts
    }

    /// The counts and the hand angles the device read last (the page's `/stats`).
    pub fn stats(&self) -> InputStats {
        let g = self.lock();
        InputStats {
            counts: g.counts,
            hand_rad: g.hand,
            head_deg: g.head.map(|(h, _, _)| h),
            displayed_frame: g.shown,
            uncovered_mean: (g.counts.displayed > 0)
                .then(|| g.uncovered_sum / g.counts.displayed as f64),
        }
    }

    /// The head's newest orientation as a rotation ([`head_rotation`]), and when it arrived.
    pub fn head(&self) -> Option<(nalgebra::UnitQuaternion<f64>, Instant)> {
        self.lock().head.map(|(h, _, at)| (head_rotation(h), at))
    }

    /// The view's newest orientation (Earth ← the view frame: the phone's turned by the screen's
    /// orientation angle, [`view_rotation`]), and when it arrived.
    pub fn head_view(&self) -> Option<(nalgebra::UnitQuaternion<f64>, Instant)> {
        self.lock()
            .head
            .map(|(h, screen, at)| (view_rotation(&head_rotation(h), screen), at))
    }

    /// The frame the newest `shown` message named and when it arrived, once (None when none came
    /// since the last call): the page's server times the page's stage with it.
    pub fn take_shown(&self) -> Option<(u32, Instant)> {
        self.lock().shown_untaken.take()
    }

    /// Apply one message that arrived `at` (or refuse it, counted).
    pub fn apply(&self, text: &str, at: Instant) -> Result<(), InputRefused> {
        let mut g = self.lock();
        let r = Self::take(&mut g, text, at, &self.config);
        match &r {
            Ok(()) => g.counts.messages += 1,
            Err(e) => {
                g.counts.refused += 1;
                g.counts.flood += u64::from(*e == InputRefused::Flood);
            }
        }
        r
    }

    fn take(g: &mut Inner, text: &str, at: Instant, c: &BrowserConfig) -> Result<(), InputRefused> {
        // The rate limit first: a flood costs no parsing.
        let (tokens, filled) = &mut g.bucket;
        let dt = filled.map_or(1.0, |f| at.saturating_duration_since(f).as_secs_f64());
        *tokens = (*tokens + dt * MAX_RATE_HZ).min(MAX_RATE_HZ / 4.0);
        *filled = Some(at);
        if *tokens < 1.0 {
            return Err(InputRefused::Flood);
        }
        *tokens -= 1.0;
        if text.len() > MAX_MESSAGE {
            return Err(InputRefused::TooLong(text.len()));
        }
        #[derive(serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        struct Message {
            keys: Option<Vec<String>>,
            grip: Option<bool>,
            drag: Option<[f64; 3]>,
            tilt: Option<[f64; 2]>,
            head: Option<[f64; 3]>,
            screen: Option<f64>,
            shown: Option<[f64; 2]>,
        }
        let m: Message = serde_json::from_str(text)
            .map_err(|e| InputRefused::Malformed(crate::text::excerpt(&e.to_string())))?;
        if let Some(d) = m.drag {
            if d.iter().any(|v| !v.is_finite() || v.abs() > 4000.0) {
                return Err(InputRefused::OutOfRange(
                    "drag components must be finite and within ±4000 px".into(),
                ));
            }
        }
        if let Some(t) = m.tilt {
            if !(t[0].is_finite() && t[1].is_finite() && t[0].abs() <= 180.0 && t[1].abs() <= 90.0)
            {
                return Err(InputRefused::OutOfRange(
                    "tilt is [beta in ±180, gamma in ±90] degrees".into(),
                ));
            }
        }
        let says_no_hand =
            m.keys.is_none() && m.grip.is_none() && m.drag.is_none() && m.tilt.is_none();
        if let Some([frame, share]) = m.shown {
            let whole = frame.is_finite()
                && frame.fract() == 0.0
                && (0.0..=u32::MAX as f64).contains(&frame);
            if !(whole && share.is_finite() && (0.0..=1.0).contains(&share)) {
                return Err(InputRefused::OutOfRange(
                    "shown is [a frame number, an uncovered share in 0..=1]".into(),
                ));
            }
            g.shown = Some(frame as u32);
            g.shown_untaken = Some((frame as u32, at));
            g.uncovered_sum += share;
            g.counts.displayed += 1;
            if says_no_hand && m.head.is_none() {
                return Ok(());
            }
        }
        if let Some(h) = m.head {
            let ok = h.iter().all(|v| v.is_finite())
                && (0.0..=360.0).contains(&h[0])
                && (-180.0..=180.0).contains(&h[1])
                && (-90.0..=90.0).contains(&h[2]);
            if !ok {
                return Err(InputRefused::OutOfRange(
                    "head is [alpha in 0..360, beta in ±180, gamma in ±90] degrees".into(),
                ));
            }
            let screen = m.screen.unwrap_or(0.0);
            if !(screen.is_finite() && screen.abs() <= 360.0) {
                return Err(InputRefused::OutOfRange(
                    "screen is the screen's orientation angle, within ±360 degrees".into(),
                ));
            }
            g.head = Some((h, screen, at));
            g.counts.head += 1;
            // The head says nothing of the hand: a page that sends only its head goes stale.
            if says_no_hand {
                return Ok(());
            }
        }
        if m.keys.as_ref().is_some_and(|k| k.len() > 16) {
            return Err(InputRefused::OutOfRange("at most 16 keys held".into()));
        }
        if let Some(keys) = &m.keys {
            let mut held = [0.0; 3];
            for k in keys {
                if let Some((_, j, s)) = KEYS.iter().find(|(name, _, _)| name == k) {
                    held[*j] += s;
                }
            }
            g.held = held.map(|h: f64| h.clamp(-1.0, 1.0));
        }
        if let Some(grip) = m.grip {
            g.grip = grip;
        }
        if let Some(d) = m.drag {
            // Right and up move joint 1 and joint 2 as → and ↑ do; the wheel, joint 3.
            g.drag[0] -= d[0] * c.drag_rad_per_px;
            g.drag[1] -= d[1] * c.drag_rad_per_px;
            g.drag[2] -= d[2] * c.drag_rad_per_px;
        }
        if let Some(t) = m.tilt {
            g.tilt_zero.get_or_insert(t);
            g.tilt = Some(t);
        }
        g.last = Some(at);
        Ok(())
    }
}

/// A DeviceOrientation reading (alpha, beta, gamma, degrees) as the rotation from the Earth
/// frame (x east, y north, z up) to the device's (x to the screen's right, y up the screen, z out
/// of it): the W3C specification's intrinsic Z-X'-Y'' angles, R = Rz(alpha)·Rx(beta)·Ry(gamma).
pub fn head_rotation(deg: [f64; 3]) -> nalgebra::UnitQuaternion<f64> {
    use nalgebra::{UnitQuaternion, Vector3};
    let [a, b, g] = deg.map(f64::to_radians);
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), b)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), g)
}

/// The phone's view frame (x right, y up, z toward the eyes: the phone's own turned by the
/// screen's orientation angle, degrees, as `screen.orientation.angle` gives it) from the phone's
/// orientation `device` (Earth ← device).
pub fn view_rotation(
    device: &nalgebra::UnitQuaternion<f64>,
    screen_deg: f64,
) -> nalgebra::UnitQuaternion<f64> {
    device
        * nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Vector3::z_axis(),
            -screen_deg.to_radians(),
        )
}

/// The page's input as an operator's device (see the module docs).
pub struct BrowserDevice {
    input: BrowserInput,
    hand: super::rate::RateHand,
    was_moving: bool,
}

impl BrowserDevice {
    /// A device starting at the hand angles `start` (the arm's home as the scene maps it).
    pub fn new(input: BrowserInput, start: [f64; 3]) -> Self {
        let limits = super::rate::HandLimits {
            joint_range_rad: input.config.joint_range_rad,
            ..Default::default()
        };
        BrowserDevice {
            hand: super::rate::RateHand::new(start, limits),
            input,
            was_moving: false,
        }
    }

    /// The page's input.
    pub fn input(&self) -> &BrowserInput {
        &self.input
    }
}

impl HapticDevice for BrowserDevice {
    fn name(&self) -> &str {
        "browser"
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities::INPUT_ONLY
    }

    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        let c = self.input.config;
        let dt = self.hand.since_last(now);
        let mut g = self.input.lock();
        let fresh = g
            .last
            .is_some_and(|t| t.elapsed().as_secs_f64() <= c.stale_s);
        let tilt_rate = match (g.tilt, g.tilt_zero) {
            (Some(t), Some(z)) => {
                let rate = |d: f64| {
                    let over = (d.abs() - c.tilt_dead_band_deg).max(0.0);
                    d.signum() * (over / 30.0).min(1.0)
                };
                // Tilting the top away (beta down) reaches forward; tilting right turns right.
                [-rate(t[1] - z[1]), -rate(t[0] - z[0]), 0.0]
            }
            _ => [0.0; 3],
        };
        let rate: [f64; 3] = std::array::from_fn(|i| (g.held[i] + tilt_rate[i]).clamp(-1.0, 1.0));
        let moving = rate.iter().any(|r| *r != 0.0);
        if !fresh && moving {
            if self.was_moving {
                g.counts.stale += 1;
            }
            g.held = [0.0; 3];
            g.tilt = g.tilt_zero;
            self.was_moving = false;
        } else {
            self.was_moving = moving;
        }
        let drag = std::mem::take(&mut g.drag);
        let grip = g.grip;
        let step: [f64; 3] = std::array::from_fn(|i| {
            let turn = if fresh {
                rate[i] * c.key_rate_rad_s * dt
            } else {
                0.0
            };
            turn + drag[i]
        });
        self.hand.nudge(step);
        g.hand = Some(self.hand.joints());
        drop(g);
        Ok(self.hand.state(now, u32::from(grip)))
    }

    fn command_force(&mut self, _force_n: [f64; 3]) -> Result<(), HapticError> {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn keys_drag_and_tilt_move_the_hand_and_a_quiet_page_holds_still() {
        let input = BrowserInput::new(BrowserConfig::default());
        let mut d = BrowserDevice::new(input.clone(), [0.0, 0.8, 0.0]);
        let t0 = Instant::now();
        input
            .apply(r#"{"keys":["ArrowLeft","KeyW"],"grip":true}"#, t0)
            .unwrap();
        d.read(0.0).unwrap();
        let s = d.read(0.05).unwrap();
        assert!((s.joints[0] - 0.04).abs() < 1e-9, "{:?}", s.joints);
        assert!((s.joints[2] - 0.04).abs() < 1e-9);
        assert_eq!(s.joints[1], 0.8);
        assert_eq!(s.buttons, 1);
        input.apply(r#"{"drag":[-10, 25, 0]}"#, t0).unwrap();
        let s = d.read(0.05).unwrap();
        assert!((s.joints[0] - 0.08).abs() < 1e-9 && (s.joints[1] - 0.7).abs() < 1e-9);
        // The joint range holds.
        input.apply(r#"{"drag":[-4000, 0, 0]}"#, t0).unwrap();
        let s = d.read(0.05).unwrap();
        assert_eq!(s.joints[0], 0.98 - 0.02);
        // Quiet past stale_s with a key held: released, counted, the hand holds.
        let input2 = BrowserInput::new(BrowserConfig {
            stale_s: 0.0,
            ..BrowserConfig::default()
        });
        let mut d2 = BrowserDevice::new(input2.clone(), [0.0, 0.8, 0.0]);
        input2
            .apply(r#"{"keys":["ArrowUp"]}"#, Instant::now())
            .unwrap();
        d2.read(0.0).unwrap();
        std::thread::sleep(Duration::from_millis(2));
        let a = d2.read(0.05).unwrap().joints;
        let b = d2.read(0.10).unwrap().joints;
        assert_eq!(a, b);
        // Tilt: past the dead band, a rate; back at the start, none.
        let input3 = BrowserInput::new(BrowserConfig::default());
        let mut d3 = BrowserDevice::new(input3.clone(), [0.0, 0.8, 0.0]);
        input3.apply(r#"{"tilt":[40, 0]}"#, Instant::now()).unwrap();
        input3.apply(r#"{"tilt":[10, 0]}"#, Instant::now()).unwrap();
        d3.read(0.0).unwrap();
        let s = d3.read(0.05).unwrap();
        assert!(s.joints[1] > 0.8, "{:?}", s.joints);
    }

    #[test]
    fn the_heads_orientation_is_kept_as_a_rotation_and_moves_no_hand() {
        use nalgebra::Vector3;
        let input = BrowserInput::new(BrowserConfig::default());
        let mut d = BrowserDevice::new(input.clone(), [0.0, 0.8, 0.0]);
        d.read(0.0).unwrap();
        input
            .apply(r#"{"head":[90, 0, 0]}"#, Instant::now())
            .unwrap();
        assert_eq!(d.read(0.05).unwrap().joints, [0.0, 0.8, 0.0]);
        let (r, _) = input.head().unwrap();
        // alpha 90: turned about the vertical, the device's x (its right) points north.
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-12);
        // beta 90: tilted up about its x, its top (y) points up, its screen (z) south.
        let r = head_rotation([0.0, 90.0, 0.0]);
        assert!((r * Vector3::y() - Vector3::z()).norm() < 1e-12);
        assert!((r * Vector3::z() + Vector3::y()).norm() < 1e-12);
        let s = input.stats();
        assert_eq!(s.head_deg, Some([90.0, 0.0, 0.0]));
        assert_eq!(s.counts.head, 1);
    }

    #[test]
    fn bad_messages_and_floods_are_refused_and_counted() {
        let input = BrowserInput::new(BrowserConfig::default());
        let t = Instant::now();
        for (m, why) in [
            ("not json", "not an input message"),
            (r#"{"drag":[1e999,0,0]}"#, "not an input message"),
            (r#"{"drag":[5000,0,0]}"#, "drag"),
            (r#"{"tilt":[0, 95]}"#, "tilt"),
            (r#"{"keys":"ArrowUp"}"#, "not an input message"),
            (r#"{"fire":true}"#, "not an input message"),
        ] {
            let e = input.apply(m, t).unwrap_err().to_string();
            assert!(e.contains(why), "{m}: {e}");
        }
        let long = format!(r#"{{"keys":["{}"]}}"#, "x".repeat(600));
        assert!(matches!(
            input.apply(&long, t),
            Err(InputRefused::TooLong(_))
        ));
        // NaN cannot be written in JSON; a page that sends null gets refused too.
        assert!(input.apply(r#"{"tilt":[null, 0]}"#, t).is_err());
        for m in [
            r#"{"head":[361, 0, 0]}"#,
            r#"{"head":[0, 0, 95]}"#,
            r#"{"head":[0, 0]}"#,
            r#"{"head":[0, 90, 0], "screen": 1000}"#,
            r#"{"shown":[3.5, 0.1]}"#,
            r#"{"shown":[3, 1.5]}"#,
            r#"{"shown":[-1, 0]}"#,
        ] {
            assert!(input.apply(m, t).is_err(), "{m}");
        }
        let c = input.counts();
        assert_eq!((c.messages, c.refused, c.head, c.displayed), (0, 15, 0, 0));
        // A displayed frame is counted and moves no hand.
        input.apply(r#"{"shown":[7, 0.25]}"#, t).unwrap();
        let s = input.stats();
        assert_eq!((s.displayed_frame, s.uncovered_mean), (Some(7), Some(0.25)));
        // A burst beyond the bucket at one instant: the excess refused as a flood.
        let flood = BrowserInput::new(BrowserConfig::default());
        let refused = (0..200)
            .filter(|_| flood.apply(r#"{"grip":false}"#, t).is_err())
            .count();
        assert!(refused >= 100, "{refused}");
        assert_eq!(flood.counts().flood as usize, refused);
        // And a page within the rate is never refused.
        let steady = BrowserInput::new(BrowserConfig::default());
        for k in 0..500u64 {
            let at = t + Duration::from_millis(5 * k);
            steady.apply(r#"{"grip":false}"#, at).unwrap();
        }
    }
}
