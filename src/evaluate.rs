//! Evaluating predictors on recorded traces: the thesis's Tables 3 and 4.
//!
//! For a latency L, the horizon is L in whole frames at the trace's frame rate
//! ([`Horizon::from_latency_ms`]): 200/400/800 ms at 24 fps → 5/10/20 frames (the `sg-`
//! predictors reach 2 frames further for their smoother, the thesis's "+2"). Each segment of the
//! resampled trace is replayed from a fresh predictor: after observing frame k, the predictor is
//! asked for the angles L frames ahead, and the prediction is compared with the true angles of
//! frame k + L, the instant it predicts. Frames whose target lies beyond their segment are not
//! scored, so every predictor is scored on the same frames. Between segments a predictor is
//! restarted ([`crate::filters::Predictor::restart`]): its motion state starts afresh, while what
//! it learned of the operator stays, as it would in a live session after a dropout.
//!
//! - **SSE** (thesis Table 3): Σ over scored frames of Σ over the three angles of
//!   (predicted − true)², in degree²;
//! - **RMSE**: √(SSE / (3·frames)), degrees per angle;
//! - **p95**: the 95th percentile of |predicted − true| over all angles and frames, degrees;
//! - **compute** (thesis Table 4): wall time of all `observe` and `predict` calls over the trace,
//!   and per frame.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::time::Instant;

use serde::Serialize;

use crate::filters::{self, Angles, FilterError, Horizon, PredictorConfig};
pub use crate::plot::Series;
use crate::trace::Trace;

/// Scores of one predictor at one latency on one trace (or on several, combined).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Score {
    /// Trace name (file stem, or `all` for the combination).
    pub trace: String,
    /// Predictor name.
    pub filter: String,
    /// Latency compensated, milliseconds.
    pub latency_ms: f64,
    /// Horizon in frames (the `sg-` smoother reaches 2 further).
    pub horizon_frames: u32,
    /// Frame rate, frames per second.
    pub fps: f64,
    /// Frames scored.
    pub frames: usize,
    /// Sum of squared errors, degree² (thesis Table 3).
    pub sse_deg2: f64,
    /// SSE scaled to the thesis's 340 frames, degree².
    pub sse_per_340_deg2: f64,
    /// Root-mean-square error per angle, degrees.
    pub rmse_deg: f64,
    /// 95th percentile of the absolute angle error, degrees.
    pub p95_deg: f64,
    /// SSE relative to hold-last's on the same frames (below 1: the predictor helps).
    pub vs_hold: Option<f64>,
    /// Samples a filter could not take (a covariance lost positive definiteness): the filter
    /// restarts at that sample, and it is counted here.
    pub faults: usize,
    /// Wall time of all observe + predict calls, milliseconds (thesis Table 4).
    pub compute_ms: f64,
    /// Wall time per frame, microseconds.
    pub compute_us_per_frame: f64,
}

/// The evaluation of several predictors at several latencies on one trace.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// Trace name.
    pub trace: String,
    /// One score per latency × predictor.
    pub scores: Vec<Score>,
    /// One series per latency.
    pub series: Vec<Series>,
    /// Absolute errors (degrees) per latency × predictor, for combining percentiles.
    errors: Vec<Vec<f64>>,
}

/// Evaluate `names` at `latencies_ms` on `trace`, which must already be resampled to `fps`.
pub fn evaluate(
    trace: &Trace,
    name: &str,
    names: &[String],
    config: &PredictorConfig,
    latencies_ms: &[f64],
    fps: f64,
) -> Result<Evaluation, FilterError> {
    let mut scores = Vec::new();
    let mut series = Vec::new();
    let mut errors = Vec::new();
    for &lat in latencies_ms {
        let horizon = Horizon::from_latency_ms(lat, fps);
        let h = horizon.seconds();
        let l = filters::latency_frames(lat, fps) as usize;
        let mut s = Series {
            latency_ms: lat,
            ..Default::default()
        };
        for (si, seg) in trace.segments.iter().enumerate() {
            let n = seg.samples.len();
            for k in 0..n.saturating_sub(l) {
                s.segment.push(si);
                s.t.push(seg.samples[k + l].t);
                s.truth.push(seg.samples[k + l].q);
            }
        }
        let first_score = scores.len();
        for n in names {
            let mut p = filters::build(n, config)?;
            let start = Instant::now();
            let (out, faults) = replay(p.as_mut(), trace, l, h)?;
            let elapsed = start.elapsed().as_secs_f64();
            let total_frames = trace.len().max(1);
            let abs = abs_errors_deg(&out, &s.truth);
            let sse: f64 = abs.iter().map(|e| e * e).sum();
            let frames = out.len();
            scores.push(Score {
                trace: name.to_string(),
                filter: p.name().to_string(),
                latency_ms: lat,
                horizon_frames: l as u32,
                fps,
                frames,
                sse_deg2: sse,
                sse_per_340_deg2: if frames > 0 {
                    sse * 340.0 / frames as f64
                } else {
                    0.0
                },
                rmse_deg: if frames > 0 {
                    (sse / (3.0 * frames as f64)).sqrt()
                } else {
                    0.0
                },
                p95_deg: percentile(&abs, 0.95),
                vs_hold: None,
                faults,
                compute_ms: elapsed * 1e3,
                compute_us_per_frame: elapsed * 1e6 / total_frames as f64,
            });
            errors.push(abs);
            s.predicted.push((p.name().to_string(), out));
        }
        relative_to_hold(&mut scores[first_score..], config, trace, &s.truth, h, l)?;
        series.push(s);
    }
    Ok(Evaluation {
        trace: name.to_string(),
        scores,
        series,
        errors,
    })
}

