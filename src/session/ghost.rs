//! The predictive display's operator-side twin: the ghost.
//!
//! A second [`Twin`] of the same scene and model, on the operator's site, driven **at once** by
//! every control the operator sends, so that it shows now what the remote twin will do when the
//! control arrives (Bejczy, Kim & Venema, ICRA 1990: the predicted arm drawn over the delayed
//! picture; model-mediated teleoperation, Mitra & Niemeyer 2008: a local model, corrected by the
//! remote's measurements). Both twins are the same deterministic simulation fed the same
//! controls, so on a clean link with a constant delay they agree exactly; jitter, loss, a
//! different remote (lower friction, a push) make them diverge, and the remote's state datagrams
//! correct the ghost.
//!
//! **Which instants are compared.** A state datagram says which control was the newest the
//! remote had applied (`applied_operator_t`) and how long before the state it was applied
//! (`since_applied_s`). The ghost applied that control at its own sim time `a`; its state at
//! `a + since_applied_s` is what it predicted for the state that arrived. The difference of the
//! two is the **divergence**, recorded per state datagram (the arm's largest joint difference in
//! degrees, the object's distance in millimetres, whether both saw the grasp the same).
//!
//! **The correction rule.** With `e` the divergence at that instant:
//! - the arm: the ghost's physics keeps the commands alone; what is *shown* (drawn, and given to
//!   the scripted operator) is its arm plus a display offset, which moves towards the part of the
//!   ghost's own divergence `e` beyond a dead band ([`GhostConfig::arm_deadband_rad`]: the few
//!   tenths of a degree a millisecond of timing makes while the arm moves are left alone) by at
//!   most [`GhostConfig::max_arm_step_rad`] per state datagram, so the ghost never jumps. A
//!   remote arm held off its target (blocked, loaded) is thus shown where it is. (The offset is
//!   in the operator's view, [`crate::sim::drive`]; a Cartesian scene's view is not joint angles
//!   that could be drawn offset, so there the arm is shown as the ghost's physics has it and only
//!   the object is corrected.) The offset does
//!   not act on the ghost's physics: fed back into its servo targets, with the round trip
//!   between a correction and the states that show its effect, it replayed its own history and
//!   kept the ghost's arm swinging by a degree at every stop (measured: 4 of 10 trials at 200 ms
//!   never saw the arm come to rest);
//! - the object and the grasp: when the object's divergence, less the shifts already made since
//!   that instant, exceeds [`GhostConfig::object_snap_m`], the ghost's object is moved by it, at
//!   rest (the remote's grasp follows with it: an object shifted out of the ghost's fingers is not
//!   grasped there either, one shifted into them is).
//!
//! The ghost's state is only ever the operator's own model; nothing it does reaches the remote.
//!
//! **Drawing it.** [`Overlay`] renders the ghost's arm and object (not the table and target: the
//! video has those) with the scene's camera over a key colour, and blends every pixel it covers
//! into the decoded frame: [`OVERLAY_ALPHA`] of a cyan-tinted rendering (75 % cyan) over the video, so the
//! remote arm stays visible through it and the two can be told apart.

use std::collections::VecDeque;

use nalgebra::Isometry3;

use super::SessionError;
use crate::media::render::{Poses, RenderError, Renderer};
use crate::media::Image;
use crate::net::wire::{Control, StateFrame};
use crate::sim::drive::Drive;
use crate::sim::physics::DT;
use crate::sim::{Model, Scene, Twin};

/// What the operator's display shows.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum Display {
    /// The delayed video (or state) alone, as in the thesis.
    #[default]
    Video,
    /// The video with the operator-side twin drawn over it; the scripted operator judges its
    /// movements on the ghost.
    Ghost,
    /// The ghost, which also adopts what the remote estimates of its departure from the model
    /// (model-mediated correction: [`Ghost::adopt`], [`super::estimate`]).
    #[serde(rename = "ghost-model")]
    GhostModel,
}

impl Display {
    /// Whether the ghost is shown (with or without model updates).
    pub fn has_ghost(self) -> bool {
        matches!(self, Display::Ghost | Display::GhostModel)
    }

