//! Drive geometry (paper Table 1, Eq. 1–3, 23–25; model-spec §1).
//!
//! The cycloidal drive is an epicyclic train: the crank (input shaft) is the
//! carrier, each disc a planet, the housing pins the fixed ring. Willis's formula
//! with the ring fixed gives `ω_disc/ω_crank = 1 − Z_HP/Z_L = −1/i`, with the
//! **reduction ratio** `i = Z_L/(Z_HP − Z_L)` (29 for the FCA 25 of Table 1). The
//! output turns against the input.
//!
//! Table 1 gives the tooth counts and the eccentricity only. The pin-circle and
//! roller-circle radii and the pin and roller radii are *assumptions* of ours
//! (model-spec §1), documented in `configs/drives/fca25g29.toml`; every one of
//! them is a parameter.

use serde::Deserialize;
use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use super::efficiency::{EfficiencyParams, RawEfficiency};
use crate::error::{Classify, ExitCode};

/// The drive file shipped with cyclomon (Table 1 of the paper plus our assumptions).
pub const FCA25G29_TOML: &str = include_str!("../../configs/drives/fca25g29.toml");

/// Errors from reading or validating a drive file.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    #[error("{path}: cannot read the drive file: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: key `{key}` = {value}: {allowed}")]
    Invalid {
        path: PathBuf,
        key: &'static str,
        value: String,
        allowed: String,
    },
}

/// A drive file given on the command line (`--drive`) is input data: unreadable or bad,
/// exit 65. The drive of a configured machine is a configuration value instead: the
/// configuration reports it under `machines.ID.drive` (exit 64).
impl Classify for DriveError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::DataErr
    }
}

/// The drive file as written (serde). Validated into [`DriveGeometry`].
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDrive {
    name: String,
    discs: u32,
    lobes: u32,
    pins: u32,
    rollers: u32,
    eccentricity_m: f64,
    pin_circle_radius_m: f64,
    roller_circle_radius_m: f64,
    pin_radius_m: f64,
    roller_radius_m: f64,
    /// Optional friction coefficients (see `drive::efficiency`).
    efficiency: Option<RawEfficiency>,
}

/// Geometry of a cycloidal drive. Lengths in metres.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveGeometry {
    /// A short name for reports.
    pub name: String,
    /// Number of discs Z_D (equally phased: disc l's crank leads by (l−1)·2π/Z_D).
    pub discs: u32,
    /// Number of disc lobes Z_L.
    pub lobes: u32,
    /// Number of housing pins Z_HP (> Z_L).
    pub pins: u32,
    /// Number of output rollers Z_OR.
    pub rollers: u32,
    /// Crank eccentricity e.
    pub eccentricity_m: f64,
    /// Pin-circle radius h: housing centre O to pin centre (assumption, not in the paper).
    pub pin_circle_radius_m: f64,
    /// Roller-circle radius r_OR (assumption).
    pub roller_circle_radius_m: f64,
    /// Housing-pin radius r_p (assumption).
    pub pin_radius_m: f64,
    /// Output-roller (sleeve) radius r_r (assumption).
    pub roller_radius_m: f64,
    /// Friction coefficients for the efficiency (the file's optional `[efficiency]`
    /// table; defaults in `drive::efficiency`).
    pub efficiency: EfficiencyParams,
}

impl DriveGeometry {
    /// The FCA 25 of the paper's Table 1 with our documented assumptions.
    pub fn fca25g29() -> Self {
        Self::from_toml_str(FCA25G29_TOML, Path::new("configs/drives/fca25g29.toml"))
            .expect("the embedded drive file is valid")
    }

    /// Parses and validates a drive description; `path` names it in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, DriveError> {
        let raw: RawDrive = toml::from_str(text).map_err(|e| DriveError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let g = DriveGeometry {
            name: raw.name,
            discs: raw.discs,
            lobes: raw.lobes,
            pins: raw.pins,
            rollers: raw.rollers,
            eccentricity_m: raw.eccentricity_m,
            pin_circle_radius_m: raw.pin_circle_radius_m,
            roller_circle_radius_m: raw.roller_circle_radius_m,
            pin_radius_m: raw.pin_radius_m,
            roller_radius_m: raw.roller_radius_m,
            efficiency: raw
                .efficiency
                .unwrap_or_default()
                .resolve(raw.roller_radius_m, raw.pin_radius_m),
        };
        g.validate(path)?;
        Ok(g)
    }

