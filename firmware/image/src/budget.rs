//! The budgets the firmware run must meet; CI fails when one is exceeded.
//! Figures measured under QEMU with `-icount shift=0` are in docs/benchmarks.md.

/// Instructions for one whole steady cycle (pairing, track, reference, one warm
/// real-time NMPC iteration, MAVLink packing and signing): the goal of ≤ 1 M per solve,
/// under 2 ms at 480 MHz on a PX4-class STM32H7. Each run prints its measured median and worst case
/// (`# cycle_instructions`); docs/benchmarks.md records them.
pub const CYCLE_INSTRUCTIONS: u32 = 1_000_000;

/// The goal for a cold cycle (the SQP iterating from several starts to convergence, at
/// acquisition and after a loss): ≤ 10 M instructions, 20 ms at 480 MHz. Reported by
/// every run, not yet asserted: the globalised solver's cold solve does not meet it
/// (docs/benchmarks.md has the figure).
pub const COLD_CYCLE_GOAL_INSTRUCTIONS: u32 = 10_000_000;

/// Instructions for one pairing of the fixture's centroids.
pub const PAIRING_INSTRUCTIONS: u32 = 50_000;

/// Stack bytes ever used by the whole run, including the follower's state, which lives
/// in `main`'s frame.
pub const STACK_BYTES: usize = 56 * 1024;
