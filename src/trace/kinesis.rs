//! Reach-to-grasp traces of the kinesis data set (C. Campagnoli, kinesis R package), retargeted
//! into Phantom Omni joint angles.
//!
//! The file is tab-separated with a header; the columns used are `trialN`, `globalTime`
//! (milliseconds, monotonic within a trial; the `time` column is not and is ignored), the index
//! and thumb marker positions `indexXraw … thumbZraw` (millimetres) and `fingersOccluded` (1
//! where the markers were occluded: those samples are left out, and the gap they leave splits the
//! trial if it is longer than the gap limit). Each trial is its own segment.
//!
//! **Retargeting.** The hand point is the midpoint of the index and thumb markers. The bounding
//! box of all hand points of the file is scaled uniformly (the path keeps its shape) so that it
//! fills `fill` of the Omni's usable workspace (160 × 120 × 70 mm, SensAble's specification),
//! centred on `centre_m` (the stylus's home position by default). Each scaled point is the stylus
//! position, and the Omni's inverse kinematics ([`crate::filters::omni::inverse_kinematics`])
//! gives the joint angles: a haptic-like joint trace of a real human reach, with a real stylus
//! path for the filters that measure it.

use std::collections::HashMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{
    number, parse_err, LoadOptions, Segmenter, Trace, TraceError, TraceFormat, TraceSample,
};
use crate::filters::omni;

/// How hand positions are mapped into the Omni's workspace.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Retarget {
    /// The Omni's usable workspace (width x, height y, depth z), metres
    /// (default: [0.16, 0.12, 0.07]).
    pub workspace_m: [f64; 3],
    /// Fraction of the workspace the scaled hand path's bounding box may fill (default: 0.8).
    pub fill: f64,
    /// Where the centre of the bounding box goes, metres in the Omni's frame (default: the
    /// stylus home position, [0, 0, 0]).
    pub centre_m: [f64; 3],
    /// Which hand axis (0 = X, 1 = Y, 2 = Z of the recording) drives each Omni axis x, y, z
    /// (default: [0, 1, 2]).
    pub axes: [usize; 3],
    /// Sign of each mapped axis (default: [1, 1, 1]).
    pub signs: [f64; 3],
}

impl Default for Retarget {
    fn default() -> Self {
        Retarget {
            workspace_m: [0.16, 0.12, 0.07],
            fill: 0.8,
            centre_m: [0.0; 3],
            axes: [0, 1, 2],
            signs: [1.0; 3],
        }
    }
}

const COLUMNS: [&str; 9] = [
    "trialN",
    "globalTime",
    "indexXraw",
    "indexYraw",
    "indexZraw",
    "thumbXraw",
    "thumbYraw",
    "thumbZraw",
    "fingersOccluded",
];

struct Row {
    line: usize,
    trial: String,
    t: f64,
    hand_mm: [f64; 3],
}

