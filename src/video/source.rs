//! Where the remote site's background frames come from: a still image (PNG or JPEG), the default
//! scene's shipped `backgrounds/lab.png` among them.
//!
//! A `camera:N` source or a video file needs OpenCV's `VideoCapture`, which this build does not
//! link yet; asking for one is a clear error, never a silent fallback.

use std::path::Path;

use super::Image;

/// Errors of video sources.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SourceError {
    /// The file could not be read or decoded.
    #[error("background {path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
    /// A kind of source this build cannot open.
    #[error("background {0}: cameras and video files need OpenCV's VideoCapture, not built into this teletwin; use a PNG or JPEG still")]
    Unsupported(String),
}

/// A source of background frames.
#[derive(Debug, Clone)]
pub struct VideoSource {
    still: Image,
}

impl VideoSource {
    /// Open `source`: an image file, or `camera:N` / a video file (not supported yet).
    pub fn open(source: &str) -> Result<Self, SourceError> {
        let lower = source.to_ascii_lowercase();
        let is_image = [".png", ".jpg", ".jpeg"].iter().any(|e| lower.ends_with(e));
        if source.starts_with("camera:") || !is_image {
            return Err(SourceError::Unsupported(source.to_string()));
        }
        let img = image::open(Path::new(source)).map_err(|e| SourceError::Read {
            path: source.to_string(),
            message: e.to_string(),
        })?;
        let rgba = img.to_rgba8();
        Ok(VideoSource {
            still: Image {
                width: rgba.width(),
                height: rgba.height(),
                data: rgba.into_raw(),
            },
        })
    }

    /// The next frame.
    pub fn frame(&mut self) -> &Image {
        &self.still
    }
}

/// Write `image` as a PNG.
pub fn save_png(image: &Image, path: &Path) -> Result<(), SourceError> {
    image::save_buffer(
        path,
        &image.data,
        image.width,
        image.height,
        image::ColorType::Rgba8,
    )
    .map_err(|e| SourceError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_background_opens_and_bad_sources_say_why() {
        let p = concat!(env!("CARGO_MANIFEST_DIR"), "/backgrounds/lab.png");
        let mut s = VideoSource::open(p).unwrap();
        assert_eq!((s.frame().width, s.frame().height), (640, 480));
        let e = VideoSource::open("camera:0").unwrap_err();
        assert!(e.to_string().contains("OpenCV"), "{e}");
        let e = VideoSource::open("/nonexistent/x.png").unwrap_err();
        assert!(e.to_string().contains("/nonexistent/x.png"), "{e}");
    }
}
