//! Position inverse kinematics of a URDF chain: the joint angles that put a point of a link at
//! a target, by damped least squares on the model's forward kinematics (finite-difference
//! Jacobian). Used to script trajectories and by the scripted operator.

use nalgebra::{Isometry3, Matrix3, Point3, Vector3};

use super::urdf::Model;

/// Why no solution was found.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("no joint angles put the point within {tolerance_m} m of the target (closest {residual_m:.4} m)")]
pub struct IkError {
    /// The tolerance asked for.
    pub tolerance_m: f64,
    /// The closest distance reached.
    pub residual_m: f64,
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
        for _ in 0..200 {
            let p = self.position(&q);
            let e: Vector3<f64> = target - p;
            best = best.min(e.norm());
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
            for (c, &j) in self.joints.iter().enumerate() {
                let (lo, hi) = self.model.joints[j].limits;
                q[j] = (q[j] + step[c].clamp(-0.3, 0.3)).clamp(lo, hi);
            }
        }
        Err(IkError {
            tolerance_m,
            residual_m: best,
        })
    }
}
