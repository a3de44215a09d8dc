//! A hand moved by rates, for the devices that report how far they are pushed rather than where
//! they are (the browser's keys and tilt, a gamepad's sticks, a 3D mouse's puck): [`RateHand`]
//! integrates joint rates or a stylus velocity into the Omni's three joint angles (and its gimbal
//! angles), inside the input guard's joint ranges, so that such a device reports what the Omni
//! would and the scene's joint or Cartesian mapping takes it as it takes the Omni.

use super::DeviceState;
use crate::filters::omni;

/// How far a rate-moved hand may go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandLimits {
    /// The joint ranges the hand stays in, radians (default: the input guard's, less 0.02).
    pub joint_range_rad: [(f64, f64); 3],
    /// The gimbal's angles stay within ± this, radians (default π/2).
    pub gimbal_rad: f64,
}

impl Default for HandLimits {
    fn default() -> Self {
        let guard = super::guard::GuardConfig::default().joint_range_rad;
        HandLimits {
            joint_range_rad: guard.map(|(lo, hi)| (lo + 0.02, hi - 0.02)),
            gimbal_rad: std::f64::consts::FRAC_PI_2,
        }
    }
}

/// The Omni's joint angles a rate device has reached (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct RateHand {
    q: [f64; 3],
    gimbal: [f64; 3],
    limits: HandLimits,
    /// The loop time of the last read ([`RateHand::since_last`]).
    last_read: Option<f64>,
}

/// Damping of the stylus-velocity step near the Omni's singular poses, metres: the step is the
/// damped least-squares solution `Jᵀ(JJᵀ + λ²I)⁻¹·v·dt`, which is `J⁻¹·v·dt` away from them and
/// stays bounded at them.
const DAMPING_M: f64 = 0.01;

impl RateHand {
    /// A hand at the joint angles `start` (clamped into the ranges).
    pub fn new(start: [f64; 3], limits: HandLimits) -> Self {
        let r = limits.joint_range_rad;
        RateHand {
            q: std::array::from_fn(|i| start[i].clamp(r[i].0, r[i].1)),
            gimbal: [0.0; 3],
            limits,
            last_read: None,
        }
    }

    /// The seconds since the last read, taking `now` (loop time) as this one's: 0 at the first,
    /// and at most 0.05 (a stalled loop does not make one leap of a long rate).
    pub fn since_last(&mut self, now: f64) -> f64 {
        let dt = self.last_read.map_or(0.0, |t| (now - t).clamp(0.0, 0.05));
        self.last_read = Some(now);
        dt
    }

    /// The joint angles now, radians.
    pub fn joints(&self) -> [f64; 3] {
        self.q
    }

    /// Move the joints by `delta` radians, each held inside its range.
    pub fn nudge(&mut self, delta: [f64; 3]) {
        let r = self.limits.joint_range_rad;
        for (i, d) in delta.iter().enumerate() {
            if d.is_finite() {
                self.q[i] = (self.q[i] + d).clamp(r[i].0, r[i].1);
            }
        }
    }

    /// Turn the joints at `rate_rad_s` for `dt` seconds.
    pub fn turn(&mut self, rate_rad_s: [f64; 3], dt: f64) {
        self.nudge(rate_rad_s.map(|r| r * dt));
    }

    /// Move the stylus at `velocity_m_s` (the Omni's frame: x right, y up, z toward the user)
    /// for `dt` seconds; the joints stay in their ranges (a joint at its end holds there, and
    /// the stylus then moves as far as the others take it).
    pub fn translate(&mut self, velocity_m_s: [f64; 3], dt: f64) {
        if velocity_m_s.iter().any(|v| !v.is_finite()) || !dt.is_finite() || dt <= 0.0 {
            return;
        }
        let d = nalgebra::Vector3::from(velocity_m_s) * dt;
        let j = omni::jacobian(&self.q);
        let jjt = j * j.transpose() + nalgebra::Matrix3::identity() * (DAMPING_M * DAMPING_M);
        if let Some(inv) = jjt.try_inverse() {
            let dq = j.transpose() * inv * d;
            self.nudge([dq[0], dq[1], dq[2]]);
        }
    }

