//! A scripted human operator: a model of a person doing the thesis's task (4.1) with the Omni,
//! who acts only on what the display shows.
//!
//! The task is a list of goals in the arm's joint space: pass a via point (a planned waypoint,
//! not looked at), reach a pose and see the arm there (finely where the fingers must line up
//! with the object, coarsely over the place target and back home), close or open the gripper.
//! The operator moves its hand — the Omni's three joint angles, which the scene's
//! mapping turns into arm targets — in **minimum-jerk sub-movements** (Flash & Hogan, J.
//! Neurosci. 1985): x(τ) = x0 + (x1 − x0)(10τ³ − 15τ⁴ + 6τ⁵).
//!
//! **Calibrated on human motion** (the default; [`FITTED`], from [`super::fit`] on the shared
//! kinesis reach-to-grasp recording, `teletwin operator fit`):
//!
//! | | person (kinesis, retargeted to the Omni) | model |
//! |---|---|---|
//! | movement time | Fitts: T = −0.024 s + 0.509 s/bit · ID (r² 0.82, 96 movements) | T = a + b·log2(1 + A/W), A the amplitude, W twice the goal's tolerance, ±26 % |
//! | blending | sub-movement junctions at a median 0.51 of the smaller peak speed | a via point's movement has the next added at 70 % of its duration (the onset giving a 0.51 junction) |
//! | dwell at the object | median 0.57 s | the grasp held ≥ 0.57 s before lifting |
//! | end-point scatter | 2.4 % of the reach's amplitude (σ of the end points) | 2.4 % |
//! | velocity profile | reach: peak/mean 2.60, peak at 0.15 of the duration (a minimum-jerk reach measured the same way: 1.59, 0.50) | minimum jerk ([`OperatorConfig::shaped`]: the person's figures as a Beta-shaped speed) |
//!
//! Facts from the literature it is built on as well:
//! - the **primary sub-movement** covers most of the distance and falls slightly short (5 %);
//!   **corrective sub-movements** follow when what is seen is off target (Meyer et al.,
//!   Psychological Review 1988);
//! - a change on the display is acted on after a **visual reaction time** of ≈ 200–250 ms (220);
//! - a sub-movement is done when a frame shown after the hand stopped has the arm on target;
//!   otherwise, under delay, operators **move and wait**: they wait until the display shows the
//!   arm still (for a dwell time), react, then correct (Ferrell 1965; Sheridan & Ferrell 1963),
//!   so completion time grows by about (number of checks) × delay, and a predictor that makes the
//!   display show the arm arrive sooner wins that time back. This is how the model slows down
//!   under delay; `teletwin operator check` checks the slowdown against the thesis's and
//!   MacKenzie & Ware's (CHI 1993). (A variant that waited for rest before every next step made
//!   every predictor lose: a prediction's overshoot at each stop only delays the moment the arm
//!   looks still.)
//! - it presses the grasp button and **waits to see the grasp** (or feel it) before lifting, and
//!   waits to see the release before leaving.
//!
//! Two variants take more from the fit and are measured beside it, not used by default (the
//! check finds their motion harder to predict than the person's over 400–800 ms; the guide, "The
//! scripted operator"): [`OperatorConfig::shaped`] gives each sub-movement its class's measured
//! velocity profile ([`Profile::Fitted`], [`super::profile`]) and times whole strokes through
//! via points by the law, as it was fitted; [`OperatorConfig::curved`] makes each such stroke
//! one sub-movement along a curve through its via points ([`Path`]).
//!
//! The first model ([`OperatorConfig::legacy`]) is kept to compare with: a constant 3 rad/s
//! (the thesis's instruction to keep the rotational speed constant), sub-movements of at least
//! 0.15 s, stopping at every via point.
//!
//! Everything random (speed, undershoot, scatter) comes from a seed: the same seed gives the same
//! operator.

use serde::{Deserialize, Serialize};

use crate::filters::omni;
use crate::haptics::{Capabilities, DeviceState, HapticDevice, HapticError};
use crate::rng::SplitMix;
use crate::sim::scene::Mapping;

use super::fit::dist;
pub use super::profile::Shape;
use super::profile::{BetaProfile, ProfileError};

/// Parameters of the operator model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Visual reaction time, seconds (default: 0.22; 200–250 ms for a change on a display).
    pub reaction_s: f64,
    /// Mean rotational speed of the hand's joints during a sub-movement, rad/s (default: 3.0).
    pub speed_rad_s: f64,
    /// Trial-to-trial relative spread of that speed (default: 0.1).
    pub speed_spread: f64,
    /// Shortest sub-movement, seconds (default: 0.15).
    pub min_move_s: f64,
    /// Mean fraction of the distance the primary sub-movement falls short (default: 0.05).
    pub undershoot: f64,
    /// Endpoint scatter, relative to the amplitude, standard deviation (default: 0.04).
    pub scatter: f64,
    /// Largest arm-joint error the operator accepts as "on target" where the task needs
    /// precision (lining the fingers up with the object), radians (default: 0.015, about 4 mm at
    /// the gripper).
    pub tolerance_rad: f64,
    /// The same where it does not (over the place target, back home), radians (default: 0.05,
    /// about 1.3 cm at the gripper; the target region leaves the object ±2 cm).
    pub coarse_tolerance_rad: f64,
    /// Displayed arm joint speed below which the arm "has come to rest", rad/s (default: 0.1).
    pub rest_rad_s: f64,
    /// How long the displayed arm must look still to be judged at rest, seconds (default: 0.15;
    /// seeing that something has stopped takes a moment).
    pub rest_dwell_s: f64,
    /// How long the operator waits to see the arm respond before judging it anyway, seconds
    /// (default: 2).
    pub give_up_s: f64,
    /// Corrective sub-movements per goal before the operator accepts the pose (default: 4).
    pub max_corrections: usize,
    /// Largest offset of the hand from the target's hand position that corrections may build up,
    /// radians (default: 0.1).
    pub max_offset_rad: f64,
    /// Whether the operator takes the vibration felt at the fingers' first touch as the sign
    /// that the gripper has closed on the object (default: true; thesis 3.2).
    pub feels_vibration: bool,
    /// Reaction time to a touch, seconds (default: 0.15; simple reaction to touch is some 40–50
    /// ms quicker than to light, Welford, "Reaction Times", 1980).
    pub tactile_reaction_s: f64,
    /// Smallest force amplitude the hand notices, newtons (default: 0.05).
    pub feel_threshold_n: f64,
    /// How a sub-movement's duration is chosen (default: Fitts' law).
    pub timing: Timing,
    /// Fitts' law intercept a, seconds ([`Timing::Fitts`]; default: fitted).
    pub fitts_a_s: f64,
    /// Fitts' law slope b, seconds per bit ([`Timing::Fitts`]; default: fitted).
    pub fitts_b_s_per_bit: f64,
    /// Relative scatter of each sub-movement's duration about Fitts' law, standard deviation
    /// ([`Timing::Fitts`]; default: fitted).
    pub duration_spread: f64,
    /// When the movement to a via point has run this fraction of its duration, the next one is
    /// added to it (the hand passes the via point in one curved stroke); 1: it stops there
    /// (default: fitted). With [`Profile::Fitted`] the onset is instead the one at which two of
    /// the movement's sub-movements leave [`OperatorConfig::junction`].
    pub overlap: f64,
    /// Whether Fitts' law times whole strokes ([`Timing::Fitts`]): the sub-movements through a
    /// chain of via points are scaled together so that the stroke lasts what the law gives for
    /// its amplitude (the law was fitted to whole measured movements); false: each sub-movement
    /// is timed by the law on its own. Default: false ([`OperatorConfig::shaped`]: true).
    pub stroke_timing: bool,
    /// Whether a stroke through via points is one sub-movement along a curve through them
    /// ([`Path`]), its duration Fitts' law's for the whole stroke, instead of a sub-movement to
    /// each via point blended into the next. Default: false.
    pub curved_strokes: bool,
    /// The speed at the junction of two blended sub-movements, over the smaller peak
    /// ([`Profile::Fitted`]; default: fitted).
    pub junction: f64,
    /// Least time from pressing the grasp button to lifting, seconds (default: fitted, the
    /// person's dwell at the object).
    pub grasp_dwell_s: f64,
    /// Velocity profile of the sub-movements (default: minimum jerk).
    pub profile: Profile,
    /// The velocity profile of a primary sub-movement towards the object ([`Profile::Fitted`];
    /// default: the person's reaches).
    pub reach_shape: Shape,
    /// The same of the other primary sub-movements (default: the person's movements away from
    /// the object).
    pub away_shape: Shape,
    /// The same of a corrective sub-movement (default: the person's corrections).
    pub corrective_shape: Shape,
    /// Ramp fraction of the constant-speed profile (default: 0.15).
    pub ramp: f64,
    /// Random seed.
    pub seed: u64,
}

