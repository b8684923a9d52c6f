//! Reflectors on a wall are not person candidates, a vest is (issue 16): the standard
//! mine's arrow signs (5 cm in front of the gallery walls) and the vest, seen in the
//! simulator's rendered OS0 scans from along the galleries, through the real LiDAR
//! detector (filter, surface test, clustering). Every vest cluster must stay a
//! candidate; the signs' clusters are set aside, with the fraction printed.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::borrow::Cow;
use subtrack_hil::geom::V2;
use subtrack_hil::lidar::{Actors, LidarConfig, SensorPose, render_scan};
use subtrack_hil::person::{PersonState, Vest};
use subtrack_hil::rng::Rng;
use subtrack_hil::world::Mine;
use subtrack_perception::lidar::{LidarDetector, LidarParams, ouster_fields};
use subtrack_perception::ros::{Header, PointCloud2};

/// What one view saw: sign clusters (total, set aside) and vest clusters (same).
#[derive(Default, Debug)]
struct Tally {
    sign: (u32, u32),
    vest: (u32, u32),
}

fn person(position: V2, heading: f64) -> Actors {
    Actors {
        person: PersonState {
            position,
            velocity: V2::default(),
            heading,
            looking_back: false,
            walked_m: 0.0,
        },
        other: None,
    }
}

/// Renders one scan from `sensor` and sorts the detector's clusters into the sign's
/// (within 0.6 m of `sign`) and the vest's (within 0.6 m of the person).
fn view(mine: &Mine, sensor: SensorPose, actors: Actors, sign: V2, rng: &mut Rng) -> Tally {
    let cfg = LidarConfig::os0(32, 512, 10.0);
    let vest = Vest::default();
    let scan = render_scan(&cfg, mine, &vest, 0, &|_| sensor, &|_| actors, rng);
    let point_step = 48u32;
    let cloud = PointCloud2 {
        header: Header::new(0, "os_sensor"),
        height: u32::from(scan.channels),
        width: u32::from(scan.columns),
        fields: ouster_fields(),
        is_bigendian: false,
        point_step,
        row_step: point_step * u32::from(scan.columns),
        data: Cow::Owned(scan.to_bytes()),
        is_dense: false,
    };
    let mut detector = LidarDetector::new(LidarParams::default());
    let found = detector.detect(&cloud, 0).unwrap();
    let mut t = Tally::default();
    for c in &found.clusters {
        let local = V2::new(f64::from(c.centroid.x), f64::from(c.centroid.y));
        let world = sensor.origin + local.rotate(sensor.yaw);
        let aside = u32::from(c.on_surface());
        if world.dist(sign) < 0.6 {
            t.sign = (t.sign.0 + 1, t.sign.1 + aside);
        } else if world.dist(actors.person.position) < 0.6 {
            t.vest = (t.vest.0 + 1, t.vest.1 + aside);
        }
    }
    t
}

#[test]
fn wall_signs_are_set_aside_and_the_vest_never_is() {
    let mine = Mine::standard();
    let mut rng = Rng::new(16);
    let mut total = Tally::default();
    for s in &mine.signs {
        let (centre, _) = s.centre();
        let along = (s.b - s.a).unit();
        // The gallery's centre line is inwards of the sign, away from its wall.
        let inward = {
            let n = along.perp();
            if mine.wall_clearance(centre + n * 0.5) > mine.wall_clearance(centre - n * 0.5) {
                n
            } else {
                n * -1.0
            }
        };
        for dir in [1.0, -1.0] {
            let d = along * dir;
            for back in [2.5, 4.0, 6.0, 8.0] {
                let origin = centre - d * back + inward * 1.2;
                if mine.wall_clearance(origin) < 0.5 {
                    continue;
                }
                let sensor = SensorPose {
                    origin,
                    z: 0.63,
                    yaw: d.angle(),
                };
                // The person in the gallery ahead, then standing at the sign's wall
                // (0.35 m from it, a metre short of the sign), facing the robot.
                let people = [
                    origin + d * 2.0 + inward * 0.3,
                    centre - d * 1.0 + inward * 0.35,
                ];
                for p in people {
                    let t = view(
                        &mine,
                        sensor,
                        person(p, (d * -1.0).angle()),
                        centre,
                        &mut rng,
                    );
                    total.sign = (total.sign.0 + t.sign.0, total.sign.1 + t.sign.1);
                    total.vest = (total.vest.0 + t.vest.0, total.vest.1 + t.vest.1);
                }
            }
        }
    }
    println!("{total:?}");
    assert!(
        total.vest.0 >= 40,
        "the vest was seen in {} views only",
        total.vest.0
    );
    assert_eq!(total.vest.1, 0, "vest clusters set aside: {total:?}");
    assert!(
        total.sign.0 >= 20,
        "the signs were seen {} times only",
        total.sign.0
    );
    assert!(
        total.sign.1 * 100 >= total.sign.0 * 95,
        "wall signs left as candidates: {total:?}"
    );
}
