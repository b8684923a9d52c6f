//! What the status line shows per input: rate, losses, latency, silence.

use crate::Sample;
use std::time::{Duration, Instant};

/// Running figures of one input.
#[derive(Debug, Clone)]
pub struct InputStats {
    /// Messages received.
    pub messages: u64,
    /// Bytes received (CDR, header included).
    pub bytes: u64,
    /// Messages lost, as the input counts them (sequence gaps, partial scans).
    pub lost: u64,
    /// Messages whose sensor time read 0 or could not be decoded.
    pub unstamped: u64,
    /// Receive time minus sensor time of the last message, ms (meaningful when the
    /// sensor's clock is synchronised to the host's, see docs/architecture.md).
    pub latency_ms: Option<f64>,
    /// Rate over the last status period, Hz.
    pub rate_hz: f64,
    /// When the last message came.
    pub last_at: Option<Instant>,
    window_start: Instant,
    window_messages: u64,
    /// Silence already reported (reset by the next message).
    pub warned: bool,
}

impl InputStats {
    /// Empty figures, the silence clock starting at `now`.
    pub fn new(now: Instant) -> Self {
        Self {
            messages: 0,
            bytes: 0,
            lost: 0,
            unstamped: 0,
            latency_ms: None,
            rate_hz: 0.0,
            last_at: None,
            window_start: now,
            window_messages: 0,
            warned: false,
        }
    }

    /// Counts one message that arrived at `now`.
    pub fn on_sample(&mut self, s: &Sample, now: Instant) {
        self.messages += 1;
        self.window_messages += 1;
        self.bytes += s.cdr.len() as u64;
        self.lost = s.lost;
        match s.sensor_time_ns {
            Some(t) => {
                let d = s.receive_time_ns as i128 - t as i128;
                self.latency_ms = Some(d as f64 * 1e-6);
            }
            None => self.unstamped += 1,
        }
        self.last_at = Some(now);
        self.warned = false;
    }

    /// Closes the rate window at `now`.
    pub fn tick(&mut self, now: Instant) {
        let dt = now.duration_since(self.window_start).as_secs_f64();
        if dt > 0.0 {
            self.rate_hz = self.window_messages as f64 / dt;
        }
        self.window_start = now;
        self.window_messages = 0;
    }

    /// How long the input has been silent at `now` (since `start` if it never spoke).
    pub fn silent_for(&self, start: Instant, now: Instant) -> Duration {
        now.duration_since(self.last_at.unwrap_or(start))
    }

    /// The input's part of the status line.
    pub fn render(&self, name: &str, start: Instant, now: Instant) -> String {
        if self.messages == 0 || self.silent_for(start, now) > Duration::from_secs(1) {
            let s = self.silent_for(start, now).as_secs_f64();
            return format!("{name} silent {s:.1} s");
        }
        let lat = self
            .latency_ms
            .map_or_else(|| "-".to_owned(), |l| format!("{l:.1} ms"));
        format!("{name} {:.1} Hz lost {} lat {lat}", self.rate_hz, self.lost)
    }
}
