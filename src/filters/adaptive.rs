//! Beyond the thesis: a constant-velocity filter whose extrapolation adapts online.
//!
//! The thesis blames sudden stops and direction changes for the Kalman filters' large errors at
//! 400 and 800 ms: the constant-velocity model extrapolates the last velocity for the whole
//! horizon, and human motion rarely keeps a velocity that long. On real head motion a plain
//! constant-velocity LKF is worse than holding the last sample at 800 ms.
//!
//! This predictor keeps the LKF's estimate (θ, ω) per joint and extrapolates it with a bank of
//! damped-velocity models, from "hold the estimate" to "keep the velocity":
//!
//! ```text
//! θ̂_c(h) = θ + ω·g_c(h),   g_c(h) = τ_c·(1 − e^(−h/τ_c))      (τ = 0: g = 0;  τ = ∞: g = h)
//! ```
//!
//! i.e. the velocity decays with time constant τ_c. Which τ fits depends on the operator, the
//! joint and the horizon, so the predictor measures it as it goes: it keeps the estimates of the
//! last `max_lag` frames, and when a sample arrives it scores, for every lag k and model c, the
//! prediction made k frames ago for now: an exponentially forgetting mean of the squared error
//! `E[k][c][j]` per joint. A prediction at horizon h (k = round(h/Δt) frames) combines the models
//! with inverse-error weights, `w_c ∝ E[k][c][j]^(−power)` (a forecast combination in the manner of
//! Bates & Granger 1969). Every score is of predictions already made against samples already
//! seen: the predictor is causal. Where velocity keeps, the τ = ∞ model wins and the predictor
//! is the LKF; where it does not, it falls back towards holding, so it is never much worse than
//! hold-last.

use serde::{Deserialize, Serialize};

use crate::text::Invalid;

use super::lkf::{CvNoise, Lkf};
use super::robust::RobustConfig;
use super::{Angles, FilterError, Predictor, Sample};

/// Number of damping models in the bank.
pub const MODELS: usize = 6;
/// The longest lag (frames) whose errors are tracked.
pub const MAX_LAG: usize = 64;

/// Configuration of the adaptive predictor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptiveConfig {
    /// Noise model of the underlying constant-velocity filter (default: the LKF's).
    pub noise: CvNoise,
    /// Velocity time constants of the model bank, seconds; 0 holds the estimate, `inf` keeps
    /// the velocity (default: [0, 0.1, 0.2, 0.4, 0.8, inf]).
    pub damping_s: [f64; MODELS],
    /// Lags tracked, frames, ≤ 64 (default: 48, 2 s at 24 fps); longer horizons use the last.
    pub max_lag: usize,
    /// Forgetting factor of the error scores per frame, in (0, 1) (default: 0.97, a memory of
    /// about 33 frames).
    pub forget: f64,
    /// Power of the inverse-error weights; larger picks the best model more sharply
    /// (default: 2).
    pub power: f64,
    /// Frame period assumed before two samples have been seen, seconds (default: 1/24).
    pub nominal_dt: f64,
}

impl Default for AdaptiveConfig {
    fn default() -> Self {
        AdaptiveConfig {
            noise: CvNoise::default(),
            damping_s: [0.0, 0.1, 0.2, 0.4, 0.8, f64::INFINITY],
            max_lag: 48,
            forget: 0.97,
            power: 2.0,
            nominal_dt: 1.0 / 24.0,
        }
    }
}

