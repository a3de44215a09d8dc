//! The twin in rapier: the URDF arm as a reduced-coordinates multibody driven by PD position
//! servos, its gripper, the table and the pick object, stepped at 1 kHz under the loop's clock.
//!
//! **Building.** Every URDF link becomes a rigid body whose mass and inertia come from its
//! `<inertial>` (colliders carry no density, so the geometry never changes the mass); links on
//! fixed joints ride on their parent's body, their masses summed; every `<collision>` becomes a
//! collider attached to its link's body (boxes, cylinders, spheres, capsules; URDF
//! cylinders and capsules lie along z, rapier's along y, so they are turned; a mesh becomes the
//! convex hull of its vertices, [`super::mesh`]). The root link is
//! fixed at the scene's base pose. Every URDF joint becomes a multibody joint whose frames put its
//! free axis (rapier's local x) on the URDF axis: revolute and prismatic joints with their
//! limits. Contacts between jointed links are off. A `<mimic>` joint becomes a
//! holonomic coupling of the multibody's coordinates (q = multiplier·q_driver + offset), so the
//! fingers stay symmetric by constraint, not by a second servo (the scene's
//! `[arm.gripper_mimic]` adds such couplings where the URDF has none).
//!
//! **Servos.** The three arm joints and the gripper's driving joint are PD position servos
//! (rapier's force-based joint motors): torque = K (target − q) − D q̇, clamped to the URDF's
//! effort limit. Gains come from the scene. Nothing is attached or teleported: the object is held
//! by the fingers' contact and friction alone (the operator-side twin's corrections,
//! [`Twin::shift_object`], are the one exception, and never on the remote side).
//!
//! **Contacts.** After each step the finger–object contact pairs are read from the narrow phase:
//! contact start and stop events with their time, the normal force (normal impulse / Δt), and the
//! grasp state (both fingers touching, each pressing with at least `grasp_force_n`). A "finger"
//! is a side of the grasp ([`super::gripper::finger_sides`]): the driving finger's links, and
//! those on the other side (a parallel jaw's other finger; a hand's fingers opposite its thumb),
//! their contacts summed.
//!
//! rapier works in `f32` and glam types; they stay inside this module, converted at its boundary
//! to `f64` arrays and nalgebra types.

use rapier3d::dynamics::{
    GenericJointBuilder, JointAxesMask, JointAxis, MassProperties, MotorModel,
    MultibodyDofCoupling, MultibodyJointHandle, RigidBodyBuilder, RigidBodyHandle,
};
use rapier3d::geometry::{ColliderBuilder, ColliderHandle};
use rapier3d::glamx::{Mat3, Vec3};
use rapier3d::pipeline::PhysicsWorld;

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use super::scene::Scene;
use super::shapes::{from_pose, rapier_shape, to_pose, v3};
use super::urdf::{JointKind, Model};

/// Physics step, seconds (1 kHz).
pub const DT: f64 = 0.001;

/// The typical object size given to rapier's tolerances, metres.
pub const LENGTH_UNIT: f64 = 0.1;

/// Errors of building the twin.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PhysicsError {
    /// The scene names a joint the URDF lacks, or one of the wrong kind.
    #[error("scene: arm joint `{0}` is not a revolute or prismatic joint of the URDF")]
    NoSuchJoint(String),
    /// A servoed joint's home angle is outside the joint's limits.
    #[error("scene: `home_rad` puts joint `{joint}` at {home} outside its limits [{lower}, {upper}] in the URDF: choose a home pose within them (e.g. {suggest})")]
    HomeOutsideLimits {
        /// The joint.
        joint: String,
        /// The home value given.
        home: f64,
        /// The URDF's lower limit.
        lower: f64,
        /// Its upper limit.
        upper: f64,
        /// A value within them (the nearest limit pulled in by a tenth of the range, or the
        /// middle).
        suggest: f64,
    },
    /// A link's collision mesh cannot be read or has no volume.
    #[error("link `{link}`: collision mesh: {source}")]
    MeshCollision {
        /// The link.
        link: String,
        /// What is wrong.
        source: super::mesh::MeshError,
    },
    /// rapier refused a joint.
    #[error("joint `{0}`: rapier could not insert it into the multibody")]
    Insert(String),
}

/// A finger–object contact event.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactEvent {
    /// Sim time, seconds.
    pub t: f64,
    /// Which finger (side of the grasp): 0 = the driving finger's, 1 = the other.
    pub finger: usize,
    /// True when the contact starts, false when it stops.
    pub started: bool,
    /// Normal force at that step, newtons.
    pub force_n: f64,
}

/// The state of one joint.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointState {
    /// Position, rad or m.
    pub q: f64,
    /// Velocity, rad/s or m/s.
    pub v: f64,
    /// Servo torque (or force) commanded this step, after the effort clamp.
    pub effort: f64,
}

