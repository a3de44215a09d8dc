//! JPEG through OpenCV's `imencode`: the VR stage's output and the recording's frames.

use opencv::core::{Mat, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};

use super::Image;

/// Errors of JPEG encoding.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum JpegError {
    /// OpenCV failed.
    #[error("{what}: {source}")]
    OpenCv {
        /// What was being done.
        what: &'static str,
        /// OpenCV's error.
        source: opencv::Error,
    },
    /// Bytes that are not an image OpenCV reads.
    #[error("{0} bytes are not a JPEG or PNG image")]
    Undecodable(usize),
    /// A frame that is not RGBA of its stated size.
    #[error("frame of {0}×{1} with {2} bytes is not RGBA")]
    Frame(u32, u32, usize),
}

fn cv(what: &'static str) -> impl FnOnce(opencv::Error) -> JpegError {
    move |source| JpegError::OpenCv { what, source }
}

/// An RGBA frame into `bgr` (OpenCV's channel order), its size checked.
pub fn to_bgr(frame: &Image, bgr: &mut Mat) -> Result<(), JpegError> {
    let (w, h) = (frame.width, frame.height);
    if frame.data.len() != w as usize * h as usize * 4 || w == 0 {
        return Err(JpegError::Frame(w, h, frame.data.len()));
    }
    let src = Mat::from_slice(&frame.data).map_err(cv("wrapping the frame"))?;
    let src = src.reshape(4, h as i32).map_err(cv("wrapping the frame"))?;
    imgproc::cvt_color(&src, bgr, imgproc::COLOR_RGBA2BGR, 0).map_err(cv("RGBA → BGR"))
}

/// A BGR image as JPEG at `quality` (1–100, clamped) into `out`.
pub fn encode_bgr(bgr: &Mat, quality: i32, out: &mut Vector<u8>) -> Result<(), JpegError> {
    let params = Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, quality.clamp(1, 100)]);
    imgcodecs::imencode(".jpg", bgr, out, &params)
        .map(|_| ())
        .map_err(cv("JPEG encoding"))
}

/// An RGBA image as JPEG at `quality` (1–100, clamped).
pub fn encode(image: &Image, quality: i32) -> Result<Vec<u8>, JpegError> {
    let mut bgr = Mat::default();
    to_bgr(image, &mut bgr)?;
    let mut out = Vector::<u8>::new();
    encode_bgr(&bgr, quality, &mut out)?;
    Ok(out.to_vec())
}

/// A JPEG (or PNG: whatever OpenCV's `imdecode` reads) as an RGBA image.
pub fn decode(bytes: &[u8]) -> Result<Image, JpegError> {
    let m = imgcodecs::imdecode(&Vector::from_slice(bytes), imgcodecs::IMREAD_COLOR)
        .map_err(cv("JPEG decoding"))?;
    if m.empty() {
        return Err(JpegError::Undecodable(bytes.len()));
    }
    let mut rgba = Mat::default();
    imgproc::cvt_color(&m, &mut rgba, imgproc::COLOR_BGR2RGBA, 0).map_err(cv("BGR → RGBA"))?;
    let data = rgba
        .data_bytes()
        .map_err(cv("reading the pixels"))?
        .to_vec();
    Ok(Image {
        width: rgba.cols() as u32,
        height: rgba.rows() as u32,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_encodes_to_a_jpeg_of_its_size() {
        let img = Image::filled(64, 48, [0, 255, 255, 255]);
        let j = encode(&img, 80).unwrap();
        assert_eq!(&j[..2], &[0xFF, 0xD8], "JPEG start of image");
        let m = imgcodecs::imdecode(&Vector::from_slice(&j), imgcodecs::IMREAD_COLOR).unwrap();
        assert_eq!((m.cols(), m.rows()), (64, 48));
    }

    #[test]
    fn a_buffer_of_the_wrong_size_is_refused() {
        let mut img = Image::filled(8, 8, [0, 0, 0, 255]);
        img.data.pop();
        assert!(matches!(encode(&img, 80), Err(JpegError::Frame(8, 8, 255))));
    }

    #[test]
    fn a_jpeg_decodes_back_to_its_size_and_colour_and_garbage_is_refused() {
        let img = Image::filled(32, 16, [200, 40, 10, 255]);
        let back = decode(&encode(&img, 95).unwrap()).unwrap();
        assert_eq!(
            (back.width, back.height, back.data.len()),
            (32, 16, 32 * 16 * 4)
        );
        let p = back.pixel(5, 5).unwrap();
        assert!(
            p[0].abs_diff(200) < 8 && p[1].abs_diff(40) < 8 && p[2].abs_diff(10) < 8,
            "{p:?}"
        );
        assert!(decode(b"not an image").is_err());
        assert!(decode(&[]).is_err());
    }
}
