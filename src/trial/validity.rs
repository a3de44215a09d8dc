//! Is the scripted operator a valid measuring instrument? `teletwin operator check`: the operator
//! does the task over several seeds, its recorded motion is measured like a person's, and the
//! figures are printed beside real human motion's and the published ones, each target saying
//! whether it holds.
//!
//! 1. **Predictability.** The hand's motion in the 0 ms trials (every 10 ms, resampled to the
//!    thesis's 24 fps, each trial a segment) is replayed through `hold`, `lkf` and `sg-lkf` at 200,
//!    400 and 800 ms ([`crate::evaluate`], as `teletwin predict` does): the LKF's SSE relative to
//!    hold-last must fall in the band of real human motion (≤ 0.45 / 0.85 / 1.6), and the
//!    smoothed LKF's SSE per 340 frames within 3× of the thesis's person's (Table 3: 5 769 /
//!    17 312 / 49 179). The same is computed on the shared human recordings given.
//! 2. **Speed.** The 0 ms completion time must be the thesis's person's 2.85 s ± 15 %.
//! 3. **Delay.** Without prediction, the completion time must grow with latency at least as the
//!    thesis's did (+9 / +18 / +36 % at 200 / 400 / 800 ms, Table 2) and at most as MacKenzie &
//!    Ware's model gives. Their model is MT = a + (b + c·lag)·ID (CHI 1993); they measured
//!    movement time +64 % at 225 ms of lag. We take that growth as the slope's: c = b·0.64/0.225 s,
//!    which neglects their intercept and so bounds the growth from above; with the fitted a and b
//!    the bound at lag L for the task's index of difficulty ID is c·L·ID / (a + b·ID). The ID used
//!    is the mean over the task's strokes of log2(1 + A/W), A a stroke's amplitude in the hand's
//!    joint space and W twice its goal's tolerance.
//! 4. **Kinematics**, not a target: the operator's movements measured by
//!    [`crate::human::fit::measure`], to read beside the person's.

use crate::evaluate::{self, Score};
use crate::filters::PredictorConfig;
use crate::human::fit::{self, Kinematics, MeasureConfig};
use crate::human::operator::{target_width, Goal, OperatorConfig, Timing, FITTED};
use crate::sim::{Model, Scene};
use crate::trace::{Segment, Trace, TraceFormat, TraceSample};

use super::{sweep, thesis, SweepSpec, TrialConfig, TrialError};

/// The latencies the check uses, ms.
pub const LATENCIES_MS: [f64; 3] = [200.0, 400.0, 800.0];
/// The human band of the LKF's SSE relative to hold-last's, per latency.
pub const LKF_VS_HOLD_MAX: [f64; 3] = [0.45, 0.85, 1.6];
/// The thesis's smoothed-LKF SSE per 340 frames (Table 3).
pub const THESIS_SG_LKF_SSE: [f64; 3] = [5769.0, 17312.0, 49179.0];
/// The thesis's no-prediction growth of completion time (Table 2), relative.
pub const THESIS_GROWTH: [f64; 3] = [258.0 / 2850.0, 501.0 / 2850.0, 1026.0 / 2850.0];
/// MacKenzie & Ware's movement-time growth at 225 ms of lag (CHI 1993).
pub const MW_GROWTH_AT_225_MS: f64 = 0.64;

/// How motion scores on predictability.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Predictability {
    /// Whose motion.
    pub name: String,
    /// Frames at 24 fps.
    pub frames: usize,
    /// The LKF's SSE over hold-last's, per latency of [`LATENCIES_MS`].
    pub lkf_vs_hold: [f64; 3],
    /// The smoothed LKF's SSE per 340 frames, degree², per latency.
    pub sg_lkf_sse_340: [f64; 3],
}

/// Score `trace` (any rate: it is resampled to 24 fps) as [`Predictability`].
pub fn predictability(name: &str, trace: &Trace) -> Result<Predictability, TrialError> {
    let tr = trace
        .resample(24.0)
        .map_err(|e| TrialError::Check(e.to_string()))?;
    let names = ["hold".to_string(), "lkf".into(), "sg-lkf".into()];
    let e = evaluate::evaluate(
        &tr,
        name,
        &names,
        &PredictorConfig::default(),
        &LATENCIES_MS,
        24.0,
    )?;
    let find = |f: &str, l: f64| -> Option<&Score> {
        e.scores.iter().find(|s| s.filter == f && s.latency_ms == l)
    };
    let mut out = Predictability {
        name: name.into(),
        frames: tr.len(),
        lkf_vs_hold: [f64::NAN; 3],
        sg_lkf_sse_340: [f64::NAN; 3],
    };
    for (i, l) in LATENCIES_MS.iter().enumerate() {
        out.lkf_vs_hold[i] = find("lkf", *l).and_then(|s| s.vs_hold).unwrap_or(f64::NAN);
        out.sg_lkf_sse_340[i] = find("sg-lkf", *l).map_or(f64::NAN, |s| s.sse_per_340_deg2);
    }
    Ok(out)
}

