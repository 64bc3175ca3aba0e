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

/// Keeps memory that the update frees for its next minibatch instead of returning it to the system:
/// glibc's allocator maps every block above its threshold (128 KiB at first) afresh and unmaps it
/// on free, and trims the heap's top, so the update's activations of a few MiB each were
/// page-faulted in again at every minibatch (about a tenth of the update's time in the kernel at
/// 8192-step batches; docs/BENCHMARKS.md). Blocks up to 32 MiB (glibc's largest threshold) come
/// from the heap, which keeps up to 512 MiB free at its top. Environment variables
/// (`MALLOC_MMAP_THRESHOLD_`, ...) set before the start still win. Call it first thing in `main`.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let set = |name: &str| std::env::var_os(name).is_some();
        // Sound: mallopt only changes the allocator's parameters, before any other thread runs.
        unsafe {
            if !set("MALLOC_MMAP_THRESHOLD_") {
                libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
            }
            if !set("MALLOC_TRIM_THRESHOLD_") {
                libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
            }
            if !set("MALLOC_TOP_PAD_") {
                libc::mallopt(libc::M_TOP_PAD, 64 << 20);
            }
        }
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
