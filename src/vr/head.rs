//! The head in the loop, measured on recorded head motion: how far the view a Cardboard shows is
//! from where the head points when the photons leave the screen ("head-to-photon" error), with
//! and without head-motion prediction over the round trip and late reprojection on the page.
//!
//! The pipeline, stepped at the display's rate (a trace resampled to it):
//! - the operator's side reads the head (its orientation at display tick k, `h_k`) and sends the
//!   camera mount a command: the head as it is (`none`, `reprojection`) or as a predictor
//!   expects it one round trip ahead (`prediction`, `both`), since the frame that command makes
//!   is shown a round trip later;
//! - the command reaches the remote half a round trip later; its camera sits on a pan-tilt(-roll)
//!   mount that turns toward the newest command at most [`HeadConfig::mount_speed_rad_s`], so it
//!   cannot follow instantly either; each frame is rendered at the mount's orientation and
//!   stamped with it;
//! - the frame reaches the page half a round trip later and is shown at the next display tick;
//! - with late reprojection (`reprojection`, `both`), the page rotates the frame by the
//!   difference between its stamp and the newest head orientation the page has (one display
//!   tick old, [`HeadConfig::sensor_age_s`]) just before showing it: the view then points where
//!   the head pointed a moment ago, and where the rotation moved the view beyond the rendered
//!   field (the field is rendered [`HeadConfig::margin_rad`] wider on every side) the eye sees
//!   nothing — the **uncovered share** of the view.
//!
//! Orientations are the traces' heading, pitch and roll (a Y-X-Z decomposition whose
//! singularity sits at looking straight up or down, [`crate::trace::mvp360`]). The predictors
//! predict them as the live loop does, on the rotation vector from a moving anchor
//! ([`crate::vr::view::HeadPredictor`], [`Coordinates::RotationVector`], the default), or as the
//! three angles themselves ([`Coordinates::Angles`]); the errors are the angles of the rotations
//! between orientations, so that no parameterisation enters them.

use nalgebra::{UnitQuaternion, Vector3};

use crate::filters::{Angles, FilterError, Predictor};
use crate::trace::Trace;

/// The pipeline's settings (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadConfig {
    /// The round trip, seconds.
    pub latency_s: f64,
    /// The display's rate, frames per second (default 60, a phone's).
    pub display_fps: f64,
    /// The camera mount's largest angular speed, rad/s (default 360°/s, a hobby servo's).
    pub mount_speed_rad_s: f64,
    /// The rendered field's margin beyond the view on every side, radians (default 10°).
    pub margin_rad: f64,
    /// The view's field, horizontal and vertical, radians (default 90° × 90°, a Cardboard eye).
    pub fov_rad: [f64; 2],
    /// How old the newest head orientation is when the page reprojects, seconds (default one
    /// display tick).
    pub sensor_age_s: f64,
    /// What the predictor predicts (default: the rotation vector, as the loop).
    pub coordinates: Coordinates,
}

/// The coordinates a head predictor works in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Coordinates {
    /// The rotation vector from an anchor that follows the head
    /// ([`crate::vr::view::HeadPredictor`]; the live loop's).
    #[default]
    RotationVector,
    /// Heading, pitch and roll as three angles (singular at looking straight up or down).
    Angles,
}

impl Default for HeadConfig {
    fn default() -> Self {
        HeadConfig {
            latency_s: 0.4,
            display_fps: 60.0,
            mount_speed_rad_s: 360f64.to_radians(),
            margin_rad: 10f64.to_radians(),
            fov_rad: [90f64.to_radians(); 2],
            sensor_age_s: 1.0 / 60.0,
            coordinates: Coordinates::default(),
        }
    }
}

/// What is done about the latency.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Technique {
    /// Nothing: the mount follows the head as it was, the frame is shown as rendered.
    None,
    /// The mount follows the predicted head.
    Prediction,
    /// The page rotates each frame to the newest head orientation.
    Reprojection,
    /// Both.
    Both,
}

impl Technique {
    /// Every technique, in the table's order.
    pub const ALL: [Technique; 4] = [
        Technique::None,
        Technique::Prediction,
        Technique::Reprojection,
        Technique::Both,
    ];

