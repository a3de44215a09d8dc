//! Hold-last: no prediction. The baseline every table includes: what the operator sees without
//! a predictor is the state one latency old, and this predictor's error is exactly that.

use super::robust;
use super::{Angles, FilterError, Predictor, Sample};

/// Returns the last observed angles for any horizon.
#[derive(Debug, Clone, Default)]
pub struct HoldLast {
    last: Option<Angles>,
    inits: u64,
}

impl HoldLast {
    /// A predictor that has seen nothing.
    pub fn new() -> Self {
        Self::default()
    }
}

impl Predictor for HoldLast {
    fn name(&self) -> &str {
        "hold"
    }

    fn observe(&mut self, s: &Sample) -> Result<(), FilterError> {
        robust::require_finite(s, "hold")?;
        if self.last.is_none() {
            self.inits += 1;
        }
        self.last = Some(s.q);
        Ok(())
    }

    fn predict(&self, _horizon: f64) -> Angles {
        self.last.unwrap_or([0.0; 3])
    }

    fn reset(&mut self) {
        self.last = None;
    }

    fn initialisations(&self) -> u64 {
        self.inits
    }
}
