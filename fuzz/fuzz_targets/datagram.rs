//! Fuzz the receiving side of the wire format: any bytes go through the receiver (header checks,
//! authentication, replay window), every payload parser and the reassembler; nothing may panic.
//! A second pass seals the input as a payload and opens it, which must give it back.
#![no_main]

use libfuzzer_sys::fuzz_target;

// The wire format's own source, the very code teletwin's sites run: it depends on nothing else
// in the crate (only chacha20poly1305 and thiserror), so the fuzzer builds in seconds instead of
// building the renderer, the codecs and Rerun under coverage instrumentation.
#[path = "../../src/net/wire.rs"]
#[allow(dead_code)]
mod wire;

use wire::{
    fragment_nal_aligned, parse_header, Control, Feedback, Header, Hello, Kind, Reassembler,
    Receiver, Sender, StateFrame, Welcome, MAX_PAYLOAD,
};

const KEY: [u8; 32] = [0x42; 32];

fuzz_target!(|data: &[u8]| {
    let mut rx = Receiver::new(&KEY, 1);
    let _ = rx.open(data);
    let _ = Control::decode(data);
    let _ = Feedback::decode(data);
    let _ = StateFrame::decode(data);
    let _ = Hello::decode(data);
    let _ = Welcome::decode(data);
    let mut hs = Receiver::unwindowed(&KEY, 0);
    let _ = hs.try_open(data);
    let mut reasm = Reassembler::new();
    if let Ok(h) = parse_header(data) {
        let _ = reasm.push(&h, data.to_vec());
    }
    for (flags, p) in fragment_nal_aligned(data) {
        let mut h = Header::new(Kind::Video);
        h.flags = flags;
        let _ = reasm.push(&h, p);
    }
    if data.len() <= MAX_PAYLOAD {
        let mut tx = Sender::new(&KEY, 1);
        let mut d = Vec::new();
        tx.seal(Header::new(Kind::Feedback), data, &mut d)
            .expect("a payload that fits seals");
        let (_, back) = rx.open(&d).expect("a sealed datagram opens");
        assert_eq!(back, data);
    }
});
