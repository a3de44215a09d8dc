//! A small neural network learned from recorded motion: the `ar` predictor's linear map plus a
//! hidden layer that learns what is not linear in it (a movement decelerating into its target,
//! a head turning back).
//!
//! **Inputs and outputs** are the `ar` predictor's ([`super::ar`]): for each joint alone, its last
//! [`WINDOW`] displacements x (pooled over joints), and its displacement 1 … [`HORIZONS`] frames
//! ahead. Inputs are divided by one scale (the training inputs' RMS), each output by its own
//! (that horizon's RMS displacement), so that every horizon counts alike in training.
//!
//! **The network** (normalised units, `u = x / in_scale`):
//!
//! ```text
//! h = tanh(W1 u + b1)                 (HIDDEN units)
//! y_k = out_scale_k · (L_k · u + W2_k · h + b2_k)       k = 1 … HORIZONS
//! ```
//!
//! The linear skip `L` starts at the ridge solution of the same data ([`super::ar::train`]) and
//! `W2` at zero, so training starts from the `ar` model and the hidden layer learns a correction;
//! a network that learns nothing is the `ar` model.
//!
//! **Training** ([`train`]) uses candle (`candle-core`, `candle-nn`): mean squared error in
//! normalised units, AdamW, mini-batches of [`BATCH`] rows drawn by a seeded generator, so the
//! same traces give the same model. The weights are then copied out into fixed arrays:
//! inference here is plain `f64` arithmetic, allocation-free, about 2 × (8·32 + 32 + 8) + 32
//! multiply-adds per joint and horizon pair.
//!
//! **The model** is part of the predictor configuration (`[nn]`), shipped as `models/nn.toml`
//! with the command that made it and the fingerprints of its training traces, like `ar`'s.

use serde::{Deserialize, Serialize};

use super::ar::{self, TrainError, WindowModel, Windowed, HORIZONS, MAX_TRAINED_ON, WINDOW};
use super::Angles;
use crate::text::Invalid;

/// Hidden units.
pub const HIDDEN: usize = 32;
/// Rows per training step.
pub const BATCH: usize = 512;

/// The network's weights and what they were learned from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NnModel {
    /// The frame rate the model was trained at, fps.
    pub fps: f64,
    /// Inputs are divided by this.
    pub in_scale: f64,
    /// Output k − 1 is multiplied by this.
    pub out_scale: [f64; HORIZONS],
    /// Hidden layer: row i the weights of unit i over the window.
    pub w1: [[f64; WINDOW]; HIDDEN],
    /// Hidden layer biases.
    pub b1: [f64; HIDDEN],
    /// Output layer: row k − 1 over the hidden units.
    pub w2: [[f64; HIDDEN]; HORIZONS],
    /// The linear skip: row k − 1 over the window.
    pub skip: [[f64; WINDOW]; HORIZONS],
    /// Output biases.
    pub b2: [f64; HORIZONS],
    /// Fingerprints of the traces trained on ([`ar::fingerprint`]), zeros unused.
    pub trained_on: [u64; MAX_TRAINED_ON],
    /// Training rows (frames × joints).
    pub rows: u64,
    /// Training steps taken.
    pub steps: u64,
}

impl Default for NnModel {
    /// The shipped model (`models/nn.toml`), parsed once; a zero network (holds) if it would not
    /// parse (a test checks that it does).
    fn default() -> Self {
        static SHIPPED_MODEL: std::sync::OnceLock<NnModel> = std::sync::OnceLock::new();
        *SHIPPED_MODEL.get_or_init(|| shipped().unwrap_or_else(|_| NnModel::zero(24.0)))
    }
}

/// The committed default model.
const SHIPPED: &str = include_str!("../../models/nn.toml");

#[derive(Deserialize)]
struct Shipped {
    nn: NnModel,
}

/// The shipped model, parsed.
pub fn shipped() -> Result<NnModel, TrainError> {
    toml::from_str::<Shipped>(SHIPPED)
        .map(|s| s.nn)
        .map_err(|e| TrainError::Shipped {
            file: "models/nn.toml",
            message: crate::text::bounded(&e.to_string()),
        })
}

impl NnModel {
    /// A network that predicts no motion.
    pub fn zero(fps: f64) -> Self {
        NnModel {
            fps,
            in_scale: 1.0,
            out_scale: [1.0; HORIZONS],
            w1: [[0.0; WINDOW]; HIDDEN],
            b1: [0.0; HIDDEN],
            w2: [[0.0; HIDDEN]; HORIZONS],
            skip: [[0.0; WINDOW]; HORIZONS],
            b2: [0.0; HORIZONS],
            trained_on: [0; MAX_TRAINED_ON],
            rows: 0,
            steps: 0,
        }
    }

