//! The robot models: both URDFs load and are physical; the Omni's URDF agrees with the
//! closed-form forward kinematics the filters use; malformed URDFs give errors naming the link or
//! joint.

use std::path::Path;

use proptest::prelude::*;
use teletwin::filters::omni;
use teletwin::sim::urdf::{InertiaRepair, JointKind, LoadOptions, Model, UrdfError};

mod common;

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
    // A fixed joint has no axis to check (pybullet_data's Panda gives its flange a zero one).
    let m = Model::parse_str(&urdf(&format!(
        "{two}<joint name=\"j1\" type=\"fixed\"><parent link=\"a\"/><child link=\"b\"/><axis xyz=\"0 0 0\"/></joint>"
    )))
    .unwrap();
    assert_eq!(m.joints[0].kind, teletwin::sim::urdf::JointKind::Fixed);
    // A lower limit above the upper one means no limit (Bullet's rule), noted.
    let m = Model::parse_str(&urdf(&format!(
        "{two}<joint name=\"j1\" type=\"prismatic\"><parent link=\"a\"/><child link=\"b\"/><axis xyz=\"1 0 0\"/><limit lower=\"1\" upper=\"-1\" effort=\"1\" velocity=\"1\"/></joint>"
    )))
    .unwrap();
    assert_eq!(m.joints[0].limits, (f64::NEG_INFINITY, f64::INFINITY));
    assert!(
        m.notes.iter().any(|n| n.contains("taken as no limit")),
        "{:?}",
        m.notes
    );
    let e = err(&format!("{two}{}", joint("j1", "screw", "a", "b")));
    assert_eq!(
        e.to_string(),
        "joint `j1`: type `screw` is not supported (revolute, continuous, prismatic, fixed)"
    );
    let e = Model::parse_str("<robot name=\"x\"><link name=\"a\"></robot>").unwrap_err();
    assert!(matches!(e, UrdfError::Parse { .. }), "{e}");
    // A xacro file is named as one, with what to do, instead of a missing root link.
    let xacro = "<robot name=\"arm\" xmlns:xacro=\"http://www.ros.org/wiki/xacro\">\
        <xacro:include filename=\"arm.xacro\"/><xacro:arm prefix=\"\"/></robot>";
    let e = Model::parse_str(xacro).unwrap_err();
    assert!(matches!(e, UrdfError::Xacro { .. }), "{e}");
    assert!(e.to_string().contains("expand it first"), "{e}");
    assert!(e.to_string().contains("`<xacro:`"), "{e}");
    // A macro in a comment is no macro.
    let commented = format!("<!-- <xacro:arm/> -->{}", urdf(&link("a")));
    Model::parse_str(&commented).unwrap();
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

/// A two-link URDF whose second link's visual is the mesh `filename`, written to `path`.
fn write_meshed(path: &Path, filename: &str) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    let body = format!(
        "{}<link name=\"b\">{LINK}<visual><geometry><mesh filename=\"{filename}\"/></geometry></visual></link>{}",
        link("a"),
        joint("j1", "revolute", "a", "b")
    );
    std::fs::write(path, urdf(&body)).unwrap();
}

fn put_mesh(path: &Path) {
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    std::fs::write(path, common::box_stl([0.1; 3], [0.0; 3])).unwrap();
}

fn quiet() -> LoadOptions {
    // No environment: the test says where packages are.
    LoadOptions::default()
}

fn mesh_of(m: &Model) -> std::path::PathBuf {
    match &m.links[1].visuals[0].shape {
        teletwin::sim::urdf::Shape::Mesh { path, .. } => path.clone(),
        s => panic!("{s:?}"),
    }
}

