// Shared by the decoder targets: decode the input whole and cut in two, and check the
// decoder's contract: every event inside the geometry, the same events and the same
// outcome whatever the cut, error offsets inside the input.

use subtrack_perception::events::{AnyDecoder, EventBuffer, Format, Geometry};

pub fn check(format: Format, data: &[u8]) {
    if data.len() < 3 {
        return;
    }
    // First bytes: geometry (small sizes make out-of-geometry faults likely) and the cut.
    let g = Geometry::new(1 + u16::from(data[0]) * 8, 1 + u16::from(data[1]) * 8);
    let cut_at = usize::from(data[2]);
    let body = &data[3..];
    let mut whole = AnyDecoder::new(format, g, 0);
    let mut a = EventBuffer::default();
    let ra = whole.decode(body, &mut a).and_then(|()| whole.finish());
    let cut = cut_at.min(body.len());
    let mut split = AnyDecoder::new(format, g, 0);
    let mut b = EventBuffer::default();
    let rb = split
        .decode(&body[..cut], &mut b)
        .and_then(|()| split.decode(&body[cut..], &mut b))
        .and_then(|()| split.finish());
    // Two bytes at a time: the word-by-word exact path only (no block is ever whole).
    let mut pairs = AnyDecoder::new(format, g, 0);
    let mut c = EventBuffer::default();
    let mut rc = Ok(());
    for p in body.chunks(2) {
        rc = pairs.decode(p, &mut c);
        if rc.is_err() {
            break;
        }
    }
    let rc = rc.and_then(|()| pairs.finish());
    assert_eq!(ra, rc, "fast and exact paths disagree");
    assert_eq!(a, c, "fast and exact paths disagree");
    for e in a.events.iter().chain(&b.events) {
        assert!(e.x < g.width && e.y < g.height, "{e:?} outside {g:?}");
    }
    match (&ra, &rb) {
        (Ok(()), Ok(())) => {
            assert_eq!(a, b);
            assert_eq!(whole.stats().events, a.events.len() as u64);
        }
        (Err(x), Err(y)) => {
            assert_eq!(x, y);
            assert!(x.offset < body.len() as u64 + 1);
            assert_eq!(a, b);
        }
        _ => panic!("whole {ra:?} vs split {rb:?}"),
    }
}
