//! The one way the commands print, and how their results become exit codes.
//!
//! Every command writes through `out!`/`outln!` (standard output, fallible: a
//! closed pipe comes back as an error for the command to stop on) and
//! `errln!` (standard error, best effort: nothing is left to report a failure to).
//! `main` turns the command's result into the documented exit codes with [`exit`]:
//! a reader that went away (`| head`) ends the run quietly; a standard output closed
//! before the start (`>&-`) is refused loudly instead of writing into nothing.
//! The codes are listed in `docs/cli.md`.

use std::fmt;
use std::io::{self, IsTerminal, Write};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use subtrack_perception::outfile::OutFileError;

/// The exit codes of every command (see `docs/cli.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Exit {
    /// The input was read whole and clean, and every output written.
    Ok = 0,
    /// The command could not do its job (I/O error, a failed check, no autopilot).
    Failed = 1,
    /// Bad command line or configuration: nothing was run (clap uses 2 too).
    Usage = 2,
    /// The input is damaged: what could be used was, the output is complete and
    /// valid, and the summary names every skipped, cut or unusable part.
    Damaged = 3,
    /// Stopped by SIGINT; the output was finished and is valid, but covers only the
    /// part of the input read before.
    Interrupted = 130,
    /// Standard output's reader went away (128 + SIGPIPE, what a shell shows for a
    /// tool killed by the signal).
    PipeClosed = 141,
}

/// An error that carries its exit code, with the message for standard error.
#[derive(Debug)]
pub struct Status {
    /// The exit code.
    pub exit: Exit,
    /// What to tell the user.
    pub message: String,
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Status {}

/// The input was damaged: the output is complete but partial (exit 3).
pub fn damaged(message: impl Into<String>) -> anyhow::Error {
    status(Exit::Damaged, message)
}

/// A bad argument or configuration value, found before anything ran (exit 2).
pub fn usage(message: impl Into<String>) -> anyhow::Error {
    status(Exit::Usage, message)
}

/// Stopped by SIGINT, output finished (exit 130).
pub fn interrupted(message: impl Into<String>) -> anyhow::Error {
    status(Exit::Interrupted, message)
}

fn status(exit: Exit, message: impl Into<String>) -> anyhow::Error {
    anyhow::Error::new(Status {
        exit,
        message: message.into(),
    })
}

/// Set by [`init`] when standard output was closed when the program started.
static STDOUT_CLOSED: AtomicBool = AtomicBool::new(false);

/// Records whether standard output is usable. Call first in `main`, before any file is
/// opened: the Rust runtime reopens a closed descriptor 1 on `/dev/null` (read-write),
/// so writes would vanish without an error.
pub fn init() {
    STDOUT_CLOSED.store(stdout_was_closed(), Ordering::Relaxed);
}

#[cfg(target_os = "linux")]
fn stdout_was_closed() -> bool {
    use rustix::fs::{OFlags, fcntl_getfl, fstat};
    let out = io::stdout();
    // A shell's `>/dev/null` opens it write-only; the runtime's stand-in is read-write.
    let Ok(flags) = fcntl_getfl(&out) else {
        return true;
    };
    let (Ok(st), Ok(null)) = (fstat(&out), rustix::fs::stat("/dev/null")) else {
        return false;
    };
    flags & OFlags::ACCMODE == OFlags::RDWR
        && st.st_rdev == null.st_rdev
        && st.st_ino == null.st_ino
}

#[cfg(not(target_os = "linux"))]
fn stdout_was_closed() -> bool {
    false
}

/// The error a write to a standard output closed before the start gets.
fn closed_stdout() -> io::Error {
    io::Error::other("standard output is closed: nothing can be written to it")
}

/// Standard output, buffered, for a command's bulk output (CSV, JSON lines).
pub fn stdout() -> io::Result<io::BufWriter<io::StdoutLock<'static>>> {
    if STDOUT_CLOSED.load(Ordering::Relaxed) {
        return Err(closed_stdout());
    }
    Ok(io::BufWriter::with_capacity(1 << 16, io::stdout().lock()))
}

