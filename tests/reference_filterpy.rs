//! Our LKF, UKF, EKF and Savitzky–Golay coefficients against independent implementations
//! (filterpy 1.4.5 and scipy), on segments of real recordings. The fixtures, inputs included,
//! are written by `scripts/reference/run.sh`.

use serde_json::Value;
use teletwin::filters::ekf::{Ekf, EkfConfig};
use teletwin::filters::lkf::{CvNoise, Lkf};
use teletwin::filters::robust::RobustConfig;
use teletwin::filters::savgol;
use teletwin::filters::ukf::{Ukf, UkfConfig};
use teletwin::filters::{Predictor, Sample};

fn fixture(name: &str) -> Value {
    let path = format!("{}/tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn rows(v: &Value) -> Vec<Vec<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|r| r.as_array().unwrap().iter().map(f).collect())
        .collect()
}

fn noise(c: &Value) -> CvNoise {
    CvNoise {
        sigma_theta: f(&c["sigma_theta"]),
        sigma_omega: f(&c["sigma_omega"]),
        sigma_r: f(&c["sigma_r"]),
        p0: f(&c["p0"]),
    }
}

fn samples(fx: &Value) -> Vec<Sample> {
    rows(&fx["inputs"])
        .into_iter()
        .map(|r| Sample {
            t: r[0],
            q: [r[1], r[2], r[3]],
            stylus: Some([r[4], r[5], r[6]]),
        })
        .collect()
}

/// Largest error relative to max(|expected|, floor).
fn rel_err(got: &[f64], want: &[f64], floor: f64) -> f64 {
    assert_eq!(got.len(), want.len());
    got.iter()
        .zip(want)
        .map(|(g, w)| (g - w).abs() / w.abs().max(floor))
        .fold(0.0, f64::max)
}

/// Largest error of a series of vectors, each component relative to that component's largest
/// magnitude over the series (the natural scale of an angle or a velocity along the trace).
fn series_rel_err(got: &[Vec<f64>], want: &[Vec<f64>]) -> f64 {
    let n = want[0].len();
    let mut worst = 0.0f64;
    for c in 0..n {
        let scale = want
            .iter()
            .fold(0.0f64, |m, w| m.max(w[c].abs()))
            .max(1e-12);
        for (g, w) in got.iter().zip(want) {
            worst = worst.max((g[c] - w[c]).abs() / scale);
        }
    }
    worst
}

/// Replay a fixture through a filter; `state` reads the 6-vector posterior. Returns the errors
/// of the posteriors, of the predictions and of the final covariance.
fn replay<P: Predictor>(
    fx: &Value,
    key: &str,
    mut p: P,
    state: impl Fn(&P) -> [f64; 6],
    cov: impl Fn(&P) -> Vec<f64>,
) -> (f64, f64, f64) {
    let s = samples(fx);
    let post = rows(&fx[key]["posterior"]);
    let pred = rows(&fx[key]["predicted"]);
    let ahead = fx["ahead_frames"].as_u64().unwrap() as f64 / f(&fx["fps"]);
    let (mut got_post, mut got_pred) = (Vec::new(), Vec::new());
    for smp in &s {
        p.observe(smp).unwrap();
        got_post.push(state(&p).to_vec());
        got_pred.push(p.predict(ahead).to_vec());
    }
    let want_p: Vec<f64> = rows(&fx[key]["final_covariance"]).concat();
    let scale = want_p.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let e_cov = rel_err(&cov(&p), &want_p, scale);
    (
        series_rel_err(&got_post, &post),
        series_rel_err(&got_pred, &pred),
        e_cov,
    )
}

fn lkf_state(l: &Lkf) -> [f64; 6] {
    let j = l.joints();
    [
        j[0].theta, j[1].theta, j[2].theta, j[0].omega, j[1].omega, j[2].omega,
    ]
}

fn lkf_cov(l: &Lkf) -> Vec<f64> {
    // The 6×6 covariance, row-major, from the three decoupled 2×2 blocks.
    let j = l.joints();
    let mut p = vec![0.0; 36];
    for i in 0..3 {
        p[i * 6 + i] = j[i].p00;
        p[i * 6 + i + 3] = j[i].p01;
        p[(i + 3) * 6 + i] = j[i].p01;
        p[(i + 3) * 6 + i + 3] = j[i].p11;
    }
    p
}

fn row_major(m: &nalgebra::Matrix6<f64>) -> Vec<f64> {
    (0..6)
        .flat_map(|r| (0..6).map(move |c| m[(r, c)]))
        .collect()
}

#[test]
fn lkf_matches_filterpy_kalman_filter() {
    for seg in [
        "reference_head.json",
        "reference_reach.json",
        "reference_reach2.json",
    ] {
        let fx = fixture(seg);
        let lkf = Lkf::new(&noise(&fx["lkf_config"]), &RobustConfig::off());
        let (a, b, c) = replay(&fx, "lkf", lkf, lkf_state, lkf_cov);
        // Absolute agreement on angles of order 1 rad: 1e-9.
        assert!(
            a < 1e-9 && b < 1e-9 && c < 1e-9,
            "{seg}: posterior {a:e}, prediction {b:e}, covariance {c:e}"
        );
    }
}

fn ukf_config(c: &Value) -> UkfConfig {
    UkfConfig {
        noise: noise(c),
        alpha: f(&c["alpha"]),
        beta: f(&c["beta"]),
        kappa: f(&c["kappa"]),
    }
}

// The UKF and EKF measure the stylus position through the Omni's forward kinematics; they are
// compared on the reach-to-grasp segment, a real stylus path inside the Omni's workspace. (Head
// angles fed through the Omni's kinematics pass near its singular poses, where θ1 is
// unobservable and both implementations' covariances are ill-conditioned: agreement there
// measures rounding, not the algorithm.)
#[test]
fn ukf_matches_filterpy_unscented_kalman_filter() {
    for seg in ["reference_reach.json", "reference_reach2.json"] {
        let fx = fixture(seg);
        let ukf = Ukf::new(&ukf_config(&fx["ukf_config"]), &RobustConfig::off()).unwrap();
        let (a, b, c) = replay(
            &fx,
            "ukf",
            ukf,
            |u| u.state().as_slice().try_into().unwrap(),
            |u| row_major(u.covariance()),
        );
        assert!(
            a < 1e-6 && b < 1e-6 && c < 1e-6,
            "{seg}: posterior {a:e}, prediction {b:e}, covariance {c:e}"
        );
    }
}

#[test]
fn ekf_matches_filterpy_extended_kalman_filter() {
    for seg in ["reference_reach.json", "reference_reach2.json"] {
        let fx = fixture(seg);
        let cfg = EkfConfig {
            noise: noise(&fx["ukf_config"]),
        };
        let ekf = Ekf::new(&cfg, &RobustConfig::off());
        let (a, b, c) = replay(
            &fx,
            "ekf",
            ekf,
            |e| e.state().as_slice().try_into().unwrap(),
            |e| row_major(e.covariance()),
        );
        assert!(
            a < 1e-6 && b < 1e-6 && c < 1e-6,
            "{seg}: posterior {a:e}, prediction {b:e}, covariance {c:e}"
        );
    }
}

#[test]
fn savgol_coefficients_match_scipy() {
    let fx = fixture("reference_savgol.json");
    for (key, want) in fx["coefficients"].as_object().unwrap() {
        let (w, o) = key.split_once('_').unwrap();
        let got = savgol::coefficients(w.parse().unwrap(), o.parse().unwrap()).unwrap();
        let want: Vec<f64> = want.as_array().unwrap().iter().map(f).collect();
        assert!(
            rel_err(&got, &want, 1.0) < 1e-12,
            "{key}: {got:?} vs {want:?}"
        );
    }
}
