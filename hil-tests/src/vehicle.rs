//! The ground vehicle: a skid-steer base driven as a differential drive, with
//! actuator lag, acceleration and speed limits, wheel slip in turns, and the
//! wheel odometry (with noise and drift) its autopilot reports.

use crate::geom::{V2, wrap};
use crate::rng::Rng;

/// Limits and dynamics of the base.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    /// Slowest (most negative) forward speed, m/s.
    pub v_min: f64,
    /// Fastest forward speed, m/s.
    pub v_max: f64,
    /// Fastest turn rate, rad/s.
    pub omega_max: f64,
    /// Linear acceleration limit, m/s².
    pub accel_max: f64,
    /// Angular acceleration limit, rad/s².
    pub alpha_max: f64,
    /// First-order lag of the wheel controllers, seconds.
    pub lag_s: f64,
    /// Fraction of the commanded turn rate lost to skid (0: none).
    pub skid: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        // A Pioneer 3AT-class skid-steer base.
        Self {
            v_min: -0.7,
            v_max: 1.2,
            omega_max: 1.6,
            accel_max: 1.2,
            alpha_max: 3.0,
            lag_s: 0.12,
            skid: 0.05,
        }
    }
}

/// The vehicle's true state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    /// Position, metres.
    pub position: V2,
    /// Heading, radians.
    pub yaw: f64,
    /// Forward speed, m/s.
    pub v: f64,
    /// Turn rate, rad/s.
    pub omega: f64,
    /// Its dynamics.
    pub params: VehicleParams,
}

impl Vehicle {
    /// A vehicle at rest.
    pub fn new(position: V2, yaw: f64, params: VehicleParams) -> Self {
        Self {
            position,
            yaw,
            v: 0.0,
            omega: 0.0,
            params,
        }
    }

    /// Advances `dt` seconds under the commanded (v, ω). Non-finite commands are
    /// treated as zero (the wheel controllers' own safety); the returned flag says so.
    pub fn step(&mut self, v_cmd: f64, omega_cmd: f64, dt: f64) -> bool {
        let p = self.params;
        let bad = !v_cmd.is_finite() || !omega_cmd.is_finite();
        let (vc, wc) = if bad {
            (0.0, 0.0)
        } else {
            (
                v_cmd.clamp(p.v_min, p.v_max),
                (omega_cmd * (1.0 - p.skid)).clamp(-p.omega_max, p.omega_max),
            )
        };
        let k = if p.lag_s > 0.0 {
            1.0 - (-dt / p.lag_s).exp()
        } else {
            1.0
        };
        let dv = ((vc - self.v) * k).clamp(-p.accel_max * dt, p.accel_max * dt);
        let dw = ((wc - self.omega) * k).clamp(-p.alpha_max * dt, p.alpha_max * dt);
        self.v += dv;
        self.omega += dw;
        // Exact unicycle integration over the step.
        let th = self.yaw;
        let w = self.omega;
        let d = if w.abs() > 1e-9 {
            let th2 = th + w * dt;
            V2::new(
                self.v / w * (th2.sin() - th.sin()),
                -self.v / w * (th2.cos() - th.cos()),
            )
        } else {
            V2::from_angle(th) * (self.v * dt)
        };
        self.position = self.position + d;
        self.yaw = wrap(th + w * dt);
        bad
    }

    /// Stopping distance from the current speed at full braking, metres.
    pub fn braking_distance(&self) -> f64 {
        self.v * self.v / (2.0 * self.params.accel_max)
    }
}

/// Wheel odometry: integrates the true motion with a scale error, a heading drift
/// and noise, and can be made to jump (a fault).
#[derive(Debug, Clone)]
pub struct Odometry {
    /// Estimated position.
    pub position: V2,
    /// Estimated heading.
    pub yaw: f64,
    scale: f64,
    yaw_drift: f64,
    noise: f64,
    rng: Rng,
}

impl Odometry {
    /// Odometry starting at the true pose with random calibration errors from `rng`.
    pub fn new(position: V2, yaw: f64, mut rng: Rng) -> Self {
        let scale = 1.0 + 0.01 * rng.normal();
        let yaw_drift = 0.002 * rng.normal();
        Self {
            position,
            yaw,
            scale,
            yaw_drift,
            noise: 0.002,
            rng,
        }
    }

    /// Integrates one step of true motion (forward speed, turn rate, duration).
    pub fn step(&mut self, v: f64, omega: f64, dt: f64) {
        let dist = v * dt * self.scale + self.noise * dt.sqrt() * self.rng.normal();
        let dyaw = omega * dt + self.yaw_drift * dt + 0.002 * dt.sqrt() * self.rng.normal();
        let mid = self.yaw + dyaw / 2.0;
        self.position = self.position + V2::from_angle(mid) * dist;
        self.yaw = wrap(self.yaw + dyaw);
    }

    /// Shifts the estimate by a sudden offset (relocalisation or wheel-slip fault).
    pub fn jump(&mut self, by: V2, yaw: f64) {
        self.position = self.position + by;
        self.yaw = wrap(self.yaw + yaw);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lag_and_limits() {
        let mut v = Vehicle::new(V2::default(), 0.0, VehicleParams::default());
        v.step(5.0, 0.0, 0.01);
        assert!(v.v <= 1.2 * 0.01 + 1e-12, "acceleration limited: {}", v.v);
        for _ in 0..500 {
            v.step(5.0, 9.0, 0.01);
        }
        assert!((v.v - 1.2).abs() < 1e-6, "{}", v.v);
        assert!((v.omega - 1.6).abs() < 1e-6);
        assert!(v.step(f64::NAN, 0.0, 0.01), "NaN refused");
        assert!(v.v < 1.2);
    }

    #[test]
    fn drives_a_circle_exactly() {
        let mut v = Vehicle::new(
            V2::default(),
            0.0,
            VehicleParams {
                lag_s: 0.0,
                accel_max: 1e9,
                alpha_max: 1e9,
                skid: 0.0,
                ..VehicleParams::default()
            },
        );
        let n = 1000;
        let t = core::f64::consts::TAU / 0.5;
        for _ in 0..n {
            v.step(1.0, 0.5, t / n as f64);
        }
        assert!(v.position.norm() < 1e-6, "{:?}", v.position);
    }

    #[test]
    fn odometry_drifts_slowly() {
        let mut o = Odometry::new(V2::default(), 0.0, Rng::new(9));
        for _ in 0..10_000 {
            o.step(0.8, 0.0, 0.01);
        }
        // 80 m driven: error within a few percent.
        assert!((o.position.x - 80.0).abs() < 4.0, "{:?}", o.position);
        assert!(o.position.y.abs() < 6.0);
        o.jump(V2::new(0.5, 0.0), 0.0);
        assert!(o.position.x > 76.4);
    }
}
