//! The stalled-stage watchdog of `subtrack run`: each stage (an input's reading thread,
//! the pipeline loop that runs the fusion node and the solver) beats at every turn of
//! its loop, also when it has nothing to do; a stage that has not beaten for longer than
//! its limit is stalled. Silence of a sensor is another matter (the input watchdog in
//! `run`): a stalled stage is a thread that stopped turning.
//!
//! Time is passed in ([`Watchdog::check`] takes the instant to judge at), so the rules
//! are tested without waiting.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A stage's heartbeat: when it last turned, µs since the watchdog's epoch.
#[derive(Debug, Clone)]
pub struct Beat {
    epoch: Instant,
    last_us: Arc<AtomicU64>,
}

impl Beat {
    /// Marks the stage alive now.
    pub fn beat(&self) {
        self.beat_at(Instant::now());
    }

    /// Marks the stage alive at `at`.
    pub fn beat_at(&self, at: Instant) {
        let us =
            u64::try_from(at.saturating_duration_since(self.epoch).as_micros()).unwrap_or(u64::MAX);
        self.last_us.fetch_max(us, Ordering::Relaxed);
    }
}

/// A change of a stage's state.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Transition {
    /// The stage has not turned for `silent` (more than its limit).
    Stalled {
        /// The stage.
        stage: String,
        /// How long it has been silent.
        silent: Duration,
    },
    /// The stage turned again after a stall of `stalled` (from its last beat before
    /// the stall to its first after).
    Recovered {
        /// The stage.
        stage: String,
        /// How long it did not turn.
        stalled: Duration,
    },
}

impl std::fmt::Display for Transition {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Stalled { stage, silent } => write!(
                f,
                "watchdog: stage {stage} stalled ({} ms without a turn): robot stopped",
                silent.as_millis()
            ),
            Self::Recovered { stage, stalled } => write!(
                f,
                "watchdog: stage {stage} turns again after {} ms",
                stalled.as_millis()
            ),
        }
    }
}

#[derive(Debug)]
struct Stage {
    name: String,
    beat: Beat,
    limit: Duration,
    /// The last beat seen when the stall was declared.
    stalled_at_us: Option<u64>,
}

/// The stages watched, each with its limit.
#[derive(Debug)]
pub struct Watchdog {
    epoch: Instant,
    stages: Vec<Stage>,
}

impl Watchdog {
    /// A watchdog whose clock starts at `epoch`.
    pub fn new(epoch: Instant) -> Self {
        Self {
            epoch,
            stages: Vec::new(),
        }
    }

    /// Watches stage `name`, stalled after `limit` without a beat; the stage counts as
    /// having beaten at the epoch. Returns the beat to hand to the stage.
    pub fn stage(&mut self, name: &str, limit: Duration) -> Beat {
        let beat = Beat {
            epoch: self.epoch,
            last_us: Arc::new(AtomicU64::new(0)),
        };
        self.stages.push(Stage {
            name: name.to_owned(),
            beat: beat.clone(),
            limit,
            stalled_at_us: None,
        });
        beat
    }

    /// The transitions since the last check, judged at `now`.
    pub fn check(&mut self, now: Instant) -> Vec<Transition> {
        let now_us = u64::try_from(now.saturating_duration_since(self.epoch).as_micros())
            .unwrap_or(u64::MAX);
        let mut out = Vec::new();
        for s in &mut self.stages {
            let last = s.beat.last_us.load(Ordering::Relaxed);
            match s.stalled_at_us {
                None => {
                    let silent = Duration::from_micros(now_us.saturating_sub(last));
                    if silent > s.limit {
                        s.stalled_at_us = Some(last);
                        out.push(Transition::Stalled {
                            stage: s.name.clone(),
                            silent,
                        });
                    }
                }
                Some(at) if last > at => {
                    s.stalled_at_us = None;
                    out.push(Transition::Recovered {
                        stage: s.name.clone(),
                        stalled: Duration::from_micros(last - at),
                    });
                }
                Some(_) => {}
            }
        }
        out
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn a_stage_that_stops_turning_is_stalled_once_then_recovers() {
        let t0 = Instant::now();
        let mut w = Watchdog::new(t0);
        let a = w.stage("pipeline", 300 * MS);
        let b = w.stage("input lidar", 1000 * MS);
        // Both turn every 100 ms up to 1 s; then `pipeline` stops until 2.5 s.
        for i in 1..=10 {
            a.beat_at(t0 + i * 100 * MS);
            b.beat_at(t0 + i * 100 * MS);
            assert!(w.check(t0 + i * 100 * MS).is_empty());
        }
        for i in 11..=25 {
            b.beat_at(t0 + i * 100 * MS);
            let got = w.check(t0 + i * 100 * MS);
            if i == 14 {
                assert_eq!(
                    got,
                    [Transition::Stalled {
                        stage: "pipeline".into(),
                        silent: 400 * MS
                    }],
                    "stalled at the first check past its 300 ms limit"
                );
            } else {
                assert!(got.is_empty(), "at {i}: {got:?}");
            }
        }
        a.beat_at(t0 + 2600 * MS);
        assert_eq!(
            w.check(t0 + 2600 * MS),
            [Transition::Recovered {
                stage: "pipeline".into(),
                stalled: 1600 * MS
            }]
        );
        assert!(w.check(t0 + 2700 * MS).is_empty());
        assert!(
            w.check(t0 + 2900 * MS).is_empty(),
            "300 ms is not more than the limit"
        );
        assert_eq!(w.check(t0 + 2901 * MS).len(), 1, "and stalls again after");
    }

    #[test]
    fn a_stage_that_never_beat_stalls_from_the_epoch() {
        let t0 = Instant::now();
        let mut w = Watchdog::new(t0);
        let _never = w.stage("input events", 1000 * MS);
        assert!(w.check(t0 + 1000 * MS).is_empty());
        assert!(matches!(
            w.check(t0 + 1001 * MS)[..],
            [Transition::Stalled { .. }]
        ));
    }
}