    /// Every display, in the tables' order.
    pub const ALL: [Display; 3] = [Display::Video, Display::Ghost, Display::GhostModel];
}

impl std::fmt::Display for Display {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Display::Video => "video",
            Display::Ghost => "ghost",
            Display::GhostModel => "ghost-model",
        })
    }
}

/// How the ghost is corrected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GhostConfig {
    /// Largest change of the arm's correction per state datagram, radians (default 1°).
    pub max_arm_step_rad: f64,
    /// Arm divergence left uncorrected, radians (default 1°): what a millisecond of timing
    /// difference between the twins makes while the arm moves, which corrects itself when it
    /// stops. Correcting it too made the shown arm wander at every stop (measured: at 200 ms,
    /// 3 of 10 trials then took 12–35 s instead of 9–11 s while the operator chased it).
    pub arm_deadband_rad: f64,
    /// Object divergence beyond which the ghost's object is moved to the remote's, metres
    /// (default 5 mm: a tenth of the cube).
    pub object_snap_m: f64,
    /// Adopt the remote's estimates ([`Ghost::adopt`]; default off: the ghost keeps the nominal
    /// model and is only corrected).
    pub learn: bool,
}

impl Default for GhostConfig {
    fn default() -> Self {
        GhostConfig {
            max_arm_step_rad: 1f64.to_radians(),
            arm_deadband_rad: 1f64.to_radians(),
            object_snap_m: 0.005,
            learn: false,
        }
    }
}

/// Seconds of the ghost's past kept to compare arriving states with (longer than any round trip
/// it corrects across).
pub const HISTORY_S: f64 = 3.0;

#[derive(Debug, Clone, Copy)]
struct Past {
    t: f64,
    /// The ghost's physics arm (without the display offset).
    arm_q: [f64; 3],
    object_m: [f64; 3],
    grasped: bool,
    /// The display offset then.
    offset: [f64; 3],
}

/// The ghost's divergence from the remote twin at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Divergence {
    /// When the remote state arrived (loop time), seconds.
    pub t: f64,
    /// The arm's largest joint difference, as shown (with the display offset then), degrees.
    pub arm_deg: f64,
    /// The object's distance, millimetres.
    pub object_mm: f64,
    /// Whether both twins had the object grasped, or both not.
    pub grasp_agrees: bool,
}

impl Divergence {
    /// The disagreement the operator's trust rule reads ([`crate::human::trust`]).
    pub fn disagreement(&self) -> crate::human::trust::Disagreement {
        crate::human::trust::Disagreement {
            grasp_agrees: self.grasp_agrees,
            object_mm: self.object_mm,
            arm_deg: self.arm_deg,
        }
    }
}

/// The operator-side twin (see the module docs).
pub struct Ghost {
    twin: Twin,
    model: Model,
    /// The hand → arm mapping and the operator's view of the arm.
    drive: Drive,
    config: GhostConfig,
    history: VecDeque<Past>,
    /// Each control applied: its operator time stamp and the ghost's sim time then.
    applied: VecDeque<(f64, f64)>,
    offset: [f64; 3],
    shifts: VecDeque<(f64, [f64; 3])>,
    closed: bool,
    divergence: Vec<Divergence>,
    corrections: u64,
    /// The arm joints (all of them, not only the view's) and the targets set then (with the
    /// learned correction), per remembered tick, flat: `2·n` values a tick, aligned with
    /// `history`.
    arm_history: VecDeque<f64>,
    /// The commanded targets (before the learned correction) and the targets set.
    told: Vec<f64>,
    targets: Vec<f64>,
    /// Learned: the remote's encoder calibration (where a joint is less what its encoder reads).
    calibration: Vec<f64>,
    /// Learned: how much further the remote's joints sag than the ghost's, past the dead band.
    /// The calibration and the sag are added to every target so that the arm rests where the
    /// remote's does.
    sag: Vec<f64>,
    /// The newest model update adopted.
    adopted_seq: u32,
    adoptions: Adoptions,
    /// The arm's servoed joints.
    arm_n: usize,
}

/// What the ghost took up of the remote's model updates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Adoptions {
    /// Updates received (each number once).
    pub received: u64,
    /// Arm estimates adopted (rest offset and calibration).
    pub arm: u64,
    /// Object positions adopted.
    pub object: u64,
    /// Estimates not adopted because the ghost was not at rest, or held the object, at their
    /// instant, or had no record of it.
    pub declined: u64,
}

