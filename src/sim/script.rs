//! Scripted joint trajectories for the twin: `teletwin sim --script WAYPOINTS.csv`.
//!
//! A script is CSV with a header `t,q1,q2,q3,gripper`: at time `t` (seconds, increasing) the
//! three arm joints reach `q1 q2 q3` (radians) and the gripper is `gripper` (0 open, 1 closed,
//! commanded from the start of that segment). Between waypoints the targets follow a
//! minimum-jerk profile, x(τ) = x0 + (x1 − x0)(10τ³ − 15τ⁴ + 6τ⁵) (Flash & Hogan 1985), the
//! shape of human point-to-point movements. Before the first waypoint the arm holds its home pose.

use std::path::Path;

use super::physics::Twin;
use super::scene::Scene;
use crate::trace::{number, parse_err, TraceError};

/// One waypoint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    /// Time, seconds.
    pub t: f64,
    /// Arm joint targets, radians.
    pub q: [f64; 3],
    /// Gripper closed during the segment that ends here.
    pub closed: bool,
}

/// A parsed script.
#[derive(Debug, Clone, PartialEq)]
pub struct Script {
    /// The waypoints, in time order.
    pub waypoints: Vec<Waypoint>,
}

/// Minimum-jerk interpolation weight for τ in [0, 1].
pub fn min_jerk(tau: f64) -> f64 {
    let s = tau.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

impl Script {
    /// Read a script file.
    pub fn from_file(path: &Path) -> Result<Self, TraceError> {
        let text = std::fs::read_to_string(path).map_err(|source| TraceError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// Parse a script; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self, TraceError> {
        let mut waypoints: Vec<Waypoint> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let l = raw.trim();
            if l.is_empty() || l.starts_with('#') || l.starts_with("t,") {
                // Blank lines, comments and the header.
                continue;
            }
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != 5 {
                return Err(parse_err(
                    path,
                    line,
                    f.len().min(5) + 1,
                    format!("expected 5 columns (t,q1,q2,q3,gripper), found {}", f.len()),
                ));
            }
            let t = number(path, line, 1, f[0])?;
            let mut q = [0.0; 3];
            for k in 0..3 {
                q[k] = number(path, line, k + 2, f[k + 1])?;
            }
            let g = number(path, line, 5, f[4])?;
            if g != 0.0 && g != 1.0 {
                return Err(parse_err(
                    path,
                    line,
                    5,
                    format!("gripper must be 0 (open) or 1 (closed), got {g}"),
                ));
            }
            if let Some(prev) = waypoints.last() {
                if t <= prev.t {
                    return Err(parse_err(
                        path,
                        line,
                        1,
                        format!("time {t} does not increase"),
                    ));
                }
            }
            waypoints.push(Waypoint {
                t,
                q,
                closed: g == 1.0,
            });
        }
        if waypoints.is_empty() {
            return Err(TraceError::Empty {
                path: path.to_path_buf(),
            });
        }
        Ok(Script { waypoints })
    }

    /// The targets and gripper command at time `t`, starting from `home`.
    pub fn at(&self, t: f64, home: &[f64; 3]) -> ([f64; 3], bool) {
        let mut prev_t = 0.0;
        let mut prev_q = *home;
        for w in &self.waypoints {
            if t < w.t {
                let u = min_jerk((t - prev_t) / (w.t - prev_t));
                let mut q = [0.0; 3];
                for k in 0..3 {
                    q[k] = prev_q[k] + (w.q[k] - prev_q[k]) * u;
                }
                return (q, w.closed);
            }
            prev_t = w.t;
            prev_q = w.q;
        }
        let last = self.waypoints.last().map(|w| w.closed).unwrap_or(false);
        (prev_q, last)
    }

    /// Step `twin` at 1 kHz, commanding the script's targets (from `home`), until sim time `until`.
    pub fn drive(&self, twin: &mut Twin, home: &[f64; 3], until: f64) {
        while twin.time() < until {
            let (q, closed) = self.at(twin.time(), home);
            twin.set_arm_targets(&q);
            twin.set_gripper_closed(closed);
            twin.step();
        }
    }

    /// The time of the last waypoint.
    pub fn duration(&self) -> f64 {
        self.waypoints.last().map(|w| w.t).unwrap_or(0.0)
    }
}

/// What happened in a scripted run.
#[derive(Debug, Clone)]
pub struct Report {
    /// Sim time at the end, seconds.
    pub t_end: f64,
    /// Final object centre, metres.
    pub object_m: [f64; 3],
    /// Whether the object's centre lies inside the target region, resting on the table.
    pub in_target: bool,
    /// Finger–object contact events.
    pub contacts: Vec<super::physics::ContactEvent>,
    /// Grasp changes: (time, grasped).
    pub grasps: Vec<(f64, bool)>,
}

/// Run `script` on `twin` until `settle_s` after its last waypoint.
pub fn run(twin: &mut Twin, scene: &Scene, script: &Script, settle_s: f64) -> Report {
    script.drive(twin, &scene.arm.home3(), script.duration() + settle_s);
    let o = twin.object_pose().translation.vector;
    let tgt = &scene.target;
    let resting_z = scene.table.top_z_m + scene.object.size_m[2] / 2.0;
    let in_target = (o.x - tgt.centre_xy_m[0]).abs() <= tgt.size_xy_m[0] / 2.0
        && (o.y - tgt.centre_xy_m[1]).abs() <= tgt.size_xy_m[1] / 2.0
        && (o.z - resting_z).abs() < 0.005;
    Report {
        t_end: twin.time(),
        object_m: [o.x, o.y, o.z],
        in_target,
        contacts: twin.events().to_vec(),
        grasps: twin.grasp_events().to_vec(),
    }
}

/// What [`carry_swing`] measured: how the object moved in the fingers while carried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Swing {
    /// Seconds swung.
    pub seconds: f64,
    /// How far the object's centre moved in the wrist's frame, metres.
    pub creep_m: f64,
    /// How far the object turned in the wrist's frame, radians.
    pub turned_rad: f64,
    /// Sim time (since the swing began) at which the object fell below 5 cm, if it did.
    pub dropped_at_s: Option<f64>,
    /// Whether it was grasped at the end.
    pub grasped_at_end: bool,
}

