//! `teletwin robot init`: an unseen arm doing the pick-and-place task from its URDF alone.
//!
//! Four arms nobody wrote a scene for, each a different gripper: pybullet_data's Franka Panda
//! (a prismatic two-finger gripper; also with its second finger's `<mimic>` taken out), its
//! xArm 6 (revolute fingers on a linkage, the finger joints mimicking a drive joint), its KUKA
//! iiwa (no gripper at all: one is attached), and `tests/fixtures/three_finger_arm.urdf` (a
//! thumb opposite two fingers, every knuckle and tip its own joint, nothing coupled). For each,
//! the scene `init` writes is read back from its file, nothing in it hangs free, and the scripted
//! operator's trial at 0 ms places the cube.

use std::path::{Path, PathBuf};
use std::process::Command;

use teletwin::sim::onboard::{init, InitOptions};
use teletwin::sim::{Model, Scene};
use teletwin::trial::{run_trial, TrialConfig};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn pybullet(rel: &str) -> PathBuf {
    assert!(
        root().join("target/pybullet_data/.pybullet-3.2.7").exists(),
        "pybullet_data is not unpacked: run `bash scripts/setup_pybullet_data.sh` (scripts/test.sh does)"
    );
    root().join("target/pybullet_data").join(rel)
}

/// `init` the arm into a scene file in `dir`, then read that file back as any scene.
fn onboard(urdf: &Path, dir: &Path, opts: &InitOptions) -> (Scene, Model, Vec<String>) {
    let path = dir.join("scene.toml");
    let made = init(urdf, &path, opts).unwrap_or_else(|e| panic!("{}: {e}", urdf.display()));
    std::fs::write(&path, &made.text).unwrap();
    let scene = Scene::from_file(&path).unwrap();
    let model = scene.model().unwrap();
    assert_eq!(
        scene.free_joints(&model),
        Vec::<String>::new(),
        "{}",
        made.text
    );
    (scene, model, made.notes)
}

/// The scripted operator's trial at 0 ms: placed, and in what time.
fn places(scene: &Scene, model: &Model, seed: u64) -> f64 {
    let mut cfg = TrialConfig {
        latency_ms: 0.0,
        filter: "hold".into(),
        ..Default::default()
    };
    cfg.operator.seed = seed;
    let r = run_trial(scene, model, &cfg).unwrap();
    assert!(r.metrics.success, "not placed: {:?}", r.events);
    let t = r.metrics.completion_s.unwrap();
    assert!(t < 30.0, "{t} s");
    t
}

#[test]
fn a_prismatic_two_finger_gripper_the_panda() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = pybullet("franka_panda/panda.urdf");
    let (scene, model, notes) = onboard(&urdf, dir.path(), &InitOptions::default());
    println!("{}", notes.join("\n"));
    assert_eq!(scene.arm.joints.len(), 7);
    assert_eq!(scene.arm.gripper_joint, "panda_finger_joint1");
    // Metres, open at the top of its 0–4 cm range.
    assert_eq!(
        (scene.arm.gripper_open_m, scene.arm.gripper_closed_m),
        (0.04, 0.0)
    );
    // Home inside every limit, as the twin checks when it is built.
    for (name, q) in scene.arm.joints.iter().zip(&scene.arm.home_rad) {
        let (lo, hi) = model.joints[model.joint(name).unwrap()].limits;
        assert!(*q > lo && *q < hi, "{name}: {q} outside {lo}..{hi}");
    }
    println!("placed in {:.1} s", places(&scene, &model, 1));
}

