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
//! The sums are evaluated about the centre point (see `update`): the same numbers in exact
//! arithmetic, without cancelling the centre weight Wm0 = λ/(n+λ) ≈ −10⁶ against the others,
//! which in the textbook order costs six digits of the covariance.
//!
//! Only the angle rows of a sigma point's offset enter h, and the lower Cholesky factor's last
//! three columns have zero angle rows, so those six points share h(x⁻); the other six come in
//! ± pairs whose sines and cosines follow from one set by the angle-sum formulas. The update costs
//! three `sin_cos` and twelve `sin` rather than thirty-nine `sin_cos`.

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
            return Err(crate::text::Invalid::new(
                "ukf.alpha and ukf.kappa",
                format!(
                    "must give a positive sigma-point scale n + λ (got {} from alpha = {}, kappa = {})",
                    weights.scale, config.alpha, config.kappa
                ),
            )
            .into());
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
        // Only the angle rows of the sigma offsets enter h, and the leading 3×3 block of the
        // lower Cholesky factor of (n+λ)P is the factor of the leading block of (n+λ)P: the
        // angle block is all that is factored.
        let p_theta: Matrix3<f64> = self.p.fixed_view::<3, 3>(0, 0) * w.scale;
        let chol = p_theta.cholesky().ok_or(FilterError::NotPositiveDefinite {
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
        // δ = h(χ) − h(χ0) for χ = x ± column i (i < 3); columns 3..6 leave the angles
        // unchanged (δ = 0, and those six points drop out of every sum below). The differences
        // come from the angle-sum formulas, not from subtracting two forward kinematics, so they
        // keep full relative precision however small the sigma-point spread (α = 1e-3 puts the
        // points ~10⁻³ standard deviations out).
        //
        // The weighted sums are taken about the centre point, which avoids cancelling the
        // centre weight Wm0 ≈ −10⁶ against the others. With Σ Wm = 1, δ0 = 0 and
        // μ = Σ Wi δi = ẑ − h(χ0), the unscented transform is exactly
        //   ẑ = h(χ0) + μ
        //   S = Σ Wi δi δiᵀ + (β − α²) μ μᵀ + R
        //   Pxz = Σ Wi (χi − x) δiᵀ
        let mut dp = [Vector3::zeros(); 3];
        let mut dm = [Vector3::zeros(); 3];
        let mut mu = Vector3::zeros();
        for i in 0..3 {
            let col = [l[(0, i)], l[(1, i)], l[(2, i)]];
            dp[i] = fk_delta(&base, &col, 1.0);
            dm[i] = fk_delta(&base, &col, -1.0);
            mu += dp[i] + dm[i];
        }
        mu *= w.wi;
        let zhat = z0 + mu;
        // The same update in a form that keeps P positive semi-definite in floating point. The
        // unscented statistics are those of a linear measurement H = [Hθ 0] with noise R_eff
        // (statistical linear regression): Pxz = P Hᵀ and S = H P Hᵀ + R_eff, where, with Lθ the
        // leading 3×3 block of the Cholesky factor and D = [δ⁺ᵢ − δ⁻ᵢ] (i < 3),
        //   Hθ    = ½ D Lθ⁻¹                       (central differences along the sigma axes)
        //   R_eff = ½ Σ Wi (δ⁺ᵢ + δ⁻ᵢ)(δ⁺ᵢ + δ⁻ᵢ)ᵀ + (β − α²) μ μᵀ + R
        // Both are exact rearrangements of the sums above (no subtraction is left), so the
        // Joseph-form update below gives the textbook UKF's x and P, but never an indefinite P.
        let mut d = Matrix3::zeros();
        let mut r_eff =
            mu * mu.transpose() * (self.config.beta - self.config.alpha * self.config.alpha);
        for i in 0..3 {
            d.set_column(i, &(dp[i] - dm[i]));
            let sum = dp[i] + dm[i];
            r_eff += sum * sum.transpose() * (0.5 * w.wi);
        }
        let r = self.config.noise.sigma_r * self.config.noise.sigma_r;
        for i in 0..3 {
            r_eff[(i, i)] += r;
        }
        let l_theta = l;
        // Hθᵀ = Lθ⁻ᵀ (½ Dᵀ): an upper-triangular solve.
        let h_theta_t = l_theta
            .transpose()
            .solve_upper_triangular(&(d.transpose() * 0.5))
            .ok_or(FilterError::NotPositiveDefinite {
                filter: "ukf",
                matrix: "P (sigma points)",
                t,
            })?;
        joseph_update(
            &mut self.x,
            &mut self.p,
            &h_theta_t.transpose(),
            &r_eff,
            &(z - zhat),
            "ukf",
            t,
        )
    }
}

