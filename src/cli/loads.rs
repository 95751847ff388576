//! `cyclomon loads`: the internal loads of every disc at one crank angle (paper §3.2,
//! Figures 6 and 7) and the efficiency of the drive (§3.3).
//!
//! Disc numbers are 1-based here, as in the paper (the library's are 0-based). Pin and
//! roller indices are 0-based: pin k sits at k·360°/Z_HP in the housing, roller j at
//! j·360°/Z_OR − φ/i. Angles on the command line and in the output are in degrees.

use std::path::PathBuf;

use cyclomon::drive::DriveGeometry;
use cyclomon::drive::efficiency::{DEFAULT_STEPS, Efficiency, PsiChoice, efficiency};
use cyclomon::drive::loads::{
    DiscLoads, LoadForm, drive_loads, eccentricity_angle_rad, pin_totals_n, roller_totals_n,
};
use cyclomon::error::CliError;
use cyclomon::io::plot::{Chart, SeriesStyle, write_panels};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Input torque M_in [N·m] (negative: the drive is loaded the other way).
    #[arg(
        long,
        value_name = "NM",
        allow_hyphen_values = true,
        value_parser = super::flags::finite()
    )]
    torque: f64,
    /// Drive description (TOML); default: the embedded FCA 25 G29 of the paper's Table 1.
    #[arg(long, value_name = "FILE")]
    drive: Option<PathBuf>,
    /// Crank (input-shaft) angle φ [deg]: disc 1's eccentricity points at φ.
    #[arg(
        long,
        value_name = "DEG",
        default_value_t = 0.0,
        allow_hyphen_values = true,
        value_parser = super::flags::finite()
    )]
    crank_deg: f64,
    /// Load equations: `corrected` (default) or `paper` (Eq. 29–32 as printed).
    #[arg(long, default_value = "corrected")]
    form: LoadForm,
    /// Rotation ratios ψ1, ψ2, ψ4 of the efficiency: `paper` (ψ = i) or `kinematic`;
    /// default: the drive file's `[efficiency] psi`.
    #[arg(long)]
    psi: Option<PsiChoice>,
    /// Print JSON instead of tables.
    #[arg(long)]
    json: bool,
    /// Write a PNG: pin forces against pin angle and roller forces against roller
    /// index, one series per disc.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<(), CliError> {
    let mut drive = match &args.drive {
        Some(p) => cyclomon::io::read_drive(p)?,
        None => DriveGeometry::fca25g29(),
    };
    if let Some(psi) = args.psi {
        drive.efficiency.psi = psi;
    }
    let crank_rad = args.crank_deg.to_radians();
    let loads = drive_loads(&drive, args.torque, crank_rad, args.form);
    let eff = efficiency(&drive, &drive.efficiency, args.form, DEFAULT_STEPS);

    if let Some(path) = &args.plot {
        plot(path, &drive, &args, &loads)?;
    }
    if args.json {
        super::emit(&format!(
            "{:#}\n",
            to_json(&drive, &args, crank_rad, &loads, &eff)
        ))
    } else {
        super::emit(&render_tables(&drive, &args, crank_rad, &loads, &eff))
    }
}

/// `println!` into a `String`.
macro_rules! outln {
    ($out:expr) => {
        $out.push('\n')
    };
    ($out:expr, $($arg:tt)*) => {{
        $out.push_str(&format!($($arg)*));
        $out.push('\n');
    }};
}

/// θ of a pin relative to the disc's eccentricity, in (−180°, 180°].
fn theta_deg(angle_rad: f64, ecc_rad: f64) -> f64 {
    let d = (angle_rad - ecc_rad).to_degrees().rem_euclid(360.0);
    if d > 180.0 { d - 360.0 } else { d }
}

