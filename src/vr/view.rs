//! The head-tracked view in the loop: the head's orientation as a turn of the view, its
//! prediction over the round trip, the remote's camera mount that follows it, and the late
//! reprojection that the page applies to each frame just before it shows it.
//!
//! **Frames.** A view (and a camera) has x to the right, y up and z backward: it looks along −z
//! (OpenGL's camera frame). A head's orientation is a rotation from its view frame to the Earth
//! frame (x east, y north, z up); the page's DeviceOrientation reading is the phone's
//! ([`crate::haptics::browser::head_rotation`]), and the phone's view frame is its own turned by
//! the screen's orientation angle ([`device_view`]). What the loop carries is the head's **turn**:
//! its rotation from a level reference at the heading it started with ([`level_reference`],
//! [`Turn`]), in that reference's frame, so that the identity is "looking ahead, level" and a turn
//! about y pans, about x tilts, about z rolls. The remote's camera is turned by the same rotation
//! from its rest (the scene's `eye_m` → `look_at_m`, up +z).
//!
//! **Prediction** ([`HeadPredictor`]): any of teletwin's predictors, on the rotation vector of the
//! turn from an anchor orientation (the logarithm map): a parameterisation without gimbal lock
//! and, near the anchor, close to the angles themselves. The anchor moves to the newest
//! orientation when the head has turned more than [`REANCHOR_RAD`] from it, and the predictor is
//! fed its recent history again in the new anchor's terms, so it never sees the jump.
//!
//! **The mount** ([`Mount`]): pan about the camera's y, tilt about its x, roll about its z
//! (intrinsic Y-X'-Z'', [`pan_tilt_roll`]), each within its limits (a 2-DOF mount has no roll),
//! turning toward the newest commanded turn at most [`MountConfig::speed_deg_s`] (the angles'
//! step, as a servo pair would), so it cannot follow instantly either.
//!
//! **Reprojection** ([`source_point`]): the frame is rendered [`MountConfig::margin_deg`] wider
//! than the view on every side; each pixel of each eye is traced back through the lens correction
//! and the eye shift ([`super::lens`]) to a direction of the view, turned from the head's newest
//! turn to the frame's stamp, and projected into the rendered frame. Where it falls outside, the
//! eye sees nothing: the **uncovered share** ([`uncovered_share`]). With no turn and no margin the
//! map is [`super::lens::Maps`]'s, exactly (tested); the page's shader computes the same map.

use std::collections::VecDeque;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::lens::LensConfig;
use crate::filters::{FilterError, Predictor, Sample};
use crate::text::Invalid;

/// A turn of the view from its rest: a rotation in the view's frame (x right, y up, z back).
pub type Turn = UnitQuaternion<f64>;

/// The phone's view frame from its orientation and the screen's orientation angle (the page
/// input's own rule).
pub use crate::haptics::browser::view_rotation as device_view;

/// The level reference at `view`'s heading (Earth ← reference): looking where `view` looks,
/// projected on the horizontal (where `view` looks straight up or down, where its top points),
/// with its up the Earth's.
pub fn level_reference(view: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    let up = Vector3::z();
    let ahead = view * -Vector3::z();
    let top = view * Vector3::y();
    let flat = |v: Vector3<f64>| Vector3::new(v.x, v.y, 0.0);
    let forward = match flat(ahead).try_normalize(1e-6) {
        Some(f) => f,
        None => flat(top * -ahead.z.signum())
            .try_normalize(1e-9)
            .unwrap_or(Vector3::y()),
    };
    let right = forward.cross(&up);
    let m = Matrix3::from_columns(&[right, up, -forward]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// `view`'s turn from `reference` (both Earth ← view frame), in the reference's frame.
pub fn turn_from(reference: &UnitQuaternion<f64>, view: &UnitQuaternion<f64>) -> Turn {
    reference.inverse() * view
}

/// A turn as the wire carries it (`[w, x, y, z]`).
pub fn to_wire(q: &Turn) -> [f64; 4] {
    [q.w, q.i, q.j, q.k]
}

/// A turn from the wire's `[w, x, y, z]` (a unit quaternion, as the wire format checks).
pub fn from_wire(q: [f64; 4]) -> Turn {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// A turn's pan (about y), tilt (about the panned x) and roll (about the tilted z), radians:
/// `q = Ry(pan)·Rx(tilt)·Rz(roll)`; tilt within ±90°.
pub fn pan_tilt_roll(q: &Turn) -> [f64; 3] {
    let f = q * -Vector3::z();
    let tilt = f.y.clamp(-1.0, 1.0).asin();
    let pan = (-f.x).atan2(-f.z);
    let rest = (pan_tilt(pan, tilt).inverse() * q).to_rotation_matrix();
    let m = rest.matrix();
    [pan, tilt, m[(1, 0)].atan2(m[(0, 0)])]
}

fn pan_tilt(pan: f64, tilt: f64) -> Turn {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pan)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), tilt)
}

