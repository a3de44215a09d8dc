//! URDF robot models: parsing (with the `urdf-rs` crate), checking, and forward kinematics.
//!
//! [`Model::from_file`] / [`Model::parse_str`] read a URDF and check what a simulator needs before
//! anything is built from it; every error names the link or joint at fault:
//! - every joint's parent and child link exists, no link has two parent joints, the joints form
//!   a tree with exactly one root link and no cycle;
//! - a link with mass has mass > 0 and a positive-definite inertia that satisfies the triangle
//!   inequality of principal moments; a link of mass 0 is a massless frame (an inertia given with
//!   it is ignored, and [`Model::notes`] says so: a fixed root link of mass 0 is the world, as in
//!   many published URDFs); a negative mass is an error. An inertia off the triangle inequality is
//!   an error that names the fix, unless [`InertiaRepair::Balance`] is asked for: then its
//!   principal moments are set to their mean (MuJoCo's `balanceinertia` does the same), noted;
//! - joints are revolute, continuous, prismatic or fixed (floating, planar and spherical joints are
//!   refused), with a non-zero axis and lower ≤ upper for limited joints;
//! - a mimic joint names an existing joint (one that names none is read as Bullet reads it, the
//!   mimic left out, with a note);
//! - every mesh file exists. Relative paths resolve against the URDF's folder, `file://` paths as
//!   written; `package://PKG/REST` as ROS resolves it ([`resolve_mesh`]): in the configured
//!   package folders, `ROS_PACKAGE_PATH`, `AMENT_PREFIX_PATH` (`share/PKG`), a folder named PKG
//!   beside the URDF or above it, and finally relative to the URDF's folder (pybullet's rule);
//!   a mesh found nowhere is an error listing every place looked in.
//!
//! URDF conventions: a joint's `origin` places the child frame in the parent's, `rpy` is
//! roll-pitch-yaw about fixed x, y, z (R = Rz(yaw)·Ry(pitch)·Rx(roll)); the joint moves the child
//! about (revolute) or along (prismatic) its axis, given in the child frame.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

/// Errors of URDF loading; each names the link or joint at fault.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum UrdfError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The XML is not a URDF robot.
    #[error("{origin}: not a valid URDF: {}", parse_detail(.element.as_deref(), .message))]
    Parse {
        /// The file (or "string").
        origin: String,
        /// Where it goes wrong and why: the element's line and path of tags, when found
        /// ([`super::urdf_check::locate`]).
        element: Option<String>,
        /// The parser's message.
        message: String,
    },
    /// A joint names a link that does not exist.
    #[error("joint `{joint}`: {role} link `{link}` does not exist")]
    MissingLink {
        /// The joint.
        joint: String,
        /// "parent" or "child".
        role: &'static str,
        /// The missing link.
        link: String,
    },
    /// Two joints have the same child link.
    #[error("link `{link}` has two parent joints, `{first}` and `{second}`")]
    TwoParents {
        /// The link.
        link: String,
        /// One joint.
        first: String,
        /// The other.
        second: String,
    },
    /// The joints form a cycle.
    #[error("joint `{joint}` closes a cycle: the links do not form a tree")]
    Cycle {
        /// A joint on the cycle.
        joint: String,
    },
    /// A xacro file (ROS's macro language over URDF), which must be expanded first.
    #[error("{origin} is a xacro file (it uses `{marker}`), not a URDF: expand it first, e.g. `xacro {origin} > robot.urdf` (ROS's xacro, or `pip install xacro`), and give teletwin the .urdf")]
    Xacro {
        /// The file.
        origin: String,
        /// What gave it away.
        marker: String,
    },
    /// A coupling the scene adds (`[arm.gripper_mimic]`) names a joint it cannot couple.
    #[error("the scene's [arm.gripper_mimic] `{joint}`: {why}")]
    Coupling {
        /// The joint named.
        joint: String,
        /// Why it cannot be coupled.
        why: String,
    },
    /// The scene's `[arm.attached_gripper]` names a link the URDF does not have.
    #[error("the scene's [arm.attached_gripper]: link `{0}` is not in the URDF")]
    AttachTo(String),
    /// A `<robot>` with no `<link>` at all (an empty robot, or a xacro's output without the
    /// macro's arguments).
    #[error("the robot has no links: an empty <robot> (made by xacro without the arguments that put the links in?)")]
    NoLinks,
    /// Not exactly one root link.
    #[error("a URDF needs exactly one root link (one with no parent joint); found {}", if .0.is_empty() { "none".to_string() } else { .0.join(", ") })]
    Roots(Vec<String>),
    /// A link's mass is not usable.
    #[error("link `{link}`: mass {mass} must be > 0 (a link with neither mass nor inertia is a massless frame)")]
    BadMass {
        /// The link.
        link: String,
        /// The mass given.
        mass: f64,
    },
    /// `inertia = "from-geometry"` was asked for without a way to compute shapes' inertia.
    #[error("link `{link}`: inertia = \"from-geometry\" needs the collision shapes' inertia, and these load options give no way to compute it (`LoadOptions::geometry_inertia`; a scene's options give the twin's)")]
    NoGeometryInertia {
        /// The link whose inertia needed it.
        link: String,
    },
    /// A link's inertia is not physical.
    #[error("link `{link}`: inertia is not positive definite or violates the triangle inequality (principal moments {moments:?}); {}", inertia_advice(*.repair))]
    BadInertia {
        /// The link.
        link: String,
        /// The repair in effect when it was refused.
        repair: InertiaRepair,
        /// Its principal moments.
        moments: [f64; 3],
    },
    /// A joint type the twin does not simulate.
    #[error(
        "joint `{joint}`: type `{kind}` is not supported (revolute, continuous, prismatic, fixed)"
    )]
    UnsupportedJoint {
        /// The joint.
        joint: String,
        /// Its type.
        kind: String,
    },
    /// A joint's axis is zero or its limits are inverted.
    #[error("joint `{joint}`: {message}")]
    BadJoint {
        /// The joint.
        joint: String,
        /// What is wrong.
        message: String,
    },
    /// A mesh file is missing.
    #[error("link `{link}`: mesh `{mesh}` not found (looked in: {})", looked_in(.tried))]
    MissingMesh {
        /// The link.
        link: String,
        /// The file name as written.
        mesh: String,
        /// Every place it was looked for, in order.
        tried: Vec<PathBuf>,
    },
}

