//! Velocity profiles of a sub-movement with a measured shape.
//!
//! A point-to-point movement's speed over its normalised time τ ∈ [0, 1] is taken to be a Beta
//! density, v(τ) ∝ τ^(α−1)·(1 − τ)^(β−1), and its position fraction the Beta distribution
//! function. The family holds the minimum-jerk profile (Flash & Hogan 1985: 30τ²(1 − τ)², exactly
//! Beta(3, 3)) and skews it: the speed peaks at the mode (α − 1)/(α + β − 2), and the peak over
//! the mean speed is the density at the mode (the mean of a density on [0, 1] being 1). Two
//! measured figures of a movement class, its time to peak and its peak/mean speed, therefore fix
//! α and β ([`BetaProfile::from_shape`]). The family is chosen because minimum jerk is its
//! symmetric member; like the lognormal of Plamondon's kinematic theory it is a skewed bell of
//! two parameters, but it is not derived from that theory. A shape with α or β below 2 starts or
//! stops with unbounded acceleration (the speed goes as a power below 1 of the time), which the
//! person's smoothed, thresholded measurement could not show.
//!
//! The distribution function is tabulated once per shape and read by cubic Hermite
//! interpolation with the density as the slope, so the speed is continuous and the position
//! exact to about 1e-7 at the knots' spacing.

use serde::{Deserialize, Serialize};

/// A movement's speed profile as [`super::fit`] measures it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shape {
    /// When the speed peaks, as a fraction of the duration (minimum jerk: 0.5).
    pub time_to_peak: f64,
    /// Peak over mean speed (minimum jerk: 1.875).
    pub peak_over_mean: f64,
}

impl Shape {
    /// The minimum-jerk shape.
    pub const MINIMUM_JERK: Shape = Shape {
        time_to_peak: 0.5,
        peak_over_mean: 1.875,
    };
}

/// Why a shape has no Beta profile.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProfileError {
    /// The time to peak is not strictly inside (0, 1).
    #[error("a time to peak of {0} is not inside (0, 1)")]
    TimeToPeak(f64),
    /// The peak/mean is not above 1 (a speed that never exceeds its mean is constant).
    #[error("a peak/mean speed of {0} is not above 1")]
    PeakOverMean(f64),
}

/// Knots of the tabulated distribution function.
const KNOTS: usize = 512;
/// Integration steps between two knots.
const STEPS: usize = 8;

/// ln Γ(x) for x ≥ 1 (Lanczos' approximation, g = 7, nine terms; relative error about 1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    let x = x - 1.0;
    let a = C[1..]
        .iter()
        .enumerate()
        .fold(C[0], |a, (i, c)| a + c / (x + (i + 1) as f64));
    let t = x + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The Beta(α, β) density at its mode m (α, β ≥ 1, not both 1).
fn peak_density(alpha: f64, beta: f64, m: f64) -> f64 {
    let ln_b = ln_gamma(alpha) + ln_gamma(beta) - ln_gamma(alpha + beta);
    ((alpha - 1.0) * m.ln() + (beta - 1.0) * (1.0 - m).ln() - ln_b).exp()
}

/// A Beta-shaped velocity profile, tabulated.
#[derive(Debug, Clone, PartialEq)]
pub struct BetaProfile {
    alpha: f64,
    beta: f64,
    /// Position fraction at the knots τ = k / KNOTS.
    cdf: Vec<f64>,
    /// Speed (position fraction per unit τ) at the knots.
    pdf: Vec<f64>,
}

/// ∫ and tabulation of τ^(α−1)(1 − τ)^(β−1) on the knots (unnormalised): (cdf, pdf).
fn tabulate(alpha: f64, beta: f64) -> (Vec<f64>, Vec<f64>) {
    let f = |t: f64| {
        if t <= 0.0 || t >= 1.0 {
            // α, β ≥ 1: the density is 0 at an end unless the exponent is 0.
            let e = if t <= 0.0 { alpha - 1.0 } else { beta - 1.0 };
            return if e == 0.0 { 1.0 } else { 0.0 };
        }
        ((alpha - 1.0) * t.ln() + (beta - 1.0) * (1.0 - t).ln()).exp()
    };
    let n = KNOTS * STEPS;
    let h = 1.0 / n as f64;
    let mut cdf = Vec::with_capacity(KNOTS + 1);
    let mut pdf = Vec::with_capacity(KNOTS + 1);
    let mut acc = 0.0;
    cdf.push(0.0);
    pdf.push(f(0.0));
    for k in 0..KNOTS {
        for s in 0..STEPS {
            // Simpson's rule on each step.
            let a = (k * STEPS + s) as f64 * h;
            acc += h / 6.0 * (f(a) + 4.0 * f(a + 0.5 * h) + f(a + h));
        }
        cdf.push(acc);
        pdf.push(f((k + 1) as f64 / KNOTS as f64));
    }
    (cdf, pdf)
}

