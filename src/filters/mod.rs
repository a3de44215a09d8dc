//! Motion predictors: estimate the operator's joint angles a horizon ahead.
//!
//! Every predictor implements [`Predictor`]: it *observes* timestamped samples of the three Omni
//! arm joint angles (and, where the device reports it, the stylus position), and *predicts* the
//! joint angles a given horizon ahead without disturbing its own state. The thesis's filters
//! (chapter 3.3) are here, with the classic baselines of predictive tracking and predictors that
//! go beyond it:
//!
//! | name        | what                                                             | module     |
//! |-------------|------------------------------------------------------------------|------------|
//! | `hold`      | no prediction: the last sample                                   | [`hold`]   |
//! | `lkf`       | linear Kalman filter, constant velocity (thesis 3.3.1)           | [`lkf`]    |
//! | `ukf`       | unscented KF, stylus-position measurement (thesis 3.3.2)         | [`ukf`]    |
//! | `ekf`       | extended KF, same measurement, analytic Jacobian                 | [`ekf`]    |
//! | `cakf`      | constant-acceleration (Wiener-process acceleration) KF           | [`cakf`]   |
//! | `desp`      | double exponential smoothing prediction (LaViola 2003)           | [`desp`]   |
//! | `adaptive`  | LKF whose extrapolation is chosen online from a bank of dampings | [`adaptive`] |
//! | `imm`       | interacting multiple model: stop, constant velocity, constant acceleration | [`imm`] |
//! | `ar`        | autoregressive, ridge-regressed on recorded motion (a learned model)  | [`ar`]     |
//! | `nn`        | `ar`'s linear map plus a hidden layer, trained with candle (learned) | [`nn`]     |
//! | `sg-<name>` | any of the above, smoothed by Savitzky–Golay (thesis 3.4)        | [`savgol`] |
//!
//! The filters depend on nalgebra only (the network's training on candle), use fixed-size
//! matrices and allocate nothing per step.
//! Time is given to them (sample time stamps); none reads a clock.

pub mod adaptive;
pub mod ar;
pub mod cakf;
pub mod config;
pub mod desp;
pub mod ekf;
pub mod hold;
pub mod imm;
pub mod lkf;
pub mod nn;
pub mod omni;
pub mod robust;
pub mod savgol;
pub mod ukf;

pub use config::PredictorConfig;

/// Joint angles of the Omni's first three joints, radians.
pub type Angles = [f64; 3];

/// One timestamped observation of the operator's device.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time of the sample, seconds (any epoch; must increase).
    pub t: f64,
    /// The three arm joint angles, radians (HDAPI convention, θ3 absolute).
    pub q: Angles,
    /// Stylus position in metres in the Omni's base frame, where the device reports it. Filters
    /// whose measurement is the stylus position (UKF, EKF) compute it from `q` with
    /// [`omni::forward_kinematics`] where it is absent.
    pub stylus: Option<[f64; 3]>,
}

impl Sample {
    /// A sample with joint angles only.
    pub fn new(t: f64, q: Angles) -> Self {
        Sample { t, q, stylus: None }
    }
}

/// Errors of the predictors.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum FilterError {
    /// A covariance matrix lost positive definiteness (Cholesky or inversion failed).
    #[error("{filter}: {matrix} is not positive definite at t = {t} s")]
    NotPositiveDefinite {
        /// Which filter.
        filter: &'static str,
        /// Which matrix (e.g. "P for sigma points", "innovation covariance S").
        matrix: &'static str,
        /// Time of the sample being processed.
        t: f64,
    },
    /// A sample held a non-finite value.
    #[error("{filter}: non-finite sample at t = {t} s")]
    NonFinite {
        /// Which filter.
        filter: &'static str,
        /// Time of the sample.
        t: f64,
    },
    /// An unknown predictor name.
    #[error("unknown predictor `{0}` (see `teletwin predict --list`)")]
    UnknownName(String),
    /// A configuration value out of its domain.
    #[error("invalid predictor configuration: {0}")]
    InvalidConfig(#[from] crate::text::Invalid),
    /// A configuration file that is not a predictor configuration.
    #[error("{origin}: {message}")]
    ConfigFile {
        /// The file (or the document's origin).
        origin: String,
        /// What the parser found, bounded.
        message: String,
    },
}