fn looked_in(tried: &[PathBuf]) -> String {
    tried
        .iter()
        .map(|p| p.display().to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// What to do with an inertia that is not physical.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InertiaRepair {
    /// Refuse it, naming the link and the fix (default).
    #[default]
    Strict,
    /// Replace its principal moments by their mean where they violate the triangle inequality
    /// (or are not positive), as MuJoCo's `balanceinertia` does; each change is noted.
    Balance,
    /// Replace such an inertia by that of the link's collision shapes at uniform density, with
    /// the file's mass and centre of mass ([`LoadOptions::geometry_inertia`], the twin's
    /// [`super::shapes::from_geometry`] in a scene's options; MuJoCo's `inertiafromgeom` does the
    /// like); each change is noted. A link without collision shapes stays an error.
    #[serde(rename = "from-geometry")]
    FromGeometry,
}

/// What to do about an inertia refused under `repair`: the repairs not yet tried, or what to
/// change in the file when they were.
fn inertia_advice(repair: InertiaRepair) -> &'static str {
    match repair {
        InertiaRepair::Strict => {
            "a scene's `[physics] inertia = \"balance\"` sets such moments to their mean, `inertia = \"from-geometry\"` takes the inertia of the link's collision shapes"
        }
        InertiaRepair::Balance => {
            "`balance` cannot mend it (its moments have no positive mean and no shapes could be used): `inertia = \"from-geometry\"` takes its collision shapes' inertia, or give the link an <inertial> with a physical inertia"
        }
        InertiaRepair::FromGeometry => {
            "`from-geometry` cannot mend it (its collision shapes give no inertia, and its moments no positive mean): give the link an <inertial> with a physical inertia, or a <collision> shape"
        }
    }
}

impl InertiaRepair {
    /// Its name in a scene's `[physics] inertia`.
    pub fn name(self) -> &'static str {
        match self {
            InertiaRepair::Strict => "strict",
            InertiaRepair::Balance => "balance",
            InertiaRepair::FromGeometry => "from-geometry",
        }
    }
}

/// How a URDF is read: where `package://` meshes are looked for, and what to repair.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadOptions {
    /// Folders that are packages or hold packages (a scene's `package_paths`, searched first).
    pub package_paths: Vec<PathBuf>,
    /// `ROS_PACKAGE_PATH` (colon-separated roots), None to leave it out.
    pub ros_package_path: Option<String>,
    /// `AMENT_PREFIX_PATH` (colon-separated install prefixes), None to leave it out.
    pub ament_prefix_path: Option<String>,
    /// What to do with an inertia that is not physical.
    pub inertia: InertiaRepair,
    /// How [`InertiaRepair::FromGeometry`] computes a link's inertia from its collision shapes:
    /// the reader itself knows no physics engine. A scene's options
    /// ([`super::scene::Scene::urdf_options`]) give the twin's ([`super::shapes::TWIN_INERTIA`]:
    /// the shapes as the twin collides them); without one, `FromGeometry` is refused.
    pub geometry_inertia: Option<GeometryInertia>,
}

/// The inertia (kg·m², in the frame `inertial`, about its origin) of collision shapes at uniform
/// density with total mass `mass`; `None` when they have no volume.
#[derive(Clone, Copy)]
pub struct GeometryInertia(pub InertiaOfShapes);

