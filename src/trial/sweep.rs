//! Sweeps: many trials in parallel, every reality × display × predictor × latency × repeat, the
//! same seeds giving the same numbers whatever the thread count; shards of a sweep for job arrays.

use indicatif::{ProgressBar, ProgressStyle};

use super::report::NO_REALITY;
use super::report::{summarize, SweepRow, TrialRecord};
use super::{run_trial, TrialConfig, TrialError, TrialResult, TrialRun};
use crate::session::ghost::Display;
use crate::sim::reality::Reality;
use crate::sim::{Model, Scene};

/// What a sweep runs.
#[derive(Debug, Clone)]
pub struct SweepSpec {
    /// How the remote differs from the model, by preset name (none given: `none`, the thesis's
    /// setup); each trial draws its perturbation from its seed, so the same seed meets the same
    /// remote under every display and predictor.
    pub realities: Vec<(String, Reality)>,
    /// What the operator's display shows (the thesis: the video alone).
    pub displays: Vec<Display>,
    /// Predictors.
    pub filters: Vec<String>,
    /// Latencies, milliseconds.
    pub latencies_ms: Vec<f64>,
    /// Trials per predictor × latency.
    pub repeats: usize,
    /// Seed of the first repeat; repeat r uses seed + r.
    pub seed: u64,
    /// Worker threads.
    pub threads: usize,
    /// Run only shard `I` of `N` (trials whose index in the full sweep is I modulo N), so that a
    /// sweep can run as a job array; [`summarize`] merges the shards' records.
    pub shard: Option<(usize, usize)>,
    /// Report progress on standard error as trials finish.
    pub progress: bool,
    /// Log the first repeat of each predictor × latency to a Rerun recording in this folder
    /// ([`crate::telemetry::trial_file`]).
    pub rrd_dir: Option<std::path::PathBuf>,
}

/// Run `spec.repeats` trials (seeds `seed`, `seed + 1`, …) for every display × filter × latency, on
/// `spec.threads` threads. The same seeds give the same numbers whatever the thread count.
pub fn sweep(
    scene: &Scene,
    model: &Model,
    base: &TrialConfig,
    spec: &SweepSpec,
) -> Result<(Vec<SweepRow>, Vec<TrialRun>), TrialError> {
    sweep_with(spec, base, |cfg, _| run_trial(scene, model, cfg))
}

/// [`sweep`] with the twin as a ROS 2 robot on `graph` ([`super::run_ros2_trial`]): the trials
/// one after another on the wall clock (`spec.threads` is not used: each trial is real time),
/// each under a namespace of its own (`<namespace>/trial_<index>`), so that no trial meets the
/// endpoints an earlier one left on the graph.
pub fn sweep_ros2(
    scene: &Scene,
    model: &Model,
    base: &TrialConfig,
    spec: &SweepSpec,
    graph: crate::ros2::Graph,
    topics: &crate::ros2::Topics,
) -> Result<(Vec<SweepRow>, Vec<TrialRun>), TrialError> {
    let one_at_a_time = SweepSpec {
        threads: 1,
        ..spec.clone()
    };
    sweep_with(&one_at_a_time, base, |cfg, index| {
        let topics = crate::ros2::Topics {
            namespace: format!("{}/trial_{index}", topics.namespace.trim_end_matches('/')),
            ..topics.clone()
        };
        super::run_ros2_trial(scene, model, cfg, graph, &topics)
    })
}

/// The sweep's loop: every trial's configuration, run by `run` (given it and the trial's index in
/// the whole sweep) on `spec.threads` threads, and the summary.
fn sweep_with(
    spec: &SweepSpec,
    base: &TrialConfig,
    run: impl Fn(&TrialConfig, usize) -> Result<TrialResult, TrialError> + Sync,
) -> Result<(Vec<SweepRow>, Vec<TrialRun>), TrialError> {
    let (filters, latencies_ms, repeats, seed, threads) = (
        &spec.filters,
        &spec.latencies_ms,
        spec.repeats,
        spec.seed,
        spec.threads,
    );
    let thesis = [(NO_REALITY.to_string(), Reality::default())];
    let realities = if spec.realities.is_empty() {
        &thesis[..]
    } else {
        &spec.realities[..]
    };
    let mut jobs = Vec::new();
    let mut index = 0usize;
    for (k, _) in realities.iter().enumerate() {
        for &d in &spec.displays {
            for f in filters {
                for &l in latencies_ms {
                    for r in 0..repeats as u64 {
                        if spec.shard.is_none_or(|(i, n)| index % n.max(1) == i) {
                            jobs.push((k, d, f.clone(), l, seed + r, index));
                        }
                        index += 1;
                    }
                }
            }
        }
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let total = jobs.len();
    let bar = if spec.progress {
        let style =
            ProgressStyle::with_template("[{bar:30}] {pos}/{len} trials, {elapsed} (ETA {eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("#>.");
        ProgressBar::new(total as u64).with_style(style)
    } else {
        ProgressBar::hidden()
    };
    let results: std::sync::Mutex<Vec<Option<Result<TrialResult, TrialError>>>> =
        std::sync::Mutex::new((0..jobs.len()).map(|_| None).collect());
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((k, d, f, l, sd, index)) = jobs.get(i) else {
                    break;
                };
                let (reality_name, reality) = &realities[*k];
                let mut cfg = base.clone();
                cfg.reality = *reality;
                cfg.display = *d;
                cfg.filter = f.clone();
                cfg.latency_ms = *l;
                cfg.operator.seed = *sd;
                if let Some(dir) = spec.rrd_dir.as_deref().filter(|_| *sd == seed) {
                    let name = super::report::named(reality_name, *d, f);
                    cfg.rrd = Some(crate::telemetry::trial_file(dir, &name, *l, *sd));
                }
                let r = run(&cfg, *index);
                bar.inc(1);
                if let Ok(mut v) = results.lock() {
                    v[i] = Some(r);
                }
            });
        }
    });
    bar.finish();
    let results = results.into_inner().map_err(|_| TrialError::Panicked)?;
    let mut all = Vec::with_capacity(jobs.len());
    for ((k, display, filter, latency_ms, seed, _), r) in jobs.into_iter().zip(results) {
        let result = r.ok_or(TrialError::Panicked)??;
        all.push(TrialRun {
            reality: realities[k].0.clone(),
            display,
            filter,
            latency_ms,
            seed,
            result,
        });
    }
    let records: Vec<TrialRecord> = all.iter().map(TrialRecord::of).collect();
    let rows = summarize(&records, filters, latencies_ms);
    Ok((rows, all))
}

/// The fingerprint of the sweep `spec` runs with `base` (SHA-256 of their settings, hex): the
/// same for every shard of one sweep, whatever the shard, the thread count or the progress
/// display, and different for any other sweep.
pub fn sweep_id(base: &TrialConfig, spec: &SweepSpec) -> String {
    use sha2::Digest;
    let whole = SweepSpec {
        shard: None,
        threads: 0,
        progress: false,
        rrd_dir: None,
        ..spec.clone()
    };
    let digest = sha2::Sha256::digest(format!("{base:?}\n{whole:?}").as_bytes());
    digest.iter().map(|b| format!("{b:02x}")).collect()
}
