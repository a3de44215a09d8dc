//! Double exponential smoothing prediction (LaViola, "Double exponential smoothing: an
//! alternative to Kalman filter-based predictive tracking", EGVE 2003).
//!
//! For each angle p_t, with smoothing factor α ∈ (0, 1):
//!
//! ```text
//! S′_t  = α p_t + (1 − α) S′_{t−1}
//! S″_t  = α S′_t + (1 − α) S″_{t−1}
//! p̂_{t+τ} = (2 + ατ/(1 − α)) S′_t − (1 + ατ/(1 − α)) S″_t      τ in sample periods
//! ```
//!
//! initialised with S′ = S″ = p_0. A horizon h seconds is τ = h/Δt with Δt the last sample
//! interval. LaViola reports it ≈135× faster than Kalman-filter prediction at about equal
//! accuracy. The implied velocity α/(1−α)·(S′ − S″)/Δt is bounded by the speed bound.

use serde::{Deserialize, Serialize};

use crate::text::Invalid;

use super::robust::{self, RobustConfig, Step, Timeline};
use super::{Angles, FilterError, Predictor, Sample};

/// Configuration of the double exponential smoothing predictor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DespConfig {
    /// Smoothing factor α in (0, 1) (default: 0.5).
    pub alpha: f64,
    /// Sample interval assumed before two samples have been seen, seconds (default: 1/24).
    pub nominal_dt: f64,
}

impl Default for DespConfig {
    fn default() -> Self {
        DespConfig {
            alpha: 0.5,
            nominal_dt: 1.0 / 24.0,
        }
    }
}

/// The double exponential smoothing predictor (see the module docs).
#[derive(Debug, Clone)]
pub struct Desp {
    config: DespConfig,
    robust: RobustConfig,
    s1: Angles,
    s2: Angles,
    timeline: Timeline,
}

impl Desp {
    /// A predictor with the given configuration; α must lie in (0, 1).
    pub fn new(config: &DespConfig, robust: &RobustConfig) -> Result<Self, FilterError> {
        if !(config.alpha > 0.0 && config.alpha < 1.0) {
            return Err(Invalid::new(
                "desp.alpha",
                format!("must be in (0, 1) (got {})", config.alpha),
            )
            .into());
        }
        if !(config.nominal_dt > 0.0 && config.nominal_dt.is_finite()) {
            return Err(Invalid::new(
                "desp.nominal_dt",
                format!("must be > 0 (got {})", config.nominal_dt),
            )
            .into());
        }
        Ok(Desp {
            config: *config,
            robust: *robust,
            s1: [0.0; 3],
            s2: [0.0; 3],
            timeline: Timeline::default(),
        })
    }

    fn dt(&self) -> f64 {
        self.timeline.last_dt().unwrap_or(self.config.nominal_dt)
    }

    fn extrapolate(&self, tau: f64) -> Angles {
        let a = self.config.alpha;
        let k = a / (1.0 - a);
        let dt = self.dt();
        let mut out = [0.0; 3];
        for i in 0..3 {
            // p̂ = (2S′ − S″) + τ·k(S′ − S″): a level plus a slope per step; the slope is
            // bounded as a speed.
            let level = 2.0 * self.s1[i] - self.s2[i];
            let slope = self.robust.clamp_speed(k * (self.s1[i] - self.s2[i]) / dt) * dt;
            out[i] = level + tau * slope;
        }
        out
    }
}

impl Predictor for Desp {
    fn name(&self) -> &str {
        "desp"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        robust::require_finite(s, "desp")?;
        let step = self.timeline.step(s.t, &self.robust);
        let jump = step != Step::Init && {
            let one = self.extrapolate(1.0);
            let innov = [s.q[0] - one[0], s.q[1] - one[1], s.q[2] - one[2]];
            robust::is_jump(&innov, &self.robust)
        };
        if step == Step::Init || jump {
            self.timeline.inits += 1;
            self.s1 = s.q;
            self.s2 = s.q;
            return Ok(());
        }
        let a = self.config.alpha;
        for i in 0..3 {
            self.s1[i] = a * s.q[i] + (1.0 - a) * self.s1[i];
            self.s2[i] = a * self.s1[i] + (1.0 - a) * self.s2[i];
        }
        Ok(())
    }

    fn predict(&self, horizon: f64) -> Angles {
        if !self.timeline.started() {
            return [0.0; 3];
        }
        self.extrapolate(horizon / self.dt())
    }

    fn reset(&mut self) {
        self.timeline.reset();
        self.s1 = [0.0; 3];
        self.s2 = [0.0; 3];
    }

    fn initialisations(&self) -> u64 {
        self.timeline.inits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laviola_formula_on_a_ramp() {
        // On p_t = c·t the smoothed values lag by fixed amounts and the prediction is exact.
        let mut f = Desp::new(&DespConfig::default(), &RobustConfig::off()).unwrap();
        for k in 0..200 {
            let t = k as f64 / 24.0;
            f.observe(&Sample::new(t, [0.5 * t, -0.2 * t, 0.0]))
                .unwrap();
        }
        let t = 199.0 / 24.0 + 10.0 / 24.0;
        let p = f.predict(10.0 / 24.0);
        assert!((p[0] - 0.5 * t).abs() < 1e-9);
        assert!((p[1] + 0.2 * t).abs() < 1e-9);
    }

    #[test]
    fn bad_alpha_is_rejected() {
        let c = DespConfig {
            alpha: 1.0,
            ..Default::default()
        };
        assert!(Desp::new(&c, &RobustConfig::default()).is_err());
    }
}