/// The function behind [`GeometryInertia`]: collision shapes, total mass, the inertial frame.
pub type InertiaOfShapes = fn(&[Placed], f64, &Isometry3<f64>) -> Option<Matrix3<f64>>;

impl std::fmt::Debug for GeometryInertia {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("GeometryInertia(..)")
    }
}

impl PartialEq for GeometryInertia {
    fn eq(&self, other: &Self) -> bool {
        std::ptr::fn_addr_eq(self.0, other.0)
    }
}

impl LoadOptions {
    /// No package folders beyond the environment's `ROS_PACKAGE_PATH` and `AMENT_PREFIX_PATH`.
    pub fn from_env() -> Self {
        LoadOptions {
            ros_package_path: std::env::var("ROS_PACKAGE_PATH").ok(),
            ament_prefix_path: std::env::var("AMENT_PREFIX_PATH").ok(),
            ..Default::default()
        }
    }
}

/// A collision or visual shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// A box with these full side lengths, metres.
    Box([f64; 3]),
    /// A cylinder along z.
    Cylinder {
        /// Radius, metres.
        radius: f64,
        /// Length, metres.
        length: f64,
    },
    /// A capsule along z.
    Capsule {
        /// Radius, metres.
        radius: f64,
        /// Length of the cylindrical part, metres.
        length: f64,
    },
    /// A sphere.
    Sphere(f64),
    /// A triangle mesh file.
    Mesh {
        /// The resolved file.
        path: PathBuf,
        /// Scale per axis.
        scale: [f64; 3],
    },
}

/// A shape placed in its link's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Placed {
    /// Pose in the link frame.
    pub pose: Isometry3<f64>,
    /// The shape.
    pub shape: Shape,
    /// RGBA colour where the URDF gives one (visuals only).
    pub rgba: Option<[f64; 4]>,
}

/// A link of the model.
#[derive(Debug, Clone)]
pub struct Link {
    /// Its name.
    pub name: String,
    /// Mass, kg (0 for a massless frame).
    pub mass: f64,
    /// Inertia tensor about the centre of mass, in the inertial frame, kg·m².
    pub inertia: Matrix3<f64>,
    /// The inertial frame (centre of mass) in the link frame.
    pub inertial_pose: Isometry3<f64>,
    /// Visual shapes.
    pub visuals: Vec<Placed>,
    /// Collision shapes.
    pub collisions: Vec<Placed>,
}

/// The joint types the twin simulates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rotation about the axis within limits.
    Revolute,
    /// Rotation about the axis, unlimited.
    Continuous,
    /// Translation along the axis within limits.
    Prismatic,
    /// No motion.
    Fixed,
}

/// A joint of the model.
#[derive(Debug, Clone)]
pub struct Joint {
    /// Its name.
    pub name: String,
    /// Its type.
    pub kind: JointKind,
    /// Index of the parent link.
    pub parent: usize,
    /// Index of the child link.
    pub child: usize,
    /// The child frame in the parent frame at zero joint position.
    pub origin: Isometry3<f64>,
    /// The axis, unit, in the child frame.
    pub axis: Unit<Vector3<f64>>,
    /// Lower and upper position limits (rad or m); ±∞ where unlimited.
    pub limits: (f64, f64),
    /// Effort limit (N·m or N).
    pub effort: f64,
    /// Velocity limit (rad/s or m/s).
    pub velocity: f64,
    /// Mimic: (index of the joint followed, multiplier, offset): q = multiplier·q_other + offset.
    pub mimic: Option<(usize, f64, f64)>,
}

/// A checked URDF model (see the module docs).
#[derive(Debug, Clone)]
pub struct Model {
    /// The robot's name.
    pub name: String,
    /// Links, in file order.
    pub links: Vec<Link>,
    /// Joints, in file order.
    pub joints: Vec<Joint>,
    /// Index of the root link.
    pub root: usize,
    /// Joint indices ordered from the root outwards (each joint after its parent link's joint).
    pub order: Vec<usize>,
    /// What loading changed or took on trust (a massless link's ignored inertia, a balanced
    /// inertia), one line each.
    pub notes: Vec<String>,
}

fn pose(p: &urdf_rs::Pose) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.xyz[0], p.xyz[1], p.xyz[2]),
        UnitQuaternion::from_euler_angles(p.rpy[0], p.rpy[1], p.rpy[2]),
    )
}