#[test]
fn package_meshes_resolve_as_ros_and_pybullet_resolve_them() {
    let d = tempfile::tempdir().unwrap();
    let d = d.path();
    // The Panda of pybullet_data: `package://meshes/…` with meshes/ beside the URDF.
    let panda = d.join("franka_panda/panda.urdf");
    write_meshed(&panda, "package://meshes/collision/link0.stl");
    put_mesh(&d.join("franka_panda/meshes/collision/link0.stl"));
    let m = Model::load(&panda, &quiet()).unwrap();
    assert_eq!(
        mesh_of(&m),
        d.join("franka_panda/meshes/collision/link0.stl")
    );
    // The xArm: `package://xarm_description/…` with the package folder beside the URDF.
    let xarm = d.join("xarm/xarm6_robot.urdf");
    write_meshed(&xarm, "package://xarm_description/meshes/base.stl");
    put_mesh(&d.join("xarm/xarm_description/meshes/base.stl"));
    assert!(Model::load(&xarm, &quiet()).is_ok());
    // A package above the URDF's folder (a description package's urdf/ subfolder).
    let nested = d.join("my_robot/urdf/robot.urdf");
    write_meshed(&nested, "package://my_robot/meshes/b.stl");
    put_mesh(&d.join("my_robot/meshes/b.stl"));
    assert_eq!(
        mesh_of(&Model::load(&nested, &quiet()).unwrap()),
        d.join("my_robot/meshes/b.stl")
    );
    // Elsewhere: through ROS_PACKAGE_PATH, AMENT_PREFIX_PATH or a scene's package folder.
    let lone = d.join("lone/robot.urdf");
    write_meshed(&lone, "package://far_pkg/meshes/c.stl");
    let e = Model::load(&lone, &quiet()).unwrap_err().to_string();
    put_mesh(&d.join("ros/src/far_pkg/meshes/c.stl"));
    let ros = LoadOptions {
        ros_package_path: Some(format!("/nonexistent:{}", d.join("ros/src").display())),
        ..quiet()
    };
    assert!(Model::load(&lone, &ros).is_ok());
    put_mesh(&d.join("install/share/far_pkg/meshes/c.stl"));
    let ament = LoadOptions {
        ament_prefix_path: Some(d.join("install").display().to_string()),
        ..quiet()
    };
    assert_eq!(
        mesh_of(&Model::load(&lone, &ament).unwrap()),
        d.join("install/share/far_pkg/meshes/c.stl")
    );
    let configured = LoadOptions {
        package_paths: vec![d.join("ros/src/far_pkg")],
        ..quiet()
    };
    assert!(Model::load(&lone, &configured).is_ok());
    // Not found: every place looked in is named, the last one the URDF's own folder.
    assert!(
        e.starts_with("link `b`: mesh `package://far_pkg/meshes/c.stl` not found (looked in: "),
        "{e}"
    );
    assert!(
        e.contains(&d.join("lone/far_pkg/meshes/c.stl").display().to_string()),
        "{e}"
    );
    assert!(
        e.trim_end_matches(')')
            .ends_with(&d.join("lone/meshes/c.stl").display().to_string()),
        "{e}"
    );
    let tried = teletwin::sim::urdf::mesh_candidates(
        "package://far_pkg/meshes/c.stl",
        Some(&d.join("lone")),
        &ament,
    );
    assert_eq!(tried[0], d.join("install/share/far_pkg/meshes/c.stl"));
    // file:// and plain relative paths.
    let f = d.join("f/robot.urdf");
    write_meshed(&f, &format!("file://{}", d.join("f/abs.stl").display()));
    put_mesh(&d.join("f/abs.stl"));
    assert!(Model::load(&f, &quiet()).is_ok());
}

