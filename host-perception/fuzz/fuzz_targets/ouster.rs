#![no_main]
// Any bytes as Ouster lidar packets of every profile, checked and assembled into frames
// (full and reflector sinks): refused or counted, never a panic.

use libfuzzer_sys::fuzz_target;
use subtrack_perception::ouster::{
    Assembler, Checks, ColumnWindow, CrcCheck, DataFormat, Frame, PacketFormat, Profile,
};

fuzz_target!(|data: &[u8]| {
    if data.len() < 4 {
        return;
    }
    // First bytes: profile, channels, window; then packets cut at 0xA5 0x5A markers.
    let profile = Profile::ALL[usize::from(data[0] % 4)];
    let h = [16u32, 32, 64, 128][usize::from(data[1] % 4)];
    let w = 512u32;
    let window = ColumnWindow {
        start: u32::from(data[2]) * 2 % w,
        end: u32::from(data[3]) * 2 % w,
    };
    let format = PacketFormat::new(&DataFormat {
        pixels_per_column: h,
        columns_per_packet: 16,
        columns_per_frame: w,
        column_window: window,
        pixel_shift_by_row: vec![0; h as usize],
        profile,
    });
    let checks = Checks {
        init_id: 0,
        serial: 0,
        crc: CrcCheck::Auto,
    };
    let mut asm = Assembler::new(format.clone(), checks, Frame::new(&format));
    let body = &data[4..];
    for packet in body.split(|&b| b == 0xA5) {
        // Pad short pieces to the profile's size now and then, to reach the column code.
        let mut p = packet.to_vec();
        if p.first() == Some(&0x5A) {
            p.resize(format.sizes.packet, 0x11);
        }
        asm.push(&p, |frame, info| {
            assert!(info.columns_received <= info.columns_expected.max(w));
            assert_eq!(frame.range.len(), (h * w) as usize);
        });
    }
    asm.flush(|_, _| {});
});
