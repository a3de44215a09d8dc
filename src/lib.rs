//! teletwin: a physics-simulated digital twin of a haptic teleoperation system that hides
//! network latency by predicting the operator's motion.
//!
//! See `ARCHITECTURE.md` for how the modules map to the teleoperation loop.

#![warn(missing_docs)]
// The filters' equations index the three joints and the matrix rows by number; written as
// index loops they read like the equations they implement.
#![allow(clippy::needless_range_loop)]

pub mod evaluate;
pub mod filters;
pub mod haptics;
pub mod plot;
pub mod rng;
pub mod sim;
pub mod telemetry;
pub mod trace;
pub mod trial;
pub mod video;
pub mod vr;