/// Where a step's time went, summed over steps: rapier's stage timers and this module's own
/// code around them. Only built with the `physics-profile` feature ([`Twin::take_stage_times`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Steps summed.
    pub steps: u64,
    /// The whole of `Twin::step`, seconds.
    pub total_s: f64,
    /// rapier's step, seconds.
    pub rapier_s: f64,
    /// Applying user changes (servo targets) inside rapier, seconds.
    pub user_changes_s: f64,
    /// Broad phase, seconds.
    pub broad_phase_s: f64,
    /// Narrow phase (contact generation), seconds.
    pub narrow_phase_s: f64,
    /// Island construction, seconds.
    pub islands_s: f64,
    /// Velocity assembly: the multibody's mass matrix, its Jacobians and every constraint's
    /// setup, seconds.
    pub assembly_s: f64,
    /// Velocity resolution: the PGS iterations and position integration, seconds.
    pub resolution_s: f64,
    /// Continuous collision detection, seconds.
    pub ccd_s: f64,
}

impl StageTimes {
    #[cfg(feature = "physics-profile")]
    fn add(&mut self, c: &rapier3d::counters::Counters, total_s: f64) {
        let s = |t: &rapier3d::counters::Timer| t.time().as_secs_f64();
        self.steps += 1;
        self.total_s += total_s;
        self.rapier_s += s(&c.step_time);
        self.user_changes_s += s(&c.stages.user_changes);
        self.broad_phase_s += s(&c.cd.broad_phase_time) + s(&c.cd.final_broad_phase_time);
        self.narrow_phase_s += s(&c.cd.narrow_phase_time);
        self.islands_s += s(&c.stages.island_construction_time);
        self.assembly_s += s(&c.solver.velocity_assembly_time);
        self.resolution_s += s(&c.solver.velocity_resolution_time);
        self.ccd_s += s(&c.stages.ccd_time);
    }
}

struct Servo {
    joint: usize,
    handle: MultibodyJointHandle,
    axis: JointAxis,
    stiffness: f64,
    damping: f64,
    max_effort: f64,
    target: f64,
    /// Feed-forward effort (gravity compensation), N·m or N.
    feed_forward: f64,
}

/// What gravity compensation needs: the links the arm servos carry and, per servo, which.
#[derive(Debug, Clone)]
struct GravityCompensation {
    /// Each carried link once: its index, simulated mass and centre of mass in its frame.
    links: Vec<(usize, f64, nalgebra::Vector3<f64>)>,
    /// Per arm servo: its joint's child link (its frame is at the joint) and the links the joint
    /// moves (its child and all below), as positions in `links`.
    servos: Vec<(usize, Vec<usize>)>,
    /// Each carried link's centre of mass in the world this step (filled per step).
    centres: Vec<nalgebra::Vector3<f64>>,
}

/// The simulated twin (see the module docs).
pub struct Twin {
    world: PhysicsWorld,
    model: Model,
    /// Body of each link's carrier (links on fixed joints share their parent's body).
    bodies: Vec<RigidBodyHandle>,
    carrier: Vec<usize>,
    offset: Vec<Isometry3<f64>>,
    handles: Vec<Option<MultibodyJointHandle>>,
    /// The arm servos (in the scene's order of `arm.joints`), then the gripper's.
    servos: Vec<Servo>,
    servos_dirty: bool,
    /// Per arm servo, what it carries, when the scene asks for gravity compensation.
    gravity_compensation: Option<GravityCompensation>,
    object: RigidBodyHandle,
    object_collider: ColliderHandle,
    /// The fingers' colliders, each with its side (0: the gripper joint's, 1: the other).
    fingers: Vec<(ColliderHandle, usize)>,
    touching: [bool; 2],
    force: [f64; 2],
    events: Vec<ContactEvent>,
    grasp: bool,
    grasp_events: Vec<(f64, bool)>,
    time: f64,
    steps: u64,
    /// Normal force each finger must exceed for a grasp, newtons (default 1).
    pub grasp_force_n: f64,
    gripper_open: f64,
    gripper_closed: f64,
    #[cfg(feature = "physics-profile")]
    stage_times: StageTimes,
}