    /// Turn the gimbal at `rate_rad_s` for `dt` seconds, each angle within the limit.
    pub fn twist(&mut self, rate_rad_s: [f64; 3], dt: f64) {
        let g = self.limits.gimbal_rad;
        for (a, r) in self.gimbal.iter_mut().zip(rate_rad_s) {
            if r.is_finite() && dt.is_finite() {
                *a = (*a + r * dt).clamp(-g, g);
            }
        }
    }

    /// What the Omni would report at this pose, read at loop time `now`.
    pub fn state(&self, now: f64, buttons: u32) -> DeviceState {
        DeviceState {
            t: now,
            device_t: now,
            joints: self.q,
            gimbal: self.gimbal,
            stylus_m: omni::forward_kinematics(&self.q),
            buttons,
        }
    }
}

/// An axis value in [−1, 1] with a dead band: zero within `dead_band` of the centre, rising
/// linearly to ±1 at full deflection (so a small push past the band is a small rate, not a jump).
pub fn dead_banded(v: f64, dead_band: f64) -> f64 {
    if !v.is_finite() {
        return 0.0;
    }
    let v = v.clamp(-1.0, 1.0);
    let band = dead_band.clamp(0.0, 0.99);
    let over = (v.abs() - band).max(0.0) / (1.0 - band);
    v.signum() * over
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stylus_velocity_moves_the_stylus_that_way_and_the_ranges_hold() {
        let limits = HandLimits::default();
        let mut h = RateHand::new([0.0, 0.8, 0.0], limits);
        let p0 = h.state(0.0, 0).stylus_m;
        for _ in 0..100 {
            h.translate([0.05, 0.0, 0.0], 0.001);
        }
        let p1 = h.state(0.0, 0).stylus_m;
        // 5 mm to the right, nearly nothing else.
        assert!((p1[0] - p0[0] - 0.005).abs() < 2e-4, "{p0:?} → {p1:?}");
        assert!((p1[1] - p0[1]).abs() < 2e-4 && (p1[2] - p0[2]).abs() < 2e-4);
        // Toward the user, far past reach: the joints stay in their ranges, nothing blows up.
        for _ in 0..20000 {
            h.translate([0.0, 0.0, 0.2], 0.001);
        }
        let q = h.joints();
        for (a, (lo, hi)) in q.iter().zip(limits.joint_range_rad) {
            assert!(*a >= lo && *a <= hi, "{q:?}");
        }
        assert!(
            h.state(0.0, 0).stylus_m[2] > p1[2] + 0.02,
            "{:?}",
            h.state(0.0, 0)
        );
        // Nonsense moves nothing.
        let before = h.joints();
        h.translate([f64::NAN, 0.0, 0.0], 0.001);
        h.translate([0.1, 0.0, 0.0], -1.0);
        assert_eq!(h.joints(), before);
    }

    #[test]
    fn joint_rates_stop_at_the_ranges_and_the_dead_band_rises_from_zero() {
        let limits = HandLimits::default();
        let mut h = RateHand::new([0.0, 0.8, 0.0], limits);
        h.turn([0.8, 0.0, 0.0], 0.05);
        assert!((h.joints()[0] - 0.04).abs() < 1e-12);
        h.turn([100.0, 0.0, 0.0], 1.0);
        assert_eq!(h.joints()[0], limits.joint_range_rad[0].1);
        h.twist([10.0, -10.0, 0.0], 1.0);
        let s = h.state(0.0, 1);
        assert_eq!(s.gimbal[0], limits.gimbal_rad);
        assert_eq!(s.gimbal[1], -limits.gimbal_rad);
        assert!(s.is_plausible());
        assert_eq!(dead_banded(0.05, 0.1), 0.0);
        assert!((dead_banded(0.55, 0.1) - 0.5).abs() < 1e-12);
        assert_eq!(dead_banded(-3.0, 0.1), -1.0);
        assert_eq!(dead_banded(f64::NAN, 0.1), 0.0);
    }
}
