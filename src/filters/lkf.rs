//! Linear Kalman filter with a constant-velocity model (thesis 3.3.1).
//!
//! State x = [θ1 θ2 θ3 ω1 ω2 ω3]ᵀ, measurement z = [θ1 θ2 θ3]ᵀ:
//!
//! ```text
//! x_t = F x_{t-1} + w,   F = [I  Δt·I; 0  I],   w ~ N(0, Q),  Q = diag(σθ²,σθ²,σθ², σω²,σω²,σω²)
//! z_t = H x_t + v,       H = [I 0],             v ~ N(0, R),  R = σr²·I
//! predict:  x⁻ = F x,  P⁻ = F P Fᵀ + Q
//! update:   S = H P⁻ Hᵀ + R,  K = P⁻ Hᵀ S⁻¹,  x = x⁻ + K (z − H x⁻),
//!           P = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ          (Joseph form)
//! x0 = [z0, 0], P0 = p0·I (thesis: P0 = I, "the initial position is known")
//! ```
//!
//! Because F, Q, R, H and P0 are all block-diagonal over the joints, P stays block-diagonal for
//! ever and the 6-state filter is *exactly* three independent 2-state filters [θi ωi]. This
//! implementation runs those three (a 2×2 symmetric covariance each: three numbers), which gives
//! the same numbers as the 6×6 form (checked against filterpy's `KalmanFilter` to 1e-9) at a
//! fraction of the cost. Predicting n frames ahead repeats the transition without updates; for the
//! mean that is θ + n·Δt·ω, computed in closed form.
//!
//! **Defaults.** The thesis's own σ values were lost from its text. Ours were chosen by a grid
//! search (σθ ∈ {0.0005, 0.002, 0.01} rad, σω ∈ {0.05 … 4} rad/s, σr ∈ {0.001 … 0.03} rad, 72
//! combinations) of the smoothed LKF's SSE at 200 and 400 ms on the reach-to-grasp trace
//! retargeted to the Omni, the haptic-like recording (`scripts/tune_lkf.sh`). The error is flat
//! (within 1 %) over σω ∈ [0.5, 4] and σr ≤ 0.01: the filter should trust the encoder-grade
//! angle measurements and let the velocity change quickly. We took σθ = 0.002 rad, σω = 1 rad/s
//! and σr = 0.005 rad from that plateau. P0 = I as in the thesis.

use serde::{Deserialize, Serialize};

use crate::text::Invalid;

use super::robust::{self, RobustConfig, Step, Timeline};
use super::{Angles, FilterError, Predictor, Sample};

/// Noise model of the constant-velocity filters (LKF, and the state model of UKF and EKF).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CvNoise {
    /// Process-noise standard deviation of each angle per step, rad (default: 0.002).
    pub sigma_theta: f64,
    /// Process-noise standard deviation of each angular velocity per step, rad/s (default: 1).
    pub sigma_omega: f64,
    /// Measurement-noise standard deviation, in the measurement's unit: rad for the LKF's angles
    /// (default: 0.005, about 0.3°).
    pub sigma_r: f64,
    /// Initial covariance P0 = p0·I (default: 1, the thesis's identity).
    pub p0: f64,
}

impl Default for CvNoise {
    fn default() -> Self {
        CvNoise {
            sigma_theta: 0.002,
            sigma_omega: 1.0,
            sigma_r: 0.005,
            p0: 1.0,
        }
    }
}

impl CvNoise {
    pub(crate) fn validate(&self, what: &str) -> Result<(), Invalid> {
        for (name, v) in [
            ("sigma_theta", self.sigma_theta),
            ("sigma_omega", self.sigma_omega),
            ("sigma_r", self.sigma_r),
            ("p0", self.p0),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(Invalid::new(
                    format!("{what}.{name}"),
                    format!("must be finite and >= 0 (got {v})"),
                ));
            }
        }
        if self.sigma_r == 0.0 && self.p0 == 0.0 {
            return Err(Invalid::new(
                format!("{what}.sigma_r and {what}.p0"),
                "cannot both be 0",
            ));
        }
        Ok(())
    }
}

/// One joint's 2-state constant-velocity filter: mean (θ, ω), covariance [[p00 p01] [p01 p11]].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Cv2 {
    /// Angle estimate, rad.
    pub theta: f64,
    /// Angular velocity estimate, rad/s.
    pub omega: f64,
    /// Covariance entries.
    pub p00: f64,
    /// Covariance entries.
    pub p01: f64,
    /// Covariance entries.
    pub p11: f64,
}

impl Cv2 {
    /// Initialise at an angle with zero velocity and P0 = p0·I.
    #[inline]
    pub fn init(z: f64, p0: f64) -> Self {
        Cv2 {
            theta: z,
            omega: 0.0,
            p00: p0,
            p01: 0.0,
            p11: p0,
        }
    }

    /// Time update by `dt`: x⁻ = F x, P⁻ = F P Fᵀ + Q.
    #[inline]
    pub fn predict(&mut self, dt: f64, q_theta: f64, q_omega: f64) {
        self.theta += dt * self.omega;
        self.p00 += dt * (2.0 * self.p01 + dt * self.p11) + q_theta;
        self.p01 += dt * self.p11;
        self.p11 += q_omega;
    }