/// The operator's parameters fitted to the shared reach-to-grasp recording by
/// `teletwin operator fit` ([`super::fit`]); [`OperatorConfig::default`] uses them, and a test
/// checks that the fit still gives them.
pub const FITTED: super::fit::Fit = super::fit::Fit {
    fitts_a_s: -0.024,
    fitts_b_s_per_bit: 0.509,
    duration_spread: 0.260,
    overlap: 0.703,
    junction: 0.51,
    grasp_dwell_s: 0.570,
    scatter: 0.0243,
    reach_shape: Shape {
        time_to_peak: 0.146,
        peak_over_mean: 2.604,
    },
    away_shape: Shape {
        time_to_peak: 0.673,
        peak_over_mean: 1.472,
    },
    corrective_shape: Shape {
        time_to_peak: 0.462,
        peak_over_mean: 1.351,
    },
};

impl Default for OperatorConfig {
    /// The operator calibrated on human motion ([`FITTED`]).
    fn default() -> Self {
        OperatorConfig {
            timing: Timing::Fitts,
            fitts_a_s: FITTED.fitts_a_s,
            fitts_b_s_per_bit: FITTED.fitts_b_s_per_bit,
            duration_spread: FITTED.duration_spread,
            overlap: FITTED.overlap,
            junction: FITTED.junction,
            stroke_timing: false,
            curved_strokes: false,
            grasp_dwell_s: FITTED.grasp_dwell_s,
            scatter: FITTED.scatter,
            ..Self::legacy()
        }
    }
}

impl OperatorConfig {
    /// The calibrated operator with two more fitted quantities (`--operator-model shaped`): the
    /// sub-movements' velocity profiles are the person's measured ones ([`Profile::Fitted`]), and
    /// Fitts' law times whole strokes through via points ([`OperatorConfig::stroke_timing`]), as
    /// it was fitted. Not the default: the check finds its motion less predictable than the
    /// person's over 800 ms (the guide, "The scripted operator").
    pub fn shaped() -> Self {
        OperatorConfig {
            profile: Profile::Fitted,
            stroke_timing: true,
            ..Self::default()
        }
    }

    /// [`OperatorConfig::shaped`] passing via points as a person mostly does
    /// (`--operator-model curved`): a stroke through via points is one sub-movement along a
    /// curve through them ([`OperatorConfig::curved_strokes`]).
    pub fn curved() -> Self {
        OperatorConfig {
            curved_strokes: true,
            ..Self::shaped()
        }
    }

    /// The first operator model, kept to compare with: sub-movements at a constant 3 rad/s (at
    /// least 0.15 s), stopping at every via point, no dwell.
    pub fn legacy() -> Self {
        OperatorConfig {
            timing: Timing::ConstantSpeed,
            fitts_a_s: 0.0,
            fitts_b_s_per_bit: 0.0,
            duration_spread: 0.0,
            overlap: 1.0,
            junction: 0.0,
            stroke_timing: false,
            curved_strokes: false,
            grasp_dwell_s: 0.0,
            reaction_s: 0.22,
            speed_rad_s: 3.0,
            speed_spread: 0.1,
            min_move_s: 0.15,
            undershoot: 0.05,
            scatter: 0.04,
            tolerance_rad: 0.015,
            coarse_tolerance_rad: 0.05,
            rest_rad_s: 0.1,
            rest_dwell_s: 0.15,
            give_up_s: 2.0,
            max_corrections: 4,
            max_offset_rad: 0.1,
            feels_vibration: true,
            tactile_reaction_s: 0.15,
            feel_threshold_n: 0.05,
            profile: Profile::MinimumJerk,
            reach_shape: FITTED.reach_shape,
            away_shape: FITTED.away_shape,
            corrective_shape: FITTED.corrective_shape,
            ramp: 0.15,
            seed: 1,
        }
    }
}

impl OperatorConfig {
    /// The operator model named `name`: `human` or `calibrated` (the default), `shaped`,
    /// `curved`, or `legacy`.
    pub fn named(name: &str) -> Result<Self, crate::text::Unknown> {
        Ok(match name {
            "human" | "calibrated" => Self::default(),
            "shaped" => Self::shaped(),
            "curved" => Self::curved(),
            "legacy" => Self::legacy(),
            _ => {
                return Err(crate::text::Unknown::new(
                    "operator model",
                    name,
                    "`human` (or `calibrated`), `shaped`, `curved`, `legacy`, or a `.toml` of operator parameters",
                ))
            }
        })
    }
}

/// Why operator parameters in TOML could not be applied.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// The text is not TOML.
    #[error("not TOML: {0}")]
    Toml(#[from] toml::de::Error),
    /// A key is not a parameter, or a value has the wrong type.
    #[error("{0}")]
    Key(String),
}

impl OperatorConfig {
    /// This configuration with the parameters in `text` (TOML, the keys of [`OperatorConfig`],
    /// e.g. what `teletwin operator fit --out` writes) put over it; keys not given keep their
    /// values here. An unknown key or a value of the wrong type is an error naming it.
    pub fn with_params(&self, text: &str) -> Result<Self, ParamsError> {
        let over: toml::Table = text.parse()?;
        let mut merged = match toml::Value::try_from(self) {
            Ok(toml::Value::Table(t)) => t,
            Ok(_) => return Err(ParamsError::Key("the configuration is not a table".into())),
            Err(e) => return Err(ParamsError::Key(e.to_string())),
        };
        for (k, v) in over {
            if !merged.contains_key(&k) {
                return Err(ParamsError::Key(format!(
                    "unknown operator parameter `{k}`"
                )));
            }
            merged.insert(k, v);
        }
        OperatorConfig::deserialize(toml::Value::Table(merged))
            .map_err(|e| ParamsError::Key(e.to_string().trim().to_string()))
    }
}

impl OperatorConfig {
    /// The arm-joint tolerance of a [`Goal::Reach`] of this accuracy, radians.
    pub fn tolerance(&self, accuracy: Accuracy) -> f64 {
        match accuracy {
            Accuracy::Fine => self.tolerance_rad,
            Accuracy::Coarse => self.coarse_tolerance_rad,
        }
    }
}

/// The width, in hand angles, of what a sub-movement towards a goal with this tolerance (arm
/// radians) aims at through `mapping`: twice the tolerance (the W of Fitts' law).
pub fn target_width(mapping: &Mapping, tolerance_rad: f64) -> f64 {
    let s = (0..3).fold(0.0f64, |m, i| m.max(mapping.scale[i].abs()));
    2.0 * tolerance_rad / s.max(1e-9)
}

/// How the scripted operator chooses a sub-movement's duration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Timing {
    /// Fitts' law, T = a + b·log2(1 + A/W): A the sub-movement's joint-space amplitude, W the
    /// width of what it aims at (twice the goal's tolerance), a and b fitted to human motion.
    Fitts,
    /// T = max(T_min, |Δθ|_max / ω): a constant rotational speed (the first model).
    ConstantSpeed,
}

/// The velocity profile of a sub-movement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Profile {
    /// Minimum jerk (Flash & Hogan 1985): the natural shape of a point-to-point movement.
    MinimumJerk,
    /// Constant speed between short ramps: the thesis's instruction to "keep the rotational
    /// speed constant".
    ConstantSpeed,
    /// Beta-shaped speed ([`super::profile`]) with the measured shape of the movement's class:
    /// [`OperatorConfig::reach_shape`] for a primary sub-movement towards the object (to the
    /// grasp, or to a via point on the way there), [`OperatorConfig::corrective_shape`] for a
    /// correction, [`OperatorConfig::away_shape`] for the others.
    Fitted,
}

/// What a sub-movement is, for its velocity profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Reach,
    Away,
    Corrective,
}

/// Position fraction at time fraction τ of a trapezoidal velocity profile whose acceleration and
/// deceleration ramps each take `ramp` of the duration.
pub fn constant_speed(tau: f64, ramp: f64) -> f64 {
    let t = tau.clamp(0.0, 1.0);
    let r = ramp.clamp(1e-6, 0.5);
    let v = 1.0 / (1.0 - r); // peak speed, so that the area is 1
    if t < r {
        0.5 * v * t * t / r
    } else if t <= 1.0 - r {
        0.5 * v * r + v * (t - r)
    } else {
        let d = 1.0 - t;
        1.0 - 0.5 * v * d * d / r
    }
}

/// How close to a [`Goal::Reach`] pose the operator wants to see the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Accuracy {
    /// Within [`OperatorConfig::tolerance_rad`].
    Fine,
    /// Within [`OperatorConfig::coarse_tolerance_rad`].
    Coarse,
}

