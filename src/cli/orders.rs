//! `cyclomon orders`: the characteristic orders of a drive, in orders and in Hz.

use std::path::PathBuf;

use cyclomon::drive::orders::{CharacteristicOrder, OrderOptions};
use cyclomon::drive::{DriveGeometry, FaultKinematics, RollerDefect};
use cyclomon::error::CliError;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Drive description (TOML); default: the embedded FCA 25 G29 of the paper's Table 1.
    #[arg(long, value_name = "FILE")]
    drive: Option<PathBuf>,
    /// Input-shaft speed [Hz] at which to give the frequencies.
    #[arg(
        long,
        value_name = "HZ",
        default_value_t = 4.0,
        allow_negative_numbers = true,
        value_parser = super::flags::finite()
    )]
    speed: f64,
    /// Fault kinematics: `kinematic` (corrected, default) or `paper` (Eq. 7, 8, 10 as printed).
    #[arg(long, default_value = "kinematic")]
    kinematics: FaultKinematics,
    /// Discs a housing-pin fault spans (1 to Z_D).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        default_value_t = 1,
        value_parser = super::flags::int::<u32>(1, 1_000)
    )]
    pin_discs: u32,
    /// Discs an output-roller fault spans (1 to Z_D).
    #[arg(
        long,
        allow_negative_numbers = true,
        value_name = "N",
        default_value_t = 1,
        value_parser = super::flags::int::<u32>(1, 1_000)
    )]
    roller_discs: u32,
    /// The output-roller defect sits on a free sleeve (order × (1 + e/r_r)).
    #[arg(long)]
    free_sleeve: bool,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Result<(), CliError> {
    let drive = match &args.drive {
        Some(p) => cyclomon::io::read_drive(p)?,
        None => DriveGeometry::fca25g29(),
    };
    if !(args.speed.is_finite() && args.speed != 0.0) {
        return Err(CliError::usage(format!(
            "--speed {}: must be a finite, non-zero speed in Hz",
            args.speed
        )));
    }
    for (flag, n) in [
        ("--pin-discs", args.pin_discs),
        ("--roller-discs", args.roller_discs),
    ] {
        if n < 1 || n > drive.discs {
            return Err(CliError::usage(format!(
                "{flag} {n}: allowed 1 to {}",
                drive.discs
            )));
        }
    }
    let opts = OrderOptions {
        kinematics: args.kinematics,
        roller_defect: if args.free_sleeve {
            RollerDefect::FreeSleeve
        } else {
            RollerDefect::Fixed
        },
        pin_fault_discs: args.pin_discs,
        roller_fault_discs: args.roller_discs,
    };
    let orders = drive.characteristic_orders(&opts);
    if args.json {
        let rows: Vec<serde_json::Value> = orders
            .iter()
            .map(|o: &CharacteristicOrder| {
                serde_json::json!({"name": o.name, "family": o.family, "order": o.order,
                    "hz": o.order * args.speed.abs(), "suspect": o.suspect})
            })
            .collect();
        let out = serde_json::json!({
            "drive": drive.name,
            "reduction_ratio": drive.reduction_ratio(),
            "speed_ratio": drive.speed_ratio(),
            "speed_hz": args.speed,
            "orders": rows,
        });
        super::emit(&format!("{out:#}\n"))?;
    } else {
        use std::fmt::Write as _;
        let mut text = String::new();
        let _ = writeln!(
            text,
            "{}: reduction ratio i = {} (output/input = {:.6}), at {} Hz input",
            drive.name,
            drive.reduction_ratio(),
            drive.speed_ratio(),
            args.speed
        );
        let _ = writeln!(
            text,
            "{:<14} {:<14} {:>12} {:>12}",
            "indicator", "family", "order", "Hz"
        );
        for o in &orders {
            let _ = writeln!(
                text,
                "{:<14} {:<14} {:>12.6} {:>12.4}",
                o.name,
                o.family,
                o.order,
                o.order * args.speed.abs()
            );
        }
        // Through emit: a closed pipe (`| head`, `| true`) ends quietly.
        super::emit(&text)?;
    }
    Ok(())
}