/// A validity target and whether it holds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Target {
    /// What is checked.
    pub name: String,
    /// The operator's value.
    pub value: f64,
    /// Lowest allowed.
    pub min: f64,
    /// Highest allowed.
    pub max: f64,
}

impl Target {
    /// Whether the value is in range.
    pub fn holds(&self) -> bool {
        self.value >= self.min && self.value <= self.max
    }
}

/// What the check measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Validity {
    /// Seeds run.
    pub seeds: Vec<u64>,
    /// The operator's predictability.
    pub operator: Predictability,
    /// The human recordings' predictability.
    pub humans: Vec<Predictability>,
    /// Mean 0 ms completion time, seconds, and its standard deviation.
    pub completion_0_s: (f64, f64),
    /// Mean completion time without prediction per latency of [`LATENCIES_MS`], seconds.
    pub completion_hold_s: [f64; 3],
    /// The task's index of difficulty used for the MacKenzie & Ware bound, bits.
    pub task_id_bits: f64,
    /// The bound's growth per latency, relative.
    pub mw_growth: [f64; 3],
    /// The operator's kinematics (0 ms trials).
    pub kinematics: Kinematics,
    /// Every target.
    pub targets: Vec<Target>,
}

/// The mean index of difficulty of the task's strokes (see the module docs).
pub fn task_id_bits(
    scene: &Scene,
    model: &Model,
    config: &OperatorConfig,
) -> Result<f64, TrialError> {
    let goals =
        crate::human::task::task_goals(scene, model).map_err(|e| TrialError::Session(e.into()))?;
    let m = &scene.view_mapping();
    let home = crate::sim::drive::Drive::new(scene, model)
        .map_err(|e| TrialError::Session(crate::human::task::TaskError::from(e).into()))?
        .home_view();
    let mut at = m.hand_for(&home);
    let mut ids = Vec::new();
    for g in &goals {
        let (target, tol) = match g {
            Goal::Via(q) => (*q, config.coarse_tolerance_rad),
            Goal::Reach(q, accuracy) => (*q, config.tolerance(*accuracy)),
            Goal::Grip(_) => continue,
        };
        let to = m.hand_for(&target);
        let a = (0..3).map(|i| (to[i] - at[i]).powi(2)).sum::<f64>().sqrt();
        ids.push((1.0 + a / target_width(m, tol)).log2());
        at = to;
    }
    Ok(ids.iter().sum::<f64>() / ids.len().max(1) as f64)
}

/// Run the check: `base`'s operator over `seeds`, on `threads` threads; `humans` are (name,
/// trace) pairs of real motion to print beside it.
pub fn check(
    scene: &Scene,
    model: &Model,
    base: &TrialConfig,
    seeds: &[u64],
    threads: usize,
    humans: &[(String, Trace)],
) -> Result<Validity, TrialError> {
    let first = *seeds
        .first()
        .ok_or_else(|| TrialError::Check("no seeds".into()))?;
    if seeds.windows(2).any(|w| w[1] != w[0] + 1) {
        return Err(TrialError::Check("the seeds must be consecutive".into()));
    }
    let mut latencies = vec![0.0];
    latencies.extend(LATENCIES_MS);
    let spec = SweepSpec {
        realities: Vec::new(),
        displays: vec![crate::session::ghost::Display::Video],
        filters: vec!["hold".into()],
        latencies_ms: latencies.clone(),
        repeats: seeds.len(),
        seed: first,
        threads,
        shard: None,
        progress: false,
        rrd_dir: None,
    };
    let (rows, runs) = sweep(scene, model, base, &spec)?;
    // The operator's motion at 0 ms: each trial a segment.
    let segments: Vec<Segment> = runs
        .iter()
        .filter(|r| r.latency_ms == 0.0)
        .map(|r| Segment {
            samples: r
                .result
                .hand
                .iter()
                .map(|(t, q)| TraceSample {
                    t: *t,
                    q: *q,
                    stylus: None,
                    buttons: None,
                })
                .collect(),
        })
        .collect();
    let motion = Trace {
        path: "scripted operator".into(),
        format: TraceFormat::Csv,
        segments,
        gaps: 0,
        dropped: 0,
    };
    let operator = predictability("scripted operator", &motion)?;
    let kinematics = fit::measure(
        &motion
            .resample(100.0)
            .map_err(|e| TrialError::Check(e.to_string()))?,
        &MeasureConfig::default(),
    );
    let mut human_scores = Vec::new();
    for (name, t) in humans {
        human_scores.push(predictability(name, t)?);
    }
    // The sweep's own summary: mean and spread of the finished trials, seconds.
    let completion = |l: f64| {
        rows.iter()
            .find(|r| r.latency_ms == l)
            .map_or((f64::NAN, f64::NAN), |r| {
                (r.completion_ms_mean / 1e3, r.completion_ms_sd / 1e3)
            })
    };
    let c0 = completion(0.0);
    let hold = LATENCIES_MS.map(|l| completion(l).0);
    let cfg = &base.operator;
    let id = task_id_bits(scene, model, cfg)?;
    // The bound is the human's: the operator's Fitts' law, or the fitted one for a model timed
    // otherwise.
    let (a, b) = match cfg.timing {
        Timing::Fitts => (cfg.fitts_a_s, cfg.fitts_b_s_per_bit),
        Timing::ConstantSpeed => (FITTED.fitts_a_s, FITTED.fitts_b_s_per_bit),
    };
    let mw = LATENCIES_MS.map(|l| {
        let c = b * MW_GROWTH_AT_225_MS / 0.225;
        c * (l / 1000.0) * id / (a + b * id)
    });
    let mut targets = Vec::new();
    for i in 0..3 {
        let l = LATENCIES_MS[i];
        targets.push(Target {
            name: format!("LKF / hold-last SSE at {l} ms"),
            value: operator.lkf_vs_hold[i],
            min: 0.0,
            max: LKF_VS_HOLD_MAX[i],
        });
    }
    for i in 0..3 {
        let l = LATENCIES_MS[i];
        let t = THESIS_SG_LKF_SSE[i];
        targets.push(Target {
            name: format!("sg-lkf SSE per 340 frames at {l} ms (thesis {t:.0})"),
            value: operator.sg_lkf_sse_340[i],
            min: t / 3.0,
            max: t * 3.0,
        });
    }
    targets.push(Target {
        name: format!(
            "0 ms completion time, s (thesis {:.2})",
            thesis::STANDARD_MS / 1e3
        ),
        value: c0.0,
        min: 0.85 * thesis::STANDARD_MS / 1e3,
        max: 1.15 * thesis::STANDARD_MS / 1e3,
    });
    for i in 0..3 {
        let l = LATENCIES_MS[i];
        targets.push(Target {
            name: format!("completion growth without prediction at {l} ms"),
            value: hold[i] / c0.0 - 1.0,
            min: THESIS_GROWTH[i],
            max: mw[i],
        });
    }
    Ok(Validity {
        seeds: seeds.to_vec(),
        operator,
        humans: human_scores,
        completion_0_s: c0,
        completion_hold_s: hold,
        task_id_bits: id,
        mw_growth: mw,
        kinematics,
        targets,
    })
}

