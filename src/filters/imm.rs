//! Interacting multiple model (IMM) filter: a stop, a constant-velocity and a
//! constant-acceleration mode, mixed by their likelihoods (Blom & Bar-Shalom, IEEE TAC 1988;
//! Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001,
//! §11.6).
//!
//! Each joint is an independent IMM (joints decouple as in the LKF) over one state
//! x = [θ ω a]ᵀ shared by the three modes, so that their estimates can be mixed:
//!
//! | mode | transition F (step Δt) | process noise Q | what it is |
//! |---|---|---|---|
//! | stop | θ' = θ, ω' = 0, a' = 0 | σθ,stop² on θ | the hand holds still (a target reached, a grasp) |
//! | CV | θ' = θ + Δt ω, ω' = ω, a' = 0 | white acceleration of density q_cv (DWNA) | a stroke under way |
//! | CA | F of the Wiener-process acceleration model | white jerk of density q_ca | a stroke starting or braking |
//!
//! The mode switches by a Markov chain with transition matrix Π (row: from, column: to; each row
//! sums to 1), per step of `dt_ref` seconds and raised to the power Δt / dt_ref for other steps
//! (approximated per step as πᵢⱼ(Δt) = 1 − (1 − πᵢⱼ)^(Δt/dt_ref) off the diagonal). One cycle
//! per sample, for each joint:
//!
//! ```text
//! c̄ⱼ = Σᵢ πᵢⱼ μᵢ,   μᵢ|ⱼ = πᵢⱼ μᵢ / c̄ⱼ                         (mixing)
//! x₀ⱼ = Σᵢ μᵢ|ⱼ xᵢ,  P₀ⱼ = Σᵢ μᵢ|ⱼ (Pᵢ + (xᵢ − x₀ⱼ)(xᵢ − x₀ⱼ)ᵀ)
//! xⱼ, Pⱼ, Λⱼ = Kalman step of mode j from (x₀ⱼ, P₀ⱼ), Λⱼ = N(innovation; 0, Sⱼ)
//! μⱼ = Λⱼ c̄ⱼ / Σₖ Λₖ c̄ₖ                                        (mode probabilities)
//! ```
//!
//! **Prediction** h ahead is the mixture of the modes' own extrapolations, weighted by the mode
//! probabilities carried h ahead by the chain (μ Π^(h/dt_ref)): a stop predicts θ, CV θ + ωh,
//! CA θ + ωh + ah²/2, each displacement bounded by the speed bound × h. So a hand that has been
//! braking is predicted to stop rather than run on — what a constant-velocity extrapolation
//! cannot do (the thesis's filters, and our `lkf`, overshoot every stop of the hand).
//!
//! **Defaults** were chosen by `scripts/tune_imm.sh`: a grid of 384 settings (each mode's
//! persistence, the CV and CA noise densities) scored by the SSE relative to hold-last at 200 /
//! 400 / 800 ms over the shared head and reach-to-grasp traces together. The error is flat near
//! its best (mean ratio 0.617–0.620 over the 10 best settings); of those we took the one that
//! stays below hold-last at 800 ms on every trace (the best mean reaches 1.000 on one head
//! trace): stay 0.97 / 0.8 / 0.85 per frame, q_cv = 16, q_ca = 10, giving 0.390 / 0.570 / 0.897
//! of hold-last over the traces together. Five numbers tuned on four traces; tuned on three and
//! scored on the fourth (`scripts/tune_imm_loo.sh`) each trace's score moves by at most 0.04, so
//! they generalise across these recordings (the guide gives the figures). Allocation-free:
//! fixed-size nalgebra matrices.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::text::Invalid;

use super::robust::{self, RobustConfig, Step, Timeline};
use super::{Angles, FilterError, Predictor, Sample};

/// Number of modes.
pub const MODES: usize = 3;

/// Configuration of the IMM.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImmConfig {
    /// Mode transition probabilities per `dt_ref` step, row = from, column = to, modes in the
    /// order stop, CV, CA (default: stay 0.97 / 0.8 / 0.85).
    pub transition: [[f64; MODES]; MODES],
    /// The step the transition matrix is given for, seconds (default: 1/24, a frame).
    pub dt_ref: f64,
    /// The stop mode's angle process-noise standard deviation per step, rad (default: 0.002).
    pub sigma_theta_stop: f64,
    /// The CV mode's white-acceleration power spectral density, rad²/s³ (default: 16).
    pub q_cv: f64,
    /// The CA mode's white-jerk power spectral density, rad²/s⁵ (default: 10).
    pub q_ca: f64,
    /// Measurement-noise standard deviation, rad (default: 0.005, the LKF's).
    pub sigma_r: f64,
    /// Initial covariance P0 = p0·I (default: 1).
    pub p0: f64,
    /// Initial mode probabilities (default: stop 0.8, CV 0.1, CA 0.1: the hand starts still).
    pub mu0: [f64; MODES],
}