    /// Check its values.
    pub fn validate(&self) -> Result<(), Invalid> {
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(Invalid::new(
                "nn.fps",
                format!("must be > 0 (got {})", self.fps),
            ));
        }
        if !(self.in_scale.is_finite() && self.in_scale > 0.0)
            || self.out_scale.iter().any(|s| !(s.is_finite() && *s > 0.0))
        {
            return Err(Invalid::new(
                "nn.in_scale and nn.out_scale",
                "must be finite and > 0",
            ));
        }
        let weights = self
            .w1
            .iter()
            .flatten()
            .chain(&self.b1)
            .chain(self.w2.iter().flatten())
            .chain(self.skip.iter().flatten())
            .chain(&self.b2);
        if weights.clone().any(|w| !w.is_finite()) {
            return Err(Invalid::new("nn weights", "must be finite"));
        }
        Ok(())
    }

    /// Whether the trace with this fingerprint was among the training traces.
    pub fn trained_on_trace(&self, fingerprint: u64) -> bool {
        fingerprint != 0 && self.trained_on.contains(&fingerprint)
    }

    fn normalised(&self, x: &[f64; WINDOW]) -> [f64; WINDOW] {
        std::array::from_fn(|i| x[i] / self.in_scale)
    }

    /// The displacement `n` frames ahead from the normalised window and its hidden layer.
    fn output(&self, u: &[f64; WINDOW], h: &[f64; HIDDEN], n: usize) -> f64 {
        let k = n - 1;
        let lin: f64 = self.skip[k].iter().zip(u).map(|(w, x)| w * x).sum();
        let hid: f64 = self.w2[k].iter().zip(h).map(|(w, x)| w * x).sum();
        self.out_scale[k] * (lin + hid + self.b2[k])
    }

    fn hidden(&self, u: &[f64; WINDOW]) -> [f64; HIDDEN] {
        std::array::from_fn(|i| {
            let z: f64 = self.w1[i].iter().zip(u).map(|(w, x)| w * x).sum();
            (z + self.b1[i]).tanh()
        })
    }
}

impl WindowModel for NnModel {
    fn name(&self) -> &'static str {
        "nn"
    }

    fn fps(&self) -> f64 {
        self.fps
    }

    fn ahead(&self, x: &[f64; WINDOW], n: usize) -> f64 {
        let u = self.normalised(x);
        self.output(&u, &self.hidden(&u), n)
    }

    /// One hidden layer for both horizons.
    fn ahead_pair(&self, x: &[f64; WINDOW], lo: usize, hi: usize) -> (f64, f64) {
        let u = self.normalised(x);
        let h = self.hidden(&u);
        let at = |n: usize| if n == 0 { 0.0 } else { self.output(&u, &h, n) };
        (at(lo), at(hi))
    }

    fn check(&self) -> Result<(), Invalid> {
        self.validate()
    }
}

/// The neural-network predictor: a [`Windowed`] predictor over an [`NnModel`].
pub type Nn = Windowed<NnModel>;

/// How [`train`] trains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainConfig {
    /// Training steps (mini-batches).
    pub steps: usize,
    /// AdamW's learning rate.
    pub learning_rate: f64,
    /// AdamW's weight decay.
    pub weight_decay: f64,
    /// Seed of the initial hidden weights and the batches.
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            steps: 20_000,
            learning_rate: 2e-3,
            weight_decay: 1e-4,
            seed: 1,
        }
    }
}