impl AdaptiveConfig {
    pub(crate) fn validate(&self) -> Result<(), Invalid> {
        self.noise.validate("adaptive.noise")?;
        if self.damping_s.iter().any(|t| t.is_nan() || *t < 0.0) {
            return Err(Invalid::new(
                "adaptive.damping_s",
                "must be >= 0 (inf keeps the velocity)",
            ));
        }
        if self.max_lag == 0 || self.max_lag > MAX_LAG {
            return Err(Invalid::new(
                "adaptive.max_lag",
                format!("must be in 1..={MAX_LAG} (got {})", self.max_lag),
            ));
        }
        if !(self.forget > 0.0 && self.forget < 1.0) {
            return Err(Invalid::new(
                "adaptive.forget",
                format!("must be in (0, 1) (got {})", self.forget),
            ));
        }
        if !(self.power.is_finite() && self.power > 0.0) {
            return Err(Invalid::new(
                "adaptive.power",
                format!("must be > 0 (got {})", self.power),
            ));
        }
        if !(self.nominal_dt.is_finite() && self.nominal_dt > 0.0) {
            return Err(Invalid::new(
                "adaptive.nominal_dt",
                format!("must be > 0 (got {})", self.nominal_dt),
            ));
        }
        Ok(())
    }
}

/// The damped-velocity gain g(h) for time constant τ.
#[inline]
fn gain(tau: f64, h: f64) -> f64 {
    if tau == 0.0 {
        0.0
    } else if tau.is_infinite() {
        h
    } else {
        tau * (1.0 - (-h / tau).exp())
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Past {
    theta: Angles,
    omega: Angles,
}

/// The adaptive damped-velocity predictor (see the module docs).
#[derive(Debug, Clone)]
pub struct Adaptive {
    config: AdaptiveConfig,
    robust: RobustConfig,
    lkf: Lkf,
    /// Ring of past estimates, `head` is the newest.
    ring: [Past; MAX_LAG],
    head: usize,
    len: usize,
    inits_seen: u64,
    /// Error scores E[lag − 1][model][joint]: exponentially forgetting sums of squared errors,
    /// starting from zero (all models of a lag share the same number of terms, so the weights,
    /// which are normalised, need no bias correction).
    err: [[[f64; 3]; MODELS]; MAX_LAG],
    /// Gains g_c(k·Δt) for the frame period `gain_dt`.
    gains: [[f64; MODELS]; MAX_LAG],
    gain_dt: f64,
    last_t: Option<f64>,
}

impl Adaptive {
    /// A predictor with the given configuration.
    pub fn new(config: &AdaptiveConfig, robust: &RobustConfig) -> Result<Self, FilterError> {
        config.validate()?;
        let mut a = Adaptive {
            config: *config,
            robust: *robust,
            lkf: Lkf::new(&config.noise, robust),
            ring: [Past::default(); MAX_LAG],
            head: 0,
            len: 0,
            inits_seen: 0,
            err: [[[0.0; 3]; MODELS]; MAX_LAG],
            gains: [[0.0; MODELS]; MAX_LAG],
            gain_dt: 0.0,
            last_t: None,
        };
        a.set_gains(config.nominal_dt);
        Ok(a)
    }

    fn set_gains(&mut self, dt: f64) {
        self.gain_dt = dt;
        for k in 0..MAX_LAG {
            for c in 0..MODELS {
                self.gains[k][c] = gain(self.config.damping_s[c], (k + 1) as f64 * dt);
            }
        }
    }

    /// The current weights of the models for joint `j` at a horizon of `lag` frames.
    pub fn weights(&self, lag: usize, j: usize) -> [f64; MODELS] {
        let k = lag.clamp(1, self.config.max_lag) - 1;
        let mut w = [0.0; MODELS];
        let mut sum = 0.0;
        for (c, wc) in w.iter_mut().enumerate() {
            *wc = (self.err[k][c][j] + 1e-12).powf(-self.config.power);
            sum += *wc;
        }
        for wc in &mut w {
            *wc /= sum;
        }
        w
    }
}

impl Predictor for Adaptive {
    fn name(&self) -> &str {
        "adaptive"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        self.lkf.observe(s)?;
        if let Some(last) = self.last_t {
            let dt = s.t - last;
            if dt > 0.0 && (dt - self.gain_dt).abs() > 1e-9 * dt {
                self.set_gains(dt);
            }
        }
        self.last_t = Some(s.t);
        let inits = self.lkf.initialisations();
        if inits != self.inits_seen {
            // Past estimates from before a restart say nothing about now; the scores, which
            // describe the operator, are kept.
            self.inits_seen = inits;
            self.len = 0;
        }
        let f = self.config.forget;
        let lags = self.len.min(self.config.max_lag);
        for k in 0..lags {
            let past = &self.ring[(self.head + MAX_LAG - k) % MAX_LAG];
            for c in 0..MODELS {
                let g = self.gains[k][c];
                for j in 0..3 {
                    let w = self.robust.clamp_speed(past.omega[j]);
                    let e = s.q[j] - (past.theta[j] + w * g);
                    let slot = &mut self.err[k][c][j];
                    *slot = f * *slot + (1.0 - f) * e * e;
                }
            }
        }
        let joints = self.lkf.joints();
        self.head = (self.head + 1) % MAX_LAG;
        self.ring[self.head] = Past {
            theta: [joints[0].theta, joints[1].theta, joints[2].theta],
            omega: [joints[0].omega, joints[1].omega, joints[2].omega],
        };
        self.len = (self.len + 1).min(MAX_LAG);
        Ok(())
    }

    fn predict(&self, horizon: f64) -> Angles {
        if self.len == 0 {
            return [0.0; 3];
        }
        let cur = &self.ring[self.head];
        let lag = (horizon / self.gain_dt).round().max(1.0) as usize;
        let mut out = [0.0; 3];
        for j in 0..3 {
            let w = self.weights(lag, j);
            let g: f64 = (0..MODELS)
                .map(|c| w[c] * gain(self.config.damping_s[c], horizon))
                .sum();
            out[j] = cur.theta[j] + self.robust.clamp_speed(cur.omega[j]) * g;
        }
        out
    }

    fn reset(&mut self) {
        self.lkf.reset();
        self.len = 0;
        self.inits_seen = self.lkf.initialisations();
        self.err = [[[0.0; 3]; MODELS]; MAX_LAG];
        self.last_t = None;
        self.set_gains(self.config.nominal_dt);
    }

    fn restart(&mut self) {
        // Keep the error scores: they describe the operator, not the interrupted motion.
        self.lkf.reset();
        self.len = 0;
        self.inits_seen = self.lkf.initialisations();
        self.last_t = None;
    }

    fn initialisations(&self) -> u64 {
        self.lkf.initialisations()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefers_full_velocity_on_steady_motion() {
        let mut a = Adaptive::new(&AdaptiveConfig::default(), &RobustConfig::off()).unwrap();
        for k in 0..300 {
            let t = k as f64 / 24.0;
            a.observe(&Sample::new(t, [0.4 * t, 0.0, 0.0])).unwrap();
        }
        let w = a.weights(10, 0);
        assert!(w[MODELS - 1] > 0.9, "{w:?}");
    }

    #[test]
    fn restart_keeps_what_was_learned_and_reset_forgets_it() {
        let mut a = Adaptive::new(&AdaptiveConfig::default(), &RobustConfig::off()).unwrap();
        for k in 0..300 {
            let t = k as f64 / 24.0;
            a.observe(&Sample::new(t, [0.4 * t, 0.0, 0.0])).unwrap();
        }
        let learned = a.weights(10, 0);
        a.restart();
        assert_eq!(a.predict(0.1), [0.0; 3]);
        assert_eq!(a.weights(10, 0), learned);
        a.reset();
        let uniform = a.weights(10, 0);
        assert!(
            uniform
                .iter()
                .all(|w| (w - 1.0 / MODELS as f64).abs() < 1e-12),
            "{uniform:?}"
        );
    }

    #[test]
    fn prefers_holding_on_back_and_forth_motion() {
        // A fast oscillation whose period is shorter than twice the horizon: extrapolating
        // velocity is worse than holding.
        let mut a = Adaptive::new(&AdaptiveConfig::default(), &RobustConfig::off()).unwrap();
        for k in 0..600 {
            let t = k as f64 / 24.0;
            a.observe(&Sample::new(
                t,
                [0.3 * (2.0 * std::f64::consts::PI * 1.2 * t).sin(), 0.0, 0.0],
            ))
            .unwrap();
        }
        let w = a.weights(20, 0);
        assert!(w[MODELS - 1] < 0.05, "{w:?}");
    }
}
