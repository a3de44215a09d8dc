//! A gamepad as the operator's device (`--operator gamepad[:cartesian][:NAME]`), read through
//! the `gilrs` crate (evdev on Linux, with its mapping database, so that any common pad's sticks
//! and buttons are named alike).
//!
//! **Mapping** ([`PadMode`]; the stick values after a dead band, see [`PadConfig`]):
//! - `joints` (the default): left stick ←/→ turns joint 1 (the base), left stick ↑/↓ joint 2,
//!   right stick ↑/↓ and the triggers (right up, left down) joint 3, at up to
//!   [`PadConfig::joint_rate_rad_s`], as the page's arrow keys do;
//! - `cartesian` (`gamepad:cartesian`): the left stick moves the stylus in the horizontal plane (↑ away from the
//!   operator), the right stick ↑/↓ and the triggers move it up and down, at up to
//!   [`PadConfig::speed_m_s`]; the right stick ←/→ turns the gimbal's first angle.
//!
//! The south button (A on an Xbox pad, × on a PlayStation one) toggles the gripper. The pad has
//! no force output: the contact vibration the session would render on an Omni (a 250 Hz force,
//! [`super::vibration`]) is played as rumble, its strength the vibration's amplitude (the largest
//! force commanded over the last one to two [`RUMBLE_WINDOW_S`]) over [`PadConfig::rumble_full_n`], where the
//! pad can rumble. A pad that is unplugged reads as a failed device (the input guard holds the
//! arm).
//!
//! The events reach the device through [`PadInput`], which `gilrs`'s thread feeds
//! ([`GamepadDevice::open`]) and a test or a bench can feed with the same events
//! ([`GamepadDevice::with_input`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

pub use gilrs::{Axis, Button};

use super::rate::{dead_banded, HandLimits, RateHand};
use super::{Capabilities, DeviceState, HapticDevice, HapticError};

/// What the sticks drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PadMode {
    /// Joint rates (see the module docs).
    #[default]
    Joints,
    /// Stylus velocity.
    Cartesian,
}

impl std::str::FromStr for PadMode {
    type Err = crate::text::Unknown;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "joints" => Ok(PadMode::Joints),
            "cartesian" => Ok(PadMode::Cartesian),
            _ => Err(crate::text::Unknown::new(
                "gamepad mode",
                s,
                "`joints` or `cartesian`",
            )),
        }
    }
}

/// How a gamepad moves the hand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PadConfig {
    /// What the sticks drive (default joint rates).
    pub mode: PadMode,
    /// Joint rate at full deflection, rad/s (default 0.8, the page's key rate).
    pub joint_rate_rad_s: f64,
    /// Stylus speed at full deflection, m/s (default 0.1: the Omni's workspace, 16 cm wide, in
    /// 1.6 s).
    pub speed_m_s: f64,
    /// Gimbal rate at full deflection, rad/s (default 1.0).
    pub gimbal_rate_rad_s: f64,
    /// Stick deflection left unanswered, of full (default 0.12: worn sticks rest off centre).
    pub dead_band: f64,
    /// The vibration amplitude at which the rumble is full, newtons (default 0.6, the
    /// vibration's largest, onset burst included).
    pub rumble_full_n: f64,
    /// How far the hand may go.
    pub limits: HandLimits,
}

impl Default for PadConfig {
    fn default() -> Self {
        PadConfig {
            mode: PadMode::Joints,
            joint_rate_rad_s: 0.8,
            speed_m_s: 0.1,
            gimbal_rate_rad_s: 1.0,
            dead_band: 0.12,
            rumble_full_n: 0.6,
            limits: HandLimits::default(),
        }
    }
}

/// What a pad's events have come to.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct PadCounts {
    /// Axis and button events taken.
    pub events: u64,
    /// Events with a value that is not finite or is outside its range (taken clamped, or not at
    /// all when not finite).
    pub bad_values: u64,
    /// Rumble strengths asked of the pad (each change of more than 5 %).
    pub rumble_changes: u64,
}

#[derive(Debug, Default)]
struct PadState {
    /// Left stick x, y; right stick x, y (gilrs: up is positive); triggers left, right.
    sticks: [f64; 4],
    triggers: [f64; 2],
    grip: bool,
    /// Why the pad is gone, once it is.
    gone: Option<String>,
    counts: PadCounts,
    /// The rumble asked for, 0–1.
    rumble: f32,
}

/// A pad's events, shared between what reads the pad (gilrs's thread, a test) and the device.
/// Cloning shares it.
#[derive(Debug, Clone, Default)]
pub struct PadInput {
    state: Arc<Mutex<PadState>>,
}

