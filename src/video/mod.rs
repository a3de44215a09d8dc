//! The video path: what crosses the network between the two sites.
//!
//! This first slice holds the wire format ([`wire`]): authenticated, replay-protected datagrams
//! of at most 1200 bytes for video fragments, control, feedback and keyframe requests, with
//! NAL-aligned fragmentation and reassembly. The renderer, the camera source, HEVC, the
//! transports and the network emulator build on it.

pub mod link;
pub mod wire;
