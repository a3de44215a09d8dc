//! Unscented Kalman filter with the stylus position as measurement (thesis 3.3.2).
//!
//! The state and its transition are the LKF's (constant velocity, x = [θ1 θ2 θ3 ω1 ω2 ω3]ᵀ,
//! Q = diag(σθ², σθ², σθ², σω², σω², σω²), P0 = p0·I, x0 = [z0, 0]); the measurement is the stylus
//! position p = h(θ) from the Omni's forward kinematics ([`super::omni`]), with R = σr²·I (m²).
//!
//! Sigma points are van der Merwe's scaled set (Wan & van der Merwe 2000) for n = 6 with
//! additive noise:
//!
//! ```text
//! λ = α²(n + κ) − n,   χ0 = x,   χi = x + [√((n+λ)P)]i,   χ(n+i) = x − [√((n+λ)P)]i
//! Wm0 = λ/(n+λ),  Wc0 = Wm0 + 1 − α² + β,  Wmi = Wci = 1/(2(n+λ))     (α = 1e-3, β = 2, κ = 0)
//! ```
//!
//! where [√M]i is the i-th column of the lower Cholesky factor (the i-th row of filterpy's upper
//! factor: the same points).
//!
//! **Predict.** The transition is linear, and the unscented transform of a linear map is exact:
//! propagating 13 sigma points through F and recombining them gives F x and F P Fᵀ exactly. So the
//! predict step is x⁻ = F x, P⁻ = F P Fᵀ + Q, without sigma points, and predicting n frames ahead
//! is θ + n·Δt·ω.
//!
//! **Update.** Sigma points are drawn from (x⁻, P⁻), passed through h, and
//!
//! ```text
//! ẑ = Σ Wmi h(χi),  S = Σ Wci (h(χi) − ẑ)(h(χi) − ẑ)ᵀ + R,  Pxz = Σ Wci (χi − x⁻)(h(χi) − ẑ)ᵀ
//! K = Pxz S⁻¹,  x = x⁻ + K (z − ẑ),  P = P⁻ − K S Kᵀ
//! ```
//!
//! Only the angle rows of a sigma point's offset enter h, and the lower Cholesky factor's last
//! three columns have zero angle rows, so those six points share h(x⁻); the other six come in
//! ± pairs whose sines and cosines follow from one set by the angle-sum formulas. The update costs
//! nine `sin_cos` rather than thirty-nine.

use nalgebra::{Matrix3, Matrix6, SMatrix, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use super::lkf::CvNoise;
use super::omni;
use super::robust::{self, RobustConfig, Step, Timeline};
use super::{Angles, FilterError, Predictor, Sample};

/// Configuration of the UKF.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UkfConfig {
    /// State and measurement noise. `sigma_r` is in metres here (default: the LKF's angle noise
    /// times l1, 0.005 · 0.13335 m ≈ 0.67 mm; see [`UkfConfig::default`]).
    pub noise: CvNoise,
    /// Spread of the sigma points (default: 1e-3, thesis).
    pub alpha: f64,
    /// Prior-distribution parameter, 2 for a Gaussian (default: 2, thesis).
    pub beta: f64,
    /// Secondary scaling (default: 0, thesis).
    pub kappa: f64,
}

impl Default for UkfConfig {
    /// The LKF's noise, with the angle measurement noise carried to the stylus tip: σr (m) =
    /// σr (rad) · l1, the displacement of the tip for that joint-angle noise.
    fn default() -> Self {
        let mut noise = CvNoise::default();
        noise.sigma_r *= omni::L1;
        UkfConfig {
            noise,
            alpha: 1e-3,
            beta: 2.0,
            kappa: 0.0,
        }
    }
}

/// The merwe scaled sigma-point weights for n = 6.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MerweWeights {
    /// n + λ, the factor under the square root.
    pub scale: f64,
    /// Mean weight of the centre point.
    pub wm0: f64,
    /// Covariance weight of the centre point.
    pub wc0: f64,
    /// Weight of every other point (mean and covariance).
    pub wi: f64,
}

impl MerweWeights {
    /// Weights for the state dimension `n`.
    pub fn new(n: usize, alpha: f64, beta: f64, kappa: f64) -> Self {
        let n = n as f64;
        let lambda = alpha * alpha * (n + kappa) - n;
        let scale = n + lambda;
        let wm0 = lambda / scale;
        MerweWeights {
            scale,
            wm0,
            wc0: wm0 + 1.0 - alpha * alpha + beta,
            wi: 0.5 / scale,
        }
    }
}