impl PadInput {
    fn lock(&self) -> std::sync::MutexGuard<'_, PadState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// An axis moved to `value` (−1 to 1, up positive). Axes teletwin does not use are ignored.
    pub fn axis(&self, axis: Axis, value: f32) {
        let mut g = self.lock();
        let Some(v) = Self::checked(&mut g, value, -1.0) else {
            return;
        };
        let slot = match axis {
            Axis::LeftStickX => 0,
            Axis::LeftStickY => 1,
            Axis::RightStickX => 2,
            Axis::RightStickY => 3,
            _ => return,
        };
        g.sticks[slot] = v;
        g.counts.events += 1;
    }

    /// A button's value changed (0 to 1: the analog triggers), or it was pressed or released
    /// (`value` 1 or 0).
    pub fn button(&self, button: Button, value: f32) {
        let mut g = self.lock();
        let Some(v) = Self::checked(&mut g, value, 0.0) else {
            return;
        };
        match button {
            Button::LeftTrigger2 => g.triggers[0] = v,
            Button::RightTrigger2 => g.triggers[1] = v,
            _ => return,
        }
        g.counts.events += 1;
    }

    /// A button was pressed (only the grip's toggle acts on presses).
    pub fn pressed(&self, button: Button) {
        let mut g = self.lock();
        if button == Button::South {
            g.grip = !g.grip;
            g.counts.events += 1;
        }
    }

    /// The pad is gone (`why`: unplugged, its reader failed).
    pub fn gone(&self, why: impl Into<String>) {
        self.lock().gone.get_or_insert(why.into());
    }

    /// What the events have come to.
    pub fn counts(&self) -> PadCounts {
        self.lock().counts
    }

    /// The rumble asked for now, 0 to 1.
    pub fn rumble(&self) -> f32 {
        self.lock().rumble
    }

    fn checked(g: &mut PadState, value: f32, lo: f64) -> Option<f64> {
        let v = f64::from(value);
        if !v.is_finite() {
            g.counts.bad_values += 1;
            return None;
        }
        if !(lo..=1.0).contains(&v) {
            g.counts.bad_values += 1;
        }
        Some(v.clamp(lo, 1.0))
    }
}

/// The window over which the rumble takes the vibration's amplitude, seconds: ten periods of the
/// default 250 Hz.
pub const RUMBLE_WINDOW_S: f64 = 0.04;

/// A gamepad as an operator's device (see the module docs).
pub struct GamepadDevice {
    input: PadInput,
    config: PadConfig,
    hand: RateHand,
    name: String,
    reader: Option<PadReader>,
    /// The largest force commanded in the last window and in this one, and when this one began.
    peak: (f64, f64, Option<std::time::Instant>),
}

impl GamepadDevice {
    /// The first connected gamepad whose name contains `want` (any, when `None`), read on a
    /// thread of gilrs's own, the hand starting at the joint angles `start` (the arm's home as
    /// the scene maps it).
    pub fn open(
        want: Option<&str>,
        config: PadConfig,
        start: [f64; 3],
    ) -> Result<Self, HapticError> {
        let input = PadInput::default();
        let (reader, name) = PadReader::start(input.clone(), want.map(str::to_owned))?;
        let mut d = Self::with_input(input, config, start);
        d.name = format!("gamepad ({name})");
        d.reader = Some(reader);
        Ok(d)
    }

    /// A device reading `input`, which the caller feeds.
    pub fn with_input(input: PadInput, config: PadConfig, start: [f64; 3]) -> Self {
        GamepadDevice {
            input,
            config,
            hand: RateHand::new(start, config.limits),
            name: "gamepad".into(),
            reader: None,
            peak: (0.0, 0.0, None),
        }
    }
}

impl HapticDevice for GamepadDevice {
    fn name(&self) -> &str {
        &self.name
    }

