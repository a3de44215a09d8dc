//! HEVC encoding and decoding through FFmpeg (`ffmpeg-next`): libx265 on the remote site, the
//! `hevc` decoder on the operator's (thesis 3.1: "encoded by H.265 … using FFmpeg").
//!
//! The encoder takes RGBA frames, converts them to YUV 4:2:0 with swscale and gives one Annex-B
//! access unit per frame (x265's zero-latency tuning has no lookahead and no B-frames, so every
//! frame comes out at once). Parameter sets are repeated before every keyframe so a receiver can
//! join or recover at any keyframe. Keyframes come every `keyint` frames and whenever
//! [`Encoder::request_keyframe`] asks (the receiver's keyframe request after a loss); with
//! `intra_refresh` a moving column of intra blocks replaces periodic keyframes (x265's
//! `intra-refresh`), which spreads the keyframe's burst of bits over `keyint` frames and heals a
//! picture damaged by a lost frame within a refresh period. It is run with x265's
//! `constrained-intra`: without it the refreshed blocks are predicted from damaged neighbours
//! and the picture does not heal (measured: after a lost frame, FFmpeg's decoder fills the
//! missing reference grey; PSNR 10.7 dB, and still 21.9 dB two refresh periods later without
//! constrained intra; 36.3 dB at the end of the first refresh sweep with it).

use ffmpeg_next as ffmpeg;

use ffmpeg::format::Pixel;
use ffmpeg::software::scaling;
use serde::{Deserialize, Serialize};

use super::Image;

/// Errors of the codec.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CodecError {
    /// FFmpeg reported an error.
    #[error("{what}: {source}")]
    Ffmpeg {
        /// What was being done.
        what: &'static str,
        /// FFmpeg's error.
        source: ffmpeg::Error,
    },
    /// The FFmpeg build lacks a codec.
    #[error("this FFmpeg has no {0} (Debian's libavcodec59 has libx265 and hevc)")]
    Missing(&'static str),
    /// A setting is out of its domain.
    #[error("codec settings: {0}")]
    Config(String),
    /// A frame of the wrong size was given.
    #[error("frame is {got_w}×{got_h} with {got_len} bytes; the encoder takes {w}×{h} RGBA")]
    FrameSize {
        /// Width given.
        got_w: u32,
        /// Height given.
        got_h: u32,
        /// Bytes given.
        got_len: usize,
        /// Encoder width.
        w: u32,
        /// Encoder height.
        h: u32,
    },
}

fn ff(what: &'static str) -> impl FnOnce(ffmpeg::Error) -> CodecError {
    move |source| CodecError::Ffmpeg { what, source }
}

/// Encoder settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CodecConfig {
    /// Width, pixels (even).
    pub width: u32,
    /// Height, pixels (even).
    pub height: u32,
    /// Frame rate, frames per second (default 24, the thesis's).
    pub fps: u32,
    /// Target bit rate, kbit/s (default 2000).
    pub bitrate_kbps: u32,
    /// Frames between keyframes (default 48: two seconds).
    pub keyint: u32,
    /// Replace periodic keyframes by a moving intra-refresh column (default false).
    pub intra_refresh: bool,
    /// x265 preset (default "ultrafast").
    pub preset: String,
    /// x265 tuning (default "zerolatency").
    pub tune: String,
    /// Threads each frame's encode is spread over (x265's wavefront parallelism, its `pools`;
    /// default 1, as the trials need: their sweep runs a trial on every core). Frames are never
    /// encoded in parallel (`frame-threads=1`): that would hold each frame back behind the next.
    pub threads: u32,
}

impl Default for CodecConfig {
    fn default() -> Self {
        CodecConfig {
            width: 640,
            height: 480,
            fps: 24,
            bitrate_kbps: 2000,
            keyint: 48,
            intra_refresh: false,
            preset: "ultrafast".into(),
            tune: "zerolatency".into(),
            threads: 1,
        }
    }
}

impl CodecConfig {
    /// Check the domain of every value.
    pub fn validate(&self) -> Result<(), CodecError> {
        let bad = |m: String| Err(CodecError::Config(m));
        if self.width < 16
            || self.height < 16
            || !self.width.is_multiple_of(2)
            || !self.height.is_multiple_of(2)
        {
            return bad(format!(
                "size {}×{} must be even and at least 16×16",
                self.width, self.height
            ));
        }
        if self.fps == 0 || self.fps > 240 {
            return bad(format!("fps {} is not in 1..=240", self.fps));
        }
        if self.bitrate_kbps < 50 {
            return bad(format!("bitrate_kbps {} is below 50", self.bitrate_kbps));
        }
        if self.keyint == 0 {
            return bad("keyint must be at least 1".into());
        }
        if !(1..=16).contains(&self.threads) {
            return bad(format!("threads {} is not in 1..=16", self.threads));
        }
        for (name, v) in [("preset", &self.preset), ("tune", &self.tune)] {
            if !v.chars().all(|c| c.is_ascii_alphanumeric() || c == '-') || v.is_empty() {
                return bad(format!("{name} `{v}` is not an x265 {name} name"));
            }
        }
        Ok(())
    }
}