/// A step of the task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// Pass through these joint angles (base yaw, shoulder, elbow), radians, on the way to the
    /// next goal: a planned via point, moved to and left without looking at the display.
    Via([f64; 3]),
    /// Bring the arm to these joint angles and see it there, correcting until it is.
    Reach([f64; 3], Accuracy),
    /// Press (true) or release (false) the grasp button, and wait to see the gripper respond.
    Grip(bool),
}

/// What the operator sees: the state carried by the last displayed frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shown {
    /// When it was displayed (loop time), seconds.
    pub t: f64,
    /// The arm's joint angles in the frame, radians.
    pub arm_q: [f64; 3],
    /// Whether the frame shows the object grasped.
    pub grasped: bool,
    /// Where the frame shows the object (world, metres), where it says.
    pub object_m: Option<[f64; 3]>,
}

/// How the operator re-aims its reach at the object where it sees it, when that is not where
/// the task was planned ([`ScriptedOperator::with_aim`]): a person looks at the object before
/// reaching for it and goes where it is, not where a model of the scene says it should be.
#[derive(Clone)]
pub struct Aim {
    /// The object's position (x, y) the goals are planned for, metres.
    pub planned_xy: [f64; 2],
    /// The goals above the object, at it and above it again (the task's first, second and
    /// fourth) for the object at (x, y); None where it cannot be reached.
    pub replan: std::sync::Arc<dyn Fn([f64; 2]) -> Option<[Goal; 3]> + Send + Sync>,
}

impl std::fmt::Debug for Aim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Aim")
            .field("planned_xy", &self.planned_xy)
            .finish_non_exhaustive()
    }
}

/// The operator re-aims when it sees the object at least this far from where it aims, metres
/// (a few millimetres are within what it grasps anyway, and within what it can see).
pub const AIM_MIN_M: f64 = 0.002;

#[derive(Debug, Clone)]
struct Move {
    /// The displacement it adds to the hand.
    delta: [f64; 3],
    t0: f64,
    duration: f64,
    kind: Kind,
    /// The path of a curved stroke through via points (a straight line otherwise).
    path: Option<std::sync::Arc<Path>>,
}

/// The path of a stroke through its via points, in hand angles: a centripetal Catmull–Rom
/// spline through the points (Barry & Goldman's form; centripetal: no cusps and no loops, Yuksel
/// et al. 2011), its ends extended by reflection, sampled and walked by arc length.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    points: Vec<[f64; 3]>,
    /// Arc length from the start to each sample.
    arc: Vec<f64>,
}

/// Samples of each segment of a [`Path`].
const PATH_SAMPLES: usize = 64;

impl Path {
    /// The spline through `p` (at least two points; repeated points are dropped).
    pub fn through(p: &[[f64; 3]]) -> Path {
        let d = dist;
        let mut k: Vec<[f64; 3]> = Vec::with_capacity(p.len() + 2);
        for q in p {
            if k.last().is_none_or(|l| d(l, q) > 1e-9) {
                k.push(*q);
            }
        }
        if k.len() < 2 {
            let q = k.first().copied().unwrap_or([0.0; 3]);
            return Path {
                points: vec![q, q],
                arc: vec![0.0, 0.0],
            };
        }
        let refl =
            |a: &[f64; 3], b: &[f64; 3]| [2.0 * a[0] - b[0], 2.0 * a[1] - b[1], 2.0 * a[2] - b[2]];
        let (first, last) = (refl(&k[0], &k[1]), refl(&k[k.len() - 1], &k[k.len() - 2]));
        k.insert(0, first);
        k.push(last);
        let mut points = vec![k[1]];
        for i in 1..k.len() - 2 {
            let (p0, p1, p2, p3) = (k[i - 1], k[i], k[i + 1], k[i + 2]);
            // Knots spaced by the square root of the chord (centripetal).
            let t0 = 0.0;
            let t1 = t0 + d(&p0, &p1).sqrt().max(1e-9);
            let t2 = t1 + d(&p1, &p2).sqrt().max(1e-9);
            let t3 = t2 + d(&p2, &p3).sqrt().max(1e-9);
            let lerp = |a: &[f64; 3], b: &[f64; 3], ta: f64, tb: f64, t: f64| {
                let w = (t - ta) / (tb - ta);
                [
                    a[0] + (b[0] - a[0]) * w,
                    a[1] + (b[1] - a[1]) * w,
                    a[2] + (b[2] - a[2]) * w,
                ]
            };
            for s in 1..=PATH_SAMPLES {
                let t = t1 + (t2 - t1) * s as f64 / PATH_SAMPLES as f64;
                let a1 = lerp(&p0, &p1, t0, t1, t);
                let a2 = lerp(&p1, &p2, t1, t2, t);
                let a3 = lerp(&p2, &p3, t2, t3, t);
                let b1 = lerp(&a1, &a2, t0, t2, t);
                let b2 = lerp(&a2, &a3, t1, t3, t);
                points.push(lerp(&b1, &b2, t1, t2, t));
            }
        }
        let mut arc = vec![0.0];
        for w in points.windows(2) {
            let l = arc[arc.len() - 1] + d(&w[0], &w[1]);
            arc.push(l);
        }
        Path { points, arc }
    }

    /// Its length, hand radians.
    pub fn length(&self) -> f64 {
        self.arc[self.arc.len() - 1]
    }

    /// The start.
    pub fn start(&self) -> [f64; 3] {
        self.points[0]
    }

    /// The end.
    pub fn end(&self) -> [f64; 3] {
        self.points[self.points.len() - 1]
    }

    /// The point a fraction `u` of the length along it.
    pub fn at(&self, u: f64) -> [f64; 3] {
        let s = u.clamp(0.0, 1.0) * self.length();
        let i = self
            .arc
            .partition_point(|a| *a < s)
            .clamp(1, self.arc.len() - 1);
        let (a, b) = (self.arc[i - 1], self.arc[i]);
        let w = if b > a { (s - a) / (b - a) } else { 1.0 };
        let (p, q) = (self.points[i - 1], self.points[i]);
        [
            p[0] + (q[0] - p[0]) * w,
            p[1] + (q[1] - p[1]) * w,
            p[2] + (q[2] - p[2]) * w,
        ]
    }
}

/// What the operator expects to see after a sub-movement: the displayed arm coming to within
/// half the movement (plus the fine tolerance) of where the movement sends it. Judged by the end
/// point, not by distance from the start, so that it holds when the start was never shown (a
/// movement chained on to a via point before the display caught up).
#[derive(Debug, Clone, Copy)]
struct Expect {
    end_arm: [f64; 3],
    amplitude: f64,
}

/// The scripted operator (see the module docs). It is a [`HapticDevice`]: `read` gives its hand's
/// joint angles and buttons; [`ScriptedOperator::show`] gives it what the display shows.
#[derive(Debug, Clone)]
pub struct ScriptedOperator {
    config: OperatorConfig,
    mapping: Mapping,
    goals: Vec<Goal>,
    goal: usize,
    hand: [f64; 3],
    buttons: u32,
    /// The hand with every finished sub-movement added in.
    base: [f64; 3],
    /// The sub-movements under way (added to one another: Flash & Henis 1991).
    moves: Vec<Move>,
    /// No going on from a grasp before this loop time (the dwell at the object).
    dwell_until: f64,
    /// Sub-movements made for the current goal.
    attempts: usize,
    /// Loop time before which the operator does nothing (reacting).
    busy_until: f64,
    /// When the current wait for the display began (a movement ended or a button changed).
    waiting_since: Option<f64>,
    /// The response the last sub-movement should show, until it has been seen.
    expect: Option<Expect>,
    /// Whether a frame shown since the hand stopped had the arm off target (the operator has had
    /// to wait for it to arrive).
    waited: bool,
    speed: f64,
    rng: SplitMix,
    shown: Option<Shown>,
    /// Since when (display time) the displayed arm has looked still.
    still_since: Option<f64>,
    done_at: Option<f64>,
    submovements: usize,
    /// Loop time of the last read.
    now: f64,
    /// The reach, away and corrective profiles ([`Profile::Fitted`]; empty otherwise).
    profiles: Vec<BetaProfile>,
    /// The duration factor of the stroke under way ([`OperatorConfig::stroke_timing`]).
    stroke: Option<f64>,
    /// The onset of a blended sub-movement for each kind (all `config.overlap` unless
    /// [`Profile::Fitted`]).
    overlaps: [f64; 3],
    /// When a felt vibration began, and when it was last felt.
    felt_onset: Option<f64>,
    last_felt: Option<f64>,
    /// Re-aiming at the object seen, if the task says how.
    aim: Option<Aim>,
    /// How often it re-aimed.
    aims: usize,
}

/// The shortest sub-movement under Fitts timing, seconds (the law's intercept can be negative
/// when fitted; no human movement is shorter than about a tenth of a second).
const MIN_FITTS_MOVE_S: f64 = 0.1;

