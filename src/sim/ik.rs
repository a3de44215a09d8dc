//! Position inverse kinematics of a URDF chain: the joint angles that put a point of a link at
//! a target, by damped least squares on the model's forward kinematics (finite-difference
//! Jacobian). Used to script trajectories and by the scripted operator.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use super::urdf::{JointKind, Model};

/// Why no solution was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("no joint angles put the point within {tolerance_m} m of the target (closest {residual_m:.4} m{}){}", binding(.at_limits), fix(.at_limits))]
pub struct IkError {
    /// The tolerance asked for.
    pub tolerance_m: f64,
    /// The closest distance reached.
    pub residual_m: f64,
    /// The joints at one of their limits where it came closest: (name, "lower" or "upper", the
    /// limit), the ones that bind.
    pub at_limits: Vec<(String, &'static str, f64)>,
}

fn binding(at: &[(String, &'static str, f64)]) -> String {
    at.iter()
        .map(|(j, side, v)| format!(", `{j}` at its {side} limit {v:.3}"))
        .collect()
}

fn fix(at: &[(String, &'static str, f64)]) -> &'static str {
    match at.is_empty() {
        true => {
            ": the point is beyond the arm's reach; move it, or the arm's base (`[arm] base_m`)"
        }
        false => ": move the point, or the arm's base (`[arm] base_m`), or widen the binding limit",
    }
}

/// The moved joints of `q` within `1e-4` of a limit: (name, "lower" or "upper", the limit).
pub fn limits_met(model: &Model, joints: &[usize], q: &[f64]) -> Vec<(String, &'static str, f64)> {
    joints
        .iter()
        .filter_map(|&j| {
            let joint = &model.joints[j];
            let (lo, hi) = joint.limits;
            let v = q.get(j).copied()?;
            if lo.is_finite() && v <= lo + 1e-4 {
                Some((joint.name.clone(), "lower", lo))
            } else if hi.is_finite() && v >= hi - 1e-4 {
                Some((joint.name.clone(), "upper", hi))
            } else {
                None
            }
        })
        .collect()
}

/// A point of a link, positioned by three joints.
#[derive(Debug, Clone)]
pub struct PointIk<'a> {
    /// The model.
    pub model: &'a Model,
    /// The base pose of the model in the world.
    pub base: Isometry3<f64>,
    /// The three joints moved (indices into `model.joints`).
    pub joints: [usize; 3],
    /// The link carrying the point.
    pub link: usize,
    /// The point in that link's frame.
    pub point: Point3<f64>,
}

impl PointIk<'_> {
    /// Where the point is for joint positions `q` (all joints, indexed like `model.joints`).
    pub fn position(&self, q: &[f64]) -> Point3<f64> {
        self.base * (self.model.link_poses(q)[self.link] * self.point)
    }

    /// Solve from `start` (all joints; the three moved ones are the initial guess); returns all
    /// joints with the three solved, within the joint limits.
    pub fn solve(
        &self,
        start: &[f64],
        target: &Point3<f64>,
        tolerance_m: f64,
    ) -> Result<Vec<f64>, IkError> {
        let mut q = start.to_vec();
        let mut best = f64::INFINITY;
        let mut best_q = q.clone();
        for _ in 0..200 {
            let p = self.position(&q);
            let e: Vector3<f64> = target - p;
            if e.norm() < best {
                best = e.norm();
                best_q.clone_from(&q);
            }
            if e.norm() < tolerance_m {
                return Ok(q);
            }
            let mut jac = Matrix3::zeros();
            let h = 1e-6;
            for (c, &j) in self.joints.iter().enumerate() {
                let mut qp = q.clone();
                qp[j] += h;
                let d = (self.position(&qp) - p) / h;
                jac.set_column(c, &d);
            }
            let lambda = 1e-3;
            let jt = jac.transpose();
            let step = match (jac * jt + Matrix3::identity() * lambda * lambda).try_inverse() {
                Some(inv) => jt * inv * e,
                None => break,
            };
            step_within_limits(self.model, &self.joints, &mut q, |c| step[c], 0.3);
        }
        Err(IkError {
            tolerance_m,
            residual_m: best,
            at_limits: limits_met(self.model, &self.joints, &best_q),
        })
    }
}

/// Move each of `joints` (indices into `q`, all joints) by its `step` (by its position in
/// `joints`), bounded to ±`bound`, and clamp it to its limits.
fn step_within_limits(
    model: &Model,
    joints: &[usize],
    q: &mut [f64],
    step: impl Fn(usize) -> f64,
    bound: f64,
) {
    for (c, &j) in joints.iter().enumerate() {
        let (lo, hi) = model.joints[j].limits;
        q[j] = (q[j] + step(c).clamp(-bound, bound)).clamp(lo, hi);
    }
}

/// Pose inverse kinematics of a URDF chain with any number of joints (the arms people have: a
/// Panda's 7, an xArm's 6): the joint positions that put a link's frame at a target position and,
/// optionally, orientation, by damped least squares on the model's analytic Jacobian, within the
/// joint limits, with the redundancy resolved toward a rest pose (a null-space step).
///
/// Each iteration: the error e = [p* − p; w·θ] (θ the rotation vector from the link's orientation
/// to the target's, w in metres per radian), the Jacobian J = [Jv; w·Jω] of the chain's joints
/// (revolute: Jv = a × (p − pj), Jω = a; prismatic: Jv = a), the step
/// Δq = Jᵀ(JJᵀ + λ²I)⁻¹ e + (I − J⁺J)·k·(q_rest − q) (J⁺ the exact pseudo-inverse, so that the
/// rest step leaves the task alone), each joint's step bounded and its position clamped to its
/// limits. Warm-started from the previous solution, a control tick needs a few
/// iterations.
#[derive(Debug, Clone)]
pub struct ChainIk<'a> {
    /// The model.
    pub model: &'a Model,
    /// The link whose frame is placed (the end effector).
    pub link: usize,
    /// The point of the link that the target's translation is for, in the link's frame
    /// (default: its origin).
    pub point: Vector3<f64>,
    /// The chain's moved joints, root outwards (revolute, continuous and prismatic, not mimics).
    pub joints: Vec<usize>,
    /// The rest pose the redundancy is drawn to (all joints).
    pub rest: Vec<f64>,
    /// The damping λ (default 0.02).
    pub damping: f64,
    /// Metres per radian of orientation error (default 0.2: a radian counts as 20 cm).
    pub orientation_weight: f64,
    /// Gain of the step toward the rest pose (default 0.1).
    pub rest_gain: f64,
}

/// What [`ChainIk::solve`] reached.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainSolution {
    /// All joints, the chain's solved.
    pub q: Vec<f64>,
    /// Iterations taken.
    pub iterations: usize,
    /// Remaining position error, metres.
    pub position_error_m: f64,
    /// Remaining orientation error, radians (0 when orientation was not asked for).
    pub orientation_error_rad: f64,
}

impl<'a> ChainIk<'a> {
    /// The chain from the model's root to `link`, resting at the middle of each limited joint's
    /// range (0 for an unlimited one).
    pub fn new(model: &'a Model, link: usize) -> Self {
        let mut joints = Vec::new();
        let mut at = link;
        while let Some(ji) = model.joints.iter().position(|j| j.child == at) {
            let j = &model.joints[ji];
            if j.kind != JointKind::Fixed && j.mimic.is_none() {
                joints.push(ji);
            }
            at = j.parent;
        }
        joints.reverse();
        let rest = model
            .joints
            .iter()
            .map(|j| {
                if j.limits.0.is_finite() && j.limits.1.is_finite() {
                    0.5 * (j.limits.0 + j.limits.1)
                } else {
                    0.0
                }
            })
            .collect();
        ChainIk {
            model,
            link,
            point: Vector3::zeros(),
            joints,
            rest,
            damping: 0.02,
            orientation_weight: 0.2,
            rest_gain: 0.1,
        }
    }

    /// The link's pose in the model's root frame for joint positions `q` (all joints).
    pub fn pose(&self, q: &[f64]) -> Isometry3<f64> {
        self.model.link_poses(q)[self.link]
    }

    /// The chain's Jacobian at link poses `poses` for the point `at` (root frame): three rows of
    /// its velocity per joint rate, then, with `orientation`, three of the link's angular
    /// velocity weighted by [`ChainIk::orientation_weight`].
    pub fn jacobian(
        &self,
        poses: &[Isometry3<f64>],
        at: &Vector3<f64>,
        orientation: bool,
    ) -> nalgebra::DMatrix<f64> {
        let rows = if orientation { 6 } else { 3 };
        let mut jac = nalgebra::DMatrix::<f64>::zeros(rows, self.joints.len());
        for (c, &ji) in self.joints.iter().enumerate() {
            let j = &self.model.joints[ji];
            let frame = poses[j.child];
            let a = frame.rotation * j.axis.into_inner();
            let (jv, jw) = match j.kind {
                JointKind::Prismatic => (a, Vector3::zeros()),
                _ => (a.cross(&(at - frame.translation.vector)), a),
            };
            for r in 0..3 {
                jac[(r, c)] = jv[r];
                if orientation {
                    jac[(r + 3, c)] = self.orientation_weight * jw[r];
                }
            }
        }
        jac
    }

    /// Solve from `start` (all joints) for `target` (in the root frame), its orientation too
    /// when `orientation` is set, to within `tolerance_m` and `tolerance_rad`, in at most
    /// `max_iterations`; the best reached is in the error when it does not get there.
    pub fn solve(
        &self,
        start: &[f64],
        target: &Isometry3<f64>,
        orientation: bool,
        tolerance: (f64, f64),
        max_iterations: usize,
    ) -> Result<ChainSolution, IkError> {
        let mut q = start.to_vec();
        let (reached, best) = self.track(&mut q, target, orientation, tolerance, max_iterations);
        if reached.position_error_m < tolerance.0 && reached.orientation_error_rad < tolerance.1 {
            Ok(ChainSolution { q, ..reached })
        } else {
            Err(IkError {
                tolerance_m: tolerance.0,
                residual_m: best,
                at_limits: limits_met(self.model, &self.joints, &q),
            })
        }
    }

    /// Iterate from `q` (all joints, updated in place) toward `target` as [`ChainIk::solve`]
    /// does, stopping within tolerance or after `max_iterations`: the tracking form, for a
    /// controller that warm-starts each tick from the last and must have joint targets whether
    /// or not this tick's target is reached. Returns the errors where it stopped (its `q` left
    /// empty: the angles are in `q`) and the smallest position error met on the way.
    pub fn track(
        &self,
        q: &mut [f64],
        target: &Isometry3<f64>,
        orientation: bool,
        (tolerance_m, tolerance_rad): (f64, f64),
        max_iterations: usize,
    ) -> (ChainSolution, f64) {
        use nalgebra::DVector;
        let n = self.joints.len();
        let rows = if orientation { 6 } else { 3 };
        let w = self.orientation_weight;
        let mut best = f64::INFINITY;
        let mut last = (0, f64::INFINITY, f64::INFINITY);
        for it in 0..=max_iterations {
            let poses = self.model.link_poses(q);
            let ee = poses[self.link];
            let at = (ee * nalgebra::Point3::from(self.point)).coords;
            let ep = target.translation.vector - at;
            let ew = if orientation {
                (target.rotation * ee.rotation.inverse()).scaled_axis()
            } else {
                Vector3::zeros()
            };
            best = best.min(ep.norm());
            last = (it, ep.norm(), ew.norm());
            if (ep.norm() < tolerance_m && ew.norm() < tolerance_rad) || it == max_iterations {
                break;
            }
            let jac = self.jacobian(&poses, &at, orientation);
            let mut e = DVector::<f64>::zeros(rows);
            for r in 0..3 {
                e[r] = ep[r];
                if orientation {
                    e[r + 3] = w * ew[r];
                }
            }
            let jt = jac.transpose();
            let mut m = &jac * &jt;
            for r in 0..rows {
                m[(r, r)] += self.damping * self.damping;
            }
            let Some(m_inv) = m.try_inverse() else { break };
            let pinv = &jt * m_inv;
            let mut dq = &pinv * e;
            let mut to_rest = DVector::<f64>::zeros(n);
            for (c, &ji) in self.joints.iter().enumerate() {
                to_rest[c] = self.rest_gain * (self.rest[ji] - q[ji]);
            }
            // The rest step projected on the Jacobian's null space with the exact (undamped)
            // pseudo-inverse: with the damped one it leaks into the task and leaves an error.
            let Ok(exact) = jac.clone().svd(true, true).pseudo_inverse(1e-9) else {
                break;
            };
            dq += &to_rest - &exact * (&jac * &to_rest);
            step_within_limits(self.model, &self.joints, q, |c| dq[c], 0.2);
        }
        (
            ChainSolution {
                q: Vec::new(),
                iterations: last.0,
                position_error_m: last.1,
                orientation_error_rad: last.2,
            },
            best,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn arm() -> Model {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots/arm.urdf");
        Model::from_file(&path).unwrap()
    }

    #[test]
    fn an_unreachable_point_says_whether_a_limit_binds_and_what_to_change() {
        let m = arm();
        let j = |n: &str| m.joint(n).unwrap();
        let ik = PointIk {
            model: &m,
            base: Isometry3::identity(),
            joints: [j("base_yaw"), j("shoulder_pitch"), j("elbow_pitch")],
            link: m.link("wrist_link").unwrap(),
            point: Point3::new(0.065, 0.0, 0.0),
        };
        let start = vec![0.0; m.joints.len()];
        // Two metres out: beyond the 0.56 m reach whatever the limits.
        let far = ik
            .solve(&start, &Point3::new(2.0, 0.0, 0.13), 1e-3)
            .unwrap_err();
        assert!(far.residual_m > 1.0, "{far}");
        assert!(far.to_string().contains("beyond the arm's reach"), "{far}");
        // Straight down through the table at the base: the shoulder stops at its lower limit.
        let low = ik
            .solve(&start, &Point3::new(0.3, 0.0, -0.4), 1e-3)
            .unwrap_err();
        let text = low.to_string();
        assert!(
            low.at_limits.iter().any(|(_, side, _)| *side == "lower"),
            "{text}"
        );
        assert!(
            text.contains("at its lower limit") && text.contains("widen"),
            "{text}"
        );
    }
}
