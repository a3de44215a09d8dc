//! The complete predictor configuration, as one TOML document.
//!
//! `teletwin predict --print-config` prints it with every value filled in, and `--config FILE`
//! reads one (unknown keys are errors; missing keys take their defaults), so a run can be
//! reproduced elsewhere exactly.

use serde::{Deserialize, Serialize};

use crate::text::Invalid;

use super::adaptive::AdaptiveConfig;
use super::ar::ArModel;
use super::cakf::CaKfConfig;
use super::desp::DespConfig;
use super::ekf::EkfConfig;
use super::imm::ImmConfig;
use super::lkf::CvNoise;
use super::nn::NnModel;
use super::robust::RobustConfig;
use super::savgol::SavgolConfig;
use super::ukf::UkfConfig;
use super::FilterError;

/// Every predictor's parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PredictorConfig {
    /// Gap, jump and speed rules shared by every predictor.
    pub robust: RobustConfig,
    /// The LKF's noise model (thesis 3.3.1).
    pub lkf: CvNoise,
    /// The UKF (thesis 3.3.2).
    pub ukf: UkfConfig,
    /// The EKF.
    pub ekf: EkfConfig,
    /// The constant-acceleration Kalman filter.
    pub cakf: CaKfConfig,
    /// Double exponential smoothing prediction.
    pub desp: DespConfig,
    /// The Savitzky–Golay smoother of `sg-*` predictors (thesis 3.4).
    pub savgol: SavgolConfig,
    /// The adaptive damped-velocity predictor.
    pub adaptive: AdaptiveConfig,
    /// The interacting multiple model filter.
    pub imm: ImmConfig,
    /// The autoregressive predictor's learned model (default: the shipped one).
    pub ar: ArModel,
    /// The neural-network predictor's learned model (default: the shipped one).
    pub nn: NnModel,
}

impl PredictorConfig {
    /// Parse a TOML document; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, FilterError> {
        let c: PredictorConfig = toml::from_str(text).map_err(|e| FilterError::ConfigFile {
            origin: origin.to_string(),
            message: crate::text::bounded(&e.to_string()),
        })?;
        c.validate()?;
        Ok(c)
    }

    /// The configuration as a TOML document.
    pub fn to_toml(&self) -> String {
        // Serialising plain numbers and arrays cannot fail.
        toml::to_string_pretty(self).unwrap_or_else(|e| format!("# could not serialise: {e}\n"))
    }

    /// Check every value's domain.
    pub fn validate(&self) -> Result<(), FilterError> {
        let r = (|| {
            self.robust.validate()?;
            self.lkf.validate("lkf")?;
            self.ukf.noise.validate("ukf.noise")?;
            self.ekf.noise.validate("ekf.noise")?;
            for (n, v) in [
                ("cakf.q_jerk", self.cakf.q_jerk),
                ("cakf.sigma_r", self.cakf.sigma_r),
                ("cakf.p0", self.cakf.p0),
            ] {
                if !v.is_finite() || v < 0.0 {
                    return Err(Invalid::new(
                        n,
                        format!("must be finite and >= 0 (got {v})"),
                    ));
                }
            }
            self.adaptive.validate()?;
            self.imm.validate()?;
            self.ar.validate()?;
            self.nn.validate()?;
            Ok(())
        })();
        r.map_err(FilterError::InvalidConfig)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip() {
        let c = PredictorConfig::default();
        let text = c.to_toml();
        let back = PredictorConfig::from_toml(&text, "test").unwrap();
        assert_eq!(c, back);
    }

    #[test]
    fn unknown_key_and_bad_value_are_errors() {
        let e = PredictorConfig::from_toml("[lkf]\nsigma_thta = 1.0\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("sigma_thta"), "{e}");
        let e = PredictorConfig::from_toml("[lkf]\nsigma_r = -1.0\n", "x.toml").unwrap_err();
        assert!(e.to_string().contains("lkf.sigma_r"), "{e}");
    }
}
