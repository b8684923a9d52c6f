//! CSV output of events: `t_us,x,y,polarity`, one line per event in stream order.

use super::{Event, EventSink};

/// The header line.
pub const HEADER: &str = "t_us,x,y,polarity\n";

/// Appends `n` in decimal.
#[inline(always)]
fn put_u64(out: &mut Vec<u8>, mut n: u64) {
    let mut b = [0u8; 20];
    let mut i = b.len();
    loop {
        i -= 1;
        b[i] = b'0' + (n % 10) as u8;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    out.extend_from_slice(&b[i..]);
}

/// Appends one event's line.
#[inline]
pub fn push_line(out: &mut Vec<u8>, e: &Event) {
    put_u64(out, e.t);
    out.push(b',');
    put_u64(out, u64::from(e.x));
    out.push(b',');
    put_u64(out, u64::from(e.y));
    out.push(b',');
    out.push(b'0' + (e.p & 1));
    out.push(b'\n');
}

/// A sink that formats events as CSV lines into a buffer (drain it between chunks).
#[derive(Debug, Default)]
pub struct CsvSink {
    /// Formatted lines not yet written out.
    pub buf: Vec<u8>,
}

impl EventSink for CsvSink {
    #[inline]
    fn event(&mut self, e: Event) {
        push_line(&mut self.buf, &e);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines() {
        let mut s = CsvSink::default();
        s.event(Event {
            t: 0,
            x: 1279,
            y: 0,
            p: 1,
        });
        s.event(Event {
            t: 18_446_744_073_709_551_615,
            x: 5,
            y: 719,
            p: 0,
        });
        assert_eq!(
            String::from_utf8(s.buf).unwrap_or_default(),
            "0,1279,0,1\n18446744073709551615,5,719,0\n"
        );
    }
}
