//! subtrack on a bare Cortex-M7: replays the recorded fixture through the real core
//! (pairing, track, reference, NMPC) and the no_std bridge (signed MAVLink 2 frames),
//! prints the same comparison lines as the host's `fixture-tool replay`, and checks the
//! instruction and memory budgets. Runs under `qemu-system-arm -machine mps2-an500`.

#![no_std]
#![no_main]

mod budget;

use core::fmt::Write as _;
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};
use subtrack_core::pairing::Pairer;
use subtrack_fixture::{Runner, follow_params, steps, write_line};

static FIXTURE: &[u8] = include_bytes!("../../fixture/data/follow.fixture");

/// Instructions per SysTick count: with `-icount shift=0` each instruction takes 1 ns of
/// virtual time and SysTick runs from the 25 MHz reference clock (40 ns a tick). The
/// calibration at start-up checks it, so a QEMU that counts otherwise fails the run.
const INSTRUCTIONS_PER_TICK: u32 = 40;
/// The calibration's `asm::delay` argument: in cortex-m 0.7.10 `delay(n)` runs n + 1
/// iterations of a two-instruction loop (`subs`, `bne`), so 2 (n + 1) instructions.
const CALIBRATION_DELAY: u32 = 2_000_000;
const CALIBRATION_INSTRUCTIONS: u32 = 2 * (CALIBRATION_DELAY + 1);
/// The bottom of RAM (memory.x), where the stack ends: the image links with flip-link,
/// which puts the stack below `.data` and `.bss`, so an overflow runs off the bottom of
/// RAM and faults instead of silently overwriting the follower's statics.
const RAM_ORIGIN: usize = 0x2000_0000;
const PAINT: u32 = 0x5A5A_A5A5;
const MAX_STEPS: usize = 512;

unsafe extern "C" {
    static _stack_start: u32;
}

/// A line buffer: formatting never allocates.
struct Line(heapless::String<1024>);

impl core::fmt::Write for Line {
    fn write_str(&mut self, s: &str) -> core::fmt::Result {
        self.0.push_str(s).map_err(|_| core::fmt::Error)
    }
}

fn fail(out: &mut hio::HostStream, why: &str) -> ! {
    let _ = writeln!(out, "FAIL {why}");
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::bkpt();
    }
}

/// The lowest stack address: with flip-link the stack grows down to the bottom of RAM.
fn stack_bottom() -> usize {
    RAM_ORIGIN
}