    fn predicts(self) -> bool {
        matches!(self, Technique::Prediction | Technique::Both)
    }

    fn reprojects(self) -> bool {
        matches!(self, Technique::Reprojection | Technique::Both)
    }
}

impl std::fmt::Display for Technique {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Technique::None => "none",
            Technique::Prediction => "prediction",
            Technique::Reprojection => "reprojection",
            Technique::Both => "both",
        })
    }
}

/// Per displayed frame, the head-to-photon error and the uncovered share.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeadRun {
    /// Head-to-photon orientation error per displayed frame, degrees.
    pub error_deg: Vec<f64>,
    /// The share of the view no rendered pixel covers, per displayed frame.
    pub uncovered: Vec<f64>,
}

/// The orientation of heading, pitch and roll (Y-X-Z).
pub fn orientation(a: &Angles) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a[0])
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a[1])
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a[2])
}

/// The share of a view of field `fov` looking along `view` that a frame rendered along
/// `rendered`, `margin` wider on every side, does not cover (the camera looks along +z, x right,
/// y up; sampled on a 32 × 32 grid of the view).
pub fn uncovered_share(
    view: &UnitQuaternion<f64>,
    rendered: &UnitQuaternion<f64>,
    fov: [f64; 2],
    margin: f64,
) -> f64 {
    const N: usize = 32;
    let (tx, ty) = ((0.5 * fov[0]).tan(), (0.5 * fov[1]).tan());
    let (rx, ry) = ((0.5 * fov[0] + margin).tan(), (0.5 * fov[1] + margin).tan());
    let to_rendered = rendered.inverse() * view;
    let mut out = 0;
    for i in 0..N {
        for j in 0..N {
            let u = (2.0 * (i as f64 + 0.5) / N as f64 - 1.0) * tx;
            let v = (2.0 * (j as f64 + 0.5) / N as f64 - 1.0) * ty;
            let d = to_rendered * Vector3::new(u, v, 1.0);
            let inside = d.z > 0.0 && (d.x / d.z).abs() <= rx && (d.y / d.z).abs() <= ry;
            out += !inside as usize;
        }
    }
    out as f64 / (N * N) as f64
}

