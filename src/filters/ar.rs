//! A linear autoregressive predictor learned from recorded motion: ridge regression of the
//! displacement a horizon ahead on the last displacements.
//!
//! **Features.** At each frame (the model's rate, 24 fps), for each joint alone, the window of its
//! last [`WINDOW`] displacements xᵢ = θ(t) − θ(t − i·Δ), i = 1…[`WINDOW`] (a third of a second):
//! relative to the current angle, so the model does not depend on where the joint is. The same
//! weights serve every joint (pooled: a head's yaw and a hand's shoulder angle are all "a joint
//! in motion"), which gives it three times the data and keeps it from learning one recording's
//! joint layout.
//!
//! **Targets and horizons.** One weight vector per horizon of k = 1…[`HORIZONS`] frames (up to
//! one second): ŷₖ = wₖ · x estimates θ(t + kΔ) − θ(t). A horizon between two frames interpolates
//! the two neighbouring predictions; one beyond a second takes the one-second one. The predicted
//! displacement is bounded by the speed bound × horizon, as in every predictor.
//!
//! **Training** ([`train`]): for every frame of every segment with a full window and its target in
//! the segment, the normal equations (XᵀX + λ·n·I) wₖ = Xᵀyₖ are accumulated (no design matrix is
//! kept) and solved by Cholesky, λ = [`ArModel::lambda`] scaled by the number of rows. No
//! normalisation is needed: features and targets are angles in the same unit.
//!
//! **The model** is part of the predictor configuration (`[ar]` in the TOML; `teletwin train`
//! writes one), and records a fingerprint of each trace it was trained on, so that an evaluation
//! can tell a held-out score from one on training data ([`ArModel::trained_on_trace`]). Until the
//! window is full (the first third of a second after a start, a gap or a jump) it holds the last
//! sample. Inference is allocation-free: a fixed ring of past angles and fixed-size weights.

use serde::{Deserialize, Serialize};

use super::robust::{self, RobustConfig, Step, Timeline};
use super::{Angles, FilterError, Predictor, Sample};
use crate::text::Invalid;

/// Why a model could not be learned (by [`train`] or [`super::nn::train`]) or read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// Too little gap-free motion to learn from.
    #[error("{rows} training rows are too few (at least {needed} are needed)")]
    TooFewRows {
        /// Rows the traces gave.
        rows: u64,
        /// Rows needed.
        needed: u64,
    },
    /// The ridge system could not be solved.
    #[error("the training data's normal equations are singular")]
    Singular,
    /// The tensor library failed at a stage of training.
    #[error("{stage}: {message}")]
    Tensor {
        /// The stage (`forward`, `AdamW`, ...).
        stage: &'static str,
        /// The library's message.
        message: String,
    },
    /// Training gave a model with values outside their domain (weights that are not finite).
    #[error("the trained model is invalid: {0}")]
    Model(#[from] Invalid),
    /// A shipped model's file did not parse.
    #[error("{file}: {message}")]
    Shipped {
        /// The model file.
        file: &'static str,
        /// The parser's message, bounded.
        message: String,
    },
}

/// Past displacements per joint the model looks at.
pub const WINDOW: usize = 8;
/// Horizons learned, frames (1 … HORIZONS).
pub const HORIZONS: usize = 24;
/// Training traces whose fingerprints a model keeps.
pub const MAX_TRAINED_ON: usize = 8;

/// Learned weights and what they were learned from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArModel {
    /// The frame rate the model was trained at, fps (it expects samples at this rate).
    pub fps: f64,
    /// Ridge penalty per training row.
    pub lambda: f64,
    /// Row k − 1: the weights of the horizon of k frames, over the window's displacements.
    pub weights: [[f64; WINDOW]; HORIZONS],
    /// Fingerprints of the traces trained on ([`fingerprint`]), zeros unused.
    pub trained_on: [u64; MAX_TRAINED_ON],
    /// Training rows (frames × joints).
    pub rows: u64,
}

impl Default for ArModel {
    /// The shipped model (`models/ar.toml`, made by the command in its header), parsed once.
    fn default() -> Self {
        static SHIPPED_MODEL: std::sync::OnceLock<ArModel> = std::sync::OnceLock::new();
        *SHIPPED_MODEL.get_or_init(|| {
            shipped().unwrap_or(ArModel {
                fps: 24.0,
                lambda: 1e-4,
                weights: [[0.0; WINDOW]; HORIZONS],
                trained_on: [0; MAX_TRAINED_ON],
                rows: 0,
            })
        })
    }
}

