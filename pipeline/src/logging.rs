//! Leveled logs for every tandem process: one `init` each binary calls
//! first thing in `main`, so all of them log alike.
//!
//! - Events are `tracing` events written to stderr, one line each:
//!   `<UTC time> <LEVEL> <module>: <message> <fields>`. The launcher points
//!   each child's stderr at `DIR/logs/<process>.log`, so those files hold
//!   the same lines, and it forwards their warnings and errors to its own
//!   terminal.
//! - The level is `info` unless `RUST_LOG` (an `EnvFilter` directive such
//!   as `debug` or `warn,tandem_stages=debug`) or a `--log-level` flag says
//!   otherwise; the flag wins over the environment.
//! - iceoryx2's own log goes into the same stream under the target
//!   `iceoryx2`, at `error` unless the filter names `iceoryx2` (it warns
//!   about resources another process already cleaned, which is normal
//!   after a crash and restart); `RUST_LOG=info,iceoryx2=warn` shows more.
//! - A process with a live display on the terminal (the launcher's
//!   progress bar) registers a [`set_terminal_guard`] that hides the
//!   display while a line is written, so the two never interleave.

use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, OnceLock};
use tracing_subscriber::filter::{EnvFilter, LevelFilter};
use tracing_subscriber::fmt::MakeWriter;

/// The filter when neither `RUST_LOG` nor `--log-level` is given.
pub const DEFAULT_FILTER: &str = "info,iceoryx2=error";

/// Runs a closure with the terminal free for a log line (for example
/// `indicatif::ProgressBar::suspend`).
pub type TerminalGuard = Box<dyn Fn(&mut dyn FnMut()) + Send + Sync>;

static GUARD: Mutex<Option<TerminalGuard>> = Mutex::new(None);
static ROUTED: AtomicBool = AtomicBool::new(false);
static PROCESS: OnceLock<String> = OnceLock::new();

/// Installs the process's logger: stderr, the level from `level` (a
/// `--log-level` value), else `RUST_LOG`, else [`DEFAULT_FILTER`]; and
/// iceoryx2's log routed into it. Call once, before anything opens an
/// iceoryx2 node; a second call keeps the first logger.
pub fn init(process: &str, level: Option<&str>) {
    let filter = filter_from(level);
    let max = filter.max_level_hint().unwrap_or(LevelFilter::TRACE);
    let installed = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(Stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init()
        .is_ok();
    if !installed {
        return;
    }
    let _ = PROCESS.set(process.to_string());
    // iceoryx2 formats a message only at or above its own level; the
    // filter above then decides per target. Its level is therefore the
    // most verbose one the filter can let through.
    iceoryx2::prelude::set_log_level(iceoryx2_level(max));
    if iceoryx2::prelude::set_logger(&ICEORYX2_TO_TRACING) {
        ROUTED.store(true, Ordering::Relaxed);
    }
}

/// The process name given to [`init`] (for messages that name it).
pub fn process_name() -> &'static str {
    PROCESS.get().map(String::as_str).unwrap_or("tandem")
}

/// Whether iceoryx2's log goes through tracing (otherwise it prints on
/// its own console logger, which `RunContext` keeps at `error`).
pub fn iceoryx2_routed() -> bool {
    ROUTED.load(Ordering::Relaxed)
}

/// Hides a live terminal display while each log line is written
/// (`None`: no display any more).
pub fn set_terminal_guard(guard: Option<TerminalGuard>) {
    *GUARD.lock().unwrap_or_else(|e| e.into_inner()) = guard;
}

fn filter_from(level: Option<&str>) -> EnvFilter {
    let from_flag = level.and_then(|l| filter_of(l).ok());
    if let (Some(l), None) = (level, &from_flag) {
        eprintln!("--log-level '{l}' is not a level or filter; using the default");
    }
    from_flag
        .or_else(|| {
            let env = std::env::var("RUST_LOG").ok()?;
            match filter_of(&env) {
                Ok(f) => Some(f),
                Err(e) => {
                    eprintln!("RUST_LOG='{env}' is not a filter ({e}); using the default");
                    None
                }
            }
        })
        .unwrap_or_else(|| EnvFilter::new(DEFAULT_FILTER))
}

