//! The fuzz seed corpus (`fuzz/seeds/`) is made of valid streams written by this crate's
//! encoders; this test checks that each seed still decodes to what it was made from, and
//! rewrites the seeds when `SUBTRACK_WRITE_SEEDS=1`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::path::PathBuf;

use subtrack_perception::events::synth::{HotPixel, Marker, Scene, Source};
use subtrack_perception::events::{
    AnyDecoder, Event, EventBuffer, EventReader, Format, Geometry, Trigger, dat, evt2, evt3,
};

/// The fuzz targets read the geometry and a cut from the first three bytes.
fn prefix(g: Geometry) -> Vec<u8> {
    vec![((g.width - 1) / 8) as u8, ((g.height - 1) / 8) as u8, 77]
}

fn scene_events(g: Geometry, ms: u64) -> Vec<Event> {
    let sc = Scene::new(g, 2)
        .with(Source::Marker(Marker::new(20.0, 20.0, 10.0)))
        .with(Source::HotPixel(HotPixel {
            x: 3,
            y: 5,
            rate_hz: 2000.0,
        }))
        .with(Source::Noise(20_000.0));
    let mut ev = Vec::new();
    sc.generate(0, ms * 1000, &mut ev);
    ev
}

fn seeds() -> Vec<(&'static str, String, Vec<u8>, Vec<Event>)> {
    let g = Geometry::new(65, 49);
    let ev = scene_events(g, 120);
    let mut v = Vec::new();
    // EVT 3.0 with vectors, a trigger and OTHERS/CONTINUED words.
    let mut w = Vec::new();
    let mut enc = evt3::Encoder::new();
    for (i, &e) in ev.iter().enumerate() {
        enc.push(e, &mut w).unwrap();
        if i == 10 {
            enc.trigger(
                Trigger {
                    t: e.t,
                    id: 1,
                    value: true,
                },
                &mut w,
            )
            .unwrap();
        }
        // Runs along a row so that vectors appear.
        if i % 50 == 0 {
            for k in 1..6 {
                enc.push(
                    Event {
                        x: (e.x + k).min(63),
                        ..e
                    },
                    &mut w,
                )
                .unwrap_or(());
            }
        }
    }
    enc.flush(&mut w);
    w.extend_from_slice(&[0x01, 0xE0, 0x02, 0x70, 0x03, 0xF0]);
    let mut dec = Vec::new();
    evt3::Decoder::new(g).decode(&w, &mut dec).unwrap();
    let mut s = prefix(g);
    s.extend_from_slice(&w);
    v.push(("evt3", "scene.bin".to_string(), s, dec.clone()));
    let mut file = evt3::Encoder::header(g);
    file.extend_from_slice(&w);
    v.push(("reader", "scene_evt3.raw".to_string(), file, dec));
    // EVT 2.0.
    let w2 = evt2::encode(&ev).unwrap();
    let mut s = prefix(g);
    s.extend_from_slice(&w2);
    v.push(("evt2", "scene.bin".to_string(), s, ev.clone()));
    let mut file = format!("% evt 2.0\n% geometry {}x{}\n", g.width, g.height).into_bytes();
    file.extend_from_slice(&w2);
    v.push(("reader", "scene_evt2.raw".to_string(), file, ev.clone()));
    // DAT.
    let d = dat::encode(&ev);
    let mut s = prefix(g);
    s.extend_from_slice(&d);
    v.push(("dat", "scene.bin".to_string(), s, ev.clone()));
    let mut file =
        format!("% Version 2\n% Width {}\n% Height {}\n", g.width, g.height).into_bytes();
    file.extend_from_slice(&d);
    v.push(("reader", "scene.dat".to_string(), file, ev));
    v
}

#[test]
fn seeds_decode_to_what_they_were_made_from() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fuzz/seeds");
    let write = std::env::var("SUBTRACK_WRITE_SEEDS").is_ok_and(|v| v == "1");
    for (target, name, bytes, events) in seeds() {
        let path = root.join(target).join(&name);
        if write {
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(&path, &bytes).unwrap();
        }
        let stored = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_eq!(
            stored,
            bytes,
            "{} is stale: rerun with SUBTRACK_WRITE_SEEDS=1",
            path.display()
        );
        let mut got = EventBuffer::default();
        if target == "reader" {
            EventReader::new(&bytes[..])
                .unwrap()
                .read_all(&mut got)
                .unwrap();
        } else {
            let f = match target {
                "evt3" => Format::Evt3,
                "evt2" => Format::Evt2,
                _ => Format::Dat,
            };
            let g = Geometry::new(1 + u16::from(bytes[0]) * 8, 1 + u16::from(bytes[1]) * 8);
            let mut d = AnyDecoder::new(f, g, 0);
            d.decode(&bytes[3..], &mut got).unwrap();
            d.finish().unwrap();
        }
        assert_eq!(got.events, events, "{target}/{name}");
        assert!(!events.is_empty());
    }
}