/// Replay `trace` through `p`, asking for the angles `h` seconds (`l` frames) ahead after every
/// sample whose target lies within its segment; a new segment restarts the predictor. A sample
/// the predictor cannot take (a covariance lost definiteness) restarts it there and is counted.
/// Returns the predictions, in the order of [`Series::truth`], and the fault count.
fn replay(
    p: &mut dyn filters::Predictor,
    trace: &Trace,
    l: usize,
    h: f64,
) -> Result<(Vec<Angles>, usize), FilterError> {
    let mut out = Vec::with_capacity(trace.len());
    let mut faults = 0;
    for seg in &trace.segments {
        // A new segment is the same operator after an interruption.
        p.restart();
        let m = seg.samples.len();
        for (k, smp) in seg.samples.iter().enumerate() {
            let smp = smp.sample();
            if let Err(e) = p.observe(&smp) {
                match e {
                    FilterError::NotPositiveDefinite { .. } => {
                        faults += 1;
                        p.reset();
                        p.observe(&smp)?;
                    }
                    other => return Err(other),
                }
            }
            if k + l < m {
                out.push(p.predict(h));
            }
        }
    }
    Ok((out, faults))
}

/// |predicted − true| per angle and frame, degrees.
fn abs_errors_deg(predicted: &[Angles], truth: &[Angles]) -> Vec<f64> {
    predicted
        .iter()
        .zip(truth)
        .flat_map(|(pr, tr)| (0..3).map(move |i| (pr[i] - tr[i]).to_degrees().abs()))
        .collect()
}

/// Fill `vs_hold` for a block of scores at one latency, computing hold-last's SSE where it was
/// not among them.
fn relative_to_hold(
    block: &mut [Score],
    config: &PredictorConfig,
    trace: &Trace,
    truth: &[Angles],
    h: f64,
    l: usize,
) -> Result<(), FilterError> {
    let hold_sse = match block.iter().find(|s| s.filter == "hold") {
        Some(s) => s.sse_deg2,
        None => {
            let mut p = filters::build("hold", config)?;
            let (out, _) = replay(p.as_mut(), trace, l, h)?;
            abs_errors_deg(&out, truth).iter().map(|e| e * e).sum()
        }
    };
    for s in block {
        s.vs_hold = (hold_sse > 0.0).then(|| s.sse_deg2 / hold_sse);
    }
    Ok(())
}

/// The `p`-quantile of `v` ([`crate::stats::quantile`], nearest rank), 0 for an empty slice.
fn percentile(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        0.0
    } else {
        crate::stats::quantile(v, p)
    }
}

