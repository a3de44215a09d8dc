//! The physics twin (thesis: a graphic arm; here a simulated one).
//!
//! This first slice holds the robot models: [`urdf`] reads a URDF into a checked kinematic
//! tree (links with mass, inertia and geometry; joints with axes, limits and mimics) and computes
//! link poses. The rapier multibody, motors, gripper contacts and scenes build on it.

pub mod ik;
pub mod mesh;
pub mod physics;
pub mod scene;
pub mod script;
pub mod urdf;

pub use physics::{PhysicsError, Twin};
pub use scene::{Scene, SceneError};
pub use urdf::{Model, UrdfError};