/// The constant-velocity time update of a 6-state mean and covariance:
/// x⁻ = F x, P⁻ = F P Fᵀ + Q, F = [I ΔtI; 0 I], written with 3×3 blocks.
#[inline]
pub(crate) fn cv6_predict(x: &mut Vector6<f64>, p: &mut Matrix6<f64>, dt: f64, noise: &CvNoise) {
    for i in 0..3 {
        x[i] += dt * x[i + 3];
    }
    let a: Matrix3<f64> = p.fixed_view::<3, 3>(0, 0).into_owned();
    let b: Matrix3<f64> = p.fixed_view::<3, 3>(0, 3).into_owned();
    let c: Matrix3<f64> = p.fixed_view::<3, 3>(3, 3).into_owned();
    let b_new = b + c * dt;
    let a_new = a + (b + b.transpose()) * dt + c * (dt * dt);
    p.fixed_view_mut::<3, 3>(0, 0).copy_from(&a_new);
    p.fixed_view_mut::<3, 3>(0, 3).copy_from(&b_new);
    p.fixed_view_mut::<3, 3>(3, 0).copy_from(&b_new.transpose());
    let (qt, qw) = (
        noise.sigma_theta * noise.sigma_theta,
        noise.sigma_omega * noise.sigma_omega,
    );
    for i in 0..3 {
        p[(i, i)] += qt;
        p[(i + 3, i + 3)] += qw;
    }
}

/// Mean of a 6-state CV filter extrapolated by `horizon`, with the speed bound.
#[inline]
pub(crate) fn cv6_extrapolate(x: &Vector6<f64>, horizon: f64, robust: &RobustConfig) -> Angles {
    [
        x[0] + horizon * robust.clamp_speed(x[3]),
        x[1] + horizon * robust.clamp_speed(x[4]),
        x[2] + horizon * robust.clamp_speed(x[5]),
    ]
}

/// The thesis's unscented Kalman filter (see the module docs).
#[derive(Debug, Clone)]
pub struct Ukf {
    config: UkfConfig,
    robust: RobustConfig,
    weights: MerweWeights,
    x: Vector6<f64>,
    p: Matrix6<f64>,
    timeline: Timeline,
}