impl Ghost {
    /// The ghost of `scene`'s twin.
    pub fn new(scene: &Scene, model: &Model, config: &GhostConfig) -> Result<Self, SessionError> {
        let twin = Twin::new(scene, model)?;
        let mut g = Ghost {
            twin,
            model: model.clone(),
            drive: Drive::new(scene, model)?,
            config: *config,
            history: VecDeque::with_capacity((HISTORY_S / DT) as usize + 2),
            applied: VecDeque::new(),
            offset: [0.0; 3],
            shifts: VecDeque::new(),
            closed: false,
            divergence: Vec::new(),
            corrections: 0,
            arm_history: VecDeque::new(),
            told: Vec::new(),
            targets: Vec::new(),
            calibration: Vec::new(),
            sag: Vec::new(),
            adopted_seq: 0,
            adoptions: Adoptions::default(),
            arm_n: 0,
        };
        g.arm_n = g.twin.arm_q().len();
        g.told = g.drive.home().to_vec();
        g.targets.clone_from(&g.told);
        g.remember();
        Ok(g)
    }

    /// The control the operator just sent: the ghost applies it at once.
    pub fn command(&mut self, c: &Control) {
        self.closed = c.buttons & 1 == 1;
        let targets = self.drive.targets_turned(&c.joints, &c.gimbal);
        self.told.clear();
        self.told.extend_from_slice(targets);
        self.set_targets();
        self.twin.set_gripper_closed(self.closed);
        self.applied.push_back((c.operator_t, self.twin.time()));
    }

    /// The told targets plus what was learned (the calibration and the sag).
    fn set_targets(&mut self) {
        self.targets.clear();
        self.targets.extend_from_slice(&self.told);
        for (t, c) in self.targets.iter_mut().zip(&self.calibration) {
            *t += c;
        }
        for (t, s) in self.targets.iter_mut().zip(&self.sag) {
            *t += s;
        }
        self.twin.set_arm_targets(&self.targets);
    }

    /// The ghost's physics arm `q` in the operator's view, as the remote's encoders would read
    /// it (less the calibration learned: none without model updates).
    fn reading(&self, mut q: Vec<f64>) -> [f64; 3] {
        for (qi, c) in q.iter_mut().zip(&self.calibration) {
            *qi -= c;
        }
        self.drive.view(&q)
    }

    fn remember(&mut self) {
        let q = self.twin.arm_q();
        if self.config.learn {
            let n = q.len();
            self.arm_history.extend(q.iter().copied());
            self.arm_history
                .extend(self.targets.iter().chain(std::iter::repeat(&0.0)).take(n));
        }
        let o = self.twin.object_pose().translation.vector;
        self.history.push_back(Past {
            t: self.twin.time(),
            arm_q: self.reading(q),
            object_m: [o.x, o.y, o.z],
            grasped: self.twin.grasped(),
            offset: self.offset,
        });
        let oldest = self.twin.time() - HISTORY_S;
        let stride = 2 * self.arm_n;
        while self.history.front().is_some_and(|p| p.t < oldest) {
            self.history.pop_front();
            if self.config.learn {
                self.arm_history.drain(..stride.min(self.arm_history.len()));
            }
        }
        while self.applied.front().is_some_and(|a| a.1 < oldest) {
            self.applied.pop_front();
        }
        while self.shifts.front().is_some_and(|s| s.0 < oldest) {
            self.shifts.pop_front();
        }
    }

    /// Step the ghost up to loop time `t` (1 ms steps; the ghost's sim time is the loop's).
    pub fn step_to(&mut self, t: f64) {
        while self.twin.time() + 0.5 * DT < t {
            self.twin.step();
            self.remember();
        }
    }