#[test]
fn massless_links_are_frames_and_bad_inertias_can_be_balanced_with_a_note() {
    // A fixed base of mass 0 with an inertia, as the KUKA iiwa of pybullet_data has.
    let body = format!(
        "<link name=\"base\"><inertial><mass value=\"0\"/><inertia ixx=\"0.1\" ixy=\"0\" ixz=\"0\" iyy=\"0.1\" iyz=\"0\" izz=\"0.1\"/></inertial></link>{}{}",
        link("b"),
        joint("j1", "revolute", "base", "b")
    );
    let m = Model::parse_str(&urdf(&body)).unwrap();
    assert_eq!(m.links[0].mass, 0.0);
    assert_eq!(m.notes.len(), 1);
    assert!(
        m.notes[0].contains("link `base`: mass 0 with an inertia"),
        "{:?}",
        m.notes
    );
    // Principal moments 0.00306, 0.02364, 0.02690 (the xArm link2's: off by 1 %).
    let bad = format!(
        "{}<link name=\"b\"><inertial><mass value=\"1\"/><inertia ixx=\"0.00306\" ixy=\"0\" ixz=\"0\" iyy=\"0.02364\" iyz=\"0\" izz=\"0.0269\"/></inertial></link>{}",
        link("a"),
        joint("j1", "revolute", "a", "b")
    );
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("r.urdf");
    std::fs::write(&p, urdf(&bad)).unwrap();
    let e = Model::load(&p, &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("violates the triangle inequality") && e.contains("inertia = \"balance\""),
        "{e}"
    );
    let balanced = LoadOptions {
        inertia: InertiaRepair::Balance,
        ..Default::default()
    };
    let m = Model::load(&p, &balanced).unwrap();
    let mean = (0.00306 + 0.02364 + 0.0269) / 3.0;
    assert!((m.links[1].inertia[(0, 0)] - mean).abs() < 1e-12);
    assert!(
        m.notes.iter().any(|n| n.contains("set to their mean")),
        "{:?}",
        m.notes
    );
    // From the geometry: a 1 kg link whose inertia is all zeros, with a 0.1 × 0.2 × 0.3 m box
    // centred 5 cm along x from its centre of mass, takes the box's inertia about that centre
    // (m/12 (b² + c²) and so on, plus m d² about the axes across the offset).
    let zero = format!(
        "{}<link name=\"b\"><inertial><mass value=\"1\"/><inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/></inertial><collision><origin xyz=\"0.05 0 0\"/><geometry><box size=\"0.1 0.2 0.3\"/></geometry></collision></link>{}",
        link("a"),
        joint("j1", "revolute", "a", "b")
    );
    std::fs::write(&p, urdf(&zero)).unwrap();
    // Zeros have no mean to balance to; with no way to compute its shapes' inertia either, the
    // error says what `balance` could not do and what would (not `balance` again).
    let e = Model::load(&p, &balanced).unwrap_err().to_string();
    assert!(
        e.contains("`balance` cannot mend it") && e.contains("from-geometry"),
        "{e}"
    );
    // Without a way to compute the shapes' inertia, the reader says so rather than guess.
    let without = LoadOptions {
        inertia: InertiaRepair::FromGeometry,
        ..Default::default()
    };
    let e = Model::load(&p, &without).unwrap_err().to_string();
    assert!(e.contains("geometry_inertia"), "{e}");
    let from_geometry = LoadOptions {
        inertia: InertiaRepair::FromGeometry,
        geometry_inertia: Some(teletwin::sim::shapes::TWIN_INERTIA),
        ..Default::default()
    };
    let m = Model::load(&p, &from_geometry).unwrap();
    let i = m.links[1].inertia;
    let want = [
        (0.04 + 0.09) / 12.0,
        (0.01 + 0.09) / 12.0 + 0.0025,
        (0.01 + 0.04) / 12.0 + 0.0025,
    ];
    for k in 0..3 {
        assert!((i[(k, k)] - want[k]).abs() < 1e-6, "{i} against {want:?}");
    }
    assert!(i[(0, 1)].abs() < 1e-9 && i[(1, 2)].abs() < 1e-9, "{i}");
    assert!(
        m.notes.iter().any(|n| n.contains("collision shapes")),
        "{:?}",
        m.notes
    );
    // Without collision shapes there is nothing to take it from (a sensor's frame given a mass):
    // strictly the error, naming the repairs; with one, a 1 cm sphere's inertia of its mass,
    // noted.
    let bare = zero.replace(
        "<collision><origin xyz=\"0.05 0 0\"/><geometry><box size=\"0.1 0.2 0.3\"/></geometry></collision>",
        "",
    );
    std::fs::write(&p, urdf(&bare)).unwrap();
    let e = Model::load(&p, &LoadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("from-geometry"), "{e}");
    for repair in [&from_geometry, &balanced] {
        let m = Model::load(&p, repair).unwrap();
        assert!((m.links[1].inertia[(0, 0)] - 0.4 * 1.0 * 1e-4).abs() < 1e-12);
        assert!(
            m.notes.iter().any(|n| n.contains("1 cm sphere")),
            "{:?}",
            m.notes
        );
    }
    // The scene key does the same.
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("scenes/pick_place.toml")).unwrap();
    let with = text.replace("[physics]", "[physics]\ninertia = \"balance\"");
    let scene = teletwin::sim::Scene::parse_str(&with, "t").unwrap();
    assert_eq!(scene.urdf_options().inertia, InertiaRepair::Balance);
}

/// What pybullet reads and the twin once refused: a mimic of a joint that is not there (the
/// mimic is left out, noted; the joint moves on its own), and a massive link whose moments are
/// rounding noise about zero (iCub's head: ±2.4e-35 kg·m²), which a repair treats as no
/// inertia at all.
#[test]
fn a_mimic_of_nothing_and_an_inertia_of_rounding_noise_are_read_as_pybullet_reads_them() {
    let body = format!(
        "{}<link name=\"b\"><inertial><mass value=\"0.2\"/><inertia ixx=\"2.4e-35\" ixy=\"0\" ixz=\"0\" iyy=\"-2.4e-35\" iyz=\"0\" izz=\"0\"/></inertial></link>{}",
        link("a"),
        joint("j1", "revolute", "a", "b").replace(
            "</joint>",
            "<mimic joint=\"index_q1\" multiplier=\"1\"/></joint>"
        )
    );
    let m = Model::parse_str(&urdf(&body));
    let e = m.err().map(|e| e.to_string()).unwrap_or_default();
    assert!(e.contains("link `b`") && e.contains("triangle"), "{e}");
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("r.urdf");
    std::fs::write(&p, urdf(&body)).unwrap();
    let balanced = LoadOptions {
        inertia: InertiaRepair::Balance,
        ..Default::default()
    };
    let m = Model::load(&p, &balanced).unwrap();
    assert!(m.joints[0].mimic.is_none());
    let notes = m.notes.join("\n");
    assert!(
        notes.contains("mimics joint `index_q1`, which does not exist"),
        "{notes}"
    );
    assert!(notes.contains("given a 1 cm sphere's"), "{notes}");
    assert!(m.links[1].inertia[(0, 0)] > 0.0);
}
