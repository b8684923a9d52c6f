//! The three real Prophesee recordings decode exactly: against each other (evt3.raw and
//! gen4.dat hold the same events, t shifted by -11,194,368 us) and against the SHA3-224
//! digests that faery 0.7.1 publishes for them (`tests/assets.py`), computed by faery's
//! own decoders over little-endian `t: u64`, `x: u16`, `y: u16`, `on: bool` arrays.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::path::PathBuf;

use subtrack_perception::events::{AnyDecoder, Event, EventReader, Format, Geometry, evt3};

/// The recording, or `None` when the user opted out of real-data tests (never under CI).
fn data(name: &str) -> Option<PathBuf> {
    subtrack_testkit::data_file(&format!("prophesee/{name}"))
}

fn decode(name: &str) -> Option<(Vec<Event>, Geometry, Format)> {
    let mut r = EventReader::open(data(name)?).unwrap();
    let mut ev = Vec::new();
    r.read_all(&mut ev).unwrap();
    Some((ev, r.geometry(), r.format()))
}

/// SHA3-224 (FIPS 202), enough for the digests faery publishes.
struct Sha3_224 {
    st: [u64; 25],
    buf: Vec<u8>,
}

impl Sha3_224 {
    const RATE: usize = 144;
    fn new() -> Self {
        Self {
            st: [0; 25],
            buf: Vec::new(),
        }
    }
    fn update(&mut self, b: &[u8]) {
        self.buf.extend_from_slice(b);
        let whole = self.buf.len() / Self::RATE * Self::RATE;
        for block in self.buf[..whole].chunks_exact(Self::RATE) {
            absorb(&mut self.st, block);
        }
        self.buf.drain(..whole);
    }
    fn hex(mut self) -> String {
        let mut last = self.buf.clone();
        last.resize(Self::RATE, 0);
        last[self.buf.len()] ^= 0x06;
        last[Self::RATE - 1] ^= 0x80;
        absorb(&mut self.st, &last);
        self.st
            .iter()
            .flat_map(|l| l.to_le_bytes())
            .take(28)
            .map(|b| format!("{b:02x}"))
            .collect()
    }
}

fn absorb(st: &mut [u64; 25], block: &[u8]) {
    for (i, c) in block.chunks_exact(8).enumerate() {
        st[i] ^= u64::from_le_bytes(c.try_into().unwrap());
    }
    keccak_f(st);
}

fn keccak_f(a: &mut [u64; 25]) {
    const RC: [u64; 24] = [
        0x0000000000000001,
        0x0000000000008082,
        0x800000000000808A,
        0x8000000080008000,
        0x000000000000808B,
        0x0000000080000001,
        0x8000000080008081,
        0x8000000000008009,
        0x000000000000008A,
        0x0000000000000088,
        0x0000000080008009,
        0x000000008000000A,
        0x000000008000808B,
        0x800000000000008B,
        0x8000000000008089,
        0x8000000000008003,
        0x8000000000008002,
        0x8000000000000080,
        0x000000000000800A,
        0x800000008000000A,
        0x8000000080008081,
        0x8000000000008080,
        0x0000000080000001,
        0x8000000080008008,
    ];
    const ROT: [u32; 25] = [
        0, 1, 62, 28, 27, 36, 44, 6, 55, 20, 3, 10, 43, 25, 39, 41, 45, 15, 21, 8, 18, 2, 61, 56,
        14,
    ];
    for rc in RC {
        let mut c = [0u64; 5];
        for x in 0..5 {
            c[x] = a[x] ^ a[x + 5] ^ a[x + 10] ^ a[x + 15] ^ a[x + 20];
        }
        for x in 0..5 {
            let d = c[(x + 4) % 5] ^ c[(x + 1) % 5].rotate_left(1);
            for y in 0..5 {
                a[x + 5 * y] ^= d;
            }
        }
        let mut b = [0u64; 25];
        for x in 0..5 {
            for y in 0..5 {
                b[y + 5 * ((2 * x + 3 * y) % 5)] = a[x + 5 * y].rotate_left(ROT[x + 5 * y]);
            }
        }
        for x in 0..5 {
            for y in 0..5 {
                a[x + 5 * y] = b[x + 5 * y] ^ (!b[(x + 1) % 5 + 5 * y] & b[(x + 2) % 5 + 5 * y]);
            }
        }
        a[0] ^= rc;
    }
}

#[test]
fn sha3_224_known_answers() {
    let h = Sha3_224::new();
    assert_eq!(
        h.hex(),
        "6b4e03423667dbb73b6e15454f0eb1abd4597f9a1b078e3f5b5a6bc7"
    );
    let mut h = Sha3_224::new();
    h.update(&[b'a'; 200]);
    let mut h2 = Sha3_224::new();
    for _ in 0..200 {
        h2.update(b"a");
    }
    assert_eq!(h.hex(), h2.hex());
}