/// The turn of `pan`, `tilt` and `roll` ([`pan_tilt_roll`]'s inverse).
pub fn turn_of([pan, tilt, roll]: [f64; 3]) -> Turn {
    pan_tilt(pan, tilt) * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll)
}

/// Where a live session's head comes from: the page's phone or a recorded trace.
pub trait HeadSource: Send {
    /// The head's turn from its reference, if a new reading came since the last call (loop
    /// time `t`, seconds).
    fn read(&mut self, t: f64) -> Option<Turn>;
    /// The reference the turns are from (Earth ← reference), once known: the page turns its own
    /// readings from the same one.
    fn reference(&self) -> Option<UnitQuaternion<f64>>;
}

/// The head as the page's phone says it ([`crate::haptics::browser::BrowserInput::head_view`]),
/// from a level reference at the heading of its first reading.
pub struct PageHead {
    input: crate::haptics::browser::BrowserInput,
    reference: Option<UnitQuaternion<f64>>,
    last: Option<std::time::Instant>,
}

impl PageHead {
    /// The head of the page that sends its orientation to `input`.
    pub fn new(input: crate::haptics::browser::BrowserInput) -> Self {
        PageHead {
            input,
            reference: None,
            last: None,
        }
    }
}

impl HeadSource for PageHead {
    fn read(&mut self, _t: f64) -> Option<Turn> {
        let (view, at) = self.input.head_view()?;
        if self.last == Some(at) {
            return None;
        }
        self.last = Some(at);
        let r = *self.reference.get_or_insert_with(|| level_reference(&view));
        Some(turn_from(&r, &view))
    }

    fn reference(&self) -> Option<UnitQuaternion<f64>> {
        self.reference
    }
}

/// A recorded head trace replayed on the loop's clock from its first read: each sample's
/// heading, pitch and roll (the trace's Y-X-Z decomposition in Unity's left-handed y-up frame,
/// [`crate::trace::mvp360`]) as a turn, its heading from the first sample's; held at the last
/// sample once the trace is over.
pub struct ReplayHead {
    samples: Vec<(f64, [f64; 3])>,
    next: usize,
    start: Option<f64>,
}

impl ReplayHead {
    /// Replay `trace` (its segments one after another, by their time stamps).
    pub fn new(trace: &crate::trace::Trace) -> Result<Self, Invalid> {
        let samples: Vec<(f64, [f64; 3])> = trace
            .segments
            .iter()
            .flat_map(|s| s.samples.iter().map(|x| (x.t, x.q)))
            .collect();
        let Some(&(t0, q0)) = samples.first() else {
            return Err(Invalid::new("the head trace", "has no samples"));
        };
        Ok(ReplayHead {
            samples: samples
                .iter()
                .map(|(t, q)| (t - t0, [q[0] - q0[0], q[1], q[2]]))
                .collect(),
            next: 0,
            start: None,
        })
    }

