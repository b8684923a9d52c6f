//! Pairing on the 2-D angle: a helmet lamp blinking in the band, 0.6–0.9 m above the
//! vest and at the vest's azimuth, never takes the vest's LiDAR cluster (issue 19).
//!
//! The image centroids are made by projecting world points through the pinhole of the
//! paper's rig (independently of the code under test's back-projection); the lamp is
//! put a little closer in azimuth to the vest's LiDAR cluster than the vest's own event
//! cluster, so a pairing on azimuth alone takes the lamp.

#![allow(clippy::unwrap_used)]

use subtrack_core::follow::{Tracker, TrackerParams};
use subtrack_core::frames::PAPER_RIG;
use subtrack_core::reference::ReferenceParams;
use subtrack_core::track::TrackParams;
use subtrack_core::{ImageCentroid, LidarCentroid, Point3, Pose2};

fn params() -> TrackerParams {
    TrackerParams {
        rig: PAPER_RIG,
        pairing_gate: 5f32.to_radians(),
        camera_gate: 10f32.to_radians(),
        person_radius: 0.6,
        track: TrackParams::default(),
        reference: ReferenceParams::default(),
    }
}

/// The pixel where a robot-frame point appears (rig facing forward, no pitch).
fn project(p: Point3) -> ImageCentroid {
    let rig = PAPER_RIG;
    let o = rig.camera_origin_in_robot();
    let (fwd, left, up) = (p.x - o.x, p.y - o.y, p.z - o.z);
    let k = rig.intrinsics;
    ImageCentroid {
        u: k.cx - k.fx * left / fwd,
        v: k.cy - k.fy * up / fwd,
        freq_hz: 10.0,
        pixels: 40,
        events: 400,
    }
}

/// The LiDAR cluster of a robot-frame point (LiDAR frame: the mount's offset removed).
fn lidar_of(p: Point3) -> LidarCentroid {
    let t = PAPER_RIG.lidar.translation;
    LidarCentroid {
        x: p.x - t.x,
        y: p.y - t.y,
        z: p.z - t.z,
        points: 30,
    }
}

#[test]
fn a_lamp_above_the_vest_does_not_pair_with_the_vests_lidar_cluster() {
    for (range, lamp_above) in [(3.0f32, 0.6f32), (4.0, 0.75), (5.0, 0.9)] {
        let vest = Point3::new(range, 0.3, 1.25);
        // The lamp: above the vest, 1 cm nearer the vest's LiDAR azimuth than the vest's
        // own event centroid (which sits 2 cm to its left).
        let lamp = Point3::new(range, 0.31, 1.25 + lamp_above);
        let vest_events = project(Point3::new(range, 0.32, 1.25));
        let events = [vest_events, project(lamp)];
        let lidar = [lidar_of(vest)];
        let mut t = Tracker::new(params()).unwrap();
        let d = t
            .update(1_000_000, &Pose2::new(0.0, 0.0, 0.0), &events, &lidar)
            .unwrap();
        assert_eq!(
            d.pairing.lidar_for(0),
            Some(0),
            "range {range} m, lamp {lamp_above} m above: the vest's events pair with its cluster: {:?}",
            d.pairing
        );
        assert_eq!(
            d.pairing.lidar_for(1),
            None,
            "the lamp pairs: {:?}",
            d.pairing
        );

        // The lamp alone (the vest's events missed): no pair at all.
        let mut t = Tracker::new(params()).unwrap();
        let d = t
            .update(
                1_000_000,
                &Pose2::new(0.0, 0.0, 0.0),
                &[project(lamp)],
                &lidar,
            )
            .unwrap();
        assert!(
            d.pairing.pairs.is_empty(),
            "range {range} m, lamp {lamp_above} m above pairs with the vest: {:?}",
            d.pairing
        );
    }
}

#[test]
fn the_vest_pairs_at_any_height_of_the_rig() {
    // Same point seen by both sensors: zero angular cost in both axes.
    for z in [0.2f32, 0.8, 1.25, 1.9] {
        let p = Point3::new(3.5, -0.4, z);
        let mut t = Tracker::new(params()).unwrap();
        let d = t
            .update(
                1_000_000,
                &Pose2::new(0.0, 0.0, 0.0),
                &[project(p)],
                &[lidar_of(p)],
            )
            .unwrap();
        assert_eq!(d.pairing.pairs.len(), 1, "z {z}: {:?}", d.pairing);
        assert!(d.pairing.total_cost < 1e-4, "z {z}: {:?}", d.pairing);
    }
}