impl Twin {
    /// Build the twin of a scene with its arm model.
    pub fn new(scene: &Scene, model: &Model) -> Result<Self, PhysicsError> {
        let mut world = new_world(scene);
        insert_table(&mut world, scene);
        // Arm links at the home pose.
        let arm = &scene.arm;
        let base = super::scene::base_pose(scene);
        let ArmJoints {
            arm_joints,
            gripper,
            home,
            finger_links,
        } = arm_joints(scene, model)?;
        let poses = model.link_poses(&home);
        let (carrier, offset) = carriers(model);
        let mut mass_of = carrier_masses(model, &carrier, &offset);
        if arm.payload_kg > 0.0 {
            // A payload the model does not know of: a small sphere's inertia at the hand
            // link's origin, on the body that carries it.
            let hand = model.joints[gripper].parent;
            let r = 0.02f32;
            let m = arm.payload_kg as f32;
            let i = 0.4 * m * r * r;
            let payload =
                MassProperties::new(v3(offset[hand].translation.vector), m, Vec3::new(i, i, i));
            let c = carrier[hand];
            mass_of[c] = Some(mass_of[c].map_or(payload, |p| p + payload));
        }
        let bodies = insert_bodies(&mut world, model, &base, &poses, &carrier, &mass_of);
        let fingers = insert_link_colliders(
            &mut world,
            model,
            arm.finger_friction,
            (&bodies, &carrier, &offset),
            &finger_links,
        )?;
        let handles = insert_joints(&mut world, model, &bodies, &carrier, &offset)?;
        place_at_home(&mut world, model, &handles, &home);
        couple_mimics(&mut world, model, &handles);
        let servos = servos(model, arm, &arm_joints, gripper, &handles)?;
        let gravity_compensation = arm
            .gravity_compensation
            .then(|| gravity_compensation(model, &arm_joints));
        let (object, object_collider) = insert_object(&mut world, scene);
        let twin = Twin {
            world,
            model: model.clone(),
            bodies,
            carrier,
            offset,
            handles,
            servos,
            servos_dirty: true,
            gravity_compensation,
            object,
            object_collider,
            fingers,
            touching: [false; 2],
            force: [0.0; 2],
            events: Vec::new(),
            grasp: false,
            grasp_events: Vec::new(),
            time: 0.0,
            steps: 0,
            grasp_force_n: 1.0,
            gripper_open: arm.gripper_open_m,
            gripper_closed: arm.gripper_closed_m,
            #[cfg(feature = "physics-profile")]
            stage_times: StageTimes::default(),
        };
        Ok(twin)
    }

    /// Set the targets of the arm joints (in the scene's order of `arm.joints`), radians or
    /// metres; extra values are ignored, missing ones leave their joints' targets as they were.
    pub fn set_arm_targets(&mut self, targets: &[f64]) {
        let n = self.servos.len() - 1;
        for (s, t) in self.servos[..n].iter_mut().zip(targets) {
            if s.target != *t {
                s.target = *t;
                self.servos_dirty = true;
            }
        }
    }

    /// Command the gripper open (false) or closed (true).
    pub fn set_gripper_closed(&mut self, closed: bool) {
        if let Some(s) = self.servos.last_mut() {
            let target = if closed {
                self.gripper_closed
            } else {
                self.gripper_open
            };
            if s.target != target {
                s.target = target;
                self.servos_dirty = true;
            }
        }
    }

    fn apply_servos(&mut self) {
        for s in &self.servos {
            if let Some((mb, link)) = self.world.multibody_joints.get_mut(s.handle) {
                if let Some(l) = mb.link_mut(link) {
                    l.joint.data.set_motor_model(s.axis, MotorModel::ForceBased);
                    l.joint.data.set_motor_position(
                        s.axis,
                        (s.target + s.feed_forward / s.stiffness) as f32,
                        s.stiffness as f32,
                        s.damping as f32,
                    );
                    l.joint
                        .data
                        .set_motor_max_force(s.axis, s.max_effort as f32);
                }
            }
        }
    }

    /// Advance the simulation by one 1 ms step.
    pub fn step(&mut self) {
        #[cfg(feature = "physics-profile")]
        let started = std::time::Instant::now();
        if self.gravity_compensation.is_some() {
            self.compensate_gravity();
        }
        if self.servos_dirty {
            self.apply_servos();
            self.servos_dirty = false;
        }
        self.world.step();
        self.steps += 1;
        self.time = self.steps as f64 * DT;
        for k in 0..2 {
            let (mut touch, mut force) = (false, 0.0);
            for &(c, _) in self.fingers.iter().filter(|f| f.1 == k) {
                if let Some(p) = self
                    .world
                    .narrow_phase
                    .contact_pair(c, self.object_collider)
                {
                    if p.has_any_active_contact() {
                        touch = true;
                        force += p.total_impulse_magnitude() as f64 / DT;
                    }
                }
            }
            if touch != self.touching[k] {
                self.events.push(ContactEvent {
                    t: self.time,
                    finger: k,
                    started: touch,
                    force_n: force,
                });
            }
            self.touching[k] = touch;
            self.force[k] = force;
        }
        let g = self.grasped();
        if g != self.grasp {
            self.grasp = g;
            self.grasp_events.push((self.time, g));
        }
        #[cfg(feature = "physics-profile")]
        self.stage_times.add(
            &self.world.physics_pipeline.counters,
            started.elapsed().as_secs_f64(),
        );
    }