    /// No force output; the force it takes, to render as rumble, is up to
    /// [`PadConfig::rumble_full_n`].
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            max_force_n: self.config.rumble_full_n,
            max_continuous_force_n: self.config.rumble_full_n,
            ..Capabilities::INPUT_ONLY
        }
    }

    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        let c = self.config;
        let dt = self.hand.since_last(now);
        let g = self.input.lock();
        if let Some(why) = &g.gone {
            return Err(HapticError::Stalled(format!("the gamepad: {why}")));
        }
        let s = g.sticks.map(|v| dead_banded(v, c.dead_band));
        let up = (g.triggers[1] - g.triggers[0]).clamp(-1.0, 1.0);
        let grip = g.grip;
        drop(g);
        match c.mode {
            PadMode::Joints => {
                let rate = [-s[0], s[1], (s[3] + up).clamp(-1.0, 1.0)];
                self.hand.turn(rate.map(|r| r * c.joint_rate_rad_s), dt);
            }
            PadMode::Cartesian => {
                // The Omni's frame: x right, y up, z toward the user.
                let v = [s[0], (s[3] + up).clamp(-1.0, 1.0), -s[1]];
                self.hand.translate(v.map(|v| v * c.speed_m_s), dt);
                self.hand.twist([s[2] * c.gimbal_rate_rad_s, 0.0, 0.0], dt);
            }
        }
        Ok(self.hand.state(now, u32::from(grip)))
    }

    /// No force: its amplitude, as rumble.
    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        let m = force_n.iter().map(|f| f * f).sum::<f64>().sqrt();
        let m = if m.is_finite() { m } else { 0.0 };
        let now = std::time::Instant::now();
        let (last, this, since) = &mut self.peak;
        if since.is_none_or(|t| (now - t).as_secs_f64() > RUMBLE_WINDOW_S) {
            *last = *this;
            *this = m;
            *since = Some(now);
        } else {
            *this = this.max(m);
        }
        // The amplitude over one to two windows: steady through the vibration's zero crossings.
        let peak = last.max(*this);
        let strength = if self.config.rumble_full_n > 0.0 {
            (peak / self.config.rumble_full_n).min(1.0) as f32
        } else {
            0.0
        };
        let mut g = self.input.lock();
        if (strength - g.rumble).abs() > 0.05 || (strength == 0.0 && g.rumble != 0.0) {
            g.rumble = strength;
            g.counts.rumble_changes += 1;
        }
        Ok(())
    }
}

/// gilrs's thread: it feeds a [`PadInput`] with one pad's events and plays the rumble asked for.
struct PadReader {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl PadReader {
    fn start(input: PadInput, want: Option<String>) -> Result<(PadReader, String), HapticError> {
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("gamepad".into())
                .spawn(move || pad_thread(input, want, stop, tx))
                .map_err(|e| HapticError::NoDevice(format!("the gamepad's thread: {e}")))?
        };
        let reader = PadReader {
            stop,
            thread: Some(thread),
        };
        match rx.recv_timeout(Duration::from_secs(5)) {
            Ok(Ok(name)) => Ok((reader, name)),
            Ok(Err(e)) => Err(e),
            Err(_) => Err(HapticError::NoDevice(
                "gilrs did not answer within 5 s".into(),
            )),
        }
    }
}