/// The committed default model.
const SHIPPED: &str = include_str!("../../models/ar.toml");

/// Every field required: parsing the shipped model must not ask [`ArModel::default`] (which is
/// the shipped model) for missing ones.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Complete {
    fps: f64,
    lambda: f64,
    weights: [[f64; WINDOW]; HORIZONS],
    trained_on: [u64; MAX_TRAINED_ON],
    rows: u64,
}

#[derive(Deserialize)]
struct Shipped {
    ar: Complete,
}

/// The shipped model, parsed (a test checks it parses).
pub fn shipped() -> Result<ArModel, TrainError> {
    let c = toml::from_str::<Shipped>(SHIPPED)
        .map_err(|e| TrainError::Shipped {
            file: "models/ar.toml",
            message: crate::text::bounded(&e.to_string()),
        })?
        .ar;
    Ok(ArModel {
        fps: c.fps,
        lambda: c.lambda,
        weights: c.weights,
        trained_on: c.trained_on,
        rows: c.rows,
    })
}

/// A fingerprint of a trace's angles (FNV-1a over their bits, 63 bits so that TOML's integers
/// hold it): which recording a model was trained on, whatever its file is called.
pub fn fingerprint(segments: &[&[Angles]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for seg in segments {
        for q in *seg {
            for v in q {
                for b in v.to_bits().to_le_bytes() {
                    h ^= b as u64;
                    h = h.wrapping_mul(0x0100_0000_01b3);
                }
            }
        }
    }
    (h >> 1).max(1)
}

impl ArModel {
    /// Check its values.
    pub fn validate(&self) -> Result<(), Invalid> {
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(Invalid::new(
                "ar.fps",
                format!("must be > 0 (got {})", self.fps),
            ));
        }
        if !(self.lambda.is_finite() && self.lambda >= 0.0) {
            return Err(Invalid::new(
                "ar.lambda",
                format!("must be >= 0 (got {})", self.lambda),
            ));
        }
        if self.weights.iter().flatten().any(|w| !w.is_finite()) {
            return Err(Invalid::new("ar.weights", "must be finite"));
        }
        Ok(())
    }

    /// Whether the trace with this fingerprint was among the training traces.
    pub fn trained_on_trace(&self, fingerprint: u64) -> bool {
        fingerprint != 0 && self.trained_on.contains(&fingerprint)
    }
}

impl WindowModel for ArModel {
    fn name(&self) -> &'static str {
        "ar"
    }

    fn fps(&self) -> f64 {
        self.fps
    }

    fn ahead(&self, x: &[f64; WINDOW], n: usize) -> f64 {
        self.weights[n - 1]
            .iter()
            .zip(x)
            .map(|(w, xi)| w * xi)
            .sum()
    }

    fn check(&self) -> Result<(), Invalid> {
        self.validate()
    }
}

/// A model that predicts a joint's displacement from its window of past displacements
/// ([`WINDOW`] of them, newest first), for each horizon of 1 … [`HORIZONS`] frames: what the
/// [`Windowed`] predictor runs (the `ar` and `nn` predictors).
pub trait WindowModel: Clone + std::fmt::Debug + Send + 'static {
    /// The predictor's name.
    fn name(&self) -> &'static str;
    /// The frame rate the model expects its samples at.
    fn fps(&self) -> f64;
    /// The displacement `n` frames ahead (1 ≤ n ≤ [`HORIZONS`]).
    fn ahead(&self, x: &[f64; WINDOW], n: usize) -> f64;
    /// The displacements `lo` and `hi` frames ahead (each 0 for no frames), for a model that can
    /// share the work between them.
    fn ahead_pair(&self, x: &[f64; WINDOW], lo: usize, hi: usize) -> (f64, f64) {
        let at = |n: usize| if n == 0 { 0.0 } else { self.ahead(x, n) };
        (at(lo), at(hi))
    }
    /// Check the model's values.
    fn check(&self) -> Result<(), Invalid>;
}

