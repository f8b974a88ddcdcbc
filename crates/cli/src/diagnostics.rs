//! What the program says besides progress bars: the one `error:` line of a failed command,
//! the libraries' warnings as `warning:` lines on stderr, and the results on stdout.

use std::io::Write;

/// A failure's cause chain on one line, joined by ": ".
///
/// The library errors print their cause inside their own message (`path: cause`) and also hand it
/// out as their source, so a cause whose text already ends the line is not repeated.
pub(crate) fn one_line(error: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in error.chain() {
        let text = cause.to_string();
        if line.ends_with(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    // Messages are single lines; a cause that is not (a parser's excerpt) is folded into this one.
    line.lines().map(str::trim).collect::<Vec<_>>().join(" ")
}

/// Prints a failed command's one `error:` line on stderr.
///
/// A stderr that cannot be written (`2>/dev/full`, a closed pipe) loses the line, but the exit
/// status still says the command failed; `eprintln!` would panic instead and exit with 101.
pub(crate) fn print_error(error: &anyhow::Error) {
    // A failed write to stderr has nowhere else to go.
    let _ = writeln!(std::io::stderr(), "error: {}", one_line(error));
}

/// Prints a command's result on stdout.
///
/// A reader that has gone (`convposecnn eval … | head`) is not a failure of the command: the
/// rest of the output is dropped.
pub(crate) fn print(text: &dyn std::fmt::Display) -> anyhow::Result<()> {
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::new(e).context("writing to stdout"))
        }
        _ => Ok(()),
    }
}

/// Prints log records of level warn and above as `warning: …` lines on stderr.
///
/// The one `error:` line is reserved for the command's failure; a library reports at most
/// something it worked around, which is a warning whatever its log level.
struct StderrWarnings;

impl log::Log for StderrWarnings {
    fn enabled(&self, metadata: &log::Metadata<'_>) -> bool {
        metadata.level() <= log::Level::Warn
    }

    fn log(&self, record: &log::Record<'_>) {
        if self.enabled(record.metadata()) {
            // A failed write to stderr has nowhere else to go.
            let _ = writeln!(std::io::stderr(), "warning: {}", record.args());
        }
    }

    fn flush(&self) {}
}

/// Installs the warning printer; the first call wins.
pub(crate) fn init_logging() {
    static LOGGER: StderrWarnings = StderrWarnings;
    if log::set_logger(&LOGGER).is_ok() {
        log::set_max_level(log::LevelFilter::Warn);
    }
}
