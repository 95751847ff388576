//! The signal loop shared by `run` and `demo`: SIGINT/SIGTERM → graceful stop,
//! SIGHUP → reload from the configuration file.

use std::path::Path;
use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::service::config;
use cyclomon::service::daemon::Daemon;
use tokio::signal::unix::{SignalKind, signal};

/// Waits for SIGINT / SIGTERM (then stops within `grace`) or for `done`; SIGHUP reloads
/// `config_path` (without a file: the defaults and the environment again).
pub async fn serve_until(
    mut daemon: Daemon,
    config_path: Option<&Path>,
    grace: Duration,
    done: impl Future<Output = ()>,
) -> Result<(), CliError> {
    let mut term = signal(SignalKind::terminate())
        .map_err(|e| CliError::runtime(format!("cannot watch SIGTERM: {e}")))?;
    let mut hup = signal(SignalKind::hangup())
        .map_err(|e| CliError::runtime(format!("cannot watch SIGHUP: {e}")))?;
    tokio::pin!(done);
    loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {
                tracing::info!("SIGINT: stopping.");
                break;
            }
            _ = term.recv() => {
                tracing::info!("SIGTERM: stopping.");
                break;
            }
            _ = hup.recv() => {
                match config::load(config_path) {
                    Ok(s) => match daemon.reload(s) {
                        Ok(ignored) if ignored.is_empty() => {
                            tracing::info!("SIGHUP: configuration reloaded.");
                        }
                        Ok(ignored) => tracing::warn!(
                            not_applied = ?ignored,
                            "SIGHUP: configuration reloaded; these parts need a restart and were not applied."
                        ),
                        Err(e) => tracing::error!(error = %e, "SIGHUP: new configuration refused; the old one stays."),
                    },
                    Err(e) => tracing::error!(error = %e, "SIGHUP: new configuration refused; the old one stays."),
                }
            }
            () = &mut done => break,
        }
    }
    if !daemon.shutdown(grace).await {
        return Err(CliError::runtime(format!(
            "did not stop within the grace time of {:.1} s",
            grace.as_secs_f64()
        )));
    }
    Ok(())
}

/// [`serve_until`] without an end of its own.
pub async fn serve(daemon: Daemon, config_path: Option<&Path>, grace: Duration) -> Result<(), CliError> {
    serve_until(daemon, config_path, grace, std::future::pending()).await
}