impl Default for ImmConfig {
    fn default() -> Self {
        ImmConfig {
            transition: [[0.97, 0.024, 0.006], [0.1, 0.8, 0.1], [0.05, 0.1, 0.85]],
            dt_ref: 1.0 / 24.0,
            sigma_theta_stop: 0.002,
            q_cv: 16.0,
            q_ca: 10.0,
            sigma_r: 0.005,
            p0: 1.0,
            mu0: [0.8, 0.1, 0.1],
        }
    }
}

impl ImmConfig {
    /// Check every value's domain.
    pub fn validate(&self) -> Result<(), Invalid> {
        for (i, row) in self.transition.iter().enumerate() {
            if row
                .iter()
                .any(|p| !(p.is_finite() && (0.0..=1.0).contains(p)))
                || (row.iter().sum::<f64>() - 1.0).abs() > 1e-6
            {
                return Err(Invalid::new(
                    format!("imm.transition row {i}"),
                    format!("must be probabilities summing to 1 (got {row:?})"),
                ));
            }
        }
        if self.mu0.iter().any(|p| !(p.is_finite() && *p >= 0.0))
            || (self.mu0.iter().sum::<f64>() - 1.0).abs() > 1e-6
        {
            return Err(Invalid::new(
                "imm.mu0",
                format!("must be probabilities summing to 1 (got {:?})", self.mu0),
            ));
        }
        for (n, v) in [
            ("imm.sigma_theta_stop", self.sigma_theta_stop),
            ("imm.q_cv", self.q_cv),
            ("imm.q_ca", self.q_ca),
            ("imm.p0", self.p0),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(Invalid::new(
                    n,
                    format!("must be finite and >= 0 (got {v})"),
                ));
            }
        }
        for (n, v) in [("imm.sigma_r", self.sigma_r), ("imm.dt_ref", self.dt_ref)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Invalid::new(n, format!("must be finite and > 0 (got {v})")));
            }
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy)]
struct Mode {
    x: Vector3<f64>,
    p: Matrix3<f64>,
}

#[derive(Debug, Clone, Copy)]
struct Joint {
    modes: [Mode; MODES],
    mu: [f64; MODES],
}

/// The IMM filter (see the module docs).
#[derive(Debug, Clone)]
pub struct Imm {
    config: ImmConfig,
    robust: RobustConfig,
    joints: [Joint; 3],
    timeline: Timeline,
    /// The last step's transition matrix and Δt it was made for (recomputed when Δt changes).
    pi: [[f64; MODES]; MODES],
    pi_dt: f64,
}

