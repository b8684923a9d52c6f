#![no_main]
// A whole file (header included) through the reader in small chunks, then the detector:
// header parsing, format and geometry detection, decoding and detection never panic.

use libfuzzer_sys::fuzz_target;
use subtrack_perception::events::EventReader;
use subtrack_perception::events::detector::{Detector, DetectorConfig};

fuzz_target!(|data: &[u8]| {
    let Ok(mut r) = EventReader::new(data) else {
        return;
    };
    r.set_chunk_size(1 + data.len() % 97);
    let g = r.geometry();
    let Ok(mut det) = Detector::new(&DetectorConfig::new(g)) else {
        return;
    };
    let mut windows = 0u64;
    {
        let mut sink = det.sink(|w| {
            windows += 1;
            for c in w.clusters {
                assert!(
                    c.u >= 0.0
                        && c.u < f32::from(g.width)
                        && c.v >= 0.0
                        && c.v < f32::from(g.height)
                );
            }
        });
        let _ = r.read_all(&mut sink);
    }
    det.finish(|_| windows += 1);
    assert!(det.stats().events <= r.stats().events);
});