/// Fills the unused stack below the current stack pointer with a pattern, so the high
/// water mark can be read back at the end.
#[inline(never)]
fn paint_stack() {
    let sp = cortex_m::register::msp::read() as usize;
    let bottom = stack_bottom();
    let mut p = bottom;
    // Leave 64 bytes below the current frame untouched.
    while p + 64 < sp {
        // SAFETY: [RAM_ORIGIN, sp - 64) is RAM no one uses yet: flip-link put .data and
        // .bss above the stack, there is no heap, and the stack has not grown there.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used: from the top of the stack down to the lowest word that no
/// longer holds the paint pattern.
fn stack_high_water() -> usize {
    let bottom = stack_bottom();
    let top = (&raw const _stack_start) as usize;
    let mut p = bottom;
    // SAFETY: reading RAM words between the bottom of RAM and the top of the stack.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top - p
}

fn median_and_worst(v: &mut [u32]) -> (u32, u32) {
    v.sort_unstable();
    match v {
        [] => (0, 0),
        _ => (v[v.len() / 2], v[v.len() - 1]),
    }
}

/// Proves the stack guard (`--features overflow-probe`, run by firmware/run.sh): recurses
/// until the stack runs off the bottom of RAM, which must stop the core, never return.
#[cfg(feature = "overflow-probe")]
fn overflow_probe(out: &mut hio::HostStream) -> ! {
    #[allow(unconditional_recursion)]
    #[inline(never)]
    fn recurse(depth: u32) -> u32 {
        let mut frame = [depth; 64];
        core::hint::black_box(&mut frame);
        recurse(depth + 1).wrapping_add(frame[3])
    }
    let _ = writeln!(out, "# overflow-probe: recursing until the stack runs out");
    let depth = recurse(0);
    fail(
        out,
        if depth > 0 {
            "overflow-probe returned"
        } else {
            "overflow-probe returned 0"
        },
    )
}

#[entry]
fn main() -> ! {
    paint_stack();
    let Ok(mut out) = hio::hstdout() else {
        debug::exit(debug::EXIT_FAILURE);
        loop {
            cortex_m::asm::bkpt();
        }
    };
    let Some(mut cp) = cortex_m::Peripherals::take() else {
        fail(&mut out, "peripherals taken")
    };
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(0x00FF_FFFF);
    cp.SYST.clear_current();
    cp.SYST.enable_counter();
    let elapsed =
        |start: u32| start.wrapping_sub(cortex_m::peripheral::SYST::get_current()) & 0x00FF_FFFF;

    // Calibration: a loop of known length against SysTick.
    let start = cortex_m::peripheral::SYST::get_current();
    cortex_m::asm::delay(CALIBRATION_DELAY);
    let calib = elapsed(start);
    let _ = writeln!(
        out,
        "# calibration delay({CALIBRATION_DELAY}) ticks {calib}"
    );
    // Every instruction count below is ticks x INSTRUCTIONS_PER_TICK: refuse to report
    // any if the emulator's clock does not count that way (1 % for the loop's set-up).
    let counted = calib * INSTRUCTIONS_PER_TICK;
    if counted.abs_diff(CALIBRATION_INSTRUCTIONS) > CALIBRATION_INSTRUCTIONS / 100 {
        fail(
            &mut out,
            "calibration: SysTick does not count 40 instructions a tick",
        );
    }
    #[cfg(feature = "overflow-probe")]
    overflow_probe(&mut out);
    let Ok(mut runner) = Runner::new() else {
        fail(&mut out, "runner parameters rejected")
    };
    let Ok(iter) = steps(FIXTURE) else {
        fail(&mut out, "fixture header")
    };
    let rig = follow_params().tracker.rig;
    let mut pairer = Pairer::new();
    // Steady cycles (one real-time SQP iteration, warm) and cold ones (acquisition, after
    // a loss: the SQP iterates from several starts until converged), timed apart.
    let mut solve_ticks = [0u32; MAX_STEPS];
    let mut cold_ticks = [0u32; MAX_STEPS];
    let mut cold = 0usize;
    // Warm cycles that also restored: (count, worst ticks); cold multi-starts: worst ticks.
    let mut restoring = (0usize, 0u32);
    let mut multi_start = 0u32;
    let mut pair_ticks = [0u32; MAX_STEPS];
    let mut n = 0usize;
    let mut line = Line(heapless::String::new());
    for (k, step) in iter.enumerate() {
        let Ok(step) = step else {
            fail(&mut out, "fixture record")
        };
        if k >= MAX_STEPS {
            fail(&mut out, "fixture longer than MAX_STEPS");
        }
        // The pairing alone, on this step's bearings, for its own budget.
        let mut eb = [0f32; 16];
        let mut lb = [0f32; 16];
        for (i, e) in step.events.iter().enumerate() {
            eb[i] = rig.image_bearing(e).unwrap_or(0.0);
        }
        for (j, l) in step.lidar.iter().enumerate() {
            lb[j] = rig.lidar_bearing_from_camera(l).unwrap_or(0.0);
        }
        let start = cortex_m::peripheral::SYST::get_current();
        let paired = pairer.pair_bearings(&eb[..step.events.len()], &lb[..step.lidar.len()], 0.1);
        pair_ticks[k] = elapsed(start);
        if paired.is_err() {
            fail(&mut out, "pairing rejected a fixture step");
        }
        // The whole cycle: pairing, track, reference, NMPC and the MAVLink packing.
        let start = cortex_m::peripheral::SYST::get_current();
        // Always a command: a step the follower refuses brakes, and the loop goes on.
        let result = runner.step(&step);
        let ticks = elapsed(start);
        let warm_iterations = follow_params().nmpc.max_sqp_iterations;
        if result.iterations.0 == warm_iterations + 1 {
            // A warm cycle that also took one restoration iteration (its plan entered the
            // standoff): two QPs. Timed apart from the steady cycles and from the cold ones.
            restoring = (restoring.0 + 1, restoring.1.max(ticks));
            cold_ticks[cold] = ticks;
            cold += 1;
        } else if result.iterations.0 > warm_iterations {
            multi_start = multi_start.max(ticks);
            cold_ticks[cold] = ticks;
            cold += 1;
        } else {
            solve_ticks[k - cold] = ticks;
        }
        line.0.clear();
        if write_line(&mut line, k, &result).is_err() {
            fail(&mut out, "line buffer too small");
        }
        let _ = out.write_str(&line.0);
        n = k + 1;
    }
    let (solve_med, solve_worst) = median_and_worst(&mut solve_ticks[..n - cold]);
    let (_, cold_worst) = median_and_worst(&mut cold_ticks[..cold]);
    let (pair_med, pair_worst) = median_and_worst(&mut pair_ticks[..n]);
    let stack = stack_high_water();
    let ipt = INSTRUCTIONS_PER_TICK;
    let _ = writeln!(out, "# steps {n}");
    let _ = writeln!(
        out,
        "# cycle_instructions median {} worst {}",
        solve_med * ipt,
        solve_worst * ipt
    );
    let _ = writeln!(
        out,
        "# cold_cycle_instructions count {cold} worst {} (goal {})",
        cold_worst * ipt,
        budget::COLD_CYCLE_GOAL_INSTRUCTIONS
    );
    let _ = writeln!(
        out,
        "#   of which warm + one restoration iteration: count {} worst {} (steady goal {}); \
         multi-start worst {} (goal {})",
        restoring.0,
        restoring.1 * ipt,
        budget::CYCLE_INSTRUCTIONS,
        multi_start * ipt,
        budget::COLD_CYCLE_GOAL_INSTRUCTIONS
    );
    let _ = writeln!(
        out,
        "# pairing_instructions median {} worst {}",
        pair_med * ipt,
        pair_worst * ipt
    );
    let _ = writeln!(out, "# stack_high_water_bytes {stack}");
    if solve_worst * ipt > budget::CYCLE_INSTRUCTIONS {
        fail(
            &mut out,
            "a steady cycle exceeded budget::CYCLE_INSTRUCTIONS",
        );
    }
    if pair_worst * ipt > budget::PAIRING_INSTRUCTIONS {
        fail(&mut out, "a pairing exceeded budget::PAIRING_INSTRUCTIONS");
    }
    if stack > budget::STACK_BYTES {
        fail(&mut out, "stack exceeded budget::STACK_BYTES");
    }
    let _ = writeln!(out, "# ok");
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::bkpt();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    if let Ok(mut out) = hio::hstdout() {
        let _ = writeln!(out, "PANIC {info}");
    }
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::bkpt();
    }
}