/// Start FFmpeg once and quieten its log to errors.
fn init() -> Result<(), CodecError> {
    ffmpeg::init().map_err(ff("starting FFmpeg"))?;
    ffmpeg::util::log::set_level(ffmpeg::util::log::Level::Error);
    Ok(())
}

/// One encoded frame: an Annex-B access unit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EncodedFrame {
    /// The access unit (start codes and NAL units).
    pub data: Vec<u8>,
    /// Whether a decoder can start here (IRAP picture with parameter sets).
    pub keyframe: bool,
    /// Frame number.
    pub pts: i64,
}

/// The HEVC encoder (see the module docs).
pub struct Encoder {
    config: CodecConfig,
    enc: ffmpeg::encoder::Video,
    sws: scaling::Context,
    rgba: ffmpeg::frame::Video,
    yuv: ffmpeg::frame::Video,
    packet: ffmpeg::Packet,
    pts: i64,
    force_key: bool,
}

impl Encoder {
    /// An encoder with `config` (validated).
    pub fn new(config: &CodecConfig) -> Result<Self, CodecError> {
        config.validate()?;
        init()?;
        let codec =
            ffmpeg::encoder::find_by_name("libx265").ok_or(CodecError::Missing("libx265"))?;
        let ctx = ffmpeg::codec::context::Context::new_with_codec(codec);
        let mut enc = ctx.encoder().video().map_err(ff("making the encoder"))?;
        let (w, h) = (config.width, config.height);
        enc.set_width(w);
        enc.set_height(h);
        enc.set_format(Pixel::YUV420P);
        enc.set_time_base((1, config.fps as i32));
        enc.set_frame_rate(Some((config.fps as i32, 1)));
        enc.set_bit_rate(config.bitrate_kbps as usize * 1000);
        enc.set_max_bit_rate(config.bitrate_kbps as usize * 1000);
        enc.set_gop(config.keyint);
        enc.set_max_b_frames(0);
        let mut opts = ffmpeg::Dictionary::new();
        opts.set("preset", &config.preset);
        opts.set("tune", &config.tune);
        // A forced I frame becomes an IDR (a clean restart point for a receiver that lost data).
        opts.set("forced-idr", "1");
        let vbv = config.bitrate_kbps.to_string();
        let mut params = format!(
            "log-level=error:repeat-headers=1:keyint={}:min-keyint=1:scenecut=0:bframes=0:frame-threads=1:pools={}:vbv-maxrate={vbv}:vbv-bufsize={}",
            config.keyint,
            config.threads.max(1),
            // One frame's worth of buffer: the rate is held frame by frame, not over seconds.
            (config.bitrate_kbps / config.fps).max(1) * 2
        );
        if config.intra_refresh {
            params.push_str(":intra-refresh=1:constrained-intra=1");
        }
        opts.set("x265-params", &params);
        let enc = enc.open_with(opts).map_err(ff("opening libx265"))?;
        let sws = scaling::Context::get(
            Pixel::RGBA,
            w,
            h,
            Pixel::YUV420P,
            w,
            h,
            scaling::Flags::BILINEAR,
        )
        .map_err(ff("making the RGBA → YUV converter"))?;
        Ok(Encoder {
            config: config.clone(),
            enc,
            sws,
            rgba: ffmpeg::frame::Video::new(Pixel::RGBA, w, h),
            yuv: ffmpeg::frame::Video::new(Pixel::YUV420P, w, h),
            packet: ffmpeg::Packet::empty(),
            pts: 0,
            force_key: true,
        })
    }

    /// The settings.
    pub fn config(&self) -> &CodecConfig {
        &self.config
    }

    /// Make the next frame a keyframe.
    pub fn request_keyframe(&mut self) {
        self.force_key = true;
    }

