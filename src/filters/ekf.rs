//! Extended Kalman filter with the stylus position as measurement (the thesis's future work).
//!
//! The state model is the UKF's (constant velocity, 6 states, Q and P0 as the LKF); the
//! measurement z = h(θ) + v is the Omni's forward kinematics, linearised about the prior with its
//! analytic Jacobian J = ∂h/∂θ ([`super::omni::jacobian`]), H = [J 0]:
//!
//! ```text
//! x⁻ = F x,  P⁻ = F P Fᵀ + Q
//! S = H P⁻ Hᵀ + R,  K = P⁻ Hᵀ S⁻¹,  x = x⁻ + K (z − h(x⁻)),
//! P = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ      (Joseph form, as filterpy's ExtendedKalmanFilter)
//! ```

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::lkf::CvNoise;
use super::omni;
use super::robust::{self, RobustConfig, Step, Timeline};
use super::ukf::{cv6_extrapolate, cv6_predict, joseph_update, stylus_of};
use super::{Angles, FilterError, Predictor, Sample};

/// Configuration of the EKF.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EkfConfig {
    /// State and measurement noise; `sigma_r` in metres (default: the UKF's).
    pub noise: CvNoise,
}

impl Default for EkfConfig {
    fn default() -> Self {
        EkfConfig {
            noise: super::ukf::UkfConfig::default().noise,
        }
    }
}

/// The extended Kalman filter (see the module docs).
#[derive(Debug, Clone)]
pub struct Ekf {
    config: EkfConfig,
    robust: RobustConfig,
    x: Vector6<f64>,
    p: Matrix6<f64>,
    timeline: Timeline,
}

impl Ekf {
    /// A filter with the given configuration.
    pub fn new(config: &EkfConfig, robust: &RobustConfig) -> Self {
        Ekf {
            config: *config,
            robust: *robust,
            x: Vector6::zeros(),
            p: Matrix6::identity() * config.noise.p0,
            timeline: Timeline::default(),
        }
    }

    /// The state estimate [θ, ω].
    pub fn state(&self) -> &Vector6<f64> {
        &self.x
    }

    /// The state covariance.
    pub fn covariance(&self) -> &Matrix6<f64> {
        &self.p
    }

    fn init(&mut self, q: &Angles) {
        self.timeline.inits += 1;
        self.x = Vector6::new(q[0], q[1], q[2], 0.0, 0.0, 0.0);
        self.p = Matrix6::identity() * self.config.noise.p0;
    }

    fn update(&mut self, z: &Vector3<f64>, t: f64) -> Result<(), FilterError> {
        let th = [self.x[0], self.x[1], self.x[2]];
        let j = omni::jacobian(&th);
        let r = Matrix3::identity() * (self.config.noise.sigma_r * self.config.noise.sigma_r);
        let y = z - Vector3::from(omni::forward_kinematics(&th));
        joseph_update(&mut self.x, &mut self.p, &j, &r, &y, "ekf", t)
    }
}

impl Predictor for Ekf {
    fn name(&self) -> &str {
        "ekf"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        robust::require_finite(s, "ekf")?;
        let timeline0 = self.timeline;
        match self.timeline.step(s.t, &self.robust) {
            Step::Init => self.init(&s.q),
            Step::Advance(dt) => {
                let (x0, p0) = (self.x, self.p);
                cv6_predict(&mut self.x, &mut self.p, dt, &self.config.noise);
                let innov = [s.q[0] - self.x[0], s.q[1] - self.x[1], s.q[2] - self.x[2]];
                if robust::is_jump(&innov, &self.robust) {
                    self.init(&s.q);
                } else if let Err(e) = self.update(&stylus_of(s), s.t) {
                    // The sample is not taken: the filter stays as it was before it.
                    self.x = x0;
                    self.p = p0;
                    self.timeline = timeline0;
                    return Err(e);
                }
            }
        }
        Ok(())
    }

    #[inline]
    fn predict(&self, horizon: f64) -> Angles {
        if !self.timeline.started() {
            return [0.0; 3];
        }
        cv6_extrapolate(&self.x, horizon, &self.robust)
    }

    fn reset(&mut self) {
        self.timeline.reset();
        self.x = Vector6::zeros();
        self.p = Matrix6::identity() * self.config.noise.p0;
    }

    fn initialisations(&self) -> u64 {
        self.timeline.inits
    }
}