/// Where a mesh file name of a URDF in folder `base` can be, in the order looked in: `file://`
/// and plain paths (relative to `base`) have one place; `package://PKG/REST` has, for each
/// configured package folder and `ROS_PACKAGE_PATH` root R, `R/PKG/REST` (and `R/REST` where R
/// itself is named PKG); for each `AMENT_PREFIX_PATH` prefix P, `P/share/PKG/REST`; for `base`
/// and each folder above it A, `A/PKG/REST` (and `A/REST` where A is named PKG); and finally
/// `base/REST`.
pub fn mesh_candidates(filename: &str, base: Option<&Path>, opts: &LoadOptions) -> Vec<PathBuf> {
    let here = |p: &Path| match base {
        Some(b) if p.is_relative() => b.join(p),
        _ => p.to_path_buf(),
    };
    if let Some(path) = filename.strip_prefix("file://") {
        return vec![here(Path::new(path))];
    }
    let Some(rest) = filename.strip_prefix("package://") else {
        // A relative path beside the URDF, then in each package folder (pybullet's search path
        // does the like: pybullet_data's differential names its meshes from the data's root).
        let mut out = vec![here(Path::new(filename))];
        if Path::new(filename).is_relative() {
            out.extend(opts.package_paths.iter().map(|r| here(r).join(filename)));
        }
        return out;
    };
    let (pkg, rel) = rest.split_once('/').unwrap_or((rest, ""));
    let mut out: Vec<PathBuf> = Vec::new();
    let root = |r: &Path, out: &mut Vec<PathBuf>| {
        out.push(r.join(pkg).join(rel));
        if r.file_name().is_some_and(|n| n == pkg) {
            out.push(r.join(rel));
        }
    };
    for r in &opts.package_paths {
        root(&here(r), &mut out);
    }
    let split = |v: &Option<String>| -> Vec<PathBuf> {
        v.as_deref()
            .unwrap_or("")
            .split(':')
            .filter(|s| !s.is_empty())
            .map(PathBuf::from)
            .collect()
    };
    for r in split(&opts.ros_package_path) {
        root(&r, &mut out);
    }
    for p in split(&opts.ament_prefix_path) {
        out.push(p.join("share").join(pkg).join(rel));
    }
    if let Some(b) = base {
        for a in b.ancestors() {
            root(a, &mut out);
        }
        out.push(b.join(rel));
    } else {
        out.push(PathBuf::from(pkg).join(rel));
        out.push(PathBuf::from(rel));
    }
    let mut seen = std::collections::HashSet::new();
    out.retain(|p| seen.insert(p.clone()));
    out
}

/// The first place [`mesh_candidates`] gives where the file is, or every place looked in.
pub fn resolve_mesh(
    filename: &str,
    base: Option<&Path>,
    opts: &LoadOptions,
) -> Result<PathBuf, Vec<PathBuf>> {
    let tried = mesh_candidates(filename, base, opts);
    match tried.iter().find(|p| p.is_file()) {
        Some(p) => Ok(p.clone()),
        None => Err(tried),
    }
}

fn shape(
    g: &urdf_rs::Geometry,
    link: &str,
    base: Option<&Path>,
    opts: &LoadOptions,
) -> Result<Shape, UrdfError> {
    Ok(match g {
        urdf_rs::Geometry::Box { size } => Shape::Box(size.0),
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: *radius,
            length: *length,
        },
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere(*radius),
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let path =
                resolve_mesh(filename, base, opts).map_err(|tried| UrdfError::MissingMesh {
                    link: link.to_string(),
                    mesh: filename.clone(),
                    tried,
                })?;
            Shape::Mesh {
                path,
                scale: scale.map(|s| s.0).unwrap_or([1.0; 3]),
            }
        }
    })
}

/// The value of attribute `name` in the text of one XML start tag.
fn attribute<'a>(tag: &'a str, name: &str) -> Option<&'a str> {
    let mut rest = tag;
    while let Some(i) = rest.find(name) {
        let before_ok = i == 0 || rest[..i].ends_with(|c: char| c.is_whitespace());
        let after = rest[i + name.len()..].trim_start();
        if before_ok {
            if let Some(v) = after.strip_prefix('=') {
                let v = v.trim_start();
                let quote = v.chars().next()?;
                if quote == '"' || quote == '\'' {
                    let body = &v[1..];
                    return body.find(quote).map(|end| &body[..end]);
                }
            }
        }
        rest = &rest[i + name.len()..];
    }
    None
}

/// The first `<joint>` whose `type` is not a URDF joint type, as (name, type).
fn parse_detail(element: Option<&str>, message: &str) -> String {
    match element {
        Some(e) => format!("{e} (the parser: {message})"),
        None => message.to_string(),
    }
}

fn unknown_joint_type(text: &str) -> Option<(String, String)> {
    const KNOWN: [&str; 7] = [
        "revolute",
        "continuous",
        "prismatic",
        "fixed",
        "floating",
        "planar",
        "spherical",
    ];
    let mut rest = text;
    while let Some(i) = rest.find("<joint") {
        let tag_start = &rest[i..];
        let end = tag_start.find('>')?;
        let tag = &tag_start[..end];
        rest = &tag_start[end..];
        // Skip `<joint_…>` elements of other names.
        if !tag["<joint".len()..].starts_with(|c: char| c.is_whitespace()) {
            continue;
        }
        if let Some(kind) = attribute(tag, "type") {
            if !KNOWN.contains(&kind) {
                let name = attribute(tag, "name").unwrap_or("?").to_string();
                return Some((name, kind.to_string()));
            }
        }
    }
    None
}

