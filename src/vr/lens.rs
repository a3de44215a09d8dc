//! Stereoscopy and lens distortion for a Google Cardboard (thesis 3.5–3.6), as one precomputed
//! remap from the decoded frame to the side-by-side pair.
//!
//! **Stereoscopy.** From one frame of width W two eye images are made. The thesis's rule (the
//! default): for the left eye cut 1/16 of the width from the right, for the right eye cut 1/16
//! from the left, so each eye's picture is shifted towards the nose by half the cut. The cut can
//! also be computed from the viewer's geometry ([`Shift::Geometry`]): with each eye's half of the
//! screen S/2 wide and the lens centres (≈ the pupils) IPD apart, the picture's centre must move
//! from the half's centre (S/4 from the middle) to the lens's (IPD/2 from the middle), by
//! S/4 − IPD/2; as a fraction of the eye's width, cut = 2·(S/4 − IPD/2)/(S/2) of the frame
//! (negative: cut from the other side).
//!
//! **Distortion** (Brown–Conrady radial model, thesis 3.6): about each eye's centre, with r the
//! radius normalised by the eye image's half-diagonal, a point at radius r lands at
//! r_d = r·(1 + k1·r² + k2·r⁴) ([`Direction::Forward`]; k1 < 0 is barrel distortion), or the exact
//! inverse of that mapping ([`Direction::Inverse`]). A viewer's lens is described by the forward
//! model with its own coefficients (pincushion, k1 > 0); showing the inverse on the screen cancels
//! it, and the picture on the screen is then barrel-distorted: the default does that for a
//! Cardboard v1, whose lens coefficients are k1 = 0.441, k2 = 0.156 (Google's Cardboard viewer
//! profile for the v1 viewer, the `distortion_coefficients` of its device parameters). Optional
//! chromatic aberration correction scales the radius per colour channel.
//!
//! The maps are built once per input size and settings and reused for every frame; applying
//! them is OpenCV's `remap` (bilinear), one pass for stereo and distortion together.

use serde::{Deserialize, Serialize};

use super::VrError;
use crate::text::Invalid;

/// How the eye images are shifted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum Shift {
    /// Cut this fraction of the frame's width: from the right for the left eye, from the left for
    /// the right eye (thesis: 1/16). Negative cuts the other sides.
    Cut(f64),
    /// Computed from the viewer (see the module docs).
    Geometry {
        /// Interpupillary distance (lens centre distance), millimetres.
        ipd_mm: f64,
        /// Width of the phone's screen, millimetres.
        screen_width_mm: f64,
    },
}

impl Shift {
    /// The signed cut as a fraction of the frame's width.
    pub fn cut_fraction(&self) -> f64 {
        match *self {
            Shift::Cut(c) => c,
            Shift::Geometry {
                ipd_mm,
                screen_width_mm,
            } => {
                let half = screen_width_mm / 2.0;
                2.0 * (screen_width_mm / 4.0 - ipd_mm / 2.0) / half
            }
        }
    }
}

/// Which way the radial model is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Direction {
    /// A point at r lands at r·(1 + k1·r² + k2·r⁴).
    Forward,
    /// The inverse: a point at r·(1 + k1·r² + k2·r⁴) lands at r (cancels a lens with these
    /// coefficients).
    Inverse,
}

/// The whole VR adaptation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LensConfig {
    /// The eye shift (default: the thesis's 1/16 cut).
    pub shift: Shift,
    /// Radial coefficient k1 (default 0.441, Cardboard v1).
    pub k1: f64,
    /// Radial coefficient k2 (default 0.156, Cardboard v1).
    pub k2: f64,
    /// How the model is applied (default: inverse, cancelling the lens).
    pub direction: Direction,
    /// Per-channel radius scale (R, G, B) for chromatic aberration correction (default: none).
    pub chromatic: Option<[f64; 3]>,
}

impl Default for LensConfig {
    fn default() -> Self {
        LensConfig {
            shift: Shift::Cut(1.0 / 16.0),
            k1: 0.441,
            k2: 0.156,
            direction: Direction::Inverse,
            chromatic: None,
        }
    }
}

impl LensConfig {
    /// Stereo only: no distortion.
    pub fn stereo_only() -> Self {
        LensConfig {
            k1: 0.0,
            k2: 0.0,
            ..Default::default()
        }
    }

    /// Check the domain of every value.
    pub fn validate(&self) -> Result<(), Invalid> {
        let c = self.shift.cut_fraction();
        if !(c.is_finite() && c.abs() < 0.5) {
            return Err(Invalid::new(
                "the eye shift",
                format!("must cut within ±0.5 of the width (it cuts {c})"),
            ));
        }
        for (n, v) in [("k1", self.k1), ("k2", self.k2)] {
            if !v.is_finite() || v.abs() > 10.0 {
                return Err(Invalid::new(
                    n,
                    format!("must be a plausible lens coefficient, within ±10 (got {v})"),
                ));
            }
        }
        if let Some(s) = self.chromatic {
            if s.iter().any(|v| !(v.is_finite() && *v > 0.5 && *v < 2.0)) {
                return Err(Invalid::new(
                    "the chromatic scales",
                    format!("must be within (0.5, 2) (got {s:?})"),
                ));
            }
        }
        Ok(())
    }

    /// The forward radial factor at normalised radius r.
    pub fn factor(&self, r: f64) -> f64 {
        let r2 = r * r;
        1.0 + self.k1 * r2 + self.k2 * r2 * r2
    }

    /// Where a point at normalised radius `r` lands.
    pub fn forward(&self, r: f64) -> f64 {
        r * self.factor(r)
    }

