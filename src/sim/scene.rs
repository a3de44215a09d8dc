//! Scenes: the table, the pick object, the place target, the arm's base and home pose, the camera,
//! lights and the background of the video path, and how the Omni drives the arm: its joint
//! angles onto three arm joints (`[mapping]`, the thesis's arm) or its stylus position onto an
//! end-effector by inverse kinematics (`[cartesian]`, any arm; [`super::drive`]). Read from TOML;
//! unknown keys are errors, and every error names its key path.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// Errors of scene loading.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SceneError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A key is unknown, missing or of the wrong type.
    #[error("{origin}: at `{key}`: {message}")]
    Key {
        /// The file.
        origin: String,
        /// The key path, e.g. `object.size_m`.
        key: String,
        /// What is wrong.
        message: String,
    },
}

/// The magnitudes a scene's non-zero numbers may have (metres, kilograms, radians, gains: well
/// inside what the twin's f32 represents).
pub const NUMBER_RANGE: (f64, f64) = (1e-9, 1e6);

/// The narrowest vertical field of view a scene's camera may have, degrees.
pub const MIN_FOV_DEG: f64 = 1.0;
/// The widest, degrees.
pub const MAX_FOV_DEG: f64 = 179.0;

/// The table: a fixed box whose top face is at z = `top_z_m`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Table {
    /// Full size (x, y, z), metres.
    pub size_m: [f64; 3],
    /// Height of the top face, metres (the arm's base stands on it).
    pub top_z_m: f64,
    /// Centre of the top face in x, y, metres.
    pub centre_xy_m: [f64; 2],
    /// Coulomb friction coefficient.
    pub friction: f64,
}

/// The pick object: a box resting on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    /// Full size (x, y, z), metres.
    pub size_m: [f64; 3],
    /// Mass, kg.
    pub mass_kg: f64,
    /// Coulomb friction coefficient.
    pub friction: f64,
    /// Centre of its bottom face at the start, metres (z is usually the table top).
    pub start_m: [f64; 3],
    /// Rotation about z at the start, radians.
    #[serde(default)]
    pub start_yaw_rad: f64,
}

/// The fixed place target: a rectangle on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    /// Centre, metres (x, y).
    pub centre_xy_m: [f64; 2],
    /// Full size (x, y), metres: the object's centre must come to rest inside.
    pub size_xy_m: [f64; 2],
}

/// The arm: its URDF, where its base stands, its home pose and its servos.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    /// The URDF, relative to the scene file.
    pub urdf: PathBuf,
    /// Base position, metres.
    pub base_m: [f64; 3],
    /// Base rotation about z, radians.
    #[serde(default)]
    pub base_yaw_rad: f64,
    /// Home pose of the arm joints (in the order of `joints`), radians.
    pub home_rad: Vec<f64>,
    /// The servoed arm joints: with a `[mapping]` exactly three, in the order of the Omni's
    /// three joints; with `[cartesian]` the chain's joints, any number.
    pub joints: Vec<String>,
    /// The gripper's driving joint (the other finger mimics it).
    pub gripper_joint: String,
    /// The gripper joint's target when open, in the joint's own unit: metres per finger for a
    /// prismatic finger, radians for a revolute one (the `_m` of the key's name is the
    /// prismatic case's; `gripper_open` says the same without it).
    #[serde(alias = "gripper_open")]
    pub gripper_open_m: f64,
    /// The target when closed, in the joint's own unit (for a parallel jaw below the object's
    /// half width, so the fingers squeeze); `gripper_closed` says the same.
    #[serde(alias = "gripper_closed")]
    pub gripper_closed_m: f64,
    /// Joints driven with the gripper that the URDF does not couple to it (a second finger
    /// without a `<mimic>`, the fingers of a hand with several actuated joints, finger tips):
    /// `name = [multiplier, offset]`, as a URDF `<mimic>` would say it (q = multiplier ·
    /// q_gripper + offset, in each joint's own unit); a multiplier of 0 holds a joint at its
    /// offset (a tip kept straight). `teletwin robot init` writes them.
    #[serde(default)]
    pub gripper_mimic: std::collections::BTreeMap<String, [f64; 2]>,
    /// A simple parallel-jaw gripper fixed to a link, for an arm whose URDF has none
    /// ([`super::gripper::attach_parallel_jaw`]; its driving joint is
    /// `attached_finger_left_joint`).
    #[serde(default)]
    pub attached_gripper: Option<AttachedGripper>,
    /// PD gains of the arm joints' position servos (one per joint): stiffness N·m/rad.
    pub servo_stiffness: Vec<f64>,
    /// Damping of the arm servos (one per joint), N·m·s/rad.
    pub servo_damping: Vec<f64>,
    /// Whether the servos hold the arm's own weight by a feed-forward torque computed from the
    /// URDF's masses each step, as an industrial arm's controller does (default: false, the
    /// thesis's arm is light enough for its PD servos alone).
    #[serde(default)]
    pub gravity_compensation: bool,
    /// A payload on the hand the model does not know of, kg (default none): a point mass at
    /// the origin of the link that carries the gripper, simulated but left out of the gravity
    /// compensation ([`crate::sim::reality`] sets it on the remote's twin).
    #[serde(default)]
    pub payload_kg: f64,
    /// PD gains of the gripper servo: stiffness N/m.
    pub gripper_stiffness: f64,
    /// Damping of the gripper servo, N·s/m.
    pub gripper_damping: f64,
    /// Friction coefficient of the finger pads.
    pub finger_friction: f64,
    /// Folders where the URDF's `package://` meshes are looked for first (packages, or folders
    /// holding packages), relative to the scene file; then `ROS_PACKAGE_PATH`,
    /// `AMENT_PREFIX_PATH` and the URDF's own surroundings ([`super::urdf::mesh_candidates`]).
    #[serde(default)]
    pub package_paths: Vec<PathBuf>,
}

