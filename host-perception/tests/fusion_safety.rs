//! The fusion node's safety rules in closed loop with a vehicle that has no
//! acceleration limit of its own (it applies each command at once, so nothing but the
//! controller's rate limits smooths the speed): no command without a pose, a stop on a
//! stale one, and rate limits that continue from the stop rather than from the speed
//! asked for before it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::borrow::Cow;
use std::cell::RefCell;
use std::rc::Rc;
use subtrack_core::frames::{robot_to_world, world_to_robot};
use subtrack_core::nmpc::NmpcParams;
use subtrack_core::{ImageCentroid, Point2, Point3, Pose2, TimeUs};
use subtrack_perception::fusion::{
    CycleOutput, EventSource, EventWindow, FusionNode, FusionParams, Input, NmpcController,
    default_rig,
};
use subtrack_perception::lidar::{OusterPoint, ouster_fields};
use subtrack_perception::ros::{EventPacket, Header, PointCloud2};

/// Hands out the windows the test queued for the next packet.
#[derive(Clone, Default)]
struct Queued(Rc<RefCell<Vec<EventWindow>>>);

impl EventSource for Queued {
    fn push_packet(
        &mut self,
        _t: TimeUs,
        _p: &EventPacket<'_>,
        out: &mut Vec<EventWindow>,
    ) -> Result<(), subtrack_perception::fusion::EventPacketError> {
        out.append(&mut self.0.borrow_mut());
        Ok(())
    }
    fn flush(&mut self, _out: &mut Vec<EventWindow>) {}
}

fn packet(seq: u64) -> EventPacket<'static> {
    EventPacket {
        header: Header::default(),
        height: 720,
        width: 1280,
        seq,
        time_base: 0,
        encoding: "evt3".into(),
        is_bigendian: false,
        events: Cow::Borrowed(&[]),
    }
}

/// One Ouster point (LiDAR frame) with its reflectivity.
fn point(p: [f32; 3], reflectivity: u16, data: &mut Vec<u8>) {
    let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
    OusterPoint {
        xyz: p,
        reflectivity,
        range_mm: (r * 1000.0) as u32,
        ..Default::default()
    }
    .write_le(data);
}

fn cloud_of(t_us: u64, data: Vec<u8>) -> PointCloud2<'static> {
    let n = (data.len() / 48) as u32;
    PointCloud2 {
        header: Header::new(t_us * 1000, "os_lidar"),
        height: 1,
        width: n,
        fields: ouster_fields(),
        is_bigendian: false,
        point_step: 48,
        row_step: 48 * n,
        data: Cow::Owned(data),
        is_dense: true,
    }
}

/// The vest's two reflective bands (world point `w`, 1.0 m up) as the LiDAR sees them
/// from `pose`, and where the camera sees their centre.
fn vest(pose: &Pose2, w: Point2) -> (Vec<u8>, ImageCentroid) {
    let rig = default_rig();
    let r = world_to_robot(w, pose);
    let l = rig.lidar.translation;
    let base = [r.x - l.x, r.y - l.y, 1.0 - l.z];
    let mut data = Vec::new();
    for i in 0..6 {
        for dz in [0.0, 0.25] {
            point(
                [base[0], base[1] - 0.1 + 0.04 * i as f32, base[2] + dz],
                250,
                &mut data,
            );
        }
    }
    let c = rig.camera.translation;
    // The camera's mounting is given in the LiDAR frame.
    let (x, y, z) = (base[0] - c.x, base[1] - c.y, base[2] + 0.125 - c.z);
    let k = rig.intrinsics;
    let centroid = ImageCentroid {
        u: k.cx - k.fx * y / x,
        v: k.cy - k.fy * z / x,
        freq_hz: 10.0,
        pixels: 200,
        events: 400,
    };
    (data, centroid)
}

const P: u64 = 100_000;

/// The returns of a person wearing nothing reflective (reflectivity 8, a dark coat),
/// standing at `w`: a cylinder of radius 0.25 m from 0.1 m to 1.7 m, seen from `pose`.
fn unseen_person(pose: &Pose2, w: Point2, data: &mut Vec<u8>) {
    let l = default_rig().lidar.translation;
    for k in 0..24 {
        let a = k as f32 * std::f32::consts::TAU / 24.0;
        let q = world_to_robot(
            Point2::new(w.x + 0.25 * a.cos(), w.y + 0.25 * a.sin()),
            pose,
        );
        for h in 0..9 {
            let z = 0.1 + 0.2 * h as f32;
            point([q.x - l.x, q.y - l.y, z - l.z], 8, data);
        }
    }
}

/// Drives the node in closed loop for `scans` scans towards a vest standing at
/// `person`; `pose_sent(k)` says whether odometry is published during scan k. Returns
/// every cycle.
fn closed_loop(scans: u64, person: Point2, pose_sent: impl Fn(u64) -> bool) -> Vec<CycleOutput> {
    closed_loop_with(scans, person, &[], pose_sent).0
}