    /// Measurement update with an angle `z` of variance `r`, Joseph form.
    #[inline]
    pub fn update(&mut self, z: f64, r: f64) {
        let y = z - self.theta;
        let s = self.p00 + r;
        let k0 = self.p00 / s;
        let k1 = self.p01 / s;
        self.theta += k0 * y;
        self.omega += k1 * y;
        let (p00, p01, p11) = (self.p00, self.p01, self.p11);
        let a = 1.0 - k0;
        self.p00 = a * a * p00 + r * k0 * k0;
        self.p01 = a * (p01 - k1 * p00) + r * k0 * k1;
        self.p11 = p11 - 2.0 * k1 * p01 + k1 * k1 * p00 + r * k1 * k1;
    }
}

/// The thesis's linear Kalman filter (see the module docs).
#[derive(Debug, Clone)]
pub struct Lkf {
    noise: CvNoise,
    robust: RobustConfig,
    joints: [Cv2; 3],
    timeline: Timeline,
}

impl Lkf {
    /// A filter with the given noise model and robustness rules.
    pub fn new(noise: &CvNoise, robust: &RobustConfig) -> Self {
        Lkf {
            noise: *noise,
            robust: *robust,
            joints: [Cv2::default(); 3],
            timeline: Timeline::default(),
        }
    }

    /// The per-joint states (mean and covariance).
    pub fn joints(&self) -> &[Cv2; 3] {
        &self.joints
    }

    fn init(&mut self, q: &Angles) {
        self.timeline.inits += 1;
        for (j, z) in self.joints.iter_mut().zip(q) {
            *j = Cv2::init(*z, self.noise.p0);
        }
    }
}

impl Predictor for Lkf {
    fn name(&self) -> &str {
        "lkf"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        robust::require_finite(s, "lkf")?;
        match self.timeline.step(s.t, &self.robust) {
            Step::Init => self.init(&s.q),
            Step::Advance(dt) => {
                let (qt, qw) = (
                    self.noise.sigma_theta * self.noise.sigma_theta,
                    self.noise.sigma_omega * self.noise.sigma_omega,
                );
                let mut prior = self.joints;
                let mut innov = [0.0; 3];
                for i in 0..3 {
                    prior[i].predict(dt, qt, qw);
                    innov[i] = s.q[i] - prior[i].theta;
                }
                if robust::is_jump(&innov, &self.robust) {
                    self.init(&s.q);
                } else {
                    let r = self.noise.sigma_r * self.noise.sigma_r;
                    for (j, z) in prior.iter_mut().zip(&s.q) {
                        j.update(*z, r);
                    }
                    self.joints = prior;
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
        let j = &self.joints;
        let r = &self.robust;
        [
            j[0].theta + horizon * r.clamp_speed(j[0].omega),
            j[1].theta + horizon * r.clamp_speed(j[1].omega),
            j[2].theta + horizon * r.clamp_speed(j[2].omega),
        ]
    }

    fn reset(&mut self) {
        self.timeline.reset();
        self.joints = [Cv2::default(); 3];
    }

    fn initialisations(&self) -> u64 {
        self.timeline.inits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tracks_constant_velocity_exactly_in_the_limit() {
        let mut f = Lkf::new(&CvNoise::default(), &RobustConfig::off());
        let w = [0.5, -0.3, 0.1];
        for k in 0..400 {
            let t = k as f64 / 24.0;
            f.observe(&Sample::new(t, [w[0] * t, 1.0 + w[1] * t, w[2] * t]))
                .unwrap();
        }
        let t = 399.0 / 24.0 + 0.5;
        let p = f.predict(0.5);
        let truth = [w[0] * t, 1.0 + w[1] * t, w[2] * t];
        for i in 0..3 {
            assert!(
                (p[i] - truth[i]).abs() < 1e-9,
                "{i}: {} vs {}",
                p[i],
                truth[i]
            );
        }
    }

    #[test]
    fn jump_reinitialises_with_zero_velocity() {
        let mut f = Lkf::new(&CvNoise::default(), &RobustConfig::default());
        for k in 0..50 {
            let t = k as f64 / 24.0;
            f.observe(&Sample::new(t, [t, 0.0, 0.0])).unwrap();
        }
        f.observe(&Sample::new(50.0 / 24.0, [3.0, 0.0, 0.0]))
            .unwrap();
        assert_eq!(f.predict(1.0), [3.0, 0.0, 0.0]);
    }

    #[test]
    fn non_finite_sample_is_an_error_and_changes_nothing() {
        let mut f = Lkf::new(&CvNoise::default(), &RobustConfig::default());
        f.observe(&Sample::new(0.0, [0.1, 0.2, 0.3])).unwrap();
        let before = f.predict(0.1);
        let e = f.observe(&Sample::new(0.04, [f64::NAN, 0.2, 0.3]));
        assert!(matches!(e, Err(FilterError::NonFinite { .. })));
        assert_eq!(f.predict(0.1), before);
    }
}
