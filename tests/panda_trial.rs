//! A real arm driven by the stylus position: pybullet_data's Franka Panda
//! (`scripts/setup_pybullet_data.sh` unpacks it into `target/pybullet_data`; scripts/test.sh runs
//! it) in `scenes/panda_pick_place.toml`, with the Cartesian mapping (`[cartesian]`: the stylus
//! position onto the point between the finger pads, IK on the URDF each control).
//!
//! The Cartesian drive follows a moving stylus within a few micrometres a control; the servos
//! with gravity compensation hold the 7-joint arm at its home pose where the PD servos alone let
//! it sag; the scripted operator does the pick-and-place task with it and places the cube.

use std::path::Path;

use teletwin::human::task::{task_goals, TaskError};
use teletwin::sim::drive::Drive;
use teletwin::sim::{Model, Scene, Twin};
use teletwin::trial::{run_trial, TrialConfig};

fn panda() -> (Scene, Model) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    assert!(
        root.join("target/pybullet_data/.pybullet-3.2.7").exists(),
        "pybullet_data is not unpacked: run `bash scripts/setup_pybullet_data.sh` (scripts/test.sh does)"
    );
    let scene = Scene::from_file(&root.join("scenes/panda_pick_place.toml")).unwrap();
    let model = scene.model().unwrap();
    (scene, model)
}

fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn the_cartesian_drive_follows_the_stylus_a_control_at_a_time() {
    let (scene, model) = panda();
    let mut drive = Drive::new(&scene, &model).unwrap();
    assert_eq!(drive.arm_joints().len(), 7);
    // The home pose is seen where the hand starts, and the hand there asks for the home point.
    let home = drive.home_view();
    let at_home = drive.end_effector(drive.home()).unwrap();
    assert!(distance(drive.point_for(&home).unwrap(), at_home) < 1e-9);
    // The hand sweeps a 4 cm stylus circle (12 cm at the arm) in 2 s at 1 kHz, as a person's
    // hand at about 0.4 m/s of arm motion: each control's IK starts from the last solution.
    let mut worst: f64 = 0.0;
    for k in 0..=2000 {
        let a = std::f64::consts::TAU * k as f64 / 2000.0;
        let hand = [
            home[0] + 0.15 * a.sin(),
            home[1] - 0.2 + 0.2 * a.cos(),
            home[2] + 0.1 * a.sin(),
        ];
        let targets = drive.targets(&hand).to_vec();
        let reached = drive.end_effector(&targets).unwrap();
        worst = worst.max(distance(reached, drive.point_for(&hand).unwrap()));
        // The operator's view of the arm at those targets is the hand that asked for them.
        let view = drive.view(&targets);
        for i in 0..3 {
            assert!(
                (view[i] - hand[i]).abs() < 1e-3,
                "control {k}: {view:?} vs {hand:?}"
            );
        }
    }
    let stats = drive.ik_stats();
    println!("worst tracking error {:.2e} m; {stats:?}", worst);
    assert!(worst < 1e-4, "worst tracking error {worst} m");
    assert_eq!(stats.controls, 2001);
    // Warm-started, a control needs about one iteration (the budget is 8).
    assert!(
        (stats.iterations as f64 / stats.controls as f64) < 3.0,
        "{stats:?}"
    );
}

/// The largest joint deviation from home after a second at rest.
fn sag(scene: &Scene, model: &Model) -> f64 {
    let mut twin = Twin::new(scene, model).unwrap();
    twin.run_until(1.0);
    twin.arm_q()
        .iter()
        .zip(&scene.arm.home_rad)
        .map(|(q, h)| (q - h).abs())
        .fold(0.0, f64::max)
}

#[test]
fn gravity_compensation_holds_the_arm_where_pd_servos_alone_let_it_sag() {
    let (scene, model) = panda();
    assert!(scene.arm.gravity_compensation);
    let held = sag(&scene, &model);
    let mut without = scene.clone();
    without.arm.gravity_compensation = false;
    let sagged = sag(&without, &model);
    println!("largest joint deviation after 1 s: {held:.2e} rad compensated, {sagged:.2e} rad not");
    assert!(held < 2e-3, "compensated: {held} rad");
    assert!(sagged > 5.0 * held, "{sagged} rad vs {held} rad");
}