    /// Encode one frame; returns its access unit (None only if the encoder held it back, which
    /// the zero-latency tuning does not do).
    pub fn encode(&mut self, image: &Image) -> Result<Option<EncodedFrame>, CodecError> {
        let (w, h) = (self.config.width, self.config.height);
        if image.width != w || image.height != h || image.data.len() != (w * h * 4) as usize {
            return Err(CodecError::FrameSize {
                got_w: image.width,
                got_h: image.height,
                got_len: image.data.len(),
                w,
                h,
            });
        }
        let stride = self.rgba.stride(0);
        let row = (w * 4) as usize;
        let dst = self.rgba.data_mut(0);
        for y in 0..h as usize {
            dst[y * stride..y * stride + row].copy_from_slice(&image.data[y * row..(y + 1) * row]);
        }
        self.sws
            .run(&self.rgba, &mut self.yuv)
            .map_err(ff("converting RGBA to YUV"))?;
        self.yuv.set_pts(Some(self.pts));
        self.yuv.set_kind(if self.force_key {
            ffmpeg::picture::Type::I
        } else {
            ffmpeg::picture::Type::None
        });
        self.force_key = false;
        self.pts += 1;
        self.enc
            .send_frame(&self.yuv)
            .map_err(ff("sending a frame to libx265"))?;
        let mut out: Option<EncodedFrame> = None;
        loop {
            match self.enc.receive_packet(&mut self.packet) {
                Ok(()) => {
                    let data = self.packet.data().unwrap_or(&[]);
                    match &mut out {
                        // Two packets for one frame do not happen with zero latency; keep both
                        // if they do, in order.
                        Some(o) => o.data.extend_from_slice(data),
                        None => {
                            out = Some(EncodedFrame {
                                data: data.to_vec(),
                                keyframe: self.packet.is_key(),
                                pts: self.packet.pts().unwrap_or(self.pts - 1),
                            })
                        }
                    }
                }
                Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::util::error::EAGAIN => {
                    break
                }
                Err(ffmpeg::Error::Eof) => break,
                Err(e) => return Err(ff("receiving a packet from libx265")(e)),
            }
        }
        Ok(out)
    }
}

/// The HEVC decoder: access units in, RGBA frames out.
pub struct Decoder {
    dec: ffmpeg::decoder::Video,
    sws: Option<(u32, u32, Pixel, scaling::Context)>,
    frame: ffmpeg::frame::Video,
    rgba: ffmpeg::frame::Video,
}

impl Decoder {
    /// A decoder.
    pub fn new() -> Result<Self, CodecError> {
        init()?;
        let codec =
            ffmpeg::decoder::find(ffmpeg::codec::Id::HEVC).ok_or(CodecError::Missing("hevc"))?;
        let mut ctx = ffmpeg::codec::context::Context::new_with_codec(codec);
        // One frame in, one frame out: no frame-threading delay.
        ctx.set_threading(ffmpeg::codec::threading::Config {
            kind: ffmpeg::codec::threading::Type::None,
            count: 1,
            ..Default::default()
        });
        let dec = ctx
            .decoder()
            .video()
            .map_err(ff("opening the hevc decoder"))?;
        Ok(Decoder {
            dec,
            sws: None,
            frame: ffmpeg::frame::Video::empty(),
            rgba: ffmpeg::frame::Video::empty(),
        })
    }

    /// Decode one access unit. Returns the frame it completes, if any; a corrupt or undecodable
    /// unit (after a loss) is an error the caller answers with a keyframe request.
    pub fn decode(&mut self, access_unit: &[u8]) -> Result<Option<Image>, CodecError> {
        let packet = ffmpeg::Packet::copy(access_unit);
        self.dec
            .send_packet(&packet)
            .map_err(ff("decoding an access unit"))?;
        let mut image = None;
        loop {
            match self.dec.receive_frame(&mut self.frame) {
                Ok(()) => image = Some(self.convert_frame()?),
                Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::util::error::EAGAIN => {
                    break
                }
                Err(ffmpeg::Error::Eof) => break,
                Err(e) => return Err(ff("receiving a decoded frame")(e)),
            }
        }
        Ok(image)
    }

    fn convert_frame(&mut self) -> Result<Image, CodecError> {
        let (w, h, fmt) = (self.frame.width(), self.frame.height(), self.frame.format());
        let stale = self
            .sws
            .as_ref()
            .is_none_or(|(sw, sh, sf, _)| (*sw, *sh, *sf) != (w, h, fmt));
        if stale {
            let ctx = scaling::Context::get(fmt, w, h, Pixel::RGBA, w, h, scaling::Flags::BILINEAR)
                .map_err(ff("making the YUV → RGBA converter"))?;
            self.sws = Some((w, h, fmt, ctx));
            self.rgba = ffmpeg::frame::Video::new(Pixel::RGBA, w, h);
        }
        if let Some((_, _, _, sws)) = &mut self.sws {
            sws.run(&self.frame, &mut self.rgba)
                .map_err(ff("converting YUV to RGBA"))?;
        }
        let stride = self.rgba.stride(0);
        let row = (w * 4) as usize;
        let src = self.rgba.data(0);
        let mut data = Vec::with_capacity(row * h as usize);
        for y in 0..h as usize {
            data.extend_from_slice(&src[y * stride..y * stride + row]);
        }
        Ok(Image {
            width: w,
            height: h,
            data,
        })
    }
}