/// Where `[arm.attached_gripper]` fixes the gripper.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttachedGripper {
    /// The link it is fixed to.
    pub link: String,
    /// Its palm's origin in the link's frame, metres.
    pub xyz_m: [f64; 3],
    /// Its rotation in the link's frame (roll, pitch, yaw as a URDF origin's), radians; the
    /// gripper's +z is its approach.
    #[serde(default)]
    pub rpy_rad: [f64; 3],
}

impl AttachedGripper {
    /// Its pose in the link's frame.
    pub fn pose(&self) -> Isometry3<f64> {
        let [x, y, z] = self.xyz_m;
        let [r, p, w] = self.rpy_rad;
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, w),
        )
    }
}

impl Arm {
    /// The home pose of the first three arm joints (those a joint `[mapping]` drives).
    pub fn home3(&self) -> [f64; 3] {
        std::array::from_fn(|i| self.home_rad.get(i).copied().unwrap_or(0.0))
    }
}

/// How Omni joint angles become arm joint targets: target = offset + sign·scale·θ, clamped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mapping {
    /// Offset per joint, radians.
    pub offset_rad: [f64; 3],
    /// Sign per joint (+1 or −1).
    pub sign: [f64; 3],
    /// Scale per joint.
    pub scale: [f64; 3],
    /// Lower limits of the targets, radians.
    pub min_rad: [f64; 3],
    /// Upper limits of the targets, radians.
    pub max_rad: [f64; 3],
}

impl Mapping {
    /// The mapping that leaves the angles as they are (within ±2π): the operator's view of an arm
    /// driven by its stylus position, where the task is planned in the hand's own angles.
    pub fn identity() -> Self {
        let r = 2.0 * std::f64::consts::PI;
        Mapping {
            offset_rad: [0.0; 3],
            sign: [1.0; 3],
            scale: [1.0; 3],
            min_rad: [-r; 3],
            max_rad: [r; 3],
        }
    }

    /// The Omni joint angles whose (unclamped) mapping gives the arm joint angles `arm`: the
    /// inverse of [`Mapping::targets`] within the limits.
    pub fn hand_for(&self, arm: &[f64; 3]) -> [f64; 3] {
        let mut h = [0.0; 3];
        for i in 0..3 {
            h[i] = (arm[i] - self.offset_rad[i]) / (self.sign[i] * self.scale[i]);
        }
        h
    }

    /// Arm joint targets for HDAPI Omni joint angles.
    pub fn targets(&self, omni: &[f64; 3]) -> [f64; 3] {
        let mut t = [0.0; 3];
        for i in 0..3 {
            t[i] = (self.offset_rad[i] + self.sign[i] * self.scale[i] * omni[i])
                .clamp(self.min_rad[i], self.max_rad[i]);
        }
        t
    }
}

