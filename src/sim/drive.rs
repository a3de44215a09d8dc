//! How the operator's hand drives the arm, and how the operator sees the arm.
//!
//! A scene says one of two things ([`super::scene`]):
//!
//! - **Joint mapping** (`[mapping]`, the thesis's arm): the Omni's three joint angles become the
//!   targets of three arm joints, `offset + sign·scale·θ`, clamped.
//! - **Cartesian mapping** (`[cartesian]`, any arm): the stylus position p (the Omni's forward
//!   kinematics of its three joint angles, [`crate::filters::omni`]) puts the end-effector link's
//!   point at `centre + scale · R · p` in the world, its orientation held at the home pose's
//!   (or left free, for an arm with too few joints to orient its hand); damped
//!   least-squares IK on the URDF ([`ChainIk::track`]: joint limits, redundancy toward a rest
//!   pose) gives the arm's joint targets each control, warm-started from the last solution, so a
//!   control a tick moves the solution a little and a few iterations follow it.
//!
//! The predictors predict the Omni's joints either way: the Cartesian mapping runs on what
//! arrives, the predicted hand.
//!
//! The operator plans and judges the arm in three coordinates, its **view** ([`Drive::view`]):
//! the three mapped joints' angles for a joint mapping; for a Cartesian one, the hand angles that
//! would put the end-effector where it is (the inverse of the mapping through the Omni's inverse
//! kinematics). The scene's [`super::scene::Scene::view_mapping`] takes hand angles to the view
//! and back (the identity for a Cartesian scene), so the scripted operator, the state datagrams
//! and the trial statistics are the same for either mapping.

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};

use super::ik::ChainIk;
use super::scene::{base_pose, Mapping, Scene};
use super::urdf::{JointKind, Model};
use crate::filters::omni;

/// Why a scene's drive cannot be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum DriveError {
    /// The scene names a joint the URDF lacks or cannot servo.
    #[error(
        "the URDF has no revolute, continuous or prismatic joint `{0}` that `arm.joints` names"
    )]
    NoJoint(String),
    /// The scene names an end-effector link the URDF lacks.
    #[error("the URDF has no link `{0}` that `cartesian.link` names")]
    NoLink(String),
    /// The IK chain to the end-effector is not the scene's arm joints.
    #[error(
        "the chain from the root to `{link}` moves joints [{chain}], `arm.joints` names [{arm}]: \
         they must be the same joints (the IK moves the chain, the servos the arm joints)"
    )]
    Chain {
        /// The end-effector link.
        link: String,
        /// The chain's moving joints.
        chain: String,
        /// The scene's arm joints.
        arm: String,
    },
    /// A scene without a mapping (the scene loader refuses those).
    #[error("the scene has neither `[mapping]` nor `[cartesian]`")]
    NoMapping,
    /// The stylus axes name no rotation.
    #[error(transparent)]
    Axes(crate::text::Invalid),
}

/// The Cartesian mapping's state: the model, the chain, the frames, the warm start.
#[derive(Debug, Clone)]
struct CartesianDrive {
    model: Model,
    link: usize,
    /// The driven point, in the link's frame.
    point: Vector3<f64>,
    chain: Vec<usize>,
    /// The rest pose of the redundancy, all joints.
    rest: Vec<f64>,
    /// World ← model root.
    base: Isometry3<f64>,
    /// World ← Omni frame.
    rotation: Matrix3<f64>,
    centre: Vector3<f64>,
    scale: f64,
    /// The box the commanded point is kept in, if any.
    bounds: Option<[[f64; 3]; 2]>,
    /// The end-effector's held orientation, in the model's root frame.
    orientation: UnitQuaternion<f64>,
    /// The last solution, all joints: the next control's start.
    q: Vec<f64>,
    iterations: usize,
    hold_orientation: bool,
    wrist_from_gimbal: bool,
    /// IK statistics since built.
    stats: IkStats,
}

