//! Logging set-up with `tracing`: human-readable lines on stderr, or JSON lines
//! (`logging.json = true` or `--log-json`). Log calls put their fields first
//! (`info!(machine, stream, "Batch rejected.")`). `RUST_LOG`, when set, overrides the
//! configured filter. Colours only when stderr is a terminal (journald gets plain text).

use tracing_subscriber::EnvFilter;

/// Installs the global subscriber once; later calls (tests, `demo` inside a process that
/// already logs) are ignored.
pub fn init(level: &str, json: bool) {
    let filter = EnvFilter::try_from_default_env()
        .or_else(|_| EnvFilter::try_new(level))
        .unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr);
    let _ = if json {
        builder.json().try_init()
    } else {
        builder.try_init()
    };
}
