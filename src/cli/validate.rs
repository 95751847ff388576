//! `cyclomon validate --config FILE`: checks a daemon configuration (defaults ← FILE ←
//! `CYCLOMON__*` environment) and exits 0, or prints every problem with its key path and
//! the allowed values and exits 64. systemd runs it as `ExecStartPre=`.

use std::path::PathBuf;

use cyclomon::error::CliError;
use cyclomon::service::config;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The configuration file (TOML) to check; without it, the embedded defaults.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<(), CliError> {
    let settings = config::load(args.config.as_deref())?;
    let origin = args
        .config
        .as_ref()
        .map_or_else(|| "defaults".to_string(), |p| p.display().to_string());
    let machines: Vec<String> = settings
        .machines
        .iter()
        .map(|m| {
            let angle = match m.angle_source {
                config::AngleSource::Tacholess(t) => format!(
                    ", tacholess: order {} near {} Hz ± {} % on {}",
                    t.ref_order,
                    t.speed_hint_hz,
                    100.0 * t.tolerance,
                    m.accel_channels
                        .get(m.tacholess_channel)
                        .map_or("?", String::as_str)
                ),
                a => format!(", {}", a.name()),
            };
            format!(
                "{} ({} accel channel(s){angle})",
                m.id,
                m.accel_channels.len()
            )
        })
        .collect();
    super::emit(&format!(
        "{origin}: ok; prefix {}, {} machine(s): {}; metrics on {}\n",
        settings.zenoh.prefix,
        settings.machines.len(),
        machines.join(", "),
        settings.metrics.bind
    ))
}
