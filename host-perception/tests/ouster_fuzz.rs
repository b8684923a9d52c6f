//! The packet decoder and frame assembler never panic on arbitrary bytes: random,
//! truncated and bit-flipped packets of every profile are refused or counted.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use proptest::prelude::*;
use subtrack_perception::ouster::{
    Assembler, Checks, ColumnWindow, CrcCheck, DataFormat, Frame, PacketFormat, Profile,
};

fn format(profile: Profile, h: u32, w: u32, window: (u32, u32)) -> PacketFormat {
    PacketFormat::new(&DataFormat {
        pixels_per_column: h,
        columns_per_packet: 16,
        columns_per_frame: w,
        column_window: ColumnWindow {
            start: window.0 % w,
            end: window.1 % w,
        },
        pixel_shift_by_row: vec![0; h as usize],
        profile,
    })
}

fn profiles() -> impl Strategy<Value = Profile> {
    prop::sample::select(Profile::ALL.to_vec())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn random_bytes_never_panic(
        profile in profiles(),
        h in prop::sample::select(vec![16u32, 32, 64, 128]),
        w in prop::sample::select(vec![512u32, 1024, 2048]),
        window in (0u32..2048, 0u32..2048),
        packets in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..600), 1..8),
        crc in prop::sample::select(vec![CrcCheck::Off, CrcCheck::Auto, CrcCheck::Required]),
    ) {
        let f = format(profile, h, w, window);
        let checks = Checks { init_id: 0, serial: 0, crc };
        let mut asm = Assembler::new(f.clone(), checks, Frame::new(&f));
        for p in &packets {
            asm.push(p, |_, _| {});
        }
        asm.flush(|_, _| {});
        prop_assert!(asm.stats().packets_refused() + asm.stats().packets <= packets.len() as u64);
    }

    #[test]
    fn right_sized_random_packets_never_panic(
        profile in profiles(),
        h in prop::sample::select(vec![16u32, 32, 128]),
        seed in any::<u64>(),
        cut in 0usize..64,
        n in 1usize..6,
    ) {
        let f = format(profile, h, 1024, (0, 1023));
        let mut asm = Assembler::new(f.clone(), Checks { init_id: 0, serial: 0, crc: CrcCheck::Auto }, Frame::new(&f));
        let mut x = seed | 1;
        for i in 0..n {
            let mut p: Vec<u8> = (0..f.sizes.packet).map(|_| { x ^= x << 13; x ^= x >> 7; x ^= x << 17; x as u8 }).collect();
            if i % 2 == 1 {
                p.truncate(p.len().saturating_sub(cut));
            }
            asm.push(&p, |frame, info| {
                assert!(info.columns_received <= info.columns_expected + 1024);
                assert_eq!(frame.range.len(), f.pixels_per_column * 1024);
            });
        }
        asm.flush(|_, _| {});
    }
}