impl BetaProfile {
    /// The profile Beta(α, β), α, β ≥ 1.
    pub fn new(alpha: f64, beta: f64) -> Self {
        let (alpha, beta) = (alpha.max(1.0), beta.max(1.0));
        let (mut cdf, mut pdf) = tabulate(alpha, beta);
        let total = cdf[KNOTS];
        for (c, p) in cdf.iter_mut().zip(pdf.iter_mut()) {
            *c /= total;
            *p /= total;
        }
        cdf[KNOTS] = 1.0;
        BetaProfile {
            alpha,
            beta,
            cdf,
            pdf,
        }
    }

    /// The profile whose speed peaks at `shape.time_to_peak` with `shape.peak_over_mean`: α = 1 +
    /// m·k, β = 1 + (1 − m)·k with m the mode and k found by bisection (the peak density rises
    /// from 1 at k = 0, a constant speed, without bound as k grows).
    pub fn from_shape(shape: Shape) -> Result<Self, ProfileError> {
        let m = shape.time_to_peak;
        let p = shape.peak_over_mean;
        if !(m > 0.0 && m < 1.0) {
            return Err(ProfileError::TimeToPeak(m));
        }
        if !(p > 1.0 && p.is_finite()) {
            return Err(ProfileError::PeakOverMean(p));
        }
        let peak = |k: f64| peak_density(1.0 + m * k, 1.0 + (1.0 - m) * k, m);
        let (mut lo, mut hi) = (0.0, 4.0);
        while peak(hi) < p && hi < 1e4 {
            lo = hi;
            hi *= 2.0;
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if peak(mid) < p {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        let k = 0.5 * (lo + hi);
        Ok(BetaProfile::new(1.0 + m * k, 1.0 + (1.0 - m) * k))
    }

    /// α and β.
    pub fn parameters(&self) -> (f64, f64) {
        (self.alpha, self.beta)
    }

    /// The time fraction of the peak speed (the mode).
    pub fn mode(&self) -> f64 {
        let k = self.alpha + self.beta - 2.0;
        if k <= 0.0 {
            0.5
        } else {
            (self.alpha - 1.0) / k
        }
    }

    /// The peak speed over the mean speed (the density at the mode).
    pub fn peak(&self) -> f64 {
        if self.alpha + self.beta <= 2.0 {
            return 1.0;
        }
        peak_density(self.alpha, self.beta, self.mode())
    }

    fn knot(tau: f64) -> (usize, f64) {
        let x = tau.clamp(0.0, 1.0) * KNOTS as f64;
        let k = (x.floor() as usize).min(KNOTS - 1);
        (k, x - k as f64)
    }

    /// Position fraction at time fraction τ (0 before the start, 1 after the end).
    pub fn position(&self, tau: f64) -> f64 {
        let (k, s) = Self::knot(tau);
        let h = 1.0 / KNOTS as f64;
        let (p0, p1) = (self.cdf[k], self.cdf[k + 1]);
        let (m0, m1) = (self.pdf[k] * h, self.pdf[k + 1] * h);
        let (s2, s3) = (s * s, s * s * s);
        let u = (2.0 * s3 - 3.0 * s2 + 1.0) * p0
            + (s3 - 2.0 * s2 + s) * m0
            + (-2.0 * s3 + 3.0 * s2) * p1
            + (s3 - s2) * m1;
        u.clamp(0.0, 1.0)
    }

    /// Speed, position fraction per unit of time fraction, at τ (linear between the knots).
    pub fn speed(&self, tau: f64) -> f64 {
        if !(0.0..=1.0).contains(&tau) {
            return 0.0;
        }
        let (k, s) = Self::knot(tau);
        self.pdf[k] * (1.0 - s) + self.pdf[k + 1] * s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_3_3_is_minimum_jerk() {
        let p = BetaProfile::new(3.0, 3.0);
        for k in 0..=100 {
            let t = k as f64 / 100.0;
            let mj = t * t * t * (10.0 - 15.0 * t + 6.0 * t * t);
            assert!((p.position(t) - mj).abs() < 1e-7, "{t}");
        }
        assert!((p.peak() - 1.875).abs() < 1e-9);
        assert!((p.speed(0.5) - 1.875).abs() < 1e-6);
        // ln Γ against factorials.
        assert!((ln_gamma(6.0) - 120f64.ln()).abs() < 1e-12);
        assert!((ln_gamma(1.0)).abs() < 1e-12);
        let q = BetaProfile::from_shape(Shape::MINIMUM_JERK).unwrap();
        let (a, b) = q.parameters();
        assert!((a - 3.0).abs() < 1e-4 && (b - 3.0).abs() < 1e-4, "{a} {b}");
    }

    #[test]
    fn a_skewed_shape_peaks_where_asked_with_the_asked_peak() {
        let shape = Shape {
            time_to_peak: 0.15,
            peak_over_mean: 2.6,
        };
        let p = BetaProfile::from_shape(shape).unwrap();
        // Measured on the profile itself, by finite differences of the position.
        let n = 4000;
        let v: Vec<f64> = (0..n)
            .map(|k| {
                let (a, b) = (k as f64 / n as f64, (k + 1) as f64 / n as f64);
                (p.position(b) - p.position(a)) * n as f64
            })
            .collect();
        let (ip, peak) = v
            .iter()
            .enumerate()
            .fold((0, 0.0f64), |m, (k, x)| if *x > m.1 { (k, *x) } else { m });
        assert!((ip as f64 / n as f64 - 0.15).abs() < 0.005, "{ip}");
        assert!((peak - 2.6).abs() < 0.01, "{peak}");
        // Monotone from 0 to 1.
        assert_eq!(p.position(0.0), 0.0);
        assert_eq!(p.position(1.0), 1.0);
        assert!(v.iter().all(|x| *x >= 0.0));
        // A late, flat shape too.
        let late = BetaProfile::from_shape(Shape {
            time_to_peak: 0.67,
            peak_over_mean: 1.47,
        })
        .unwrap();
        assert!((late.mode() - 0.67).abs() < 1e-9 && (late.peak() - 1.47).abs() < 1e-3);
    }

    #[test]
    fn the_fits_measurement_reads_a_profile_less_skewed_than_it_is() {
        // The person's reach figures taken as the profile (the shaped operator's reach), a
        // 0.639 rad reach measured at 1.75 s as the fit measures: its slow tail falls below the
        // rest threshold, so it reads later-peaked and flatter than its 0.146 and 2.604.
        let p = BetaProfile::from_shape(Shape {
            time_to_peak: 0.146,
            peak_over_mean: 2.604,
        })
        .unwrap();
        let cfg = crate::human::fit::MeasureConfig::default();
        let (ttp, pom) =
            crate::human::fit::profile_reference(&|t| p.position(t), 0.639, 1.75, &cfg).unwrap();
        println!("measured: time to peak {ttp:.3}, peak/mean {pom:.3}");
        assert!(ttp > 0.2 && pom < 2.0, "{ttp} {pom}");
    }

    #[test]
    fn impossible_shapes_are_refused() {
        let bad = |m, p| {
            BetaProfile::from_shape(Shape {
                time_to_peak: m,
                peak_over_mean: p,
            })
        };
        assert_eq!(bad(0.0, 2.0), Err(ProfileError::TimeToPeak(0.0)));
        assert_eq!(bad(1.2, 2.0), Err(ProfileError::TimeToPeak(1.2)));
        assert_eq!(bad(0.4, 1.0), Err(ProfileError::PeakOverMean(1.0)));
        assert!(matches!(
            bad(0.4, f64::NAN),
            Err(ProfileError::PeakOverMean(_))
        ));
    }
}
