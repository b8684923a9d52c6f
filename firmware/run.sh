#!/usr/bin/env bash
# Builds the Cortex-M7 image, runs it under QEMU on the recorded fixture, and checks
# that (1) its output lines are byte-identical to the host build's on the same fixture,
# (2) the instruction and stack budgets in firmware/image/src/budget.rs hold (the image
# itself fails otherwise), and (3) static RAM + stack fit RAM_BUDGET_BYTES.
# Usage: firmware/run.sh   (from anywhere; adds the target and installs qemu-system-arm if missing)
set -euo pipefail
cd "$(dirname "$0")/.."
RAM_BUDGET_BYTES=$((64 * 1024))
# Flash: code, constants (the fixture is 27 KB of them) and initialised data.
FLASH_BUDGET_BYTES=$((320 * 1024))
out=target/firmware
mkdir -p "$out"

# The cross target: rust-toolchain.toml names it, but a machine that already had the pinned
# toolchain does not fetch it by itself.
rustup target add thumbv7em-none-eabihf >/dev/null 2>&1 || rustup target add thumbv7em-none-eabihf

# flip-link: the image's linker wrapper that puts the stack below the statics (the stack
# guard); from crates.io, pinned.
if ! command -v flip-link >/dev/null; then
  echo "installing flip-link"
  cargo install --quiet --locked flip-link@0.1.12
fi

if ! command -v qemu-system-arm >/dev/null; then
  echo "installing qemu-system-arm"
  (apt-get update -qq && apt-get install -y -qq qemu-system-arm) >/dev/null
fi

# The image keeps its own target folder (its ELF path is read below), whatever
# CARGO_TARGET_DIR says.
(cd firmware/image && export CARGO_TARGET_DIR=target && cargo fmt --check && cargo clippy -q --release -- -D warnings)
cargo run -q --release -p subtrack-fixture --bin fixture-tool -- replay firmware/fixture/data/follow.fixture > "$out/host.txt"
(cd firmware/image && export CARGO_TARGET_DIR=target && cargo build -q --release && timeout 600 cargo run -q --release) > "$out/firmware.txt"
elf=firmware/image/target/thumbv7em-none-eabihf/release/subtrack-firmware

grep '^#' "$out/firmware.txt"
if ! grep '^S ' "$out/firmware.txt" | cmp -s - "$out/host.txt"; then
  echo "FAIL: firmware and host outputs differ (first difference below)"
  diff <(grep '^S ' "$out/firmware.txt") "$out/host.txt" | head -5
  exit 1
fi
echo "firmware output is byte-identical to the host's: $(wc -l < "$out/host.txt") steps"

# Section sizes from the ELF headers (readelf reads ARM ELF on any host).
section() { readelf -S -W "$elf" | awk -v n="$1" '{for (i = 1; i <= NF; i++) if ($i == n) { print $(i + 4); exit } }'; }
size_of() { local h; h=$(section "$1"); echo $((16#${h:-0})); }
text=$(size_of .text); rodata=$(size_of .rodata); data=$(size_of .data); bss=$(size_of .bss)
stack=$(awk '/^# stack_high_water_bytes/{print $3}' "$out/firmware.txt")
ram=$((data + bss + stack))
echo "sizes: .text $text B, .rodata $rodata B, .data $data B, .bss $bss B; stack high water $stack B; RAM used $ram B of $RAM_BUDGET_BYTES B"
if [ "$ram" -gt "$RAM_BUDGET_BYTES" ]; then
  echo "FAIL: RAM (.data + .bss + stack) exceeds the budget"
  exit 1
fi
flash=$((text + rodata + data))
echo "flash used $flash B of $FLASH_BUDGET_BYTES B"
if [ "$flash" -gt "$FLASH_BUDGET_BYTES" ]; then
  echo "FAIL: flash (.text + .rodata + .data) exceeds the budget"
  exit 1
fi

# The stack guard: an image that recurses without bound must stop the core (QEMU reports
# the lock-up and exits non-zero) instead of running on over the statics.
probe=$( (cd firmware/image && export CARGO_TARGET_DIR=target && timeout 120 cargo run -q --release --features overflow-probe) 2>&1 || true)
if ! grep -q 'overflow-probe: recursing' <<<"$probe" || grep -q '^# ok' <<<"$probe" || ! grep -qi 'lockup' <<<"$probe"; then
  echo "FAIL: a stack overflow did not stop the core:"; tail -5 <<<"$probe"; exit 1
fi
echo "stack guard: an overflow stops the core ($(grep -i -m1 lockup <<<"$probe"))"