/// Parse and retarget a kinesis reach-to-grasp file.
pub fn parse(path: &Path, text: &str, opts: &LoadOptions) -> Result<Trace, TraceError> {
    let r = &opts.kinesis;
    if r.axes.iter().any(|a| *a > 2) || !(r.fill > 0.0 && r.fill <= 1.0) {
        return Err(TraceError::Option(format!(
            "kinesis retarget: axes must be 0..=2 and fill in (0, 1] (got {:?}, {})",
            r.axes, r.fill
        )));
    }
    let mut lines = text.lines().enumerate();
    let header = loop {
        match lines.next() {
            Some((_, l)) if l.trim().is_empty() => continue,
            Some((i, l)) => break (i + 1, l),
            None => {
                return Err(TraceError::Empty {
                    path: path.to_path_buf(),
                })
            }
        }
    };
    let names: Vec<&str> = header.1.split('\t').map(str::trim).collect();
    let index: HashMap<&str, usize> = names.iter().enumerate().map(|(i, n)| (*n, i)).collect();
    let mut col = [0usize; 9];
    for (k, c) in COLUMNS.iter().enumerate() {
        col[k] = *index.get(c).ok_or_else(|| {
            parse_err(
                path,
                header.0,
                names.len() + 1,
                format!("header has no `{c}` column"),
            )
        })?;
    }
    let mut rows = Vec::new();
    let mut occluded = 0usize;
    for (i, raw) in lines {
        let line = i + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = raw.split('\t').collect();
        if f.len() != names.len() {
            return Err(parse_err(
                path,
                line,
                f.len().min(names.len()) + 1,
                format!(
                    "expected {} tab-separated fields like the header, found {}",
                    names.len(),
                    f.len()
                ),
            ));
        }
        let occ = number(path, line, col[8] + 1, f[col[8]])?;
        if occ != 0.0 {
            occluded += 1;
            continue;
        }
        let t = number(path, line, col[1] + 1, f[col[1]])? / 1000.0;
        let mut p = [0.0; 6];
        for k in 0..6 {
            p[k] = number(path, line, col[2 + k] + 1, f[col[2 + k]])?;
        }
        rows.push(Row {
            line,
            trial: f[col[0]].trim().to_string(),
            t,
            hand_mm: [
                (p[0] + p[3]) / 2.0,
                (p[1] + p[4]) / 2.0,
                (p[2] + p[5]) / 2.0,
            ],
        });
    }
    if rows.is_empty() {
        return Err(TraceError::Empty {
            path: path.to_path_buf(),
        });
    }
    // Bounding box of the hand path, then one uniform scale.
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for row in &rows {
        for k in 0..3 {
            lo[k] = lo[k].min(row.hand_mm[k]);
            hi[k] = hi[k].max(row.hand_mm[k]);
        }
    }
    let mut scale = f64::INFINITY;
    for k in 0..3 {
        let range_m = (hi[r.axes[k]] - lo[r.axes[k]]) / 1000.0;
        if range_m > 0.0 {
            scale = scale.min(r.fill * r.workspace_m[k] / range_m);
        }
    }
    if !scale.is_finite() {
        scale = 1.0;
    }
    let mid = [
        (lo[0] + hi[0]) / 2.0,
        (lo[1] + hi[1]) / 2.0,
        (lo[2] + hi[2]) / 2.0,
    ];
    let mut seg = Segmenter::new(path, opts.max_gap_s);
    let mut trial: Option<&str> = None;
    for row in &rows {
        if trial != Some(row.trial.as_str()) {
            seg.restart();
            trial = Some(row.trial.as_str());
        }
        let mut p = [0.0; 3];
        for k in 0..3 {
            let a = r.axes[k];
            p[k] = r.centre_m[k] + r.signs[k] * scale * (row.hand_mm[a] - mid[a]) / 1000.0;
        }
        let q = omni::inverse_kinematics(&p).map_err(|e| {
            parse_err(
                path,
                row.line,
                col[2] + 1,
                format!("retargeted hand point: {e}"),
            )
        })?;
        seg.push(
            TraceSample {
                t: row.t,
                q,
                stylus: Some(p),
                buttons: None,
            },
            row.line,
            col[1] + 1,
        )?;
    }
    let mut trace = seg.finish(TraceFormat::Kinesis)?;
    trace.dropped += occluded;
    Ok(trace)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "subjName\ttrialN\tglobalTime\tindexXraw\tindexYraw\tindexZraw\tthumbXraw\tthumbYraw\tthumbZraw\tfingersOccluded";

    #[test]
    fn retargets_into_the_workspace_with_consistent_kinematics() {
        let mut text = String::from(HEADER);
        text.push('\n');
        for k in 0..50 {
            let t = k as f64 * 12.0;
            let x = 100.0 + 2.0 * k as f64;
            text.push_str(&format!(
                "s\t0\t{t}\t{x}\t-300\t-200\t{}\t-300\t-190\t0\n",
                x + 5.0
            ));
        }
        text.push_str("s\t0\t700\t1\t1\t1\t1\t1\t1\t1\n");
        let tr = parse(Path::new("k.txt"), &text, &LoadOptions::default()).unwrap();
        assert_eq!(tr.len(), 50);
        assert_eq!(tr.dropped, 1);
        for s in &tr.segments[0].samples {
            let p = s.stylus.unwrap();
            assert!(p[0].abs() <= 0.8 * 0.08 + 1e-12);
            let fk = omni::forward_kinematics(&s.q);
            for k in 0..3 {
                assert!((fk[k] - p[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn missing_column_is_named() {
        let e = parse(
            Path::new("k.txt"),
            "trialN\tglobalTime\n0\t1\n",
            &LoadOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("k.txt:1:") && e.contains("indexXraw"), "{e}");
    }
}