/// How the Cartesian mapping's IK has done (all zero for a joint mapping).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct IkStats {
    /// Controls solved.
    pub controls: u64,
    /// Iterations over all controls.
    pub iterations: u64,
    /// Controls whose target was not reached within tolerance in the iterations allowed (out of
    /// reach, at a joint limit, or moving faster than the iterations follow).
    pub unconverged: u64,
    /// The largest position error left after a control, metres.
    pub worst_error_m: f64,
}

#[derive(Debug, Clone)]
enum Kind {
    Joint(Mapping),
    Cartesian(Box<CartesianDrive>),
}

/// A scene's hand → arm mapping (see the module docs).
#[derive(Debug, Clone)]
pub struct Drive {
    /// The URDF joint of each arm servo, in the scene's order.
    arm_joints: Vec<usize>,
    home: Vec<f64>,
    targets: Vec<f64>,
    kind: Kind,
}

/// Tolerances the Cartesian IK stops at within a control: 10 µm, 0.1 mrad.
const IK_TOLERANCE: (f64, f64) = (1e-5, 1e-4);

impl Drive {
    /// The drive of `scene`'s arm (`model` is its URDF).
    pub fn new(scene: &Scene, model: &Model) -> Result<Self, DriveError> {
        let arm = &scene.arm;
        let arm_joints = arm
            .joints
            .iter()
            .map(|name| {
                model
                    .joint(name)
                    .filter(|&j| model.joints[j].kind != JointKind::Fixed)
                    .ok_or_else(|| DriveError::NoJoint(name.clone()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let home = arm.home_rad.clone();
        let kind = match (&scene.mapping, &scene.cartesian) {
            (Some(m), _) => Kind::Joint(*m),
            (None, Some(c)) => {
                let link = model
                    .link(&c.link)
                    .ok_or_else(|| DriveError::NoLink(c.link.clone()))?;
                let mut ik = ChainIk::new(model, link);
                let mut chain_sorted = ik.joints.clone();
                chain_sorted.sort_unstable();
                let mut arm_sorted = arm_joints.clone();
                arm_sorted.sort_unstable();
                if chain_sorted != arm_sorted {
                    let names = |js: &[usize]| {
                        js.iter()
                            .map(|&j| model.joints[j].name.as_str())
                            .collect::<Vec<_>>()
                            .join(", ")
                    };
                    return Err(DriveError::Chain {
                        link: c.link.clone(),
                        chain: names(&ik.joints),
                        arm: names(&arm_joints),
                    });
                }
                let mut q = vec![0.0; model.joints.len()];
                for (k, &j) in arm_joints.iter().enumerate() {
                    q[j] = home[k];
                }
                let rest_arm = c.rest_rad.clone().unwrap_or_else(|| home.clone());
                for (k, &j) in arm_joints.iter().enumerate() {
                    ik.rest[j] = rest_arm[k];
                }
                let base = base_pose(scene);
                let ee = ik.pose(&q);
                let point = Vector3::from(c.point_m);
                let home_point = base * (ee * nalgebra::Point3::from(point));
                let centre = c.centre_m.map_or(home_point.coords, Vector3::from);
                Kind::Cartesian(Box::new(CartesianDrive {
                    model: model.clone(),
                    link,
                    point,
                    chain: ik.joints.clone(),
                    rest: ik.rest.clone(),
                    base,
                    rotation: c.rotation().map_err(DriveError::Axes)?,
                    centre,
                    scale: c.scale,
                    bounds: c.bounds_m,
                    orientation: ee.rotation,
                    q,
                    iterations: c.ik_iterations,
                    hold_orientation: c.hold_orientation,
                    wrist_from_gimbal: c.wrist_from_gimbal,
                    stats: IkStats::default(),
                }))
            }
            (None, None) => return Err(DriveError::NoMapping),
        };
        Ok(Drive {
            targets: home.clone(),
            arm_joints,
            home,
            kind,
        })
    }

    /// The arm joints' targets for hand angles `hand` (HDAPI, radians), in the scene's order of
    /// `arm.joints`. A Cartesian drive iterates its IK from the last solution.
    pub fn targets(&mut self, hand: &[f64; 3]) -> &[f64] {
        self.targets_turned(hand, &[0.0; 3])
    }

    /// [`Drive::targets`] with the stylus's gimbal angles (radians), which turn the end-effector
    /// of a Cartesian drive whose scene says `wrist_from_gimbal` (and are ignored otherwise).
    pub fn targets_turned(&mut self, hand: &[f64; 3], gimbal: &[f64; 3]) -> &[f64] {
        match &mut self.kind {
            Kind::Joint(m) => {
                self.targets.clear();
                self.targets.extend_from_slice(&m.targets(hand));
            }
            Kind::Cartesian(c) => {
                let mut target = c.target_pose(hand);
                if c.wrist_from_gimbal {
                    target.rotation = c.turned(gimbal);
                }
                let mut q = std::mem::take(&mut c.q);
                let (reached, _) = c.ik().track(
                    &mut q,
                    &target,
                    c.hold_orientation,
                    IK_TOLERANCE,
                    c.iterations,
                );
                c.stats.controls += 1;
                c.stats.iterations += reached.iterations as u64;
                if reached.position_error_m >= IK_TOLERANCE.0
                    || reached.orientation_error_rad >= IK_TOLERANCE.1
                {
                    c.stats.unconverged += 1;
                }
                c.stats.worst_error_m = c.stats.worst_error_m.max(reached.position_error_m);
                for (t, &j) in self.targets.iter_mut().zip(&self.arm_joints) {
                    *t = q[j];
                }
                c.q = q;
            }
        }
        &self.targets
    }

    /// The operator's view of the arm at joint angles `arm_q` (the arm joints, in the scene's
    /// order; see the module docs).
    pub fn view(&self, arm_q: &[f64]) -> [f64; 3] {
        match &self.kind {
            Kind::Joint(_) => std::array::from_fn(|i| arm_q.get(i).copied().unwrap_or(0.0)),
            Kind::Cartesian(c) => c.hand_near(&c.end_effector(&self.arm_joints, arm_q)),
        }
    }

    /// Where the driven point is (world, metres) at arm joint angles `arm_q` (scene order), on a
    /// Cartesian drive; `None` on a joint mapping.
    pub fn end_effector(&self, arm_q: &[f64]) -> Option<[f64; 3]> {
        match &self.kind {
            Kind::Joint(_) => None,
            Kind::Cartesian(c) => {
                let p = c.end_effector(&self.arm_joints, arm_q);
                Some([p.x, p.y, p.z])
            }
        }
    }

    /// The view of the home pose: where the operator's hand starts.
    pub fn home_view(&self) -> [f64; 3] {
        self.view(&self.home)
    }

    /// The hand angles that ask for the driven point at `point` (world, metres) on a Cartesian
    /// drive (the task's grip points), or the stylus position beyond the Omni's reach that it
    /// would take; `None` on a joint mapping.
    pub fn hand_at(&self, point: &[f64; 3]) -> Option<Result<[f64; 3], omni::OutOfReach>> {
        match &self.kind {
            Kind::Joint(_) => None,
            Kind::Cartesian(c) => Some(omni::inverse_kinematics(
                &c.stylus_for(&Vector3::from(*point)),
            )),
        }
    }

    /// The end-effector point (world, metres) the hand angles `hand` ask for on a Cartesian
    /// drive; `None` on a joint mapping.
    pub fn point_for(&self, hand: &[f64; 3]) -> Option<[f64; 3]> {
        match &self.kind {
            Kind::Joint(_) => None,
            Kind::Cartesian(c) => {
                let p = c.point_for(hand);
                Some([p.x, p.y, p.z])
            }
        }
    }

    /// Whether the world point is inside the Cartesian drive's bounds (true without bounds, and
    /// on a joint mapping).
    pub fn within_bounds(&self, point: &[f64; 3]) -> bool {
        match &self.kind {
            Kind::Cartesian(c) => c
                .bounds
                .is_none_or(|[lo, hi]| (0..3).all(|i| (lo[i]..=hi[i]).contains(&point[i]))),
            Kind::Joint(_) => true,
        }
    }

    /// Whether this is a Cartesian drive.
    pub fn is_cartesian(&self) -> bool {
        matches!(self.kind, Kind::Cartesian(_))
    }

    /// The URDF joint of each arm servo.
    pub fn arm_joints(&self) -> &[usize] {
        &self.arm_joints
    }

    /// The arm's home pose (the arm joints).
    pub fn home(&self) -> &[f64] {
        &self.home
    }

    /// How the IK has done (zero for a joint mapping).
    pub fn ik_stats(&self) -> IkStats {
        match &self.kind {
            Kind::Joint(_) => IkStats::default(),
            Kind::Cartesian(c) => c.stats,
        }
    }
}

impl CartesianDrive {
    fn ik(&self) -> ChainIk<'_> {
        let mut ik = ChainIk::new(&self.model, self.link);
        ik.point = self.point;
        ik.joints.clone_from(&self.chain);
        ik.rest.clone_from(&self.rest);
        ik
    }

    /// The world point the hand angles ask for.
    fn point_for(&self, hand: &[f64; 3]) -> Vector3<f64> {
        self.centre + self.scale * (self.rotation * Vector3::from(omni::forward_kinematics(hand)))
    }

    /// The target the hand angles ask for (root frame): the driven point's position, kept in
    /// the bounds, and the orientation held.
    fn target_pose(&self, hand: &[f64; 3]) -> Isometry3<f64> {
        let mut p = self.point_for(hand);
        if let Some([lo, hi]) = self.bounds {
            for i in 0..3 {
                p[i] = p[i].clamp(lo[i], hi[i]);
            }
        }
        let p = self.base.inverse() * nalgebra::Point3::from(p);
        Isometry3::from_parts(Translation3::from(p.coords), self.orientation)
    }

    /// The held orientation (root frame) turned by the stylus's gimbal rotation, carried into
    /// the world by the stylus axes.
    fn turned(&self, gimbal: &[f64; 3]) -> UnitQuaternion<f64> {
        let stylus = UnitQuaternion::from_axis_angle(&-Vector3::y_axis(), gimbal[0])
            * UnitQuaternion::from_axis_angle(&-Vector3::x_axis(), gimbal[1])
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), gimbal[2]);
        let m = self.rotation;
        let world = m * stylus.to_rotation_matrix().matrix() * m.transpose();
        let world = UnitQuaternion::from_rotation_matrix(
            &nalgebra::Rotation3::from_matrix_unchecked(world),
        );
        self.base.rotation.inverse() * world * self.base.rotation * self.orientation
    }

    /// The driven point (world) at arm joint angles `arm_q` (in the order of `arm_joints`).
    fn end_effector(&self, arm_joints: &[usize], arm_q: &[f64]) -> Vector3<f64> {
        let mut q = vec![0.0; self.model.joints.len()];
        for (&j, &a) in arm_joints.iter().zip(arm_q) {
            q[j] = a;
        }
        let link = self.model.link_poses(&q)[self.link];
        (self.base * (link * nalgebra::Point3::from(self.point))).coords
    }

    /// The stylus position (Omni frame) that asks for world point `p`.
    fn stylus_for(&self, p: &Vector3<f64>) -> [f64; 3] {
        let s = self.rotation.transpose() * (p - self.centre) / self.scale;
        [s.x, s.y, s.z]
    }

    /// The hand angles that ask for world point `p`, pulled within the Omni's reach where the
    /// point is beyond it (the view of an arm the hand cannot follow).
    fn hand_near(&self, p: &Vector3<f64>) -> [f64; 3] {
        let s = self.stylus_for(p);
        let stylus = Vector3::from(s);
        omni::inverse_kinematics(&s).unwrap_or_else(|_| {
            // Joint 2 of the Omni is at (0, L2, −L1) from the stylus home; its reach is L1 + L2.
            let shoulder = Vector3::new(0.0, omni::L2, -omni::L1);
            let d = stylus - shoulder;
            let reach = 0.999 * (omni::L1 + omni::L2);
            let inside = shoulder + d * (reach / d.norm().max(reach));
            omni::inverse_kinematics(&[inside.x, inside.y, inside.z]).unwrap_or([0.0; 3])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn own_arm(cartesian: bool) -> (Scene, Model) {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/scenes");
        let mut scene =
            Scene::from_file(&std::path::Path::new(dir).join("pick_place.toml")).unwrap();
        if cartesian {
            scene.mapping = None;
            scene.cartesian = Some(crate::sim::scene::Cartesian {
                link: "wrist_link".into(),
                point_m: [0.05, 0.0, 0.0],
                scale: 2.0,
                centre_m: None,
                stylus_axes: ["y".into(), "z".into(), "x".into()],
                rest_rad: None,
                bounds_m: None,
                hold_orientation: false,
                wrist_from_gimbal: false,
                ik_iterations: 8,
            });
        }
        let model = scene.model().unwrap();
        (scene, model)
    }

    #[test]
    fn the_joint_mapping_is_the_scenes_mapping_and_its_view_the_joints() {
        let (scene, model) = own_arm(false);
        let mut d = Drive::new(&scene, &model).unwrap();
        let m = scene.mapping.unwrap();
        for hand in [[0.1, 0.2, 0.3], [-0.5, 1.0, -1.0], [9.0, -9.0, 9.0]] {
            assert_eq!(d.targets(&hand), &m.targets(&hand)[..]);
            assert_eq!(d.view(&m.targets(&hand)), m.targets(&hand));
        }
        assert_eq!(d.home_view(), scene.arm.home3());
        assert!(d.hand_at(&[0.2, 0.0, 0.1]).is_none() && !d.is_cartesian());
    }

    #[test]
    fn the_cartesian_mapping_moves_the_point_as_the_stylus_scaled() {
        let (scene, model) = own_arm(true);
        let mut d = Drive::new(&scene, &model).unwrap();
        let home = d.home_view();
        // At the hand's home angles (stylus at its home) the point is at the arm's home.
        let start = d.end_effector(d.home()).unwrap();
        assert!((0..3).all(|i| (d.point_for(&home).unwrap()[i] - start[i]).abs() < 1e-9));
        // The stylus 1 cm toward the user (Omni +z) asks for the point 2 cm along world +x.
        let stylus = omni::forward_kinematics(&home);
        let moved = omni::inverse_kinematics(&[stylus[0], stylus[1], stylus[2] + 0.01]).unwrap();
        let p = d.point_for(&moved).unwrap();
        let p0 = d.point_for(&home).unwrap();
        assert!((p[0] - p0[0] - 0.02).abs() < 1e-9 && (p[1] - p0[1]).abs() < 1e-9);
        // Followed over a few controls, the arm's point gets there and is seen as that hand.
        let mut t = Vec::new();
        for _ in 0..10 {
            t = d.targets(&moved).to_vec();
        }
        let e = d.end_effector(&t).unwrap();
        assert!((0..3).all(|i| (e[i] - p[i]).abs() < 1e-5), "{e:?} vs {p:?}");
        let v = d.view(&t);
        assert!(
            (0..3).all(|i| (v[i] - moved[i]).abs() < 1e-3),
            "{v:?} vs {moved:?}"
        );
        // Its hand_at inverts point_for.
        let back = d.hand_at(&p).unwrap().unwrap();
        assert!((0..3).all(|i| (back[i] - moved[i]).abs() < 1e-9));
    }

    #[test]
    fn a_chain_that_is_not_the_arm_joints_is_refused() {
        let (mut scene, model) = own_arm(true);
        scene.arm.joints.pop();
        scene.arm.home_rad.pop();
        let e = Drive::new(&scene, &model).unwrap_err();
        assert!(matches!(e, DriveError::Chain { .. }), "{e}");
        assert!(e.to_string().contains("elbow_pitch"), "{e}");
    }
}