/// Mode models: transition and process noise for a step `dt`.
fn model(mode: usize, dt: f64, c: &ImmConfig) -> (Matrix3<f64>, Matrix3<f64>) {
    let (d2, d3) = (dt * dt, dt * dt * dt);
    match mode {
        0 => {
            let f = Matrix3::new(1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            let mut q = Matrix3::zeros();
            q[(0, 0)] = c.sigma_theta_stop * c.sigma_theta_stop;
            (f, q)
        }
        1 => {
            let f = Matrix3::new(1.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0);
            // Continuous white-noise acceleration (Bar-Shalom et al. §6.2.2).
            let q =
                Matrix3::new(d3 / 3.0, d2 / 2.0, 0.0, d2 / 2.0, dt, 0.0, 0.0, 0.0, 0.0) * c.q_cv;
            (f, q)
        }
        _ => super::cakf::ca_model(dt, c.q_ca),
    }
}

/// The transition matrix for a step of `dt`: off-diagonal πᵢⱼ(dt) = 1 − (1 − πᵢⱼ)^(dt/dt_ref),
/// the diagonal what is left.
fn transition_for(c: &ImmConfig, dt: f64) -> [[f64; MODES]; MODES] {
    let k = (dt / c.dt_ref).max(0.0);
    let mut pi = [[0.0; MODES]; MODES];
    for i in 0..MODES {
        let mut off = 0.0;
        for j in 0..MODES {
            if i != j {
                pi[i][j] = 1.0 - (1.0 - c.transition[i][j]).powf(k);
                off += pi[i][j];
            }
        }
        if off > 1.0 {
            for j in 0..MODES {
                pi[i][j] /= off;
            }
            off = 1.0;
        }
        pi[i][i] = 1.0 - off;
    }
    pi
}

impl Imm {
    /// A filter with the given configuration.
    pub fn new(config: &ImmConfig, robust: &RobustConfig) -> Result<Self, FilterError> {
        config.validate()?;
        let m = Mode {
            x: Vector3::zeros(),
            p: Matrix3::identity() * config.p0,
        };
        let j = Joint {
            modes: [m; MODES],
            mu: config.mu0,
        };
        Ok(Imm {
            config: *config,
            robust: *robust,
            joints: [j; 3],
            timeline: Timeline::default(),
            pi: config.transition,
            pi_dt: config.dt_ref,
        })
    }

    /// Each joint's mode probabilities (stop, CV, CA).
    pub fn mode_probabilities(&self) -> [[f64; MODES]; 3] {
        [self.joints[0].mu, self.joints[1].mu, self.joints[2].mu]
    }

    fn init(&mut self, q: &Angles) {
        self.timeline.inits += 1;
        for (j, z) in self.joints.iter_mut().zip(q) {
            for m in &mut j.modes {
                m.x = Vector3::new(*z, 0.0, 0.0);
                m.p = Matrix3::identity() * self.config.p0;
            }
            j.mu = self.config.mu0;
        }
    }

    /// One IMM cycle of joint `j` with measurement `z`; false when every mode's likelihood
    /// vanished (the sample is far outside all of them: a jump).
    fn cycle(
        joint: &mut Joint,
        z: f64,
        models: &[(Matrix3<f64>, Matrix3<f64>); MODES],
        pi: &[[f64; MODES]; MODES],
        r: f64,
    ) -> bool {
        // Mixing.
        let mut cbar = [0.0; MODES];
        for (j, c) in cbar.iter_mut().enumerate() {
            *c = (0..MODES).map(|i| pi[i][j] * joint.mu[i]).sum();
        }
        let mut mixed = joint.modes;
        for (j, m) in mixed.iter_mut().enumerate() {
            if cbar[j] <= 0.0 {
                continue;
            }
            let w: [f64; MODES] = std::array::from_fn(|i| pi[i][j] * joint.mu[i] / cbar[j]);
            let x0: Vector3<f64> = (0..MODES).map(|i| joint.modes[i].x * w[i]).sum();
            let mut p0 = Matrix3::zeros();
            for i in 0..MODES {
                let d = joint.modes[i].x - x0;
                p0 += (joint.modes[i].p + d * d.transpose()) * w[i];
            }
            m.x = x0;
            m.p = p0;
        }
        // Mode-matched Kalman steps (H = [1 0 0]).
        let mut like = [0.0; MODES];
        for (j, m) in mixed.iter_mut().enumerate() {
            let (f, q) = &models[j];
            m.x = f * m.x;
            m.p = f * m.p * f.transpose() + q;
            let y = z - m.x[0];
            let s = super::cakf::angle_update(&mut m.x, &mut m.p, y, r);
            like[j] = (-0.5 * y * y / s).exp() / (2.0 * std::f64::consts::PI * s).sqrt();
        }
        let total: f64 = (0..MODES).map(|j| like[j] * cbar[j]).sum();
        if !(total.is_finite() && total > 0.0) {
            return false;
        }
        joint.modes = mixed;
        for j in 0..MODES {
            // A floor keeps every mode able to come back.
            joint.mu[j] = (like[j] * cbar[j] / total).max(1e-9);
        }
        let sum: f64 = joint.mu.iter().sum();
        for m in &mut joint.mu {
            *m /= sum;
        }
        true
    }
}

impl Predictor for Imm {
    fn name(&self) -> &str {
        "imm"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        robust::require_finite(s, "imm")?;
        match self.timeline.step(s.t, &self.robust) {
            Step::Init => self.init(&s.q),
            Step::Advance(dt) => {
                if (dt - self.pi_dt).abs() > 1e-9 {
                    self.pi = transition_for(&self.config, dt);
                    self.pi_dt = dt;
                }
                let models: [(Matrix3<f64>, Matrix3<f64>); MODES] =
                    std::array::from_fn(|m| model(m, dt, &self.config));
                // The combined prior's innovation decides a jump, as in the other filters.
                let mut innov = [0.0; 3];
                for (i, j) in self.joints.iter().enumerate() {
                    let prior: f64 = (0..MODES)
                        .map(|m| j.mu[m] * (models[m].0 * j.modes[m].x)[0])
                        .sum();
                    innov[i] = s.q[i] - prior;
                }
                if robust::is_jump(&innov, &self.robust) {
                    self.init(&s.q);
                    return Ok(());
                }
                let r = self.config.sigma_r * self.config.sigma_r;
                let mut next = self.joints;
                for (j, z) in next.iter_mut().zip(&s.q) {
                    if !Self::cycle(j, *z, &models, &self.pi, r) {
                        self.init(&s.q);
                        return Ok(());
                    }
                }
                self.joints = next;
            }
        }
        Ok(())
    }

    fn predict(&self, horizon: f64) -> Angles {
        if !self.timeline.started() {
            return [0.0; 3];
        }
        let h = horizon.max(0.0);
        let pi_h = transition_for(&self.config, h);
        let bound = self.robust.max_speed() * h;
        let mut out = [0.0; 3];
        for (o, j) in out.iter_mut().zip(&self.joints) {
            let mut d = 0.0;
            for (to, _) in pi_h.iter().enumerate() {
                // The chance of being in mode `to` h from now...
                let w: f64 = (0..MODES).map(|from| j.mu[from] * pi_h[from][to]).sum();
                // ...times that mode's extrapolation of the current mixed estimate of it.
                let x = &j.modes[to].x;
                let step = match to {
                    0 => 0.0,
                    1 => x[1] * h,
                    _ => x[1] * h + 0.5 * x[2] * h * h,
                };
                d += w * (x[0] + step);
            }
            // The mixture's displacement from the combined current angle, bounded.
            let now: f64 = (0..MODES).map(|m| j.mu[m] * j.modes[m].x[0]).sum();
            *o = now + (d - now).clamp(-bound, bound);
        }
        out
    }

    fn reset(&mut self) {
        self.timeline.reset();
        let c = self.config;
        let m = Mode {
            x: Vector3::zeros(),
            p: Matrix3::identity() * c.p0,
        };
        self.joints = [Joint {
            modes: [m; MODES],
            mu: c.mu0,
        }; 3];
    }

    fn initialisations(&self) -> u64 {
        self.timeline.inits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(f: &mut Imm, q: impl Fn(f64) -> f64, n: usize) -> f64 {
        let mut t = 0.0;
        for k in 0..n {
            t = k as f64 / 24.0;
            f.observe(&Sample::new(t, [q(t); 3])).unwrap();
        }
        t
    }

    #[test]
    fn a_still_hand_is_the_stop_mode_and_a_moving_one_is_not() {
        let mut f = Imm::new(&ImmConfig::default(), &RobustConfig::off()).unwrap();
        run(&mut f, |_| 0.3, 48);
        let mu = f.mode_probabilities()[0];
        assert!(mu[0] > 0.8, "{mu:?}");
        let mut g = Imm::new(&ImmConfig::default(), &RobustConfig::off()).unwrap();
        let t = run(&mut g, |t| 0.5 * t, 96);
        let mu = g.mode_probabilities()[0];
        assert!(mu[0] < 0.1, "{mu:?}");
        // A steady stroke is extrapolated, short of the full constant-velocity distance by the
        // chance that it stops within the horizon (the chain's CV → stop probability).
        let p = g.predict(0.2)[0];
        let (hold, cv) = (0.5 * t, 0.5 * (t + 0.2));
        assert!(
            p > hold + 0.7 * (cv - hold) && p <= cv + 1e-9,
            "{p}: hold {hold}, cv {cv}"
        );
    }

    #[test]
    fn transition_matrices_stay_stochastic_for_any_step() {
        let c = ImmConfig::default();
        for dt in [0.0, 0.001, 1.0 / 24.0, 0.2, 0.8, 5.0] {
            let pi = transition_for(&c, dt);
            for row in pi {
                assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12, "{row:?}");
                assert!(row.iter().all(|p| (0.0..=1.0).contains(p)), "{row:?}");
            }
        }
        assert_eq!(transition_for(&c, 0.0)[1], [0.0, 1.0, 0.0]);
    }

    #[test]
    fn bad_configurations_are_refused_by_name() {
        let mut c = ImmConfig::default();
        c.transition[1] = [0.5, 0.6, 0.0];
        let e = Imm::new(&c, &RobustConfig::off()).unwrap_err();
        assert!(e.to_string().contains("imm.transition row 1"), "{e}");
        let c = ImmConfig {
            sigma_r: 0.0,
            ..Default::default()
        };
        assert!(Imm::new(&c, &RobustConfig::off()).is_err());
    }

    #[test]
    fn a_non_finite_sample_is_an_error_and_changes_nothing() {
        let mut f = Imm::new(&ImmConfig::default(), &RobustConfig::default()).unwrap();
        run(&mut f, |t| t, 10);
        let before = f.predict(0.1);
        let e = f.observe(&Sample::new(1.0, [f64::NAN, 0.0, 0.0]));
        assert!(matches!(e, Err(FilterError::NonFinite { .. })));
        assert_eq!(f.predict(0.1), before);
    }
}
