//! The physics twin (thesis: a graphic arm; here a simulated one).
//!
//! - [`urdf`]: reads a URDF into a checked kinematic tree (links with mass, inertia and geometry;
//!   joints with axes, limits and mimics) and computes link poses; [`mesh`] reads its STL and OBJ
//!   meshes; [`robot_check`] says what the twin makes of an unseen URDF (`teletwin robot check`):
//!   every finding at once, with its line and its fix; [`onboard`] makes a working scene for it
//!   (`teletwin robot init`), with [`gripper`] measuring its fingers;
//! - [`physics`]: the [`Twin`] — the arm built in rapier as a multibody with PD servos and a
//!   coupled-finger gripper, the table and the pick object, finger contacts and the grasp state,
//!   stepped at 1 kHz;
//! - [`scene`]: the scene file (robot, table, object, target, camera, Omni → arm mapping);
//! - [`drive`]: the hand → arm mapping the scene names (joint angles, or the stylus position onto
//!   an end-effector by IK) and the operator's view of the arm;
//! - [`script`]: waypoint scripts (`teletwin sim`); [`ik`]: position and pose IK on a model;
//! - [`reality`]: how the remote differs from the model (presets, seeded perturbations of the
//!   remote twin only);
//! - [`shapes`]: where the twin meets rapier (its pose and shape types, and a link's inertia from
//!   its collision shapes, handed to the URDF reader through its load options).

pub mod drive;
pub mod gripper;
pub mod ik;
pub mod mesh;
pub mod onboard;
pub mod physics;
pub mod reality;
pub mod robot_check;
pub mod scene;
pub mod script;
pub mod shapes;
pub mod urdf;
pub mod urdf_check;

pub use physics::{PhysicsError, Twin};
pub use scene::{Scene, SceneError};
pub use urdf::{Model, UrdfError};
