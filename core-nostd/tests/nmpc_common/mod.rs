//! Shared pieces of the NMPC tests: a simulated unicycle, a scripted person, and the
//! standoff goal the four-case logic would hand over.
#![allow(
    dead_code,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    missing_docs
)]

use subtrack_core::reference::{Case, PersonPrediction, Reference};
use subtrack_core::{Point2, Pose2};

/// The true robot: a unicycle integrated with small RK4 steps (independent of the
/// controller's exact discretisation).
#[derive(Debug, Clone, Copy)]
pub struct Robot {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl Robot {
    pub fn advance(&mut self, v: f64, w: f64, dt: f64) {
        let n = 10;
        let h = dt / n as f64;
        for _ in 0..n {
            let f = |yaw: f64| (v * yaw.cos(), v * yaw.sin(), w);
            let k1 = f(self.yaw);
            let k2 = f(self.yaw + 0.5 * h * k1.2);
            let k3 = f(self.yaw + 0.5 * h * k2.2);
            let k4 = f(self.yaw + h * k3.2);
            self.x += h / 6.0 * (k1.0 + 2.0 * k2.0 + 2.0 * k3.0 + k4.0);
            self.y += h / 6.0 * (k1.1 + 2.0 * k2.1 + 2.0 * k3.1 + k4.1);
            self.yaw += h / 6.0 * (k1.2 + 2.0 * k2.2 + 2.0 * k3.2 + k4.2);
        }
    }
    pub fn pose(&self) -> Pose2 {
        let yaw = subtrack_core::wrap_angle(self.yaw as f32);
        Pose2::new(self.x as f32, self.y as f32, yaw)
    }
}

/// A walking person: speed and heading follow commanded values with bounded rates.
#[derive(Debug, Clone, Copy)]
pub struct Person {
    pub x: f64,
    pub y: f64,
    pub heading: f64,
    pub speed: f64,
}

impl Person {
    /// Moves towards the commanded speed (at most `accel` m/s²) and turns at `turn_rate`.
    pub fn advance(&mut self, speed_cmd: f64, accel: f64, turn_rate: f64, dt: f64) {
        let dv = (speed_cmd - self.speed).clamp(-accel * dt, accel * dt);
        let v0 = self.speed;
        self.speed += dv;
        let vm = 0.5 * (v0 + self.speed);
        let hm = self.heading + 0.5 * turn_rate * dt;
        self.x += vm * dt * hm.cos();
        self.y += vm * dt * hm.sin();
        self.heading += turn_rate * dt;
    }
    pub fn position(&self) -> Point2 {
        Point2::new(self.x as f32, self.y as f32)
    }
    pub fn velocity(&self) -> Point2 {
        Point2::new(
            (self.speed * self.heading.cos()) as f32,
            (self.speed * self.heading.sin()) as f32,
        )
    }
    pub fn distance(&self, r: &Robot) -> f64 {
        ((self.x - r.x).powi(2) + (self.y - r.y).powi(2)).sqrt()
    }
}

/// The reference of the "both sensors" case: `standoff` short of the person on the
/// robot–person line, facing them, with a constant-velocity prediction.
pub fn reference(robot: &Robot, person: &Person, standoff: f32) -> Reference {
    let dx = person.x - robot.x;
    let dy = person.y - robot.y;
    let r = (dx * dx + dy * dy).sqrt().max(1e-6);
    let yaw = dy.atan2(dx);
    let gx = person.x - dx / r * standoff as f64;
    let gy = person.y - dy / r * standoff as f64;
    Reference {
        case: Case::Both,
        predicted: false,
        goal: Pose2::new(gx as f32, gy as f32, yaw as f32),
        goal_fixed: false,
        person: Some(PersonPrediction {
            position: person.position(),
            velocity: person.velocity(),
        }),
        standoff,
    }
}
