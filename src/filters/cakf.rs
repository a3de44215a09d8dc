//! Constant-acceleration Kalman filter (continuous Wiener-process acceleration model).
//!
//! Each joint is an independent 3-state filter x = [θ ω a]ᵀ (joints decouple as in the LKF):
//!
//! ```text
//! F = [1 Δt Δt²/2; 0 1 Δt; 0 0 1]
//! Q = q·[Δt⁵/20 Δt⁴/8 Δt³/6; Δt⁴/8 Δt³/3 Δt²/2; Δt³/6 Δt²/2 Δt]     (white jerk of density q)
//! H = [1 0 0],  R = σr²,  x0 = [z0 0 0],  P0 = p0·I
//! ```
//!
//! (Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation*,
//! 2001, §6.2.3.) The prediction is θ + ω·h + a·h²/2, its displacement bounded by the speed bound
//! times h.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use super::robust::{self, RobustConfig, Step, Timeline};
use super::{Angles, FilterError, Predictor, Sample};

/// Configuration of the constant-acceleration filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaKfConfig {
    /// Power spectral density of the white jerk, rad²/s⁵ (default: 50).
    pub q_jerk: f64,
    /// Measurement-noise standard deviation, rad (default: 0.005, the LKF's).
    pub sigma_r: f64,
    /// Initial covariance P0 = p0·I (default: 1).
    pub p0: f64,
}

impl Default for CaKfConfig {
    fn default() -> Self {
        CaKfConfig {
            q_jerk: 50.0,
            sigma_r: 0.005,
            p0: 1.0,
        }
    }
}

/// The constant-acceleration transition and white-jerk process noise of density `q_jerk` for a
/// step `dt` (the formulas in the module docs); the IMM's CA mode uses them too.
pub(crate) fn ca_model(dt: f64, q_jerk: f64) -> (Matrix3<f64>, Matrix3<f64>) {
    let f = Matrix3::new(1.0, dt, 0.5 * dt * dt, 0.0, 1.0, dt, 0.0, 0.0, 1.0);
    let (d2, d3) = (dt * dt, dt * dt * dt);
    let (d4, d5) = (d3 * dt, d3 * d2);
    let q = Matrix3::new(
        d5 / 20.0,
        d4 / 8.0,
        d3 / 6.0,
        d4 / 8.0,
        d3 / 3.0,
        d2 / 2.0,
        d3 / 6.0,
        d2 / 2.0,
        dt,
    ) * q_jerk;
    (f, q)
}

/// The Kalman update of a [θ ω a] state by an angle measurement (H = [1 0 0]) with innovation
/// `y` and variance `r`, Joseph form; returns the innovation variance S.
pub(crate) fn angle_update(x: &mut Vector3<f64>, p: &mut Matrix3<f64>, y: f64, r: f64) -> f64 {
    let s = p[(0, 0)] + r;
    let k = p.column(0) / s;
    *x += k * y;
    let mut ikh = Matrix3::identity();
    ikh.set_column(0, &(Vector3::new(1.0, 0.0, 0.0) - k));
    *p = ikh * *p * ikh.transpose() + k * k.transpose() * r;
    s
}

#[derive(Debug, Clone, Copy)]
struct Joint {
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

/// The constant-acceleration Kalman filter (see the module docs).
#[derive(Debug, Clone)]
pub struct CaKf {
    config: CaKfConfig,
    robust: RobustConfig,
    joints: [Joint; 3],
    timeline: Timeline,
}

impl CaKf {
    /// A filter with the given configuration.
    pub fn new(config: &CaKfConfig, robust: &RobustConfig) -> Self {
        let j = Joint {
            x: Vector3::zeros(),
            p: Matrix3::identity() * config.p0,
        };
        CaKf {
            config: *config,
            robust: *robust,
            joints: [j; 3],
            timeline: Timeline::default(),
        }
    }

    /// Each joint's 3×3 covariance of [θ ω a].
    pub fn covariances(&self) -> [Matrix3<f64>; 3] {
        [self.joints[0].p, self.joints[1].p, self.joints[2].p]
    }

    fn init(&mut self, q: &Angles) {
        self.timeline.inits += 1;
        for (j, z) in self.joints.iter_mut().zip(q) {
            j.x = Vector3::new(*z, 0.0, 0.0);
            j.p = Matrix3::identity() * self.config.p0;
        }
    }
}

impl Predictor for CaKf {
    fn name(&self) -> &str {
        "cakf"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        robust::require_finite(s, "cakf")?;
        match self.timeline.step(s.t, &self.robust) {
            Step::Init => self.init(&s.q),
            Step::Advance(dt) => {
                let (f, q) = ca_model(dt, self.config.q_jerk);
                let mut prior = self.joints;
                let mut innov = [0.0; 3];
                for (i, j) in prior.iter_mut().enumerate() {
                    j.x = f * j.x;
                    j.p = f * j.p * f.transpose() + q;
                    innov[i] = s.q[i] - j.x[0];
                }
                if robust::is_jump(&innov, &self.robust) {
                    self.init(&s.q);
                    return Ok(());
                }
                let r = self.config.sigma_r * self.config.sigma_r;
                for (i, j) in prior.iter_mut().enumerate() {
                    angle_update(&mut j.x, &mut j.p, innov[i], r);
                }
                self.joints = prior;
            }
        }
        Ok(())
    }

    fn predict(&self, horizon: f64) -> Angles {
        if !self.timeline.started() {
            return [0.0; 3];
        }
        let bound = self.robust.max_speed() * horizon.abs();
        let mut out = [0.0; 3];
        for (o, j) in out.iter_mut().zip(&self.joints) {
            let d = j.x[1] * horizon + 0.5 * j.x[2] * horizon * horizon;
            *o = j.x[0] + d.clamp(-bound, bound);
        }
        out
    }

    fn reset(&mut self) {
        self.timeline.reset();
        *self = CaKf::new(&self.config, &self.robust);
    }

    fn initialisations(&self) -> u64 {
        self.timeline.inits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_constant_acceleration() {
        let mut f = CaKf::new(&CaKfConfig::default(), &RobustConfig::off());
        let acc = |t: f64| 0.2 + 0.1 * t + 0.3 * t * t;
        for k in 0..200 {
            let t = k as f64 / 24.0;
            f.observe(&Sample::new(t, [acc(t); 3])).unwrap();
        }
        let t = 199.0 / 24.0;
        let p = f.predict(0.5);
        assert!(
            (p[0] - acc(t + 0.5)).abs() < 1e-3,
            "{} vs {}",
            p[0],
            acc(t + 0.5)
        );
    }
}