/// Digests of (t, x, y, on) as faery computes them.
fn digests(ev: &[Event]) -> [String; 4] {
    let (mut t, mut x, mut y, mut on) = (
        Sha3_224::new(),
        Sha3_224::new(),
        Sha3_224::new(),
        Sha3_224::new(),
    );
    let mut bt = Vec::with_capacity(ev.len() * 8);
    let mut bx = Vec::with_capacity(ev.len() * 2);
    let mut by = Vec::with_capacity(ev.len() * 2);
    let mut bo = Vec::with_capacity(ev.len());
    for e in ev {
        bt.extend_from_slice(&e.t.to_le_bytes());
        bx.extend_from_slice(&e.x.to_le_bytes());
        by.extend_from_slice(&e.y.to_le_bytes());
        bo.push(e.p);
    }
    t.update(&bt);
    x.update(&bx);
    y.update(&by);
    on.update(&bo);
    [t.hex(), x.hex(), y.hex(), on.hex()]
}

#[test]
fn evt3_matches_faery_and_the_facts() {
    let Some((ev, g, f)) = decode("evt3.raw") else {
        return;
    };
    assert_eq!((g, f), (Geometry::IMX636, Format::Evt3));
    assert_eq!(ev.len(), 1_218_618);
    assert_eq!(ev.first().unwrap().t, 11_200_224);
    assert_eq!(ev.last().unwrap().t, 21_968_221);
    assert_eq!(
        digests(&ev),
        [
            "5844f7335f33b60910c5956fac9a6b169414a54f2da8ca2c6d17012d",
            "436762030fbc50f12caaf9fff1fa3a55d3aaff574e8d84159f9eabe6",
            "e7793490007f5b8ad1aa61f3c5adb6af5471af1c40164cd44b17f961",
            "7829ba15f633174ffae397128ce7b2c97bb39bcb7f0042060007c65a",
        ]
    );
}

#[test]
fn evt2_matches_faery_and_the_facts() {
    let Some((ev, g, f)) = decode("evt2.raw") else {
        return;
    };
    assert_eq!((g, f), (Geometry::GEN3, Format::Evt2));
    assert_eq!(ev.len(), 521_252);
    assert_eq!(ev.first().unwrap().t, 913_716_224);
    assert_eq!(ev.last().unwrap().t, 913_812_095);
    assert_eq!(
        digests(&ev),
        [
            "9855ba39c1baea316ae623b72466e420df60a7510248391856eb4eaf",
            "93fc6cff19b483fd48ca53345c6c1cf05123681d7b7272a1717e9303",
            "07cfaef58e5fa71ce9910ed5b88fb7e9fcf71e4a8654cc2c4666f1ae",
            "d2b5e9c4047f4c431937b24cd46c8b504e055372b0ded1df77f0ffa1",
        ]
    );
}

#[test]
fn dat_matches_faery_and_evt3() {
    let Some((ev, g, f)) = decode("gen4.dat") else {
        return;
    };
    assert_eq!((g, f), (Geometry::IMX636, Format::Dat));
    assert_eq!(
        digests(&ev)[0],
        "78517458e03478cbd6830659dcb09393ba8e013793f2177f18840fc6"
    );
    let Some((ev3, _, _)) = decode("evt3.raw") else {
        return;
    };
    assert_eq!(ev.len(), ev3.len());
    for (a, b) in ev.iter().zip(&ev3) {
        assert_eq!(
            *a,
            Event {
                t: b.t - 11_194_368,
                ..*b
            }
        );
    }
}

/// ROS `event_camera_msgs/EventPacket` payloads are the body of the stream cut anywhere
/// (the driver cuts on word boundaries every few ms; cutting mid-word is harder still).
#[test]
fn evt3_as_packets_and_reencoded() {
    let Some(p) = data("evt3.raw") else { return };
    let bytes = std::fs::read(&p).unwrap();
    let (ev, _, _) = decode("evt3.raw").unwrap();
    let body = &bytes[subtrack_perception::events::header::header_len(&bytes).unwrap()..];
    let mut d = AnyDecoder::for_ros_packets("evt3", 1280, 720).unwrap();
    let mut out = Vec::with_capacity(ev.len());
    let mut at = 0;
    let mut k = 0usize;
    while at < body.len() {
        let n = (4093 + k * 7919 % 3001).min(body.len() - at);
        d.decode(&body[at..at + n], &mut out).unwrap();
        at += n;
        k += 1;
    }
    d.finish().unwrap();
    assert_eq!(out, ev);
    let s = d.stats();
    assert!(
        s.others > 0 && s.continued > 0 && s.time_wraps == 1,
        "{s:?}"
    );
    // The encoder's output decodes back to the same events.
    let re = evt3::encode(&ev).unwrap();
    let mut d = evt3::Decoder::new(Geometry::IMX636);
    let mut back = Vec::new();
    d.decode(&re, &mut back).unwrap();
    assert_eq!(back, ev);
}
