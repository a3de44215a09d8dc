//! The operator's VR view: each decoded frame made into a side-by-side, lens-corrected pair for a
//! Google Cardboard ([`lens`]), JPEG-encoded, and served to a phone's browser as Motion JPEG over
//! HTTP ([`server`]) (thesis 3.1, 3.5–3.6); [`head`] measures what a head-tracked view would
//! gain from head-motion prediction and late reprojection, on recorded head motion.

pub mod head;
pub mod lens;
pub mod server;
pub mod view;

use opencv::core::{self, Mat, Vector};
use opencv::imgproc;
use opencv::prelude::*;

use crate::media::{jpeg, Image};
use lens::{LensConfig, Maps};

/// Errors of the VR stage.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VrError {
    /// OpenCV failed.
    #[error("{what}: {source}")]
    OpenCv {
        /// What was being done.
        what: &'static str,
        /// OpenCV's error.
        source: opencv::Error,
    },
    /// A setting is out of its domain.
    #[error("VR settings: {0}")]
    Config(#[from] crate::text::Invalid),
    /// A frame too small to make a pair of (at least 8 × 8).
    #[error("frame {width}×{height} is too small for the VR view (at least 8×8)")]
    FrameSize {
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
    },
    /// The frame could not be read or the view encoded.
    #[error(transparent)]
    Jpeg(#[from] crate::media::jpeg::JpegError),
    /// The video source failed.
    #[error(transparent)]
    Source(#[from] crate::media::source::SourceError),
}

fn cv(what: &'static str) -> impl FnOnce(opencv::Error) -> VrError {
    move |source| VrError::OpenCv { what, source }
}

/// A processed frame: the side-by-side pair as JPEG (or, for a head-tracked view, the frame as
/// rendered, with what the page needs to make the pair itself).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VrFrame {
    /// The JPEG file.
    pub jpeg: Vec<u8>,
    /// Its width (both eyes).
    pub width: u32,
    /// Its height.
    pub height: u32,
    /// For a head-tracked view: the frame's stamp and the view's geometry, as JSON
    /// ([`FrameHeader`]), sent with the picture (a header of its part of the stream).
    pub header: Option<String>,
    /// For a head-tracked view: the frame's number (the page says back which it displayed).
    pub frame_id: Option<u32>,
}

/// What a head-tracked view's frame is stamped with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamp {
    /// The frame's number.
    pub frame_id: u32,
    /// The camera's turn it was rendered at (`[w, x, y, z]`; None: a fixed camera).
    pub camera: Option<[f64; 4]>,
    /// The head's newest turn at the operator site when the frame was displayed there.
    pub head: Option<[f64; 4]>,
    /// The reference the head's turns are from (Earth ← reference), where the head is the page's.
    pub reference: Option<[f64; 4]>,
}

/// The header a head-tracked view's frame carries to the page: its stamp, the fields, the lens.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FrameHeader {
    /// The frame's number.
    pub frame: u32,
    /// The camera's turn it was rendered at (None: a fixed camera, rendered without margin).
    pub stamp: Option<[f64; 4]>,
    /// The head's newest turn at the operator site (the page's own reading is newer, where the
    /// page has the head).
    pub head: Option<[f64; 4]>,
    /// The head's reference (Earth ← reference).
    pub reference: Option<[f64; 4]>,
    /// The view's and the rendered field's tangents of their half-angles.
    pub fields: view::Fields,
    /// The lens correction: k1, k2, whether the inverse model is shown (a Cardboard's), the eye
    /// shift's signed cut as a fraction of the width.
    pub lens: [f64; 4],
    /// The frame's size, pixels.
    pub size: [u32; 2],
}

/// A head-tracked view's fields: with the camera's mount, and without one.
#[derive(Debug, Clone, Copy)]
struct HeadFields {
    mounted: view::Fields,
    fixed: view::Fields,
}

struct Prepared {
    maps: Maps,
    /// Fixed-point maps for OpenCV's remap, one pair per channel set.
    cv_maps: Vec<(Mat, Mat)>,
}

