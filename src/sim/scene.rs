//! Scenes: the table, the pick object, the place target, the arm's base and home pose, the camera,
//! lights and the background of the video path, and the mapping from Omni joint angles to arm
//! joint targets. Read from TOML; unknown keys are errors, and every error names its key path.

use std::path::{Path, PathBuf};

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
    /// Home pose of the three arm joints (base yaw, shoulder, elbow), radians.
    pub home_rad: [f64; 3],
    /// The actuated joints, in the order of the Omni's three joints.
    pub joints: [String; 3],
    /// The gripper's driving joint (the other finger mimics it).
    pub gripper_joint: String,
    /// Gripper opening per finger when open and when closed (targets), metres.
    pub gripper_open_m: f64,
    /// Closed target per finger, metres (below the object's half width, so the fingers squeeze).
    pub gripper_closed_m: f64,
    /// PD gains of the arm joints' position servos: stiffness N·m/rad, damping N·m·s/rad.
    pub servo_stiffness: [f64; 3],
    /// Damping of the arm servos, N·m·s/rad.
    pub servo_damping: [f64; 3],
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

/// How Omni joint angles become arm joint targets: target = offset + sign·scale·θ, clamped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// Vertical field of view, degrees.
    pub fov_y_deg: f64,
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
/// (`teletwin bench physics`, README "The physics twin"): one substep of 6 velocity iterations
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
    /// Omni → arm mapping.
    pub mapping: Mapping,
    /// The camera.
    pub camera: Camera,
    /// Lights.
    pub lights: Vec<Light>,
    /// The background of the video.
    pub background: Background,
    /// Physics engine settings (default: see [`Physics`]).
    #[serde(default)]
    pub physics: Physics,
    /// Folder of the scene file, for relative paths (not read from the file).
    #[serde(skip)]
    pub dir: PathBuf,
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
            SceneError::Key {
                origin: origin.to_string(),
                key: if key == "." {
                    "(top level)".into()
                } else {
                    key
                },
                message: inner.message().to_string(),
            }
        })?;
        scene.validate(origin)?;
        Ok(scene)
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
                .map(|p| self.dir.join(p))
                .collect(),
            inertia: self.physics.inertia,
            ..super::urdf::LoadOptions::from_env()
        }
    }

    /// The arm's model, read with [`Scene::urdf_options`].
    pub fn model(&self) -> Result<super::urdf::Model, super::urdf::UrdfError> {
        super::urdf::Model::load(&self.urdf_path(), &self.urdf_options())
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
        positive3("table.size_m", &self.table.size_m)?;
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
        if self.camera.width == 0
            || self.camera.height == 0
            || !(self.camera.fov_y_deg > 0.0 && self.camera.fov_y_deg < 180.0)
        {
            return Err(bad(
                "camera",
                "width and height must be > 0 and fov_y_deg in (0, 180)".into(),
            ));
        }
        for i in 0..3 {
            if self.mapping.min_rad[i] > self.mapping.max_rad[i] {
                return Err(bad("mapping.min_rad", format!("joint {i}: min above max")));
            }
            let gain = self.mapping.sign[i] * self.mapping.scale[i];
            if !(gain.is_finite() && gain != 0.0) {
                return Err(bad(
                    "mapping.scale",
                    format!("joint {i}: sign × scale must be non-zero (got {gain})"),
                ));
            }
        }
        Ok(())
    }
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
    fn default_scene_loads() {
        let s = Scene::parse_str(&default_scene(), "pick_place.toml").unwrap();
        assert_eq!((s.camera.width, s.camera.height), (640, 480));
    }

    #[test]
    fn omni_angles_map_to_clamped_arm_targets() {
        let s = Scene::parse_str(&default_scene(), "pick_place.toml").unwrap();
        let m = &s.mapping;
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
}
