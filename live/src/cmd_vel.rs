//! The `ros2-cmd-vel` autopilot profile: the NMPC's (v, ω) as `geometry_msgs/msg/Twist`
//! (linear.x = v, angular.z = ω, the rest 0) on a ROS 2 topic over DDS, for bases driven
//! by a ROS driver (p2os, rosaria, a ros2_control diff drive).
//!
//! Many base drivers keep the last twist forever (p2os even re-sends it to the wheels
//! every 2 s), so silence never stops the robot. Hence the **zero-twist watchdog**: once
//! started, a Twist leaves at the command rate from a thread of its own, and it is the
//! last command only while that command is younger than the timeout; otherwise (the
//! pipeline stalled, perception or odometry stale, the run stopping) it is a zero twist.
//! The thread does not depend on the pipeline loop turning: a stalled pipeline still
//! gets zero twists out.
//!
//! QoS: reliable, volatile, keep last 10 (ROS 2's default profile, what
//! `create_subscription<Twist>("cmd_vel", 10, ..)` asks for). A reliable writer also
//! reaches a best-effort reader; a best-effort writer would never reach a reliable one.

use crate::LiveError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use subtrack_bridge::VelocityCommand;
use subtrack_dds::{DdsNode, Qos, RawPublisher, RawSubscription};
use subtrack_perception::ros::{CdrReader, Twist};

/// The profile's settings (from `[autopilot]`).
#[derive(Debug, Clone, PartialEq)]
pub struct CmdVelOptions {
    /// The ROS 2 topic (`autopilot.cmd_vel_topic`).
    pub topic: String,
    /// Time between two Twists (`1 / autopilot.cmd_vel_hz`).
    pub period: Duration,
    /// A command older than this is replaced by a zero twist (`autopilot.cmd_vel_timeout_s`).
    pub timeout: Duration,
}

/// One Twist due: the command, and whether it is a zero because the last command
/// grew older than the timeout (or none came yet).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Due {
    /// What to publish.
    pub cmd: VelocityCommand,
    /// True when the watchdog replaced a stale (or missing) command by zero.
    pub zeroed: bool,
}

/// What the stream publishes, and when: the last command at the command rate while it
/// is fresh, else zero. Time is passed in.
#[derive(Debug, Clone)]
pub struct TwistStream {
    period: Duration,
    timeout: Duration,
    last: Option<(VelocityCommand, Instant)>,
    next: Option<Instant>,
    /// The Twist published last.
    published: Option<VelocityCommand>,
}

impl TwistStream {
    /// A stream with nothing sent yet.
    pub fn new(period: Duration, timeout: Duration) -> Self {
        Self {
            period,
            timeout,
            last: None,
            next: None,
            published: None,
        }
    }

    /// A command at `now`: it is fresh from now on; one that differs from the Twist
    /// published last leaves at once (the next call of [`Self::due`]), the same one
    /// again at the command rate.
    pub fn set(&mut self, cmd: VelocityCommand, now: Instant) {
        if self.published != Some(cmd) {
            self.next = Some(now);
        }
        self.last = Some((cmd, now));
    }

    /// The Twist due at `now`, if one is (the first call is due at once); the next one is
    /// due a period later.
    pub fn due(&mut self, now: Instant) -> Option<Due> {
        if self.next.is_some_and(|n| now < n) {
            return None;
        }
        self.next = Some(now + self.period);
        let due = match self.last {
            Some((cmd, at)) if now.saturating_duration_since(at) <= self.timeout => {
                Due { cmd, zeroed: false }
            }
            _ => Due {
                cmd: VelocityCommand::default(),
                zeroed: true,
            },
        };
        self.published = Some(due.cmd);
        Some(due)
    }

    /// When the next Twist is due (`None`: at once).
    pub fn next_due(&self) -> Option<Instant> {
        self.next
    }
}

/// The Twist of a command: linear.x = v, angular.z = ω, the rest 0 (little-endian CDR).
pub fn twist_cdr(cmd: VelocityCommand) -> Vec<u8> {
    Twist {
        linear: [f64::from(cmd.v), 0.0, 0.0],
        angular: [0.0, 0.0, f64::from(cmd.omega)],
    }
    .encode()
}

/// What the publishing thread shares with the run.
struct Shared {
    stream: TwistStream,
    streaming: bool,
    sent: u64,
    zeroed: u64,
    matched: usize,
    events: Vec<String>,
    /// Whether the last Twist sent was a watchdog zero (an event at each change).
    zeroing: bool,
}