/// Writes formatted text to standard output (use `out!` / `outln!`).
pub fn write_out(args: fmt::Arguments<'_>) -> io::Result<()> {
    if STDOUT_CLOSED.load(Ordering::Relaxed) {
        return Err(closed_stdout());
    }
    let mut o = io::stdout().lock();
    o.write_fmt(args)?;
    o.flush()
}

/// Writes formatted text to standard error, ignoring failures (use `errln!`).
pub fn write_err(args: fmt::Arguments<'_>) {
    let mut e = io::stderr().lock();
    let _ = e.write_fmt(args);
}

/// `print!` that returns `io::Result` instead of panicking on a closed pipe.
macro_rules! out {
    ($($t:tt)*) => { $crate::output::write_out(format_args!($($t)*)) };
}

/// `println!` that returns `io::Result` instead of panicking on a closed pipe.
macro_rules! outln {
    () => { $crate::output::write_out(format_args!("\n")) };
    ($($t:tt)*) => { $crate::output::write_out(format_args!("{}\n", format_args!($($t)*))) };
}

/// `eprint!` that never panics (a closed standard error is ignored).
macro_rules! err {
    ($($t:tt)*) => { $crate::output::write_err(format_args!($($t)*)) };
}

/// `eprintln!` that never panics (a closed standard error is ignored).
macro_rules! errln {
    () => { $crate::output::write_err(format_args!("\n")) };
    ($($t:tt)*) => { $crate::output::write_err(format_args!("{}\n", format_args!($($t)*))) };
}

/// The exit code an error stands for: its [`Status`], a broken pipe, a configuration
/// error (usage), or a plain failure.
pub fn exit_code(e: &anyhow::Error) -> Exit {
    for cause in e.chain() {
        if let Some(s) = cause.downcast_ref::<Status>() {
            return s.exit;
        }
        if let Some(io) = cause.downcast_ref::<io::Error>()
            && io.kind() == io::ErrorKind::BrokenPipe
        {
            return Exit::PipeClosed;
        }
        if cause
            .downcast_ref::<subtrack_config::ConfigError>()
            .is_some()
        {
            return Exit::Usage;
        }
        // An output that would overwrite an input, or that names a folder.
        if let Some(o) = cause.downcast_ref::<OutFileError>()
            && !matches!(o, OutFileError::Io { .. })
        {
            return Exit::Usage;
        }
    }
    Exit::Failed
}

/// Parses the command line. Help and version go to standard output through this layer,
/// so a closed or broken standard output ends them with its exit code (1 or 141), not
/// with a silent 0; a bad command line is a usage error (2) on standard error.
pub fn parse_args<P: clap::Parser>() -> Result<P, ExitCode> {
    let e = match P::try_parse() {
        Ok(parsed) => return Ok(parsed),
        Err(e) => e,
    };
    let terminal = if e.use_stderr() {
        io::stderr().is_terminal()
    } else {
        io::stdout().is_terminal()
    };
    let styled = e.render();
    let text = if terminal {
        styled.ansi().to_string()
    } else {
        styled.to_string()
    };
    if e.use_stderr() {
        err!("{text}");
        return Err(ExitCode::from(Exit::Usage as u8));
    }
    Err(exit(out!("{text}").map_err(anyhow::Error::from)))
}

/// Reports a command's result on standard error and returns its exit code.
pub fn exit(result: anyhow::Result<()>) -> ExitCode {
    let Err(e) = result else {
        return ExitCode::from(Exit::Ok as u8);
    };
    let code = exit_code(&e);
    if code != Exit::PipeClosed {
        errln!("subtrack: {}: {}", label(code), chain(&e));
    }
    ExitCode::from(code as u8)
}

fn label(code: Exit) -> &'static str {
    match code {
        Exit::Damaged => "input damaged",
        Exit::Interrupted => "interrupted",
        Exit::Usage => "usage",
        _ => "error",
    }
}

/// The error and its causes, each said once (a cause whose text the previous message
/// already ends with is not repeated).
fn chain(e: &anyhow::Error) -> String {
    let mut s = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if s.ends_with(&text) || s.contains(&format!(": {text}")) {
            continue;
        }
        if !s.is_empty() {
            s.push_str(": ");
        }
        s.push_str(&text);
    }
    s
}