    fn validate(&self, path: &Path) -> Result<(), DriveError> {
        let bad = |key: &'static str, value: String, allowed: String| DriveError::Invalid {
            path: path.to_owned(),
            key,
            value,
            allowed,
        };
        let positive = |key: &'static str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(bad(
                    key,
                    v.to_string(),
                    "must be a finite length > 0".into(),
                ))
            }
        };
        if !(1..=16).contains(&self.discs) {
            return Err(bad(
                "discs",
                self.discs.to_string(),
                "allowed: 1 to 16".into(),
            ));
        }
        if self.lobes < 3 {
            return Err(bad("lobes", self.lobes.to_string(), "allowed: ≥ 3".into()));
        }
        if self.pins <= self.lobes {
            return Err(bad(
                "pins",
                self.pins.to_string(),
                format!("must exceed `lobes` = {} (Z_HP > Z_L)", self.lobes),
            ));
        }
        if self.rollers < 2 {
            return Err(bad(
                "rollers",
                self.rollers.to_string(),
                "allowed: ≥ 2".into(),
            ));
        }
        positive("eccentricity_m", self.eccentricity_m)?;
        positive("pin_circle_radius_m", self.pin_circle_radius_m)?;
        positive("roller_circle_radius_m", self.roller_circle_radius_m)?;
        positive("pin_radius_m", self.pin_radius_m)?;
        positive("roller_radius_m", self.roller_radius_m)?;
        if self.ring_pitch_radius_m() >= self.pin_circle_radius_m {
            return Err(bad(
                "pin_circle_radius_m",
                self.pin_circle_radius_m.to_string(),
                format!(
                    "must exceed the ring pitch radius e·Z_HP/(Z_HP−Z_L) = {} m",
                    self.ring_pitch_radius_m()
                ),
            ));
        }
        if self.roller_circle_radius_m + self.roller_radius_m >= self.pin_circle_radius_m {
            return Err(bad(
                "roller_circle_radius_m",
                self.roller_circle_radius_m.to_string(),
                "rollers must fit inside the pin circle (r_OR + r_r < h)".into(),
            ));
        }
        self.efficiency
            .validate()
            .map_err(|c| bad(c.key, c.value.to_string(), c.allowed.into()))?;
        Ok(())
    }

    /// Tooth difference d = Z_HP − Z_L.
    pub fn tooth_difference(&self) -> u32 {
        self.pins - self.lobes
    }

    /// Reduction ratio i = Z_L/(Z_HP − Z_L) (Table 1's "29"): input turns per output turn.
    pub fn reduction_ratio(&self) -> f64 {
        f64::from(self.lobes) / f64::from(self.tooth_difference())
    }

    /// Signed speed ratio ω_out/ω_in = 1 − Z_HP/Z_L = −1/i (Eq. 3): the output turns
    /// against the input.
    pub fn speed_ratio(&self) -> f64 {
        -1.0 / self.reduction_ratio()
    }

    /// Module m = 2e/d (Eq. 24).
    pub fn module_m(&self) -> f64 {
        2.0 * self.eccentricity_m / f64::from(self.tooth_difference())
    }

    /// Ring pitch radius r_C = e·Z_HP/d, from the housing centre O: the distance of
    /// the disc's instantaneous centre C1 from O (model-spec §1, §8.10).
    pub fn ring_pitch_radius_m(&self) -> f64 {
        self.eccentricity_m * f64::from(self.pins) / f64::from(self.tooth_difference())
    }

    /// Disc pitch radius B1C1 = e·Z_L/d, from the disc centre B1 (Eq. 25).
    pub fn disc_pitch_radius_m(&self) -> f64 {
        self.eccentricity_m * f64::from(self.lobes) / f64::from(self.tooth_difference())
    }

    /// Crank phase of disc `l` (0-based): l·2π/Z_D.
    pub fn disc_phase_rad(&self, disc: u32) -> f64 {
        2.0 * PI * f64::from(disc) / f64::from(self.discs)
    }

    /// Angular pitch of the housing pins, 2π/Z_HP.
    pub fn pin_pitch_rad(&self) -> f64 {
        2.0 * PI / f64::from(self.pins)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table1_ratios() {
        let g = DriveGeometry::fca25g29();
        assert_eq!(g.tooth_difference(), 2);
        assert!((g.reduction_ratio() - 29.0).abs() < 1e-15);
        assert!((g.speed_ratio() + 1.0 / 29.0).abs() < 1e-15);
        assert!((g.module_m() - 1e-3).abs() < 1e-15);
        assert!((g.ring_pitch_radius_m() - 0.030).abs() < 1e-15);
        assert!((g.disc_pitch_radius_m() - 0.029).abs() < 1e-15);
    }

    #[test]
    fn rejects_pins_not_above_lobes() {
        let text = FCA25G29_TOML.replace("pins = 60", "pins = 58");
        let err = DriveGeometry::from_toml_str(&text, Path::new("x.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("x.toml") && msg.contains("`pins`") && msg.contains("Z_HP > Z_L"),
            "{msg}"
        );
        assert_eq!(err.exit_code(), ExitCode::DataErr);
    }

    #[test]
    fn rejects_unknown_key() {
        let text = format!("{FCA25G29_TOML}\nteeth = 3\n");
        let msg = DriveGeometry::from_toml_str(&text, Path::new("y.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("y.toml") && msg.contains("teeth"), "{msg}");
    }

    #[test]
    fn rejects_nonpositive_length() {
        let text = FCA25G29_TOML.replace("eccentricity_m = 1.0e-3", "eccentricity_m = -1.0");
        let msg = DriveGeometry::from_toml_str(&text, Path::new("z.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("eccentricity_m") && msg.contains("> 0"),
            "{msg}"
        );
    }

    /// The shipped file with its `[efficiency]` table uncommented.
    fn with_efficiency_table(extra: &str) -> String {
        let (head, tail) = FCA25G29_TOML.split_once("# [efficiency]").unwrap();
        let table: String = tail
            .lines()
            .filter(|l| !l.starts_with("# #"))
            .map(|l| format!("{}\n", l.trim_start_matches("# ")))
            .collect();
        format!("{head}[efficiency]{table}{extra}")
    }

    #[test]
    fn efficiency_table_documented_defaults_match_the_code() {
        let text = with_efficiency_table("");
        let g = DriveGeometry::from_toml_str(&text, Path::new("e.toml")).unwrap();
        assert_eq!(g, DriveGeometry::fca25g29());
        assert_eq!(g.efficiency, EfficiencyParams::default());
        let text = with_efficiency_table("").replace("psi = \"paper\"", "psi = \"kinematic\"");
        let g = DriveGeometry::from_toml_str(&text, Path::new("e.toml")).unwrap();
        assert_eq!(
            g.efficiency.psi,
            super::super::efficiency::PsiChoice::Kinematic
        );
    }

    #[test]
    fn efficiency_defaults_follow_the_radii() {
        let text = FCA25G29_TOML.replace("pin_radius_m = 2.5e-3", "pin_radius_m = 3.0e-3");
        let g = DriveGeometry::from_toml_str(&text, Path::new("e.toml")).unwrap();
        assert_eq!(g.efficiency.gamma5_m, 3.0e-3);
        assert_eq!(g.efficiency.gamma4_m, 5.0e-3);
    }

    #[test]
    fn efficiency_table_rejects_unknown_and_out_of_range_keys() {
        let text = with_efficiency_table("f_s3 = 0.1\n");
        let msg = DriveGeometry::from_toml_str(&text, Path::new("u.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("u.toml") && msg.contains("f_s3"), "{msg}");
        let text = with_efficiency_table("").replace("f_s1 = 0.01", "f_s1 = 1.5");
        let err = DriveGeometry::from_toml_str(&text, Path::new("r.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("r.toml") && msg.contains("efficiency.f_s1") && msg.contains("0 to 1"),
            "{msg}"
        );
        assert_eq!(err.exit_code(), ExitCode::DataErr);
    }
}
