//! The scripted person: a model of a human operator and its calibration on human motion.
//!
//! - [`operator`]: the [`operator::ScriptedOperator`], a [`crate::haptics::HapticDevice`] that
//!   does the scene's task acting only on what the display shows (and what the hand feels): its
//!   configuration and presets (`OperatorConfig`: calibrated by default, `legacy()`, `shaped()`,
//!   `curved()`), its strokes and sub-movements, and its [`operator::Rehearsal`] in front of an
//!   ideal display;
//! - [`trust`]: when the operator believes the predictive display's ghost rather than the delayed
//!   video;
//! - [`task`]: the scene's pick-and-place as the operator's goals, planned on the twin's model;
//! - [`profile`]: Beta-shaped velocity profiles from a measured time to peak and peak/mean;
//! - [`fit`]: movements, Fitts' law, profiles, blending and dwell measured on any trace, and the
//!   operator's fitted parameters.
//!
//! It sits beside the devices ([`crate::haptics`]), not among them: it plans on the scene and the
//! arm ([`crate::sim`]), which no device knows of.

pub mod fit;
pub mod operator;
pub mod profile;
pub mod task;
pub mod trust;