/// The stylus position mapped onto an end-effector (see [`super::drive`]): the end-effector's
/// point goes to `centre_m + scale · R · p`, p the stylus position in the Omni's frame (x right,
/// y up, z toward the user; [`crate::filters::omni::forward_kinematics`]) and R the rotation
/// `stylus_axes` names; its orientation is held at the home pose's (unless `hold_orientation` is
/// false). The arm joints follow by
/// damped least-squares IK on the URDF each control, warm-started from the last solution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Cartesian {
    /// The end-effector link.
    pub link: String,
    /// The point driven, in the link's frame, metres (default: its origin).
    #[serde(default)]
    pub point_m: [f64; 3],
    /// Metres of end-effector motion per metre of stylus motion.
    pub scale: f64,
    /// Where the stylus's home position (all Omni angles 0) puts the point, world metres
    /// (default: where the point is at the arm's home pose).
    #[serde(default)]
    pub centre_m: Option<[f64; 3]>,
    /// The world axis each of the Omni's x, y, z moves along, as `"x"`, `"-y"`, … (default:
    /// `["y", "z", "x"]`: an operator facing the arm from +x, the stylus's up is the world's up).
    #[serde(default = "default_stylus_axes")]
    pub stylus_axes: [String; 3],
    /// The pose the redundancy is resolved toward, one angle per arm joint (default: home).
    #[serde(default)]
    pub rest_rad: Option<Vec<f64>>,
    /// A box the commanded point is kept in, world metres: `[[x_min, y_min, z_min], [x_max,
    /// y_max, z_max]]` (default: none). As the joint mapping's `min_rad`/`max_rad` keep the arm
    /// joints in range, this keeps a hand (or a predictor's overshoot) from commanding the
    /// end-effector into the table.
    #[serde(default)]
    pub bounds_m: Option<[[f64; 3]; 2]>,
    /// Whether the IK holds the link's home orientation (default: true); false for an arm with
    /// too few joints to place and orient its hand at once (position only).
    #[serde(default = "default_true")]
    pub hold_orientation: bool,
    /// Whether the stylus's gimbal turns the end-effector (default: false): the held orientation
    /// is turned by the stylus's rotation through its three gimbal angles at the Omni's home
    /// pose (about the Omni's −y, −x and z axes in turn, `robots/omni.urdf`'s gimbal1–3),
    /// carried into the world by the same axes as the position (`stylus_axes`).
    #[serde(default)]
    pub wrist_from_gimbal: bool,
    /// IK iterations per control at most (default: 8; each control warm-starts from the last).
    #[serde(default = "default_ik_iterations")]
    pub ik_iterations: usize,
}

fn default_stylus_axes() -> [String; 3] {
    ["y".into(), "z".into(), "x".into()]
}

fn default_true() -> bool {
    true
}

fn default_ik_iterations() -> usize {
    8
}

impl Cartesian {
    /// The rotation from the Omni's frame to the world's that `stylus_axes` names, or why it
    /// names none (each world axis exactly once, with an optional sign).
    pub fn rotation(&self) -> Result<nalgebra::Matrix3<f64>, crate::text::Invalid> {
        let bad = |rule: String| crate::text::Invalid::new("cartesian.stylus_axes", rule);
        let mut r = nalgebra::Matrix3::zeros();
        let mut used = [false; 3];
        for (col, name) in self.stylus_axes.iter().enumerate() {
            let (sign, axis) = match name.strip_prefix('-') {
                Some(a) => (-1.0, a),
                None => (1.0, name.strip_prefix('+').unwrap_or(name)),
            };
            let row = match axis {
                "x" => 0,
                "y" => 1,
                "z" => 2,
                _ => {
                    return Err(bad(format!(
                        "must name axes x, y, z, -x, -y or -z (got `{}`)",
                        crate::text::excerpt(name)
                    )))
                }
            };
            if used[row] {
                return Err(bad(format!(
                    "must name each world axis once (it names {axis} twice)"
                )));
            }
            used[row] = true;
            r[(row, col)] = sign;
        }
        Ok(r)
    }
}

/// The camera of the video path.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// Eye position, metres.
    pub eye_m: [f64; 3],
    /// Point looked at, metres.
    pub look_at_m: [f64; 3],
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Vertical field of view, degrees (with a mount, the view's: the frames are rendered its
    /// margin wider).
    pub fov_y_deg: f64,
    /// A pan-tilt mount that turns the camera where the operator's head looks (the head-tracked
    /// view, [`crate::vr::view`]); none: the camera is fixed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mount: Option<crate::vr::view::MountConfig>,
}

impl Camera {
    /// The frames' fields: the view's, and the rendered one (its mount's margin wider; without a
    /// mount the same).
    pub fn fields(&self) -> crate::vr::view::Fields {
        let margin = self.mount.map(|m| m.margin_deg).unwrap_or(0.0);
        crate::vr::view::Fields::new(self.fov_y_deg, margin, self.width, self.height)
    }
}

/// A directional light.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Light {
    /// Direction the light travels.
    pub direction: [f64; 3],
    /// Intensity, 0..1.
    pub intensity: f64,
}

/// Where the video background comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Background {
    /// An image or video file (relative to the scene file), or `camera:N` for a camera index.
    pub source: String,
}

/// Settings of the physics engine. The defaults were chosen by measurement
/// (`teletwin bench physics`, the guide, "The physics twin"): one substep of 6 velocity iterations
/// per 1 ms step, and no contact recycling.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Physics {
    /// Solver substeps per 1 ms step (default: 1).
    #[serde(default = "default_substeps")]
    pub substeps: usize,
    /// Velocity (PGS) iterations per substep (default: 6).
    #[serde(default = "default_pgs_iterations")]
    pub pgs_iterations: usize,
    /// Whether rapier may keep a contact pair's points while the two shapes moved less than its
    /// recycle distance relative to each other (default: false). A held object barely moves
    /// in the fingers, so with recycling its contact points go stale and it creeps.
    #[serde(default)]
    pub contact_recycling: bool,
    /// What to do with a URDF inertia off the triangle inequality or not positive definite:
    /// `strict` refuses it (default), `balance` sets its principal moments to their mean,
    /// `from-geometry` takes the inertia of the link's collision shapes; each change noted.
    #[serde(default)]
    pub inertia: super::urdf::InertiaRepair,
}

