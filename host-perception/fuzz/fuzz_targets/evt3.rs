#![no_main]
// The Evt3 decoder on arbitrary bytes: never a panic, and the streaming contract holds.

use libfuzzer_sys::fuzz_target;
use subtrack_perception::events::Format;

mod common;

fuzz_target!(|data: &[u8]| common::check(Format::Evt3, data));