    /// Set each arm servo's feed-forward to the torque that holds what its joint carries against
    /// gravity at the present pose (from the URDF's masses and the bodies' poses): τ = −a ·
    /// Σ (c − p) × m·g over the carried links, a and p the joint's axis and origin, c a link's
    /// centre of mass. The servo's motor target is shifted by τ / stiffness, so its PD law
    /// gives τ at the target.
    fn compensate_gravity(&mut self) {
        let Some(mut gc) = self.gravity_compensation.take() else {
            return;
        };
        // Each link's centre once a step, however many servos carry it.
        for (centre, &(l, _, com)) in gc.centres.iter_mut().zip(&gc.links) {
            *centre = (self.link_pose(l) * nalgebra::Point3::from(com)).coords;
        }
        let g = nalgebra::Vector3::new(0.0, 0.0, -9.81);
        for (k, (child, carried)) in gc.servos.iter().enumerate() {
            let ji = self.servos[k].joint;
            let frame = self.link_pose(*child);
            let joint = &self.model.joints[ji];
            let a = frame.rotation * joint.axis.into_inner();
            let tau = match joint.kind {
                JointKind::Prismatic => -carried
                    .iter()
                    .map(|&i| gc.links[i].1 * g.dot(&a))
                    .sum::<f64>(),
                _ => {
                    let p = frame.translation.vector;
                    let moment: nalgebra::Vector3<f64> = carried
                        .iter()
                        .map(|&i| (gc.centres[i] - p).cross(&(gc.links[i].1 * g)))
                        .sum();
                    -a.dot(&moment)
                }
            };
            let s = &mut self.servos[k];
            if (s.feed_forward - tau).abs() > 1e-9 {
                s.feed_forward = tau;
                self.servos_dirty = true;
            }
        }
        self.gravity_compensation = Some(gc);
    }

    /// Where the steps' time went since the last call (and resets the sums): `None` unless
    /// built with the `physics-profile` feature.
    pub fn take_stage_times(&mut self) -> Option<StageTimes> {
        #[cfg(feature = "physics-profile")]
        {
            Some(std::mem::take(&mut self.stage_times))
        }
        #[cfg(not(feature = "physics-profile"))]
        {
            None
        }
    }

    /// Step until `t` seconds of sim time have passed since the start.
    pub fn run_until(&mut self, t: f64) {
        while self.time + 0.5 * DT < t {
            self.step();
        }
    }

    /// Sim time, seconds.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// The state of a URDF joint (by index).
    pub fn joint_state(&self, joint: usize) -> JointState {
        let Some(h) = self.handles.get(joint).copied().flatten() else {
            return JointState::default();
        };
        let Some((mb, link)) = self.world.multibody_joints.get(h) else {
            return JointState::default();
        };
        let Some(l) = mb.link(link) else {
            return JointState::default();
        };
        let kind = self.model.joints[joint].kind;
        let coords = l.joint().coords();
        let q = match kind {
            JointKind::Prismatic => coords[0] as f64,
            JointKind::Fixed => 0.0,
            _ => coords[3] as f64,
        };
        let v = mb.joint_velocity(l).iter().next().copied().unwrap_or(0.0) as f64;
        let effort = self
            .servos
            .iter()
            .find(|s| s.joint == joint)
            .map(|s| {
                (s.stiffness * (s.target - q) - s.damping * v + s.feed_forward)
                    .clamp(-s.max_effort, s.max_effort)
            })
            .unwrap_or(0.0);
        JointState { q, v, effort }
    }

    /// States of the arm joints, in the scene's order of `arm.joints`.
    pub fn arm_state(&self) -> Vec<JointState> {
        let n = self.servos.len() - 1;
        self.servos[..n]
            .iter()
            .map(|s| self.joint_state(s.joint))
            .collect()
    }

    /// The arm joints' angles, in the scene's order of `arm.joints`.
    pub fn arm_q(&self) -> Vec<f64> {
        let n = self.servos.len() - 1;
        self.servos[..n]
            .iter()
            .map(|s| self.joint_state(s.joint).q)
            .collect()
    }

    /// State of the gripper's driving joint.
    pub fn gripper_state(&self) -> JointState {
        self.servos
            .last()
            .map(|s| self.joint_state(s.joint))
            .unwrap_or_default()
    }

    /// Pose of a link in the world.
    pub fn link_pose(&self, link: usize) -> Isometry3<f64> {
        let Some(&c) = self.carrier.get(link) else {
            return Isometry3::identity();
        };
        self.world
            .bodies
            .get(self.bodies[c])
            .map(|b| from_pose(b.position()) * self.offset[link])
            .unwrap_or_else(Isometry3::identity)
    }