fn check_inertia(
    link: &str,
    mass: f64,
    i: &urdf_rs::Inertia,
    repair: InertiaRepair,
    from_geometry: Option<impl FnOnce() -> Option<Matrix3<f64>>>,
    has_collision: bool,
    notes: &mut Vec<String>,
) -> Result<Matrix3<f64>, UrdfError> {
    let m = Matrix3::new(
        i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz,
    );
    let zero_inertia = m.iter().all(|v| *v == 0.0);
    // No inertia to speak of (iCub's head: moments of ±1e-35 kg·m², rounding noise about 0).
    let negligible = m.iter().all(|v| v.abs() < 1e-12);
    if mass == 0.0 {
        if !zero_inertia {
            notes.push(format!(
                "link `{link}`: mass 0 with an inertia: taken as a massless frame, the inertia ignored"
            ));
        }
        return Ok(Matrix3::zeros());
    }
    if !(mass.is_finite() && mass > 0.0) {
        return Err(UrdfError::BadMass {
            link: link.to_string(),
            mass,
        });
    }
    let mut e: Vec<f64> = m.symmetric_eigen().eigenvalues.iter().copied().collect();
    e.sort_by(|a, b| a.total_cmp(b));
    let moments = [e[0], e[1], e[2]];
    let tol = 1e-12 * e[2].abs();
    if !(e.iter().all(|v| v.is_finite() && *v > 0.0) && e[0] + e[1] + tol >= e[2]) {
        let mean = (e[0] + e[1] + e[2]) / 3.0;
        if repair == InertiaRepair::Balance && mean.is_finite() && mean > 1e-12 {
            notes.push(format!(
                "link `{link}`: principal moments {moments:?} violate the triangle inequality: set to their mean {mean:.6} (inertia = \"balance\")"
            ));
            return Ok(Matrix3::identity() * mean);
        }
        // `from-geometry`'s rule, and `balance`'s for an inertia of zeros (no mean to take):
        // the collision shapes' inertia.
        let no_inertia = zero_inertia || negligible;
        if repair == InertiaRepair::FromGeometry
            || (repair == InertiaRepair::Balance && no_inertia && has_collision)
        {
            let Some(from_geometry) = from_geometry else {
                if repair == InertiaRepair::FromGeometry {
                    return Err(UrdfError::NoGeometryInertia {
                        link: link.to_string(),
                    });
                }
                return Err(UrdfError::BadInertia {
                    link: link.to_string(),
                    repair,
                    moments,
                });
            };
            if let Some(g) = from_geometry() {
                let mut ge: Vec<f64> = g.symmetric_eigen().eigenvalues.iter().copied().collect();
                ge.sort_by(|a, b| a.total_cmp(b));
                notes.push(format!(
                    "link `{link}`: principal moments {moments:?} are not physical: set to its collision shapes' at uniform density, {ge:.6?} (inertia = \"{}\"{})",
                    repair.name(),
                    if repair == InertiaRepair::Balance { ": zeros have no mean" } else { "" }
                ));
                return Ok(g);
            }
        }
        if repair == InertiaRepair::FromGeometry
            && !has_collision
            && mean.is_finite()
            && mean > 1e-12
        {
            // No shapes to take an inertia from: balanced, as `balance` would.
            notes.push(format!(
                "link `{link}`: principal moments {moments:?} are not physical and it has no \
                 collision shapes: set to their mean {mean:.6} (inertia = \"from-geometry\", \
                 as \"balance\" would)"
            ));
            return Ok(Matrix3::identity() * mean);
        }
        if repair != InertiaRepair::Strict && no_inertia && !has_collision {
            // A massive link with no inertia and no shapes to take one from (a sensor's or a
            // camera's optical frame): a small sphere's, as a simulator needs one.
            let r = 0.01;
            let small = 0.4 * mass * r * r;
            notes.push(format!(
                "link `{link}`: mass {mass} kg with no inertia and nothing to take one from (a \
                 sensor's frame?): given a 1 cm sphere's, {small:.3e} kg·m² (inertia = \"{}\")",
                repair.name()
            ));
            return Ok(Matrix3::identity() * small);
        }
        return Err(UrdfError::BadInertia {
            link: link.to_string(),
            repair,
            moments,
        });
    }
    Ok(m)
}