/// The Kalman measurement update of a 6-state filter whose linear(ised) measurement depends on
/// the angles only, H = [Hθ 0] (`h_theta` = Hθ), with noise `r`, for the innovation `y`, in
/// Joseph form: S = H P Hᵀ + R, K = P Hᵀ S⁻¹, x += K y,
/// P = (I − K H) P (I − K H)ᵀ + K R Kᵀ (symmetrised).
///
/// The zero half of H is used: P Hᵀ = P[:, θ] Hθᵀ, and I − K H differs from I only in its first
/// three columns, I − [A 0] with A = K Hθ, so (I − K H) P = P − A P[θ, :] and
/// M (I − K H)ᵀ = M − M[:, θ] Aᵀ — half the products of the dense form, the same numbers.
pub(crate) fn joseph_update(
    x: &mut Vector6<f64>,
    p: &mut Matrix6<f64>,
    h_theta: &Matrix3<f64>,
    r: &Matrix3<f64>,
    y: &Vector3<f64>,
    filter: &'static str,
    t: f64,
) -> Result<(), FilterError> {
    let pht: SMatrix<f64, 6, 3> = p.fixed_view::<6, 3>(0, 0) * h_theta.transpose();
    let s = h_theta * pht.fixed_view::<3, 3>(0, 0) + r;
    let s_inv = s
        .cholesky()
        .ok_or(FilterError::NotPositiveDefinite {
            filter,
            matrix: "innovation covariance S",
            t,
        })?
        .inverse();
    let k = pht * s_inv;
    *x += k * y;
    let a = k * h_theta;
    let m = *p - a * p.fixed_view::<3, 6>(0, 0);
    let mut next = m - m.fixed_view::<6, 3>(0, 0) * a.transpose();
    next += k * r * k.transpose();
    *p = (next + next.transpose()) * 0.5;
    Ok(())
}

/// h(θ + sign·d) − h(θ) for the Omni's forward kinematics, from the sines and cosines of θ
/// (`base`) and the offsets `d`, with the angle-sum formulas (sin(θ+d) − sin θ =
/// sin θ·(cos d − 1) + cos θ·sin d, and cos d − 1 = −2 sin²(d/2)), so that small differences keep
/// their relative precision.
#[inline]
fn fk_delta(base: &[(f64, f64); 3], d: &[f64; 3], sign: f64) -> Vector3<f64> {
    let mut ds = [0.0; 3];
    let mut dc = [0.0; 3];
    for r in 0..3 {
        if d[r] != 0.0 {
            let (s, c) = base[r];
            let half = (0.5 * d[r]).sin();
            let cm1 = -2.0 * half * half;
            let sd = sign * d[r].sin();
            ds[r] = s * cm1 + c * sd;
            dc[r] = c * cm1 - s * sd;
        }
    }
    let (s1, c1) = base[0];
    let (_, c2) = base[1];
    let (s3, _) = base[2];
    let a = omni::L1 * c2 + omni::L2 * s3;
    let da = omni::L1 * dc[1] + omni::L2 * ds[2];
    Vector3::new(
        -(da * (s1 + ds[0]) + a * ds[0]),
        omni::L1 * ds[1] - omni::L2 * dc[2],
        da * (c1 + dc[0]) + a * dc[0],
    )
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
        robust::require_finite(s, "ukf")?;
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
    fn failed_cholesky_is_a_typed_error_and_leaves_the_filter_as_it_was() {
        // P0 = 0 and no process noise: the prior covariance is singular, so the sigma points
        // cannot be drawn.
        let cfg = UkfConfig {
            noise: CvNoise {
                sigma_theta: 0.0,
                sigma_omega: 0.0,
                sigma_r: 0.001,
                p0: 0.0,
            },
            ..UkfConfig::default()
        };
        let mut f = Ukf::new(&cfg, &RobustConfig::default()).unwrap();
        f.observe(&Sample::new(0.0, [0.1, 0.3, 0.4])).unwrap();
        let (x, p) = (*f.state(), *f.covariance());
        let e = f
            .observe(&Sample::new(1.0 / 24.0, [0.11, 0.3, 0.4]))
            .unwrap_err();
        assert!(
            matches!(e, FilterError::NotPositiveDefinite { filter: "ukf", .. }),
            "{e}"
        );
        assert_eq!((*f.state(), *f.covariance()), (x, p));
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
