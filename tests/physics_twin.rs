//! The physics twin: servo step response, grasping by friction, placing, pushing, the table,
//! determinism.

mod common;

use std::path::Path;

use teletwin::sim::script::{self, Script};
use teletwin::sim::{Model, Scene, Twin};

fn scene() -> Scene {
    Scene::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml")).unwrap()
}

fn twin(scene: &Scene) -> Twin {
    let model = Model::from_file(&scene.urdf_path()).unwrap();
    Twin::new(scene, &model).unwrap()
}

fn pick_place() -> Script {
    Script::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place_script.csv"))
        .unwrap()
}

/// Step one joint by +20° from home and return (settling time to within 0.5° for good, overshoot
/// as a fraction of the step).
fn step_response(joint: usize) -> (f64, f64) {
    let s = scene();
    let mut t = twin(&s);
    let home = s.arm.home3();
    t.run_until(0.3);
    let start = t.arm_state()[joint].q;
    let step = 20f64.to_radians();
    let mut target = home;
    target[joint] += step;
    t.set_arm_targets(&target);
    let t0 = t.time();
    let mut last_outside = t0;
    let mut peak: f64 = 0.0;
    while t.time() < t0 + 2.0 {
        t.step();
        let q = t.arm_state()[joint].q;
        peak = peak.max(q - start);
        if (q - target[joint]).abs() > 0.5f64.to_radians() {
            last_outside = t.time();
        }
    }
    (last_outside - t0, (peak - step).max(0.0) / step)
}

#[test]
fn each_arm_joint_settles_after_a_20_degree_step() {
    for (joint, name) in ["base yaw", "shoulder", "elbow"].iter().enumerate() {
        let (settle, overshoot) = step_response(joint);
        println!(
            "{name}: settles within 0.5° in {settle:.3} s, overshoot {:.1} %",
            overshoot * 100.0
        );
        assert!(settle < 0.6, "{name}: settling {settle} s");
        assert!(overshoot < 0.15, "{name}: overshoot {overshoot}");
    }
}

#[test]
fn grasp_lift_and_hold_by_friction_alone() {
    let s = scene();
    let mut t = twin(&s);
    let plan = pick_place();
    let home = s.arm.home3();
    let wrist = t.model().link("wrist_link").unwrap();
    let z0 = t.object_pose().translation.z;
    let drive_until = |t: &mut Twin, end: f64| plan.drive(t, &home, end);
    // Closed at 3.2 s, lifted by 4.2 s: hold 2 s.
    drive_until(&mut t, 4.3);
    assert!(
        t.grasped(),
        "not grasped after the lift: forces {:?}",
        t.finger_forces()
    );
    let lifted = t.object_pose().translation.z - z0;
    assert!(lifted >= 0.1, "lifted only {lifted} m");
    let rel0 = (t.link_pose(wrist).inverse() * t.object_pose())
        .translation
        .vector;
    drive_until(&mut t, 6.3);
    let rel1 = (t.link_pose(wrist).inverse() * t.object_pose())
        .translation
        .vector;
    let slip = (rel1 - rel0).norm();
    println!(
        "lifted {lifted:.4} m; slip over the 2 s hold {:.2} mm",
        slip * 1e3
    );
    assert!(t.grasped());
    assert!(slip < 0.005, "slipped {slip} m in the fingers");
    // The grasp started when the fingers closed, not before.
    let first = t.grasp_events().first().copied().unwrap();
    assert!(
        first.1 && first.0 > 2.5 && first.0 < 3.3,
        "{:?}",
        t.grasp_events()
    );
}

#[test]
fn carried_and_released_the_object_rests_in_the_target() {
    let s = scene();
    let mut t = twin(&s);
    let report = script::run(&mut t, &s, &pick_place(), 1.0);
    assert!(report.in_target, "object ended at {:?}", report.object_m);
    // Both fingers touched once and let go once.
    let starts = report.contacts.iter().filter(|e| e.started).count();
    let stops = report.contacts.iter().filter(|e| !e.started).count();
    assert!(starts >= 2 && stops >= 2, "{:?}", report.contacts);
    assert_eq!(
        report.grasps.iter().filter(|g| g.1).count(),
        1,
        "{:?}",
        report.grasps
    );
}

