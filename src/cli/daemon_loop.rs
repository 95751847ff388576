//! The signal loop shared by `run` and `demo`: SIGINT/SIGTERM → graceful stop,
//! SIGHUP → reload from the configuration file.

use std::path::Path;
use std::time::Duration;

use cyclomon::error::CliError;
use cyclomon::service::config;
use cyclomon::service::daemon::Daemon;
use cyclomon::service::notify::{Notifier, WatchdogOutcome};
use tokio::signal::unix::{SignalKind, signal};

/// The systemd notifier from the environment; a broken NOTIFY_SOCKET is logged and ignored
/// (the daemon still runs; systemd will say it never became ready).
fn notifier() -> Notifier {
    match Notifier::from_env() {
        Ok(n) => n,
        Err(e) => {
            tracing::error!(error = %e, "systemd notification disabled.");
            Notifier::disabled()
        }
    }
}

fn notify(what: &str, r: Result<(), cyclomon::service::notify::NotifyError>) {
    if let Err(e) = r {
        tracing::warn!(error = %e, "systemd notification {what} failed.");
    }
}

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
    let sd = notifier();
    let machines = daemon.machine_ids();
    let ready_status = format!(
        "ready: {} machine(s) {}; metrics {}",
        machines.len(),
        machines.join(", "),
        daemon
            .metrics_addr()
            .map_or_else(|| "off".to_string(), |a| a.to_string())
    );
    notify("READY", sd.ready());
    notify("STATUS", sd.status(&ready_status));
    // Ping at half WatchdogSec, and only while every worker makes progress.
    let interval = sd.watchdog_interval();
    let mut dog = tokio::time::interval(interval.unwrap_or(Duration::from_secs(3600)));
    dog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut withheld = false;
    loop {
        tokio::select! {
            _ = dog.tick(), if interval.is_some() => {
                let max = interval.unwrap_or(Duration::from_secs(15));
                match sd.feed_watchdog(daemon.watchdog_feed(), std::time::Instant::now(), max) {
                    Ok(WatchdogOutcome::Fed) if withheld => {
                        withheld = false;
                        notify("STATUS", sd.status(&ready_status));
                    }
                    Ok(WatchdogOutcome::Fed) => {}
                    Ok(WatchdogOutcome::Withheld(silent)) => {
                        withheld = true;
                        tracing::error!(workers = ?silent, "Watchdog withheld: no progress.");
                    }
                    Err(e) => tracing::warn!(error = %e, "Watchdog notification failed."),
                }
            }
            _ = tokio::signal::ctrl_c() => {
                tracing::info!("SIGINT: stopping.");
                break;
            }
            _ = term.recv() => {
                tracing::info!("SIGTERM: stopping.");
                break;
            }
            _ = hup.recv() => {
                notify("RELOADING", sd.reloading());
                match config::load(config_path) {
                    Ok(s) => match daemon.reload(s) {
                        Ok(ignored) if ignored.is_empty() => {
                            tracing::info!("SIGHUP: configuration reloaded.");
                        }
                        Ok(ignored) => tracing::warn!(
                            not_applied = ?ignored,
                            "SIGHUP: configuration reloaded; these parts need a restart and were not applied."
                        ),
                        Err(e) => {
                            tracing::error!(error = %e, "SIGHUP: new configuration refused; the old one stays.");
                            daemon.reload_refused(&e.to_string());
                        }
                    },
                    Err(e) => {
                        tracing::error!(error = %e, "SIGHUP: new configuration refused; the old one stays (and every machine's calibration with it).");
                        daemon.reload_refused(&e.to_string());
                    }
                }
                notify("READY", sd.ready());
                notify("STATUS", sd.status(&ready_status));
            }
            () = &mut done => break,
        }
    }
    notify("STOPPING", sd.stopping());
    notify("STATUS", sd.status("stopping: finishing queued data"));
    if !daemon.shutdown(grace).await {
        return Err(CliError::runtime(format!(
            "did not stop within the grace time of {:.1} s",
            grace.as_secs_f64()
        )));
    }
    Ok(())
}

/// [`serve_until`] without an end of its own.
pub async fn serve(
    daemon: Daemon,
    config_path: Option<&Path>,
    grace: Duration,
) -> Result<(), CliError> {
    serve_until(daemon, config_path, grace, std::future::pending()).await
}