fn default_substeps() -> usize {
    1
}

fn default_pgs_iterations() -> usize {
    6
}

impl Default for Physics {
    fn default() -> Self {
        Physics {
            substeps: default_substeps(),
            pgs_iterations: default_pgs_iterations(),
            contact_recycling: false,
            inertia: super::urdf::InertiaRepair::Strict,
        }
    }
}

impl Physics {
    /// The solver settings used before they were chosen by measurement (2 substeps of 2
    /// velocity iterations, contact recycling on): kept so that the benchmark can measure both
    /// side by side.
    pub fn previous() -> Self {
        Physics {
            substeps: 2,
            pgs_iterations: 2,
            contact_recycling: true,
            ..Physics::default()
        }
    }
}

/// A whole scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// The table.
    pub table: Table,
    /// The pick object.
    pub object: Object,
    /// The place target.
    pub target: Target,
    /// The arm.
    pub arm: Arm,
    /// Omni joints → three arm joints (the thesis's arm); exactly one of this and `cartesian`.
    #[serde(default)]
    pub mapping: Option<Mapping>,
    /// Omni stylus position → end-effector by IK (any arm).
    #[serde(default)]
    pub cartesian: Option<Cartesian>,
    /// The camera.
    pub camera: Camera,
    /// Lights.
    pub lights: Vec<Light>,
    /// The background of the video.
    pub background: Background,
    /// Physics engine settings (default: see [`Physics`]).
    #[serde(default)]
    pub physics: Physics,
    /// How the remote differs from this scene's model (`[reality]`, the bounds of
    /// [`crate::sim::reality::Reality`]), chosen with `--reality scene`; read and checked by
    /// [`crate::sim::reality::Reality::named_in`].
    #[serde(default)]
    pub reality: Option<toml::Table>,
    /// The ROS 2 names of the arm's topics, when it is a ROS 2 robot (each left out: ROS 2's
    /// usual name; a command-line flag overrides it).
    #[serde(default)]
    pub ros2: Ros2Names,
    /// Folder of the scene file, for relative paths (not read from the file).
    #[serde(skip)]
    pub dir: PathBuf,
}

/// The `[ros2]` table: what a ROS 2 arm's topics are called (see `teletwin remote --help`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2Names {
    /// The DDS domain (`ROS_DOMAIN_ID` when left out).
    pub domain: Option<u16>,
    /// The namespace of the robot's topics.
    pub namespace: Option<String>,
    /// The arm's forward position controller (commands on `<controller>/commands`).
    pub controller: Option<String>,
    /// The gripper's position controller.
    pub gripper_controller: Option<String>,
    /// The joint state topic.
    pub joint_states: Option<String>,
    /// The camera's raw topic (JPEG on `<topic>/compressed`).
    pub camera: Option<String>,
    /// The contact signal's topic.
    pub contact: Option<String>,
    /// The object pose's topic.
    pub object_pose: Option<String>,
}

impl Scene {
    /// Read a scene file.
    pub fn from_file(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut s = Self::parse_str(&text, &path.display().to_string())?;
        s.dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Ok(s)
    }

