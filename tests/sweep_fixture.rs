//! The trials' numbers are pinned: a small sweep of the default scene (hold and sg-lkf at 0 and
//! 400 ms, two seeds each, state mode) must give exactly the summary recorded — every field but
//! the wall-clock compute time. A change of the loop that is meant to keep behaviour (a
//! refactoring) must keep these; a change that means to change them re-records the fixture with
//! the command below and says why.
//!
//! - `tests/fixtures/sweep_summary.json`: the calibrated operator (the default);
//! - `tests/fixtures/sweep_summary_shaped.json`: the calibrated operator with the fitted velocity
//!   profiles and whole-stroke timing (`OperatorConfig::shaped`);
//! - `tests/fixtures/sweep_summary_legacy.json`: the first operator model. The loop's move to
//!   `session/` and the operator's new code left that model's trials exactly as they were; both
//!   files were re-recorded when the physics' solver settings changed (one substep of 6
//!   iterations, no contact recycling: the twin itself moves differently).
//!
//! Re-record: `teletwin trials --filter hold,sg-lkf --latency-ms 0,400 --repeats 2 --out DIR
//! [--operator-model shaped|legacy]`, then copy `DIR/summary.json` here.

use std::path::Path;

use teletwin::human::operator::OperatorConfig;
use teletwin::sim::{Model, Scene};
use teletwin::trial::{sweep, SweepSpec, TrialConfig};

fn check(operator: OperatorConfig, fixture: &str) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let scene = Scene::from_file(&root.join("scenes/pick_place.toml")).unwrap();
    let model = Model::from_file(&scene.urdf_path()).unwrap();
    let spec = SweepSpec {
        realities: Vec::new(),
        displays: vec![teletwin::session::ghost::Display::Video],
        filters: vec!["hold".into(), "sg-lkf".into()],
        latencies_ms: vec![0.0, 400.0],
        repeats: 2,
        seed: 1,
        threads: 2,
        shard: None,
        progress: false,
        rrd_dir: None,
    };
    let base = TrialConfig {
        operator,
        ..TrialConfig::default()
    };
    let (rows, _) = sweep(&scene, &model, &base, &spec).unwrap();
    let ours = serde_json::to_value(&rows).unwrap();
    let text = std::fs::read_to_string(root.join("tests/fixtures").join(fixture)).unwrap();
    let recorded: serde_json::Value = serde_json::from_str(&text).unwrap();
    let (ours, recorded) = (ours.as_array().unwrap(), recorded.as_array().unwrap());
    assert_eq!(ours.len(), recorded.len());
    for (o, r) in ours.iter().zip(recorded) {
        let (o, r) = (o.as_object().unwrap(), r.as_object().unwrap());
        for (k, want) in r {
            if k == "compute_ms" {
                continue;
            }
            let got = &o[k];
            match (got.as_f64(), want.as_f64()) {
                (Some(g), Some(w)) => assert!(
                    (g - w).abs() <= 1e-9 * w.abs().max(1.0),
                    "{} at {} ms: {k} is {g}, recorded {w}",
                    r["filter"],
                    r["latency_ms"]
                ),
                _ => assert_eq!(got, want, "{} at {} ms: {k}", r["filter"], r["latency_ms"]),
            }
        }
    }
}

#[test]
fn a_small_sweep_gives_the_recorded_summary() {
    check(OperatorConfig::default(), "sweep_summary.json");
}

#[test]
fn the_shaped_operator_gives_its_recorded_summary() {
    check(OperatorConfig::shaped(), "sweep_summary_shaped.json");
}

#[test]
fn the_first_operator_model_gives_the_summary_recorded_before_the_move() {
    check(OperatorConfig::legacy(), "sweep_summary_legacy.json");
}