/// Replay `trace` (already at the display's rate) through the pipeline with `technique`; the
/// predictor is used for the prediction techniques (and restarted at each segment).
pub fn run(
    trace: &Trace,
    predictor: &mut dyn Predictor,
    config: &HeadConfig,
    technique: Technique,
) -> Result<HeadRun, FilterError> {
    let fps = config.display_fps;
    let half = (0.5 * config.latency_s * fps).round() as usize;
    let age = (config.sensor_age_s * fps).round() as usize;
    let step = config.mount_speed_rad_s / fps;
    let mut out = HeadRun::default();
    for seg in &trace.segments {
        let s = &seg.samples;
        if s.is_empty() {
            continue;
        }
        let head: Vec<UnitQuaternion<f64>> = s.iter().map(|x| orientation(&x.q)).collect();
        // The commands sent at each tick.
        let mut commands = Vec::with_capacity(s.len());
        let mut anchored = crate::vr::view::HeadPredictor::new(&mut *predictor);
        anchored.restart();
        for (k, x) in s.iter().enumerate() {
            if !technique.predicts() {
                commands.push(head[k]);
                continue;
            }
            commands.push(match config.coordinates {
                Coordinates::RotationVector => {
                    anchored.observe(x.t, &head[k])?;
                    anchored.predict(config.latency_s)
                }
                Coordinates::Angles => {
                    let p = anchored.inner_mut();
                    p.observe(&x.sample())?;
                    orientation(&p.predict(config.latency_s))
                }
            });
        }
        // The mount at each tick, turning toward the newest command that has arrived.
        let mut mount = Vec::with_capacity(s.len());
        let mut m = head[0];
        for j in 0..s.len() {
            if j >= half {
                let target = commands[j - half];
                let angle = m.angle_to(&target);
                m = match angle <= step {
                    true => target,
                    false => m.slerp(&target, step / angle),
                };
            }
            mount.push(m);
        }
        // Each displayed frame: rendered half a round trip before, at the mount's orientation.
        for k in (2 * half).max(age)..s.len() {
            let rendered = mount[k - half];
            let (view, uncovered) = match technique.reprojects() {
                true => {
                    let newest = head[k - age];
                    let u = uncovered_share(&newest, &rendered, config.fov_rad, config.margin_rad);
                    (newest, u)
                }
                false => (rendered, 0.0),
            };
            out.error_deg.push(view.angle_to(&head[k]).to_degrees());
            out.uncovered.push(uncovered);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trace::{Segment, TraceSample};

    fn trace_of(f: impl Fn(f64) -> Angles, seconds: f64, fps: f64) -> Trace {
        let samples = (0..(seconds * fps) as usize)
            .map(|k| {
                let t = k as f64 / fps;
                TraceSample {
                    t,
                    q: f(t),
                    stylus: None,
                    buttons: None,
                }
            })
            .collect();
        Trace {
            path: "turn".into(),
            format: crate::trace::TraceFormat::Csv,
            segments: vec![Segment { samples }],
            gaps: 0,
            dropped: 0,
        }
    }

    #[test]
    fn reprojection_covers_the_view_within_the_margin_and_not_beyond() {
        let fov = [90f64.to_radians(); 2];
        let m = 10f64.to_radians();
        let look = |yaw: f64| orientation(&[yaw.to_radians(), 0.0, 0.0]);
        assert_eq!(uncovered_share(&look(0.0), &look(0.0), fov, m), 0.0);
        assert_eq!(uncovered_share(&look(9.0), &look(0.0), fov, m), 0.0);
        // 20° of yaw against a 10° margin: the view's directions from 35° to 45° off its
        // centre are bare, on the image plane (1 − tan 35°) / 2 = 0.150 of its width.
        let bare = uncovered_share(&look(20.0), &look(0.0), fov, m);
        assert!((bare - 0.150).abs() < 0.01, "{bare}");
        // Turned right away: nothing covered.
        assert_eq!(uncovered_share(&look(180.0), &look(0.0), fov, m), 1.0);
        // A 30° roll swings the view's corners out: 10° of margin still holds them (the corner
        // reaches 1.37 on the image plane, the margin gives tan 55° = 1.43), 5° does not.
        let rolled = orientation(&[0.0, 0.0, 30f64.to_radians()]);
        assert_eq!(uncovered_share(&rolled, &look(0.0), fov, m), 0.0);
        assert!(uncovered_share(&rolled, &look(0.0), fov, 5f64.to_radians()) > 0.0);
    }

    #[test]
    fn a_steady_turn_costs_the_round_trip_and_both_techniques_win_it_back() {
        // The head turning at 30°/s, a mount fast enough to follow.
        let trace = trace_of(|t| [(30f64 * t).to_radians(), 0.0, 0.0], 6.0, 60.0);
        let config = HeadConfig {
            latency_s: 0.4,
            ..Default::default()
        };
        let mut p = crate::filters::build("lkf", &Default::default()).unwrap();
        let median = |r: &HeadRun| {
            let mut e = r.error_deg.clone();
            e.sort_by(f64::total_cmp);
            e[e.len() / 2]
        };
        let none = run(&trace, p.as_mut(), &config, Technique::None).unwrap();
        // The view is a round trip behind the head: 30°/s × 0.4 s.
        assert!((median(&none) - 12.0).abs() < 0.6, "{}", median(&none));
        let predicted = run(&trace, p.as_mut(), &config, Technique::Prediction).unwrap();
        assert!(median(&predicted) < 1.0, "{}", median(&predicted));
        let reprojected = run(&trace, p.as_mut(), &config, Technique::Reprojection).unwrap();
        // A display tick behind (0.5°), but the 12° turn leaves a bare strip.
        assert!(
            (median(&reprojected) - 0.5).abs() < 0.05,
            "{}",
            median(&reprojected)
        );
        assert!(reprojected.uncovered.iter().sum::<f64>() > 0.0);
        let both = run(&trace, p.as_mut(), &config, Technique::Both).unwrap();
        let share = |r: &HeadRun| r.uncovered.iter().sum::<f64>() / r.uncovered.len() as f64;
        assert!(share(&both) < 0.01, "{}", share(&both));
        assert!(median(&both) < 0.6);
    }
}
