//! The person's track: a constant-velocity Kalman filter in the world plane with a
//! Mahalanobis gate, so a person lost for a few frames is predicted rather than
//! dropped, and a sign or a second person far from the prediction is not taken for them.
//!
//! State `[x, y, vx, vy]` (world frame), white-acceleration process noise of spectral
//! density `accel_noise²`, position measurements with standard deviation `meas_sigma`.
//! A detection is accepted when its squared Mahalanobis distance to the prediction is
//! below `gate_chi2` (9.21 is the 99 % point of χ² with 2 degrees of freedom).

use crate::error::{CoreError, finite};
use crate::reference::PersonEstimate;
use crate::types::{Point2, Point3, TimeUs};
use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

/// Parameters of the track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackParams {
    /// Standard deviation of the person's acceleration, m/s² (process noise).
    pub accel_noise: f32,
    /// Standard deviation of a position measurement, metres.
    pub meas_sigma: f32,
    /// Gate on the squared Mahalanobis distance of a detection to the prediction.
    pub gate_chi2: f32,
    /// Accepted detections needed before the track is confirmed.
    pub confirm_hits: u8,
    /// How long the track coasts on its prediction without a detection, µs.
    pub coast_timeout_us: TimeUs,
    /// Initial velocity standard deviation for a new track, m/s.
    pub init_speed_sigma: f32,
    /// The fastest a person is believed to move, m/s; faster estimates are clipped.
    pub max_speed: f32,
    /// Standard deviation of a camera bearing measurement, radians.
    pub bearing_sigma: f32,
}

impl Default for TrackParams {
    fn default() -> Self {
        Self {
            accel_noise: 1.5,
            meas_sigma: 0.10,
            gate_chi2: 9.21,
            confirm_hits: 3,
            coast_timeout_us: 1_500_000,
            init_speed_sigma: 1.0,
            max_speed: 3.0,
            bearing_sigma: 0.01,
        }
    }
}

impl TrackParams {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), CoreError> {
        let positive = [
            (self.accel_noise, "track accel_noise"),
            (self.meas_sigma, "track meas_sigma"),
            (self.gate_chi2, "track gate_chi2"),
            (self.init_speed_sigma, "track init_speed_sigma"),
            (self.max_speed, "track max_speed"),
            (self.bearing_sigma, "track bearing_sigma"),
        ];
        for (v, what) in positive {
            if finite(v, what)? <= 0.0 {
                return Err(CoreError::InvalidParameter(what));
            }
        }
        if self.confirm_hits == 0 {
            return Err(CoreError::InvalidParameter("track confirm_hits"));
        }
        if self.coast_timeout_us == 0 {
            return Err(CoreError::InvalidParameter("track coast_timeout_us"));
        }
        Ok(())
    }
}

/// The track's life cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackStatus {
    /// No person is tracked.
    Empty,
    /// Started, awaiting `confirm_hits` detections.
    Tentative,
    /// Confirmed and recently updated.
    Confirmed,
    /// Confirmed, but predicting without a detection (within the coast timeout).
    Coasting,
}

/// What an update did with a detection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UpdateOutcome {
    /// The detection started a new track.
    Started,
    /// The detection passed the gate and corrected the track.
    Accepted {
        /// Squared Mahalanobis distance of the detection.
        distance2: f32,
    },
    /// The detection failed the gate and was ignored.
    Rejected {
        /// Squared Mahalanobis distance of the detection.
        distance2: f32,
    },
}

/// A constant-velocity track of one person.
#[derive(Debug, Clone)]
pub struct Track {
    params: TrackParams,
    x: Vector4<f32>,
    p: Matrix4<f32>,
    z: f32,
    t_us: TimeUs,
    last_hit_us: TimeUs,
    /// Time and filtered position of the last position (ranged) update; bearing
    /// updates do not observe the range.
    last_ranged: (TimeUs, Point2),
    hits: u8,
    active: bool,
    /// Tracks started so far; the current one's id.
    started: u32,
}

const H: Matrix2x4<f32> = Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);