#[test]
fn a_sweeping_arm_pushes_the_object_and_never_enters_the_table() {
    let s = scene();
    let mut t = twin(&s);
    // Lower the open gripper beside the cube (yaw −0.35 rad), sweep the base through it, then
    // press the fingers down into the table with the shoulder.
    let low = [-0.35, 0.7794, -2.0942];
    let start = t.object_pose().translation.vector;
    let finger = t.model().link("finger_left").unwrap();
    let mut lowest = f64::INFINITY;
    let mut k = 0;
    while t.time() < 5.0 {
        let u = script::min_jerk(t.time() / 1.5);
        let mut q = s.arm.home3();
        for i in 0..3 {
            q[i] += (low[i] - q[i]) * u;
        }
        if t.time() > 1.5 {
            q[0] = -0.35 + 0.7 * script::min_jerk((t.time() - 1.5) / 1.5);
        }
        if t.time() > 3.0 {
            q[1] -= 0.3 * script::min_jerk((t.time() - 3.0) / 1.0);
        }
        t.set_arm_targets(&q);
        t.step();
        k += 1;
        if k % 10 == 0 {
            // The finger box's lowest corner: its frame origin is at its top-back edge.
            let p = t.link_pose(finger);
            for dx in [0.0, 0.05] {
                for dz in [-0.015, 0.015] {
                    lowest = lowest.min((p * nalgebra::Point3::new(dx, 0.005, dz)).z);
                }
            }
        }
    }
    let moved = (t.object_pose().translation.vector - start).norm();
    let pressing = t.arm_state()[1];
    println!("object pushed {moved:.3} m; lowest finger corner {lowest:.4} m; shoulder torque pressing {:.2} N·m", pressing.effort);
    assert!(
        moved > 0.02,
        "the arm swept through the object without moving it ({moved} m)"
    );
    assert!(
        pressing.effort.abs() > 2.0,
        "the fingers were not pressed into the table"
    );
    assert!(lowest > -0.003, "a finger went {lowest} m into the table");
}

#[test]
fn the_same_inputs_give_bit_identical_states() {
    let s = scene();
    let run = || {
        let mut t = twin(&s);
        let plan = pick_place();
        let mut trace = Vec::new();
        while t.time() < 4.5 {
            let (q, closed) = plan.at(t.time(), &s.arm.home3());
            t.set_arm_targets(&q);
            t.set_gripper_closed(closed);
            t.step();
            let o = t.object_pose();
            trace.push((o.translation.vector, t.arm_q(), t.finger_forces()));
        }
        trace
    };
    let (a, b) = (run(), run());
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert!(x.0 == y.0 && x.1 == y.1 && x.2 == y.2, "runs diverged");
    }
}

#[test]
fn a_scene_naming_a_missing_joint_is_an_error() {
    let mut s = scene();
    s.arm.joints[1] = "shoulder".into();
    let model = Model::from_file(&s.urdf_path()).unwrap();
    let e = Twin::new(&s, &model).err().unwrap().to_string();
    assert_eq!(
        e,
        "scene: arm joint `shoulder` is not a revolute or prismatic joint of the URDF"
    );
}

#[test]
fn a_cube_carried_by_a_moving_arm_for_10_s_does_not_creep_out() {
    let s = scene();
    let mut t = twin(&s);
    let wrist = t.model().link("wrist_link").unwrap();
    let swing = script::carry_swing(&mut t, &pick_place(), &s.arm.home3(), 4.3, wrist, 10.0);
    println!(
        "creep while carried: {:.1} mm over 10 s ({:.2} mm/s), turned {:.3} rad in the fingers",
        swing.creep_m * 1e3,
        swing.creep_m_per_s() * 1e3,
        swing.turned_rad
    );
    // Held all the way, creeping less than 1 mm/s and turning less than 0.1 rad (the
    // settings used before the solver was chosen by measurement: 1.7 mm/s, 0.43 rad).
    assert_eq!(swing.dropped_at_s, None, "{swing:?}");
    assert!(swing.grasped_at_end, "{swing:?}");
    assert!(swing.creep_m_per_s() < 1e-3, "{swing:?}");
    assert!(swing.turned_rad < 0.1, "{swing:?}");
}