/// A felt force pauses for at most this long between samples (zero crossings of the sinusoid)
/// and still counts as one vibration, seconds.
const FEEL_GAP_S: f64 = 0.02;

impl ScriptedOperator {
    /// An operator doing `goals`, its hand starting at `start_hand` (HDAPI angles), its hand →
    /// arm mapping `mapping`. Fails, naming the configuration key, when a [`Profile::Fitted`]
    /// shape has no profile.
    pub fn new(
        config: &OperatorConfig,
        mapping: &Mapping,
        goals: Vec<Goal>,
        start_hand: [f64; 3],
    ) -> Result<Self, (&'static str, ProfileError)> {
        let profiles = if config.profile == Profile::Fitted {
            let build =
                |which: &'static str, s: Shape| BetaProfile::from_shape(s).map_err(|e| (which, e));
            vec![
                build("reach_shape", config.reach_shape)?,
                build("away_shape", config.away_shape)?,
                build("corrective_shape", config.corrective_shape)?,
            ]
        } else {
            Vec::new()
        };
        let overlaps = if profiles.is_empty() || config.overlap >= 1.0 {
            [config.overlap; 3]
        } else {
            let onset = |p: &BetaProfile| {
                super::fit::onset_for_junction(config.junction, &|tau| p.speed(tau))
            };
            [
                onset(&profiles[0]),
                onset(&profiles[1]),
                onset(&profiles[2]),
            ]
        };
        let mut rng = SplitMix::new(config.seed ^ 0x5DEE_CE66_D1CE_4E5B);
        let speed = config.speed_rad_s * (1.0 + config.speed_spread * rng.normal()).max(0.3);
        Ok(ScriptedOperator {
            config: *config,
            mapping: *mapping,
            goals,
            goal: 0,
            hand: start_hand,
            buttons: 0,
            base: start_hand,
            moves: Vec::new(),
            dwell_until: f64::NEG_INFINITY,
            attempts: 0,
            busy_until: 0.0,
            waiting_since: None,
            expect: None,
            waited: false,
            speed,
            rng,
            shown: None,
            still_since: None,
            done_at: None,
            submovements: 0,
            now: 0.0,
            felt_onset: None,
            last_felt: None,
            profiles,
            overlaps,
            stroke: None,
            aim: None,
            aims: 0,
        })
    }

    /// Re-aim the reach at the object where the display shows it ([`Aim`]): while the operator
    /// is still on its way to the point above the object, a frame showing the object
    /// [`AIM_MIN_M`] or more from where it aims moves the task's first goals there.
    pub fn with_aim(mut self, aim: Aim) -> Self {
        self.aim = Some(aim);
        self
    }

    /// How often the operator re-aimed at the object it saw.
    pub fn aims(&self) -> usize {
        self.aims
    }

    /// The hand angles whose mapping gives `arm` (the inverse of the scene's mapping).
    pub fn hand_for(&self, arm: &[f64; 3]) -> [f64; 3] {
        self.mapping.hand_for(arm)
    }

    /// Give the operator the frame now on the display.
    pub fn show(&mut self, shown: Shown) {
        if let Some(e) = self.expect {
            let off = (0..3).fold(0.0f64, |m, i| m.max((shown.arm_q[i] - e.end_arm[i]).abs()));
            if off <= 0.5 * e.amplitude + self.config.tolerance_rad {
                self.expect = None;
            }
        }
        // The arm looks still while its displayed speed stays below `rest_rad_s`; a brief slow
        // moment (the turn of an overshoot) does not count until it has lasted the dwell time.
        let still = self.shown.filter(|p| shown.t > p.t).is_some_and(|p| {
            let dt = shown.t - p.t;
            (0..3).all(|i| ((shown.arm_q[i] - p.arm_q[i]) / dt).abs() < self.config.rest_rad_s)
        });
        if !still {
            self.still_since = None;
        } else if self.still_since.is_none() {
            self.still_since = self.shown.map(|p| p.t);
        }
        self.shown = Some(shown);
        self.re_aim(&shown);
    }

    /// Move the goals at the object to where `shown` has it (see [`ScriptedOperator::with_aim`]).
    fn re_aim(&mut self, shown: &Shown) {
        let (Some(aim), Some(o)) = (&mut self.aim, shown.object_m) else {
            return;
        };
        let off = (o[0] - aim.planned_xy[0]).hypot(o[1] - aim.planned_xy[1]);
        if self.goal != 0 || shown.grasped || off < AIM_MIN_M || self.goals.len() < 4 {
            return;
        }
        if let Some([above, at, up]) = (aim.replan)([o[0], o[1]]) {
            aim.planned_xy = [o[0], o[1]];
            self.goals[0] = above;
            self.goals[1] = at;
            self.goals[3] = up;
            self.aims += 1;
        }
    }

    /// When the operator saw the task done, if it has.
    pub fn done_at(&self) -> Option<f64> {
        self.done_at
    }

    /// Sub-movements made so far.
    pub fn submovements(&self) -> usize {
        self.submovements
    }

    /// The goal being worked on (index), `goals.len()` when done.
    pub fn goal_index(&self) -> usize {
        self.goal
    }

    /// Whether the display has shown the arm still for the dwell time.
    fn arm_at_rest(&self) -> bool {
        self.still_since.is_some_and(|t0| {
            self.shown
                .is_some_and(|s| s.t - t0 >= self.config.rest_dwell_s)
        })
    }

    /// Where the hand comes to when every sub-movement under way is done.
    fn planned_end(&self) -> [f64; 3] {
        let mut p = self.base;
        for m in &self.moves {
            for i in 0..3 {
                p[i] += m.delta[i];
            }
        }
        p
    }

    /// Where the current goal's stroke ends: the index of the first goal from the current one
    /// that is not a via point (`goals.len()` if none is).
    fn stroke_end(&self) -> usize {
        let start = self.goal.min(self.goals.len());
        start
            + self.goals[start..]
                .iter()
                .take_while(|g| matches!(g, Goal::Via(_)))
                .count()
    }

    /// The kind of the current goal's primary sub-movement: a reach where it heads for a fine
    /// goal (the object; through the via points before it), otherwise a movement away.
    fn primary_kind(&self) -> Kind {
        match self.goals.get(self.stroke_end()) {
            Some(Goal::Reach(_, Accuracy::Fine)) => Kind::Reach,
            _ => Kind::Away,
        }
    }

    /// Fitts' law's duration for a sub-movement of `amplitude` aimed at a target `width` wide
    /// (hand radians), seconds.
    fn fitts_time(&self, amplitude: f64, width: f64) -> f64 {
        self.config.fitts_a_s
            + self.config.fitts_b_s_per_bit * (1.0 + amplitude / width.max(1e-6)).log2()
    }

    /// The factor by which the Fitts durations of the sub-movements of the stroke beginning at
    /// `from` with the current goal (through its via points to the next pose looked at) are
    /// scaled, so that the stroke as a whole, blended at the `kind`'s onset, lasts what Fitts'
    /// law gives for its amplitude and its end's width (the law was fitted to whole movements),
    /// scattered by the duration spread (one draw a stroke).
    fn stroke_factor(&mut self, from: [f64; 3], kind: Kind) -> f64 {
        let law = |amp: f64, w: f64| self.fitts_time(amp, w).max(MIN_FITTS_MOVE_S);
        let onset = self.overlaps[kind as usize].min(1.0);
        let (mut at, mut length, mut last) = (from, 0.0, 0.0);
        let mut width = 1.0;
        let end = self.stroke_end();
        for g in &self.goals[self.goal.min(end)..end] {
            if let Goal::Via(q) = g {
                let p = self.mapping.hand_for(q);
                width = self.width(self.config.coarse_tolerance_rad);
                last = law(dist(&at, &p), width);
                length += onset * last;
                at = p;
            }
        }
        if let Some(Goal::Reach(q, accuracy)) = self.goals.get(end) {
            let p = self.mapping.hand_for(q);
            width = self.width(self.config.tolerance(*accuracy));
            length += law(dist(&at, &p), width);
            at = p;
        } else {
            // The stroke ends at a via point: its movement runs to the end.
            length += (1.0 - onset) * last;
        }
        let whole = law(dist(&from, &at), width);
        let spread = (1.0 + self.config.duration_spread * self.rng.normal()).max(0.5);
        if length <= 0.0 {
            return spread;
        }
        whole / length * spread
    }

    fn width(&self, tolerance_rad: f64) -> f64 {
        target_width(&self.mapping, tolerance_rad)
    }

    /// Plan a sub-movement from where the hand is going towards `to`, starting at `t0` (the hand
    /// holds still until then), aimed at a target `width` wide (hand radians).
    fn start_move(&mut self, t0: f64, to: [f64; 3], kind: Kind, width: f64) {
        self.start_stroke(t0, &[], to, kind, width);
    }