/// Combine evaluations of several traces into `all` scores per latency × predictor: sums of
/// SSE, frames and compute, and percentiles over all errors.
pub fn combine(evals: &[Evaluation]) -> Vec<Score> {
    let Some(first) = evals.first() else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for (i, s0) in first.scores.iter().enumerate() {
        let mut sse = 0.0;
        let mut frames = 0;
        let mut compute = 0.0;
        let mut total_frames = 0.0;
        let mut hold_sse = 0.0;
        let mut faults = 0;
        let mut errs = Vec::new();
        for e in evals {
            let s = &e.scores[i];
            sse += s.sse_deg2;
            frames += s.frames;
            faults += s.faults;
            compute += s.compute_ms;
            if s.compute_us_per_frame > 0.0 {
                total_frames += s.compute_ms * 1e3 / s.compute_us_per_frame;
            }
            if let Some(r) = s.vs_hold {
                if r > 0.0 {
                    hold_sse += s.sse_deg2 / r;
                }
            }
            errs.extend_from_slice(&e.errors[i]);
        }
        out.push(Score {
            trace: "all".into(),
            filter: s0.filter.clone(),
            latency_ms: s0.latency_ms,
            horizon_frames: s0.horizon_frames,
            fps: s0.fps,
            frames,
            sse_deg2: sse,
            sse_per_340_deg2: if frames > 0 {
                sse * 340.0 / frames as f64
            } else {
                0.0
            },
            rmse_deg: if frames > 0 {
                (sse / (3.0 * frames as f64)).sqrt()
            } else {
                0.0
            },
            p95_deg: percentile(&errs, 0.95),
            vs_hold: (hold_sse > 0.0).then(|| sse / hold_sse),
            faults,
            compute_ms: compute,
            compute_us_per_frame: if total_frames > 0.0 {
                compute * 1e3 / total_frames
            } else {
                0.0
            },
        });
    }
    out
}

/// The scores as a Markdown table.
pub fn markdown_table(scores: &[Score]) -> String {
    let mut s = String::from(
        "| trace | latency | filter | horizon | frames | SSE (deg²) | SSE/340 fr | RMSE (°) | p95 (°) | vs hold | faults | compute (ms) | µs/frame |\n\
         |---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in scores {
        let horizon = if r.filter.starts_with("sg-") {
            format!("{}+2", r.horizon_frames)
        } else {
            r.horizon_frames.to_string()
        };
        s.push_str(&format!(
            "| {} | {} ms | {} | {} | {} | {:.0} | {:.0} | {:.2} | {:.2} | {} | {} | {:.2} | {:.3} |\n",
            r.trace,
            r.latency_ms,
            r.filter,
            horizon,
            r.frames,
            r.sse_deg2,
            r.sse_per_340_deg2,
            r.rmse_deg,
            r.p95_deg,
            r.vs_hold.map(|v| format!("{v:.3}")).unwrap_or_else(|| "–".into()),
            r.faults,
            r.compute_ms,
            r.compute_us_per_frame
        ));
    }
    s
}

/// Write a series as CSV: target time, segment, the true angles and each predictor's, degrees.
pub fn write_series_csv(s: &Series, w: &mut impl std::io::Write) -> std::io::Result<()> {
    write!(w, "t_s,segment,true_q1_deg,true_q2_deg,true_q3_deg")?;
    for (name, _) in &s.predicted {
        write!(w, ",{name}_q1_deg,{name}_q2_deg,{name}_q3_deg")?;
    }
    writeln!(w)?;
    for k in 0..s.t.len() {
        let tr = s.truth[k];
        write!(
            w,
            "{:.6},{},{:.6},{:.6},{:.6}",
            s.t[k],
            s.segment[k],
            tr[0].to_degrees(),
            tr[1].to_degrees(),
            tr[2].to_degrees()
        )?;
        for (_, p) in &s.predicted {
            let v = p[k];
            write!(
                w,
                ",{:.6},{:.6},{:.6}",
                v[0].to_degrees(),
                v[1].to_degrees(),
                v[2].to_degrees()
            )?;
        }
        writeln!(w)?;
    }
    Ok(())
}

/// Errors of writing an evaluation's files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WriteError {
    /// A file could not be written.
    #[error("writing {path}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// The JSON summary could not be written.
    #[error("writing {path}")]
    Json {
        /// The file.
        path: std::path::PathBuf,
        /// The cause.
        #[source]
        source: serde_json::Error,
    },
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
}