/// A motion predictor.
///
/// `observe` feeds samples in time order; `predict` extrapolates the current estimate by a
/// horizon in seconds and must not change the predictor's state, so it can be asked for several
/// horizons after each sample. Before the first sample `predict` returns zeros.
pub trait Predictor: Send {
    /// The predictor's name as used on the command line (e.g. `lkf`, `sg-ukf`).
    fn name(&self) -> &str;
    /// Feed one sample. Samples must come in increasing time order; a sample after a gap longer
    /// than the configured gap re-initialises the filter (see [`robust::RobustConfig`]).
    fn observe(&mut self, sample: &Sample) -> Result<(), FilterError>;
    /// The joint angles predicted `horizon` seconds after the last observed sample.
    fn predict(&self, horizon: f64) -> Angles;
    /// Forget everything: the next sample initialises the predictor again.
    fn reset(&mut self);
    /// The motion was interrupted (a gap, a new recording of the same operator): the next sample
    /// initialises the motion state again, but what the predictor has learned about the operator
    /// (if it learns anything) is kept. The default is [`Predictor::reset`].
    fn restart(&mut self) {
        self.reset()
    }
    /// How many times the predictor has (re-)initialised itself (first sample, gap, jump): a
    /// wrapper that keeps history of the predictor uses it to drop history across a restart.
    fn initialisations(&self) -> u64;
}

/// A box of, or a mutable borrow of, a predictor predicts as the predictor does.
macro_rules! forward_predictor {
    ($($pointer:ty),*) => {$(
        impl<P: Predictor + ?Sized> Predictor for $pointer {
            fn name(&self) -> &str {
                (**self).name()
            }
            fn observe(&mut self, sample: &Sample) -> Result<(), FilterError> {
                (**self).observe(sample)
            }
            fn predict(&self, horizon: f64) -> Angles {
                (**self).predict(horizon)
            }
            fn reset(&mut self) {
                (**self).reset()
            }
            fn restart(&mut self) {
                (**self).restart()
            }
            fn initialisations(&self) -> u64 {
                (**self).initialisations()
            }
        }
    )*};
}

forward_predictor!(Box<P>, &mut P);

/// A prediction horizon: a number of frames at a frame rate, or seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Horizon {
    /// `frames` frame periods at `fps` frames per second.
    Frames {
        /// Number of frames ahead.
        frames: u32,
        /// Frame rate, frames per second.
        fps: f64,
    },
    /// A horizon in seconds, for any rate.
    Seconds(f64),
}

impl Horizon {
    /// The thesis's horizon for a latency (Table 1): the latency in whole frames at `fps`
    /// ([`latency_frames`]: 200/400/800 ms at 24 fps → 5/10/20 frames). The Savitzky–Golay
    /// smoother adds its own 2 frames on top ("5+2").
    pub fn from_latency_ms(latency_ms: f64, fps: f64) -> Self {
        Horizon::Frames {
            frames: latency_frames(latency_ms, fps),
            fps,
        }
    }

    /// The horizon in seconds.
    pub fn seconds(&self) -> f64 {
        match *self {
            Horizon::Frames { frames, fps } => frames as f64 / fps,
            Horizon::Seconds(s) => s,
        }
    }
}

/// A latency in whole frames at `fps`, rounded up (thesis Table 1: 4.8, 9.6 and 19.2 frames
/// become 5, 10 and 20): a horizon short of the latency would leave part of it uncompensated.
pub fn latency_frames(latency_ms: f64, fps: f64) -> u32 {
    // The small tolerance keeps an exact multiple (e.g. 250 ms at 24 fps = 6 frames) from
    // rounding up on floating-point noise.
    (latency_ms * fps / 1000.0 - 1e-9).ceil().max(0.0) as u32
}

/// The names of every predictor `build` knows, base predictors first, then their
/// Savitzky–Golay-smoothed compositions.
pub const BASE_NAMES: [&str; 10] = [
    "hold", "lkf", "ukf", "ekf", "cakf", "desp", "adaptive", "imm", "ar", "nn",
];

/// One line of description per base predictor, for `teletwin predict --list`.
pub fn describe(name: &str) -> &'static str {
    match name {
        "hold" => "hold the last sample (no prediction): the baseline",
        "lkf" => "linear Kalman filter, constant velocity, angles measured (thesis 3.3.1)",
        "ukf" => "unscented Kalman filter, stylus position measured via Omni FK (thesis 3.3.2)",
        "ekf" => "extended Kalman filter, same measurement, analytic Jacobian",
        "cakf" => "constant-acceleration Kalman filter (Wiener-process acceleration)",
        "desp" => "double exponential smoothing prediction (LaViola 2003)",
        "adaptive" => "LKF with online choice of velocity damping from recent prediction errors",
        "imm" => {
            "interacting multiple model: stop, constant-velocity and constant-acceleration modes"
        }
        "ar" => "ridge autoregression of the displacement ahead on the last 8, learned from traces",
        "nn" => "the ar model plus a 32-unit hidden layer, learned from traces (candle)",
        _ => "",
    }
}

/// Every predictor name accepted by [`build`]: the base names and `sg-` compositions of each.
pub fn all_names() -> Vec<String> {
    let mut names: Vec<String> = BASE_NAMES.iter().map(|s| s.to_string()).collect();
    names.extend(
        BASE_NAMES
            .iter()
            .filter(|n| **n != "hold")
            .map(|n| format!("sg-{n}")),
    );
    names
}