    /// Parse a scene document; `origin` names it in errors.
    pub fn parse_str(text: &str, origin: &str) -> Result<Self, SceneError> {
        let de = toml::Deserializer::new(text);
        let scene: Scene = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let inner = e.into_inner();
            let mut message = crate::text::bounded(inner.message());
            if key == "arm" && message.contains("`gripper_joint`") {
                // The task grasps: an arm without a gripper cannot do it as it is.
                message.push_str(
                    ": the task needs a gripper; name the URDF's gripper joint \
                     (`teletwin robot check URDF` says which it detects), or add a gripper to an \
                     arm without one",
                );
            }
            SceneError::Key {
                origin: origin.to_string(),
                key: if key == "." {
                    "(top level)".into()
                } else {
                    key
                },
                message,
            }
        })?;
        scene.validate(origin)?;
        Ok(scene)
    }

    /// Every number of the scene, by its key (`object.start_m[1]`): the first that is not
    /// finite or whose magnitude is outside [`NUMBER_RANGE`] (zero aside), if one is. The twin
    /// runs in f32: a number outside the range would turn into zero or infinity there.
    fn first_out_of_range(&self) -> Option<(String, f64)> {
        fn walk(v: &toml::Value, key: &str) -> Option<(String, f64)> {
            let (lo, hi) = NUMBER_RANGE;
            match v {
                toml::Value::Float(x)
                    if !(x.is_finite() && (*x == 0.0 || (lo..=hi).contains(&x.abs()))) =>
                {
                    Some((key.to_string(), *x))
                }
                toml::Value::Integer(i) if (*i as f64).abs() > hi => {
                    Some((key.to_string(), *i as f64))
                }
                toml::Value::Array(a) => a
                    .iter()
                    .enumerate()
                    .find_map(|(i, x)| walk(x, &format!("{key}[{i}]"))),
                toml::Value::Table(t) => t.iter().find_map(|(k, x)| {
                    let key = if key.is_empty() {
                        k.clone()
                    } else {
                        format!("{key}.{k}")
                    };
                    walk(x, &key)
                }),
                _ => None,
            }
        }
        // A scene is read from TOML and written back as it (tests/scene_values.rs relies on it).
        walk(&toml::Value::try_from(self).ok()?, "")
    }

    /// The map between the hand's angles and the three coordinates the operator plans and
    /// judges the arm in: the joint mapping, or for a Cartesian scene the identity (the operator
    /// plans in the hand's own angles, and the arm is seen as the hand angles that would put the
    /// end-effector where it is; [`super::drive::Drive::view`]).
    pub fn view_mapping(&self) -> Mapping {
        self.mapping.unwrap_or_else(Mapping::identity)
    }

    /// The arm's URDF path, resolved against the scene's folder.
    pub fn urdf_path(&self) -> PathBuf {
        self.dir.join(&self.arm.urdf)
    }

    /// How the arm's URDF is read: the scene's package folders (resolved against its folder)
    /// before the environment's, and its inertia rule.
    pub fn urdf_options(&self) -> super::urdf::LoadOptions {
        super::urdf::LoadOptions {
            package_paths: self
                .arm
                .package_paths
                .iter()
                .map(|p| {
                    // Absolute: the loader would read a relative one against the URDF's folder.
                    let p = self.dir.join(p);
                    std::path::absolute(&p).unwrap_or(p)
                })
                .collect(),
            inertia: self.physics.inertia,
            geometry_inertia: Some(super::shapes::TWIN_INERTIA),
            ..super::urdf::LoadOptions::from_env()
        }
    }

    /// The arm's model, read with [`Scene::urdf_options`], the scene's attached gripper and
    /// `[arm.gripper_mimic]` couplings added.
    pub fn model(&self) -> Result<super::urdf::Model, super::urdf::UrdfError> {
        let mut model = super::urdf::Model::load(&self.urdf_path(), &self.urdf_options())?;
        if let Some(a) = &self.arm.attached_gripper {
            let link = model
                .link(&a.link)
                .ok_or_else(|| super::urdf::UrdfError::AttachTo(a.link.clone()))?;
            super::gripper::attach_parallel_jaw(&mut model, link, a.pose());
        }
        if !self.arm.gripper_mimic.is_empty() {
            // A gripper joint that is not there is the physics' to refuse by name.
            if let Some(driver) = model.joint(&self.arm.gripper_joint) {
                model.couple(driver, &self.arm.gripper_mimic)?;
            }
        }
        Ok(model)
    }

    /// The URDF's movable joints that nothing drives: neither servoed (`[arm] joints`), nor the
    /// gripper (`gripper_joint`), nor mimicking a driven joint. They hang free in the twin (a
    /// second finger without a `<mimic>`, a finger tip): say so, with what to change, before a
    /// trial silently drops the object.
    pub fn free_joints(&self, model: &super::urdf::Model) -> Vec<String> {
        use super::urdf::JointKind;
        let mut driven: Vec<usize> = self
            .arm
            .joints
            .iter()
            .chain(std::iter::once(&self.arm.gripper_joint))
            .filter_map(|n| model.joint(n))
            .collect();
        // Mimics of driven joints are driven, and mimics of those.
        loop {
            let more: Vec<usize> = (0..model.joints.len())
                .filter(|i| !driven.contains(i))
                .filter(|&i| {
                    model.joints[i]
                        .mimic
                        .is_some_and(|(d, _, _)| driven.contains(&d))
                })
                .collect();
            if more.is_empty() {
                break;
            }
            driven.extend(more);
        }
        model
            .joints
            .iter()
            .enumerate()
            .filter(|(i, j)| j.kind != JointKind::Fixed && !driven.contains(i))
            .map(|(_, j)| j.name.clone())
            .collect()
    }

    /// The background's source: a file resolved against the scene's folder, or `camera:N` as
    /// given.
    pub fn background_source(&self) -> String {
        let s = &self.background.source;
        if s.starts_with("camera:") {
            s.clone()
        } else {
            self.dir.join(s).display().to_string()
        }
    }

    fn validate(&self, origin: &str) -> Result<(), SceneError> {
        let bad = |key: &str, message: String| SceneError::Key {
            origin: origin.to_string(),
            key: key.to_string(),
            message,
        };
        let positive3 = |key: &str, v: &[f64; 3]| {
            if v.iter().all(|x| x.is_finite() && *x > 0.0) {
                Ok(())
            } else {
                Err(bad(key, format!("every size must be > 0 (got {v:?})")))
            }
        };
        if let Some((key, x)) = self.first_out_of_range() {
            let (lo, hi) = NUMBER_RANGE;
            return Err(bad(
                &key,
                format!(
                    "must be a finite number, 0 or of magnitude in [{lo:e}, {hi:e}] (got {x:?})"
                ),
            ));
        }
        positive3("table.size_m", &self.table.size_m)?;
        for (key, v) in [
            ("table.size_m", &self.table.size_m),
            ("object.size_m", &self.object.size_m),
        ] {
            if v.iter().any(|x| !(1e-3..=100.0).contains(x)) {
                return Err(bad(
                    key,
                    format!("every size must be in [1 mm, 100 m] (got {v:?})"),
                ));
            }
        }
        positive3("object.size_m", &self.object.size_m)?;
        for (key, v) in [
            ("object.mass_kg", self.object.mass_kg),
            ("object.friction", self.object.friction),
            ("table.friction", self.table.friction),
            ("arm.finger_friction", self.arm.finger_friction),
            ("arm.gripper_stiffness", self.arm.gripper_stiffness),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(key, format!("must be > 0 (got {v})")));
            }
        }
        if self
            .target
            .size_xy_m
            .iter()
            .any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err(bad(
                "target.size_xy_m",
                format!("must be > 0 (got {:?})", self.target.size_xy_m),
            ));
        }
        for (key, v) in [
            ("physics.substeps", self.physics.substeps),
            ("physics.pgs_iterations", self.physics.pgs_iterations),
        ] {
            if v == 0 || v > 64 {
                return Err(bad(key, format!("must be in 1..=64 (got {v})")));
            }
        }
        let cam = &self.camera;
        if cam.width == 0 || cam.height == 0 {
            return Err(bad("camera", "width and height must be > 0".into()));
        }
        if !(MIN_FOV_DEG..=MAX_FOV_DEG).contains(&cam.fov_y_deg) {
            return Err(bad(
                "camera.fov_y_deg",
                format!(
                    "must be in [{MIN_FOV_DEG}, {MAX_FOV_DEG}] degrees (got {})",
                    cam.fov_y_deg
                ),
            ));
        }
        let look = nalgebra::Vector3::from(cam.look_at_m) - nalgebra::Vector3::from(cam.eye_m);
        if look.norm() < 1e-3 {
            return Err(bad(
                "camera.look_at_m",
                format!(
                    "must be at least 1 mm from camera.eye_m (both {:?})",
                    cam.eye_m
                ),
            ));
        }
        if let Some(m) = &cam.mount {
            m.validate().map_err(|e| bad(&e.field, e.rule))?;
            if cam.fov_y_deg + 2.0 * m.margin_deg > MAX_FOV_DEG {
                return Err(bad(
                    "camera.mount.margin_deg",
                    format!(
                        "the view's {}° and twice the margin must stay within {MAX_FOV_DEG}°",
                        cam.fov_y_deg
                    ),
                ));
            }
        }
        // The view's up is +z: a camera looking straight up or down has no image orientation.
        if look.normalize().cross(&nalgebra::Vector3::z()).norm() < 1e-6 {
            return Err(bad(
                "camera.look_at_m",
                "the camera looks straight up or down (its image's up is +z)".into(),
            ));
        }
        for (i, l) in self.lights.iter().enumerate() {
            if nalgebra::Vector3::from(l.direction).norm() < 1e-9 {
                return Err(bad(
                    &format!("lights[{i}].direction"),
                    "must not be zero".into(),
                ));
            }
            if !(0.0..=1.0).contains(&l.intensity) {
                return Err(bad(
                    &format!("lights[{i}].intensity"),
                    format!("must be in [0, 1] (got {})", l.intensity),
                ));
            }
        }
        let n = self.arm.joints.len();
        if n == 0 {
            return Err(bad("arm.joints", "names no joint".into()));
        }
        for (key, len) in [
            ("arm.home_rad", self.arm.home_rad.len()),
            ("arm.servo_stiffness", self.arm.servo_stiffness.len()),
            ("arm.servo_damping", self.arm.servo_damping.len()),
        ] {
            if len != n {
                return Err(bad(
                    key,
                    format!("has {len} values for the {n} joints of `arm.joints`"),
                ));
            }
        }
        match (&self.mapping, &self.cartesian) {
            (Some(m), None) => {
                if n != 3 {
                    return Err(bad(
                        "mapping",
                        format!("drives three arm joints, `arm.joints` names {n} (a longer arm needs `[cartesian]`)"),
                    ));
                }
                for i in 0..3 {
                    if m.min_rad[i] > m.max_rad[i] {
                        return Err(bad("mapping.min_rad", format!("joint {i}: min above max")));
                    }
                    let gain = m.sign[i] * m.scale[i];
                    if !(gain.is_finite() && gain != 0.0) {
                        return Err(bad(
                            "mapping.scale",
                            format!("joint {i}: sign × scale must be non-zero (got {gain})"),
                        ));
                    }
                }
            }
            (None, Some(c)) => {
                if !(c.scale.is_finite() && c.scale > 0.0) {
                    return Err(bad("cartesian.scale", format!("must be > 0 (got {})", c.scale)));
                }
                c.rotation().map_err(|e| bad(&e.field, e.rule))?;
                if let Some([lo, hi]) = c.bounds_m {
                    if (0..3).any(|i| !(lo[i].is_finite() && hi[i].is_finite() && lo[i] <= hi[i])) {
                        return Err(bad(
                            "cartesian.bounds_m",
                            format!("must be finite with each minimum ≤ its maximum (got {lo:?}, {hi:?})"),
                        ));
                    }
                }
                if let Some(r) = &c.rest_rad {
                    if r.len() != n {
                        return Err(bad(
                            "cartesian.rest_rad",
                            format!("has {} values for the {n} joints of `arm.joints`", r.len()),
                        ));
                    }
                }
                if c.ik_iterations == 0 || c.ik_iterations > 1000 {
                    return Err(bad(
                        "cartesian.ik_iterations",
                        format!("must be in 1..=1000 (got {})", c.ik_iterations),
                    ));
                }
            }
            (Some(_), Some(_)) => {
                return Err(bad(
                    "(top level)",
                    "`[mapping]` and `[cartesian]` both given: the Omni drives the arm one way".into(),
                ))
            }
            (None, None) => {
                return Err(bad(
                    "(top level)",
                    "neither `[mapping]` (Omni joints → three arm joints) nor `[cartesian]` (stylus → end-effector) given".into(),
                ))
            }
        }
        Ok(())
    }
}

