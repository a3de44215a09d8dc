//! Kinematics of the Phantom Omni's first three joints.
//!
//! Forward kinematics of the stylus tip relative to its home position, with θ in radians in the
//! HDAPI joint-angle convention (θ3 absolute, not relative to θ2), from Harders et al., "Calibrating
//! an Omni haptic device", IEEE TVCG 2009, as used by the Ubitrack haptic calibration code:
//!
//! ```text
//! x = −(l1·cos θ2 + l2·sin θ3)·sin θ1
//! y =   l1·sin θ2 − l2·cos θ3 + l2
//! z = −l1 + (l1·cos θ2 + l2·sin θ3)·cos θ1          l1 = l2 = 0.13335 m
//! ```
//!
//! At θ = 0 the tip is at the origin: link 1 is horizontal, link 2 hangs straight down.

use nalgebra::{Matrix3, Vector3};

/// Length of the Omni's first link, metres (133.35 mm).
pub const L1: f64 = 0.13335;
/// Length of the Omni's second link, metres (133.35 mm).
pub const L2: f64 = 0.13335;

/// Stylus position (m) for the joint angles `q` (rad).
#[inline]
pub fn forward_kinematics(q: &[f64; 3]) -> [f64; 3] {
    let (s1, c1) = q[0].sin_cos();
    let (s2, c2) = q[1].sin_cos();
    let (s3, c3) = q[2].sin_cos();
    fk_trig(s1, c1, s2, c2, s3, c3)
}

/// Forward kinematics from precomputed sines and cosines.
#[inline]
pub(crate) fn fk_trig(s1: f64, c1: f64, s2: f64, c2: f64, s3: f64, c3: f64) -> [f64; 3] {
    let a = L1 * c2 + L2 * s3;
    [-a * s1, L1 * s2 - L2 * c3 + L2, -L1 + a * c1]
}

/// The Jacobian ∂(x, y, z)/∂(θ1, θ2, θ3) of [`forward_kinematics`].
#[inline]
pub fn jacobian(q: &[f64; 3]) -> Matrix3<f64> {
    let (s1, c1) = q[0].sin_cos();
    let (s2, c2) = q[1].sin_cos();
    let (s3, c3) = q[2].sin_cos();
    let a = L1 * c2 + L2 * s3;
    Matrix3::new(
        -a * c1,
        L1 * s2 * s1,
        -L2 * c3 * s1,
        0.0,
        L1 * c2,
        L2 * s3,
        -a * s1,
        -L1 * s2 * c1,
        L2 * c3 * c1,
    )
}

/// Why a stylus position has no joint-angle solution.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("stylus position ({:.4}, {:.4}, {:.4}) m is out of the Omni's reach", .0[0], .0[1], .0[2])]
pub struct OutOfReach(pub [f64; 3]);

/// Inverse kinematics: the joint angles that put the stylus at `p` (m), on the Omni's elbow
/// branch (link 2 below link 1, as at home), with θ1 in (−π, π].
pub fn inverse_kinematics(p: &[f64; 3]) -> Result<[f64; 3], OutOfReach> {
    let (x, y, z) = (p[0], p[1], p[2]);
    // In the vertical plane of the arm: horizontal reach r, height h of the tip above joint 2.
    let theta1 = (-x).atan2(z + L1);
    let r = x.hypot(z + L1);
    let h = y - L2;
    // Link 1 points along (cos θ2, sin θ2); link 2 along (sin θ3, −cos θ3) = angle θ3 − π/2.
    let d2 = r * r + h * h;
    let c = (d2 - L1 * L1 - L2 * L2) / (2.0 * L1 * L2);
    if !(-1.0..=1.0).contains(&c) || !c.is_finite() {
        return Err(OutOfReach(*p));
    }
    // Relative angle of link 2 to link 1, negative: the elbow branch of the home pose (−π/2).
    let delta = -c.acos();
    let theta2 = h.atan2(r) - (L2 * delta.sin()).atan2(L1 + L2 * delta.cos());
    let theta3 = theta2 + delta + std::f64::consts::FRAC_PI_2;
    Ok([theta1, theta2, theta3])
}

/// HDAPI joint angles (θ3 absolute) as the relative angles of `robots/omni.urdf`'s
/// `joint1`, `joint2`, `joint3`: (θ1, θ2, θ3 − θ2).
#[inline]
pub fn hdapi_to_urdf(q: &[f64; 3]) -> [f64; 3] {
    [q[0], q[1], q[2] - q[1]]
}

/// [`forward_kinematics`] as an nalgebra vector.
#[inline]
pub fn fk_vec(q: &Vector3<f64>) -> Vector3<f64> {
    Vector3::from(forward_kinematics(&[q[0], q[1], q[2]]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn home_is_origin() {
        let p = forward_kinematics(&[0.0; 3]);
        assert!(p.iter().all(|v| v.abs() < 1e-15));
    }

    proptest! {
        #[test]
        fn ik_inverts_fk(t1 in -1.0f64..1.0, t2 in -0.3f64..1.2, t3 in -0.6f64..1.0) {
            // Keep the elbow on the home branch: link 2 below link 1 (θ3 − θ2 in (−π/2, π/2)).
            prop_assume!((t3 - t2).abs() < 1.4);
            prop_assume!(t2.cos() + t3.sin() > 0.05);
            let q = [t1, t2, t3];
            let p = forward_kinematics(&q);
            let back = inverse_kinematics(&p).unwrap();
            let p2 = forward_kinematics(&back);
            for i in 0..3 {
                prop_assert!((p[i] - p2[i]).abs() < 1e-12);
                prop_assert!((q[i] - back[i]).abs() < 1e-9, "{q:?} vs {back:?}");
            }
        }

        #[test]
        fn jacobian_matches_finite_differences(t1 in -2.0f64..2.0, t2 in -1.0f64..1.5, t3 in -1.0f64..1.5) {
            let q = [t1, t2, t3];
            let j = jacobian(&q);
            let h = 1e-6;
            for c in 0..3 {
                let mut qp = q; qp[c] += h;
                let mut qm = q; qm[c] -= h;
                let (fp, fm) = (forward_kinematics(&qp), forward_kinematics(&qm));
                for r in 0..3 {
                    let fd = (fp[r] - fm[r]) / (2.0 * h);
                    prop_assert!((fd - j[(r, c)]).abs() < 1e-8);
                }
            }
        }
    }

    #[test]
    fn far_point_is_out_of_reach() {
        assert!(inverse_kinematics(&[1.0, 0.0, 0.0]).is_err());
    }
}