/// Write an evaluation's files into `out`: summary.json and summary.md (the scores),
/// config.toml (the predictors' parameters), and per trace × latency the predictions as CSV and
/// a plot of the longest segment's first `plot_frames` frames (thesis figures 13–18) with the
/// predictors `plot_filters` (default: those of hold, sg-lkf, sg-ukf, adaptive that were
/// evaluated, else the first six evaluated).
pub fn write_outputs(
    out: &Path,
    evals: &[Evaluation],
    scores: &[Score],
    config: &PredictorConfig,
    fps: f64,
    plot_frames: usize,
    plot_filters: Option<&[String]>,
) -> Result<(), WriteError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| WriteError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    let evaluated: Vec<String> = evals
        .first()
        .map(|e| e.scores.iter().map(|s| s.filter.clone()).collect())
        .unwrap_or_default();
    let shown: Vec<String> = match plot_filters {
        Some(list) => list.to_vec(),
        None => {
            let preferred: Vec<String> = ["hold", "sg-lkf", "sg-ukf", "adaptive"]
                .iter()
                .map(|s| s.to_string())
                .filter(|n| evaluated.contains(n))
                .collect();
            if preferred.len() >= 2 {
                preferred
            } else {
                let mut first: Vec<String> = Vec::new();
                for n in &evaluated {
                    if !first.contains(n) && first.len() < 6 {
                        first.push(n.clone());
                    }
                }
                first
            }
        }
    };
    let summary = out.join("summary.json");
    let f = File::create(&summary).map_err(io(&summary))?;
    serde_json::to_writer_pretty(BufWriter::new(f), scores).map_err(|source| WriteError::Json {
        path: summary.clone(),
        source,
    })?;
    let cfg = out.join("config.toml");
    std::fs::write(&cfg, config.to_toml()).map_err(io(&cfg))?;
    let table = out.join("summary.md");
    std::fs::write(&table, markdown_table(scores)).map_err(io(&table))?;
    for e in evals {
        for s in &e.series {
            let stem = format!("{}_{}ms", e.trace, s.latency_ms);
            let csv = out.join(format!("predictions_{stem}.csv"));
            let f = File::create(&csv).map_err(io(&csv))?;
            let mut w = BufWriter::new(f);
            write_series_csv(s, &mut w).map_err(io(&csv))?;
            w.flush().map_err(io(&csv))?;
            // Plot the longest segment, as the thesis plotted one continuous stretch.
            let segment = longest_segment(s);
            let png = out.join(format!("angles_{stem}.png"));
            let title = format!(
                "{}: true vs predicted angles, {} ms latency ({} frames at {} fps)",
                e.trace,
                s.latency_ms,
                filters::latency_frames(s.latency_ms, fps),
                fps
            );
            crate::plot::plot_series(s, segment, plot_frames, &shown, &title, &png)?;
        }
    }
    Ok(())
}

fn longest_segment(s: &Series) -> usize {
    let mut best = (0, 0);
    let mut k = 0;
    while k < s.segment.len() {
        let seg = s.segment[k];
        let start = k;
        while k < s.segment.len() && s.segment[k] == seg {
            k += 1;
        }
        if k - start > best.1 {
            best = (seg, k - start);
        }
    }
    best.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::{Segment, TraceFormat, TraceSample};

    fn ramp(n: usize) -> Trace {
        let samples = (0..n)
            .map(|k| {
                let t = k as f64 / 24.0;
                TraceSample {
                    t,
                    q: [0.5 * t, 0.0, 0.0],
                    stylus: None,
                    buttons: None,
                }
            })
            .collect();
        Trace {
            path: "ramp".into(),
            format: TraceFormat::Csv,
            segments: vec![Segment { samples }],
            gaps: 0,
            dropped: 0,
        }
    }

    #[test]
    fn hold_error_on_a_ramp_is_known() {
        // Hold-last on θ = 0.5 t at 24 fps, 5 frames ahead: error 0.5·5/24 rad on every frame.
        let tr = ramp(100);
        let names = vec!["hold".to_string(), "lkf".to_string()];
        let e = evaluate(
            &tr,
            "ramp",
            &names,
            &PredictorConfig::default(),
            &[200.0],
            24.0,
        )
        .unwrap();
        let hold = &e.scores[0];
        assert_eq!(hold.frames, 95);
        let err = (0.5f64 * 5.0 / 24.0).to_degrees();
        assert!((hold.sse_deg2 - 95.0 * err * err).abs() < 1e-6 * hold.sse_deg2);
        assert!((hold.rmse_deg - err / 3f64.sqrt()).abs() < 1e-9);
        assert_eq!(hold.vs_hold, Some(1.0));
        // The LKF learns the ramp: far better than holding.
        assert!(e.scores[1].vs_hold.unwrap() < 0.05);
        let all = combine(&[e.clone(), e]);
        assert_eq!(all[0].frames, 190);
        assert!((all[1].vs_hold.unwrap() - e_ratio(&all)).abs() < 1e-12);
    }

    fn e_ratio(all: &[Score]) -> f64 {
        all[1].sse_deg2 / all[0].sse_deg2
    }

    #[test]
    fn percentile_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(|x| x as f64).collect();
        assert_eq!(percentile(&v, 0.95), 95.0);
        assert_eq!(percentile(&[], 0.95), 0.0);
    }
}
