//! The predictive display: the operator-side twin (the ghost) driven at once by the operator's
//! controls and corrected by the remote's states, in trials over the emulated link; its overlay
//! over a decoded frame.

use teletwin::media::Image;
use teletwin::session::ghost::{Display, Ghost, GhostConfig, Overlay};
use teletwin::trial::{run_trial, Push, TrialConfig, TrialResult};

mod common;

fn trial(display: Display, latency_ms: f64, push: Option<Push>, seed: u64) -> TrialResult {
    let (scene, model) = common::default_scene();
    let mut cfg = TrialConfig {
        latency_ms,
        display,
        push,
        ..Default::default()
    };
    cfg.operator.seed = seed;
    run_trial(&scene, &model, &cfg).unwrap()
}

#[test]
fn with_the_ghost_latency_costs_almost_nothing_and_the_remote_still_places_the_cube() {
    let none = trial(Display::Video, 0.0, None, 1).metrics;
    let video = trial(Display::Video, 800.0, None, 1).metrics;
    let ghost = trial(Display::Ghost, 800.0, None, 1).metrics;
    let t = |m: &teletwin::trial::TrialMetrics| m.completion_s.expect("finished");
    println!(
        "0 ms {:.3} s; 800 ms: video {:.3} s, ghost {:.3} s, divergence {:?}° / {:?} mm",
        t(&none),
        t(&video),
        t(&ghost),
        ghost.ghost_arm_deg,
        ghost.ghost_object_mm
    );
    assert!(ghost.success, "the remote twin placed the cube");
    assert!(
        t(&video) - t(&none) > 1.0,
        "latency costs the video display"
    );
    assert!(
        (t(&ghost) - t(&none)).abs() < 0.15,
        "the ghost wins it back: {} vs {}",
        t(&ghost),
        t(&none)
    );
    // Same model, same controls, a constant delay: the twins agree.
    assert!(ghost.ghost_arm_deg.unwrap() < 1.0);
    assert!(ghost.ghost_object_mm.unwrap() < 1.0);
    assert_eq!(ghost.ghost_corrections, Some(0));
    assert_eq!(video.ghost_arm_deg, None);
}

#[test]
fn a_push_the_ghost_cannot_foresee_is_corrected_and_costs_time() {
    let push = Push {
        at_s: 2.5,
        impulse_ns: [0.03, 0.0, 0.0],
    };
    // A seed whose operator reaches the cube while the push is still on its way to its display.
    let clean = trial(Display::Ghost, 800.0, None, 3);
    let pushed = trial(Display::Ghost, 800.0, Some(push), 3);
    let m = &pushed.metrics;
    println!("{:?}", m);
    assert!(m.success);
    assert!(
        m.ghost_corrections.unwrap() >= 1,
        "the ghost's object was moved to where the remote has it"
    );
    // The operator saw the video contradict the ghost, watched the video, then trusted it again.
    use teletwin::session::Event;
    let distrust = pushed
        .events
        .iter()
        .position(|(_, e)| *e == Event::GhostTrusted(false))
        .expect("the video contradicted the ghost");
    let t_distrust = pushed.events[distrust].0;
    assert!(
        t_distrust > push.at_s && t_distrust < push.at_s + 1.0,
        "seen {t_distrust} s, one downlink delay after the push"
    );
    assert!(pushed.events[distrust..]
        .iter()
        .any(|(_, e)| *e == Event::GhostTrusted(true)));
    assert!(
        m.completion_s.unwrap() > clean.metrics.completion_s.unwrap(),
        "the wrong ghost costs time"
    );
}

#[test]
fn the_overlay_tints_only_what_the_ghost_covers() {
    let (scene, model) = common::default_scene();
    let (w, h) = (scene.camera.width, scene.camera.height);
    let mut overlay = match Overlay::new(&scene, &model, w, h) {
        Ok(o) => o,
        Err(e) => panic!("no renderer ({e}); scripts/setup.sh installs Mesa's"),
    };
    let ghost = Ghost::new(&scene, &model, &GhostConfig::default()).unwrap();
    let grey = Image::filled(w, h, [100, 100, 100, 255]);
    let out = overlay.draw(&grey, &ghost).unwrap();
    let (mut covered, mut cyan) = (0usize, 0usize);
    for px in out.data.chunks_exact(4) {
        if px[..3] != [100, 100, 100] {
            covered += 1;
            if px[2] as i32 > px[0] as i32 + 30 && px[1] as i32 > px[0] as i32 + 30 {
                cyan += 1;
            }
        }
    }
    let n = (w * h) as usize;
    println!("{covered} of {n} pixels covered, {cyan} cyan");
    assert!(covered > n / 100 && covered < n / 3, "{covered} of {n}");
    assert!(cyan * 10 > covered * 9, "{cyan} of {covered} cyan");
    // Another size is left as it is.
    let small = Image::filled(32, 32, [1, 2, 3, 255]);
    assert_eq!(overlay.draw(&small, &ghost).unwrap(), small);
}
