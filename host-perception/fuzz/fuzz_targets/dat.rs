#![no_main]
// The Dat decoder on arbitrary bytes: never a panic, and the streaming contract holds.

use libfuzzer_sys::fuzz_target;
use subtrack_perception::events::Format;

mod common;

fuzz_target!(|data: &[u8]| common::check(Format::Dat, data));
