//! Property tests of the Kalman filters: covariances stay symmetric positive semi-definite over
//! long random runs, and on noiseless constant-velocity motion the LKF's prediction error goes to
//! zero.

use nalgebra::{DMatrix, Matrix6};
use proptest::prelude::*;
use teletwin::filters::cakf::{CaKf, CaKfConfig};
use teletwin::filters::ekf::{Ekf, EkfConfig};
use teletwin::filters::lkf::{CvNoise, Lkf};
use teletwin::filters::robust::RobustConfig;
use teletwin::filters::ukf::{Ukf, UkfConfig};
use teletwin::filters::{Predictor, Sample};

/// Smallest eigenvalue relative to the largest magnitude, and the asymmetry.
fn psd_check(m: &DMatrix<f64>) -> (f64, f64) {
    let asym = (m - m.transpose()).abs().max();
    let scale = m.abs().max().max(1e-300);
    let eig = m.clone().symmetric_eigen();
    let min = eig
        .eigenvalues
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    (min / scale, asym / scale)
}

fn dm6(m: &Matrix6<f64>) -> DMatrix<f64> {
    DMatrix::from_fn(6, 6, |r, c| m[(r, c)])
}

/// A random walk of joint angles in a well-conditioned part of the Omni's workspace, with
/// random sampling intervals around 1/24 s.
fn walk(steps: Vec<(f64, f64, f64, f64)>) -> Vec<Sample> {
    let mut q = [0.0, 0.3, 0.4];
    let mut t = 0.0;
    steps
        .into_iter()
        .map(|(d1, d2, d3, jitter)| {
            t += (1.0 + jitter) / 24.0;
            q[0] = (q[0] + d1).clamp(-0.8, 0.8);
            q[1] = (q[1] + d2).clamp(0.0, 0.8);
            q[2] = (q[2] + d3).clamp(0.1, 0.9);
            Sample::new(t, q)
        })
        .collect()
}

fn steps() -> impl Strategy<Value = Vec<(f64, f64, f64, f64)>> {
    prop::collection::vec(
        (-0.05f64..0.05, -0.05f64..0.05, -0.05f64..0.05, -0.3f64..0.3),
        300..600,
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn lkf_covariance_stays_psd(s in steps(), sw in 0.01f64..5.0, sr in 1e-4f64..0.05) {
        let noise = CvNoise { sigma_omega: sw, sigma_r: sr, ..CvNoise::default() };
        let mut f = Lkf::new(&noise, &RobustConfig::off());
        for smp in walk(s) {
            f.observe(&smp).unwrap();
            for j in f.joints() {
                prop_assert!(j.p00 >= 0.0 && j.p11 >= 0.0);
                prop_assert!(j.p00 * j.p11 - j.p01 * j.p01 >= -1e-12 * j.p00 * j.p11);
            }
        }
    }

    // The UKF measures only the stylus position, which the Omni's arm reaches with two elbow
    // poses; on a violent random walk its estimate can slide onto the other branch through the
    // singular pose θ3 − θ2 = π/2, where P grows without bound along the unobservable direction
    // (seen here: variances of 10⁴ rad² before the guard was on). The jump gate of the default
    // robust rules, which compares the predicted angles with the measured ones, catches that and
    // re-initialises; with it, P stays PSD to rounding.
    #[test]
    fn ukf_covariance_stays_psd(s in steps(), sw in 0.05f64..5.0) {
        let mut cfg = UkfConfig::default();
        cfg.noise.sigma_omega = sw;
        let mut f = Ukf::new(&cfg, &RobustConfig::default()).unwrap();
        for smp in walk(s) {
            f.observe(&smp).unwrap();
            let (min, asym) = psd_check(&dm6(f.covariance()));
            prop_assert!(min > -1e-9 && asym < 1e-12, "min eig {min:e}, asymmetry {asym:e}, P = {}", f.covariance());
        }
    }

    #[test]
    fn ekf_covariance_stays_psd(s in steps(), sw in 0.05f64..5.0) {
        let mut cfg = EkfConfig::default();
        cfg.noise.sigma_omega = sw;
        let mut f = Ekf::new(&cfg, &RobustConfig::off());
        for smp in walk(s) {
            f.observe(&smp).unwrap();
            let (min, asym) = psd_check(&dm6(f.covariance()));
            prop_assert!(min > -1e-9 && asym < 1e-12, "min eig {min:e}, asymmetry {asym:e}");
        }
    }

    #[test]
    fn cakf_covariance_stays_psd(s in steps(), q in 0.1f64..500.0) {
        let cfg = CaKfConfig { q_jerk: q, ..CaKfConfig::default() };
        let mut f = CaKf::new(&cfg, &RobustConfig::off());
        for smp in walk(s) {
            f.observe(&smp).unwrap();
            for p in f.covariances() {
                let (min, asym) = psd_check(&DMatrix::from_fn(3, 3, |r, c| p[(r, c)]));
                prop_assert!(min > -1e-9 && asym < 1e-9, "min eig {min:e}, asymmetry {asym:e}");
            }
        }
    }

    #[test]
    fn lkf_prediction_error_vanishes_on_constant_velocity(
        q0 in prop::array::uniform3(-1.0f64..1.0),
        w in prop::array::uniform3(-2.0f64..2.0),
        frames in 1u32..30,
    ) {
        let mut f = Lkf::new(&CvNoise::default(), &RobustConfig::off());
        let h = frames as f64 / 24.0;
        let truth = |t: f64| [q0[0] + w[0] * t, q0[1] + w[1] * t, q0[2] + w[2] * t];
        let mut errs = Vec::new();
        for k in 0..400 {
            let t = k as f64 / 24.0;
            f.observe(&Sample::new(t, truth(t))).unwrap();
            let p = f.predict(h);
            let tr = truth(t + h);
            errs.push((0..3).map(|i| (p[i] - tr[i]).abs()).fold(0.0, f64::max));
        }
        prop_assert!(errs[399] < 1e-9, "final error {:e}", errs[399]);
        prop_assert!(errs[399] <= errs[20] + 1e-12);
    }
}
