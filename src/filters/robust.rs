//! Guards against rough real data: gaps, glitches and violent stretches.
//!
//! Real recordings hold gaps (no samples for a while), glitches (a headset taken off: 100°+ jumps
//! between samples) and uneven sampling. Every predictor applies the same three rules:
//! - **gap**: a sample more than `gap_s` after the previous one (or before it) re-initialises the
//!   filter at that sample, with zero velocity: nothing is ever predicted across a gap;
//! - **jump gate**: a sample whose innovation (distance from the filter's one-step prediction)
//!   exceeds `jump_deg` in any angle is an outlier of the motion model: the filter re-initialises
//!   at it rather than chasing it with a huge velocity;
//! - **speed bound**: the velocity used to extrapolate is clamped to `max_speed_deg_s`.

use serde::{Deserialize, Serialize};

/// The robustness rules shared by every predictor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobustConfig {
    /// A gap between samples longer than this re-initialises the filter, seconds
    /// (default: 0.2, i.e. about 5 frames at 24 fps).
    pub gap_s: f64,
    /// An innovation larger than this in any angle re-initialises the filter, degrees
    /// (default: 30, i.e. 720 °/s of unexplained motion within one 24 fps frame).
    pub jump_deg: f64,
    /// The extrapolated angular speed is clamped to this, degrees per second (default: 720).
    pub max_speed_deg_s: f64,
}

impl Default for RobustConfig {
    fn default() -> Self {
        RobustConfig {
            gap_s: 0.2,
            jump_deg: 30.0,
            max_speed_deg_s: 720.0,
        }
    }
}

impl RobustConfig {
    /// No guard at all: the plain filter equations (used to compare with reference
    /// implementations).
    pub fn off() -> Self {
        RobustConfig {
            gap_s: f64::INFINITY,
            jump_deg: f64::INFINITY,
            max_speed_deg_s: f64::INFINITY,
        }
    }

    /// The jump gate in radians.
    pub fn jump_rad(&self) -> f64 {
        self.jump_deg.to_radians()
    }

    /// The speed bound in radians per second.
    pub fn max_speed(&self) -> f64 {
        self.max_speed_deg_s.to_radians()
    }

    /// Clamp an angular velocity to the speed bound.
    #[inline]
    pub fn clamp_speed(&self, w: f64) -> f64 {
        let m = self.max_speed();
        w.clamp(-m, m)
    }

    pub(crate) fn validate(&self) -> Result<(), crate::text::Invalid> {
        for (name, v) in [
            ("robust.gap_s", self.gap_s),
            ("robust.jump_deg", self.jump_deg),
            ("robust.max_speed_deg_s", self.max_speed_deg_s),
        ] {
            if v.is_nan() || v <= 0.0 {
                return Err(crate::text::Invalid::new(
                    name,
                    format!("must be > 0 (got {v})"),
                ));
            }
        }
        Ok(())
    }
}

/// What a new sample means for a filter's time line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Step {
    /// (Re-)initialise at this sample.
    Init,
    /// Advance by `dt` seconds and update.
    Advance(f64),
}

/// The time line of a filter: the last sample time, and the gap rule.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Timeline {
    last_t: Option<f64>,
    last_dt: Option<f64>,
    /// How many times the filter was (re-)initialised: lets a wrapper notice a re-initialisation.
    pub(crate) inits: u64,
}

impl Timeline {
    pub(crate) fn step(&mut self, t: f64, cfg: &RobustConfig) -> Step {
        let s = match self.last_t {
            None => Step::Init,
            Some(last) => {
                let dt = t - last;
                if !(0.0..=cfg.gap_s).contains(&dt) {
                    Step::Init
                } else {
                    if dt > 0.0 {
                        self.last_dt = Some(dt);
                    }
                    Step::Advance(dt)
                }
            }
        };
        if s == Step::Init {
            self.last_dt = None;
        }
        self.last_t = Some(t);
        s
    }

    pub(crate) fn started(&self) -> bool {
        self.last_t.is_some()
    }

    /// The last sample interval seen since the last initialisation.
    pub(crate) fn last_dt(&self) -> Option<f64> {
        self.last_dt
    }

    pub(crate) fn reset(&mut self) {
        self.last_t = None;
        self.last_dt = None;
    }
}

/// Whether any component of an innovation exceeds the jump gate.
#[inline]
pub(crate) fn is_jump(innovation: &[f64; 3], cfg: &RobustConfig) -> bool {
    let g = cfg.jump_rad();
    innovation.iter().any(|v| v.abs() > g)
}

/// A sample with a non-finite value is `filter`'s error ([`super::FilterError::NonFinite`]).
#[inline]
pub(crate) fn require_finite(
    sample: &super::Sample,
    filter: &'static str,
) -> Result<(), super::FilterError> {
    if finite(sample) {
        Ok(())
    } else {
        Err(super::FilterError::NonFinite {
            filter,
            t: sample.t,
        })
    }
}

/// Whether every value is finite.
#[inline]
pub(crate) fn finite(sample: &super::Sample) -> bool {
    sample.t.is_finite()
        && sample.q.iter().all(|v| v.is_finite())
        && sample
            .stylus
            .is_none_or(|s| s.iter().all(|v| v.is_finite()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gap_and_backwards_time_reinitialise() {
        let c = RobustConfig::default();
        let mut tl = Timeline::default();
        assert_eq!(tl.step(0.0, &c), Step::Init);
        assert_eq!(tl.step(0.1, &c), Step::Advance(0.1));
        assert_eq!(tl.step(0.5, &c), Step::Init);
        assert_eq!(tl.step(0.4, &c), Step::Init);
        assert_eq!(tl.step(0.4, &c), Step::Advance(0.0));
    }

    #[test]
    fn jump_gate() {
        let c = RobustConfig::default();
        assert!(!is_jump(&[0.1, -0.2, 0.3], &c));
        assert!(is_jump(&[0.0, -0.6, 0.0], &c));
    }
}
