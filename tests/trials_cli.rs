//! `teletwin trials` end to end: the table, summary.json with the fields a report needs, the
//! per-trial CSV and the plot.

use std::process::Command;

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
    assert!(text.contains("| 200 ms | adaptive |"), "{text}");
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
    let png = std::fs::read(out.join("completion_vs_latency.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    // Bad input is an error, not a panic.
    let o = Command::new(env!("CARGO_BIN_EXE_teletwin"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["trials", "--scene", "/nonexistent/scene.toml"])
        .output()
        .unwrap();
    assert!(
        !o.status.success()
            && String::from_utf8_lossy(&o.stderr).contains("/nonexistent/scene.toml")
    );
}