    /// [`Self::start_move`] through `via` (hand angles) on a curved path ([`Path`]), timed by
    /// Fitts' law for the whole stroke's amplitude.
    fn start_stroke(&mut self, t0: f64, via: &[[f64; 3]], to: [f64; 3], kind: Kind, width: f64) {
        let corrective = kind == Kind::Corrective;
        let from = self.planned_end();
        let mut end = [0.0; 3];
        let mut largest: f64 = 0.0;
        for i in 0..3 {
            let d = to[i] - from[i];
            largest = largest.max(d.abs());
            // The primary sub-movement falls short on average; corrections aim at the error.
            let short = if corrective {
                0.0
            } else {
                self.config.undershoot * (1.0 + 0.5 * self.rng.normal())
            };
            end[i] =
                from[i] + d * (1.0 - short) + self.config.scatter * d.abs() * self.rng.normal();
        }
        let duration = match self.config.timing {
            Timing::ConstantSpeed => (largest / self.speed).max(self.config.min_move_s),
            Timing::Fitts => {
                let t = self.fitts_time(dist(&from, &end), width);
                let factor = if corrective || !self.config.stroke_timing || !via.is_empty() {
                    (1.0 + self.config.duration_spread * self.rng.normal()).max(0.5)
                } else {
                    // A stroke's first sub-movement sets the factor of all of them.
                    let f = match self.stroke {
                        Some(f) if !self.moves.is_empty() => f,
                        _ => self.stroke_factor(from, kind),
                    };
                    self.stroke = Some(f);
                    f
                };
                (t * factor).max(MIN_FITTS_MOVE_S)
            }
        };
        let path = (!via.is_empty()).then(|| {
            let mut p = Vec::with_capacity(via.len() + 2);
            p.push(from);
            p.extend_from_slice(via);
            p.push(end);
            std::sync::Arc::new(Path::through(&p))
        });
        self.moves.push(Move {
            delta: [end[0] - from[0], end[1] - from[1], end[2] - from[2]],
            t0,
            duration,
            kind,
            path,
        });
        // The arm moves by the mapped amplitude; the operator will look for that response.
        let m = &self.mapping;
        let amplitude = (0..3).fold(0.0f64, |a, i| {
            a.max(((end[i] - from[i]) * m.sign[i] * m.scale[i]).abs())
        });
        self.expect = Some(Expect {
            end_arm: self.mapping.targets(&end),
            amplitude,
        });
        self.submovements += 1;
        self.attempts += 1;
    }

    fn advance(&mut self, now: f64) {
        if !self.moves.is_empty() && !self.carry_on(now) {
            return;
        }
        if now < self.busy_until || self.done_at.is_some() {
            return;
        }
        let Some(goal) = self.goals.get(self.goal).copied() else {
            self.done_at = Some(now);
            return;
        };
        match goal {
            Goal::Via(target) => self.toward_via(now, target),
            Goal::Reach(target, accuracy) => self.toward_reach(now, target, accuracy),
            Goal::Grip(close) => self.grip(now, close),
        }
    }

    /// Carry on with the sub-movements under way: the hand is their sum. True when the goals are
    /// to be looked at this tick: none is under way any more, or a via point was just passed.
    fn carry_on(&mut self, now: f64) -> bool {
        let profile = |tau: f64, kind: Kind| match self.config.profile {
            Profile::MinimumJerk => crate::sim::script::min_jerk(tau),
            Profile::ConstantSpeed => constant_speed(tau, self.config.ramp),
            Profile::Fitted => self.profiles[kind as usize].position(tau),
        };
        let mut hand = self.base;
        for m in &self.moves {
            let u = profile((now - m.t0) / m.duration, m.kind);
            match &m.path {
                None => {
                    for i in 0..3 {
                        hand[i] += m.delta[i] * u;
                    }
                }
                Some(path) => {
                    let (p, p0) = (path.at(u), path.start());
                    for i in 0..3 {
                        hand[i] += p[i] - p0[i];
                    }
                }
            }
        }
        self.hand = hand;
        let (done, going): (Vec<Move>, Vec<Move>) = self
            .moves
            .iter()
            .cloned()
            .partition(|m| now >= m.t0 + m.duration);
        for m in &done {
            for i in 0..3 {
                self.base[i] += m.delta[i];
            }
        }
        self.moves = going;
        if self.moves.is_empty() {
            self.waiting_since = Some(now);
            return false;
        }
        // A via point is passed in one stroke: once its movement has run `overlap` of its
        // duration, the next goal's movement is added to it.
        let via_passed = matches!(self.goals.get(self.goal), Some(Goal::Via(_)))
            && self.attempts > 0
            && self.moves.last().is_some_and(|m| {
                let overlap = self.overlaps[m.kind as usize];
                overlap < 1.0 && now >= m.t0 + overlap * m.duration
            });
        if !via_passed {
            return false;
        }
        self.next_goal(now, 0.0);
        true
    }

    /// Towards a via point: the stroke through it (with curved strokes, through every via point
    /// to the next pose looked at), or on to the next goal once its movement is under way.
    fn toward_via(&mut self, now: f64, target: [f64; 3]) {
        if self.attempts == 0 && self.config.curved_strokes {
            // The whole stroke at once: through this and the following via points to the
            // next pose looked at, in one sub-movement along a curve.
            let g = self.stroke_end();
            if let Some(Goal::Reach(q, accuracy)) = self.goals.get(g).copied() {
                let via: Vec<[f64; 3]> = self.goals[self.goal..g]
                    .iter()
                    .filter_map(|v| match v {
                        Goal::Via(q) => Some(self.mapping.hand_for(q)),
                        _ => None,
                    })
                    .collect();
                let kind = self.primary_kind();
                self.goal = g;
                let width = self.width(self.config.tolerance(accuracy));
                let to = self.hand_for(&q);
                self.start_stroke(now, &via, to, kind, width);
                return;
            }
        }
        if self.attempts == 0 {
            let to = self.hand_for(&target);
            let w = self.width(self.config.coarse_tolerance_rad);
            let kind = self.primary_kind();
            self.start_move(now, to, kind, w);
            // Nothing to look for: the next movement follows on at once.
            self.expect = None;
        } else {
            self.next_goal(now, 0.0);
            self.advance(now);
        }
    }

    /// Towards a pose to reach: the primary sub-movement, then, on what the display shows, on to
    /// the next goal or a corrective sub-movement.
    fn toward_reach(&mut self, now: f64, target: [f64; 3], accuracy: Accuracy) {
        let tolerance = self.config.tolerance(accuracy);
        let width = self.width(tolerance);
        if self.attempts == 0 {
            // The primary sub-movement needs no look: the operator knows where to go.
            let to = self.hand_for(&target);
            let kind = self.primary_kind();
            self.start_move(now, to, kind, width);
            return;
        }
        if !self.moves.is_empty() {
            return;
        }
        let Some(shown) = self.shown else { return };
        let since = self.waiting_since.unwrap_or(now);
        let err: Vec<f64> = (0..3).map(|i| target[i] - shown.arm_q[i]).collect();
        let worst = err.iter().fold(0.0f64, |m, e| m.max(e.abs()));
        // Seeing the arm arrive — on a frame shown after the hand stopped — is enough to
        // go on: the operator does not wait for it to settle when it is where it should be.
        if shown.t >= since && worst <= tolerance {
            // Arriving on the first look goes on at once (people chain planned movements);
            // an arrival waited for is a change on the display to react to.
            let react = if self.waited {
                self.config.reaction_s
            } else {
                0.0
            };
            self.next_goal(now, react);
            return;
        }
        if shown.t >= since {
            self.waited = true;
        }
        // Otherwise move and wait: act only once the display has shown the arm respond to
        // the movement and come to rest (or, if the response never shows, after
        // `give_up_s`), then correct.
        let responded = self.expect.is_none() || now - since > self.config.give_up_s;
        if shown.t < since || !responded || !self.arm_at_rest() {
            return;
        }
        {
            if self.attempts > self.config.max_corrections {
                // Good enough: people accept a pose they cannot improve.
                self.next_goal(now, self.config.reaction_s);
                return;
            }
            let m = &self.mapping;
            let aim = self.hand_for(&target);
            let mut to = self.hand;
            for i in 0..3 {
                // Never wander more than `max_offset_rad` from where the target should be:
                // an arm that does not follow (blocked, lagging) must not wind the hand up.
                let off = self.config.max_offset_rad;
                to[i] =
                    (to[i] + err[i] / (m.sign[i] * m.scale[i])).clamp(aim[i] - off, aim[i] + off);
            }
            self.waiting_since = None;
            self.start_move(now + self.config.reaction_s, to, Kind::Corrective, width);
        }
    }