    /// The radius whose forward image is `rd` (Newton's method from `rd`), if the model is
    /// invertible there.
    pub fn inverse(&self, rd: f64) -> Option<f64> {
        let mut r = rd;
        for _ in 0..30 {
            let f = self.forward(r) - rd;
            let d = 1.0 + 3.0 * self.k1 * r * r + 5.0 * self.k2 * r.powi(4);
            if d.abs() < 1e-9 {
                return None;
            }
            let step = f / d;
            r -= step;
            if step.abs() < 1e-12 {
                break;
            }
        }
        ((self.forward(r) - rd).abs() < 1e-6 && r >= 0.0).then_some(r)
    }

    /// For an output (screen) point at normalised radius `rd`, the source radius to sample.
    pub fn source_radius(&self, rd: f64) -> Option<f64> {
        match self.direction {
            // A source point at r lands at forward(r): sample the inverse.
            Direction::Forward => self.inverse(rd),
            // A source point at forward(r') lands at r': sample forward(rd).
            Direction::Inverse => Some(self.forward(rd)),
        }
    }
}

/// Where each eye's picture lies in a frame and its lens centre: the eye shift's rule (see the
/// module docs), shared by the remap tables and the page's reprojection
/// ([`crate::vr::view::source_point`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eyes {
    /// One eye's width, pixels (the frame's less the cut).
    pub width: f64,
    /// Where each eye's picture starts in the frame (left, right), pixels.
    pub x0: [f64; 2],
    /// The lens centre in an eye's picture, pixels.
    pub centre: (f64, f64),
    /// The radius the distortion model's r is normalised by (the half-diagonal), pixels.
    pub norm: f64,
}

impl Eyes {
    /// For a `width` × `height` frame.
    pub fn of(config: &LensConfig, width: u32, height: u32) -> Self {
        let cut = config.shift.cut_fraction();
        let cut_px = (cut.abs() * width as f64).round();
        let eye_w = (width as f64 - cut_px).max(1.0);
        // The left eye keeps the left part when the cut is positive (cut from its right), the
        // right eye the right part.
        let x0 = if cut >= 0.0 {
            [0.0, cut_px]
        } else {
            [cut_px, 0.0]
        };
        let (cx, cy) = ((eye_w - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
        Eyes {
            width: eye_w,
            x0,
            centre: (cx, cy),
            norm: (cx * cx + cy * cy).sqrt().max(1.0),
        }
    }
}

/// The remap tables from a frame of one size to the side-by-side pair.
#[derive(Debug, Clone, PartialEq)]
pub struct Maps {
    /// Input size.
    pub input: (u32, u32),
    /// Output size (both eyes).
    pub output: (u32, u32),
    /// Width of one eye's image.
    pub eye_width: u32,
    /// Source column of each output pixel per channel set (one set, or R, G, B).
    pub x: Vec<Vec<f32>>,
    /// Source row of each output pixel.
    pub y: Vec<Vec<f32>>,
}

impl Maps {
    /// Build the maps for a `width` × `height` input.
    pub fn build(config: &LensConfig, width: u32, height: u32) -> Result<Self, VrError> {
        config.validate()?;
        if width < 8 || height < 8 {
            return Err(VrError::FrameSize { width, height });
        }
        let eyes = Eyes::of(config, width, height);
        let eye_width = eyes.width as u32;
        let (out_w, out_h) = (2 * eye_width, height);
        let (cx, cy) = eyes.centre;
        let norm = eyes.norm;
        let scales: Vec<f64> = match config.chromatic {
            Some(s) => s.to_vec(),
            None => vec![1.0],
        };
        let n = out_w as usize * out_h as usize;
        let mut xs = vec![vec![-1.0f32; n]; scales.len()];
        let mut ys = vec![vec![-1.0f32; n]; scales.len()];
        for (c, scale) in scales.iter().enumerate() {
            for y in 0..out_h {
                for x in 0..out_w {
                    let (eye, ex) = if x < eye_width {
                        (0, x)
                    } else {
                        (1, x - eye_width)
                    };
                    let dx = ex as f64 - cx;
                    let dy = y as f64 - cy;
                    let rd = (dx * dx + dy * dy).sqrt() / norm;
                    let k = if rd < 1e-12 {
                        Some(1.0)
                    } else {
                        config.source_radius(rd * scale).map(|rs| rs / rd)
                    };
                    let i = y as usize * out_w as usize + x as usize;
                    if let Some(k) = k {
                        xs[c][i] = (eyes.x0[eye] + cx + dx * k) as f32;
                        ys[c][i] = (cy + dy * k) as f32;
                    }
                }
            }
        }
        Ok(Maps {
            input: (width, height),
            output: (out_w, out_h),
            eye_width,
            x: xs,
            y: ys,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_inverse_inverts_the_forward_model() {
        let c = LensConfig::default();
        for k in 0..=20 {
            let r = k as f64 / 20.0;
            let back = c.inverse(c.forward(r)).unwrap();
            assert!((back - r).abs() < 1e-9, "{r} → {back}");
        }
    }

    #[test]
    fn geometry_shift_matches_the_formula() {
        let s = Shift::Geometry {
            ipd_mm: 60.0,
            screen_width_mm: 140.0,
        };
        // (35 − 30) / 70 · 2
        assert!((s.cut_fraction() - 10.0 / 70.0).abs() < 1e-12);
        assert!(LensConfig {
            shift: Shift::Cut(0.7),
            ..Default::default()
        }
        .validate()
        .is_err());
    }
}
