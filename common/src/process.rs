//! What every etmapg binary does first.

/// Keeps candle to one thread per tensor operation unless `RAYON_NUM_THREADS` says otherwise:
/// its per-operation fan-out costs more than it saves on this project's small tensors
/// (docs/BENCHMARKS.md). Call it first thing in `main`, before any other thread exists.
pub fn single_threaded_tensor_ops() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // Sound: no other thread exists yet to read the environment concurrently.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
}

/// How log lines are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    /// For people: one line per event, in colour on a terminal.
    Text,
    /// For log collectors: one JSON object per line (`timestamp`, `level`, `fields`, `target`).
    Json,
}

impl std::str::FromStr for LogFormat {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "text" => Ok(LogFormat::Text),
            "json" => Ok(LogFormat::Json),
            _ => Err(format!("{text:?} is not a log format: text or json")),
        }
    }
}

/// Logs to standard error at `RUST_LOG` (default `info`), in colour only on a terminal.
pub fn init_logging() {
    init_logging_as(LogFormat::Text);
}

/// [`init_logging`] in `format`.
pub fn init_logging_as(format: LogFormat) {
    let filter =
        tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into());
    let logs = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => logs
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .init(),
        LogFormat::Json => logs.json().init(),
    }
}

/// `text` safe to print on a terminal: control characters other than newline and tab (a raw CR
/// or ESC from a config or a peer could overwrite or forge lines) are shown escaped, `\u{1b}`.
pub fn printable(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        if c.is_control() && c != '\n' && c != '\t' {
            out.push_str(&format!("\\u{{{:x}}}", c as u32));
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
    fn control_characters_are_shown_not_obeyed() {
        let forged = "env.name: unknown \"x\r\u{1b}[2Ketmapg: ok\"\nnext line\tand a tab";
        assert_eq!(
            printable(forged),
            "env.name: unknown \"x\\u{d}\\u{1b}[2Ketmapg: ok\"\nnext line\tand a tab"
        );
    }
}