    /// Close or open the gripper and go on once its effect is felt or shown.
    fn grip(&mut self, now: f64, close: bool) {
        let want = if close { 1 } else { 0 };
        if self.buttons != want {
            self.buttons = want;
            self.waiting_since = Some(now);
            if close {
                self.dwell_until = now + self.config.grasp_dwell_s;
            }
            return;
        }
        let since = self.waiting_since.unwrap_or(now);
        // Closing on the object is felt before it is seen when the feedback runs faster
        // than the video: a vibration that began after the press and still goes on.
        if close && self.config.feels_vibration {
            if let (Some(onset), Some(last)) = (self.felt_onset, self.last_felt) {
                if onset >= since && now - last <= FEEL_GAP_S {
                    self.next_goal(onset, self.config.tactile_reaction_s);
                    return;
                }
            }
        }
        let Some(shown) = self.shown else { return };
        // Carry on once the display shows the gripper's effect, or, if it never does (the
        // object was knocked away), after `give_up_s`: the trial then fails honestly
        // instead of waiting for ever.
        if (shown.t >= since && shown.grasped == close) || now - since > self.config.give_up_s {
            // Seeing the gripper respond is a change to react to.
            self.next_goal(now, self.config.reaction_s);
        }
    }

    /// Go on to the next goal, `reaction_s` after `now` (the moment of the change that allowed
    /// it; zero when nothing had to be waited for).
    fn next_goal(&mut self, now: f64, reaction_s: f64) {
        self.goal += 1;
        self.attempts = 0;
        self.waiting_since = None;
        self.waited = false;
        self.busy_until = (now + reaction_s).max(self.dwell_until);
        self.dwell_until = f64::NEG_INFINITY;
        if self.goal >= self.goals.len() {
            self.done_at = Some(now);
        }
    }
}

impl HapticDevice for ScriptedOperator {
    fn name(&self) -> &str {
        "scripted"
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities {
            max_force_n: 3.3,
            max_continuous_force_n: 0.88,
            workspace_m: Capabilities::OMNI_WORKSPACE_M,
            force_output: true,
        }
    }

    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        self.now = now;
        self.advance(now);
        Ok(DeviceState {
            t: now,
            device_t: now,
            joints: self.hand,
            gimbal: [0.0; 3],
            stylus_m: omni::forward_kinematics(&self.hand),
            buttons: self.buttons,
        })
    }

    /// The force the device renders on the hand: the operator feels it (see
    /// [`OperatorConfig::feels_vibration`]).
    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        let m = force_n.iter().map(|f| f * f).sum::<f64>().sqrt();
        if m >= self.config.feel_threshold_n {
            let now = self.now;
            if self.last_felt.is_none_or(|l| now - l > FEEL_GAP_S) {
                self.felt_onset = Some(now);
            }
            self.last_felt = Some(now);
        }
        Ok(())
    }
}

/// The scripted operator in front of an ideal display: at `fps` it is shown its own hand's
/// mapping as the arm's pose, as though the arm followed at once and exactly. It lets the
/// operator run as a device on its own (`teletwin haptics --device scripted`), without a twin.
#[derive(Debug, Clone)]
pub struct Rehearsal {
    op: ScriptedOperator,
    period: f64,
    next: f64,
}

impl Rehearsal {
    /// `op` shown its own hand at `fps` frames per second.
    pub fn new(op: ScriptedOperator, fps: f64) -> Self {
        Rehearsal {
            op,
            period: 1.0 / fps.max(1.0),
            next: 0.0,
        }
    }

    /// The operator.
    pub fn operator(&self) -> &ScriptedOperator {
        &self.op
    }
}

impl HapticDevice for Rehearsal {
    fn name(&self) -> &str {
        "scripted"
    }

    fn capabilities(&self) -> Capabilities {
        self.op.capabilities()
    }

    fn read(&mut self, now: f64) -> Result<DeviceState, HapticError> {
        let s = self.op.read(now)?;
        if now + 1e-9 >= self.next {
            self.next += self.period;
            let arm_q = self.op.mapping.targets(&s.joints);
            self.op.show(Shown {
                t: now,
                arm_q,
                grasped: s.buttons & 1 == 1,
                object_m: None,
            });
        }
        Ok(s)
    }