fn to_json(
    g: &DriveGeometry,
    args: &Args,
    crank_rad: f64,
    loads: &[DiscLoads],
    eff: &Efficiency,
) -> serde_json::Value {
    let discs: Vec<serde_json::Value> = loads
        .iter()
        .map(|d| {
            let ecc = eccentricity_angle_rad(g, crank_rad, d.disc);
            let pins: Vec<serde_json::Value> = d
                .pins
                .iter()
                .map(|p| {
                    serde_json::json!({
                        "index": p.index,
                        "angle_deg": p.angle_rad.to_degrees(),
                        "theta_deg": theta_deg(p.angle_rad, ecc),
                        "alpha_deg": p.alpha_rad.to_degrees(),
                        "force_n": p.force_n,
                    })
                })
                .collect();
            let rollers: Vec<serde_json::Value> = d
                .rollers
                .iter()
                .map(|r| serde_json::json!({"index": r.index, "arm_m": r.arm_m, "force_n": r.force_n}))
                .collect();
            serde_json::json!({
                "disc": d.disc + 1,
                "eccentricity_deg": ecc.to_degrees().rem_euclid(360.0),
                "loaded_pins": d.loaded_pins(),
                "pin_force_sum_n": d.pin_force_sum_n(),
                "max_pin_force_n": d.max_pin_force_n(),
                "loaded_rollers": d.loaded_rollers(),
                "roller_force_sum_n": d.roller_force_sum_n(),
                "max_roller_force_n": d.max_roller_force_n(),
                "input_torque_nm": d.pin_input_torque_nm(g),
                "output_torque_nm": d.roller_output_torque_nm(),
                "pins": pins,
                "rollers": rollers,
                "crank": {
                    "x_n": d.crank.x_n,
                    "y_n": d.crank.y_n,
                    "force_n": d.crank.force_n,
                    "angle_deg": d.crank.angle_rad.to_degrees(),
                },
            })
        })
        .collect();
    let pin_totals = pin_totals_n(loads);
    let roller_totals = roller_totals_n(loads);
    let e = &eff.losses;
    serde_json::json!({
        "drive": g.name,
        "torque_nm": args.torque,
        "crank_deg": args.crank_deg,
        "form": args.form.as_str(),
        "discs": discs,
        "totals": {
            "loaded_pins": pin_totals.iter().filter(|&&p| p > 0.0).count(),
            "pin_force_sum_n": pin_totals.iter().sum::<f64>(),
            "pins_n": pin_totals,
            "rollers_n": roller_totals,
        },
        "efficiency": {
            "overall": eff.overall,
            "instantaneous_min": eff.instantaneous_min,
            "instantaneous_max": eff.instantaneous_max,
            "losses": {"w1": e.w1, "w2": e.w2, "w3": e.w3, "w4": e.w4, "w5": e.w5},
            "psi": g.efficiency.psi.as_str(),
            "crank_steps": DEFAULT_STEPS,
        },
    })
}