#[test]
fn a_second_finger_without_a_mimic_is_coupled_by_the_scene() {
    // The Panda with its second finger's <mimic> taken out (mesh paths made absolute so the
    // copy can live elsewhere).
    let dir = tempfile::tempdir().unwrap();
    let meshes = pybullet("franka_panda/meshes");
    let text = std::fs::read_to_string(pybullet("franka_panda/panda.urdf"))
        .unwrap()
        .replace("<mimic joint=\"panda_finger_joint1\"/>", "")
        .replace("package://meshes/", &format!("{}/", meshes.display()))
        .replace(
            "filename=\"meshes/",
            &format!("filename=\"{}/", meshes.display()),
        );
    let urdf = dir.path().join("panda_uncoupled.urdf");
    std::fs::write(&urdf, text).unwrap();
    let (scene, model, _) = onboard(&urdf, dir.path(), &InitOptions::default());
    assert_eq!(
        scene.arm.gripper_mimic.get("panda_finger_joint2"),
        Some(&[1.0, 0.0])
    );
    places(&scene, &model, 2);
}

#[test]
fn revolute_fingers_on_a_linkage_the_xarm() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = pybullet("xarm/xarm6_with_gripper.urdf");
    let (scene, model, notes) = onboard(&urdf, dir.path(), &InitOptions::default());
    println!("{}", notes.join("\n"));
    assert_eq!(scene.arm.joints.len(), 6);
    assert_eq!(scene.arm.gripper_joint, "drive_joint");
    // Radians; the xArm's gripper is open at 0 and closed at 0.85 (its range's lower end is
    // the open one, which the range alone does not say).
    assert_eq!(
        (scene.arm.gripper_open_m, scene.arm.gripper_closed_m),
        (0.0, 0.85)
    );
    // Its inertias need a repair, and the scene asks for it.
    assert_eq!(
        scene.physics.inertia,
        teletwin::sim::urdf::InertiaRepair::Balance
    );
    println!("placed in {:.1} s", places(&scene, &model, 1));
}

#[test]
fn a_three_finger_hand_with_every_joint_its_own() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = root().join("tests/fixtures/three_finger_arm.urdf");
    let (scene, model, notes) = onboard(&urdf, dir.path(), &InitOptions::default());
    println!("{}", notes.join("\n"));
    assert_eq!(scene.arm.gripper_joint, "thumb_knuckle");
    // The two fingers opposite the thumb close as it closes (their knuckles turn the other
    // way about the same axis); the tips are held straight.
    let m = &scene.arm.gripper_mimic;
    assert_eq!(m.get("finger_a_knuckle"), Some(&[-1.0, 0.0]), "{m:?}");
    assert_eq!(m.get("finger_b_knuckle"), Some(&[-1.0, 0.0]), "{m:?}");
    for tip in [
        "thumb_tip_joint",
        "finger_a_tip_joint",
        "finger_b_tip_joint",
    ] {
        assert_eq!(m.get(tip), Some(&[0.0, 0.0]), "{tip}: {m:?}");
    }
    // The fingers close toward the thumb: at the closed target the fingertips are nearer
    // each other than open.
    let tips = |thumb: f64| {
        let mut q = vec![0.0; model.joints.len()];
        q[model.joint("thumb_knuckle").unwrap()] = thumb;
        let poses = model.link_poses(&q);
        let at = |l: &str| poses[model.link(l).unwrap()].translation.vector;
        (at("thumb_tip") - at("finger_a_tip")).norm()
    };
    assert!(tips(scene.arm.gripper_closed_m) < tips(scene.arm.gripper_open_m));
    println!("placed in {:.1} s", places(&scene, &model, 3));
}

#[test]
fn an_arm_without_a_gripper_gets_one_attached() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = pybullet("kuka_iiwa/model.urdf");
    let (scene, model, notes) = onboard(&urdf, dir.path(), &InitOptions::default());
    println!("{}", notes.join("\n"));
    let attached = scene.arm.attached_gripper.as_ref().unwrap();
    assert_eq!(attached.link, "lbr_iiwa_link_7");
    assert_eq!(scene.arm.gripper_joint, "attached_finger_left_joint");
    assert!(notes.iter().any(|n| n.contains("no gripper in the URDF")));
    places(&scene, &model, 1);
}