#[test]
fn the_scripted_operator_places_the_cube_with_the_panda() {
    let (scene, model) = panda();
    for (seed, latency_ms) in [(21, 0.0), (22, 0.0), (23, 400.0)] {
        let mut cfg = TrialConfig {
            latency_ms,
            filter: "hold".into(),
            ..Default::default()
        };
        cfg.operator.seed = seed;
        let r = run_trial(&scene, &model, &cfg).unwrap();
        let t = r.metrics.completion_s;
        println!(
            "seed {seed}, {latency_ms} ms: {t:?} s, placed {}",
            r.metrics.success
        );
        assert!(r.metrics.success, "seed {seed}: not placed: {:?}", r.events);
        assert!(t.is_some_and(|t| t < 30.0), "seed {seed}: {t:?}");
    }
}

#[test]
fn a_task_outside_the_omnis_range_is_refused_at_planning() {
    let (mut scene, model) = panda();
    assert!(task_goals(&scene, &model).is_ok());
    // Centred 20 cm higher, the grasp would need the stylus 7 cm below its home height, where
    // the Omni's second joint cannot go.
    if let Some(c) = &mut scene.cartesian {
        c.centre_m = c.centre_m.map(|m| [m[0], m[1], m[2] + 0.2]);
    }
    let e = task_goals(&scene, &model).unwrap_err();
    assert!(
        matches!(e, TaskError::OutsideDevice { joint: 2, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("cartesian.centre_m"), "{e}");
}

#[test]
fn a_grip_point_a_joint_limit_keeps_out_of_reach_names_the_limit() {
    let (scene, mut model) = panda();
    // The elbow (joint 4) held within 0.1 rad of its home angle: the hand cannot go down to
    // the cube, and the planner says which limit binds and how close the hand came.
    let j4 = model.joint("panda_joint4").unwrap();
    model.joints[j4].limits = (-2.78, -2.68);
    let e = task_goals(&scene, &model).unwrap_err();
    let e = format!(
        "{e}: {}",
        std::error::Error::source(&e)
            .map(|s| s.to_string())
            .unwrap_or_default()
    );
    assert!(e.contains("`panda_joint4` at its"), "{e}");
    assert!(e.contains("closest"), "{e}");
    assert!(e.contains("widen the binding limit"), "{e}");
}

#[test]
fn the_gimbal_turns_the_hand_where_the_scene_says_so() {
    let (mut scene, model) = panda();
    let hand_link = model.link("panda_hand").unwrap();
    let orientation = |drive: &Drive, targets: &[f64]| {
        let mut q = vec![0.0; model.joints.len()];
        for (&j, &v) in drive.arm_joints().iter().zip(targets) {
            q[j] = v;
        }
        model.link_poses(&q)[hand_link].rotation
    };
    let yaw = 0.3;
    // Off (the scene's default): the gimbal changes nothing.
    let mut fixed = Drive::new(&scene, &model).unwrap();
    let home = fixed.home_view();
    let at_home = orientation(&fixed, fixed.home());
    let t = fixed.targets_turned(&home, &[yaw, 0.0, 0.0]).to_vec();
    assert!(orientation(&fixed, &t).angle_to(&at_home) < 1e-4);
    // On: the stylus turned about the Omni's −y (its yaw) turns the hand about the world's −z
    // (the Omni's y is the world's z), the point staying where the hand asks.
    if let Some(c) = &mut scene.cartesian {
        c.wrist_from_gimbal = true;
    }
    let mut turned = Drive::new(&scene, &model).unwrap();
    let mut t = Vec::new();
    for _ in 0..20 {
        t = turned.targets_turned(&home, &[yaw, 0.0, 0.0]).to_vec();
    }
    let want =
        nalgebra::UnitQuaternion::from_axis_angle(&-nalgebra::Vector3::z_axis(), yaw) * at_home;
    let got = orientation(&turned, &t);
    println!(
        "hand turned by {:.4} rad, off the expected by {:.1e} rad",
        got.angle_to(&at_home),
        got.angle_to(&want)
    );
    assert!(got.angle_to(&want) < 1e-3, "{}", got.angle_to(&want));
    let p = turned.end_effector(&t).unwrap();
    assert!(distance(p, turned.point_for(&home).unwrap()) < 1e-4);
}