impl Prepared {
    fn build(config: &LensConfig, w: u32, h: u32) -> Result<Self, VrError> {
        let maps = Maps::build(config, w, h)?;
        let oh = maps.output.1 as i32;
        let mut cv_maps = Vec::new();
        for (mx, my) in maps.x.iter().zip(&maps.y) {
            let fx = Mat::from_slice(mx).map_err(cv("map x"))?;
            let fx = fx.reshape(1, oh).map_err(cv("map x"))?;
            let fy = Mat::from_slice(my).map_err(cv("map y"))?;
            let fy = fy.reshape(1, oh).map_err(cv("map y"))?;
            let (mut m1, mut m2) = (Mat::default(), Mat::default());
            imgproc::convert_maps(&fx, &fy, &mut m1, &mut m2, core::CV_16SC2, false)
                .map_err(cv("converting the maps"))?;
            cv_maps.push((m1, m2));
        }
        Ok(Prepared { maps, cv_maps })
    }
}

/// Stereo, distortion and JPEG, with the remap tables kept until the size or settings change.
pub struct VrView {
    config: LensConfig,
    quality: i32,
    prepared: Option<Prepared>,
    rebuilt: u64,
    bgr: Mat,
    out: Mat,
    jpeg: Vector<u8>,
    head: Option<HeadFields>,
}

impl VrView {
    /// A VR stage with `config` and JPEG `quality` (1–100).
    pub fn new(config: &LensConfig, quality: u8) -> Result<Self, VrError> {
        config.validate()?;
        if !(1..=100).contains(&quality) {
            return Err(crate::text::Invalid::new(
                "JPEG quality",
                format!("must be in 1..=100 (got {quality})"),
            )
            .into());
        }
        Ok(VrView {
            config: *config,
            quality: quality as i32,
            prepared: None,
            rebuilt: 0,
            bgr: Mat::default(),
            out: Mat::default(),
            jpeg: Vector::new(),
            head: None,
        })
    }

    /// The same stage for a head-tracked view ([`VrView::process_stamped`]) whose frames have
    /// the fields `mounted` when they come from a camera on a mount (stamped), `fixed` when not
    /// (the same view without the margin).
    pub fn head_tracked(mut self, mounted: view::Fields, fixed: view::Fields) -> Self {
        self.head = Some(HeadFields { mounted, fixed });
        self
    }

    /// Whether it is for a head-tracked view.
    pub fn is_head_tracked(&self) -> bool {
        self.head.is_some()
    }

    /// A head-tracked view's frame: `frame` as rendered, as JPEG, with its `stamp` and the
    /// geometry the page makes the pair with (its reprojection and lens correction,
    /// [`view::source_point`]). Without [`VrView::head_tracked`], [`VrView::process`].
    pub fn process_stamped(&mut self, frame: &Image, stamp: &Stamp) -> Result<VrFrame, VrError> {
        let Some(fields) = self.head else {
            return self.process(frame);
        };
        jpeg::to_bgr(frame, &mut self.bgr)?;
        jpeg::encode_bgr(&self.bgr, self.quality, &mut self.jpeg)?;
        let c = &self.config;
        let header = FrameHeader {
            frame: stamp.frame_id,
            stamp: stamp.camera,
            head: stamp.head,
            reference: stamp.reference,
            // A frame without a stamp came from a camera without a mount: no margin.
            fields: match stamp.camera {
                Some(_) => fields.mounted,
                None => fields.fixed,
            },
            lens: [
                c.k1,
                c.k2,
                (c.direction == lens::Direction::Inverse) as u8 as f64,
                c.shift.cut_fraction(),
            ],
            size: [frame.width, frame.height],
        };
        Ok(VrFrame {
            jpeg: self.jpeg.to_vec(),
            width: frame.width,
            height: frame.height,
            header: serde_json::to_string(&header).ok(),
            frame_id: Some(stamp.frame_id),
        })
    }

    /// Change the settings (the tables are rebuilt on the next frame).
    pub fn set_config(&mut self, config: &LensConfig) -> Result<(), VrError> {
        config.validate()?;
        if *config != self.config {
            self.config = *config;
            self.prepared = None;
        }
        Ok(())
    }

    /// How many times the remap tables were built.
    pub fn tables_built(&self) -> u64 {
        self.rebuilt
    }