    /// Pose of the object's centre in the world.
    pub fn object_pose(&self) -> Isometry3<f64> {
        self.world
            .bodies
            .get(self.object)
            .map(|b| from_pose(b.position()))
            .unwrap_or_else(Isometry3::identity)
    }

    /// Normal force of each finger on the object this step, newtons.
    pub fn finger_forces(&self) -> [f64; 2] {
        self.force
    }

    /// Whether each finger touches the object.
    pub fn touching(&self) -> [bool; 2] {
        self.touching
    }

    /// World positions of the finger–object contact points this step (both fingers), metres.
    pub fn contact_points(&self) -> Vec<[f64; 3]> {
        let mut out = Vec::new();
        for &(finger, _) in &self.fingers {
            let Some(pair) = self
                .world
                .narrow_phase
                .contact_pair(finger, self.object_collider)
            else {
                continue;
            };
            let Some(c1) = self.world.colliders.get(pair.collider1) else {
                continue;
            };
            let pose = from_pose(c1.position());
            for m in pair.manifolds() {
                for c in m.points.iter().filter(|c| c.dist <= 0.0) {
                    let p = nalgebra::Point3::new(
                        c.local_p1.x as f64,
                        c.local_p1.y as f64,
                        c.local_p1.z as f64,
                    );
                    let w = pose * p;
                    out.push([w.x, w.y, w.z]);
                }
            }
        }
        out
    }

    /// Steps taken since the start (the id of the current state).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Whether both fingers touch the object, each with at least `grasp_force_n`.
    pub fn grasped(&self) -> bool {
        self.touching.iter().all(|t| *t) && self.force.iter().all(|f| *f >= self.grasp_force_n)
    }

    /// Grasp changes since the start: (time, grasped).
    pub fn grasp_events(&self) -> &[(f64, bool)] {
        &self.grasp_events
    }

    /// Finger–object contact events since the start.
    pub fn events(&self) -> &[ContactEvent] {
        &self.events
    }

    /// The arm model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Move the object by `shift` (metres), at rest: the operator-side twin's correction
    /// (the predictive display's ghost) takes the object to where the remote twin says it is. The only
    /// place anything is teleported, and never on the remote twin.
    pub fn shift_object(&mut self, shift: [f64; 3]) {
        if let Some(b) = self.world.bodies.get_mut(self.object) {
            let mut p = *b.position();
            p.translation += Vec3::new(shift[0] as f32, shift[1] as f32, shift[2] as f32);
            b.set_position(p, true);
            b.set_linvel(Vec3::ZERO, true);
            b.set_angvel(Vec3::ZERO, true);
        }
    }

    /// Push the object with an external impulse (N·s) at its centre: for tests of contact.
    pub fn push_object(&mut self, impulse: [f64; 3]) {
        if let Some(b) = self.world.bodies.get_mut(self.object) {
            b.apply_impulse(
                Vec3::new(impulse[0] as f32, impulse[1] as f32, impulse[2] as f32),
                true,
            );
        }
    }
}

/// The world with the scene's solver settings.
fn new_world(scene: &Scene) -> PhysicsWorld {
    let mut world = PhysicsWorld::new();
    world.gravity = Vec3::new(0.0, 0.0, -9.81);
    world.integration_parameters.dt = DT as f32;
    // rapier's tolerances scale with a typical object size, 1 m by default; ours are
    // centimetres (a 4 cm cube, 1 cm fingers): without this, 2 cm speculative contacts and
    // 5 mm allowed penetration make fingers push an object they do not touch.
    world.integration_parameters.length_unit = LENGTH_UNIT as f32;
    // Substeps per 1 ms step (rapier's "solver iterations") and velocity iterations per
    // substep. Measured (`teletwin bench physics`): the multibody's mass matrix and
    // constraint Jacobians are rebuilt every substep and cost most of a step, while each
    // velocity iteration costs little; one substep of 6 iterations holds a carried cube
    // better (creep 0.16 mm/s) than rapier's default 4 × 1 or the former 2 × 2, in less time.
    world.integration_parameters.num_solver_iterations = scene.physics.substeps;
    world.integration_parameters.num_internal_pgs_iterations = scene.physics.pgs_iterations;
    // Contact recycling keeps a pair's contact points while the two shapes moved less than
    // a recycle distance relative to each other: for a held cube that is always, and the
    // stale points let it creep (1.7 mm/s in the swing test, 0.47 mm/s without recycling,
    // other settings equal).
    world.integration_parameters.contact_recycling = scene.physics.contact_recycling;

    world
}

/// The table: a fixed box whose top face is at `top_z`.
fn insert_table(world: &mut PhysicsWorld, scene: &Scene) {
    let t = &scene.table;
    world.insert_collider(
        ColliderBuilder::cuboid(
            t.size_m[0] as f32 / 2.0,
            t.size_m[1] as f32 / 2.0,
            t.size_m[2] as f32 / 2.0,
        )
        .translation(Vec3::new(
            t.centre_xy_m[0] as f32,
            t.centre_xy_m[1] as f32,
            (t.top_z_m - t.size_m[2] / 2.0) as f32,
        ))
        .friction(t.friction as f32),
        None,
    );
}

