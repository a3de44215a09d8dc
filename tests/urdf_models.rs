//! The robot models: both URDFs load and are physical; the Omni's URDF agrees with the
//! closed-form forward kinematics the filters use; malformed URDFs give errors naming the link or
//! joint.

use std::path::Path;

use proptest::prelude::*;
use teletwin::filters::omni;
use teletwin::sim::urdf::{JointKind, Model, UrdfError};

fn robot(name: &str) -> Model {
    Model::from_file(
        &Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("robots")
            .join(name),
    )
    .unwrap()
}

#[test]
fn arm_is_a_three_joint_arm_with_a_mimicking_gripper() {
    let m = robot("arm.urdf");
    let kinds: Vec<(&str, JointKind)> =
        m.joints.iter().map(|j| (j.name.as_str(), j.kind)).collect();
    assert_eq!(
        kinds,
        [
            ("base_yaw", JointKind::Revolute),
            ("shoulder_pitch", JointKind::Revolute),
            ("elbow_pitch", JointKind::Revolute),
            ("wrist", JointKind::Fixed),
            ("finger_left_joint", JointKind::Prismatic),
            ("finger_right_joint", JointKind::Prismatic),
        ]
    );
    let left = m.joint("finger_left_joint").unwrap();
    assert_eq!(
        m.joints[m.joint("finger_right_joint").unwrap()].mimic,
        Some((left, 1.0, 0.0))
    );
    for l in &m.links {
        assert!(l.mass > 0.0, "{} has no mass", l.name);
        assert!(
            !l.collisions.is_empty() && !l.visuals.is_empty(),
            "{} lacks geometry",
            l.name
        );
    }
    for j in &m.joints[..3] {
        assert!(
            j.effort > 0.0 && j.velocity > 0.0 && j.limits.0 < j.limits.1,
            "{}",
            j.name
        );
    }
    // Stretched out, the finger tips are 0.56 m from the shoulder, 0.13 m up.
    let poses = m.link_poses(&[0.0; 6]);
    let tip = poses[m.link("finger_left").unwrap()] * nalgebra::Point3::new(0.05, 0.0, 0.0);
    assert!(
        (tip.x - 0.56).abs() < 1e-12 && (tip.z - 0.13).abs() < 1e-12,
        "{tip}"
    );
    // Opening the gripper moves both fingers apart symmetrically.
    let mut q = [0.0; 6];
    q[left] = 0.02;
    let p = m.link_poses(&q);
    let yl = p[m.link("finger_left").unwrap()].translation.y;
    let yr = p[m.link("finger_right").unwrap()].translation.y;
    assert!(
        (yl - 0.02).abs() < 1e-12 && (yr + 0.02).abs() < 1e-12,
        "{yl} {yr}"
    );
    // A positive shoulder angle raises the arm.
    let mut q = [0.0; 6];
    q[1] = 0.5;
    let z = m.link_poses(&q)[m.link("forearm").unwrap()].translation.z;
    assert!(z > 0.13 + 0.1, "{z}");
}

proptest! {
    #[test]
    fn omni_urdf_matches_closed_form_kinematics(
        t1 in -0.98f64..0.98, t2 in -0.2f64..1.75, t3 in -0.8f64..1.25,
        g in prop::array::uniform3(-1.0f64..1.0),
    ) {
        let m = robot("omni.urdf");
        let u = omni::hdapi_to_urdf(&[t1, t2, t3]);
        let idx = |n: &str| m.joint(n).unwrap();
        let mut q = vec![0.0; m.joints.len()];
        q[idx("joint1")] = u[0];
        q[idx("joint2")] = u[1];
        q[idx("joint3")] = u[2];
        // The gimbal turns the stylus about the gimbal centre: it must not move the point.
        q[idx("gimbal1")] = g[0];
        q[idx("gimbal2")] = g[1];
        q[idx("gimbal3")] = g[2];
        let p = m.link_poses(&q)[m.link("stylus").unwrap()].translation.vector;
        let want = omni::forward_kinematics(&[t1, t2, t3]);
        for k in 0..3 {
            prop_assert!((p[k] - want[k]).abs() < 1e-9, "{p:?} vs {want:?}");
        }
    }
}

const LINK: &str = r#"<inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>"#;

