//! Every URDF that pybullet ships (`pybullet_data`, 1 095 files; `scripts/setup_pybullet_data.sh`
//! unpacks the pybullet 3.2.7 wheel's copy into `target/pybullet_data`, and scripts/test.sh runs
//! it): each loads, or fails with one of the loader's errors, which names the link, joint or file
//! at fault (for the parser's refusals, the element and its line). None panics. The tally, strict
//! and with the inertia repair, and the parser's refusals are printed (`cargo test --release
//! --test urdf_corpus -- --nocapture`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use teletwin::sim::urdf::{InertiaRepair, LoadOptions, Model, UrdfError};

fn corpus() -> PathBuf {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/pybullet_data");
    assert!(
        dir.join(".pybullet-3.2.7").exists(),
        "pybullet_data is not unpacked: run `bash scripts/setup_pybullet_data.sh` (scripts/test.sh does)"
    );
    dir
}

fn files_with(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    let mut entries: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            files_with(&p, ext, out);
        } else if p.extension().is_some_and(|e| e.eq_ignore_ascii_case(ext)) {
            out.push(p);
        }
    }
}

/// The kind of an error, and whether its message names what is at fault.
fn kind(e: &UrdfError) -> (&'static str, bool) {
    let msg = e.to_string();
    match e {
        UrdfError::Io { .. } => ("file unreadable", true),
        // The parser says what it could not read but not where: the loader finds the element.
        UrdfError::Parse {
            origin, element, ..
        } => (
            "not a valid URDF (parser)",
            msg.starts_with(origin.as_str()) && element.is_some(),
        ),
        UrdfError::MissingLink { joint, .. } => {
            ("joint names a missing link", msg.contains(joint.as_str()))
        }
        UrdfError::TwoParents { link, .. } => {
            ("link with two parents", msg.contains(link.as_str()))
        }
        UrdfError::Cycle { joint } => ("cycle", msg.contains(joint.as_str())),
        UrdfError::Roots(_) => ("not one root link", true),
        UrdfError::BadMass { link, .. } => ("unusable mass", msg.contains(link.as_str())),
        UrdfError::BadInertia { link, .. } => ("inertia not physical", msg.contains(link.as_str())),
        UrdfError::UnsupportedJoint { joint, .. } => {
            ("joint type not supported", msg.contains(joint.as_str()))
        }
        UrdfError::BadJoint { joint, .. } => {
            ("bad joint axis or limits", msg.contains(joint.as_str()))
        }
        UrdfError::MissingMesh { link, mesh, .. } => (
            "mesh not found",
            msg.contains(link.as_str()) && msg.contains(mesh.as_str()),
        ),
        _ => ("other", !msg.is_empty()),
    }
}

/// Load every file with `inertia`; returns (loaded, tally of failures by kind), asserting that
/// none panics and every error names what is at fault.
fn sweep(files: &[PathBuf], inertia: InertiaRepair) -> (usize, BTreeMap<&'static str, usize>) {
    let opts = LoadOptions {
        inertia,
        geometry_inertia: Some(teletwin::sim::shapes::TWIN_INERTIA),
        ..LoadOptions::default()
    };
    let mut loaded = 0;
    let mut tally = BTreeMap::new();
    for f in files {
        let r = std::panic::catch_unwind(|| Model::load(f, &opts));
        match r {
            Err(_) => panic!("{}: the loader panicked", f.display()),
            Ok(Ok(_)) => loaded += 1,
            Ok(Err(e)) => {
                if inertia == InertiaRepair::Strict && matches!(e, UrdfError::Parse { .. }) {
                    println!("  {e}");
                }
                let (k, names) = kind(&e);
                assert!(
                    names,
                    "{}: `{e}` does not name what is at fault",
                    f.display()
                );
                *tally.entry(k).or_insert(0) += 1;
            }
        }
    }
    (loaded, tally)
}

