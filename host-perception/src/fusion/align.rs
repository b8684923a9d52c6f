//! Time alignment: event windows matched to LiDAR scans by timestamp, and the robot
//! pose looked up in the odometry history.

use std::collections::VecDeque;
use subtrack_core::{ImageCentroid, Pose2, TimeUs, wrap_angle};

/// The event detector's output for one window of time.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EventWindow {
    /// Start of the window, µs.
    pub t_start_us: TimeUs,
    /// End of the window, µs.
    pub t_end_us: TimeUs,
    /// The blinking clusters found in the window.
    pub centroids: Vec<ImageCentroid>,
}

impl EventWindow {
    /// The middle of the window, µs.
    pub fn mid_us(&self) -> TimeUs {
        self.t_start_us + (self.t_end_us.saturating_sub(self.t_start_us)) / 2
    }
}

/// Recent event windows, searched for the one nearest a scan.
#[derive(Debug, Clone, Default)]
pub struct WindowQueue {
    windows: VecDeque<(EventWindow, bool)>,
    capacity: usize,
}

impl WindowQueue {
    /// A queue that remembers the last `capacity` windows.
    pub fn new(capacity: usize) -> Self {
        Self {
            windows: VecDeque::with_capacity(capacity),
            capacity: capacity.max(1),
        }
    }

    /// Adds a window, forgetting the oldest when full.
    pub fn push(&mut self, w: EventWindow) {
        if self.windows.len() == self.capacity {
            self.windows.pop_front();
        }
        self.windows.push_back((w, false));
    }

    /// The latest end time of any window seen, µs.
    pub fn horizon_us(&self) -> Option<TimeUs> {
        self.windows.iter().map(|(w, _)| w.t_end_us).max()
    }

    /// The unused window whose middle is nearest `mid_us` within `tolerance_us`,
    /// marked used so it pairs with one scan only (ties go to the earlier window).
    pub fn take_nearest(&mut self, mid_us: TimeUs, tolerance_us: TimeUs) -> Option<EventWindow> {
        let mut best: Option<(usize, TimeUs)> = None;
        for (i, (w, used)) in self.windows.iter().enumerate() {
            let d = w.mid_us().abs_diff(mid_us);
            if !used && d <= tolerance_us && best.is_none_or(|(_, b)| d < b) {
                best = Some((i, d));
            }
        }
        let (i, _) = best?;
        let slot = self.windows.get_mut(i)?;
        slot.1 = true;
        Some(slot.0.clone())
    }

    /// Removes and returns the unused windows that end before `before_us` (camera-only
    /// cycles when the LiDAR is silent).
    pub fn take_unused_before(&mut self, before_us: TimeUs) -> Vec<EventWindow> {
        let mut out = Vec::new();
        for (w, used) in self.windows.iter_mut() {
            if !*used && w.t_end_us < before_us {
                *used = true;
                out.push(w.clone());
            }
        }
        out
    }
}

/// Recent odometry poses; the pose at a time is interpolated between the samples
/// around it (held at the ends).
#[derive(Debug, Clone, Default)]
pub struct PoseHistory {
    samples: VecDeque<(TimeUs, Pose2)>,
    capacity: usize,
}

impl PoseHistory {
    /// A history of the last `capacity` poses.
    pub fn new(capacity: usize) -> Self {
        Self {
            samples: VecDeque::with_capacity(capacity),
            capacity: capacity.max(2),
        }
    }

    /// Adds a pose; one older than the newest is ignored (returns false).
    pub fn push(&mut self, t_us: TimeUs, pose: Pose2) -> bool {
        if self.samples.back().is_some_and(|(t, _)| *t > t_us) {
            return false;
        }
        if self.samples.len() == self.capacity {
            self.samples.pop_front();
        }
        self.samples.push_back((t_us, pose));
        true
    }

    /// How far the pose at `t_us` is from a measured one: the time since the latest
    /// sample at or before `t_us` (or, before the first sample, the time to it).
    /// Samples after `t_us` do not shorten it: a pose interpolated across a gap in the
    /// odometry is a guess.
    pub fn age_us(&self, t_us: TimeUs) -> Option<TimeUs> {
        let first = self.samples.front()?.0;
        let i = self.samples.partition_point(|(t, _)| *t <= t_us);
        Some(match i {
            0 => first - t_us,
            _ => t_us - self.samples[i - 1].0,
        })
    }

    /// Whether any pose has been received.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The pose at `t_us`.
    pub fn at(&self, t_us: TimeUs) -> Option<Pose2> {
        let first = *self.samples.front()?;
        if t_us <= first.0 {
            return Some(first.1);
        }
        let i = self.samples.partition_point(|(t, _)| *t <= t_us);
        let (t0, p0) = self.samples[i - 1];
        let Some(&(t1, p1)) = self.samples.get(i) else {
            return Some(p0);
        };
        let a = (t_us - t0) as f32 / (t1 - t0).max(1) as f32;
        Some(Pose2::new(
            p0.x + a * (p1.x - p0.x),
            p0.y + a * (p1.y - p0.y),
            wrap_angle(p0.yaw + a * wrap_angle(p1.yaw - p0.yaw)),
        ))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn w(a: u64, b: u64) -> EventWindow {
        EventWindow {
            t_start_us: a,
            t_end_us: b,
            centroids: vec![],
        }
    }

    #[test]
    fn nearest_window_within_tolerance_once() {
        let mut q = WindowQueue::new(8);
        q.push(w(0, 100));
        q.push(w(100, 200));
        q.push(w(200, 300));
        assert_eq!(q.take_nearest(160, 100).unwrap().t_start_us, 100);
        // Used once: the next nearest is taken.
        assert_eq!(q.take_nearest(160, 100).unwrap().t_start_us, 200);
        assert!(q.take_nearest(1000, 100).is_none());
        assert_eq!(q.take_unused_before(150).len(), 1);
        assert!(q.take_unused_before(1000).is_empty());
    }

    #[test]
    fn poses_interpolate_and_hold() {
        let mut h = PoseHistory::new(4);
        assert!(h.at(5).is_none());
        h.push(100, Pose2::new(0.0, 0.0, 3.0));
        h.push(200, Pose2::new(1.0, 2.0, -3.0));
        let p = h.at(150).unwrap();
        assert!((p.x - 0.5).abs() < 1e-6 && (p.y - 1.0).abs() < 1e-6);
        // Yaw interpolates across ±π the short way.
        assert!(p.yaw.abs() > 3.0, "{}", p.yaw);
        assert_eq!(h.at(50).unwrap().x, 0.0);
        assert_eq!(h.at(500).unwrap().x, 1.0);
        assert!(!h.push(150, Pose2::default()));
    }

    #[test]
    fn pose_age_counts_from_the_sample_before() {
        let mut h = PoseHistory::new(8);
        assert_eq!(h.age_us(10), None);
        h.push(100, Pose2::default());
        h.push(1_000, Pose2::default());
        assert_eq!(h.age_us(40), Some(60));
        assert_eq!(h.age_us(100), Some(0));
        // Inside the gap the age grows even though a later sample exists.
        assert_eq!(h.age_us(900), Some(800));
        assert_eq!(h.age_us(1_300), Some(300));
    }
}
