#![doc = include_str!("../README.md")]
// Test support: a failure here is a test failure with instructions, so panicking is the
// intended way to report it.
#![allow(clippy::panic, clippy::expect_used)]

use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::process::Command;

pub mod netns;

/// The workspace root (the folder holding `tests-py/` and `.venv`).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map_or_else(|| PathBuf::from("."), Path::to_path_buf)
}

/// A Python interpreter with every peer pinned in `tests-py/requirements.txt`.
///
/// `$SUBTRACK_PYTHON` is used as it is when set. Otherwise `<workspace>/.venv` is created
/// (`python3 -m venv`) and the requirements installed into it the first time, and again
/// whenever the requirements file changes; a lock file serialises concurrent tests.
pub fn python() -> PathBuf {
    python_env(&PythonEnv {
        override_var: "SUBTRACK_PYTHON",
        venv: ".venv",
        requirements: "tests-py/requirements.txt",
    })
}

/// A Python with ouster-sdk (`tests-py/ouster-requirements.txt`, venv `.venv-ouster`,
/// override `$SUBTRACK_OUSTER_PYTHON`). ouster-sdk 1.0.1 pins rosbags 0.9.23, so it
/// cannot share `.venv` (rosbags 0.11.9) with the other peers.
pub fn ouster_python() -> PathBuf {
    python_env(&PythonEnv {
        override_var: "SUBTRACK_OUSTER_PYTHON",
        venv: ".venv-ouster",
        requirements: "tests-py/ouster-requirements.txt",
    })
}

/// The independent Foxglove schema validator, `tests-py/foxglove/validate.mjs` (run it
/// with `node`): its pinned npm packages (`@foxglove/schemas`, ajv, …) are installed by
/// `npm ci` the first time and again whenever `package-lock.json` changes; a lock file
/// serialises concurrent tests.
pub fn foxglove_validator() -> PathBuf {
    let dir = workspace_root().join("tests-py/foxglove");
    let lock_file = dir.join("package-lock.json");
    let wanted = fs::read_to_string(&lock_file)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", lock_file.display()));
    let stamp = dir.join("node_modules/.subtrack-package-lock");
    let current = || fs::read_to_string(&stamp).is_ok_and(|s| s == wanted);
    if !current() {
        let lock_path = dir.join(".install.lock");
        let lock = File::create(&lock_path)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", lock_path.display()));
        lock.lock()
            .unwrap_or_else(|e| panic!("cannot lock {}: {e}", lock_path.display()));
        if !current() {
            eprintln!("subtrack-testkit: npm ci in {} (once)", dir.display());
            let status = Command::new("npm")
                .args(["ci", "--no-audit", "--no-fund"])
                .current_dir(&dir)
                .status()
                .unwrap_or_else(|e| {
                    panic!(
                        "cannot run npm ci: {e} (the Foxglove schema check needs Node.js and npm)"
                    )
                });
            assert!(
                status.success(),
                "npm ci in {} exited with {status}",
                dir.display()
            );
            fs::write(&stamp, &wanted)
                .unwrap_or_else(|e| panic!("cannot write {}: {e}", stamp.display()));
        }
    }
    dir.join("validate.mjs")
}

/// One virtual environment of Python peers, relative to the workspace root.
struct PythonEnv {
    /// The variable that names an interpreter to use instead.
    override_var: &'static str,
    /// The venv folder.
    venv: &'static str,
    /// The pinned requirements installed into it.
    requirements: &'static str,
}

fn python_env(env: &PythonEnv) -> PathBuf {
    if let Some(py) = std::env::var_os(env.override_var) {
        return PathBuf::from(py);
    }
    let root = workspace_root();
    let venv = root.join(env.venv);
    let py = venv.join("bin/python");
    let requirements = root.join(env.requirements);
    let wanted = fs::read_to_string(&requirements)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", requirements.display()));
    let stamp = venv.join(".subtrack-requirements");
    if is_current(&py, &stamp, &wanted) {
        return py;
    }
    let lock_path = root.join(format!("{}.lock", env.venv));
    let lock = File::create(&lock_path)
        .unwrap_or_else(|e| panic!("cannot create {}: {e}", lock_path.display()));
    lock.lock()
        .unwrap_or_else(|e| panic!("cannot lock {}: {e}", lock_path.display()));
    // Another test may have finished the install while this one waited for the lock.
    if !is_current(&py, &stamp, &wanted) {
        install(&venv, &py, &requirements);
        fs::write(&stamp, &wanted)
            .unwrap_or_else(|e| panic!("cannot write {}: {e}", stamp.display()));
    }
    py
}

fn is_current(py: &Path, stamp: &Path, wanted: &str) -> bool {
    py.exists() && fs::read_to_string(stamp).is_ok_and(|s| s == wanted)
}

fn install(venv: &Path, py: &Path, requirements: &Path) {
    if !py.exists() {
        let python3 = std::env::var_os("PYTHON3").unwrap_or_else(|| "python3".into());
        run(
            Command::new(python3).args(["-m", "venv"]).arg(venv),
            "create the venv",
        );
    }
    eprintln!(
        "subtrack-testkit: installing the Python peers of {} into {} (once)",
        requirements.display(),
        venv.display()
    );
    run(
        Command::new(py)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
                "-r",
            ])
            .arg(requirements),
        "install the Python peers",
    );
}

fn run(cmd: &mut Command, what: &str) {
    let status = cmd
        .status()
        .unwrap_or_else(|e| panic!("cannot {what}: {cmd:?}: {e} (is python3 installed?)"));
    assert!(
        status.success(),
        "cannot {what}: {cmd:?} exited with {status}"
    );
}

/// The folder of the shared real recordings: `$SUBTRACK_DATA_DIR`, else `../shared/data`
/// beside the workspace.
pub fn data_dir() -> PathBuf {
    std::env::var_os("SUBTRACK_DATA_DIR")
        .map_or_else(|| workspace_root().join("../shared/data"), PathBuf::from)
}

/// A file of the shared real recordings, relative to [`data_dir()`].
///
/// A missing file fails the test (real-data tests never pass without their data), except
/// outside CI when the user has opted out with `SUBTRACK_SKIP_REAL_DATA=1`: then this
/// prints that the test did not run and returns `None`.
pub fn data_file(relative: &str) -> Option<PathBuf> {
    let path = data_dir().join(relative);
    if path.is_file() {
        return Some(path);
    }
    let in_ci = std::env::var("CI").is_ok_and(|v| v == "true" || v == "1");
    let opted_out = std::env::var("SUBTRACK_SKIP_REAL_DATA").is_ok_and(|v| v == "1");
    if opted_out && !in_ci {
        eprintln!(
            "NOT RUN: {} is missing and SUBTRACK_SKIP_REAL_DATA=1",
            path.display()
        );
        return None;
    }
    panic!(
        "real recording {} is missing: set SUBTRACK_DATA_DIR to the folder holding \
         ouster/ and prophesee/ (docs/formats.md says where the files come from){}",
        path.display(),
        if in_ci {
            ""
        } else {
            ", or opt out with SUBTRACK_SKIP_REAL_DATA=1"
        }
    );
}