#[test]
fn every_pybullet_data_urdf_loads_or_says_why() {
    let dir = corpus();
    let mut files = Vec::new();
    files_with(&dir, "urdf", &mut files);
    assert_eq!(files.len(), 1095, "pybullet 3.2.7 ships 1 095 URDFs");
    let random = |f: &PathBuf| f.components().any(|c| c.as_os_str() == "random_urdfs");
    let (outside, inside): (Vec<PathBuf>, Vec<PathBuf>) =
        files.iter().cloned().partition(|f| !random(f));
    for (name, set) in [
        ("outside random_urdfs/", &outside),
        ("random_urdfs/", &inside),
    ] {
        for inertia in [
            InertiaRepair::Strict,
            InertiaRepair::Balance,
            InertiaRepair::FromGeometry,
        ] {
            let (loaded, tally) = sweep(set, inertia);
            println!(
                "{name} ({} files), inertia {inertia:?}: {loaded} load; {tally:?}",
                set.len()
            );
            // The tally the guide reports: a repair that stopped working cannot pass unseen.
            let expected = match (name, inertia) {
                ("outside random_urdfs/", InertiaRepair::Strict) => 73,
                ("outside random_urdfs/", InertiaRepair::Balance) => 88,
                ("outside random_urdfs/", InertiaRepair::FromGeometry) => 88,
                (_, InertiaRepair::Strict) => 0,
                (_, InertiaRepair::Balance) => 1000,
                (_, InertiaRepair::FromGeometry) => 999,
            };
            assert_eq!(loaded, expected, "{name}, inertia {inertia:?}: {tally:?}");
        }
    }
    // The Panda and the iiwa load as they are; the xArm6's link2 is off the triangle inequality
    // by 1 %: an error that names the fix, and it loads with `inertia = "balance"`.
    for arm in ["franka_panda/panda.urdf", "kuka_iiwa/model.urdf"] {
        let m = Model::load(&dir.join(arm), &LoadOptions::default());
        assert!(
            m.is_ok(),
            "{arm}: {}",
            m.err().map(|e| e.to_string()).unwrap_or_default()
        );
    }
    let xarm = dir.join("xarm/xarm6_robot.urdf");
    let e = Model::load(&xarm, &LoadOptions::default())
        .err()
        .map(|e| e.to_string());
    assert!(
        e.as_deref()
            .is_some_and(|e| e.contains("link `link2`") && e.contains("\"balance\"")),
        "{e:?}"
    );
    let balanced = LoadOptions {
        inertia: InertiaRepair::Balance,
        ..LoadOptions::default()
    };
    let m = Model::load(&xarm, &balanced);
    assert!(m.is_ok(), "{:?}", m.err().map(|e| e.to_string()));
}