fn render_tables(
    g: &DriveGeometry,
    args: &Args,
    crank_rad: f64,
    loads: &[DiscLoads],
    eff: &Efficiency,
) -> String {
    let mut out = String::new();
    let form = match args.form {
        LoadForm::Corrected => "corrected Eq. 29-32",
        LoadForm::Paper => "Eq. 29-32 as printed",
    };
    outln!(
        out,
        "{}: M_in = {} N·m, crank angle φ = {}°, {} discs, loads from {form}",
        g.name,
        args.torque,
        args.crank_deg,
        g.discs
    );
    for d in loads {
        let ecc = eccentricity_angle_rad(g, crank_rad, d.disc);
        outln!(out);
        outln!(
            out,
            "Disc {} (eccentricity at {:.2}°): {} pins loaded, ΣP = {:.1} N, max P = {:.2} N; \
             crank reaction R = {:.1} N at β = {:.2}°",
            d.disc + 1,
            ecc.to_degrees().rem_euclid(360.0),
            d.loaded_pins(),
            d.pin_force_sum_n(),
            d.max_pin_force_n(),
            d.crank.force_n,
            d.crank.angle_rad.to_degrees()
        );
        outln!(
            out,
            "  {:>5} {:>10} {:>10} {:>10} {:>10}",
            "pin",
            "angle [°]",
            "θ [°]",
            "α [°]",
            "P [N]"
        );
        for p in d.pins.iter().filter(|p| p.force_n > 0.0) {
            outln!(
                out,
                "  {:>5} {:>10.2} {:>10.2} {:>10.2} {:>10.2}",
                p.index,
                p.angle_rad.to_degrees(),
                theta_deg(p.angle_rad, ecc),
                p.alpha_rad.to_degrees(),
                p.force_n
            );
        }
        outln!(
            out,
            "  {:>5} {:>10} {:>10}   ({} loaded, ΣQ·b = {:.3} N·m)",
            "roller",
            "arm [mm]",
            "Q [N]",
            d.loaded_rollers(),
            d.roller_output_torque_nm()
        );
        for r in &d.rollers {
            outln!(
                out,
                "  {:>5} {:>10.3} {:>10.2}",
                r.index,
                // No "-0.000" for an arm of −1e-18 m.
                if r.arm_m.abs() < 5e-7 {
                    0.0
                } else {
                    r.arm_m * 1e3
                },
                r.force_n
            );
        }
    }
    let pins = pin_totals_n(loads);
    outln!(out);
    outln!(
        out,
        "All discs: {} of {} pins loaded, ΣP = {:.1} N; per-roller totals [N]:",
        pins.iter().filter(|&&p| p > 0.0).count(),
        pins.len(),
        pins.iter().sum::<f64>()
    );
    let rollers: Vec<String> = roller_totals_n(loads)
        .iter()
        .map(|q| format!("{q:.1}"))
        .collect();
    outln!(out, "  {}", rollers.join(" "));
    let l = &eff.losses;
    outln!(out);
    outln!(
        out,
        "Efficiency (ψ {}, {} crank angles; independent of torque and speed): \
         η_o = {:.4}, η_i from {:.4} to {:.4}",
        g.efficiency.psi,
        DEFAULT_STEPS,
        eff.overall,
        eff.instantaneous_min,
        eff.instantaneous_max
    );
    outln!(
        out,
        "  losses [% of input]: W1 bearings {:.2}, W2 roller rolling {:.2}, W3 pin rolling {:.2}, \
         W4 roller sliding {:.2}, W5 pin sliding {:.2}",
        l.w1 * 100.0,
        l.w2 * 100.0,
        l.w3 * 100.0,
        l.w4 * 100.0,
        l.w5 * 100.0
    );
    out
}

fn plot(
    path: &std::path::Path,
    g: &DriveGeometry,
    args: &Args,
    loads: &[DiscLoads],
) -> Result<(), CliError> {
    let mut pins = Chart::new(
        "Housing-pin forces P (pin-lobe contacts)",
        "pin position in the housing [deg]",
        "pin force P [N]",
    );
    // One turn of pins, and room on the right for the legend.
    pins.x_range = Some((0.0, 420.0));
    let mut rollers = Chart::new(
        "Output-roller forces Q (roller-eyelet contacts)",
        "output roller index",
        "roller force Q [N]",
    );
    // Room on the right for the legend, clear of the last roller.
    rollers.x_range = Some((-0.5, f64::from(g.rollers) + 1.5));
    for d in loads {
        let label = format!("disc {}", d.disc + 1);
        pins = pins.series(
            label.clone(),
            d.pins.iter().map(|p| p.angle_rad.to_degrees()).collect(),
            d.pins.iter().map(|p| p.force_n).collect(),
            SeriesStyle::LinePoints,
        );
        rollers = rollers.series(
            label,
            d.rollers.iter().map(|r| f64::from(r.index)).collect(),
            d.rollers.iter().map(|r| r.force_n).collect(),
            SeriesStyle::LinePoints,
        );
    }
    if loads.len() > 1 {
        let totals = roller_totals_n(loads);
        rollers = rollers.series(
            "sum over discs",
            (0..totals.len()).map(|j| j as f64).collect(),
            totals,
            SeriesStyle::Line,
        );
    }
    let form = match args.form {
        LoadForm::Corrected => "corrected",
        LoadForm::Paper => "paper's print",
    };
    let title = format!(
        "{}: internal loads at M_in = {} N·m, crank angle {}° ({form})",
        g.name, args.torque, args.crank_deg
    );
    write_panels(path, &title, &[pins, rollers], (1200, 1100))?;
    Ok(())
}