/// The parser's refusal of `text` as teletwin reports it: the joint of an unknown type, or the
/// element and line that break a rule ([`super::urdf_check::locate`]).
fn parse_error(text: &str, origin: &str, e: &urdf_rs::UrdfError) -> UrdfError {
    // The XML parser reports an unknown joint type without saying which joint: find it.
    match unknown_joint_type(text) {
        Some((joint, kind)) => UrdfError::UnsupportedJoint { joint, kind },
        None => UrdfError::Parse {
            origin: origin.to_string(),
            element: super::urdf_check::locate(text),
            message: crate::text::bounded(&e.to_string()),
        },
    }
}

impl Model {
    /// Read and check a URDF file; meshes resolve against its folder and the environment's
    /// package paths ([`LoadOptions::from_env`]).
    pub fn from_file(path: &Path) -> Result<Self, UrdfError> {
        Self::load(path, &LoadOptions::from_env())
    }

    /// Read and check a URDF file with `opts`.
    pub fn load(path: &Path, opts: &LoadOptions) -> Result<Self, UrdfError> {
        let text = std::fs::read_to_string(path).map_err(|source| UrdfError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string(), path.parent(), opts)
    }

    /// Read and check a URDF document; relative mesh paths resolve against the working folder.
    pub fn parse_str(text: &str) -> Result<Self, UrdfError> {
        Self::parse(text, "URDF string", None, &LoadOptions::from_env())
    }

    fn parse(
        text: &str,
        origin: &str,
        base: Option<&Path>,
        opts: &LoadOptions,
    ) -> Result<Self, UrdfError> {
        if let Some(marker) = xacro_marker(text) {
            return Err(UrdfError::Xacro {
                origin: origin.to_string(),
                marker: marker.to_string(),
            });
        }
        // What the parser refuses and Bullet and ROS read past is taken as they take it (and
        // noted), then read again; a file the parser takes is read once.
        let (robot, tolerance_notes) = match urdf_rs::read_from_string(text) {
            Ok(robot) => (robot, Vec::new()),
            Err(first) => {
                let (tolerated, notes) = super::urdf_check::tolerate(text);
                let again = match &tolerated {
                    std::borrow::Cow::Owned(t) => urdf_rs::read_from_string(t),
                    std::borrow::Cow::Borrowed(_) => Err(first),
                };
                // The tolerated text keeps the original's lines: what it still breaks is found
                // at the file's own line.
                let robot = again.map_err(|e| parse_error(&tolerated, origin, &e))?;
                (robot, notes)
            }
        };
        let mut links = Vec::with_capacity(robot.links.len());
        let mut link_index: HashMap<&str, usize> = HashMap::new();
        let mut notes = tolerance_notes;
        for l in &robot.links {
            link_index.insert(l.name.as_str(), links.len());
            links.push(read_link(l, &robot, base, opts, &mut notes)?);
        }
        let joint_index: HashMap<&str, usize> = robot
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| (j.name.as_str(), i))
            .collect();
        let mut joints = Vec::with_capacity(robot.joints.len());
        let mut parent_of: Vec<Option<usize>> = vec![None; links.len()];
        for (ji, j) in robot.joints.iter().enumerate() {
            let find = |name: &str, role: &'static str| {
                link_index
                    .get(name)
                    .copied()
                    .ok_or_else(|| UrdfError::MissingLink {
                        joint: j.name.clone(),
                        role,
                        link: name.to_string(),
                    })
            };
            let parent = find(&j.parent.link, "parent")?;
            let child = find(&j.child.link, "child")?;
            if let Some(other) = parent_of[child] {
                return Err(UrdfError::TwoParents {
                    link: j.child.link.clone(),
                    first: robot.joints[other].name.clone(),
                    second: j.name.clone(),
                });
            }
            parent_of[child] = Some(ji);
            joints.push(read_joint(
                j,
                ji,
                (parent, child),
                &joint_index,
                &mut notes,
            )?);
        }
        let (root, order) = tree(&links, &joints, &parent_of)?;
        Ok(Model {
            name: robot.name,
            links,
            joints,
            root,
            order,
            notes,
        })
    }

    /// Index of a link by name.
    pub fn link(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    /// Index of a joint by name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Couple joints to `driver` as `<mimic>` would (`name → [multiplier, offset]`), and resolve
    /// every mimic of a mimic onto the joint it ends at (one level, as [`Model::resolve_mimics`]
    /// reads them). Refused by name: a joint not in the model, a fixed one, the driver itself.
    pub fn couple(
        &mut self,
        driver: usize,
        couplings: &std::collections::BTreeMap<String, [f64; 2]>,
    ) -> Result<(), UrdfError> {
        for (name, [mult, offset]) in couplings {
            let bad = |why: &str| UrdfError::Coupling {
                joint: name.clone(),
                why: why.to_string(),
            };
            let ji = self
                .joint(name)
                .ok_or_else(|| bad("no such joint in the URDF"))?;
            if ji == driver {
                return Err(bad("it is the gripper joint itself"));
            }
            if self.joints[ji].kind == JointKind::Fixed {
                return Err(bad("it is a fixed joint"));
            }
            if !(mult.is_finite() && offset.is_finite()) {
                return Err(bad("the multiplier and offset must be finite numbers"));
            }
            self.joints[ji].mimic = Some((driver, *mult, *offset));
        }
        // A mimic of a mimic: composed onto the end of its chain (bounded: a cycle stops).
        for _ in 0..self.joints.len() {
            let mut changed = false;
            for i in 0..self.joints.len() {
                let Some((t, m, o)) = self.joints[i].mimic else {
                    continue;
                };
                if let Some((t2, m2, o2)) = self.joints[t].mimic {
                    if t2 != i {
                        self.joints[i].mimic = Some((t2, m * m2, m * o2 + o));
                        changed = true;
                    }
                }
            }
            if !changed {
                break;
            }
        }
        Ok(())
    }

    /// The position of every joint given the positions `q` (indexed like `joints`) of the
    /// independent ones: mimic joints follow their targets, fixed joints are 0.
    pub fn resolve_mimics(&self, q: &[f64]) -> Vec<f64> {
        self.joints
            .iter()
            .enumerate()
            .map(|(i, j)| match (j.kind, j.mimic) {
                (JointKind::Fixed, _) => 0.0,
                (_, Some((t, m, o))) => m * q.get(t).copied().unwrap_or(0.0) + o,
                _ => q.get(i).copied().unwrap_or(0.0),
            })
            .collect()
    }

    /// The pose of every link in the root frame for joint positions `q` (indexed like
    /// `joints`; missing entries are 0; mimics resolved).
    pub fn link_poses(&self, q: &[f64]) -> Vec<Isometry3<f64>> {
        let q = self.resolve_mimics(q);
        let mut poses = vec![Isometry3::identity(); self.links.len()];
        for &ji in &self.order {
            let j = &self.joints[ji];
            let motion = match j.kind {
                JointKind::Revolute | JointKind::Continuous => Isometry3::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_axis_angle(&j.axis, q[ji]),
                ),
                JointKind::Prismatic => Isometry3::from_parts(
                    Translation3::from(j.axis.into_inner() * q[ji]),
                    UnitQuaternion::identity(),
                ),
                JointKind::Fixed => Isometry3::identity(),
            };
            poses[j.child] = poses[j.parent] * j.origin * motion;
        }
        poses
    }
}