    /// A state of the remote twin arrived at loop time `now`: measure the divergence and correct
    /// (see the module docs). A state older than the ghost's history, or one acting on no
    /// control yet, is not compared.
    pub fn correct(&mut self, now: f64, s: &StateFrame) {
        let Some(past) = self
            .instant(s.applied_operator_t, s.since_applied_s)
            .and_then(|at| self.past_at(at))
        else {
            return;
        };
        let e_arm: [f64; 3] = std::array::from_fn(|i| s.arm_q[i] - past.arm_q[i]);
        let e_obj: [f64; 3] = std::array::from_fn(|i| s.object_m[i] - past.object_m[i]);
        // What the operator saw then: the physics arm plus the display offset of the time.
        let shown = (0..3).fold(0.0f64, |m, i| m.max((e_arm[i] - past.offset[i]).abs()));
        self.divergence.push(Divergence {
            t: now,
            arm_deg: shown.to_degrees(),
            object_mm: norm(&e_obj) * 1e3,
            grasp_agrees: s.grasped == past.grasped,
        });
        let (step, band) = (self.config.max_arm_step_rad, self.config.arm_deadband_rad);
        for (i, e) in e_arm
            .iter()
            .enumerate()
            .filter(|_| !self.drive.is_cartesian())
        {
            let want = e.signum() * (e.abs() - band).max(0.0);
            self.offset[i] += (want - self.offset[i]).clamp(-step, step);
        }
        if self.move_object(e_obj, past.t, self.config.object_snap_m) {
            self.corrections += 1;
        }
    }

    /// The ghost's time of the instant a remote datagram stamps: `since_s` after the ghost
    /// applied the control stamped `operator_t`.
    fn instant(&self, operator_t: f64, since_s: f64) -> Option<f64> {
        self.applied
            .iter()
            .rev()
            .find(|(op_t, _)| *op_t == operator_t)
            .map(|&(_, a)| a + since_s)
    }

    /// Move the object by `e`, the remote's object less the ghost's at `then`, less the shifts
    /// already made since, when that is more than `beyond` metres; whether it moved.
    fn move_object(&mut self, e: [f64; 3], then: f64, beyond: f64) -> bool {
        let mut pending = e;
        for (_, d) in self.shifts.iter().filter(|(t, _)| *t > then) {
            for i in 0..3 {
                pending[i] -= d[i];
            }
        }
        if norm(&pending) <= beyond {
            return false;
        }
        self.twin.shift_object(pending);
        self.shifts.push_back((self.twin.time(), pending));
        true
    }

    fn past_at(&self, t: f64) -> Option<Past> {
        self.index_at(t).map(|i| self.history[i])
    }

    /// The index in the history of the tick at `t`.
    fn index_at(&self, t: f64) -> Option<usize> {
        let i = self.history.partition_point(|p| p.t < t - 0.5 * DT);
        self.history
            .get(i)
            .filter(|p| (p.t - t).abs() <= 0.5 * DT + 1e-9)
            .map(|_| i)
    }