/// [`closed_loop`] with people no sensor sees as a vest standing at `unseen`; also
/// returns the robot's true poses, one per scan.
fn closed_loop_with(
    scans: u64,
    person: Point2,
    unseen: &[Point2],
    pose_sent: impl Fn(u64) -> bool,
) -> (Vec<CycleOutput>, Vec<Pose2>) {
    let source = Queued::default();
    let controller = NmpcController::new(NmpcParams::default()).unwrap();
    let mut node = FusionNode::new(FusionParams::default(), source.clone(), controller).unwrap();
    let mut robot = Pose2::new(0.0, 0.0, 0.0);
    let mut command = (0.0f32, 0.0f32);
    let mut all = Vec::new();
    let mut out = Vec::new();
    let mut poses = Vec::new();
    for k in 0..scans {
        poses.push(robot);
        let t = k * P;
        if pose_sent(k) {
            node.push(Input::Pose(t, robot), &mut out).unwrap();
        }
        let (mut data, centroid) = vest(&robot, person);
        for &u in unseen {
            unseen_person(&robot, u, &mut data);
        }
        source.0.borrow_mut().push(EventWindow {
            t_start_us: t,
            t_end_us: t + P,
            centroids: vec![centroid],
        });
        node.push(Input::Events(t, &packet(k)), &mut out).unwrap();
        node.push(Input::Cloud(t, &cloud_of(t, data)), &mut out)
            .unwrap();
        if let Some(c) = out.last() {
            command = (c.control.command.v, c.control.command.omega);
        }
        all.append(&mut out);
        // No acceleration limit: the vehicle drives the command for the whole scan.
        let dt = P as f32 * 1e-6;
        let p = robot_to_world(Point3::new(command.0 * dt, 0.0, 0.0), &robot);
        robot = Pose2::new(p.x, p.y, robot.yaw + command.1 * dt);
    }
    (all, poses)
}

#[test]
fn no_pose_ever_received_is_a_stop() {
    let out = closed_loop(20, Point2::new(6.0, 0.3), |k| k >= 8);
    assert!(out.len() >= 10, "{}", out.len());
    for c in &out {
        if !c.have_pose {
            assert_eq!((c.control.command.v, c.control.command.omega), (0.0, 0.0));
            assert_eq!(c.control.status, "no_pose");
        }
    }
    assert!(out.iter().filter(|c| !c.have_pose).count() >= 6);
    // Once odometry arrives the robot moves, from rest.
    let first = out.iter().find(|c| c.have_pose).unwrap();
    assert!(first.control.command.v.abs() <= NmpcParams::default().dv_max + 1e-4);
    let last = out.last().unwrap();
    assert!(last.control.command.v > 0.0, "{:?}", last.control);
}

#[test]
fn after_a_stop_the_rate_limits_start_from_zero_not_the_old_speed() {
    // Odometry stops for 1 s from scan 25 (the node stops the robot once it is 0.5 s
    // old), then resumes; the vest stands far ahead, so the robot was at speed.
    let dv = NmpcParams::default().dv_max;
    let out = closed_loop(45, Point2::new(14.0, 0.0), |k| !(25..35).contains(&k));
    let before = out
        .iter()
        .take_while(|c| !c.pose_stale)
        .map(|c| c.control.command.v)
        .fold(0.0f32, f32::max);
    assert!(before > 4.0 * dv, "the robot was at speed: {before}");
    let last_stale = out.iter().rposition(|c| c.pose_stale).unwrap();
    assert!(out[..last_stale].iter().any(|c| c.pose_stale));
    let next = &out[last_stale + 1];
    assert!(
        next.control.command.v.abs() <= dv + 1e-4,
        "first command after the stop jumps to {} (limit {dv} from rest; {before} before)",
        next.control.command.v
    );
}

#[test]
fn a_person_no_sensor_sees_as_a_vest_is_not_approached_below_the_standoff() {
    // A sign 7 m ahead blinks and reflects like a vest and is taken for the person; a
    // real person in a dark coat stands 3.5 m ahead, in the way.
    let standoff = FusionParams::default().reference.standoff;
    let unseen = Point2::new(3.5, 0.0);
    let (out, poses) = closed_loop_with(60, Point2::new(7.0, 0.0), &[unseen], |_| true);
    let closest = poses
        .iter()
        .map(|p| p.position().distance(unseen))
        .fold(f32::INFINITY, f32::min);
    assert!(
        closest >= standoff,
        "came within {closest:.2} m of the unseen person (standoff {standoff})"
    );
    assert!(
        out.iter()
            .any(|c| c.control.guard.is_some_and(|g| g.clamped)),
        "the guard clamped"
    );
    // It did drive towards the sign until then.
    assert!(poses.last().unwrap().x > 1.0, "{:?}", poses.last());
}