/// What shows `text` to be xacro rather than URDF: a macro element outside the comments (the
/// namespace declaration alone does not: expanded URDFs often keep it, as the Panda's does, and
/// some keep macros commented out, as the xArm's does).
fn xacro_marker(text: &str) -> Option<&'static str> {
    let mut rest = text;
    while !rest.is_empty() {
        let (code, after) = match rest.find("<!--") {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, ""),
        };
        if code.contains("<xacro:") {
            return Some("<xacro:");
        }
        rest = match after.find("-->") {
            Some(j) => &after[j + 3..],
            None => "",
        };
    }
    None
}

/// One `<link>`: its visuals (a colour given in place, or the robot-level material of that
/// name), its collision shapes, and its mass and inertia, checked (and repaired, as the options
/// say, with a note in `notes`).
fn read_link(
    l: &urdf_rs::Link,
    robot: &urdf_rs::Robot,
    base: Option<&Path>,
    opts: &LoadOptions,
    notes: &mut Vec<String>,
) -> Result<Link, UrdfError> {
    let mass = l.inertial.mass.value;
    let mut visuals = Vec::new();
    for v in &l.visual {
        visuals.push(Placed {
            pose: pose(&v.origin),
            shape: shape(&v.geometry, &l.name, base, opts)?,
            // A colour given in place, or the robot-level material of that name.
            rgba: v.material.as_ref().and_then(|m| {
                m.color
                    .as_ref()
                    .or_else(|| {
                        robot
                            .materials
                            .iter()
                            .find(|g| g.name == m.name)
                            .and_then(|g| g.color.as_ref())
                    })
                    .map(|c| c.rgba.0)
            }),
        });
    }
    let mut collisions = Vec::new();
    for c in &l.collision {
        collisions.push(Placed {
            pose: pose(&c.origin),
            shape: shape(&c.geometry, &l.name, base, opts)?,
            rgba: None,
        });
    }
    let inertial_pose = pose(&l.inertial.origin);
    let inertia = check_inertia(
        &l.name,
        mass,
        &l.inertial.inertia,
        opts.inertia,
        opts.geometry_inertia.map(|g| {
            let (collisions, inertial_pose) = (&collisions, &inertial_pose);
            move || g.0(collisions, mass, inertial_pose)
        }),
        !collisions.is_empty(),
        notes,
    )?;
    Ok(Link {
        name: l.name.clone(),
        mass,
        inertia,
        inertial_pose,
        visuals,
        collisions,
    })
}

