//! What the beyond-the-thesis predictor claims, checked on the whole shared real traces: it beats
//! the thesis's smoothed LKF at 400 and 800 ms, and is never worse than holding the last sample,
//! at any latency, on any trace — where the plain constant-velocity LKF is worse than holding at
//! 800 ms on head motion.

use std::path::Path;

use teletwin::evaluate::evaluate;
use teletwin::filters::PredictorConfig;
use teletwin::trace::{self, LoadOptions, TraceFormat};

const TRACES: [&str; 4] = [
    "multiviewpoint360/user1_quaternion.txt",
    "multiviewpoint360/user2_quaternion.txt",
    "multiviewpoint360/user3_quaternion.txt",
    "kinesis_rtg/rtgData_trials00-34.txt",
];

/// The shared trace `rel`, at 24 fps, scored for `names` at 200, 400 and 800 ms.
fn evaluated(rel: &str, names: &[String], cfg: &PredictorConfig) -> teletwin::evaluate::Evaluation {
    evaluate(&loaded(rel), rel, names, cfg, &[200.0, 400.0, 800.0], 24.0).unwrap()
}

/// The SSE of predictor `name` at `lat` ms in `e`.
fn sse(e: &teletwin::evaluate::Evaluation, name: &str, lat: f64) -> f64 {
    e.scores
        .iter()
        .find(|s| s.filter == name && s.latency_ms == lat)
        .unwrap()
        .sse_deg2
}

#[test]
fn adaptive_beats_smoothed_lkf_and_never_loses_to_hold() {
    let names: Vec<String> = ["hold", "lkf", "sg-lkf", "adaptive"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let cfg = PredictorConfig::default();
    let mut lkf_worse_than_hold_on_head = false;
    for rel in TRACES {
        let e = evaluated(rel, &names, &cfg);
        for lat in [200.0, 400.0, 800.0] {
            let get = |n: &str| {
                e.scores
                    .iter()
                    .find(|s| s.filter == n && s.latency_ms == lat)
                    .unwrap()
            };
            let (hold, lkf, slkf, ours) = (get("hold"), get("lkf"), get("sg-lkf"), get("adaptive"));
            assert!(
                ours.sse_deg2 < hold.sse_deg2,
                "{rel} {lat} ms: adaptive {} vs hold {}",
                ours.sse_deg2,
                hold.sse_deg2
            );
            if lat >= 400.0 {
                assert!(
                    ours.sse_deg2 < slkf.sse_deg2,
                    "{rel} {lat} ms: adaptive {} vs sg-lkf {}",
                    ours.sse_deg2,
                    slkf.sse_deg2
                );
            }
            if lat == 800.0 && rel.starts_with("multiviewpoint360") && lkf.sse_deg2 > hold.sse_deg2
            {
                lkf_worse_than_hold_on_head = true;
            }
        }
    }
    assert!(
        lkf_worse_than_hold_on_head,
        "the premise: a plain LKF loses to hold-last at 800 ms on head motion"
    );
}

#[test]
fn the_imm_never_loses_to_hold_and_beats_the_smoothed_lkf_from_400_ms() {
    let names: Vec<String> = ["hold", "sg-lkf", "imm"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let cfg = PredictorConfig::default();
    for rel in TRACES {
        let e = evaluated(rel, &names, &cfg);
        for lat in [200.0, 400.0, 800.0] {
            let get = |n: &str| sse(&e, n, lat);
            let (hold, slkf, imm) = (get("hold"), get("sg-lkf"), get("imm"));
            println!("{rel} {lat} ms: imm {:.3} of hold", imm / hold);
            assert!(imm < hold, "{rel} {lat} ms: imm {imm} vs hold {hold}");
            if lat >= 400.0 {
                assert!(imm < slkf, "{rel} {lat} ms: imm {imm} vs sg-lkf {slkf}");
            }
        }
    }
}

/// The shared trace `rel` at 24 fps, loaded.
fn loaded(rel: &str) -> trace::Trace {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel);
    trace::load(&path, TraceFormat::Auto, &LoadOptions::default())
        .unwrap()
        .resample(24.0)
        .unwrap()
}

#[test]
fn the_network_held_out_never_loses_to_hold_and_beats_the_linear_model_on_heads() {
    use teletwin::filters::{ar, nn, Angles};
    let traces: Vec<trace::Trace> = TRACES.iter().map(|r| loaded(r)).collect();
    let runs: Vec<Vec<Vec<Angles>>> = traces
        .iter()
        .map(|t| {
            t.segments
                .iter()
                .map(|s| s.samples.iter().map(|x| x.q).collect())
                .collect()
        })
        .collect();
    let names: Vec<String> = ["hold", "ar", "nn"].iter().map(|s| s.to_string()).collect();
    for (i, rel) in TRACES.iter().enumerate() {
        // Trained on the other three traces only (fewer steps than the shipped model's).
        let segs: Vec<&[Angles]> = (0..TRACES.len())
            .filter(|&j| j != i)
            .flat_map(|j| runs[j].iter().map(|s| s.as_slice()))
            .collect();
        let cfg = PredictorConfig {
            ar: ar::train(&segs, 24.0, 1e-4, &[]).unwrap(),
            nn: nn::train(
                &segs,
                24.0,
                &[],
                &nn::TrainConfig {
                    steps: 3000,
                    ..Default::default()
                },
            )
            .unwrap(),
            ..Default::default()
        };
        let e = evaluate(&traces[i], rel, &names, &cfg, &[200.0, 400.0, 800.0], 24.0).unwrap();
        for lat in [200.0, 400.0, 800.0] {
            let get = |n: &str| sse(&e, n, lat);
            let (hold, ar, nn) = (get("hold"), get("ar"), get("nn"));
            println!(
                "{rel} {lat} ms held out: nn {:.3}, ar {:.3} of hold",
                nn / hold,
                ar / hold
            );
            assert!(nn < hold, "{rel} {lat} ms: nn {nn} vs hold {hold}");
            if rel.starts_with("multiviewpoint360") {
                assert!(nn < ar, "{rel} {lat} ms: nn {nn} vs ar {ar}");
            }
        }
    }
}