impl Drop for PadReader {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn pad_thread(
    input: PadInput,
    want: Option<String>,
    stop: Arc<AtomicBool>,
    opened: std::sync::mpsc::SyncSender<Result<String, HapticError>>,
) {
    let mut gilrs = match gilrs::Gilrs::new() {
        Ok(g) => g,
        Err(e) => {
            let _ = opened.send(Err(HapticError::NoDevice(format!(
                "the gamepad library could not start: {e}"
            ))));
            return;
        }
    };
    let found = gilrs
        .gamepads()
        .find(|(_, p)| {
            p.is_connected()
                && want
                    .as_deref()
                    .is_none_or(|w| p.name().to_lowercase().contains(&w.to_lowercase()))
        })
        .map(|(id, p)| (id, p.name().to_owned(), p.is_ff_supported()));
    let Some((id, name, ff)) = found else {
        let seen: Vec<String> = gilrs.gamepads().map(|(_, p)| p.name().to_owned()).collect();
        let what = match &want {
            Some(w) => format!("no connected gamepad's name contains `{w}`"),
            None => "no gamepad is connected".into(),
        };
        let _ = opened.send(Err(HapticError::NoDevice(format!(
            "{what} (seen: {}); is it plugged in, and may this user read /dev/input/event*?",
            if seen.is_empty() {
                "none".into()
            } else {
                seen.join(", ")
            }
        ))));
        return;
    };
    // The rumble: one endless strong effect, its gain the strength asked for.
    let effect = ff
        .then(|| {
            use gilrs::ff::{BaseEffect, BaseEffectType, EffectBuilder, Repeat, Replay, Ticks};
            EffectBuilder::new()
                .add_effect(BaseEffect {
                    kind: BaseEffectType::Strong {
                        magnitude: u16::MAX,
                    },
                    scheduling: Replay {
                        play_for: Ticks::from_ms(1000),
                        ..Default::default()
                    },
                    envelope: Default::default(),
                })
                .repeat(Repeat::Infinitely)
                .gain(0.0)
                .gamepads(&[id])
                .finish(&mut gilrs)
                .ok()
        })
        .flatten();
    if let Some(e) = &effect {
        let _ = e.play();
    }
    let _ = opened.send(Ok(name));
    let mut played = 0.0f32;
    while !stop.load(Ordering::Acquire) {
        while let Some(ev) = gilrs.next_event_blocking(Some(Duration::from_millis(10))) {
            if ev.id != id {
                continue;
            }
            match ev.event {
                gilrs::EventType::AxisChanged(a, v, _) => input.axis(a, v),
                gilrs::EventType::ButtonChanged(b, v, _) => input.button(b, v),
                gilrs::EventType::ButtonPressed(b, _) => input.pressed(b),
                gilrs::EventType::Disconnected => input.gone("unplugged"),
                _ => {}
            }
        }
        let want = input.rumble();
        if let Some(e) = &effect {
            if want != played {
                let _ = e.set_gain(want);
                played = want;
            }
        }
    }
    if let Some(e) = &effect {
        let _ = e.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sticks_triggers_and_the_grip_button_move_the_hand_as_documented() {
        let input = PadInput::default();
        let mut d = GamepadDevice::with_input(input.clone(), PadConfig::default(), [0.0, 0.8, 0.0]);
        d.read(0.0).unwrap();
        // Within the dead band: nothing moves.
        input.axis(Axis::LeftStickX, 0.1);
        assert_eq!(d.read(0.05).unwrap().joints, [0.0, 0.8, 0.0]);
        // Full right: joint 1 turns right (negative) at the joint rate; up: joint 2 reaches.
        input.axis(Axis::LeftStickX, 1.0);
        input.axis(Axis::LeftStickY, 1.0);
        input.button(Button::RightTrigger2, 1.0);
        input.pressed(Button::South);
        let s = d.read(0.10).unwrap();
        assert!((s.joints[0] + 0.04).abs() < 1e-9, "{:?}", s.joints);
        assert!((s.joints[1] - 0.84).abs() < 1e-9);
        assert!((s.joints[2] - 0.04).abs() < 1e-9);
        assert_eq!(s.buttons, 1);
        input.pressed(Button::South);
        input.pressed(Button::East);
        assert_eq!(d.read(0.10).unwrap().buttons, 0);
        // A value out of range is taken clamped and counted; a NaN is not taken.
        input.axis(Axis::LeftStickY, f32::NAN);
        input.axis(Axis::RightStickY, 7.0);
        assert_eq!(input.counts().bad_values, 2);
        // Unplugged: the read fails, naming the pad.
        input.gone("unplugged");
        let e = d.read(0.15).unwrap_err().to_string();
        assert!(e.contains("gamepad") && e.contains("unplugged"), "{e}");
    }

    #[test]
    fn cartesian_sticks_move_the_stylus_and_contact_rumbles() {
        let input = PadInput::default();
        let config = PadConfig {
            mode: PadMode::Cartesian,
            ..PadConfig::default()
        };
        let mut d = GamepadDevice::with_input(input.clone(), config, [0.0, 0.8, 0.0]);
        let p0 = d.read(0.0).unwrap().stylus_m;
        input.axis(Axis::LeftStickY, 1.0); // away from the operator: −z
        let mut p = p0;
        for k in 1..=100 {
            p = d.read(f64::from(k) * 0.001).unwrap().stylus_m;
        }
        assert!((p[2] - p0[2] + 0.01).abs() < 5e-4, "{p0:?} → {p:?}");
        assert!((p[0] - p0[0]).abs() < 5e-4 && (p[1] - p0[1]).abs() < 5e-4);
        // The contact vibration (a 250 Hz force, read at 1 kHz: 0, A, 0, −A, …) rumbles at its
        // amplitude, steadily, and stops a window after the force does.
        assert_eq!(d.capabilities().max_continuous_force_n, 0.6);
        for k in 0..40 {
            let f = 0.3 * (f64::from(k) * std::f64::consts::FRAC_PI_2).sin();
            d.command_force([0.0, f, 0.0]).unwrap();
            std::thread::sleep(std::time::Duration::from_millis(1));
            if k > 1 {
                assert!(
                    (input.rumble() - 0.5).abs() < 1e-6,
                    "{k}: {}",
                    input.rumble()
                );
            }
        }
        assert_eq!(input.counts().rumble_changes, 1);
        for _ in 0..2 {
            std::thread::sleep(std::time::Duration::from_millis(45));
            d.command_force([0.0; 3]).unwrap();
        }
        assert_eq!(input.rumble(), 0.0);
        // Nonsense is no force.
        d.command_force([f64::NAN, 0.0, 0.0]).unwrap();
        assert_eq!(input.rumble(), 0.0);
    }
}