/// The arm's servoed joints, the gripper's, the home coordinates of every joint (mimics
/// resolved) and the finger links with their sides ([`super::gripper::finger_sides`]).
struct ArmJoints {
    arm_joints: Vec<usize>,
    gripper: usize,
    home: Vec<f64>,
    finger_links: Vec<(usize, usize)>,
}

fn arm_joints(scene: &Scene, model: &Model) -> Result<ArmJoints, PhysicsError> {
    let arm = &scene.arm;
    let find = |name: &str| {
        model
            .joint(name)
            .filter(|&j| {
                matches!(
                    model.joints[j].kind,
                    JointKind::Revolute | JointKind::Prismatic | JointKind::Continuous
                )
            })
            .ok_or_else(|| PhysicsError::NoSuchJoint(name.to_string()))
    };
    let arm_joints = arm
        .joints
        .iter()
        .map(|name| find(name))
        .collect::<Result<Vec<_>, _>>()?;
    let gripper = find(&arm.gripper_joint)?;
    let mut home = vec![0.0; model.joints.len()];
    for (k, &j) in arm_joints.iter().enumerate() {
        let (lower, upper) = model.joints[j].limits;
        let h = arm.home_rad[k];
        if h < lower - 1e-9 || h > upper + 1e-9 {
            let margin = 0.1 * (upper - lower);
            let suggest = if !margin.is_finite() {
                h.clamp(lower, upper)
            } else if h < lower {
                lower + margin
            } else {
                upper - margin
            };
            return Err(PhysicsError::HomeOutsideLimits {
                joint: arm.joints[k].clone(),
                home: h,
                lower,
                upper,
                suggest: (suggest * 1e4).round() / 1e4,
            });
        }
        home[j] = h;
    }
    home[gripper] = arm.gripper_open_m;
    let home = model.resolve_mimics(&home);
    let finger_links = super::gripper::finger_sides(model, gripper, &home);
    Ok(ArmJoints {
        arm_joints,
        gripper,
        home,
        finger_links,
    })
}

fn carriers(model: &Model) -> (Vec<usize>, Vec<Isometry3<f64>>) {
    // Links joined by fixed joints ride on one body (their carrier): fewer multibody links,
    // the same physics. `carrier[l]` is the link whose body carries link l, `offset[l]` the
    // pose of l in the carrier's frame.
    let mut carrier: Vec<usize> = (0..model.links.len()).collect();
    let mut offset = vec![Isometry3::identity(); model.links.len()];
    for &ji in &model.order {
        let j = &model.joints[ji];
        if j.kind == JointKind::Fixed {
            carrier[j.child] = carrier[j.parent];
            offset[j.child] = offset[j.parent] * j.origin;
        }
    }
    (carrier, offset)
}

fn carrier_masses(
    model: &Model,
    carrier: &[usize],
    offset: &[Isometry3<f64>],
) -> Vec<Option<MassProperties>> {
    // Mass properties of each carrier: the sum of its links', in its frame.
    let mut mass_of: Vec<Option<MassProperties>> = vec![None; model.links.len()];
    for (li, link) in model.links.iter().enumerate() {
        let (mass, inertia) = if link.mass > 0.0 {
            (link.mass, link.inertia)
        } else {
            // A massless frame link still needs a little mass to be simulated.
            (1e-3, nalgebra::Matrix3::identity() * 1e-7)
        };
        let r = link.inertial_pose.rotation.to_rotation_matrix();
        let i_link = r.matrix() * inertia * r.matrix().transpose();
        let mut cols = [Vec3::ZERO; 3];
        for (c, col) in cols.iter_mut().enumerate() {
            *col = Vec3::new(
                i_link[(0, c)] as f32,
                i_link[(1, c)] as f32,
                i_link[(2, c)] as f32,
            );
        }
        let mprops = MassProperties::with_inertia_matrix(
            v3(link.inertial_pose.translation.vector),
            mass as f32,
            Mat3::from_cols(cols[0], cols[1], cols[2]),
        )
        .transform_by(&to_pose(&offset[li]));
        let c = carrier[li];
        mass_of[c] = Some(match mass_of[c] {
            Some(m) => m + mprops,
            None => mprops,
        });
    }
    mass_of
}