impl Swing {
    /// Mean creep speed, m/s.
    pub fn creep_m_per_s(&self) -> f64 {
        self.creep_m / self.seconds
    }
}

/// The carry test of the grasp: grasp and lift with `script` until `lift_s`, then swing the
/// base ±0.5 rad at 0.5 Hz and the shoulder ±0.15 rad at 0.3 Hz about the lift pose (amplitudes
/// ramped in over the first second) for `seconds`, and measure how the object moved relative to
/// the link `wrist`.
pub fn carry_swing(
    twin: &mut Twin,
    script: &Script,
    home: &[f64; 3],
    lift_s: f64,
    wrist: usize,
    seconds: f64,
) -> Swing {
    use std::f64::consts::TAU;
    script.drive(twin, home, lift_s);
    let (lift, _) = script.at(lift_s, home);
    let in_wrist = |t: &Twin| t.link_pose(wrist).inverse() * t.object_pose();
    let p0 = in_wrist(twin);
    let t0 = twin.time();
    let mut dropped_at_s = None;
    while twin.time() < t0 + seconds {
        let u = twin.time() - t0;
        let w = u.min(1.0);
        twin.set_arm_targets(&[
            lift[0] + w * 0.5 * (TAU * 0.5 * u).sin(),
            lift[1] + w * 0.15 * (TAU * 0.3 * u).sin(),
            lift[2],
        ]);
        twin.step();
        if dropped_at_s.is_none() && twin.object_pose().translation.z < 0.05 {
            dropped_at_s = Some(twin.time() - t0);
        }
    }
    let p1 = in_wrist(twin);
    Swing {
        seconds,
        creep_m: (p1.translation.vector - p0.translation.vector).norm(),
        turned_rad: (p0.inverse() * p1).rotation.angle(),
        dropped_at_s,
        grasped_at_end: twin.grasped(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn min_jerk_profile() {
        assert_eq!(min_jerk(0.0), 0.0);
        assert_eq!(min_jerk(1.0), 1.0);
        assert!((min_jerk(0.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn parses_and_interpolates() {
        let s = Script::parse(
            Path::new("s.csv"),
            "t,q1,q2,q3,gripper\n1,1,0,0,0\n2,1,1,0,1\n",
        )
        .unwrap();
        let (q, c) = s.at(0.5, &[0.0; 3]);
        assert!((q[0] - 0.5).abs() < 1e-12 && !c);
        let (q, c) = s.at(1.5, &[0.0; 3]);
        assert!((q[1] - 0.5).abs() < 1e-12 && c);
        let (q, _) = s.at(9.0, &[0.0; 3]);
        assert_eq!(q, [1.0, 1.0, 0.0]);
        let e = Script::parse(Path::new("s.csv"), "1,1,0,0,2\n")
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "s.csv:1:5: gripper must be 0 (open) or 1 (closed), got 2"
        );
        let e = Script::parse(Path::new("s.csv"), "1,1,0,0,0\n0.5,1,0,0,0\n")
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("s.csv:2:1: time 0.5 does not increase"),
            "{e}"
        );
    }
}
