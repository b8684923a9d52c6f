#![no_main]
// Any bytes as an MCAP log through the bounded reader: it never panics, never allocates
// past its limits, and hands messages out in log-time order.

use libfuzzer_sys::fuzz_target;
use std::io::Cursor;
use subtrack_perception::replay::log::LogReader;

fuzz_target!(|data: &[u8]| {
    let mut r = LogReader::new(Cursor::new(data), data.len() as u64);
    let mut last = 0u64;
    while let Ok(Some(m)) = r.next_message() {
        assert!(m.log_time >= last);
        last = m.log_time;
    }
});