    /// The remote's estimate of how it differs from the model arrived at loop time `now`
    /// ([`super::estimate`]): with [`GhostConfig::learn`], the ghost adopts it as its model's
    /// parameters (model-mediated correction), each numbered update once.
    ///
    /// - **The arm**: the update says how far the remote's joints are from what their encoders
    ///   read (`calibration`: no comparison needed, it holds wherever the arm is) and where, at
    ///   its instant, they rested against where they were told (`rest_offset`: the calibration
    ///   and the servo's sag together). The ghost adds the calibration to every target from now
    ///   on, so that its hand goes where the remote's really goes, and takes it off what it
    ///   reports, as the remote's encoders do (so that its readings still compare with the
    ///   remote's states). Where the ghost's arm also rested over [`ADOPT_REST_S`] before the
    ///   same instant, the remote's sag beyond the ghost's own is taken up too, past the dead
    ///   band only ([`GhostConfig::arm_deadband_rad`]): it depends on the pose and the load, and
    ///   a few hundredths of a degree learned at one pose made the arm's divergence at the others
    ///   worse (measured: its p95 0.46° → 0.70° at 800 ms, `realistic`).
    /// - **The object**: its position at rest on its own; where the ghost's object too lay at
    ///   rest then and is not held now, it is moved by the difference (less the shifts made
    ///   since), however small: the position is taken up, not only a divergence past the snap.
    pub fn adopt(&mut self, u: &crate::net::wire::ModelUpdate) {
        if !self.config.learn || u.seq <= self.adopted_seq {
            return;
        }
        self.adopted_seq = u.seq;
        self.adoptions.received += 1;
        // The ghost's record of the estimate's instant, and of the rest before it. An estimate
        // made before the remote had applied any control (stamped with a negative time) is of
        // the start both twins share: the ghost compares it with itself just before its first
        // control.
        let matched = self.instant(u.applied_operator_t, u.since_applied_s);
        let before_any = (u.applied_operator_t < 0.0)
            .then(|| self.applied.front().map(|&(_, a)| a - DT))
            .flatten();
        let index = matched
            .and_then(|at| self.index_at(at))
            .or_else(|| before_any.and_then(|at| self.index_at(at.max(0.0))))
            .map(|i| (i.saturating_sub((ADOPT_REST_S / DT).round() as usize), i));
        if let Some(object) = u.object_m {
            let still = index.is_some_and(|(first, i)| {
                (first..=i).all(|k| {
                    let p = &self.history[k];
                    !p.grasped && dist(&p.object_m, &self.history[i].object_m) <= ADOPT_OBJECT_TOL_M
                })
            });
            match index.filter(|_| still && !self.twin.grasped()) {
                Some((_, i)) => {
                    let past = self.history[i];
                    let e = std::array::from_fn(|k| object[k] - past.object_m[k]);
                    self.move_object(e, past.t, ADOPT_OBJECT_MIN_M);
                    self.adoptions.object += 1;
                }
                None => self.adoptions.declined += 1,
            }
        }
        let n = self.arm_n;
        if u.rest_offset_rad.len() != n || u.calibration_rad.len() != n || n == 0 {
            return;
        }
        // The calibration needs no comparison: where the remote's joints are less what their
        // encoders read, wherever they are.
        self.calibration = u.calibration_rad.clone();
        self.adoptions.arm += 1;
        // The sag beyond the ghost's own needs the ghost at rest at the same instant.
        let stride = 2 * n;
        // (`arm_history` holds `stride` values for each tick of `history`.)
        let at_tick = |k: usize, j: usize| self.arm_history[k * stride + j];
        let still = index.is_some_and(|(first, i)| {
            (first..=i).all(|k| {
                (0..stride).all(|j| (at_tick(k, j) - at_tick(i, j)).abs() <= ADOPT_ARM_TOL_RAD)
            })
        });
        if let Some((_, i)) = index.filter(|_| still) {
            let band = self.config.arm_deadband_rad;
            self.sag = (0..n)
                .map(|j| {
                    // The ghost's own sag then (its joint less the target it had set), and the
                    // remote's (its rest less its calibration): the difference depends on the
                    // pose and the load, so only the part past the dead band (a weak servo, a
                    // payload) is taken up, as the display offset's rule has it.
                    let own = at_tick(i, j) - at_tick(i, n + j);
                    let d = u.rest_offset_rad[j] - u.calibration_rad[j] - own;
                    d.signum() * (d.abs() - band).max(0.0)
                })
                .collect();
        } else {
            self.adoptions.declined += 1;
        }
        self.set_targets();
    }

    /// Whether it adopts the remote's estimates ([`GhostConfig::learn`]).
    pub fn learns(&self) -> bool {
        self.config.learn
    }

    /// What the ghost took up of the remote's model updates.
    pub fn adoptions(&self) -> Adoptions {
        self.adoptions
    }

    /// The ghost's twin.
    pub fn twin(&self) -> &Twin {
        &self.twin
    }

    /// The arm's joint angles as shown now (its physics plus the display offset), radians: where
    /// the arm is, as it is drawn, not as the remote's encoders would read it (with a learned
    /// calibration the two differ, and the operator aims the arm it sees).
    pub fn arm_q(&self) -> [f64; 3] {
        let q = self.drive.view(&self.twin.arm_q());
        std::array::from_fn(|i| q[i] + self.offset[i])
    }