/// Peak signal-to-noise ratio of `b` against `a` over the RGB channels, dB (infinite when equal).
pub fn psnr(a: &Image, b: &Image) -> Option<f64> {
    if a.width != b.width || a.height != b.height || a.data.len() != b.data.len() {
        return None;
    }
    let mut se = 0.0f64;
    let mut n = 0usize;
    for (pa, pb) in a.data.chunks_exact(4).zip(b.data.chunks_exact(4)) {
        for c in 0..3 {
            let d = pa[c] as f64 - pb[c] as f64;
            se += d * d;
        }
        n += 3;
    }
    let mse = se / n.max(1) as f64;
    Some(if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: u32, h: u32, t: u32) -> Image {
        let mut data = Vec::with_capacity((w * h * 4) as usize);
        for y in 0..h {
            for x in 0..w {
                let inside = (x + 3 * t).abs_diff(w / 2) < 60 && y.abs_diff(h / 2) < 40;
                let (r, g, b) = if inside {
                    (220, 60, 40)
                } else {
                    ((x * 255 / w) as u8, (y * 255 / h) as u8, 128)
                };
                data.extend_from_slice(&[r, g, b, 255]);
            }
        }
        Image {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn encode_decode_round_trip_keeps_the_picture() {
        round_trip(1);
    }

    /// Spread over two threads, each frame still leaves as its own access unit, at once: no
    /// frame is held back for the parallelism.
    #[test]
    fn a_frame_encoded_on_two_threads_leaves_at_once_and_keeps_the_picture() {
        round_trip(2);
        for threads in [0, 17] {
            let e = CodecConfig {
                threads,
                ..Default::default()
            }
            .validate()
            .unwrap_err();
            assert!(e.to_string().contains("threads"), "{e}");
        }
    }

    fn round_trip(threads: u32) {
        let cfg = CodecConfig {
            width: 320,
            height: 240,
            threads,
            ..Default::default()
        };
        let mut enc = Encoder::new(&cfg).unwrap();
        let mut dec = Decoder::new().unwrap();
        let mut worst = f64::INFINITY;
        for t in 0..24 {
            let img = pattern(320, 240, t);
            let au = enc
                .encode(&img)
                .unwrap()
                .expect("one access unit per frame");
            assert_eq!(au.keyframe, t == 0, "frame {t}");
            let out = dec
                .decode(&au.data)
                .unwrap()
                .expect("one frame per access unit");
            worst = worst.min(psnr(&img, &out).unwrap());
        }
        assert!(worst > 35.0, "PSNR {worst:.1} dB");
        enc.request_keyframe();
        assert!(
            enc.encode(&pattern(320, 240, 30))
                .unwrap()
                .unwrap()
                .keyframe
        );
    }

    #[test]
    fn bad_settings_and_frames_are_refused() {
        let e = Encoder::new(&CodecConfig {
            width: 641,
            ..Default::default()
        })
        .err()
        .unwrap();
        assert!(e.to_string().contains("even"), "{e}");
        let e = Encoder::new(&CodecConfig {
            preset: "ultra;fast".into(),
            ..Default::default()
        })
        .err()
        .unwrap();
        assert!(e.to_string().contains("preset"), "{e}");
        let mut enc = Encoder::new(&CodecConfig {
            width: 64,
            height: 64,
            ..Default::default()
        })
        .unwrap();
        let e = enc.encode(&pattern(32, 32, 0)).unwrap_err();
        assert!(e.to_string().contains("32×32"), "{e}");
    }

    #[test]
    fn garbage_is_an_error_not_a_crash() {
        let mut dec = Decoder::new().unwrap();
        let mut junk = vec![0, 0, 0, 1, 0x40, 0x01];
        junk.extend((0..500u32).map(|i| (i * 7919 % 251) as u8));
        // Either an error or no picture: never a panic, never a picture from nothing.
        if let Ok(Some(img)) = dec.decode(&junk) {
            panic!("a picture from garbage: {}×{}", img.width, img.height);
        }
    }
}