    /// A sample's turn: Unity's left-handed frame to the view's right-handed one flips z, which
    /// turns heading and pitch the other way.
    fn turn(q: &[f64; 3]) -> Turn {
        turn_of([-q[0], -q[1], q[2]])
    }
}

impl HeadSource for ReplayHead {
    fn read(&mut self, t: f64) -> Option<Turn> {
        let since = t - *self.start.get_or_insert(t);
        let mut newest = None;
        while self.next < self.samples.len() && self.samples[self.next].0 <= since {
            newest = Some(self.next);
            self.next += 1;
        }
        newest.map(|k| Self::turn(&self.samples[k].1))
    }

    fn reference(&self) -> Option<UnitQuaternion<f64>> {
        None
    }
}

/// How far from its anchor the head may turn before the [`HeadPredictor`] takes a new one.
pub const REANCHOR_RAD: f64 = std::f64::consts::FRAC_PI_4;
/// How many of the newest observations the [`HeadPredictor`] keeps, to feed again after a new
/// anchor (two seconds at 60 Hz).
pub const HEAD_HISTORY: usize = 120;

/// Any predictor, on the head's rotation vector from an anchor (see the module docs).
pub struct HeadPredictor<P: Predictor = Box<dyn Predictor>> {
    inner: P,
    anchor: Option<Turn>,
    history: VecDeque<(f64, Turn)>,
    anchors: u64,
}

impl<P: Predictor> HeadPredictor<P> {
    /// Predict with `inner` (restarted when a new anchor is taken).
    pub fn new(inner: P) -> Self {
        HeadPredictor {
            inner,
            anchor: None,
            history: VecDeque::with_capacity(HEAD_HISTORY),
            anchors: 0,
        }
    }

    /// The predictor's name.
    pub fn name(&self) -> &str {
        self.inner.name()
    }

    /// The predictor it wraps.
    pub fn inner_mut(&mut self) -> &mut P {
        &mut self.inner
    }

    /// How many anchors it has taken (the first included).
    pub fn anchors(&self) -> u64 {
        self.anchors
    }

    fn coordinates(anchor: &Turn, q: &Turn) -> [f64; 3] {
        let v = (anchor.inverse() * q).scaled_axis();
        [v.x, v.y, v.z]
    }

    /// Observe the head's turn `q` at `t` (seconds, increasing).
    pub fn observe(&mut self, t: f64, q: &Turn) -> Result<(), FilterError> {
        let far = self.anchor.is_none_or(|a| a.angle_to(q) > REANCHOR_RAD);
        if far {
            self.anchor = Some(*q);
            self.anchors += 1;
            self.inner.restart();
            for (ti, qi) in &self.history {
                self.inner
                    .observe(&Sample::new(*ti, Self::coordinates(q, qi)))?;
            }
        }
        if self.history.len() == HEAD_HISTORY {
            self.history.pop_front();
        }
        self.history.push_back((t, *q));
        let anchor = self.anchor.unwrap_or(*q);
        self.inner
            .observe(&Sample::new(t, Self::coordinates(&anchor, q)))
    }

    /// The turn predicted `horizon` seconds after the newest observation (the identity before
    /// any).
    pub fn predict(&self, horizon: f64) -> Turn {
        let Some(anchor) = self.anchor else {
            return Turn::identity();
        };
        let v = self.inner.predict(horizon);
        let v = Vector3::new(v[0], v[1], v[2]);
        if !v.iter().all(|x| x.is_finite()) {
            return self.history.back().map(|(_, q)| *q).unwrap_or(anchor);
        }
        anchor * UnitQuaternion::from_scaled_axis(v)
    }

    /// Forget everything.
    pub fn reset(&mut self) {
        self.inner.reset();
        self.anchor = None;
        self.history.clear();
    }

    /// The motion was interrupted: start again from the next observation (what the predictor
    /// has learned, if anything, is kept; [`Predictor::restart`]).
    pub fn restart(&mut self) {
        self.inner.restart();
        self.anchor = None;
        self.history.clear();
    }
}