/// One body per carrier at its home pose (`base` times the link's pose): the root fixed, the
/// others dynamic, each with its carried mass.
fn insert_bodies(
    world: &mut PhysicsWorld,
    model: &Model,
    base: &Isometry3<f64>,
    poses: &[Isometry3<f64>],
    carrier: &[usize],
    mass_of: &[Option<MassProperties>],
) -> Vec<RigidBodyHandle> {
    let mut bodies = vec![RigidBodyHandle::invalid(); model.links.len()];
    for li in 0..model.links.len() {
        if carrier[li] != li {
            continue;
        }
        let builder = if li == model.root {
            RigidBodyBuilder::fixed()
        } else {
            RigidBodyBuilder::dynamic()
        };
        let mut b = builder.pose(to_pose(&(base * poses[li]))).can_sleep(false);
        if let Some(m) = mass_of[li] {
            b = b.additional_mass_properties(m);
        }
        bodies[li] = world.insert_body(b.build());
    }
    bodies
}

/// Every link's collision shapes on its carrier's body; the fingers' get `finger_friction`.
/// Returns the fingers' colliders, each with its side.
fn insert_link_colliders(
    world: &mut PhysicsWorld,
    model: &Model,
    finger_friction: f64,
    (bodies, carrier, offset): (&[RigidBodyHandle], &[usize], &[Isometry3<f64>]),
    finger_links: &[(usize, usize)],
) -> Result<Vec<(ColliderHandle, usize)>, PhysicsError> {
    let mut fingers = Vec::new();
    for (li, link) in model.links.iter().enumerate() {
        let body = bodies[carrier[li]];
        for c in &link.collisions {
            let (shape, local) = rapier_shape(c).map_err(|source| PhysicsError::MeshCollision {
                link: link.name.clone(),
                source,
            })?;
            let builder = ColliderBuilder::new(shape);
            let side = finger_links.iter().find(|f| f.0 == li).map(|f| f.1);
            let friction = if side.is_some() { finger_friction } else { 0.5 };
            let h = world.insert_collider(
                builder
                    .position(to_pose(&(offset[li] * local)))
                    .density(0.0)
                    .friction(friction as f32),
                Some(body),
            );
            if let Some(side) = side {
                fingers.push((h, side));
            }
        }
    }

    Ok(fingers)
}

/// The multibody's joints, root outwards (fixed joints are carried, not jointed).
fn insert_joints(
    world: &mut PhysicsWorld,
    model: &Model,
    bodies: &[RigidBodyHandle],
    carrier: &[usize],
    offset: &[Isometry3<f64>],
) -> Result<Vec<Option<MultibodyJointHandle>>, PhysicsError> {
    let mut handles = vec![None; model.joints.len()];
    for &ji in &model.order {
        let j = &model.joints[ji];
        let (mask, axis) = match j.kind {
            JointKind::Revolute | JointKind::Continuous => {
                (JointAxesMask::LOCKED_REVOLUTE_AXES, JointAxis::AngX)
            }
            JointKind::Prismatic => (JointAxesMask::LOCKED_PRISMATIC_AXES, JointAxis::LinX),
            JointKind::Fixed => continue,
        };
        let axis_frame = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::rotation_between(&nalgebra::Vector3::x(), &j.axis).unwrap_or_else(
                || {
                    // The axis is −x: a half turn about z.
                    UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::PI)
                },
            ),
        );
        let mut b = GenericJointBuilder::new(mask)
            .local_frame1(to_pose(&(offset[j.parent] * j.origin * axis_frame)))
            .local_frame2(to_pose(&axis_frame))
            .contacts_enabled(false);
        if matches!(j.kind, JointKind::Revolute | JointKind::Prismatic)
            && j.limits.0.is_finite()
            && j.limits.1.is_finite()
        {
            b = b.limits(axis, [j.limits.0 as f32, j.limits.1 as f32]);
        }
        let h = world
            .insert_multibody_joint(bodies[carrier[j.parent]], bodies[j.child], b.build())
            .ok_or_else(|| PhysicsError::Insert(j.name.clone()))?;
        handles[ji] = Some(h);
    }

    Ok(handles)
}

/// Start at the home pose: set the joint coordinates, then place the bodies.
fn place_at_home(
    world: &mut PhysicsWorld,
    model: &Model,
    handles: &[Option<MultibodyJointHandle>],
    home: &[f64],
) {
    for &ji in &model.order {
        let Some(h) = handles[ji] else { continue };
        let j = &model.joints[ji];
        if j.kind == JointKind::Fixed || home[ji] == 0.0 {
            continue;
        }
        if let Some((mb, link)) = world.multibody_joints.get_mut(h) {
            if let Some(l) = mb.link_mut(link) {
                l.joint.apply_displacement(&[home[ji] as f32]);
            }
        }
    }
    if let Some(h) = handles.iter().flatten().next() {
        if let Some((mb, _)) = world.multibody_joints.get_mut(*h) {
            mb.set_self_contacts_enabled(false);
            mb.forward_kinematics(&world.bodies, true);
            mb.update_rigid_bodies(&mut world.bodies, true);
        }
    }
}

