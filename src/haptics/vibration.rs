//! Vibration feedback: what the operator feels while the gripper's fingers touch the object
//! (thesis 3.2: "users can feel the vibration when the fingers touch the objects").
//!
//! While contact lasts, the device renders a sinusoidal force along a fixed axis:
//!
//! ```text
//! F(t) = A(t) · sin(2π f (t − t_on)) · axis
//! A(t) = min(A_max, (a0 + k·F_contact) · (1 + burst · e^(−(t − t_on)/τ_burst)))
//! ```
//!
//! at f in the 100–300 Hz band where the skin's Pacinian receptors are most sensitive (Bolanowski
//! et al., JASA 1988: threshold lowest near 250 Hz), with an amplitude that rises with the contact
//! force and a short onset burst that marks the moment of touch; the result is clamped to the
//! device's continuous force by the device layer. The contact force and onset come from the
//! downlink feedback, so the vibration is delayed like the video.

use serde::{Deserialize, Serialize};

use crate::text::Invalid;

/// Parameters of the vibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VibrationConfig {
    /// Frequency, Hz, in 100..=300 (default: 250).
    pub frequency_hz: f64,
    /// Amplitude at zero contact force, N (default: 0.15).
    pub base_amplitude_n: f64,
    /// Amplitude added per newton of contact force, N/N (default: 0.02).
    pub gain_per_n: f64,
    /// Largest amplitude, onset burst included, N (default: 0.6; the device clamps further).
    pub max_amplitude_n: f64,
    /// Extra relative amplitude at the onset (default: 1.0: double amplitude at first touch).
    pub burst: f64,
    /// Decay time of the onset burst, seconds (default: 0.03).
    pub burst_s: f64,
    /// Direction of the vibration in the device frame (default: vertical, [0, 1, 0]).
    pub axis: [f64; 3],
}

impl Default for VibrationConfig {
    fn default() -> Self {
        VibrationConfig {
            frequency_hz: 250.0,
            base_amplitude_n: 0.15,
            gain_per_n: 0.02,
            max_amplitude_n: 0.6,
            burst: 1.0,
            burst_s: 0.03,
            axis: [0.0, 1.0, 0.0],
        }
    }
}

impl VibrationConfig {
    /// Check the domain of every value.
    pub fn validate(&self) -> Result<(), Invalid> {
        if !(100.0..=300.0).contains(&self.frequency_hz) {
            return Err(Invalid::new(
                "vibration.frequency_hz",
                format!("must be in 100..=300 (got {})", self.frequency_hz),
            ));
        }
        for (k, v) in [
            ("vibration.base_amplitude_n", self.base_amplitude_n),
            ("vibration.gain_per_n", self.gain_per_n),
            ("vibration.max_amplitude_n", self.max_amplitude_n),
            ("vibration.burst", self.burst),
            ("vibration.burst_s", self.burst_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Invalid::new(
                    k,
                    format!("must be finite and >= 0 (got {v})"),
                ));
            }
        }
        let n = self.axis.iter().map(|a| a * a).sum::<f64>().sqrt();
        if !(n > 0.0 && n.is_finite()) {
            return Err(Invalid::new("vibration.axis", "must be a non-zero vector"));
        }
        Ok(())
    }
}

/// The vibration renderer: feed it the contact state, ask it for the force at any time.
#[derive(Debug, Clone)]
pub struct Vibration {
    config: VibrationConfig,
    axis: [f64; 3],
    onset: Option<f64>,
    contact_n: f64,
}

impl Vibration {
    /// A renderer with `config` (validated).
    pub fn new(config: &VibrationConfig) -> Result<Self, Invalid> {
        config.validate()?;
        let n = config.axis.iter().map(|a| a * a).sum::<f64>().sqrt();
        Ok(Vibration {
            config: *config,
            axis: config.axis.map(|a| a / n),
            onset: None,
            contact_n: 0.0,
        })
    }

    /// The contact as the feedback reports it at time `t`: touching or not, and its force.
    pub fn set_contact(&mut self, t: f64, touching: bool, force_n: f64) {
        match (touching, self.onset) {
            (true, None) => self.onset = Some(t),
            (false, Some(_)) => self.onset = None,
            _ => {}
        }
        self.contact_n = if touching && force_n.is_finite() {
            force_n.max(0.0)
        } else {
            0.0
        };
    }

    /// Whether a contact is being rendered.
    pub fn active(&self) -> bool {
        self.onset.is_some()
    }

    /// The force to render at time `t`, newtons.
    pub fn force(&self, t: f64) -> [f64; 3] {
        let Some(t_on) = self.onset else {
            return [0.0; 3];
        };
        let c = &self.config;
        let dt = (t - t_on).max(0.0);
        let level = c.base_amplitude_n + c.gain_per_n * self.contact_n;
        let a =
            (level * (1.0 + c.burst * (-dt / c.burst_s.max(1e-6)).exp())).min(c.max_amplitude_n);
        let s = a * (std::f64::consts::TAU * c.frequency_hz * dt).sin();
        [self.axis[0] * s, self.axis[1] * s, self.axis[2] * s]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn peak(v: &Vibration, from: f64, to: f64) -> f64 {
        (0..=((to - from) * 20_000.0) as usize)
            .map(|k| v.force(from + k as f64 / 20_000.0)[1].abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn silent_without_contact_and_vibrates_at_the_configured_frequency() {
        let mut v = Vibration::new(&VibrationConfig::default()).unwrap();
        assert_eq!(v.force(1.0), [0.0; 3]);
        v.set_contact(1.0, true, 5.0);
        // Zero crossings over 0.2 s of steady vibration: 2 per period.
        let mut crossings = 0;
        let mut prev = v.force(1.1)[1];
        for k in 1..=4000 {
            let f = v.force(1.1 + k as f64 * 0.2 / 4000.0)[1];
            if (f > 0.0) != (prev > 0.0) {
                crossings += 1;
            }
            prev = f;
        }
        assert!(
            (crossings as f64 / 2.0 / 0.2 - 250.0).abs() <= 5.0,
            "{crossings} crossings"
        );
        v.set_contact(2.0, false, 0.0);
        assert_eq!(v.force(2.001), [0.0; 3]);
    }

    #[test]
    fn amplitude_rises_with_force_and_bursts_at_onset() {
        let c = VibrationConfig::default();
        let mut soft = Vibration::new(&c).unwrap();
        soft.set_contact(0.0, true, 1.0);
        let mut hard = Vibration::new(&c).unwrap();
        hard.set_contact(0.0, true, 10.0);
        let (ps, ph) = (peak(&soft, 0.3, 0.32), peak(&hard, 0.3, 0.32));
        assert!(ph > ps, "{ph} vs {ps}");
        assert!((ps - (c.base_amplitude_n + c.gain_per_n)).abs() < 0.01);
        assert!(peak(&soft, 0.0, 0.004) > 1.5 * ps, "no onset burst");
        let mut huge = Vibration::new(&c).unwrap();
        huge.set_contact(0.0, true, 1e6);
        assert!(peak(&huge, 0.3, 0.32) <= c.max_amplitude_n + 1e-9);
        assert!(Vibration::new(&VibrationConfig {
            frequency_hz: 50.0,
            ..c
        })
        .is_err());
    }
}