/// The filter of `directives`; iceoryx2 stays at `error` unless they name
/// it (its debug output is a page per shared-memory probe).
fn filter_of(directives: &str) -> Result<EnvFilter, tracing_subscriber::filter::ParseError> {
    if directives.contains("iceoryx2") {
        EnvFilter::try_new(directives)
    } else {
        EnvFilter::try_new(format!("{directives},iceoryx2=error"))
    }
}

fn iceoryx2_level(max: LevelFilter) -> iceoryx2::prelude::LogLevel {
    use iceoryx2::prelude::LogLevel;
    match max {
        LevelFilter::TRACE => LogLevel::Trace,
        LevelFilter::DEBUG => LogLevel::Debug,
        LevelFilter::INFO => LogLevel::Info,
        LevelFilter::WARN => LogLevel::Warn,
        _ => LogLevel::Error,
    }
}

/// stderr, with the terminal guard held around each line (the fmt layer
/// formats a whole event before its one `write`).
struct Stderr;

struct StderrLine;

impl<'a> MakeWriter<'a> for Stderr {
    type Writer = StderrLine;
    fn make_writer(&'a self) -> Self::Writer {
        StderrLine
    }
}

impl Write for StderrLine {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let guard = GUARD.lock().unwrap_or_else(|e| e.into_inner());
        let mut result = Ok(());
        let mut write = || result = std::io::stderr().lock().write_all(buf);
        match guard.as_ref() {
            Some(g) => g(&mut write),
            None => write(),
        }
        result.map(|()| buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

/// iceoryx2's log as tracing events of target `iceoryx2`.
struct Iceoryx2ToTracing;

static ICEORYX2_TO_TRACING: Iceoryx2ToTracing = Iceoryx2ToTracing;

impl iceoryx2_log_types::Log for Iceoryx2ToTracing {
    fn log(
        &self,
        level: iceoryx2_log_types::LogLevel,
        origin: std::fmt::Arguments,
        message: std::fmt::Arguments,
    ) {
        use iceoryx2_log_types::LogLevel as L;
        match level {
            L::Trace => tracing::trace!(target: "iceoryx2", %origin, "{message}"),
            L::Debug => tracing::debug!(target: "iceoryx2", %origin, "{message}"),
            L::Info => tracing::info!(target: "iceoryx2", %origin, "{message}"),
            L::Warn => tracing::warn!(target: "iceoryx2", %origin, "{message}"),
            L::Error | L::Fatal => tracing::error!(target: "iceoryx2", %origin, "{message}"),
        }
    }
}

/// The level of a line of a tandem log (`ERROR`, `WARN`, ...), for the
/// launcher's forwarding of its children's logs; `None` for other text
/// (a panic message, say).
pub fn level_of_line(line: &str) -> Option<tracing::Level> {
    // `<time> <LEVEL> ...`: the level is the second word.
    strip_ansi(line).split_whitespace().nth(1)?.parse().ok()
}

/// The line without its leading timestamp (what a terminal shows).
pub fn without_time(line: &str) -> &str {
    match line.split_once(' ') {
        Some((_, rest)) => rest.trim_start(),
        None => line,
    }
}

fn strip_ansi(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut chars = s.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_line_tells_its_level() {
        let line = "2026-12-23T17:04:51.123456Z  WARN tandem_stages::stage::planner: cannot plan";
        assert_eq!(level_of_line(line), Some(tracing::Level::WARN));
        assert_eq!(
            without_time(line),
            "WARN tandem_stages::stage::planner: cannot plan"
        );
        assert_eq!(
            level_of_line("2026-12-23T17:04:51Z ERROR x: y"),
            Some(tracing::Level::ERROR)
        );
        assert_eq!(level_of_line("thread 'main' panicked at src/x.rs"), None);
        assert_eq!(
            level_of_line("2026-12-23T17:04:51Z \u{1b}[33m WARN\u{1b}[0m x: y"),
            Some(tracing::Level::WARN)
        );
    }

    #[test]
    fn the_flag_wins_over_the_environment_and_bad_levels_fall_back() {
        assert_eq!(
            filter_from(Some("debug")).max_level_hint(),
            Some(LevelFilter::DEBUG)
        );
        assert!(filter_from(Some("not a = level"))
            .max_level_hint()
            .is_some());
        assert!(filter_of("debug")
            .unwrap()
            .to_string()
            .contains("iceoryx2=error"));
        assert!(!filter_of("iceoryx2=warn")
            .unwrap()
            .to_string()
            .contains("iceoryx2=error"));
    }
}
