//! teletwin's twin as a ROS 2 robot (`teletwin remote --ros2`) against Eclipse Cyclone DDS, an
//! independent DDS implementation, through its Python binding (`scripts/setup_cyclonedds.sh`
//! puts it in `target/cyclonedds-venv`), with the ROS 2 topic and type names: the joint states
//! carry the URDF's joint names, the description is the URDF, a Cyclone publisher's commands move
//! the twin, and malformed commands are refused and counted.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};

fn python() -> Command {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/cyclonedds-venv/bin/python");
    assert!(
        venv.exists(),
        "Cyclone DDS for Python is not installed: run `bash scripts/setup_cyclonedds.sh` \
         (scripts/test.sh does)"
    );
    Command::new(venv)
}

#[test]
fn cyclone_dds_reads_the_twin_and_drives_it_over_ros2() {
    let (scene, _) = common::default_scene();
    // A domain of this test's own, so that other graphs on the machine do not meet it.
    let domain = (100 + std::process::id() % 100).to_string();
    let remote = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["remote", "--ros2", "--duration", "300"])
        .env("ROS_DOMAIN_ID", &domain)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let targets: Vec<String> = scene
        .arm
        .home_rad
        .iter()
        .map(|q| format!("{}", q + 0.15))
        .collect();
    // Both ends discovered on this machine only: teletwin by default, Cyclone as ROS 2's
    // ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST sets it up (loopback, unicast to the well-known
    // ports of this host).
    let localhost = "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
        <NetworkInterface address=\"127.0.0.1\"/></Interfaces><AllowMulticast>false</AllowMulticast>\
        </General><Discovery><ParticipantIndex>auto</ParticipantIndex><Peers>\
        <Peer address=\"127.0.0.1\"/></Peers></Discovery></Domain></CycloneDDS>";
    let peer = python()
        .env("CYCLONEDDS_URI", localhost)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/ros2_peer.py"))
        .args([&domain, &targets.join(","), "100"])
        .output()
        .unwrap();
    // Stop the robot (Ctrl-C) and take its report.
    let ok = Command::new("kill")
        .args(["-INT", &remote.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success());
    let remote = remote.wait_with_output().unwrap();
    let report = String::from_utf8_lossy(&remote.stdout).to_string();
    let said = String::from_utf8_lossy(&peer.stdout).to_string();
    assert!(
        peer.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&peer.stderr)
    );
    let seen: serde_json::Value = serde_json::from_str(said.trim()).unwrap();
    // The joint states name every servoed joint and the gripper, by their URDF names.
    let mut names = scene.arm.joints.clone();
    names.push(scene.arm.gripper_joint.clone());
    assert_eq!(seen["names"], serde_json::json!(names), "{said}");
    assert!(seen["states"].as_u64().unwrap() > 10, "{said}");
    // The description is the URDF text, received late (transient local).
    let urdf = std::fs::read_to_string(scene.urdf_path()).unwrap();
    assert_eq!(seen["description"]["robot"], true, "{said}");
    assert_eq!(
        seen["description"]["length"],
        urdf.chars().count(),
        "{said}"
    );
    // The object where the scene puts it (its centre half its height above the start), in the
    // world frame, with a unit quaternion.
    let object = &seen["object"];
    assert_eq!(object["frame"], "world", "{said}");
    let p: Vec<f64> = serde_json::from_value(object["position"].clone()).unwrap();
    let start = scene.object.start_m;
    let centre = [start[0], start[1], start[2] + scene.object.size_m[2] / 2.0];
    assert!(
        p.iter().zip(centre).all(|(a, b)| (a - b).abs() < 2e-3),
        "{p:?} vs {centre:?}"
    );
    assert!(
        (object["norm"].as_f64().unwrap() - 1.0).abs() < 1e-6,
        "{said}"
    );
    // The commands moved the twin to the targets.
    assert_eq!(seen["reached"], true, "{said}\n{report}");
    // The bad commands were refused, each by its reason, and the good ones applied.
    assert!(remote.status.success(), "{report}");
    assert!(
        report.contains("(by reason: length 1, not finite 1)"),
        "{report}"
    );
    assert!(report.contains("commands applied"), "{report}");
}
