//! Arbitrary bytes through the parsing entry (frame finder, signature check, message
//! decoding) and on into the link state machine: nothing may panic, and the parser must
//! account for every byte it drops.
#![no_main]

use libfuzzer_sys::fuzz_target;
use subtrack_bridge::link::{Link, LinkConfig};
use subtrack_bridge::{Codec, SigningConfig, SigningKey};

fuzz_target!(|data: &[u8]| {
    // First byte picks signing on/off and how the input is chunked, as datagrams and
    // serial reads split it differently.
    let Some((&mode, bytes)) = data.split_first() else {
        return;
    };
    let signing = (mode & 1 == 1).then_some(SigningConfig {
        key: SigningKey([0x42; 32]),
        link_id: 0,
        timestamp_at_t0: 1,
        require_signed_incoming: true,
    });
    let chunk = usize::from(mode >> 1).max(1);
    let mut codec = Codec::new(1, 191, signing);
    let Ok(mut link) = Link::new(LinkConfig {
        signing,
        ..LinkConfig::default()
    }) else {
        return;
    };
    let mut t = 0u64;
    let mut frames = 0u64;
    for c in bytes.chunks(chunk) {
        t += 10_000;
        codec.decode(c, |f| {
            frames += 1;
            let _ = link.handle_frame(t, &f);
        });
        let _ = link.start_streaming(t);
        let _ = link.request_offboard();
        for m in link.poll(t).messages {
            let _ = codec.encode(t, &m);
        }
    }
    let s = codec.parser_stats();
    assert_eq!(s.frames, frames);
    assert!(s.garbage_bytes <= bytes.len() as u64);
});