/// Learn a network at `fps` from `segments` (gap-free runs of angles at that rate); `traces`
/// are the training traces' fingerprints. Rows are the frames with a full window and all
/// [`HORIZONS`] targets in their segment.
pub fn train(
    segments: &[&[Angles]],
    fps: f64,
    traces: &[u64],
    config: &TrainConfig,
) -> Result<NnModel, TrainError> {
    use candle_core::{DType, Device, Tensor, Var};
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};

    let mut xs: Vec<[f64; WINDOW]> = Vec::new();
    let mut ys: Vec<[f64; HORIZONS]> = Vec::new();
    for seg in segments {
        let n = seg.len();
        if n <= WINDOW + HORIZONS {
            continue;
        }
        for t in WINDOW..n - HORIZONS {
            for j in 0..3 {
                xs.push(std::array::from_fn(|i| seg[t][j] - seg[t - i - 1][j]));
                ys.push(std::array::from_fn(|k| seg[t + k + 1][j] - seg[t][j]));
            }
        }
    }
    let rows = xs.len();
    if rows < 20 * BATCH {
        return Err(TrainError::TooFewRows {
            rows: rows as u64,
            needed: (20 * BATCH) as u64,
        });
    }
    let rms = |v: &mut dyn Iterator<Item = f64>| {
        let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
        (s / n.max(1) as f64).sqrt().max(1e-9)
    };
    let in_scale = rms(&mut xs.iter().flatten().copied());
    let out_scale: [f64; HORIZONS] = std::array::from_fn(|k| rms(&mut ys.iter().map(|y| y[k])));
    // The linear skip starts at the ridge solution, in normalised units.
    let linear = ar::train(segments, fps, 1e-4, traces)?;
    let e = |stage: &'static str| {
        move |err: candle_core::Error| TrainError::Tensor {
            stage,
            message: err.to_string(),
        }
    };
    let dev = Device::Cpu;
    let mut rng = crate::rng::SplitMix::new(config.seed);
    let flat = |v: &[f32], r: usize, c: usize| Tensor::from_vec(v.to_vec(), (r, c), &dev);
    let w1_init: Vec<f32> = (0..WINDOW * HIDDEN)
        .map(|_| ((rng.uniform() * 2.0 - 1.0) / (WINDOW as f64).sqrt()) as f32)
        .collect();
    let skip_init: Vec<f32> = (0..WINDOW * HORIZONS)
        .map(|idx| {
            let (i, k) = (idx / HORIZONS, idx % HORIZONS);
            (linear.weights[k][i] * in_scale / out_scale[k]) as f32
        })
        .collect();
    let var = |t: candle_core::Result<Tensor>| Var::from_tensor(&t?);
    let w1 = var(flat(&w1_init, WINDOW, HIDDEN)).map_err(e("w1"))?;
    let b1 = Var::zeros((1, HIDDEN), DType::F32, &dev).map_err(e("b1"))?;
    let w2 = Var::zeros((HIDDEN, HORIZONS), DType::F32, &dev).map_err(e("w2"))?;
    let skip = var(flat(&skip_init, WINDOW, HORIZONS)).map_err(e("skip"))?;
    let b2 = Var::zeros((1, HORIZONS), DType::F32, &dev).map_err(e("b2"))?;
    let params = ParamsAdamW {
        lr: config.learning_rate,
        weight_decay: config.weight_decay,
        ..Default::default()
    };
    let vars = vec![w1.clone(), b1.clone(), w2.clone(), skip.clone(), b2.clone()];
    let mut opt = AdamW::new(vars, params).map_err(e("AdamW"))?;
    let forward = |u: &Tensor| -> candle_core::Result<Tensor> {
        let h = u
            .matmul(w1.as_tensor())?
            .broadcast_add(b1.as_tensor())?
            .tanh()?;
        h.matmul(w2.as_tensor())?
            .add(&u.matmul(skip.as_tensor())?)?
            .broadcast_add(b2.as_tensor())
    };
    let mut bx = vec![0f32; BATCH * WINDOW];
    let mut by = vec![0f32; BATCH * HORIZONS];
    for _ in 0..config.steps {
        for b in 0..BATCH {
            let r = (rng.next_u64() % rows as u64) as usize;
            for i in 0..WINDOW {
                bx[b * WINDOW + i] = (xs[r][i] / in_scale) as f32;
            }
            for k in 0..HORIZONS {
                by[b * HORIZONS + k] = (ys[r][k] / out_scale[k]) as f32;
            }
        }
        let u = flat(&bx, BATCH, WINDOW).map_err(e("batch"))?;
        let y = flat(&by, BATCH, HORIZONS).map_err(e("batch"))?;
        let loss = forward(&u)
            .and_then(|p| p.sub(&y)?.sqr()?.mean_all())
            .map_err(e("forward"))?;
        opt.backward_step(&loss).map_err(e("backward"))?;
    }
    let read = |v: &Var| -> Result<Vec<f32>, TrainError> {
        v.as_tensor()
            .flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(e("reading weights"))
    };
    let (w1v, b1v, w2v, skv, b2v) = (read(&w1)?, read(&b1)?, read(&w2)?, read(&skip)?, read(&b2)?);
    let mut trained_on = [0u64; MAX_TRAINED_ON];
    for (slot, f) in trained_on.iter_mut().zip(traces) {
        *slot = *f;
    }
    let m = NnModel {
        fps,
        in_scale,
        out_scale,
        // Tensors are (in, out), row-major.
        w1: std::array::from_fn(|u| std::array::from_fn(|i| w1v[i * HIDDEN + u] as f64)),
        b1: std::array::from_fn(|u| b1v[u] as f64),
        w2: std::array::from_fn(|k| std::array::from_fn(|u| w2v[u * HORIZONS + k] as f64)),
        skip: std::array::from_fn(|k| std::array::from_fn(|i| skv[i * HORIZONS + k] as f64)),
        b2: std::array::from_fn(|k| b2v[k] as f64),
        trained_on,
        rows: rows as u64,
        steps: config.steps as u64,
    };
    m.validate()?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::super::robust::RobustConfig;
    use super::super::{FilterError, Predictor, Sample};
    use super::*;

    /// Motion with a non-linear structure: moves that decelerate into rests of random length.
    fn reaches(n: usize, seed: u64) -> Vec<Angles> {
        let mut rng = crate::rng::SplitMix::new(seed);
        let mut q = [0.0f64; 3];
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let target: Angles = std::array::from_fn(|_| rng.uniform() - 0.5);
            let frames = 8 + (rng.next_u64() % 12) as usize;
            let start = q;
            for f in 1..=frames {
                let s = f as f64 / frames as f64;
                let ease = 1.0 - (1.0 - s).powi(3);
                q = std::array::from_fn(|j| start[j] + (target[j] - start[j]) * ease);
                out.push(q);
            }
            for _ in 0..(rng.next_u64() % 10) {
                out.push(q);
            }
        }
        out.truncate(n);
        out
    }

    fn score(p: &mut dyn Predictor, test: &[Angles], ahead: usize) -> (f64, f64) {
        let (mut err, mut hold) = (0.0, 0.0);
        for k in 0..test.len() - ahead {
            p.observe(&Sample::new(k as f64 / 24.0, test[k])).unwrap();
            if k > WINDOW {
                let q = p.predict(ahead as f64 / 24.0);
                for j in 0..3 {
                    err += (q[j] - test[k + ahead][j]).powi(2);
                    hold += (test[k][j] - test[k + ahead][j]).powi(2);
                }
            }
        }
        (err, hold)
    }

    #[test]
    fn the_network_learns_what_the_linear_model_cannot() {
        let data = reaches(20_000, 1);
        let cfg = TrainConfig {
            steps: 1500,
            ..Default::default()
        };
        let nn = train(&[&data], 24.0, &[3], &cfg).unwrap();
        assert!(nn.trained_on_trace(3) && !nn.trained_on_trace(4));
        let lin = ar::train(&[&data], 24.0, 1e-4, &[3]).unwrap();
        let test = reaches(3000, 2);
        let r = RobustConfig::off();
        let (e_nn, hold) = score(&mut Nn::new(&nn, &r).unwrap(), &test, 6);
        let (e_ar, _) = score(&mut ar::Ar::new(&lin, &r).unwrap(), &test, 6);
        println!("held-out SSE at 6 frames: nn {e_nn:.3}, ar {e_ar:.3}, hold {hold:.3}");
        // Measured: 0.93 of ar's error after 1 500 steps.
        assert!(e_nn < 0.96 * e_ar, "nn {e_nn} vs ar {e_ar}");
        assert!(e_ar < hold);
    }

    #[test]
    fn the_shipped_model_parses_and_bad_models_are_refused() {
        let m = shipped().unwrap();
        m.validate().unwrap();
        assert!(m.rows > 10_000 && m.trained_on.iter().any(|f| *f != 0));
        let mut bad = m;
        bad.w2[3][1] = f64::NAN;
        assert!(Nn::new(&bad, &RobustConfig::off()).is_err());
        bad = m;
        bad.in_scale = 0.0;
        assert!(bad.validate().is_err());
        assert!(train(&[&reaches(100, 1)], 24.0, &[], &TrainConfig::default()).is_err());
        let mut p = Nn::new(&m, &RobustConfig::default()).unwrap();
        let e = p.observe(&Sample::new(0.0, [f64::NAN, 0.0, 0.0]));
        assert!(matches!(e, Err(FilterError::NonFinite { .. })));
    }

    #[test]
    fn a_zero_network_holds() {
        let mut p = Nn::new(&NnModel::zero(24.0), &RobustConfig::off()).unwrap();
        for k in 0..20 {
            p.observe(&Sample::new(k as f64 / 24.0, [k as f64 * 0.01; 3]))
                .unwrap();
        }
        assert_eq!(p.predict(0.3), [0.19; 3]);
    }
}