/// Build a predictor by name from a configuration. `none` is an alias of `hold`; `sg-<name>`
/// wraps `<name>` in the Savitzky–Golay smoother; `slkf` and `sukf` are the thesis's smoothed
/// LKF and UKF.
pub fn build(name: &str, config: &PredictorConfig) -> Result<Box<dyn Predictor>, FilterError> {
    let name = name.trim();
    let name = match name {
        "none" => "hold",
        "slkf" => "sg-lkf",
        "sukf" => "sg-ukf",
        other => other,
    };
    config.validate()?;
    let smooth = |inner: &str| -> Result<Box<dyn Predictor>, FilterError> {
        fn sg<P: Predictor + Clone + 'static>(
            p: P,
            c: &savgol::SavgolConfig,
        ) -> Result<Box<dyn Predictor>, FilterError> {
            Ok(Box::new(savgol::Smoothed::new(p, c)?))
        }
        let (c, r, s) = (config, &config.robust, &config.savgol);
        match inner {
            "lkf" => sg(lkf::Lkf::new(&c.lkf, r), s),
            "ukf" => sg(ukf::Ukf::new(&c.ukf, r)?, s),
            "ekf" => sg(ekf::Ekf::new(&c.ekf, r), s),
            "cakf" => sg(cakf::CaKf::new(&c.cakf, r), s),
            "desp" => sg(desp::Desp::new(&c.desp, r)?, s),
            "adaptive" => sg(adaptive::Adaptive::new(&c.adaptive, r)?, s),
            "imm" => sg(imm::Imm::new(&c.imm, r)?, s),
            "ar" => sg(ar::Ar::new(&c.ar, r)?, s),
            "nn" => sg(nn::Nn::new(&c.nn, r)?, s),
            _ => Err(FilterError::UnknownName(format!("sg-{inner}"))),
        }
    };
    if let Some(inner) = name.strip_prefix("sg-") {
        return smooth(inner);
    }
    Ok(match name {
        "hold" => Box::new(hold::HoldLast::new()),
        "lkf" => Box::new(lkf::Lkf::new(&config.lkf, &config.robust)),
        "ukf" => Box::new(ukf::Ukf::new(&config.ukf, &config.robust)?),
        "ekf" => Box::new(ekf::Ekf::new(&config.ekf, &config.robust)),
        "cakf" => Box::new(cakf::CaKf::new(&config.cakf, &config.robust)),
        "desp" => Box::new(desp::Desp::new(&config.desp, &config.robust)?),
        "adaptive" => Box::new(adaptive::Adaptive::new(&config.adaptive, &config.robust)?),
        "imm" => Box::new(imm::Imm::new(&config.imm, &config.robust)?),
        "ar" => Box::new(ar::Ar::new(&config.ar, &config.robust)?),
        "nn" => Box::new(nn::Nn::new(&config.nn, &config.robust)?),
        other => return Err(FilterError::UnknownName(other.to_string())),
    })
}

/// Parse a comma-separated list of names, expanding `all`.
pub fn parse_names(list: &str) -> Result<Vec<String>, FilterError> {
    let mut out = Vec::new();
    for raw in list.split(',') {
        let n = raw.trim();
        if n.is_empty() {
            continue;
        }
        if n == "all" {
            for a in all_names() {
                if !out.contains(&a) {
                    out.push(a);
                }
            }
        } else {
            // Validate the name against a default configuration.
            build(n, &PredictorConfig::default())?;
            if !out.iter().any(|o| o == n) {
                out.push(n.to_string());
            }
        }
    }
    if out.is_empty() {
        return Err(FilterError::UnknownName(list.to_string()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_table1_horizons() {
        let f = |ms| match Horizon::from_latency_ms(ms, 24.0) {
            Horizon::Frames { frames, .. } => frames,
            Horizon::Seconds(_) => unreachable!(),
        };
        assert_eq!((f(200.0), f(400.0), f(800.0)), (5, 10, 20));
    }

    #[test]
    fn every_name_builds() {
        let c = PredictorConfig::default();
        for n in all_names() {
            let p = build(&n, &c).unwrap();
            assert_eq!(p.name(), n);
        }
        assert!(build("kalman", &c).is_err());
        assert!(build("sg-sg-lkf", &c).is_err());
        assert_eq!(build("slkf", &c).unwrap().name(), "sg-lkf");
    }

    #[test]
    fn predict_before_observe_is_zero_and_reset_forgets() {
        let c = PredictorConfig::default();
        for n in all_names() {
            let mut p = build(&n, &c).unwrap();
            assert_eq!(p.predict(0.2), [0.0; 3], "{n}");
            for k in 0..30 {
                let t = k as f64 / 24.0;
                p.observe(&Sample::new(t, [0.1 * t, 0.2, 0.3])).unwrap();
            }
            assert_ne!(p.predict(0.2), [0.0; 3], "{n}");
            p.reset();
            assert_eq!(p.predict(0.2), [0.0; 3], "{n}");
        }
    }
}