impl Ukf {
    /// A filter with the given configuration; fails if the sigma-point scale n + λ is not
    /// positive.
    pub fn new(config: &UkfConfig, robust: &RobustConfig) -> Result<Self, FilterError> {
        let weights = MerweWeights::new(6, config.alpha, config.beta, config.kappa);
        if !(weights.scale > 0.0 && weights.scale.is_finite()) {
            return Err(FilterError::InvalidConfig(format!(
                "ukf: n + λ = {} must be > 0 (alpha = {}, kappa = {})",
                weights.scale, config.alpha, config.kappa
            )));
        }
        Ok(Ukf {
            config: *config,
            robust: *robust,
            weights,
            x: Vector6::zeros(),
            p: Matrix6::identity() * config.noise.p0,
            timeline: Timeline::default(),
        })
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

    /// The unscented measurement update with the stylus position `z`.
    fn update(&mut self, z: &Vector3<f64>, t: f64) -> Result<(), FilterError> {
        let w = self.weights;
        let chol = (self.p * w.scale)
            .cholesky()
            .ok_or(FilterError::NotPositiveDefinite {
                filter: "ukf",
                matrix: "P (sigma points)",
                t,
            })?;
        let l = chol.l();
        // Sines and cosines of the centre's angles; offsets come from the first three columns.
        let base: [(f64, f64); 3] = [
            self.x[0].sin_cos(),
            self.x[1].sin_cos(),
            self.x[2].sin_cos(),
        ];
        let z0 = Vector3::from(omni::fk_trig(
            base[0].0, base[0].1, base[1].0, base[1].1, base[2].0, base[2].1,
        ));
        // h(χ) for χ = x ± column i (i < 3); columns 3..6 leave the angles unchanged.
        let mut zp = [Vector3::zeros(); 3];
        let mut zm = [Vector3::zeros(); 3];
        for i in 0..3 {
            let mut sp = [(0.0, 0.0); 3];
            let mut sm = [(0.0, 0.0); 3];
            for r in 0..3 {
                let d = l[(r, i)];
                let (s, c) = base[r];
                if d == 0.0 {
                    sp[r] = (s, c);
                    sm[r] = (s, c);
                } else {
                    let (sd, cd) = d.sin_cos();
                    sp[r] = (s * cd + c * sd, c * cd - s * sd);
                    sm[r] = (s * cd - c * sd, c * cd + s * sd);
                }
            }
            zp[i] = Vector3::from(omni::fk_trig(
                sp[0].0, sp[0].1, sp[1].0, sp[1].1, sp[2].0, sp[2].1,
            ));
            zm[i] = Vector3::from(omni::fk_trig(
                sm[0].0, sm[0].1, sm[1].0, sm[1].1, sm[2].0, sm[2].1,
            ));
        }
        // Mean: 6 points equal to z0 (columns 3..6, ±), plus the pairs.
        let mut zsum = z0 * 6.0;
        for i in 0..3 {
            zsum += zp[i] + zm[i];
        }
        let zhat = z0 * w.wm0 + zsum * w.wi;
        let d0 = z0 - zhat;
        // The six points equal to z0 contribute 6·wi·d0 d0ᵀ to S, and (±col)(d0)ᵀ, which cancel,
        // to Pxz.
        let mut s = d0 * d0.transpose() * (w.wc0 + 6.0 * w.wi);
        let mut pxz = SMatrix::<f64, 6, 3>::zeros();
        for i in 0..3 {
            let dp = zp[i] - zhat;
            let dm = zm[i] - zhat;
            s += (dp * dp.transpose() + dm * dm.transpose()) * w.wi;
            let col = l.column(i);
            pxz += col * (dp - dm).transpose() * w.wi;
        }
        let r = self.config.noise.sigma_r * self.config.noise.sigma_r;
        for i in 0..3 {
            s[(i, i)] += r;
        }
        let s_inv = s
            .cholesky()
            .ok_or(FilterError::NotPositiveDefinite {
                filter: "ukf",
                matrix: "innovation covariance S",
                t,
            })?
            .inverse();
        let k = pxz * s_inv;
        self.x += k * (z - zhat);
        self.p -= k * s * k.transpose();
        self.p = (self.p + self.p.transpose()) * 0.5;
        Ok(())
    }
}

/// The measurement of a sample: its stylus position, or the forward kinematics of its angles.
#[inline]
pub(crate) fn stylus_of(s: &Sample) -> Vector3<f64> {
    Vector3::from(s.stylus.unwrap_or_else(|| omni::forward_kinematics(&s.q)))
}

impl Predictor for Ukf {
    fn name(&self) -> &str {
        "ukf"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        if !robust::finite(s) {
            return Err(FilterError::NonFinite {
                filter: "ukf",
                t: s.t,
            });
        }
        match self.timeline.step(s.t, &self.robust) {
            Step::Init => self.init(&s.q),
            Step::Advance(dt) => {
                let (x0, p0) = (self.x, self.p);
                cv6_predict(&mut self.x, &mut self.p, dt, &self.config.noise);
                let innov = [s.q[0] - self.x[0], s.q[1] - self.x[1], s.q[2] - self.x[2]];
                if robust::is_jump(&innov, &self.robust) {
                    self.init(&s.q);
                } else if let Err(e) = self.update(&stylus_of(s), s.t) {
                    // Leave the filter as it was before this sample.
                    self.x = x0;
                    self.p = p0;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_weights() {
        let w = MerweWeights::new(6, 1e-3, 2.0, 0.0);
        assert!((w.scale - 6e-6).abs() < 1e-12);
        let sum = w.wm0 + 12.0 * w.wi;
        assert!((sum - 1.0).abs() < 1e-6);
    }

    #[test]
    fn linear_predict_equals_sigma_point_transform() {
        // Build a random-ish SPD covariance and compare F P Fᵀ with the unscented transform
        // of the sigma points through F.
        let a = Matrix6::from_fn(|r, c| {
            ((r * 7 + c * 3) % 5) as f64 * 0.1 + if r == c { 1.0 } else { 0.0 }
        });
        let p = a * a.transpose();
        let x = Vector6::new(0.1, -0.2, 0.3, 1.0, -0.5, 0.25);
        let dt = 1.0 / 24.0;
        let noise = CvNoise {
            sigma_theta: 0.0,
            sigma_omega: 0.0,
            sigma_r: 0.01,
            p0: 1.0,
        };
        let (mut xe, mut pe) = (x, p);
        cv6_predict(&mut xe, &mut pe, dt, &noise);
        let w = MerweWeights::new(6, 0.5, 2.0, 0.0);
        let l = (p * w.scale).cholesky().unwrap().l();
        let mut f = Matrix6::identity();
        for i in 0..3 {
            f[(i, i + 3)] = dt;
        }
        let mut pts = vec![f * x];
        for i in 0..6 {
            pts.push(f * (x + l.column(i)));
            pts.push(f * (x - l.column(i)));
        }
        let mean = pts[0] * w.wm0 + pts[1..].iter().fold(Vector6::zeros(), |a, p| a + p) * w.wi;
        let mut cov = (pts[0] - mean) * (pts[0] - mean).transpose() * w.wc0;
        for p in &pts[1..] {
            cov += (p - mean) * (p - mean).transpose() * w.wi;
        }
        assert!((mean - xe).norm() < 1e-12);
        assert!((cov - pe).norm() < 1e-9 * pe.norm());
    }

    #[test]
    fn tracks_a_stylus_path() {
        // A path away from the Omni's singular poses (where l1·cos θ2 + l2·sin θ3 → 0 and θ1 is
        // unobservable from the stylus position).
        let mut f = Ukf::new(&UkfConfig::default(), &RobustConfig::off()).unwrap();
        for k in 0..240 {
            let t = k as f64 / 24.0;
            let q = [
                0.3 * t.sin(),
                0.2 + 0.1 * (0.5 * t).sin(),
                0.3 + 0.1 * (0.7 * t).cos(),
            ];
            f.observe(&Sample::new(t, q)).unwrap();
        }
        let t: f64 = 239.0 / 24.0;
        let q = [
            0.3 * t.sin(),
            0.2 + 0.1 * (0.5 * t).sin(),
            0.3 + 0.1 * (0.7 * t).cos(),
        ];
        let e = f.predict(0.0);
        for i in 0..3 {
            assert!((e[i] - q[i]).abs() < 5e-3, "{i}: {} vs {}", e[i], q[i]);
        }
    }
}