impl std::fmt::Display for Validity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "Predictability (LKF SSE / hold-last SSE, and smoothed-LKF SSE per 340 frames, at 200 / 400 / 800 ms):\n"
        )?;
        writeln!(
            f,
            "| motion | frames | LKF / hold | sg-lkf SSE per 340 frames |\n|---|---:|---|---|"
        )?;
        for p in std::iter::once(&self.operator).chain(&self.humans) {
            writeln!(
                f,
                "| {} | {} | {:.2} / {:.2} / {:.2} | {:.0} / {:.0} / {:.0} |",
                p.name,
                p.frames,
                p.lkf_vs_hold[0],
                p.lkf_vs_hold[1],
                p.lkf_vs_hold[2],
                p.sg_lkf_sse_340[0],
                p.sg_lkf_sse_340[1],
                p.sg_lkf_sse_340[2]
            )?;
        }
        writeln!(
            f,
            "| thesis's person on the Omni (Table 3) | 340 | – | {:.0} / {:.0} / {:.0} |\n",
            THESIS_SG_LKF_SSE[0], THESIS_SG_LKF_SSE[1], THESIS_SG_LKF_SSE[2]
        )?;
        writeln!(
            f,
            "Completion time without prediction: {:.2} s ± {:.2} at 0 ms; {:.2} / {:.2} / {:.2} s at 200 / 400 / 800 ms (thesis: 2.85; 3.11 / 3.35 / 3.88 s). MacKenzie & Ware bound for the task's ID {:.2} bits: +{:.0} / +{:.0} / +{:.0} %.\n",
            self.completion_0_s.0,
            self.completion_0_s.1,
            self.completion_hold_s[0],
            self.completion_hold_s[1],
            self.completion_hold_s[2],
            self.task_id_bits,
            100.0 * self.mw_growth[0],
            100.0 * self.mw_growth[1],
            100.0 * self.mw_growth[2]
        )?;
        writeln!(
            f,
            "The operator's kinematics (0 ms trials): {}",
            self.kinematics
        )?;
        writeln!(f, "| target | value | range | holds |\n|---|---:|---|---|")?;
        for t in &self.targets {
            writeln!(
                f,
                "| {} | {:.3} | {:.3} – {:.3} | {} |",
                t.name,
                t.value,
                t.min,
                t.max,
                if t.holds() { "yes" } else { "**no**" }
            )?;
        }
        let held = self.targets.iter().filter(|t| t.holds()).count();
        write!(
            f,
            "{held} of {} targets hold (seeds {}–{})",
            self.targets.len(),
            self.seeds.first().copied().unwrap_or(0),
            self.seeds.last().copied().unwrap_or(0)
        )
    }
}
