//! When the operator believes the predictive display's ghost rather than the delayed video.
//!
//! With a ghost over the video (Bejczy, Kim & Venema 1990), a person acts on the ghost, which
//! answers at once, for as long as the video, arriving a round trip later, agrees with it; when the
//! video contradicts it (the grasp differs, the object or the arm is visibly elsewhere) the person
//! stops believing the ghost and works from the video, paying the delay, until the two agree again.
//! The station applies this rule to the newest divergence between the ghost and the video.

/// Object divergence beyond which the video contradicts the ghost, millimetres (a quarter of
/// the cube: a person sees the cube is not where the ghost has it).
pub const DISTRUST_OBJECT_MM: f64 = 10.0;
/// Arm divergence beyond which the video contradicts the ghost, degrees.
pub const DISTRUST_ARM_DEG: f64 = 3.0;

/// How far the ghost and the video shown at the same time disagree.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disagreement {
    /// Whether both hold the object, or neither.
    pub grasp_agrees: bool,
    /// How far apart the object is, millimetres.
    pub object_mm: f64,
    /// How far apart the arm is (its largest joint difference), degrees.
    pub arm_deg: f64,
}

/// Whether the operator believes the ghost, given the newest disagreement between it and the
/// video (`None`: nothing to compare yet, so the ghost is believed).
pub fn trusts_ghost(newest: Option<Disagreement>) -> bool {
    newest.is_none_or(|d| {
        d.grasp_agrees && d.object_mm <= DISTRUST_OBJECT_MM && d.arm_deg <= DISTRUST_ARM_DEG
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ghost_is_believed_until_the_video_contradicts_it() {
        let agree = Disagreement {
            grasp_agrees: true,
            object_mm: DISTRUST_OBJECT_MM,
            arm_deg: DISTRUST_ARM_DEG,
        };
        assert!(trusts_ghost(None));
        assert!(trusts_ghost(Some(agree)));
        for off in [
            Disagreement {
                grasp_agrees: false,
                ..agree
            },
            Disagreement {
                object_mm: DISTRUST_OBJECT_MM + 0.1,
                ..agree
            },
            Disagreement {
                arm_deg: DISTRUST_ARM_DEG + 0.1,
                ..agree
            },
        ] {
            assert!(!trusts_ghost(Some(off)), "{off:?}");
        }
    }
}