/// Every link's pose in the root's frame from yourdfpy (an independent URDF parser, in the
/// virtual environment `scripts/setup_pybullet_data.sh` makes) at the joint values `cfg`.
fn yourdfpy_poses(urdf: &Path, cfg: &serde_json::Value) -> serde_json::Value {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/urdf-venv/bin/python");
    assert!(
        python.exists(),
        "yourdfpy is not installed: run `bash scripts/setup_pybullet_data.sh` (scripts/test.sh does)"
    );
    let script = r#"
import json, sys
import yourdfpy
path, cfgs = sys.argv[1], json.load(sys.stdin)
r = yourdfpy.URDF.load(path, build_scene_graph=True, load_meshes=False, load_collision_meshes=False)
out = []
for cfg in cfgs:
    r.update_cfg(cfg)
    out.append({l: r.get_transform(l, r.base_link).tolist() for l in r.link_map})
print(json.dumps(out))
"#;
    let mut child = std::process::Command::new(python)
        .args(["-c", script])
        .arg(urdf)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    {
        use std::io::Write;
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(cfg.to_string().as_bytes()).unwrap();
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "yourdfpy failed on {}",
        urdf.display()
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn the_three_arms_forward_kinematics_agree_with_yourdfpy() {
    use teletwin::sim::urdf::JointKind;
    let dir = corpus();
    let balanced = LoadOptions {
        inertia: InertiaRepair::Balance,
        ..LoadOptions::default()
    };
    for arm in [
        "franka_panda/panda.urdf",
        "kuka_iiwa/model.urdf",
        "xarm/xarm6_robot.urdf",
    ] {
        let path = dir.join(arm);
        let model = Model::load(&path, &balanced).unwrap();
        // 20 random configurations within the limits (±π for unlimited joints), seeded.
        let mut rng = teletwin::rng::SplitMix::new(7);
        let mut qs = Vec::new();
        let mut cfgs = Vec::new();
        for _ in 0..20 {
            let mut q = vec![0.0; model.joints.len()];
            let mut cfg = serde_json::Map::new();
            for (i, j) in model.joints.iter().enumerate() {
                if j.kind == JointKind::Fixed || j.mimic.is_some() {
                    continue;
                }
                let (lo, hi) = if j.limits.0.is_finite() && j.limits.1.is_finite() {
                    j.limits
                } else {
                    (-std::f64::consts::PI, std::f64::consts::PI)
                };
                q[i] = lo + (hi - lo) * rng.uniform();
                cfg.insert(j.name.clone(), q[i].into());
            }
            qs.push(q);
            cfgs.push(serde_json::Value::Object(cfg));
        }
        let theirs = yourdfpy_poses(&path, &serde_json::Value::Array(cfgs));
        let mut worst: f64 = 0.0;
        for (q, t) in qs.iter().zip(theirs.as_array().unwrap()) {
            let ours = model.link_poses(q);
            let root = ours[model.root].inverse();
            for (li, l) in model.links.iter().enumerate() {
                let m = (root * ours[li]).to_homogeneous();
                let want = &t[l.name.as_str()];
                for r in 0..4 {
                    for c in 0..4 {
                        let w = want[r][c].as_f64().unwrap();
                        worst = worst.max((m[(r, c)] - w).abs());
                    }
                }
            }
        }
        println!(
            "{arm}: {} links, 20 configurations, largest difference {worst:.1e}",
            model.links.len()
        );
        assert!(worst < 1e-9, "{arm}: forward kinematics differ by {worst}");
    }
}

/// The COLLADA meshes pybullet ships (the racecar's visuals and others) read to solids.
#[test]
fn every_pybullet_data_collada_mesh_reads() {
    let dir = corpus();
    let mut files = Vec::new();
    files_with(&dir, "dae", &mut files);
    assert!(files.len() >= 10, "{} .dae files", files.len());
    for f in &files {
        let v = teletwin::sim::mesh::vertices(f, [1.0; 3]);
        assert!(
            v.is_ok(),
            "{}: {}",
            f.display(),
            v.err().map(|e| e.to_string()).unwrap_or_default()
        );
    }
    println!("{} COLLADA meshes read", files.len());
}

/// Damped-least-squares IK on the Panda (7 joints): from a configuration, reach the pose of a
/// configuration up to 0.3 rad away in every joint (position and orientation), within the limits;
/// then follow a 5 cm circle warm-started tick by tick, as a control loop would.
#[test]
fn the_panda_reaches_poses_by_chain_ik() {
    use teletwin::sim::ik::ChainIk;
    let dir = corpus();
    let model = Model::load(
        &dir.join("franka_panda/panda.urdf"),
        &LoadOptions::default(),
    )
    .unwrap();
    let hand = model.link("panda_hand").unwrap();
    let ik = ChainIk::new(&model, hand);
    assert_eq!(ik.joints.len(), 7);
    let mut rng = teletwin::rng::SplitMix::new(11);
    let mut iterations = Vec::new();
    for _ in 0..30 {
        let mut q0 = ik.rest.clone();
        let mut q1 = ik.rest.clone();
        for &j in &ik.joints {
            let (lo, hi) = model.joints[j].limits;
            q0[j] = lo + (hi - lo) * (0.2 + 0.6 * rng.uniform());
            q1[j] = (q0[j] + 0.6 * (rng.uniform() - 0.5)).clamp(lo, hi);
        }
        let target = ik.pose(&q1);
        let s = ik.solve(&q0, &target, true, (1e-5, 1e-4), 200).unwrap();
        let reached = ik.pose(&s.q);
        assert!((reached.translation.vector - target.translation.vector).norm() < 1e-5);
        assert!((reached.rotation.inverse() * target.rotation).angle() < 1e-4);
        for &j in &ik.joints {
            let (lo, hi) = model.joints[j].limits;
            assert!(s.q[j] >= lo && s.q[j] <= hi);
        }
        iterations.push(s.iterations);
    }
    iterations.sort();
    // Tracking: a 5 cm circle in the horizontal plane at 1 kHz over 2 s, orientation held.
    let mut q = ik.rest.clone();
    let start = ik.pose(&q);
    let mut worst: f64 = 0.0;
    let mut per_tick = Vec::new();
    for k in 0..2000 {
        let a = std::f64::consts::TAU * k as f64 / 2000.0;
        let mut target = start;
        target.translation.vector +=
            nalgebra::Vector3::new(0.05 * (a.cos() - 1.0), 0.05 * a.sin(), 0.0);
        let s = ik.solve(&q, &target, true, (1e-5, 1e-4), 50).unwrap();
        worst = worst.max((ik.pose(&s.q).translation.vector - target.translation.vector).norm());
        per_tick.push(s.iterations);
        q = s.q;
    }
    per_tick.sort();
    println!(
        "panda IK: reaching, iterations median {} max {}; tracking, iterations a tick median {} max {}, worst error {worst:.1e} m",
        iterations[iterations.len() / 2],
        iterations[iterations.len() - 1],
        per_tick[per_tick.len() / 2],
        per_tick[per_tick.len() - 1]
    );
    assert!(worst < 1e-5);
}

/// `teletwin robot check` on every file of the corpus: none panics; every file it says loads
/// loads with the repair it names; and for the arms the trials use it finds the chain and the
/// gripper a scene names (the Panda's coupled fingers), or says there is none (the iiwa).
#[test]
fn robot_check_reads_the_whole_corpus_and_finds_the_arms_and_grippers() {
    use teletwin::sim::robot_check::check;
    let dir = corpus();
    let mut files = Vec::new();
    files_with(&dir, "urdf", &mut files);
    let (mut usable, mut grippers, mut free) = (0, 0, 0);
    for f in &files {
        let (report, model) = check(f, &LoadOptions::default());
        assert_eq!(
            report.loads_with.is_some(),
            model.is_some(),
            "{}",
            f.display()
        );
        if let Some(repair) = report.loads_with {
            let opts = LoadOptions {
                inertia: repair,
                geometry_inertia: Some(teletwin::sim::shapes::TWIN_INERTIA),
                ..Default::default()
            };
            assert!(Model::load(f, &opts).is_ok(), "{}", f.display());
        }
        usable += report.usable() as usize;
        grippers += report.gripper.is_some() as usize;
        free += !report.free.is_empty() as usize;
    }
    println!(
        "robot check: {} files, {usable} usable, {grippers} with a gripper detected, {free} with \
         joints that would hang free",
        files.len()
    );
    let (panda, _) = check(
        &dir.join("franka_panda/panda.urdf"),
        &LoadOptions::default(),
    );
    assert_eq!(panda.chain.len(), 7, "{panda}");
    let g = panda.gripper.as_ref().unwrap();
    assert_eq!(g.joint, "panda_finger_joint1");
    assert_eq!(g.followers, ["panda_finger_joint2"]);
    assert!(panda.free.is_empty(), "{panda}");
    let (iiwa, _) = check(&dir.join("kuka_iiwa/model.urdf"), &LoadOptions::default());
    assert_eq!(iiwa.chain.len(), 7, "{iiwa}");
    assert!(iiwa.gripper.is_none());
    assert!(iiwa.to_string().contains("no gripper"), "{iiwa}");
}

/// Whether pybullet and yourdfpy load each of `files` (`tests/support/urdf_loaders.py` in the
/// setup's venv), `package://` resolved against `packages`.
fn other_loaders(files: &[PathBuf], packages: &Path) -> BTreeMap<PathBuf, (bool, bool)> {
    use std::io::Write;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut child = std::process::Command::new(root.join("target/urdf-venv/bin/python"))
        .arg(root.join("tests/support/urdf_loaders.py"))
        .arg(packages)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the setup's venv: run `bash scripts/setup_pybullet_data.sh`");
    let mut stdin = child.stdin.take().unwrap();
    for f in files {
        writeln!(stdin, "{}", f.display()).unwrap();
    }
    drop(stdin);
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let mut found = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        found.insert(
            PathBuf::from(v["path"].as_str().unwrap()),
            (
                v["pybullet"].as_bool().unwrap(),
                v["yourdfpy"].as_bool().unwrap(),
            ),
        );
    }
    assert_eq!(found.len(), files.len());
    found
}

/// Every URDF of both public collections that pybullet loads, teletwin loads (strictly, or with
/// the inertia repair `robot check` names), but for the two with spherical joints (which the
/// twin does not simulate, and says so by name). The counts beside pybullet's and yourdfpy's are
/// printed (`cargo test --test urdf_corpus every_urdf -- --nocapture`) and the guide reports them.
#[test]
fn every_urdf_that_pybullet_loads_teletwin_loads_in_both_collections() {
    use teletwin::sim::robot_check::check;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let erd = root.join("target/example-robot-data");
    assert!(
        erd.join(".example-robot-data-6.0.0").exists(),
        "example-robot-data is not unpacked: run `bash scripts/setup_pybullet_data.sh`"
    );
    let pybullet_data = corpus();
    let mut misses = Vec::new();
    for (name, dir, packages) in [
        (
            "pybullet_data 3.2.7",
            pybullet_data.clone(),
            pybullet_data.clone(),
        ),
        ("example-robot-data 6.0.0", erd.clone(), root.join("target")),
    ] {
        let mut files = Vec::new();
        files_with(&dir, "urdf", &mut files);
        let others = other_loaders(&files, &packages);
        let opts = LoadOptions {
            package_paths: vec![packages.clone()],
            ..Default::default()
        };
        let (mut by_pybullet, mut by_yourdfpy, mut by_us) = (0, 0, 0);
        for f in &files {
            let (report, _) = check(f, &opts);
            let (pb, yd) = others[f];
            let ours = report.loads_with.is_some();
            by_pybullet += pb as usize;
            by_yourdfpy += yd as usize;
            by_us += ours as usize;
            if pb && !ours {
                // What stops it, with what each repair met (in the fix).
                let why = report
                    .findings
                    .first()
                    .map(|f| format!("{} ({})", f.what, f.fix.clone().unwrap_or_default()))
                    .unwrap_or_default();
                misses.push(format!(
                    "{}: {why}",
                    f.strip_prefix(&dir).unwrap_or(f).display()
                ));
            }
        }
        println!(
            "{name}: {} files; pybullet loads {by_pybullet}, yourdfpy {by_yourdfpy}, teletwin \
             {by_us}",
            files.len()
        );
    }
    println!(
        "pybullet loads, teletwin does not:\n  {}",
        misses.join("\n  ")
    );
    let names: Vec<&str> = misses
        .iter()
        .map(|m| m.split(':').next().unwrap_or(""))
        .collect();
    assert_eq!(
        names,
        ["humanoid/humanoid.urdf", "spherical_joint_limit.urdf"],
        "{misses:#?}"
    );
    assert!(
        misses
            .iter()
            .all(|m| m.contains("type `spherical` is not supported")),
        "{misses:#?}"
    );
}
