//! What crosses the network between the two sites, and how.
//!
//! - [`wire`]: authenticated, replay-protected datagrams of at most 1200 bytes for video
//!   fragments, control, feedback, twin state, keyframe requests, repairs, NACKs and loss
//!   reports, with NAL-aligned fragmentation;
//! - [`fec`]: Reed–Solomon repair over each frame's fragments, sized to the reported loss, and
//!   in-order frame assembly through repair and retransmission;
//! - [`video`]: the video's policy on the link: the remote site's frame sender (fragments,
//!   repair, the resend ring) and the operator's frame receiver;
//! - [`transport`]: the [`transport::Transport`] trait, real UDP, and an emulated link (netem's
//!   model: delay, jitter, random and Gilbert–Elliott loss, reordering, duplication, a bandwidth
//!   cap);
//! - [`key`]: the pre-shared key, kept in a file both sites are given;
//! - [`handshake`]: the session-start handshake that proves both sites hold it and derives each
//!   session's own key, and the [`handshake::Link`] a site seals and opens datagrams with.
//!
//! A leaf of the loop: it carries bytes and knows nothing of the sites that send them.

pub mod fec;
pub mod handshake;
pub mod key;
pub mod transport;
pub mod video;
pub mod wire;
