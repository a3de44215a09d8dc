//! `teletwin bench trials`: trials against real time. Here rather than in `bench.rs`, which
//! measures the stages below the session and does not reach up into the trials.

use std::time::Instant;

use super::{run_trial, TrialConfig, TrialError, VideoMode};
use crate::sim::{Model, Scene};

/// One row of `teletwin bench trials`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TrialBench {
    /// What the frames carried.
    pub video: VideoMode,
    /// Latency, ms.
    pub latency_ms: f64,
    /// Predictor.
    pub filter: String,
    /// Simulated time, seconds.
    pub sim_s: f64,
    /// Wall time, seconds.
    pub wall_s: f64,
}

/// `teletwin bench trials`: one trial per mode × (latency, predictor) of the default sweep's
/// corners, simulated time against wall time.
pub fn trials(scene: &Scene, model: &Model) -> Result<Vec<TrialBench>, TrialError> {
    let mut rows = Vec::new();
    for video in [VideoMode::State, VideoMode::Full] {
        for (latency_ms, filter) in [(0.0, "hold"), (200.0, "sg-lkf"), (800.0, "adaptive")] {
            let cfg = TrialConfig {
                latency_ms,
                filter: filter.into(),
                video,
                ..Default::default()
            };
            let started = Instant::now();
            let r = run_trial(scene, model, &cfg)?;
            rows.push(TrialBench {
                video,
                latency_ms,
                filter: filter.into(),
                sim_s: r.metrics.completion_s.unwrap_or(cfg.timeout_s),
                wall_s: started.elapsed().as_secs_f64(),
            });
        }
    }
    Ok(rows)
}