fn urdf(body: &str) -> String {
    format!(r#"<?xml version="1.0"?><robot name="t">{body}</robot>"#)
}

fn link(name: &str) -> String {
    format!(r#"<link name="{name}">{LINK}</link>"#)
}

fn joint(name: &str, kind: &str, parent: &str, child: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

fn err(body: &str) -> UrdfError {
    Model::parse_str(&urdf(body)).unwrap_err()
}

#[test]
fn malformed_urdfs_name_the_link_or_joint() {
    let two = format!("{}{}", link("a"), link("b"));
    let e = err(&format!("{two}{}", joint("j1", "revolute", "a", "ghost")));
    assert_eq!(
        e.to_string(),
        "joint `j1`: child link `ghost` does not exist"
    );
    let e = err(&format!("{two}{}", joint("j1", "revolute", "nowhere", "b")));
    assert_eq!(
        e.to_string(),
        "joint `j1`: parent link `nowhere` does not exist"
    );
    let e = err(&format!(
        "{two}{}{}",
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "b", "a")
    ));
    assert!(
        matches!(e, UrdfError::Cycle { .. }) && e.to_string().contains("joint `j"),
        "{e}"
    );
    let three = format!("{two}{}{}", link("c"), link("d"));
    let e = err(&format!(
        "{three}{}{}{}",
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "c", "d"),
        joint("j3", "revolute", "d", "c")
    ));
    // A tree a–b plus a detached cycle c–d: one root, and a cycle named by one of its joints.
    assert!(
        matches!(&e, UrdfError::Cycle { joint } if joint == "j2" || joint == "j3"),
        "{e}"
    );
    let e = err(&format!(
        "{three}{}{}",
        joint("j1", "revolute", "a", "b"),
        joint("j2", "revolute", "c", "d")
    ));
    assert_eq!(
        e.to_string(),
        "a URDF needs exactly one root link (one with no parent joint); found a, c"
    );
    let e = err(&format!(
        "{}<link name=\"b\"><inertial><mass value=\"-2\"/><inertia ixx=\"1\" ixy=\"0\" ixz=\"0\" iyy=\"1\" iyz=\"0\" izz=\"1\"/></inertial></link>{}",
        link("a"),
        joint("j1", "revolute", "a", "b")
    ));
    assert!(e.to_string().starts_with("link `b`: mass -2"), "{e}");
    let e = err(&format!(
        "{}<link name=\"b\"><inertial><mass value=\"1\"/><inertia ixx=\"1\" ixy=\"0\" ixz=\"0\" iyy=\"1\" iyz=\"0\" izz=\"5\"/></inertial></link>{}",
        link("a"),
        joint("j1", "revolute", "a", "b")
    ));
    assert!(
        e.to_string().starts_with(
            "link `b`: inertia is not positive definite or violates the triangle inequality"
        ),
        "{e}"
    );
    let e = err(&format!("{two}{}", joint("j1", "floating", "a", "b")));
    assert_eq!(
        e.to_string(),
        "joint `j1`: type `floating` is not supported (revolute, continuous, prismatic, fixed)"
    );
    let e = err(&format!(
        "{}<link name=\"b\">{LINK}<visual><geometry><mesh filename=\"meshes/nothing.stl\"/></geometry></visual></link>{}",
        link("a"),
        joint("j1", "revolute", "a", "b")
    ));
    assert!(
        e.to_string()
            .starts_with("link `b`: mesh `meshes/nothing.stl` not found"),
        "{e}"
    );
    let e = err(&format!(
        "{two}<joint name=\"j1\" type=\"revolute\"><parent link=\"a\"/><child link=\"b\"/><axis xyz=\"0 0 0\"/><limit lower=\"0\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>"
    ));
    assert_eq!(e.to_string(), "joint `j1`: axis [0.0, 0.0, 0.0] is zero");
    let e = err(&format!("{two}{}", joint("j1", "screw", "a", "b")));
    assert_eq!(
        e.to_string(),
        "joint `j1`: type `screw` is not supported (revolute, continuous, prismatic, fixed)"
    );
    let e = Model::parse_str("<robot name=\"x\"><link name=\"a\"></robot>").unwrap_err();
    assert!(matches!(e, UrdfError::Parse { .. }), "{e}");
}

#[test]
fn named_materials_give_the_visuals_their_colours() {
    let m =
        Model::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/arm.urdf")).unwrap();
    let upper = m.link("upper_arm").unwrap();
    let rgba = m.links[upper].visuals[0]
        .rgba
        .expect("arm_orange is defined at robot level");
    assert_eq!(rgba, [0.95, 0.5, 0.1, 1.0]);
}