/// Mimic joints: couple their coordinate to the driver's.
fn couple_mimics(
    world: &mut PhysicsWorld,
    model: &Model,
    handles: &[Option<MultibodyJointHandle>],
) {
    for (ji, j) in model.joints.iter().enumerate() {
        let Some((driver, mult, offset)) = j.mimic else {
            continue;
        };
        let (Some(h1), Some(h2)) = (handles[driver], handles[ji]) else {
            continue;
        };
        let axis_of = |k: JointKind| if k == JointKind::Prismatic { 0 } else { 3 };
        let (l1, l2) = match (
            world.multibody_joints.get(h1),
            world.multibody_joints.get(h2),
        ) {
            (Some((_, a)), Some((_, b))) => (a, b),
            _ => continue,
        };
        if let Some((mb, _)) = world.multibody_joints.get_mut(h2) {
            mb.add_dof_coupling(MultibodyDofCoupling {
                link1: l1,
                dof1: 0,
                axis1: axis_of(model.joints[driver].kind),
                link2: l2,
                dof2: 0,
                axis2: axis_of(j.kind),
                coeff: mult as f32,
                offset: offset as f32,
            });
        }
    }
}

/// The arm's servos (in the scene's order), then the gripper's.
fn servos(
    model: &Model,
    arm: &super::scene::Arm,
    arm_joints: &[usize],
    gripper: usize,
    handles: &[Option<MultibodyJointHandle>],
) -> Result<Vec<Servo>, PhysicsError> {
    let mut servos = Vec::new();
    for (k, &ji) in arm_joints.iter().enumerate() {
        servos.push((
            ji,
            arm.servo_stiffness[k],
            arm.servo_damping[k],
            arm.home_rad[k],
        ));
    }
    servos.push((
        gripper,
        arm.gripper_stiffness,
        arm.gripper_damping,
        arm.gripper_open_m,
    ));
    servos
        .into_iter()
        .map(|(ji, k, d, target)| {
            let j = &model.joints[ji];
            Ok(Servo {
                joint: ji,
                handle: handles[ji].ok_or_else(|| PhysicsError::Insert(j.name.clone()))?,
                axis: if j.kind == JointKind::Prismatic {
                    JointAxis::LinX
                } else {
                    JointAxis::AngX
                },
                stiffness: k,
                damping: d,
                max_effort: if j.effort > 0.0 {
                    j.effort
                } else {
                    f64::INFINITY
                },
                target,
                feed_forward: 0.0,
            })
        })
        .collect::<Result<_, PhysicsError>>()
}

/// What gravity compensation needs for the arm's servos: the links each one carries.
fn gravity_compensation(model: &Model, arm_joints: &[usize]) -> GravityCompensation {
    let mut links: Vec<(usize, f64, nalgebra::Vector3<f64>)> = Vec::new();
    let servos = arm_joints
        .iter()
        .map(|&ji| {
            let child = model.joints[ji].child;
            let mut carried = Vec::new();
            let mut stack = vec![child];
            while let Some(l) = stack.pop() {
                let at = links.iter().position(|c| c.0 == l).unwrap_or_else(|| {
                    let link = &model.links[l];
                    let mass = if link.mass > 0.0 { link.mass } else { 1e-3 };
                    links.push((l, mass, link.inertial_pose.translation.vector));
                    links.len() - 1
                });
                carried.push(at);
                stack.extend(
                    model
                        .joints
                        .iter()
                        .filter(|j| j.parent == l)
                        .map(|j| j.child),
                );
            }
            (child, carried)
        })
        .collect();
    GravityCompensation {
        centres: vec![nalgebra::Vector3::zeros(); links.len()],
        links,
        servos,
    }
}

/// The pick object, on the table at its start pose.
fn insert_object(world: &mut PhysicsWorld, scene: &Scene) -> (RigidBodyHandle, ColliderHandle) {
    let o = &scene.object;
    let half = [o.size_m[0] / 2.0, o.size_m[1] / 2.0, o.size_m[2] / 2.0];
    let object = world.insert_body(
        RigidBodyBuilder::dynamic()
            .pose(to_pose(&Isometry3::from_parts(
                Translation3::new(o.start_m[0], o.start_m[1], o.start_m[2] + half[2]),
                UnitQuaternion::from_euler_angles(0.0, 0.0, o.start_yaw_rad),
            )))
            .can_sleep(false)
            .build(),
    );
    let volume = o.size_m[0] * o.size_m[1] * o.size_m[2];
    let object_collider = world.insert_collider(
        ColliderBuilder::cuboid(half[0] as f32, half[1] as f32, half[2] as f32)
            .density((o.mass_kg / volume) as f32)
            .friction(o.friction as f32),
        Some(object),
    );

    (object, object_collider)
}
