//! `teletwin trials` end to end: the table, summary.json with the fields a report needs, the
//! per-trial CSV and the plot.

use std::process::{Command, Output};

/// `teletwin ARGS` run in the crate's root.
fn teletwin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap()
}

/// One trial without latency or prediction (seed 1), with `extra` arguments.
fn one_trial(extra: &[&str]) -> Output {
    let mut args = vec![
        "trials",
        "--repeats",
        "1",
        "--filter",
        "hold",
        "--latency-ms",
        "0",
    ];
    args.extend_from_slice(extra);
    teletwin(&args)
}

#[test]
fn trials_write_summary_csv_and_plot() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t");
    let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "trials",
            "--repeats",
            "2",
            "--filter",
            "hold,adaptive",
            "--latency-ms",
            "0,200",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("| latency | hold | adaptive |"), "{text}");
    assert!(text.contains("| 200 ms | "), "{text}");
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(
        md.contains("Table 3") && md.contains("| 200 ms | adaptive |"),
        "{md}"
    );
    let angles = std::fs::read_to_string(out.join("angles_adaptive_200ms.csv")).unwrap();
    assert!(angles.starts_with("t,q1,q2,q3,shown_q1") && angles.lines().count() > 40);
    let png = std::fs::read(out.join("angles_adaptive_200ms.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let records: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("trials.json")).unwrap()).unwrap();
    assert_eq!(records.as_array().unwrap().len(), 8);
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    for r in rows {
        for k in [
            "filter",
            "latency_ms",
            "repeats",
            "successes",
            "completion_ms_mean",
            "completion_ms_sd",
            "deviation_ms",
            "sse_deg2",
            "frames",
            "compute_ms",
        ] {
            assert!(r.get(k).is_some(), "summary row lacks {k}: {r}");
        }
        assert_eq!(r["repeats"], 2);
    }
    let csv = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 8);
    assert!(
        csv.starts_with("filter,latency_ms,seed,completion_ms,success,submovements,frames,"),
        "{csv}"
    );
    let columns = csv.lines().next().unwrap().split(',').count();
    assert!(
        csv.lines().all(|l| l.split(',').count() == columns),
        "{csv}"
    );
    let png = std::fs::read(out.join("completion_vs_latency.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // Bad input is an error, not a panic.
    let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["trials", "--scene", "/nonexistent/scene.toml"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("/nonexistent/scene.toml"));
    // Each cause is said once.
    assert_eq!(err.matches("No such file or directory").count(), 1, "{err}");
}

#[test]
fn shards_merge_into_the_whole_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], out: &std::path::Path| {
        let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args([
                "trials",
                "--repeats",
                "2",
                "--filter",
                "hold,lkf",
                "--latency-ms",
                "0,400",
            ])
            .args(extra)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    let whole = dir.path().join("whole");
    let text = run(&[], &whole);
    for t in ["Table 2", "Table 3", "Table 4", "knock-overs"] {
        assert!(text.contains(t), "{t} missing from {text}");
    }
    let shards: Vec<_> = (0..3).map(|i| dir.path().join(format!("s{i}"))).collect();
    for (i, s) in shards.iter().enumerate() {
        run(&["--shard", &format!("{i}/3")], s);
    }
    let merged = dir.path().join("merged");
    let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .args(["trials", "merge"])
        .args(&shards)
        .arg("--out")
        .arg(&merged)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The same trials, the same numbers (the predictor's compute time is wall time).
    let rows = |d: &std::path::Path| -> Vec<serde_json::Value> {
        let mut v: Vec<serde_json::Value> =
            serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap())
                .unwrap();
        for r in &mut v {
            r.as_object_mut().unwrap().remove("compute_ms");
        }
        v
    };
    assert_eq!(rows(&whole), rows(&merged));
    // Merging a shard twice is refused.
    let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .args(["trials", "merge"])
        .arg(&shards[0])
        .arg(&shards[0])
        .arg("--out")
        .arg(dir.path().join("bad"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let said = String::from_utf8_lossy(&o.stderr);
    assert!(said.contains("shard 0 of 3 is given twice"), "{said}");
}

#[test]
fn a_full_video_trial_runs_through_render_hevc_and_vr() {
    let scene = teletwin::sim::Scene::from_file(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/pick_place.toml"),
    )
    .unwrap();
    let model = teletwin::sim::Model::from_file(&scene.urdf_path()).unwrap();
    let mut cfg = teletwin::trial::TrialConfig {
        latency_ms: 200.0,
        filter: "adaptive".into(),
        video: teletwin::trial::VideoMode::Full,
        ..Default::default()
    };
    cfg.operator.seed = 1;
    let full = teletwin::trial::run_trial(&scene, &model, &cfg).unwrap();
    cfg.video = teletwin::trial::VideoMode::State;
    let state = teletwin::trial::run_trial(&scene, &model, &cfg).unwrap();
    println!(
        "full: {:?} s, {} frames; state: {:?} s",
        full.metrics.completion_s, full.metrics.frames, state.metrics.completion_s
    );
    assert!(full.metrics.success && full.metrics.completion_s.is_some());
    assert!(full.metrics.frames > 50 && full.metrics.frames_lost <= 6);
    // The operator acts on the same states either way: pixels change nothing it sees.
    assert_eq!(full.metrics.completion_s, state.metrics.completion_s);
}

#[test]
fn ghost_rows_a_lossy_link_and_bad_link_settings() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("g");
    let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "trials",
            "--repeats",
            "1",
            "--filter",
            "hold",
            "--latency-ms",
            "0,400",
        ])
        .args([
            "--display",
            "video,ghost",
            "--loss",
            "0.05",
            "--burst",
            "3",
            "--jitter-ms",
            "5",
        ])
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("| latency | hold | hold + ghost |"), "{text}");
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 4);
    assert!(rows
        .iter()
        .any(|r| r["display"] == "ghost" && r["ghost_arm_deg"].is_number()));
    assert!(rows
        .iter()
        .any(|r| r["display"] == "video" && r.get("ghost_arm_deg").is_none()));
    // The lossy link lost frames.
    assert!(
        rows.iter()
            .all(|r| r["frames_lost"].as_f64().unwrap() > 0.0),
        "{rows:?}"
    );
    for bad in [["--burst", "0.5"], ["--loss", "1.5"]] {
        let o = one_trial(&bad);
        assert!(!o.status.success());
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(bad[0]), "{e}");
    }
}