    /// Where the ghost is drawn: its links as shown (the display offset on the arm joints) and
    /// its object.
    pub fn poses(&self) -> Poses {
        let twin = &self.twin;
        if self.offset == [0.0; 3] {
            return Poses::of(twin, &self.model);
        }
        let mut q: Vec<f64> = (0..self.model.joints.len())
            .map(|j| twin.joint_state(j).q)
            .collect();
        for (j, o) in self.drive.arm_joints().iter().zip(self.offset) {
            q[*j] += o;
        }
        let root = twin.link_pose(self.model.root);
        Poses {
            links: self.model.link_poses(&q).iter().map(|p| root * p).collect(),
            object: twin.object_pose(),
        }
    }

    /// The divergence measured at each remote state compared so far.
    pub fn divergence(&self) -> &[Divergence] {
        &self.divergence
    }

    /// How often the ghost's object was moved to the remote's.
    pub fn corrections(&self) -> u64 {
        self.corrections
    }

    /// The display offset on the arm now, radians.
    pub fn offset(&self) -> [f64; 3] {
        self.offset
    }
}

/// How long the ghost must have rested before an estimate's instant to adopt it, seconds.
pub const ADOPT_REST_S: f64 = 0.15;
/// How far its joints and targets may have moved meanwhile, radians (0.1°).
const ADOPT_ARM_TOL_RAD: f64 = 0.1 * std::f64::consts::PI / 180.0;
/// How far its object may have moved meanwhile, metres.
const ADOPT_OBJECT_TOL_M: f64 = 5e-4;
/// An object position is not moved for less than this, metres.
const ADOPT_OBJECT_MIN_M: f64 = 2e-4;

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    norm(&std::array::from_fn(|i| a[i] - b[i]))
}

fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// How much of the ghost's colour a covered pixel takes.
pub const OVERLAY_ALPHA: f32 = 0.55;
const TINT: [f32; 3] = [80.0, 230.0, 255.0];
/// How much of the ghost's own colour is the tint: the ghost reads as cyan whatever it covers.
const TINT_SHARE: f32 = 0.75;
const KEY: [u8; 4] = [255, 0, 255, 255];

/// Draws the ghost over decoded frames (see the module docs).
pub struct Overlay {
    renderer: Renderer,
    key: [u8; 3],
    /// Whether the ghost's object is drawn too (default true).
    pub show_object: bool,
}

/// Out of the camera's view: where what is not drawn is put.
fn nowhere() -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, -1e4)
}

impl Overlay {
    /// An overlay for `scene`'s camera at `width`×`height` (the decoded frames' size).
    pub fn new(scene: &Scene, model: &Model, width: u32, height: u32) -> Result<Self, RenderError> {
        let mut renderer = Renderer::new(scene, model, width, height)?;
        renderer.set_world_visible(false);
        renderer.set_background(&Image::filled(2, 2, KEY));
        // What the key colour comes back as (the background's sampling and format conversions).
        let empty = Poses {
            links: vec![nowhere(); model.links.len()],
            object: nowhere(),
        };
        let probe = renderer.render(&empty)?;
        let key = [probe.data[0], probe.data[1], probe.data[2]];
        Ok(Overlay {
            renderer,
            key,
            show_object: true,
        })
    }

    /// Draw from the camera turned by `turn` from its rest (the stamp of a head-tracked view's
    /// frame, [`crate::vr::view`]).
    pub fn set_turn(&mut self, turn: &crate::vr::view::Turn) {
        self.renderer.set_turn(turn);
    }

    /// `video` with `ghost` drawn over it. A frame of another size than the overlay's is given
    /// back as it is.
    pub fn draw(&mut self, video: &Image, ghost: &Ghost) -> Result<Image, RenderError> {
        let mut out = video.clone();
        if self.renderer.size() != (video.width, video.height) {
            return Ok(out);
        }
        let mut poses = ghost.poses();
        if !self.show_object {
            poses.object = nowhere();
        }
        let g = self.renderer.render(&poses)?;
        for (o, px) in out.data.chunks_exact_mut(4).zip(g.data.chunks_exact(4)) {
            if px[..3] == self.key {
                continue;
            }
            for c in 0..3 {
                let ghost = (1.0 - TINT_SHARE) * px[c] as f32 + TINT_SHARE * TINT[c];
                let v = (1.0 - OVERLAY_ALPHA) * o[c] as f32 + OVERLAY_ALPHA * ghost;
                o[c] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
        Ok(out)
    }
}