/// A head-tracked camera's mount: the scene's `[camera.mount]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MountConfig {
    /// Pan limits (about the camera's up), degrees (default ±90).
    pub pan_deg: [f64; 2],
    /// Tilt limits, degrees (default ±45).
    pub tilt_deg: [f64; 2],
    /// Roll limits, degrees (default none: a pan-tilt mount).
    pub roll_deg: [f64; 2],
    /// The largest angular speed of each axis, degrees per second (default 360, a hobby
    /// servo's).
    pub speed_deg_s: f64,
    /// How much wider than the view the frames are rendered on every side, degrees (default
    /// 10): what late reprojection can turn into view.
    pub margin_deg: f64,
}

impl Default for MountConfig {
    fn default() -> Self {
        MountConfig {
            pan_deg: [-90.0, 90.0],
            tilt_deg: [-45.0, 45.0],
            roll_deg: [0.0, 0.0],
            speed_deg_s: 360.0,
            margin_deg: 10.0,
        }
    }
}

impl MountConfig {
    /// Check every value, naming the key at fault.
    pub fn validate(&self) -> Result<(), Invalid> {
        for (key, [lo, hi], most) in [
            ("camera.mount.pan_deg", self.pan_deg, 170.0),
            ("camera.mount.tilt_deg", self.tilt_deg, 89.0),
            ("camera.mount.roll_deg", self.roll_deg, 90.0),
        ] {
            if !(lo.is_finite()
                && hi.is_finite()
                && lo <= 0.0
                && hi >= 0.0
                && lo >= -most
                && hi <= most)
            {
                return Err(Invalid::new(
                    key,
                    format!("must be [low ≤ 0, high ≥ 0] within ±{most}° (got [{lo}, {hi}])"),
                ));
            }
        }
        if !(self.speed_deg_s.is_finite() && self.speed_deg_s > 0.0) {
            return Err(Invalid::new(
                "camera.mount.speed_deg_s",
                format!("must be positive (got {})", self.speed_deg_s),
            ));
        }
        if !(self.margin_deg.is_finite() && (0.0..=45.0).contains(&self.margin_deg)) {
            return Err(Invalid::new(
                "camera.mount.margin_deg",
                format!("must be within 0..=45 (got {})", self.margin_deg),
            ));
        }
        Ok(())
    }
}

/// The mount's state: its angles, turning toward the newest command (see the module docs).
#[derive(Debug, Clone)]
pub struct Mount {
    config: MountConfig,
    angles: [f64; 3],
    target: [f64; 3],
}

impl Mount {
    /// A mount at rest.
    pub fn new(config: &MountConfig) -> Result<Self, Invalid> {
        config.validate()?;
        Ok(Mount {
            config: *config,
            angles: [0.0; 3],
            target: [0.0; 3],
        })
    }

    /// Its settings.
    pub fn config(&self) -> &MountConfig {
        &self.config
    }

    /// Turn toward `turn` from now on (clamped to the limits).
    pub fn command(&mut self, turn: &Turn) {
        let a = pan_tilt_roll(turn);
        let c = &self.config;
        let lim = [c.pan_deg, c.tilt_deg, c.roll_deg];
        for k in 0..3 {
            self.target[k] = a[k].clamp(lim[k][0].to_radians(), lim[k][1].to_radians());
        }
    }

    /// Move for `dt` seconds toward the target.
    pub fn step(&mut self, dt: f64) {
        let most = self.config.speed_deg_s.to_radians() * dt.max(0.0);
        for k in 0..3 {
            let d = self.target[k] - self.angles[k];
            self.angles[k] += d.clamp(-most, most);
        }
    }

    /// Its pan, tilt and roll now, radians.
    pub fn angles(&self) -> [f64; 3] {
        self.angles
    }

    /// Its turn now.
    pub fn turn(&self) -> Turn {
        turn_of(self.angles)
    }
}