#[test]
fn a_fit_written_to_a_file_sets_the_operator_of_the_trials() {
    let dir = tempfile::tempdir().unwrap();
    let params = dir.path().join("params.toml");
    let o = teletwin(&["operator", "fit", "--out", params.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The 0 ms completion time of seed 1's trial, ms.
    let completion = |file: &std::path::Path| {
        let o = one_trial(&["--operator-params", file.to_str().unwrap()]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let row = text.lines().find(|l| l.starts_with("| 0 ms | ")).unwrap();
        row[9..]
            .split_whitespace()
            .next()
            .unwrap()
            .parse::<f64>()
            .unwrap()
    };
    let fitted = completion(&params);
    // A person twice as slow per bit of difficulty takes longer.
    let text = std::fs::read_to_string(&params).unwrap();
    let slow = dir.path().join("slow.toml");
    let b = text
        .lines()
        .find_map(|l| l.strip_prefix("fitts_b_s_per_bit = "))
        .unwrap()
        .parse::<f64>()
        .unwrap();
    std::fs::write(
        &slow,
        text.replace(
            &format!("fitts_b_s_per_bit = {b}"),
            &format!("fitts_b_s_per_bit = {}", 2.0 * b),
        ),
    )
    .unwrap();
    let slower = completion(&slow);
    assert!(slower > fitted * 1.5, "{slower} vs {fitted}");
    // A key that is no parameter is refused, by name.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "fitts_slope = 1.0\n").unwrap();
    let o = teletwin(&[
        "trials",
        "--repeats",
        "1",
        "--operator-params",
        bad.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("unknown operator parameter `fitts_slope`"),
        "{err}"
    );
}

/// A reader that goes away ends `teletwin` by SIGPIPE, as any Unix tool, not by a panic.
#[test]
fn a_closed_pipe_ends_the_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let mut child = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args([
            "trials",
            "--repeats",
            "1",
            "--filter",
            "hold",
            "--latency-ms",
            "0",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before the first line.
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(!said.contains("panicked"), "{said}");
    assert_eq!(
        out.status.signal(),
        Some(libc_sigpipe()),
        "{:?}: {said}",
        out.status
    );
}

/// SIGPIPE's number on Linux.
fn libc_sigpipe() -> i32 {
    13
}