/// One `<joint>` (the `ji`-th) between the links `(parent, child)`: its kind, axis, limits
/// (Bullet's rule for inverted ones, with a note) and mimic, checked.
fn read_joint(
    j: &urdf_rs::Joint,
    ji: usize,
    (parent, child): (usize, usize),
    joint_index: &HashMap<&str, usize>,
    notes: &mut Vec<String>,
) -> Result<Joint, UrdfError> {
    let kind = match j.joint_type {
        urdf_rs::JointType::Revolute => JointKind::Revolute,
        urdf_rs::JointType::Continuous => JointKind::Continuous,
        urdf_rs::JointType::Prismatic => JointKind::Prismatic,
        urdf_rs::JointType::Fixed => JointKind::Fixed,
        ref other => {
            return Err(UrdfError::UnsupportedJoint {
                joint: j.name.clone(),
                kind: format!("{other:?}").to_lowercase(),
            })
        }
    };
    let a = Vector3::from(j.axis.xyz.0);
    // A fixed joint has no axis (the URDF spec ignores it; pybullet_data's Panda gives
    // its flange joint a zero one).
    let axis = match Unit::try_new(a, 1e-12) {
        Some(axis) => axis,
        None if kind == JointKind::Fixed => Vector3::x_axis(),
        None => {
            return Err(UrdfError::BadJoint {
                joint: j.name.clone(),
                message: format!("axis {:?} is zero", j.axis.xyz.0),
            })
        }
    };
    let mut limits = match kind {
        JointKind::Revolute | JointKind::Prismatic => (j.limit.lower, j.limit.upper),
        _ => (f64::NEG_INFINITY, f64::INFINITY),
    };
    if limits.0.is_nan() || limits.1.is_nan() {
        return Err(UrdfError::BadJoint {
            joint: j.name.clone(),
            message: format!("limit {} to {} is not a number", limits.0, limits.1),
        });
    }
    if limits.0 > limits.1 {
        // Bullet's rule, which pybullet's URDFs rely on: a lower limit above the upper
        // one means the joint is not limited.
        notes.push(format!(
            "joint `{}`: lower limit {} is above upper limit {}: taken as no limit (as Bullet does)",
            j.name, limits.0, limits.1
        ));
        limits = (f64::NEG_INFINITY, f64::INFINITY);
    }
    let mimic = match &j.mimic {
        None => None,
        Some(m) => match joint_index.get(m.joint.as_str()).copied() {
            None => {
                // Bullet ignores mimics; a simulator that reads this file moves the joint
                // on its own, as the twin then does (and `robot check` says it hangs free).
                notes.push(format!(
                    "joint `{}`: mimics joint `{}`, which does not exist: the mimic left out, \
                         the joint moves on its own",
                    j.name,
                    crate::text::excerpt(&m.joint)
                ));
                None
            }
            Some(target) if target == ji => {
                return Err(UrdfError::BadJoint {
                    joint: j.name.clone(),
                    message: "mimics itself".into(),
                });
            }
            Some(target) => Some((target, m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0))),
        },
    };
    Ok(Joint {
        name: j.name.clone(),
        kind,
        parent,
        child,
        origin: pose(&j.origin),
        axis,
        limits,
        effort: j.limit.effort,
        velocity: j.limit.velocity,
        mimic,
    })
}

/// The tree's one root and the joints in breadth-first order from it; a model with no root,
/// several, or joints never reached (on a cycle) is refused.
fn tree(
    links: &[Link],
    joints: &[Joint],
    parent_of: &[Option<usize>],
) -> Result<(usize, Vec<usize>), UrdfError> {
    let roots: Vec<usize> = (0..links.len())
        .filter(|&l| parent_of[l].is_none())
        .collect();
    if roots.len() != 1 {
        // With a cycle, every link on it has a parent: name a joint of the cycle.
        if roots.is_empty() {
            if let Some(j) = joints.first() {
                return Err(UrdfError::Cycle {
                    joint: j.name.clone(),
                });
            }
        }
        if links.is_empty() {
            return Err(UrdfError::NoLinks);
        }
        return Err(UrdfError::Roots(
            roots.iter().map(|&l| links[l].name.clone()).collect(),
        ));
    }
    let root = roots[0];
    // Breadth-first from the root; joints never reached lie on a cycle.
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); links.len()];
    for (ji, j) in joints.iter().enumerate() {
        children[j.parent].push(ji);
    }
    let mut order = Vec::with_capacity(joints.len());
    let mut queue = std::collections::VecDeque::from([root]);
    while let Some(l) = queue.pop_front() {
        for &ji in &children[l] {
            order.push(ji);
            queue.push_back(joints[ji].child);
        }
    }
    if order.len() != joints.len() {
        let missing = (0..joints.len()).find(|j| !order.contains(j)).unwrap_or(0);
        return Err(UrdfError::Cycle {
            joint: joints[missing].name.clone(),
        });
    }
    Ok((root, order))
}