impl Track {
    /// An empty track with validated parameters.
    pub fn new(params: TrackParams) -> Result<Self, CoreError> {
        params.validate()?;
        Ok(Self {
            params,
            x: Vector4::zeros(),
            p: Matrix4::identity(),
            z: 0.0,
            t_us: 0,
            last_hit_us: 0,
            last_ranged: (0, Point2::default()),
            hits: 0,
            active: false,
            started: 0,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &TrackParams {
        &self.params
    }

    /// The status at time `t_us` (a track coasting past its timeout reads as empty).
    pub fn status(&self, t_us: TimeUs) -> TrackStatus {
        if !self.active || t_us.saturating_sub(self.last_hit_us) > self.params.coast_timeout_us {
            TrackStatus::Empty
        } else if self.hits < self.params.confirm_hits {
            TrackStatus::Tentative
        } else if t_us > self.last_hit_us {
            TrackStatus::Coasting
        } else {
            TrackStatus::Confirmed
        }
    }

    /// Time since the last accepted detection, µs (`None` when empty).
    pub fn since_last_hit_us(&self) -> Option<TimeUs> {
        self.active
            .then(|| self.t_us.saturating_sub(self.last_hit_us))
    }

    /// Drops the track (e.g. after an odometry jump invalidated the world frame).
    pub fn clear(&mut self) {
        self.active = false;
        self.hits = 0;
    }

    /// Advances the prediction to `t_us`; drops the track past the coast timeout.
    pub fn predict(&mut self, t_us: TimeUs) -> Result<(), CoreError> {
        if !self.active {
            self.t_us = t_us;
            return Ok(());
        }
        if t_us < self.t_us {
            return Err(CoreError::TimeWentBackwards("track predict"));
        }
        if t_us.saturating_sub(self.last_hit_us) > self.params.coast_timeout_us {
            self.clear();
            self.t_us = t_us;
            return Ok(());
        }
        let dt = (t_us - self.t_us) as f32 * 1e-6;
        if dt > 0.0 {
            let f = Matrix4::new(
                1.0, 0.0, dt, 0.0, //
                0.0, 1.0, 0.0, dt, //
                0.0, 0.0, 1.0, 0.0, //
                0.0, 0.0, 0.0, 1.0,
            );
            let q = self.params.accel_noise * self.params.accel_noise;
            let (dt2, dt3) = (dt * dt, dt * dt * dt);
            let qm = Matrix4::new(
                dt3 / 3.0,
                0.0,
                dt2 / 2.0,
                0.0, //
                0.0,
                dt3 / 3.0,
                0.0,
                dt2 / 2.0, //
                dt2 / 2.0,
                0.0,
                dt,
                0.0, //
                0.0,
                dt2 / 2.0,
                0.0,
                dt,
            ) * q;
            self.x = f * self.x;
            self.p = f * self.p * f.transpose() + qm;
            self.clip_speed();
        }
        self.t_us = t_us;
        Ok(())
    }

    fn innovation(&self, z: Point2) -> Option<(Vector2<f32>, Matrix2<f32>)> {
        let r = self.params.meas_sigma * self.params.meas_sigma;
        let s = H * self.p * H.transpose() + Matrix2::identity() * r;
        let s_inv = s.try_inverse()?;
        Some((Vector2::new(z.x - self.x[0], z.y - self.x[1]), s_inv))
    }

    /// Squared Mahalanobis distance of a detection to the current prediction, or
    /// `None` when the track is empty.
    pub fn distance2(&self, z: Point2) -> Option<f32> {
        if !self.active {
            return None;
        }
        let (y, s_inv) = self.innovation(z)?;
        Some((y.transpose() * s_inv * y)[0])
    }

    /// The index of the detection closest to the prediction within the gate.
    pub fn select(&self, candidates: &[Point3]) -> Option<usize> {
        let mut best: Option<(usize, f32)> = None;
        for (i, c) in candidates.iter().enumerate() {
            if let Some(d2) = self.distance2(c.xy())
                && d2 <= self.params.gate_chi2
                && best.is_none_or(|(_, b)| d2 < b)
            {
                best = Some((i, d2));
            }
        }
        best.map(|(i, _)| i)
    }

    /// Predicts to `t_us`, then starts the track from `z` if empty, or corrects it with
    /// `z` if it passes the gate.
    pub fn update(&mut self, t_us: TimeUs, z: Point3) -> Result<UpdateOutcome, CoreError> {
        finite(z.x, "track detection x")?;
        finite(z.y, "track detection y")?;
        finite(z.z, "track detection z")?;
        self.predict(t_us)?;
        if !self.active {
            let s2 = self.params.meas_sigma * self.params.meas_sigma;
            let v2 = self.params.init_speed_sigma * self.params.init_speed_sigma;
            self.x = Vector4::new(z.x, z.y, 0.0, 0.0);
            self.p = Matrix4::from_diagonal(&Vector4::new(s2, s2, v2, v2));
            self.z = z.z;
            self.t_us = t_us;
            self.last_hit_us = t_us;
            self.last_ranged = (t_us, z.xy());
            self.hits = 1;
            self.active = true;
            self.started = self.started.wrapping_add(1);
            return Ok(UpdateOutcome::Started);
        }
        let Some((y, s_inv)) = self.innovation(z.xy()) else {
            self.clear();
            return Err(CoreError::NonFinite("track covariance"));
        };
        let distance2 = (y.transpose() * s_inv * y)[0];
        if distance2.is_nan() || distance2 > self.params.gate_chi2 {
            return Ok(UpdateOutcome::Rejected { distance2 });
        }
        let k = self.p * H.transpose() * s_inv;
        self.x += k * y;
        // Joseph form keeps the covariance symmetric and positive in f32.
        let i_kh = Matrix4::identity() - k * H;
        let r = self.params.meas_sigma * self.params.meas_sigma;
        self.p = i_kh * self.p * i_kh.transpose() + k * k.transpose() * r;
        self.clip_speed();
        self.z += 0.3 * (z.z - self.z);
        self.last_hit_us = t_us;
        self.last_ranged = (t_us, Point2::new(self.x[0], self.x[1]));
        self.hits = self.hits.saturating_add(1);
        Ok(UpdateOutcome::Accepted { distance2 })
    }

    /// Predicts to `t_us`, then corrects the track with a bearing seen from `origin`
    /// (world frame, radians), as the camera gives when the LiDAR does not see the
    /// person: an extended Kalman update that keeps the track alive and on the ray,
    /// while the range is left to the prediction. A track cannot start from a bearing.
    pub fn update_bearing(
        &mut self,
        t_us: TimeUs,
        origin: Point2,
        bearing: f32,
    ) -> Result<UpdateOutcome, CoreError> {
        finite(bearing, "track bearing")?;
        if !origin.is_finite() {
            return Err(CoreError::NonFinite("track bearing origin"));
        }
        self.predict(t_us)?;
        let (dx, dy) = (self.x[0] - origin.x, self.x[1] - origin.y);
        let r2 = dx * dx + dy * dy;
        if !self.active || r2 < 1e-4 {
            return Ok(UpdateOutcome::Rejected {
                distance2: f32::INFINITY,
            });
        }
        let h = nalgebra::Matrix1x4::new(-dy / r2, dx / r2, 0.0, 0.0);
        let r = self.params.bearing_sigma * self.params.bearing_sigma;
        let s = (h * self.p * h.transpose())[0] + r;
        let y = crate::types::wrap_angle(bearing - libm::atan2f(dy, dx));
        let distance2 = y * y / s;
        if distance2.is_nan() || distance2 > self.params.gate_chi2 {
            return Ok(UpdateOutcome::Rejected { distance2 });
        }
        let k = self.p * h.transpose() / s;
        self.x += k * y;
        let i_kh = Matrix4::identity() - k * h;
        self.p = i_kh * self.p * i_kh.transpose() + k * k.transpose() * r;
        self.clip_speed();
        self.last_hit_us = t_us;
        Ok(UpdateOutcome::Accepted { distance2 })
    }

    fn clip_speed(&mut self) {
        let speed = libm::hypotf(self.x[2], self.x[3]);
        if speed > self.params.max_speed {
            let k = self.params.max_speed / speed;
            self.x[2] *= k;
            self.x[3] *= k;
        }
    }

    /// The person estimate at the track's current time, for the reference logic;
    /// `None` unless the track is confirmed (or coasting).
    pub fn estimate(&self) -> Option<PersonEstimate> {
        match self.status(self.t_us) {
            TrackStatus::Confirmed | TrackStatus::Coasting => Some(PersonEstimate {
                position: Point2::new(self.x[0], self.x[1]),
                velocity: Point2::new(self.x[2], self.x[3]),
                coasting: self.t_us > self.last_hit_us,
                unranged_s: self.t_us.saturating_sub(self.last_ranged.0) as f32 * 1e-6,
                last_ranged: self.last_ranged.1,
            }),
            TrackStatus::Empty | TrackStatus::Tentative => None,
        }
    }

    /// The tracked position in space (z smoothed), whatever the status.
    pub fn position(&self) -> Option<Point3> {
        self.active
            .then(|| Point3::new(self.x[0], self.x[1], self.z))
    }

    /// The current track's id: 1 for the first track started, one more for each new
    /// one (0 before any), so a log shows when the person was lost and started afresh.
    pub fn id(&self) -> u32 {
        self.started
    }

    /// The state covariance over (x, y, vx, vy), row by row, m² and (m/s)².
    pub fn covariance(&self) -> [[f32; 4]; 4] {
        let mut c = [[0.0; 4]; 4];
        for (i, row) in c.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = self.p[(i, j)];
            }
        }
        c
    }

    /// One-sigma position uncertainty (square root of the larger position variance).
    pub fn position_sigma(&self) -> f32 {
        libm::sqrtf(self.p[(0, 0)].max(self.p[(1, 1)]))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const STEP: TimeUs = 100_000;

    fn walk(track: &mut Track, from: u64, to: u64, v: f32) {
        for k in from..to {
            let t = k * STEP;
            let x = v * (t as f32 * 1e-6);
            track.update(t, Point3::new(x, 2.0, 1.2)).unwrap();
        }
    }

    #[test]
    fn confirms_after_hits_and_learns_velocity() {
        let mut t = Track::new(TrackParams::default()).unwrap();
        assert_eq!(t.status(0), TrackStatus::Empty);
        assert_eq!(
            t.update(0, Point3::new(0.0, 2.0, 1.2)).unwrap(),
            UpdateOutcome::Started
        );
        assert_eq!(t.status(0), TrackStatus::Tentative);
        walk(&mut t, 1, 30, 0.75);
        assert_eq!(t.status(29 * STEP), TrackStatus::Confirmed);
        let e = t.estimate().unwrap();
        assert!((e.velocity.x - 0.75).abs() < 0.05, "{e:?}");
        assert!(e.velocity.y.abs() < 0.05);
    }

    #[test]
    fn coasts_on_prediction_then_drops() {
        let mut t = Track::new(TrackParams::default()).unwrap();
        walk(&mut t, 0, 30, 0.75);
        let t_lost = 29 * STEP;
        t.predict(t_lost + 1_000_000).unwrap();
        let e = t.estimate().unwrap();
        assert!(e.coasting);
        let expected = 0.75 * (t_lost as f32 * 1e-6 + 1.0);
        assert!(
            (e.position.x - expected).abs() < 0.1,
            "{} vs {expected}",
            e.position.x
        );
        assert_eq!(t.status(t_lost + 1_000_000), TrackStatus::Coasting);
        t.predict(t_lost + 1_600_000).unwrap();
        assert_eq!(t.status(t_lost + 1_600_000), TrackStatus::Empty);
        assert!(t.estimate().is_none());
    }

    #[test]
    fn a_sign_far_from_the_person_is_rejected() {
        let mut t = Track::new(TrackParams::default()).unwrap();
        walk(&mut t, 0, 30, 0.75);
        let now = 30 * STEP;
        let person = Point3::new(0.75 * 3.0, 2.0, 1.2);
        let sign = Point3::new(0.75 * 3.0 + 2.0, 3.0, 1.8);
        assert_eq!(t.select(&[sign, person]), Some(1));
        assert_eq!(t.select(&[sign]), None);
        assert!(matches!(
            t.update(now, sign).unwrap(),
            UpdateOutcome::Rejected { .. }
        ));
        assert!(matches!(
            t.update(now, person).unwrap(),
            UpdateOutcome::Accepted { .. }
        ));
    }

    #[test]
    fn bearings_keep_a_track_alive_on_its_ray() {
        let mut t = Track::new(TrackParams::default()).unwrap();
        walk(&mut t, 0, 30, 0.75);
        // The LiDAR loses the person; the camera sees them straight along +x from the
        // origin (y = 2 m line), for 3 s: longer than the coast timeout.
        let origin = Point2::new(0.0, 2.0);
        for k in 30..60u64 {
            let out = t.update_bearing(k * STEP, origin, 0.0).unwrap();
            assert!(
                matches!(out, UpdateOutcome::Accepted { .. }),
                "{k}: {out:?}"
            );
        }
        assert_eq!(
            t.status(59 * STEP),
            TrackStatus::Confirmed,
            "bearings count as detections"
        );
        let e = t.estimate().unwrap();
        assert!((e.position.y - 2.0).abs() < 0.05, "stays on the ray: {e:?}");
        // Bearings do not observe the range: it has been a prediction for the 3 s since
        // the LiDAR last saw the person, and the last ranged position is from then.
        assert!((e.unranged_s - 3.0).abs() < 1e-3, "{e:?}");
        assert!(e.last_ranged.x < e.position.x - 1.5, "{e:?}");
        // A bearing far off the track's is refused, and cannot start a track.
        assert!(matches!(
            t.update_bearing(60 * STEP, origin, 1.0).unwrap(),
            UpdateOutcome::Rejected { .. }
        ));
        let mut empty = Track::new(TrackParams::default()).unwrap();
        assert!(matches!(
            empty.update_bearing(0, origin, 0.0).unwrap(),
            UpdateOutcome::Rejected { .. }
        ));
    }

    #[test]
    fn bad_input_is_an_error() {
        let mut t = Track::new(TrackParams::default()).unwrap();
        assert_eq!(
            t.update(0, Point3::new(f32::NAN, 0.0, 0.0)),
            Err(CoreError::NonFinite("track detection x"))
        );
        t.update(1_000, Point3::new(0.0, 0.0, 0.0)).unwrap();
        assert_eq!(
            t.predict(500),
            Err(CoreError::TimeWentBackwards("track predict"))
        );
        let bad = TrackParams {
            meas_sigma: 0.0,
            ..Default::default()
        };
        assert_eq!(
            Track::new(bad).err(),
            Some(CoreError::InvalidParameter("track meas_sigma"))
        );
    }
}