#[test]
fn what_cannot_be_onboarded_is_said_with_what_to_change() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = root().join("tests/fixtures/three_finger_arm.urdf");
    let path = dir.path().join("s.toml");
    let with = |gripper: &[&str]| {
        let opts = InitOptions {
            gripper: gripper.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        };
        init(&urdf, &path, &opts).unwrap_err().to_string()
    };
    let e = with(&["thumb_knucle"]);
    assert!(e.contains("`thumb_knucle` is not a joint"), "{e}");
    // A finger tip named as the gripper: its one finger has nothing on its other side.
    let e = with(&["thumb_tip_joint"]);
    assert!(e.contains("one side"), "{e}");
    let opts = InitOptions {
        ee: Some("upper_arm".into()),
        ..Default::default()
    };
    let e = init(&urdf, &path, &opts).unwrap_err().to_string();
    assert!(e.contains("moves between `upper_arm`"), "{e}");
}

#[test]
fn the_command_writes_the_scene_and_the_trials_run_on_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("hand.toml");
    let urdf = root().join("tests/fixtures/three_finger_arm.urdf");
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_teletwin"))
            .args(args)
            .output()
            .unwrap()
    };
    let init_args = [
        "robot",
        "init",
        urdf.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    let o = run(&init_args);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(stdout.matches("placed in").count(), 2, "{stdout}");
    assert!(out.exists());
    // A second time it keeps the file it wrote, unless told.
    let o = run(&init_args);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    // The task on it, as `trials --scene` runs any scene.
    let results = dir.path().join("trials");
    let o = run(&[
        "trials",
        "--scene",
        out.to_str().unwrap(),
        "--latency-ms",
        "0",
        "--filter",
        "hold",
        "--repeats",
        "1",
        "--out",
        results.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(results.join("trials.csv")).unwrap();
    let row = csv.lines().nth(1).unwrap();
    assert_eq!(row.split(',').nth(4), Some("true"), "{csv}");
}

#[test]
fn a_ur5_from_a_second_collection_its_meshes_behind_package_paths() {
    // example-robot-data's UR5 (`scripts/setup_pybullet_data.sh` unpacks it): meshes named
    // `package://example-robot-data/robots/…`, found by the folder's name; no gripper of its
    // own (its `ur5_gripper.urdf`'s is fixed), so one is attached.
    let erd = root().join("target/example-robot-data");
    assert!(
        erd.join(".example-robot-data-6.0.0").exists(),
        "example-robot-data is not unpacked: run `bash scripts/setup_pybullet_data.sh`"
    );
    let dir = tempfile::tempdir().unwrap();
    let urdf = erd.join("robots/ur_description/urdf/ur5_robot.urdf");
    let (scene, model, notes) = onboard(&urdf, dir.path(), &InitOptions::default());
    println!("{}", notes.join("\n"));
    assert_eq!(scene.arm.joints.len(), 6);
    assert!(scene.arm.attached_gripper.is_some());
    places(&scene, &model, 4);
}

#[test]
fn a_package_folder_on_the_command_line_is_read_from_where_the_command_runs() {
    // The UR5's URDF copied away from its collection: its `package://example-robot-data/…`
    // meshes are found only through `--package-path target`, relative to the working folder
    // (it was read against the URDF's folder before).
    let erd = root().join("target/example-robot-data");
    assert!(erd.join(".example-robot-data-6.0.0").exists());
    let dir = tempfile::tempdir().unwrap();
    let urdf = dir.path().join("ur5.urdf");
    std::fs::copy(erd.join("robots/ur_description/urdf/ur5_robot.urdf"), &urdf).unwrap();
    let check = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_teletwin"))
            .current_dir(root())
            .args(["robot", "check", urdf.to_str().unwrap()])
            .args(extra)
            .output()
            .unwrap()
    };
    let o = check(&[]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("not found"));
    let o = check(&["--package-path", "target"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
}