/// Regression: a gripper command given while the arm's targets did not change was never applied
/// (the servo update was only flagged by arm targets).
#[test]
fn the_gripper_obeys_a_command_with_the_arm_at_rest() {
    let s = scene();
    let mut t = twin(&s);
    t.run_until(0.5);
    t.set_gripper_closed(true);
    t.run_until(0.8);
    assert!(
        (t.gripper_state().q - s.arm.gripper_closed_m).abs() < 1e-3,
        "{}",
        t.gripper_state().q
    );
    t.set_gripper_closed(false);
    t.run_until(1.1);
    assert!(
        (t.gripper_state().q - s.arm.gripper_open_m).abs() < 1e-3,
        "{}",
        t.gripper_state().q
    );
}

#[test]
fn mesh_collision_geometry_grasps_like_the_primitive() {
    // The same arm, its first finger's collision box given as an STL mesh instead.
    let dir = tempfile::tempdir().unwrap();
    let urdf = common::arm_with_finger_mesh(dir.path(), "collision", "");
    let mut s = scene();
    s.arm.urdf = urdf;
    let model = Model::from_file(&s.urdf_path()).unwrap();
    let mut t = Twin::new(&s, &model).unwrap();
    let report = script::run(&mut t, &s, &pick_place(), 1.0);
    assert!(report.in_target, "object ended at {:?}", report.object_m);
    // A mesh that is not one: an error naming the link.
    std::fs::write(dir.path().join("finger.stl"), b"solid nothing\nendsolid\n").unwrap();
    let model = Model::from_file(&s.urdf_path()).unwrap();
    let e = Twin::new(&s, &model).err().unwrap().to_string();
    assert!(
        e.starts_with("link `finger_left`: collision mesh:") && e.contains("finger.stl"),
        "{e}"
    );
}

/// A home pose outside a joint's limits is refused, naming the joint, its limits and a pose
/// within them (an unseen arm's first scene, with all zeros, met this silently).
#[test]
fn a_home_pose_outside_the_joints_limits_is_refused_with_what_to_change() {
    let mut s = scene();
    let model = Model::from_file(&s.urdf_path()).unwrap();
    let j = model.joint(&s.arm.joints[1]).unwrap();
    let (lower, upper) = model.joints[j].limits;
    assert!(upper.is_finite(), "the test needs a limited joint");
    s.arm.home_rad[1] = upper + 0.5;
    let e = Twin::new(&s, &model).err().expect("refused").to_string();
    assert!(e.contains(&format!("joint `{}`", s.arm.joints[1])), "{e}");
    assert!(e.contains("outside its limits"), "{e}");
    // The suggestion is within the limits.
    let suggest: f64 = e
        .rsplit("(e.g. ")
        .next()
        .and_then(|t| t.trim_end_matches(')').parse().ok())
        .unwrap_or_else(|| panic!("no suggestion in: {e}"));
    assert!(suggest > lower && suggest < upper, "{suggest} in {e}");
}

/// A movable joint nothing drives (a second finger without a `<mimic>`) is named, so that a
/// trial does not silently drop the object; the shipped scenes have none.
#[test]
fn joints_nothing_drives_are_named() {
    let s = scene();
    let model = Model::from_file(&s.urdf_path()).unwrap();
    assert_eq!(s.free_joints(&model), Vec::<String>::new());
    let panda = Scene::from_file(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/panda_pick_place.toml"),
    )
    .unwrap();
    assert_eq!(
        panda.free_joints(&panda.model().unwrap()),
        Vec::<String>::new()
    );
    // The same arm with a finger tip on a revolute joint of its own.
    let text = std::fs::read_to_string(s.urdf_path()).unwrap();
    let tip = format!(
        "<link name=\"tip\"><inertial><mass value=\"0.01\"/><inertia ixx=\"1e-6\" iyy=\"1e-6\" izz=\"1e-6\" ixy=\"0\" ixz=\"0\" iyz=\"0\"/></inertial></link>\
         <joint name=\"tip_joint\" type=\"revolute\"><parent link=\"{}\"/><child link=\"tip\"/>\
         <axis xyz=\"0 0 1\"/><limit lower=\"-1\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint></robot>",
        model.links[model.joints[model.joint(&s.arm.gripper_joint).unwrap()].child].name
    );
    let with_tip = Model::parse_str(&text.replace("</robot>", &tip)).unwrap();
    assert_eq!(s.free_joints(&with_tip), vec!["tip_joint".to_string()]);
}
