//! Running a test inside a network namespace of its own with only the loopback
//! interface, for anything that uses DDS discovery (RTPS multicast).
//!
//! A test calls [`isolate`] first. Outside the namespace it re-executes the same test
//! binary, for that one test only, under `unshare -n` after setting up `lo` with
//! multicast and a route for 224.0.0.0/4, waits for it, and fails if it failed (or if
//! the namespace could not be made: there is no fallback to the host's interfaces).
//! Inside, it checks that `lo` is the only interface and returns, and the test's body
//! runs there; processes it starts inherit the namespace. The Python peers are installed
//! before the namespace is made, since pip cannot reach the package index from inside.

use std::process::Command;

/// Set in the re-executed test to say it runs inside the namespace.
pub const INSIDE_VAR: &str = "SUBTRACK_NETNS_INSIDE";

/// What sets up the namespace before the test binary is executed in it.
const SETUP: &str =
    "ip link set lo up multicast on && ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\"";

/// Makes test `test_name` (the function's full name as the harness lists it, e.g.
/// `cyclone_publishes_to_subtrack`) run inside a loopback-only network namespace.
///
/// Returns `true` inside the namespace: the caller runs its body. Returns `false`
/// outside, after the re-executed test passed: the caller returns at once. Panics
/// (fails the test) when the namespace cannot be made or the inner run failed.
pub fn isolate(test_name: &str) -> bool {
    if std::env::var_os(INSIDE_VAR).is_some() {
        check_only_loopback();
        return true;
    }
    // The namespace has no route to the package index: make sure the Python peers are
    // installed out here first (inside, `python()` then finds them current).
    crate::python();
    let exe = std::env::current_exe().expect("the test binary's path");
    let mut cmd = Command::new("unshare");
    // Root can make a network namespace directly; others need a user namespace too.
    cmd.arg(if is_root() { "-n" } else { "-rn" });
    cmd.args(["sh", "-c", SETUP])
        .arg(&exe)
        .args([test_name, "--exact", "--nocapture", "--test-threads=1"])
        .env(INSIDE_VAR, "1");
    let status = cmd.status().unwrap_or_else(|e| {
        panic!("cannot run unshare (util-linux) to make a network namespace: {e}")
    });
    assert!(
        status.success(),
        "{test_name} inside its network namespace failed ({status}); if no test output \
         is above, the namespace could not be made (`unshare -n` and `ip` need root or \
         unprivileged user namespaces) and the test refuses to use the host's interfaces"
    );
    false
}

/// Fails unless the only network interface is `lo`. Read from `/proc/self/net/dev`,
/// which shows the calling process's namespace (`/sys/class/net` shows the namespace
/// that mounted sysfs, i.e. the host's).
fn check_only_loopback() {
    let dev = std::fs::read_to_string("/proc/self/net/dev").expect("read /proc/self/net/dev");
    let names: Vec<&str> = dev
        .lines()
        .skip(2)
        .filter_map(|l| l.split(':').next().map(str::trim))
        .collect();
    assert_eq!(
        names,
        ["lo"],
        "inside the test's network namespace there must be only lo, found {names:?}"
    );
}

fn is_root() -> bool {
    std::fs::read_to_string("/proc/self/status").is_ok_and(|s| {
        s.lines()
            .find(|l| l.starts_with("Uid:"))
            .and_then(|l| l.split_whitespace().nth(2))
            == Some("0")
    })
}