/// The displacement `k` frames ahead (fractional): between two learned horizons, the two
/// neighbouring predictions interpolated; beyond the last, the last.
fn displacement<M: WindowModel>(m: &M, x: &[f64; WINDOW], k: f64) -> f64 {
    let k = k.clamp(0.0, HORIZONS as f64);
    let lo = k.floor() as usize;
    let frac = k - lo as f64;
    if frac == 0.0 {
        return if lo == 0 { 0.0 } else { m.ahead(x, lo) };
    }
    let (a, b) = m.ahead_pair(x, lo, (lo + 1).min(HORIZONS));
    a * (1.0 - frac) + b * frac
}

/// Learn a model at `fps` from `segments` (each a gap-free run of angles at that rate) with the
/// ridge penalty `lambda` per row; `traces` are the training traces' fingerprints (at most
/// [`MAX_TRAINED_ON`] are kept). Fails when there are too few rows or the system is singular.
pub fn train(
    segments: &[&[Angles]],
    fps: f64,
    lambda: f64,
    traces: &[u64],
) -> Result<ArModel, TrainError> {
    use nalgebra::{SMatrix, SVector};
    let mut xtx = SMatrix::<f64, WINDOW, WINDOW>::zeros();
    let mut xty = SMatrix::<f64, WINDOW, HORIZONS>::zeros();
    let mut rows = 0u64;
    for seg in segments {
        let n = seg.len();
        if n <= WINDOW + 1 {
            continue;
        }
        for t in WINDOW..n - 1 {
            for j in 0..3 {
                let x = SVector::<f64, WINDOW>::from_fn(|i, _| seg[t][j] - seg[t - i - 1][j]);
                xtx += x * x.transpose();
                for k in 1..=HORIZONS.min(n - 1 - t) {
                    let y = seg[t + k][j] - seg[t][j];
                    for i in 0..WINDOW {
                        xty[(i, k - 1)] += x[i] * y;
                    }
                }
                rows += 1;
            }
        }
    }
    let needed = (10 * WINDOW) as u64;
    if rows < needed {
        return Err(TrainError::TooFewRows { rows, needed });
    }
    let a = xtx + SMatrix::<f64, WINDOW, WINDOW>::identity() * (lambda * rows as f64);
    let chol = a.cholesky().ok_or(TrainError::Singular)?;
    let w = chol.solve(&xty);
    let mut weights = [[0.0; WINDOW]; HORIZONS];
    for (k, row) in weights.iter_mut().enumerate() {
        for (i, v) in row.iter_mut().enumerate() {
            *v = w[(i, k)];
        }
    }
    let mut trained_on = [0u64; MAX_TRAINED_ON];
    for (slot, f) in trained_on.iter_mut().zip(traces) {
        *slot = *f;
    }
    let m = ArModel {
        fps,
        lambda,
        weights,
        trained_on,
        rows,
    };
    m.validate()?;
    Ok(m)
}

/// A predictor that runs a [`WindowModel`] on each joint's window of past displacements: it
/// holds the last sample until the window is full (after a start, a gap, a jump or samples off
/// the model's rate) and bounds the predicted displacement by the speed bound × horizon.
/// Allocation-free: a fixed ring of past angles.
#[derive(Debug, Clone)]
pub struct Windowed<M: WindowModel> {
    model: M,
    robust: RobustConfig,
    timeline: Timeline,
    /// The last WINDOW + 1 samples' angles, newest at `head`.
    ring: [Angles; WINDOW + 1],
    head: usize,
    filled: usize,
}

/// The autoregressive predictor (see the module docs).
pub type Ar = Windowed<ArModel>;

impl<M: WindowModel> Windowed<M> {
    /// A predictor with `model`.
    pub fn new(model: &M, robust: &RobustConfig) -> Result<Self, FilterError> {
        model.check()?;
        Ok(Windowed {
            model: model.clone(),
            robust: *robust,
            timeline: Timeline::default(),
            ring: [[0.0; 3]; WINDOW + 1],
            head: 0,
            filled: 0,
        })
    }

    fn at(&self, back: usize) -> &Angles {
        &self.ring[(self.head + WINDOW + 1 - back) % (WINDOW + 1)]
    }

    fn push(&mut self, q: &Angles) {
        self.head = (self.head + 1) % (WINDOW + 1);
        self.ring[self.head] = *q;
        self.filled = (self.filled + 1).min(WINDOW + 1);
    }
}

