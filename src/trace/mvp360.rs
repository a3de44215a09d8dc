//! Head-orientation traces of the MultiViewpoint360 data set (Corbillon et al., ACM MMSys 2018).
//!
//! Lines are `timestamp viewpoint w x y z` (seconds; which camera position of the video is
//! shown; a unit quaternion, scalar first, in Unity's y-up left-handed frame), after a header.
//! The quaternion's rotation matrix is decomposed as R = Ry(heading)·Rx(pitch)·Rz(roll), Y then
//! X then Z, so the singularity sits at looking straight up or down rather than in the middle of
//! ordinary head turns:
//!
//! ```text
//! pitch   = asin(−R12)
//! heading = atan2(R02, R22)
//! roll    = atan2(R10, R11)
//! ```
//!
//! Heading and roll are unwrapped within each segment (no ±180° jumps). A change of viewpoint
//! starts a new segment, as does a gap. The three angles are fed to the predictors as (θ1, θ2, θ3).

use std::path::Path;

use super::{
    number, parse_err, LoadOptions, Segmenter, Trace, TraceError, TraceFormat, TraceSample,
};

/// Heading, pitch and roll (rad) of a unit quaternion (w, x, y, z), decomposed Y-X-Z.
pub fn heading_pitch_roll(w: f64, x: f64, y: f64, z: f64) -> [f64; 3] {
    let r02 = 2.0 * (x * z + w * y);
    let r22 = 1.0 - 2.0 * (x * x + y * y);
    let r12 = 2.0 * (y * z - w * x);
    let r10 = 2.0 * (x * y + w * z);
    let r11 = 1.0 - 2.0 * (x * x + z * z);
    [
        r02.atan2(r22),
        (-r12).clamp(-1.0, 1.0).asin(),
        r10.atan2(r11),
    ]
}

/// The angle nearest to `prev` that equals `a` modulo 2π.
pub fn unwrap_near(prev: f64, a: f64) -> f64 {
    let tau = std::f64::consts::TAU;
    a + ((prev - a) / tau).round() * tau
}

/// Parse a MultiViewpoint360 quaternion trace.
pub fn parse(path: &Path, text: &str, opts: &LoadOptions) -> Result<Trace, TraceError> {
    let mut seg = Segmenter::new(path, opts.max_gap_s);
    let mut viewpoint: Option<String> = None;
    let mut prev: Option<[f64; 3]> = None;
    let mut header_seen = false;
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let l = raw.trim();
        if l.is_empty() {
            continue;
        }
        let f: Vec<&str> = l.split_whitespace().collect();
        if !header_seen {
            header_seen = true;
            if f.first() == Some(&"timestamp") {
                continue;
            }
        }
        if f.len() != 6 {
            return Err(parse_err(
                path,
                line,
                f.len().min(6) + 1,
                format!(
                    "expected 6 fields (timestamp viewpoint w x y z), found {}",
                    f.len()
                ),
            ));
        }
        let t = number(path, line, 1, f[0])?;
        let (w, x, y, z) = (
            number(path, line, 3, f[2])?,
            number(path, line, 4, f[3])?,
            number(path, line, 5, f[4])?,
            number(path, line, 6, f[5])?,
        );
        let n = (w * w + x * x + y * y + z * z).sqrt();
        if !(n > 0.5 && n < 1.5) {
            return Err(parse_err(
                path,
                line,
                3,
                format!("quaternion norm {n:.3} is far from 1"),
            ));
        }
        if viewpoint.as_deref() != Some(f[1]) {
            if viewpoint.is_some() {
                seg.split();
            }
            viewpoint = Some(f[1].to_string());
            prev = None;
        }
        let before = seg.current_len();
        let mut q = heading_pitch_roll(w / n, x / n, y / n, z / n);
        seg.push(
            TraceSample {
                t,
                q,
                stylus: None,
                buttons: None,
            },
            line,
            1,
        )?;
        // A gap inside push starts a new segment: unwrap relative to the previous sample only
        // within a segment.
        if seg.current_len() == before + 1 {
            if let Some(p) = prev {
                q[0] = unwrap_near(p[0], q[0]);
                q[2] = unwrap_near(p[2], q[2]);
                seg.set_last_q(q);
            }
        }
        prev = Some(q);
    }
    seg.finish(TraceFormat::Mvp360)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decomposition_recovers_angles() {
        // q = qy(h)·qx(p)·qz(r).
        let (h, p, r) = (0.7f64, -0.3f64, 0.2f64);
        let qy = [(h / 2.0).cos(), 0.0, (h / 2.0).sin(), 0.0];
        let qx = [(p / 2.0).cos(), (p / 2.0).sin(), 0.0, 0.0];
        let qz = [(r / 2.0).cos(), 0.0, 0.0, (r / 2.0).sin()];
        let mul = |a: [f64; 4], b: [f64; 4]| {
            [
                a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
                a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
                a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
                a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
            ]
        };
        let q = mul(mul(qy, qx), qz);
        let a = heading_pitch_roll(q[0], q[1], q[2], q[3]);
        assert!(
            (a[0] - h).abs() < 1e-12 && (a[1] - p).abs() < 1e-12 && (a[2] - r).abs() < 1e-12,
            "{a:?}"
        );
    }

    #[test]
    fn unwraps_heading_and_splits_at_viewpoint_change() {
        let q = |h: f64| format!("{} 0 {} 0", (h / 2.0).cos(), (h / 2.0).sin());
        let text = format!(
            "timestamp viewpoint w x y z\n0.0 0 {}\n0.02 0 {}\n0.04 0 {}\n0.06 1 {}\n0.08 1 {}\n",
            q(3.1),
            q(3.13),
            q(-3.1), // crossing ±π: should unwrap to ≈ 3.18
            q(0.0),
            q(0.01)
        );
        let t = parse(Path::new("u.txt"), &text, &LoadOptions::default()).unwrap();
        assert_eq!(t.segments.len(), 2);
        let h = t.segments[0].samples[2].q[0];
        assert!((h - (2.0 * std::f64::consts::PI - 3.1)).abs() < 1e-9, "{h}");
    }

    #[test]
    fn bad_line_is_reported() {
        let e = parse(
            Path::new("u.txt"),
            "timestamp viewpoint w x y z\n0 0 1 0 0\n",
            &LoadOptions::default(),
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("u.txt:2:6: expected 6 fields"), "{e}");
    }
}