    /// The tables in `slot` for a `w` × `h` frame: those kept when they are for its size, else
    /// built with `config` (counted in `rebuilt`). Takes the fields, not `self`, so that the
    /// caller can keep the tables borrowed while it writes its frame buffers.
    fn prepare<'a>(
        slot: &'a mut Option<Prepared>,
        rebuilt: &mut u64,
        config: &LensConfig,
        (w, h): (u32, u32),
    ) -> Result<&'a Prepared, VrError> {
        let p = match slot.take().filter(|p| p.maps.input == (w, h)) {
            Some(p) => p,
            None => {
                let p = Prepared::build(config, w, h)?;
                *rebuilt += 1;
                p
            }
        };
        Ok(slot.insert(p))
    }

    /// The pair (RGBA) without JPEG: for tests and for other consumers.
    pub fn pair(&mut self, frame: &Image) -> Result<Image, VrError> {
        self.remap(frame)?;
        let mut rgba = Mat::default();
        imgproc::cvt_color(&self.out, &mut rgba, imgproc::COLOR_BGR2RGBA, 0)
            .map_err(cv("BGR → RGBA"))?;
        let data = rgba.data_bytes().map_err(cv("reading the pair"))?.to_vec();
        Ok(Image {
            width: rgba.cols() as u32,
            height: rgba.rows() as u32,
            data,
        })
    }

    /// Only the stereo pair and the lens correction of `frame` (no JPEG), kept for the next
    /// [`VrView::process`]; what `teletwin bench vr` times on its own.
    pub fn remap(&mut self, frame: &Image) -> Result<(), VrError> {
        jpeg::to_bgr(frame, &mut self.bgr)?;
        let size = (frame.width, frame.height);
        let p = Self::prepare(&mut self.prepared, &mut self.rebuilt, &self.config, size)?;
        let black = core::Scalar::all(0.0);
        if p.cv_maps.len() == 1 {
            let (m1, m2) = &p.cv_maps[0];
            imgproc::remap(
                &self.bgr,
                &mut self.out,
                m1,
                m2,
                imgproc::INTER_LINEAR,
                core::BORDER_CONSTANT,
                black,
            )
            .map_err(cv("remapping"))?;
        } else {
            // Chromatic correction: each channel through its own maps (R, G, B = BGR's 2, 1, 0).
            let mut channels = Vector::<Mat>::new();
            core::split(&self.bgr, &mut channels).map_err(cv("splitting channels"))?;
            let mut outs = Vector::<Mat>::new();
            for (bgr_index, rgb_index) in [(0usize, 2usize), (1, 1), (2, 0)] {
                let (m1, m2) = &p.cv_maps[rgb_index];
                let ch = channels.get(bgr_index).map_err(cv("a channel"))?;
                let mut o = Mat::default();
                imgproc::remap(
                    &ch,
                    &mut o,
                    m1,
                    m2,
                    imgproc::INTER_LINEAR,
                    core::BORDER_CONSTANT,
                    black,
                )
                .map_err(cv("remapping a channel"))?;
                outs.push(o);
            }
            core::merge(&outs, &mut self.out).map_err(cv("merging channels"))?;
        }
        Ok(())
    }

    /// Make the VR pair of `frame` and encode it as JPEG.
    pub fn process(&mut self, frame: &Image) -> Result<VrFrame, VrError> {
        self.remap(frame)?;
        jpeg::encode_bgr(&self.out, self.quality, &mut self.jpeg)?;
        Ok(VrFrame {
            jpeg: self.jpeg.to_vec(),
            width: self.out.cols() as u32,
            height: self.out.rows() as u32,
            header: None,
            frame_id: None,
        })
    }
}

/// `teletwin vr`: publish the Cardboard view of `source` on `server` at `fps` (a live source
/// gives a new frame each time, a still the same one) for `duration` seconds (None: until
/// `stop` says so); `stop` is asked before every frame.
pub fn serve(
    source: &mut crate::media::source::VideoSource,
    view: &mut VrView,
    server: &server::MjpegServer,
    fps: f64,
    duration: Option<f64>,
    stop: impl Fn() -> bool,
) -> Result<(), VrError> {
    let start = std::time::Instant::now();
    let period = std::time::Duration::from_secs_f64(1.0 / fps.max(1e-3));
    let mut next = start;
    while !duration.is_some_and(|d| start.elapsed().as_secs_f64() >= d) && !stop() {
        let frame = if source.is_live() {
            view.process(source.next_frame()?)?
        } else {
            view.process(source.frame())?
        };
        server.publish(frame, None);
        next += period;
        let now = std::time::Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    Ok(())
}
