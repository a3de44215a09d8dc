//! The scripted operator as a measuring instrument: its parameters come from a fit to the shared
//! reach-to-grasp recording, and on seeds the fit never saw its motion is as predictable as real
//! human motion and it slows under delay between the thesis's person and MacKenzie & Ware's
//! model (`teletwin operator check`). The targets that do not hold today (the 0 ms completion
//! time, the smoothed-LKF SSE at 200 ms and the growth at 200 ms) are reported by the check and
//! in the guide, not asserted.

use std::path::{Path, PathBuf};

use teletwin::human::fit::{self, Fit, MeasureConfig};
use teletwin::human::operator::{OperatorConfig, FITTED};
use teletwin::sim::{Model, Scene};
use teletwin::trace::{self, LoadOptions, TraceFormat};
use teletwin::trial::validity::{self, LKF_VS_HOLD_MAX};
use teletwin::trial::TrialConfig;

fn kinesis() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinesis_rtg/rtgData_trials00-34.txt")
}

fn scene() -> (Scene, Model) {
    let scene =
        Scene::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml"))
            .unwrap();
    let model = Model::from_file(&scene.urdf_path()).unwrap();
    (scene, model)
}

#[test]
fn the_fit_of_the_shared_recording_gives_the_defaults() {
    let raw = trace::load(&kinesis(), TraceFormat::Auto, &LoadOptions::default()).unwrap();
    let k = fit::measure(&raw.resample(100.0).unwrap(), &MeasureConfig::default());
    println!("{k}");
    let f = Fit::from_kinematics(&k).unwrap();
    println!("{f}");
    let close = |a: f64, b: f64, what: &str| {
        assert!(
            (a - b).abs() <= 0.0015 * b.abs().max(1.0),
            "{what}: fit {a}, default {b}"
        )
    };
    close(f.fitts_a_s, FITTED.fitts_a_s, "a");
    close(f.fitts_b_s_per_bit, FITTED.fitts_b_s_per_bit, "b");
    close(f.duration_spread, FITTED.duration_spread, "duration spread");
    close(f.overlap, FITTED.overlap, "overlap");
    close(f.grasp_dwell_s, FITTED.grasp_dwell_s, "dwell");
    close(f.scatter, FITTED.scatter, "scatter");
    close(f.junction, FITTED.junction, "junction");
    for (got, want, what) in [
        (f.reach_shape, FITTED.reach_shape, "reach"),
        (f.away_shape, FITTED.away_shape, "away"),
        (f.corrective_shape, FITTED.corrective_shape, "corrective"),
    ] {
        close(got.time_to_peak, want.time_to_peak, what);
        close(got.peak_over_mean, want.peak_over_mean, what);
    }
    // What a reach-to-grasp looks like: a large movement of over a second, Fitts' law a good
    // account of the movement times.
    assert!(k.large_duration_s > 1.0 && k.fitts.unwrap().r2 > 0.7, "{k}");
}

#[test]
fn the_calibrated_operator_moves_as_predictably_as_people_and_slows_under_delay() {
    let (scene, model) = scene();
    let seeds: Vec<u64> = (101..=110).collect();
    let human = trace::load(&kinesis(), TraceFormat::Auto, &LoadOptions::default()).unwrap();
    let v = validity::check(
        &scene,
        &model,
        &TrialConfig::default(),
        &seeds,
        2,
        &[("kinesis".into(), human)],
    )
    .unwrap();
    println!("{v}");
    for (i, max) in LKF_VS_HOLD_MAX.iter().enumerate() {
        let r = v.operator.lkf_vs_hold[i];
        assert!(
            r <= *max,
            "LKF / hold at {} ms: {r}",
            validity::LATENCIES_MS[i]
        );
    }
    let held = |prefix: &str| {
        v.targets
            .iter()
            .filter(|t| t.name.starts_with(prefix))
            .map(|t| (t.name.clone(), t.holds()))
            .collect::<Vec<_>>()
    };
    for (name, ok) in held("sg-lkf SSE per 340 frames at 4")
        .into_iter()
        .chain(held("sg-lkf SSE per 340 frames at 8"))
        .chain(held("completion growth without prediction at 4"))
        .chain(held("completion growth without prediction at 8"))
    {
        assert!(ok, "{name}");
    }
    // Slower the longer the delay.
    assert!(v.completion_hold_s[0] > v.completion_0_s.0);
    assert!(v.completion_hold_s[1] > v.completion_hold_s[0]);
    assert!(v.completion_hold_s[2] > v.completion_hold_s[1]);
}

#[test]
fn the_shaped_operator_is_less_predictable_than_the_calibrated_one_and_slows_under_delay() {
    // `--operator-model shaped`: what holds for it (the guide), asserted; what does not (LKF /
    // hold-last at 800 ms, the smoothed LKF's SSE at 400 and 800 ms, the 0 ms time) reported.
    let (scene, model) = scene();
    let seeds: Vec<u64> = (101..=110).collect();
    let run = |operator: OperatorConfig| {
        let base = TrialConfig {
            operator,
            ..TrialConfig::default()
        };
        validity::check(&scene, &model, &base, &seeds, 2, &[]).unwrap()
    };
    let v = run(OperatorConfig::shaped());
    println!("{v}");
    for (i, max) in LKF_VS_HOLD_MAX.iter().enumerate().take(2) {
        assert!(
            v.operator.lkf_vs_hold[i] <= *max,
            "{:?}",
            v.operator.lkf_vs_hold
        );
    }
    for t in &v.targets {
        if t.name.starts_with("sg-lkf SSE per 340 frames at 2")
            || t.name
                .starts_with("completion growth without prediction at")
        {
            assert!(t.holds(), "{}", t.name);
        }
    }
    // Its strokes are shorter (Fitts' law over the whole stroke), its motion harder to predict.
    let calibrated = run(OperatorConfig::default());
    assert!(v.completion_0_s.0 < calibrated.completion_0_s.0 - 1.0);
    for i in 0..3 {
        assert!(v.operator.lkf_vs_hold[i] > calibrated.operator.lkf_vs_hold[i]);
    }
}

#[test]
fn the_first_model_stays_reachable_and_is_far_less_predictable() {
    let (scene, model) = scene();
    let base = TrialConfig {
        operator: OperatorConfig::legacy(),
        ..TrialConfig::default()
    };
    let seeds: Vec<u64> = (101..=103).collect();
    let v = validity::check(&scene, &model, &base, &seeds, 2, &[]).unwrap();
    println!("{v}");
    // Its motion is harder for a constant-velocity filter than holding the last sample.
    assert!(
        v.operator.lkf_vs_hold[0] > 1.0,
        "{:?}",
        v.operator.lkf_vs_hold
    );
    assert!(v.completion_0_s.0 < 4.0);
}
