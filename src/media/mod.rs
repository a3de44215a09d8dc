//! The frame: what the remote site shows the operator, from the pixels drawn to the bytes
//! encoded.
//!
//! - [`Image`]: an RGBA picture, the type every stage that touches pixels shares;
//! - [`render`]: the twin drawn with wgpu, offscreen, over a background frame;
//! - [`codec`]: HEVC through FFmpeg (libx265 and the `hevc` decoder);
//! - [`jpeg`]: JPEG (the VR view, the recording's frames);
//! - [`source`]: the background (OpenCV `VideoCapture`: a camera, a video file, or a still).
//!
//! A leaf of the loop: it knows the twin's scene and model (to draw them) and nothing of the
//! network or the session.

pub mod codec;
pub mod jpeg;
pub mod render;
pub mod source;

/// An RGBA image: rows top to bottom, 4 bytes a pixel, no padding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// The pixels.
    pub data: Vec<u8>,
}

impl Image {
    /// An image of one colour.
    pub fn filled(width: u32, height: u32, rgba: [u8; 4]) -> Self {
        let n = width as usize * height as usize;
        let mut data = Vec::with_capacity(n * 4);
        for _ in 0..n {
            data.extend_from_slice(&rgba);
        }
        Image {
            width,
            height,
            data,
        }
    }

    /// The pixel at (x, y), if inside.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 4]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 4;
        self.data.get(i..i + 4).map(|p| [p[0], p[1], p[2], p[3]])
    }
}