/// The fields of a head-tracked view: of the view the eye sees, and of the frame rendered for
/// it (wider by the margin), as the tangents of their half-angles, horizontal and vertical.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Fields {
    /// tan(half the view's field), x and y.
    pub view_tan: [f64; 2],
    /// tan(half the rendered field), x and y.
    pub rendered_tan: [f64; 2],
}

impl Fields {
    /// For a view of vertical field `view_fov_y_deg` on a `width` × `height` frame rendered
    /// `margin_deg` wider on every side (vertically; horizontally the same aspect).
    pub fn new(view_fov_y_deg: f64, margin_deg: f64, width: u32, height: u32) -> Self {
        let aspect = width as f64 / height.max(1) as f64;
        let vy = (0.5 * view_fov_y_deg).to_radians().tan();
        let ry = (0.5 * view_fov_y_deg + margin_deg).to_radians().tan();
        Fields {
            view_tan: [aspect * vy, vy],
            rendered_tan: [aspect * ry, ry],
        }
    }

    /// The rendered field's vertical angle, degrees (what the renderer is given).
    pub fn rendered_fov_y_deg(&self) -> f64 {
        2.0 * self.rendered_tan[1].atan().to_degrees()
    }
}

/// For pixel (`ex`, `y`) of eye `eye` (0 left, 1 right) of the side-by-side pair made from a
/// `width` × `height` frame, where in the frame to sample, in pixels: back through the lens and
/// the eye shift ([`super::lens::Maps`]'s rule) to a point of the view, whose direction is turned
/// by `turn` (the frame's stamp⁻¹ · the head's newest turn) and projected into the rendered
/// field. None where the lens has no source or the direction leaves the rendered field.
pub fn source_point(
    lens: &LensConfig,
    (width, height): (u32, u32),
    fields: &Fields,
    turn: &Turn,
    eye: usize,
    (ex, y): (f64, f64),
) -> Option<(f64, f64)> {
    let (w, h) = (width as f64, height as f64);
    let eyes = super::lens::Eyes::of(lens, width, height);
    let (cx, cy) = eyes.centre;
    let (dx, dy) = (ex - cx, y - cy);
    let rd = (dx * dx + dy * dy).sqrt() / eyes.norm;
    let k = if rd < 1e-12 {
        1.0
    } else {
        lens.source_radius(rd)? / rd
    };
    // The point of the view (a frame-sized image of the view's field).
    let (xv, yv) = (eyes.x0[eye.min(1)] + cx + dx * k, cy + dy * k);
    let u = (2.0 * (xv + 0.5) / w - 1.0) * fields.view_tan[0];
    let v = (1.0 - 2.0 * (yv + 0.5) / h) * fields.view_tan[1];
    let d = turn * Vector3::new(u, v, -1.0);
    if d.z >= -1e-9 {
        return None;
    }
    let (pu, pv) = (d.x / -d.z, d.y / -d.z);
    let xs = (pu / fields.rendered_tan[0] + 1.0) * 0.5 * w - 0.5;
    let ys = (1.0 - pv / fields.rendered_tan[1]) * 0.5 * h - 0.5;
    let inside = (-0.5..=w - 0.5).contains(&xs) && (-0.5..=h - 0.5).contains(&ys);
    inside.then_some((xs, ys))
}