/// The publishing thread of the profile: Twists at the command rate once started.
pub struct CmdVelOut {
    topic: String,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

fn lock(m: &Mutex<Shared>) -> std::sync::MutexGuard<'_, Shared> {
    // A panicked publisher thread leaves consistent counters: keep going.
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl CmdVelOut {
    /// Starts the thread that publishes on `publisher` (made by the caller on the run's
    /// DDS participant); nothing leaves before [`Self::begin`].
    pub fn spawn(publisher: RawPublisher, opts: &CmdVelOptions) -> Result<Self, LiveError> {
        let shared = Arc::new(Mutex::new(Shared {
            stream: TwistStream::new(opts.period, opts.timeout),
            streaming: false,
            sent: 0,
            zeroed: 0,
            matched: 0,
            events: Vec::new(),
            zeroing: false,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, st2) = (shared.clone(), stop.clone());
        let timeout = opts.timeout;
        let thread = std::thread::Builder::new()
            .name("cmd_vel".into())
            .spawn(move || publish_loop(&publisher, &s2, &st2, timeout))
            .map_err(|source| LiveError::Thread {
                input: "cmd_vel",
                source,
            })?;
        Ok(Self {
            topic: opts.topic.clone(),
            shared,
            stop,
            thread: Some(thread),
        })
    }

    /// The topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Hands over a new command (it leaves at once once started).
    pub fn set(&self, cmd: VelocityCommand) {
        lock(&self.shared).stream.set(cmd, Instant::now());
    }

    /// Starts publishing (the run's start gate passed).
    pub fn begin(&self) {
        lock(&self.shared).streaming = true;
    }

    /// Twists published so far.
    pub fn sent(&self) -> u64 {
        lock(&self.shared).sent
    }

    /// Zero twists the watchdog published in place of a stale or missing command.
    pub fn zeroed(&self) -> u64 {
        lock(&self.shared).zeroed
    }

    /// Readers matched (the base driver's subscription among them).
    pub fn matched(&self) -> usize {
        lock(&self.shared).matched
    }

    /// The watchdog's transitions since the last call, one line each.
    pub fn take_events(&self) -> Vec<String> {
        std::mem::take(&mut lock(&self.shared).events)
    }

    /// Whether the publishing thread still runs (it ends only when stopped, or by a
    /// panic: then `run` stops, as nothing would reach the base any more).
    pub fn alive(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the thread (after the last zero twists of the stop).
    pub fn stop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for CmdVelOut {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Publishes one zero Twist when dropped: however the publishing thread ends (the
/// stop, or a panic unwinding it), the base's last twist is a zero.
struct ZeroOnExit<'a>(&'a RawPublisher);

impl Drop for ZeroOnExit<'_> {
    fn drop(&mut self) {
        let _ = self.0.publish(&twist_cdr(VelocityCommand::default()), None);
    }
}

/// The thread: every turn (≤ 2 ms), publishes the Twist due, if any.
fn publish_loop(p: &RawPublisher, shared: &Mutex<Shared>, stop: &AtomicBool, timeout: Duration) {
    let _zero = ZeroOnExit(p);
    while !stop.load(Ordering::Relaxed) {
        let matched = p.matched();
        let now = Instant::now();
        let due = {
            let mut s = lock(shared);
            s.matched = matched;
            if s.streaming { s.stream.due(now) } else { None }
        };
        if let Some(d) = due {
            // A full send window or no reader: the next period tries again.
            let ok = p.publish(&twist_cdr(d.cmd), None).is_ok();
            let mut s = lock(shared);
            if ok {
                s.sent += 1;
                s.zeroed += u64::from(d.zeroed);
            }
            if d.zeroed != s.zeroing {
                s.zeroing = d.zeroed;
                let line = if d.zeroed {
                    format!(
                        "cmd_vel: no command younger than {} ms: zero twists",
                        timeout.as_millis()
                    )
                } else {
                    "cmd_vel: commands again".to_owned()
                };
                s.events.push(line);
            }
        }
        let wait = lock(shared)
            .stream
            .next_due()
            .map_or(Duration::from_millis(2), |n| {
                n.saturating_duration_since(Instant::now())
            });
        std::thread::sleep(wait.min(Duration::from_millis(2)));
    }
}

/// The base driver's side: a Twist subscription as a ROS base makes it (reliable, keep
/// last 10), on a participant of its own. What `subtrack sim --serve --base-topic`
/// plays the base with.
pub struct TwistSubscriber {
    _node: DdsNode,
    sub: RawSubscription,
}

impl TwistSubscriber {
    /// Subscribes to `topic` on ROS 2 domain `domain_id`.
    pub fn new(domain_id: u16, topic: &str) -> Result<Self, LiveError> {
        let node = DdsNode::new(domain_id).map_err(LiveError::Domain)?;
        let sub = node
            .subscribe(topic, subtrack_dds::types::TWIST, Qos::Reliable)
            .map_err(|source| LiveError::Dds {
                input: "cmd_vel",
                source,
            })?;
        Ok(Self { _node: node, sub })
    }

    /// The Twists received since the last call, oldest first, as (linear.x, angular.z);
    /// a message that is not a Twist is an error naming the topic.
    pub fn take(&mut self) -> Result<Vec<(f64, f64)>, String> {
        let topic = self.sub.topic().ros().to_owned();
        let mut got = Vec::new();
        while let Some(m) = self.sub.try_recv().map_err(|e| e.to_string())? {
            let bad = |e: subtrack_perception::ros::CdrError| format!("Twist on {topic}: {e}");
            let mut r = CdrReader::new(&m.cdr).map_err(bad)?;
            let linear = r.f64_array::<3>("linear").map_err(bad)?;
            let angular = r.f64_array::<3>("angular").map_err(bad)?;
            got.push((linear[0], angular[2]));
        }
        Ok(got)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    const P: Duration = Duration::from_millis(50);
    const T: Duration = Duration::from_millis(500);

    fn cmd(v: f32, omega: f32) -> VelocityCommand {
        VelocityCommand { v, omega }
    }

    #[test]
    fn a_fresh_command_repeats_at_the_rate_then_turns_to_zero_after_the_timeout() {
        let t0 = Instant::now();
        let mut s = TwistStream::new(P, T);
        // Nothing handed over yet: the first Twist is a zero.
        assert_eq!(
            s.due(t0),
            Some(Due {
                cmd: VelocityCommand::default(),
                zeroed: true
            })
        );
        s.set(cmd(0.8, -0.2), t0);
        let mut sent = Vec::new();
        for ms in 0..=700 {
            if let Some(d) = s.due(t0 + Duration::from_millis(ms)) {
                sent.push((ms, d));
            }
        }
        // One every 50 ms: 0, 50, ..., 700.
        assert_eq!(sent.len(), 15, "{sent:?}");
        for (ms, d) in &sent {
            let fresh = *ms <= 500;
            assert_eq!(d.zeroed, !fresh, "{ms} ms");
            let want = if fresh { cmd(0.8, -0.2) } else { cmd(0.0, 0.0) };
            assert_eq!(d.cmd, want, "{ms} ms");
        }
    }

    #[test]
    fn a_new_command_leaves_at_once_and_ends_the_zeros() {
        let t0 = Instant::now();
        let mut s = TwistStream::new(P, T);
        s.set(cmd(1.0, 0.0), t0);
        assert!(!s.due(t0).unwrap().zeroed);
        let late = t0 + Duration::from_millis(600);
        assert!(s.due(late).unwrap().zeroed);
        // The same zero again (the stop repeats it): at the rate, not at once.
        let stop = late + Duration::from_millis(5);
        s.set(VelocityCommand::default(), stop);
        assert_eq!(s.due(stop), None);
        // Between two periods: a new command is due at once, not at the next period.
        let again = late + Duration::from_millis(10);
        assert_eq!(s.due(again), None);
        s.set(cmd(0.3, 0.1), again);
        assert_eq!(
            s.due(again),
            Some(Due {
                cmd: cmd(0.3, 0.1),
                zeroed: false
            })
        );
    }

    #[test]
    fn the_twist_carries_v_in_linear_x_and_omega_in_angular_z_only() {
        let b = twist_cdr(cmd(0.75, -0.5));
        // Encapsulation (CDR little-endian), then six float64 at 8-byte alignment.
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(b.len(), 4 + 48);
        let f: Vec<f64> = b[4..]
            .chunks(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        assert_eq!(f, [0.75, 0.0, 0.0, 0.0, 0.0, -0.5]);
    }
}
