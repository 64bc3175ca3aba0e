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

/// Logs to standard error at `RUST_LOG` (default `info`), in colour only on a terminal.
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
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