/// World ← arm root: the scene's base position and yaw.
pub fn base_pose(scene: &Scene) -> Isometry3<f64> {
    let arm = &scene.arm;
    Isometry3::from_parts(
        Translation3::new(arm.base_m[0], arm.base_m[1], arm.base_m[2]),
        UnitQuaternion::from_euler_angles(0.0, 0.0, arm.base_yaw_rad),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_scene() -> String {
        std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/scenes/pick_place.toml"
        ))
        .unwrap()
    }

    #[test]
    fn an_arm_without_a_gripper_joint_is_told_what_to_do() {
        let text = default_scene().replace("gripper_joint = \"finger_left_joint\"\n", "");
        let e = Scene::parse_str(&text, "no_gripper.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("gripper_joint") && e.contains("robot check"),
            "{e}"
        );
    }

    #[test]
    fn a_scene_couples_fingers_the_urdf_leaves_free_and_refuses_what_it_cannot() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes");
        let with = |table: &str| {
            let text = default_scene().replace(
                "gripper_joint = \"finger_left_joint\"\n",
                &format!("gripper_joint = \"finger_left_joint\"\n{table}\n"),
            );
            let mut s = Scene::parse_str(&text, "coupled.toml").unwrap();
            s.dir = dir.clone();
            s.model()
        };
        // The right finger mimics the left in the URDF; the scene can say it another way.
        let m = with("gripper_mimic = { \"finger_right_joint\" = [0.5, 0.001] }").unwrap();
        let right = m.joint("finger_right_joint").unwrap();
        let left = m.joint("finger_left_joint").unwrap();
        assert_eq!(m.joints[right].mimic, Some((left, 0.5, 0.001)));
        for (table, says) in [
            (
                "gripper_mimic = { \"finger_rigth_joint\" = [1.0, 0.0] }",
                "no such joint",
            ),
            (
                "gripper_mimic = { \"finger_left_joint\" = [1.0, 0.0] }",
                "the gripper joint itself",
            ),
            ("gripper_mimic = { \"wrist\" = [1.0, 0.0] }", "fixed joint"),
        ] {
            let e = with(table).unwrap_err().to_string();
            assert!(e.contains(says), "{table}: {e}");
        }
    }

    #[test]
    fn the_gripper_positions_can_be_named_without_a_unit() {
        let text = default_scene()
            .replace("gripper_open_m = 0.03", "gripper_open = 0.5")
            .replace("gripper_closed_m = 0.012", "gripper_closed = 0.1");
        let s = Scene::parse_str(&text, "revolute_fingers.toml").unwrap();
        assert_eq!((s.arm.gripper_open_m, s.arm.gripper_closed_m), (0.5, 0.1));
    }

    #[test]
    fn default_scene_loads() {
        let s = Scene::parse_str(&default_scene(), "pick_place.toml").unwrap();
        assert_eq!((s.camera.width, s.camera.height), (640, 480));
    }

    #[test]
    fn omni_angles_map_to_clamped_arm_targets() {
        let s = Scene::parse_str(&default_scene(), "pick_place.toml").unwrap();
        let m = &s.view_mapping();
        let t = m.targets(&[0.1, 0.2, 0.3]);
        for i in 0..3 {
            let want = m.offset_rad[i] + m.sign[i] * m.scale[i] * [0.1, 0.2, 0.3][i];
            assert!((t[i] - want).abs() < 1e-12);
        }
        let t = m.targets(&[100.0, -100.0, 100.0]);
        assert_eq!(
            t,
            [
                m.max_rad[0],
                m.min_rad[1],
                if m.sign[2] < 0.0 {
                    m.min_rad[2]
                } else {
                    m.max_rad[2]
                }
            ]
        );
    }

    #[test]
    fn a_ros2_table_names_the_topics_and_refuses_a_misspelt_key() {
        let s = Scene::parse_str(&default_scene(), "s.toml").unwrap();
        assert_eq!(s.ros2, Ros2Names::default());
        let text = format!(
            "{}\n[ros2]\nnamespace = \"/arm1\"\ncontroller = \"arm_controller\"\n",
            default_scene()
        );
        let s = Scene::parse_str(&text, "s.toml").unwrap();
        assert_eq!(s.ros2.namespace.as_deref(), Some("/arm1"));
        assert_eq!(s.ros2.controller.as_deref(), Some("arm_controller"));
        let e = Scene::parse_str(&format!("{text}controler = \"x\"\n"), "s.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`ros2") && e.contains("controler"), "{e}");
    }

    #[test]
    fn errors_name_the_key_path() {
        let text = default_scene().replace("mass_kg", "mass");
        let e = Scene::parse_str(&text, "s.toml").unwrap_err().to_string();
        assert!(e.starts_with("s.toml: at `object"), "{e}");
        assert!(e.contains("mass"), "{e}");
        let text = default_scene().replace("[camera]", "[camera]\nzoom = 2");
        let e = Scene::parse_str(&text, "s.toml").unwrap_err().to_string();
        assert!(e.contains("`camera") && e.contains("zoom"), "{e}");
        let text = default_scene().replace("mass_kg = 0.05", "mass_kg = -1.0");
        let e = Scene::parse_str(&text, "s.toml").unwrap_err().to_string();
        assert_eq!(e, "s.toml: at `object.mass_kg`: must be > 0 (got -1)");
    }

    #[test]
    fn a_scene_drives_its_arm_one_way_with_as_many_values_as_joints() {
        let text = default_scene();
        let cartesian = "[cartesian]\nlink = \"gripper_base\"\nscale = 2.0\n";
        let e = Scene::parse_str(&format!("{text}\n{cartesian}"), "s.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("both given"), "{e}");
        let only = text.replace("[mapping]", "[unused]");
        let start = only.find("[unused]").unwrap();
        let end = only[start..].find("[camera]").unwrap() + start;
        let none = format!("{}{}", &only[..start], &only[end..]);
        let e = Scene::parse_str(&none, "s.toml").unwrap_err().to_string();
        assert!(e.contains("neither"), "{e}");
        let s = Scene::parse_str(&format!("{none}\n{cartesian}"), "s.toml").unwrap();
        assert_eq!(s.view_mapping(), Mapping::identity());
        let r = s.cartesian.as_ref().unwrap().rotation().unwrap();
        // The default axes: the stylus's x → world y, y → z, z → x.
        assert_eq!(
            r * nalgebra::Vector3::new(1.0, 2.0, 3.0),
            nalgebra::Vector3::new(3.0, 1.0, 2.0)
        );
        let bad = format!("{none}\n{cartesian}stylus_axes = [\"x\", \"-x\", \"z\"]\n");
        let e = Scene::parse_str(&bad, "s.toml").unwrap_err().to_string();
        assert!(
            e.contains("cartesian.stylus_axes") && e.contains("twice"),
            "{e}"
        );
        let short = text.replace("home_rad = [0.0, 0.9, -1.6]", "home_rad = [0.0, 0.9]");
        let e = Scene::parse_str(&short, "s.toml").unwrap_err().to_string();
        assert!(e.contains("arm.home_rad") && e.contains("2 values"), "{e}");
        let four = text
            .replace(
                "joints = [\"base_yaw\", \"shoulder_pitch\", \"elbow_pitch\"]",
                "joints = [\"base_yaw\", \"shoulder_pitch\", \"elbow_pitch\", \"wrist\"]",
            )
            .replace(
                "home_rad = [0.0, 0.9, -1.6]",
                "home_rad = [0.0, 0.9, -1.6, 0.0]",
            )
            .replace(
                "servo_stiffness = [200.0, 400.0, 150.0]",
                "servo_stiffness = [200.0, 400.0, 150.0, 1.0]",
            )
            .replace(
                "servo_damping = [8.0, 12.0, 4.5]",
                "servo_damping = [8.0, 12.0, 4.5, 1.0]",
            );
        let e = Scene::parse_str(&four, "s.toml").unwrap_err().to_string();
        assert!(e.contains("`mapping`") && e.contains("names 4"), "{e}");
    }
}
