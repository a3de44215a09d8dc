//! What the loop does when the operator's device misbehaves: the arm holds its last target.
//!
//! Every sample the loop takes from a device passes an [`InputGuard`] before it becomes an arm
//! target. A sample is refused when the read failed (a device error or fault), when a value is
//! not finite, when a joint angle is outside the device's range, or when the device's own clock
//! stood still for longer than the stall time (a device that stopped answering but keeps
//! returning its last frame). While samples are refused the guard hands out the last sound one,
//! so the arm holds the pose it was given, the gripper keeps its state, and the refusal is logged
//! once, with the time it began and the reason; when sound samples come back, that is logged too.

use super::{DeviceState, HapticError};

/// How the guard judges samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardConfig {
    /// Per-joint range of the device's three arm joint angles, radians (lower, upper); a sample
    /// outside it by more than `range_margin_rad` is refused.
    pub joint_range_rad: [(f64, f64); 3],
    /// Slack on that range, radians (default 0.2: the limits in robots/omni.urdf are measured
    /// by hand).
    pub range_margin_rad: f64,
    /// Longest time the device's own clock may stand still before its samples are refused,
    /// seconds (default 0.1: a hundred servo frames of a 1 kHz device).
    pub stall_s: f64,
}

impl Default for GuardConfig {
    /// The Phantom Omni's joint ranges (robots/omni.urdf).
    fn default() -> Self {
        GuardConfig {
            joint_range_rad: [(-0.98, 0.98), (-0.2, 1.75), (-2.2, 1.5)],
            range_margin_rad: 0.2,
            stall_s: 0.1,
        }
    }
}

/// A change in what the guard lets through, for the log.
#[derive(Debug, Clone, PartialEq)]
pub enum GuardEvent {
    /// Samples are refused from this loop time on, for this reason; the arm holds.
    Holding {
        /// Loop time, seconds.
        t: f64,
        /// Why.
        reason: String,
    },
    /// Sound samples again from this loop time on.
    Resumed {
        /// Loop time, seconds.
        t: f64,
    },
}

/// See the module docs.
#[derive(Debug, Clone)]
pub struct InputGuard {
    config: GuardConfig,
    last_good: Option<DeviceState>,
    /// The device clock's last value and the loop time it last changed.
    clock: Option<(f64, f64)>,
    holding: bool,
    refused: u64,
    events: Vec<GuardEvent>,
}

impl InputGuard {
    /// A guard judging by `config`.
    pub fn new(config: GuardConfig) -> Self {
        InputGuard {
            config,
            last_good: None,
            clock: None,
            holding: false,
            refused: 0,
            events: Vec::new(),
        }
    }

    /// Why `s` read at loop time `now` is refused, or None if it is sound.
    fn judge(&mut self, now: f64, s: &DeviceState) -> Option<String> {
        if !s.is_plausible() {
            return Some("a value is not finite or an angle is beyond ±2π".into());
        }
        let m = self.config.range_margin_rad;
        for (i, (q, (lo, hi))) in s.joints.iter().zip(self.config.joint_range_rad).enumerate() {
            if *q < lo - m || *q > hi + m {
                return Some(format!(
                    "joint {} at {q:.3} rad is outside the device's range [{lo}, {hi}]",
                    i + 1
                ));
            }
        }
        match self.clock {
            Some((dt, since)) if s.device_t == dt => {
                if now - since > self.config.stall_s {
                    return Some(format!(
                        "the device's clock has stood still at {dt:.3} s for {:.3} s",
                        now - since
                    ));
                }
            }
            _ => self.clock = Some((s.device_t, now)),
        }
        None
    }

    /// Take the outcome of a device read at loop time `now`; returns the sample to act on: this
    /// one if it is sound, else the last sound one (None before any was sound).
    pub fn accept(
        &mut self,
        now: f64,
        read: Result<DeviceState, HapticError>,
    ) -> Option<&DeviceState> {
        let refusal = match read {
            Ok(s) => match self.judge(now, &s) {
                None => {
                    self.last_good = Some(s);
                    None
                }
                Some(r) => Some(r),
            },
            Err(e) => Some(format!("the device failed: {e}")),
        };
        match (refusal, self.holding) {
            (Some(reason), false) => {
                self.holding = true;
                self.refused += 1;
                self.events.push(GuardEvent::Holding { t: now, reason });
            }
            (Some(_), true) => self.refused += 1,
            (None, true) => {
                self.holding = false;
                self.events.push(GuardEvent::Resumed { t: now });
            }
            (None, false) => {}
        }
        self.last_good.as_ref()
    }

    /// Whether the last sample was refused (the arm is holding).
    pub fn holding(&self) -> bool {
        self.holding
    }

    /// Samples refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// The log of changes so far.
    pub fn events(&self) -> &[GuardEvent] {
        &self.events
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(t: f64, q0: f64) -> DeviceState {
        DeviceState {
            t,
            device_t: t,
            joints: [q0, 0.5, -0.5],
            ..Default::default()
        }
    }

    #[test]
    fn bad_samples_hold_the_last_good_one_and_are_logged_once() {
        let mut g = InputGuard::new(GuardConfig::default());
        assert!(g.accept(0.0, Ok(state(0.0, 0.1))).is_some());
        let mut nan = state(0.001, 0.2);
        nan.joints[1] = f64::NAN;
        assert_eq!(g.accept(0.001, Ok(nan)).unwrap().joints[0], 0.1);
        assert_eq!(
            g.accept(0.002, Ok(state(0.002, 3.0))).unwrap().joints[0],
            0.1
        );
        let err = Err(HapticError::Stalled("no answer".into()));
        assert_eq!(g.accept(0.003, err).unwrap().joints[0], 0.1);
        assert!(g.holding());
        assert_eq!(g.refused(), 3);
        assert_eq!(
            g.accept(0.004, Ok(state(0.004, 0.3))).unwrap().joints[0],
            0.3
        );
        assert!(!g.holding());
        match g.events() {
            [GuardEvent::Holding { t, reason }, GuardEvent::Resumed { t: t2 }] => {
                assert_eq!((*t, *t2), (0.001, 0.004));
                assert!(reason.contains("not finite"), "{reason}");
            }
            e => panic!("{e:?}"),
        }
    }

    #[test]
    fn a_device_whose_clock_stops_is_refused_after_the_stall_time() {
        let mut g = InputGuard::new(GuardConfig::default());
        let frozen = state(1.0, 0.2);
        for k in 0..=99 {
            let now = 1.0 + k as f64 * 1e-3;
            g.accept(now, Ok(frozen));
        }
        assert!(!g.holding(), "99 ms of a still clock is allowed");
        g.accept(1.102, Ok(frozen));
        assert!(g.holding());
        match &g.events()[0] {
            GuardEvent::Holding { reason, .. } => assert!(reason.contains("stood still")),
            e => panic!("{e:?}"),
        }
        g.accept(1.103, Ok(state(1.103, 0.25)));
        assert!(!g.holding());
    }

    #[test]
    fn nothing_is_acted_on_before_a_sound_sample() {
        let mut g = InputGuard::new(GuardConfig::default());
        assert!(g.accept(0.0, Ok(state(0.0, f64::INFINITY))).is_none());
        assert!(g.holding());
    }
}
