//! The scripted operator does the thesis's pick-and-place task on the physics twin through a
//! delayed link (state mode): it completes it without latency, and without prediction latency
//! slows it by more than the latency itself (move and wait, thesis Table 2).

use std::path::Path;

use teletwin::session::Event;
use teletwin::sim::{Model, Scene};
use teletwin::trial::{run_trial, TrialConfig, TrialResult};

fn trial(latency_ms: f64, filter: &str, seed: u64) -> TrialResult {
    let scene =
        Scene::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml"))
            .unwrap();
    let model = Model::from_file(&scene.urdf_path()).unwrap();
    let mut cfg = TrialConfig {
        latency_ms,
        filter: filter.into(),
        ..Default::default()
    };
    cfg.operator.seed = seed;
    run_trial(&scene, &model, &cfg).unwrap()
}

#[test]
fn completes_the_task_without_latency() {
    for seed in 1..=3 {
        let r = trial(0.0, "hold", seed);
        let t = r
            .metrics
            .completion_s
            .unwrap_or_else(|| panic!("seed {seed} did not finish: {:?}", r.events));
        println!(
            "seed {seed}: {t:.2} s, {} sub-movements",
            r.metrics.submovements
        );
        assert!(r.metrics.success, "seed {seed}: object not in the target");
        // The thesis's person took about 2.85 s; the operator calibrated on the shared
        // reach-to-grasp recording takes about 10 s (its seven strokes of 2–4 bits at the
        // person's 0.51 s/bit: the guide, "The scripted operator").
        assert!((7.0..13.0).contains(&t), "seed {seed}: {t} s");
    }
    // The first model, kept as a profile: about 3 s.
    let scene =
        Scene::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml"))
            .unwrap();
    let model = Model::from_file(&scene.urdf_path()).unwrap();
    let cfg = TrialConfig {
        operator: teletwin::human::operator::OperatorConfig::legacy(),
        ..Default::default()
    };
    let t = run_trial(&scene, &model, &cfg)
        .unwrap()
        .metrics
        .completion_s
        .unwrap();
    assert!((2.3..4.0).contains(&t), "legacy: {t} s");
}

#[test]
fn latency_without_prediction_costs_more_than_the_latency() {
    let base = trial(0.0, "hold", 2).metrics.completion_s.unwrap();
    let mut prev = base;
    for latency in [200.0, 400.0, 800.0] {
        let r = trial(latency, "hold", 2);
        let t = r.metrics.completion_s.unwrap();
        println!(
            "{latency} ms: {t:.2} s (+{:.2} s), success {}",
            t - base,
            r.metrics.success
        );
        assert!(r.metrics.success);
        assert!(t > prev, "{latency} ms: {t} s is not slower than {prev} s");
        assert!(
            t - base > latency / 1000.0,
            "{latency} ms: deviation {} s",
            t - base
        );
        prev = t;
    }
}

#[test]
fn the_same_seed_gives_the_same_trial() {
    let (mut a, mut b) = (trial(200.0, "hold", 7), trial(200.0, "hold", 7));
    // The predictor's compute time is wall time, the one thing allowed to differ.
    a.metrics.compute_ms = 0.0;
    b.metrics.compute_ms = 0.0;
    assert_eq!(a, b);
    let c = trial(200.0, "hold", 8);
    assert_ne!(a.metrics.completion_s, c.metrics.completion_s);
}

fn mean_completion(
    latency_ms: f64,
    filter: &str,
    seeds: std::ops::RangeInclusive<u64>,
) -> (f64, usize) {
    let runs: Vec<TrialResult> = seeds.map(|s| trial(latency_ms, filter, s)).collect();
    let ok = runs.iter().filter(|r| r.metrics.success).count();
    let t: f64 = runs
        .iter()
        .map(|r| r.metrics.completion_s.unwrap_or(f64::INFINITY))
        .sum::<f64>()
        / runs.len() as f64;
    (t, ok)
}

#[test]
fn prediction_wins_back_time() {
    // Thesis Table 2: the LKF wins back time at 200 ms; our adaptive predictor at every latency,
    // without losing a grasp.
    let (hold200, _) = mean_completion(200.0, "hold", 1..=5);
    let (lkf200, lkf_ok) = mean_completion(200.0, "lkf", 1..=5);
    println!("200 ms: hold {hold200:.2} s, lkf {lkf200:.2} s");
    assert!(lkf200 < hold200 && lkf_ok == 5);
    for latency in [200.0, 400.0, 800.0] {
        let (hold, _) = mean_completion(latency, "hold", 1..=5);
        let (ours, ok) = mean_completion(latency, "adaptive", 1..=5);
        println!("{latency} ms: hold {hold:.2} s, adaptive {ours:.2} s ({ok}/5 placed)");
        assert!(
            ours < hold,
            "{latency} ms: adaptive {ours} s vs hold {hold} s"
        );
        assert_eq!(ok, 5);
    }
}

#[test]
fn trials_survive_a_lossy_jittery_network() {
    let scene =
        Scene::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml"))
            .unwrap();
    let model = Model::from_file(&scene.urdf_path()).unwrap();
    let mut cfg = TrialConfig {
        latency_ms: 200.0,
        ..Default::default()
    };
    cfg.network.loss = 0.1;
    cfg.network.jitter_ms = 10.0;
    cfg.network.duplicate = 0.02;
    let r = run_trial(&scene, &model, &cfg).unwrap();
    println!(
        "{:?} s, {} frames shown, {} lost or out of order, rtt {:.0} ms",
        r.metrics.completion_s, r.metrics.frames, r.metrics.frames_lost, r.metrics.rtt_ms
    );
    assert!(r.metrics.completion_s.is_some() && r.metrics.success);
    assert!(r.metrics.frames_lost > 0, "10 % loss must lose frames");
    // Duplicates are replays: the wire format rejects them.
    assert!(r.metrics.rejected > 0);
    // The round trip measured from the echoes: the 200 ms plus the control period's wait.
    assert!(
        (200.0..260.0).contains(&r.metrics.rtt_ms),
        "{}",
        r.metrics.rtt_ms
    );
}

#[test]
fn the_vibration_arrives_over_the_downlink_delayed_like_the_video() {
    let r = trial(400.0, "hold", 1);
    let at = |what: &dyn Fn(&Event) -> bool| {
        r.events
            .iter()
            .find(|(_, e)| what(e))
            .map(|(t, _)| *t)
            .unwrap_or_else(|| panic!("not in {:?}", r.events))
    };
    let touch = at(&|e| matches!(e, Event::Contact { started: true, .. }));
    let felt = at(&|e| *e == Event::Vibration(true));
    // The downlink's half of 400 ms, plus up to one 10 ms feedback period (the contact is
    // stamped at the end of its 1 ms step).
    let delay = felt - touch;
    assert!((0.195..0.212).contains(&delay), "{delay}");
    assert!(
        at(&|e| *e == Event::Vibration(false))
            > at(&|e| matches!(e, Event::Contact { started: false, .. }))
    );
}