impl<M: WindowModel> Predictor for Windowed<M> {
    fn name(&self) -> &str {
        self.model.name()
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        robust::require_finite(s, self.model.name())?;
        match self.timeline.step(s.t, &self.robust) {
            Step::Init => {
                self.timeline.inits += 1;
                self.filled = 0;
            }
            Step::Advance(dt) => {
                let innov: Angles = std::array::from_fn(|j| s.q[j] - self.at(0)[j]);
                // A jump, or samples at another rate than the model's: start the window again.
                let off_rate = (dt * self.model.fps() - 1.0).abs() > 0.25;
                if robust::is_jump(&innov, &self.robust) || off_rate {
                    self.timeline.inits += 1;
                    self.filled = 0;
                }
            }
        }
        self.push(&s.q);
        Ok(())
    }

    fn predict(&self, horizon: f64) -> Angles {
        if !self.timeline.started() {
            return [0.0; 3];
        }
        let now = *self.at(0);
        if self.filled < WINDOW + 1 {
            return now;
        }
        let h = horizon.max(0.0);
        let bound = self.robust.max_speed() * h;
        let k = h * self.model.fps();
        std::array::from_fn(|j| {
            let x: [f64; WINDOW] = std::array::from_fn(|i| now[j] - self.at(i + 1)[j]);
            now[j] + displacement(&self.model, &x, k).clamp(-bound, bound)
        })
    }

    fn reset(&mut self) {
        self.timeline.reset();
        self.filled = 0;
    }

    fn initialisations(&self) -> u64 {
        self.timeline.inits
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(n: usize, f: f64, phase: f64) -> Vec<Angles> {
        (0..n)
            .map(|k| {
                let t = k as f64 / 24.0;
                [
                    0.5 * (f * t + phase).sin(),
                    0.3 * (0.7 * f * t).cos(),
                    0.2 * (1.3 * f * t + 1.0).sin(),
                ]
            })
            .collect()
    }

    #[test]
    fn the_shipped_model_parses_and_knows_its_training_traces() {
        let m = shipped().unwrap();
        m.validate().unwrap();
        assert!(m.rows > 10_000, "{}", m.rows);
        assert!(m.trained_on.iter().filter(|f| **f != 0).count() >= 1);
        assert!(!m.trained_on_trace(0));
    }

    #[test]
    fn a_model_learns_smooth_motion_and_predicts_it_ahead() {
        let train_on = sine(2000, 2.0, 0.0);
        let m = train(&[&train_on], 24.0, 1e-6, &[7]).unwrap();
        assert!(m.trained_on_trace(7) && !m.trained_on_trace(8));
        // Scored on another stretch of the same kind of motion.
        let test = sine(400, 2.0, 1.3);
        let mut p = Ar::new(&m, &RobustConfig::off()).unwrap();
        let (mut err, mut hold) = (0.0, 0.0);
        for k in 0..390 {
            p.observe(&Sample::new(k as f64 / 24.0, test[k])).unwrap();
            if k > WINDOW {
                let q = p.predict(5.0 / 24.0);
                err += (q[0] - test[k + 5][0]).powi(2);
                hold += (test[k][0] - test[k + 5][0]).powi(2);
            }
        }
        assert!(err < 0.01 * hold, "{err} vs hold {hold}");
    }

    #[test]
    fn too_little_data_and_bad_models_are_refused() {
        assert!(train(&[&sine(10, 1.0, 0.0)], 24.0, 1e-4, &[]).is_err());
        let mut m = ArModel::default();
        m.weights[3][2] = f64::NAN;
        assert!(Ar::new(&m, &RobustConfig::off()).is_err());
    }

    #[test]
    fn it_holds_until_its_window_is_full_and_refuses_non_finite_samples() {
        let mut p = Ar::new(&ArModel::default(), &RobustConfig::default()).unwrap();
        for k in 0..WINDOW {
            p.observe(&Sample::new(k as f64 / 24.0, [k as f64 * 0.01; 3]))
                .unwrap();
            assert_eq!(p.predict(0.5), [k as f64 * 0.01; 3]);
        }
        let e = p.observe(&Sample::new(1.0, [f64::NAN, 0.0, 0.0]));
        assert!(matches!(e, Err(FilterError::NonFinite { .. })));
    }
}