/// The share of both eyes' pixels that no rendered pixel covers (sampled on a 32 × 32 grid of
/// each eye; pixels the lens leaves black count as covered: they are black without a turn too).
pub fn uncovered_share(lens: &LensConfig, frame: (u32, u32), fields: &Fields, turn: &Turn) -> f64 {
    const N: usize = 32;
    let (eye_w, h) = (
        super::lens::Eyes::of(lens, frame.0, frame.1).width,
        frame.1 as f64,
    );
    let (mut bare, mut seen) = (0usize, 0usize);
    for eye in 0..2 {
        for i in 0..N {
            for j in 0..N {
                let p = (
                    (i as f64 + 0.5) / N as f64 * eye_w - 0.5,
                    (j as f64 + 0.5) / N as f64 * h - 0.5,
                );
                let none = Turn::identity();
                if source_point(lens, frame, fields, &none, eye, p).is_none() {
                    // Outside the lens's image even at rest (or outside the margin-less view):
                    // not a pixel the turn took away.
                    continue;
                }
                seen += 1;
                bare += source_point(lens, frame, fields, turn, eye, p).is_none() as usize;
            }
        }
    }
    bare as f64 / seen.max(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vr::lens::Maps;

    fn deg(v: f64) -> f64 {
        v.to_radians()
    }

    #[test]
    fn pan_tilt_roll_inverts_turn_of() {
        for a in [
            [0.0, 0.0, 0.0],
            [deg(30.0), deg(-20.0), deg(5.0)],
            [deg(-120.0), deg(60.0), deg(-40.0)],
        ] {
            let b = pan_tilt_roll(&turn_of(a));
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-9, "{a:?} {b:?}");
            }
        }
        // A positive pan turns the view to the left (−z toward −x).
        let f = turn_of([deg(90.0), 0.0, 0.0]) * -Vector3::z();
        assert!((f + Vector3::x()).norm() < 1e-12);
    }

    #[test]
    fn the_level_reference_keeps_the_heading_and_drops_pitch_and_roll() {
        use crate::haptics::browser::head_rotation;
        // A phone held upright in portrait (beta 90), facing north: its view looks north, level.
        let v = device_view(&head_rotation([0.0, 90.0, 0.0]), 0.0);
        let r = level_reference(&v);
        assert!(turn_from(&r, &v).angle() < 1e-9);
        assert!((r * -Vector3::z() - Vector3::y()).norm() < 1e-9);
        // Turned 30° to the left (alpha grows counter-clockwise seen from above): a pan of 30°.
        let turned = device_view(&head_rotation([30.0, 90.0, 0.0]), 0.0);
        let a = pan_tilt_roll(&turn_from(&r, &turned));
        assert!(
            (a[0] - deg(30.0)).abs() < 1e-9 && a[1].abs() < 1e-9,
            "{a:?}"
        );
        // Tipped back (beta 110): looking up 20°, a tilt of 20°.
        let up = device_view(&head_rotation([0.0, 110.0, 0.0]), 0.0);
        let a = pan_tilt_roll(&turn_from(&r, &up));
        assert!(
            (a[1] - deg(20.0)).abs() < 1e-9 && a[0].abs() < 1e-9,
            "{a:?}"
        );
        // A reference taken while looking up is still level.
        let r2 = level_reference(&up);
        assert!((r2 * Vector3::y() - Vector3::z()).norm() < 1e-9);
        // In landscape (screen angle 90, the phone's top to the left), upright: looking ahead.
        let land = device_view(&head_rotation([0.0, 0.0, -90.0]), 90.0);
        assert!(
            (land * Vector3::y() - Vector3::z()).norm() < 1e-9,
            "{land:?}"
        );
    }

    #[test]
    fn the_mount_follows_within_its_limits_and_speed() {
        let mut m = Mount::new(&MountConfig::default()).unwrap();
        m.command(&turn_of([deg(120.0), deg(10.0), deg(30.0)]));
        m.step(0.1);
        // 360°/s for 0.1 s: 36° of pan so far, the tilt there already, no roll (pan-tilt).
        let a = m.angles();
        assert!((a[0] - deg(36.0)).abs() < 1e-9 && (a[1] - deg(10.0)).abs() < 1e-9);
        assert_eq!(a[2], 0.0);
        m.step(1.0);
        assert!(
            (m.angles()[0] - deg(90.0)).abs() < 1e-9,
            "held at its limit"
        );
        let bad = MountConfig {
            tilt_deg: [10.0, 20.0],
            ..Default::default()
        };
        assert!(Mount::new(&bad)
            .unwrap_err()
            .to_string()
            .contains("tilt_deg"));
    }

    #[test]
    fn the_head_predictor_follows_a_turn_through_new_anchors() {
        // Turning at 90°/s about the vertical while tilted 30°: through ±180° of heading.
        let mut p = HeadPredictor::new(crate::filters::build("lkf", &Default::default()).unwrap());
        let at = |t: f64| turn_of([deg(90.0 * t), deg(30.0), 0.0]);
        for k in 0..=240 {
            let t = k as f64 / 60.0;
            p.observe(t, &at(t)).unwrap();
        }
        assert!(p.anchors() >= 7, "{}", p.anchors());
        let e = p.predict(0.2).angle_to(&at(4.2)).to_degrees();
        assert!(e < 2.0, "{e}");
        // Held still: predicted where it is.
        let mut q = HeadPredictor::new(crate::filters::build("lkf", &Default::default()).unwrap());
        for k in 0..60 {
            q.observe(k as f64 / 60.0, &at(1.0)).unwrap();
        }
        assert!(q.predict(0.4).angle_to(&at(1.0)) < 1e-6);
    }

    #[test]
    fn without_a_turn_or_margin_the_map_is_the_lens_maps() {
        let lens = LensConfig::default();
        let (w, h) = (64u32, 48u32);
        let fields = Fields::new(60.0, 0.0, w, h);
        let maps = Maps::build(&lens, w, h).unwrap();
        let (ow, _) = maps.output;
        let mut compared = 0;
        for y in 0..h {
            for x in 0..ow {
                let i = (y * ow + x) as usize;
                let (eye, ex) = if x < maps.eye_width {
                    (0, x)
                } else {
                    (1, x - maps.eye_width)
                };
                let want = (maps.x[0][i] as f64, maps.y[0][i] as f64);
                let got = source_point(
                    &lens,
                    (w, h),
                    &fields,
                    &Turn::identity(),
                    eye,
                    (ex as f64, y as f64),
                );
                let inside = want.0 >= -0.5
                    && want.0 <= w as f64 - 0.5
                    && want.1 >= -0.5
                    && want.1 <= h as f64 - 0.5;
                match got {
                    Some(g) => {
                        assert!((g.0 - want.0).abs() < 1e-3 && (g.1 - want.1).abs() < 1e-3);
                        compared += 1;
                    }
                    None => assert!(!inside, "({x}, {y}): {want:?}"),
                }
            }
        }
        assert!(compared > (ow * h / 2) as usize, "{compared}");
    }

    #[test]
    fn a_turn_moves_the_view_and_the_margin_covers_it() {
        let lens = LensConfig::stereo_only();
        let (w, h) = (400u32, 400u32);
        let fields = Fields::new(90.0, 10.0, w, h);
        // The head turned 10° left of the frame's stamp: the centre of the view samples the
        // rendered frame where a direction 10° left of its centre lands.
        let turn = turn_of([deg(10.0), 0.0, 0.0]);
        let eye_w = 400.0 - 25.0;
        let centre = ((eye_w - 1.0) / 2.0, 199.5);
        let (xs, ys) = source_point(&lens, (w, h), &fields, &turn, 0, centre).unwrap();
        // The left eye's centre is the view's point 12.5 px left of the middle (the cut), so
        // its direction is a little left of straight ahead, turned 10° more.
        let u0 = (2.0 * (0.0 + centre.0 + 0.5) / 400.0 - 1.0) * fields.view_tan[0];
        let want = (u0.atan() - deg(10.0)).tan() / fields.rendered_tan[0];
        assert!(((xs + 0.5) / 200.0 - 1.0 - want).abs() < 1e-9, "{xs}");
        assert!((ys - 199.5).abs() < 1e-9);
        assert_eq!(uncovered_share(&lens, (w, h), &fields, &turn), 0.0);
        let far = turn_of([deg(25.0), 0.0, 0.0]);
        let bare = uncovered_share(&lens, (w, h), &fields, &far);
        assert!(bare > 0.05 && bare < 0.5, "{bare}");
    }
}