    fn command_force(&mut self, force_n: [f64; 3]) -> Result<(), HapticError> {
        self.op.command_force(force_n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn identity_mapping() -> Mapping {
        Mapping {
            offset_rad: [0.0; 3],
            sign: [1.0; 3],
            scale: [1.0; 3],
            min_rad: [-3.0; 3],
            max_rad: [3.0; 3],
        }
    }

    /// Run the operator against a kinematic arm that follows the hand exactly, shown at 24 fps
    /// after `delay_s`; returns the operator when done (or after 20 s).
    fn run_kinematic(config: &OperatorConfig, goals: Vec<Goal>, delay_s: f64) -> ScriptedOperator {
        let mapping = identity_mapping();
        let mut op = ScriptedOperator::new(config, &mapping, goals, [0.0; 3]).unwrap();
        let mut frames: std::collections::VecDeque<(f64, [f64; 3])> = Default::default();
        let mut next_frame = 0.0;
        for k in 0..20_000 {
            let t = k as f64 * 1e-3;
            let hand = op.read(t).unwrap();
            if t + 1e-9 >= next_frame {
                next_frame += 1.0 / 24.0;
                frames.push_back((t + delay_s, mapping.targets(&hand.joints)));
            }
            while frames.front().is_some_and(|f| f.0 <= t + 1e-9) {
                let (at, arm_q) = frames.pop_front().unwrap();
                op.show(Shown {
                    t: at,
                    arm_q,
                    grasped: hand.buttons == 1,
                    object_m: None,
                });
            }
            if op.done_at().is_some() {
                break;
            }
        }
        op
    }

    /// The first model without its noise: the timing tests below are written for it.
    fn exact() -> OperatorConfig {
        OperatorConfig {
            undershoot: 0.0,
            scatter: 0.0,
            speed_spread: 0.0,
            ..OperatorConfig::legacy()
        }
    }

    /// The shaped model without its noise.
    fn shaped() -> OperatorConfig {
        OperatorConfig {
            profile: Profile::Fitted,
            stroke_timing: true,
            ..human()
        }
    }

    /// The calibrated model without its noise.
    fn human() -> OperatorConfig {
        OperatorConfig {
            undershoot: 0.0,
            scatter: 0.0,
            duration_spread: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn fitts_timing_follows_the_law() {
        // One 0.5 rad reach aimed at ±0.015 rad: ID = log2(1 + 0.5 / 0.03).
        let goals = vec![Goal::Reach([0.5, 0.0, 0.0], Accuracy::Fine)];
        let mut op = ScriptedOperator::new(&human(), &identity_mapping(), goals, [0.0; 3]).unwrap();
        let mut stopped = None;
        let mut prev = 0.0;
        for k in 1..5000 {
            let t = k as f64 * 1e-3;
            let q = op.read(t).unwrap().joints[0];
            if q > 0.0 && (q - prev).abs() < 1e-12 && stopped.is_none() {
                stopped = Some(t);
            }
            prev = q;
        }
        let want = FITTED.fitts_a_s + FITTED.fitts_b_s_per_bit * (1.0 + 0.5f64 / 0.03).log2();
        let got = stopped.unwrap();
        assert!((got - want).abs() < 0.01, "{got} vs {want}");
    }

    #[test]
    fn a_via_point_is_passed_in_one_stroke() {
        let goals = vec![
            Goal::Via([0.3, 0.0, 0.0]),
            Goal::Reach([0.3, 0.3, 0.0], Accuracy::Fine),
        ];
        let speeds = |config: &OperatorConfig| {
            let mut op =
                ScriptedOperator::new(config, &identity_mapping(), goals.clone(), [0.0; 3])
                    .unwrap();
            let mut last = op.read(0.0).unwrap().joints;
            let mut v = Vec::new();
            for k in 1..4000 {
                let q = op.read(k as f64 * 1e-3).unwrap().joints;
                v.push(((q[0] - last[0]).powi(2) + (q[1] - last[1]).powi(2)).sqrt() / 1e-3);
                last = q;
            }
            v
        };
        // From the first movement's rise above 5 % of the peak speed to the second's fall below
        // it, the hand never stops (the junction's depth depends on the two strokes' durations)...
        let inner = |v: &[f64]| {
            let peak = v.iter().cloned().fold(0.0, f64::max);
            let first = v.iter().position(|x| *x > 0.05 * peak).unwrap();
            let last = v.iter().rposition(|x| *x > 0.05 * peak).unwrap();
            v[first..last].iter().cloned().fold(f64::INFINITY, f64::min) / peak
        };
        let blended = inner(&speeds(&human()));
        assert!(blended > 0.03, "{blended}");
        // ...where, without the overlap, it stops at the via point.
        let stopped = inner(&speeds(&OperatorConfig {
            overlap: 1.0,
            ..human()
        }));
        assert!(stopped < 1e-3, "{stopped}");
    }

    /// The hand's joint-space speed, 1 ms apart, over `secs`.
    fn speeds_of(config: &OperatorConfig, goals: Vec<Goal>, secs: f64) -> Vec<f64> {
        let mut op = ScriptedOperator::new(config, &identity_mapping(), goals, [0.0; 3]).unwrap();
        let mut last = op.read(0.0).unwrap().joints;
        (1..(secs * 1e3) as usize)
            .map(|k| {
                let q = op.read(k as f64 * 1e-3).unwrap().joints;
                let v = (0..3).map(|i| (q[i] - last[i]).powi(2)).sum::<f64>().sqrt() / 1e-3;
                last = q;
                v
            })
            .collect()
    }

    #[test]
    fn a_stroke_through_a_via_point_lasts_what_the_law_gives_for_the_whole() {
        let goals = vec![
            Goal::Via([0.3, 0.0, 0.0]),
            Goal::Reach([0.3, 0.3, 0.0], Accuracy::Coarse),
        ];
        let end = |v: &[f64]| v.iter().rposition(|x| *x > 1e-9).unwrap() as f64 * 1e-3;
        let got = end(&speeds_of(&shaped(), goals.clone(), 4.0));
        let amp = (0.3f64 * 0.3 + 0.3 * 0.3).sqrt();
        let law =
            |a: f64, w: f64| FITTED.fitts_a_s + FITTED.fitts_b_s_per_bit * (1.0 + a / w).log2();
        let want = law(amp, 0.1);
        assert!((got - want).abs() < 0.01, "{got} vs {want}");
        // The default times each sub-movement on its own: the stroke takes longer.
        let first = end(&speeds_of(&human(), goals, 4.0));
        let sum = FITTED.overlap * law(0.3, 0.1) + law(0.3, 0.1);
        assert!((first - sum).abs() < 0.01, "{first} vs {sum}");
        assert!(first > want + 0.3, "{first} {want}");
    }

    #[test]
    fn a_reach_has_the_persons_velocity_profile() {
        let goals = vec![Goal::Reach([0.5, 0.0, 0.0], Accuracy::Fine)];
        let shape = |config: &OperatorConfig| {
            let v = speeds_of(config, goals.clone(), 3.0);
            let (a, b) = (
                v.iter().position(|x| *x > 1e-9).unwrap(),
                v.iter().rposition(|x| *x > 1e-9).unwrap(),
            );
            let (ip, peak) =
                v.iter()
                    .enumerate()
                    .fold((0, 0.0f64), |m, (k, x)| if *x > m.1 { (k, *x) } else { m });
            let mean = v[a..=b].iter().sum::<f64>() / (b - a + 1) as f64;
            ((ip - a) as f64 / (b - a) as f64, peak / mean)
        };
        let (ttp, pom) = shape(&shaped());
        assert!(
            (ttp - FITTED.reach_shape.time_to_peak).abs() < 0.01,
            "{ttp}"
        );
        assert!(
            (pom - FITTED.reach_shape.peak_over_mean).abs() < 0.03,
            "{pom}"
        );
        // Minimum jerk peaks halfway, 1.875 times the mean.
        let (ttp, pom) = shape(&human());
        assert!(
            (ttp - 0.5).abs() < 0.01 && (pom - 1.875).abs() < 0.02,
            "{ttp} {pom}"
        );
    }

    #[test]
    fn a_path_passes_its_via_points_smoothly_and_is_walked_by_arc_length() {
        let pts = [[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.3, 0.0]];
        let path = Path::through(&pts);
        assert_eq!(path.start(), pts[0]);
        assert_eq!(path.end(), pts[2]);
        // Through the via point (a sample lies on it).
        let near = (0..=1000)
            .map(|k| {
                let p = path.at(k as f64 / 1000.0);
                ((p[0] - 0.3).powi(2) + p[1].powi(2)).sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        assert!(near < 2e-3, "{near}");
        // Longer than the chord; an interpolating curve bulges a little outside the corner.
        let bulge = (0..=1000)
            .map(|k| path.at(k as f64 / 1000.0)[0])
            .fold(0.0f64, f64::max);
        assert!(
            path.length() > 0.3 * 2f64.sqrt() && path.length() < 0.65,
            "{}",
            path.length()
        );
        assert!(bulge < 0.33, "{bulge}");
        // Equal steps of u are equal steps along it, and its direction turns gradually.
        let step = |u: f64| {
            let (a, b) = (path.at(u), path.at(u + 0.01));
            [b[0] - a[0], b[1] - a[1]]
        };
        let mut last = step(0.0);
        for k in 1..99 {
            let d = step(k as f64 / 100.0);
            let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
            assert!((len - 0.01 * path.length()).abs() < 1e-4, "{k}: {len}");
            let turn = (last[0] * d[1] - last[1] * d[0]).atan2(last[0] * d[0] + last[1] * d[1]);
            assert!(turn.abs() < 0.2, "{k}: turn {turn}");
            last = d;
        }
        // A repeated point is dropped; a single point is a path of no length.
        assert_eq!(Path::through(&[pts[0], pts[0], pts[1]]).end(), pts[1]);
        assert_eq!(Path::through(&[pts[1]]).length(), 0.0);
    }

    #[test]
    fn a_curved_stroke_is_one_sub_movement_timed_by_the_law() {
        let goals = vec![
            Goal::Via([0.3, 0.0, 0.0]),
            Goal::Reach([0.3, 0.3, 0.0], Accuracy::Coarse),
        ];
        let curved = OperatorConfig {
            curved_strokes: true,
            ..shaped()
        };
        let v = speeds_of(&curved, goals.clone(), 4.0);
        let end = v.iter().rposition(|x| *x > 1e-9).unwrap() as f64 * 1e-3;
        let law =
            FITTED.fitts_a_s + FITTED.fitts_b_s_per_bit * (1.0 + (0.18f64).sqrt() / 0.1).log2();
        assert!((end - law).abs() < 0.01, "{end} vs {law}");
        // One speed peak: the speed rises to its peak and falls from it (1 ms steps of a
        // sampled path jitter by less than 2 %).
        let (ip, peak) = v
            .iter()
            .enumerate()
            .fold((0, 0.0f64), |m, (k, x)| if *x > m.1 { (k, *x) } else { m });
        let last = (end * 1e3) as usize;
        for k in 1..last {
            let (a, b) = (v[k - 1], v[k]);
            if k < ip {
                assert!(b >= a - 0.02 * peak, "rising at {k}: {a} {b}");
            } else {
                assert!(b <= a + 0.02 * peak, "falling at {k}: {a} {b}");
            }
        }
        // The blended model makes two peaks of it.
        let blended = speeds_of(&shaped(), goals, 4.0);
        let dips = blended
            .windows(3)
            .filter(|w| w[1] < w[0] && w[1] < w[2] && w[1] > 1e-6)
            .count();
        assert!(dips >= 1, "{dips}");
    }

    #[test]
    fn fitted_parameters_in_toml_go_over_a_model() {
        let base = OperatorConfig::default();
        let c = base
            .with_params("fitts_b_s_per_bit = 0.3\n[reach_shape]\ntime_to_peak = 0.3\npeak_over_mean = 2.0\n")
            .unwrap();
        assert_eq!(c.fitts_b_s_per_bit, 0.3);
        assert_eq!(c.reach_shape.time_to_peak, 0.3);
        assert_eq!(
            OperatorConfig {
                fitts_b_s_per_bit: base.fitts_b_s_per_bit,
                reach_shape: base.reach_shape,
                ..c
            },
            base
        );
        // What the fit writes is accepted whole.
        let fit = toml::to_string(&FITTED).unwrap();
        assert_eq!(base.with_params(&fit).unwrap().overlap, FITTED.overlap);
        let err = |text: &str| base.with_params(text).unwrap_err().to_string();
        assert!(err("fitts_b = 1").contains("unknown operator parameter `fitts_b`"));
        assert!(
            err("overlap = \"x\"").contains("overlap"),
            "{}",
            err("overlap = \"x\"")
        );
        assert!(err("profile = \"wobbly\"").contains("profile"));
        assert!(err("overlap = ").contains("not TOML"));
    }

    #[test]
    fn an_impossible_shape_is_refused_by_name() {
        let config = OperatorConfig {
            away_shape: Shape {
                time_to_peak: 0.5,
                peak_over_mean: 0.9,
            },
            ..shaped()
        };
        let err =
            ScriptedOperator::new(&config, &identity_mapping(), vec![], [0.0; 3]).unwrap_err();
        assert_eq!(err, ("away_shape", ProfileError::PeakOverMean(0.9)));
    }

    #[test]
    fn the_reach_is_re_aimed_at_the_object_seen_before_it_sets_off_for_it() {
        let goals = vec![
            Goal::Via([0.1, 0.0, 0.0]),
            Goal::Reach([0.1, 0.1, 0.0], Accuracy::Fine),
            Goal::Grip(true),
            Goal::Via([0.1, 0.2, 0.0]),
            Goal::Reach([0.0, 0.0, 0.0], Accuracy::Coarse),
        ];
        // Goals for the object at (x, y): the hand's first angle follows x.
        let replan = |xy: [f64; 2]| {
            Some([
                Goal::Via([xy[0], 0.0, 0.0]),
                Goal::Reach([xy[0], 0.1, 0.0], Accuracy::Fine),
                Goal::Via([xy[0], 0.2, 0.0]),
            ])
        };
        let aim = Aim {
            planned_xy: [0.1, 0.0],
            replan: std::sync::Arc::new(replan),
        };
        let mut op = ScriptedOperator::new(&human(), &identity_mapping(), goals, [0.0; 3])
            .unwrap()
            .with_aim(aim);
        let show = |op: &mut ScriptedOperator, t: f64, at: [f64; 3]| {
            op.show(Shown {
                t,
                arm_q: [0.0; 3],
                grasped: false,
                object_m: Some(at),
            })
        };
        // Where it was planned, or a millimetre off: nothing changes.
        show(&mut op, 0.0, [0.1, 0.0, 0.02]);
        show(&mut op, 0.01, [0.101, 0.0, 0.02]);
        assert_eq!(op.aims(), 0);
        // Seen 2 cm off: the goals at the object move there, the others stay.
        show(&mut op, 0.02, [0.12, 0.0, 0.02]);
        assert_eq!(op.aims(), 1);
        assert_eq!(op.goals[0], Goal::Via([0.12, 0.0, 0.0]));
        assert_eq!(op.goals[1], Goal::Reach([0.12, 0.1, 0.0], Accuracy::Fine));
        assert_eq!(op.goals[3], Goal::Via([0.12, 0.2, 0.0]));
        assert_eq!(op.goals[4], Goal::Reach([0.0, 0.0, 0.0], Accuracy::Coarse));
        // Once on its way past the first goal, what it sees no longer moves the goals.
        op.goal = 1;
        show(&mut op, 0.03, [0.15, 0.0, 0.02]);
        assert_eq!(op.aims(), 1);
    }

    #[test]
    fn the_grasp_is_held_for_the_dwell_before_lifting() {
        let goals = vec![
            Goal::Grip(true),
            Goal::Reach([0.0, 0.3, 0.0], Accuracy::Fine),
        ];
        let mut op = ScriptedOperator::new(&human(), &identity_mapping(), goals, [0.0; 3]).unwrap();
        let mut lift = None;
        for k in 0..3000 {
            let t = k as f64 * 1e-3;
            let s = op.read(t).unwrap();
            // The display shows the grasp at once.
            op.show(Shown {
                t,
                arm_q: [0.0; 3],
                grasped: s.buttons == 1,
                object_m: None,
            });
            if s.joints[1] > 1e-9 && lift.is_none() {
                lift = Some(t);
            }
        }
        let lift = lift.unwrap();
        assert!((lift - FITTED.grasp_dwell_s).abs() < 0.01, "{lift}");
    }

    #[test]
    fn a_rehearsal_finishes_the_goals_on_its_own() {
        let op = ScriptedOperator::new(
            &exact(),
            &identity_mapping(),
            vec![
                Goal::Reach([0.4, 0.2, 0.0], Accuracy::Fine),
                Goal::Grip(true),
                Goal::Reach([0.0; 3], Accuracy::Coarse),
            ],
            [0.0; 3],
        )
        .unwrap();
        let mut r = Rehearsal::new(op, 24.0);
        let mut last = DeviceState::default();
        for k in 0..3000 {
            last = r.read(k as f64 * 1e-3).unwrap();
        }
        let done = r.operator().done_at().unwrap();
        assert!(done < 2.0, "{done}");
        assert_eq!(last.buttons, 1);
        assert!(last.joints.iter().all(|q| q.abs() < 0.05), "{last:?}");
    }

    /// When the hand starts lifting after pressing the grasp button at 0.1 s, with the display
    /// showing the grasp at 0.2 s and the fingers' touch felt from 0.14 s on (if `feel`).
    fn lift_time(feels_vibration: bool) -> f64 {
        let config = OperatorConfig {
            feels_vibration,
            ..exact()
        };
        let goals = vec![
            Goal::Grip(true),
            Goal::Reach([0.0, 0.3, 0.0], Accuracy::Fine),
        ];
        let mut op = ScriptedOperator::new(&config, &identity_mapping(), goals, [0.0; 3]).unwrap();
        let mut pressed = None;
        for k in 0..1000 {
            let t = k as f64 * 1e-3 + 0.1;
            let s = op.read(t).unwrap();
            if s.buttons == 1 && pressed.is_none() {
                pressed = Some(t);
            }
            if s.joints[1] > 1e-6 {
                return t;
            }
            let on = pressed.is_some_and(|p| t >= p + 0.04);
            let f = if on { 0.3 * (t * 1570.0).sin() } else { 0.0 };
            op.command_force([0.0, f, 0.0]).unwrap();
            op.show(Shown {
                t,
                arm_q: [0.0; 3],
                grasped: pressed.is_some_and(|p| t >= p + 0.1),
                object_m: None,
            });
        }
        f64::INFINITY
    }

    #[test]
    fn feeling_the_touch_lifts_sooner_than_seeing_the_grasp() {
        let (felt, seen) = (lift_time(true), lift_time(false));
        // Felt at 0.14 s plus the tactile reaction; seen at 0.2 s plus the visual one.
        assert!((felt - 0.29).abs() < 0.01, "{felt}");
        assert!((seen - 0.42).abs() < 0.01, "{seen}");
    }

    #[test]
    fn via_points_are_passed_without_looking() {
        let goals = vec![
            Goal::Via([0.3, 0.0, 0.0]),
            Goal::Reach([0.3, 0.3, 0.0], Accuracy::Fine),
        ];
        let op = run_kinematic(&exact(), goals, 0.0);
        assert_eq!(op.submovements(), 2);
        // Two 0.1 s movements at 3 rad/s, raised to the 0.15 s minimum, plus at most a frame or
        // so to see the arrival: no reaction time spent at the via point.
        let done = op.done_at().unwrap();
        assert!((0.3..0.4).contains(&done), "{done}");
    }

    #[test]
    fn under_delay_the_operator_waits_to_see_a_chained_movement_arrive() {
        // A movement chained on to a via point starts before any frame has been shown: the
        // operator must wait for the display to show the arm arrive, not correct towards what
        // an old frame shows (it once did, winding the hand into the table).
        let goals = vec![
            Goal::Via([0.6, 0.0, 0.0]),
            Goal::Reach([0.6, 0.3, 0.0], Accuracy::Fine),
        ];
        let op = run_kinematic(&exact(), goals, 0.4);
        assert_eq!(op.submovements(), 2, "no correction was needed");
        let done = op.done_at().unwrap();
        // 0.2 + 0.15 s of movement and 0.4 s until it shows (less the tolerance).
        assert!((0.7..1.1).contains(&done), "{done}");
    }

    #[test]
    fn a_miss_is_corrected_after_seeing_it() {
        let config = OperatorConfig {
            undershoot: 0.3,
            ..exact()
        };
        let goals = vec![Goal::Reach([0.5, 0.0, 0.0], Accuracy::Fine)];
        let op = run_kinematic(&config, goals, 0.2);
        assert!(op.submovements() >= 2);
        assert!(op.done_at().is_some());
        let q = op.hand;
        assert!((q[0] - 0.5).abs() <= config.tolerance_rad, "{q:?}");
    }

    #[test]
    fn constant_speed_profile_is_a_trapezoid() {
        assert_eq!(constant_speed(0.0, 0.15), 0.0);
        assert!((constant_speed(1.0, 0.15) - 1.0).abs() < 1e-12);
        assert!((constant_speed(0.5, 0.15) - 0.5).abs() < 1e-12);
        // Constant speed in the middle: equal steps.
        let (a, b, c) = (
            constant_speed(0.3, 0.15),
            constant_speed(0.4, 0.15),
            constant_speed(0.5, 0.15),
        );
        assert!(((b - a) - (c - b)).abs() < 1e-12);
        let mut prev = 0.0;
        for k in 1..=100 {
            let x = constant_speed(k as f64 / 100.0, 0.15);
            assert!(x >= prev);
            prev = x;
        }
    }
}
