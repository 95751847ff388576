//! Scenario files: a simulation written down (`configs/scenarios/*.toml`, docs/reference.md §9).
//!
//! A scenario is read in two steps (STYLE.md §5): [`RawScenario`] mirrors the file
//! (serde, unknown keys are errors), [`Scenario::from_toml_str`] validates it into a
//! [`SimConfig`]. Every error names the file, the key and the allowed range, and is a
//! data error (exit code 65, like every bad file given on the command line). Files the scenario refers to (a speed-profile CSV, a drive
//! file) are resolved relative to the scenario's folder; the profile is read through a
//! callback, so this module does no I/O itself.
//!
//! Keys (all optional; the defaults are the paper's Table 2 without noise):
//!
//! ```toml
//! description = "…"
//! drive = "../drives/fca25g29.toml"  # default: the embedded FCA 25 G29
//! fs_hz = 20000.0                    # sample rate
//! samples = 400000                   # n  (or seconds = 20.0)
//! filter_samples = 400000            # n_s ≤ n (default n)
//! torque_nm = 9.0
//! families = ["rotation", "mesh"]    # healthy event families
//! weighting = "simplified"        # simplified (paper §4.1) | full (§3 loads per event)
//! timing = "first_after"             # first_after | nearest | linear | exact
//! kinematics = "kinematic"           # kinematic | paper
//! roller_defect = "fixed"            # fixed | free_sleeve
//! engine = "auto"                    # auto | fft | recursion
//! [profile]                          # kind = constant | ramp | points | csv | pattern | sine
//! kind = "constant"
//! speed_hz = 4.0
//! [sdof]
//! natural_hz = 140.0
//! damping_ratio = 5e-4
//! stiffness_n_per_m = 2e13
//! sign = "corrected"                 # corrected | paper (Eq. 16 as printed)
//! delta_term = false
//! [noise]
//! enabled = true                     # the switch: false means no noise whatever snr_db says
//! snr_db = 0.0
//! seed = 1
//! [friction]                         # optional: the torque streams (model::torque)
//! scale = 2.0                        # factor on every friction coefficient (1 healthy)
//! onset_s = 0.0                      # the rise starts here…
//! ramp_s = 0.0                       # …and takes this long (0: a step)
//! output_torque_nm = 228.3           # the load; default η_o·i·torque_nm
//! noise = 0.005                      # relative σ of the torque noise
//! seed = 1
//! [[faults]]
//! kind = "housing_pin"               # housing_pin | disc_lobe | output_roller
//! discs = 1
//! pin = 1                            # the damaged part: pin (housing_pin), lobe
//!                                    # (disc_lobe) or roller (output_roller), 1-based
//! severity = 1.0
//! onset_s = 0.0
//! ```

use serde::Deserialize;
use std::path::{Path, PathBuf};

use super::kernel::{KernelSign, Sdof};
use super::profile::{MotionProfile, PiecewiseLinear, ProfileError};
use super::simulator::{Engine, Families, FaultSpec, InvalidValue, SimConfig};
use super::skeleton::EventTiming;
use super::weights::LoadWeighting;
use crate::drive::{DriveGeometry, FaultKind, FaultKinematics, RollerDefect};
use crate::error::{Classify, ExitCode};

/// Errors of a scenario file.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: key `{key}` = {value}: {allowed}")]
    Invalid {
        path: PathBuf,
        key: String,
        value: String,
        allowed: String,
    },
    #[error("{path}: cannot read `{key}` file {file}: {source}")]
    Read {
        path: PathBuf,
        key: &'static str,
        file: PathBuf,
        source: std::io::Error,
    },
    #[error("{file} (the `profile.file` of {path}): {source}")]
    Profile {
        path: PathBuf,
        file: PathBuf,
        source: ProfileError,
    },
}

impl Classify for ScenarioError {
    fn exit_code(&self) -> ExitCode {
        ExitCode::DataErr
    }
}

/// The `[profile]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RawProfile {
    Constant {
        speed_hz: f64,
    },
    Ramp {
        from_hz: f64,
        to_hz: f64,
        #[serde(default)]
        start_s: f64,
        duration_s: f64,
    },
    /// `points = [[time_s, speed_hz], …]`, piecewise linear.
    Points {
        points: Vec<[f64; 2]>,
    },
    /// A CSV `time_s,speed_hz`, relative to the scenario's folder.
    Csv {
        file: PathBuf,
    },
    /// `points = [[phase, speed_hz], …]` over phase 0..1, repeated `patterns_per_rev` times a revolution.
    Pattern {
        points: Vec<[f64; 2]>,
        patterns_per_rev: f64,
    },
    Sine {
        mean_hz: f64,
        amplitude_hz: f64,
        frequency_hz: f64,
    },
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawSdof {
    pub natural_hz: Option<f64>,
    pub damping_ratio: Option<f64>,
    pub stiffness_n_per_m: Option<f64>,
    pub sign: Option<KernelSign>,
    pub delta_term: Option<bool>,
}

#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawNoise {
    pub enabled: Option<bool>,
    /// A number, or the string "inf".
    pub snr_db: Option<toml::Value>,
    pub seed: Option<i64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawFault {
    pub kind: FaultKind,
    pub discs: Option<i64>,
    /// The damaged pin, lobe or roller (1-based); only the key of the fault's kind.
    pub pin: Option<i64>,
    pub lobe: Option<i64>,
    pub roller: Option<i64>,
    pub severity: Option<f64>,
    pub onset_s: Option<f64>,
}

/// A scenario file as written.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawScenario {
    pub description: Option<String>,
    pub drive: Option<PathBuf>,
    pub fs_hz: Option<f64>,
    pub samples: Option<i64>,
    pub seconds: Option<f64>,
    pub filter_samples: Option<i64>,
    pub torque_nm: Option<f64>,
    pub families: Option<Vec<String>>,
    pub weighting: Option<LoadWeighting>,
    pub timing: Option<EventTiming>,
    pub kinematics: Option<FaultKinematics>,
    pub roller_defect: Option<RollerDefect>,
    pub engine: Option<Engine>,
    pub profile: Option<RawProfile>,
    pub sdof: Option<RawSdof>,
    pub noise: Option<RawNoise>,
    #[serde(default)]
    pub faults: Vec<RawFault>,
    pub friction: Option<super::torque::RawFriction>,
}

/// A validated scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct Scenario {
    pub description: String,
    /// The drive file, resolved against the scenario's folder (None: the embedded FCA 25).
    pub drive: Option<PathBuf>,
    pub config: SimConfig,
    /// The `[friction]` table: simulate the torque streams of a drive whose friction
    /// may rise (None: a constant input torque, as before).
    pub friction: Option<super::torque::FrictionSpec>,
}

/// Parses a `snr_db` value: a number or "inf" (no noise). `Err` holds the allowed range.
pub fn parse_snr_db(text: &str) -> Result<Option<f64>, String> {
    match text.trim() {
        "inf" | "+inf" | "infinity" => Ok(None),
        t => match t.parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            Ok(v) if v == f64::INFINITY => Ok(None),
            _ => Err("allowed: a number of dB, or `inf` for no noise".into()),
        },
    }
}

impl Scenario {
    /// Parses and validates a scenario. `path` names it in errors and anchors relative
    /// paths; `read` reads a file the scenario refers to; `drive` is the geometry to
    /// validate against (fault disc counts).
    pub fn from_toml_str(
        text: &str,
        path: &Path,
        drive: &DriveGeometry,
        read: &dyn Fn(&Path) -> std::io::Result<String>,
    ) -> Result<Self, ScenarioError> {
        let raw: RawScenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            path: path.to_owned(),
            message: e.to_string().trim_end().to_owned(),
        })?;
        let dir = path.parent().unwrap_or(Path::new(""));
        let invalid = |key: &str, value: String, allowed: String| ScenarioError::Invalid {
            path: path.to_owned(),
            key: key.to_owned(),
            value,
            allowed,
        };
        let mut cfg = SimConfig {
            snr_db: None,
            ..SimConfig::table2()
        };
        if let Some(v) = raw.fs_hz {
            cfg.fs_hz = v;
        }
        if !(cfg.fs_hz.is_finite() && cfg.fs_hz > 0.0) {
            return Err(invalid(
                "fs_hz",
                format!("{:?}", cfg.fs_hz),
                "allowed: a finite rate > 0 Hz".into(),
            ));
        }
        let max = super::simulator::MAX_SAMPLES;
        match (raw.samples, raw.seconds) {
            (Some(_), Some(_)) => {
                return Err(invalid(
                    "seconds",
                    "(with samples)".into(),
                    "give either `samples` or `seconds`, not both".into(),
                ));
            }
            (Some(n), None) => {
                if n < 1 || n as u64 > max {
                    return Err(invalid(
                        "samples",
                        format!("{:?}", n),
                        format!("allowed: 1 to {max}"),
                    ));
                }
                cfg.samples = n as u64;
            }
            (None, Some(s)) => {
                let n = (s * cfg.fs_hz).round();
                if !(s.is_finite() && n >= 1.0 && n <= max as f64) {
                    return Err(invalid(
                        "seconds",
                        format!("{:?}", s),
                        format!("allowed: 1/fs_hz to {max}/fs_hz s (1 to {max} samples)"),
                    ));
                }
                cfg.samples = n as u64;
            }
            (None, None) => {}
        }
        if let Some(ns) = raw.filter_samples {
            if ns < 1 || ns as u64 > cfg.samples {
                return Err(invalid(
                    "filter_samples",
                    format!("{:?}", ns),
                    format!("allowed: 1 to samples = {} (n_s ≤ n)", cfg.samples),
                ));
            }
            cfg.filter_samples = Some(ns as u64);
        }
        if let Some(v) = raw.torque_nm {
            cfg.torque_nm = v;
        }
        if let Some(fams) = &raw.families {
            let mut f = Families {
                rotation: false,
                mesh: false,
            };
            for name in fams {
                match name.as_str() {
                    "rotation" => f.rotation = true,
                    "mesh" => f.mesh = true,
                    other => {
                        return Err(invalid(
                            "families",
                            format!("\"{other}\""),
                            "allowed entries: \"rotation\", \"mesh\" (faults go in [[faults]])"
                                .into(),
                        ));
                    }
                }
            }
            cfg.families = f;
        }
        if let Some(v) = raw.weighting {
            cfg.weighting = v;
        }
        if let Some(v) = raw.timing {
            cfg.timing = v;
        }
        if let Some(v) = raw.kinematics {
            cfg.kinematics = v;
        }
        if let Some(v) = raw.roller_defect {
            cfg.roller_defect = v;
        }
        if let Some(v) = raw.engine {
            cfg.engine = v;
        }
        if let Some(p) = raw.profile {
            let profile_err = |e: ProfileError| invalid("profile", "…".into(), e.to_string());
            cfg.profile = match p {
                RawProfile::Constant { speed_hz } => MotionProfile::Constant { speed_hz },
                RawProfile::Ramp {
                    from_hz,
                    to_hz,
                    start_s,
                    duration_s,
                } => {
                    MotionProfile::ramp(from_hz, to_hz, start_s, duration_s).map_err(profile_err)?
                }
                RawProfile::Points { points } => {
                    let pts: Vec<(f64, f64)> = points.iter().map(|p| (p[0], p[1])).collect();
                    MotionProfile::Piecewise(PiecewiseLinear::new(&pts).map_err(profile_err)?)
                }
                RawProfile::Csv { file } => {
                    let full = dir.join(&file);
                    let text = read(&full).map_err(|source| ScenarioError::Read {
                        path: path.to_owned(),
                        key: "profile.file",
                        file: full.clone(),
                        source,
                    })?;
                    MotionProfile::Piecewise(PiecewiseLinear::from_csv_str(&text).map_err(
                        |source| ScenarioError::Profile {
                            path: path.to_owned(),
                            file: full.clone(),
                            source,
                        },
                    )?)
                }
                RawProfile::Pattern {
                    points,
                    patterns_per_rev,
                } => {
                    let pts: Vec<(f64, f64)> = points.iter().map(|p| (p[0], p[1])).collect();
                    MotionProfile::pattern(&pts, patterns_per_rev).map_err(profile_err)?
                }
                RawProfile::Sine {
                    mean_hz,
                    amplitude_hz,
                    frequency_hz,
                } => {
                    if !(frequency_hz.is_finite() && frequency_hz >= 0.0) {
                        return Err(invalid(
                            "profile.frequency_hz",
                            format!("{:?}", frequency_hz),
                            "allowed: a finite frequency ≥ 0 Hz".into(),
                        ));
                    }
                    MotionProfile::Sine {
                        mean_hz,
                        amplitude_hz,
                        frequency_hz,
                    }
                }
            };
        }
        let sd = raw.sdof.unwrap_or_default();
        cfg.sdof = Sdof {
            natural_hz: sd.natural_hz.unwrap_or(cfg.sdof.natural_hz),
            damping_ratio: sd.damping_ratio.unwrap_or(cfg.sdof.damping_ratio),
            stiffness_n_per_m: sd.stiffness_n_per_m.unwrap_or(cfg.sdof.stiffness_n_per_m),
            sign: sd.sign.unwrap_or(cfg.sdof.sign),
        };
        cfg.delta_term = sd.delta_term.unwrap_or(false);
        let noise = raw.noise.unwrap_or_default();
        let snr = match &noise.snr_db {
            None => None,
            Some(toml::Value::Float(v)) => parse_snr_db(&v.to_string())
                .map_err(|a| invalid("noise.snr_db", format!("{:?}", v), a))?,
            Some(toml::Value::Integer(v)) => Some(*v as f64),
            Some(toml::Value::String(s)) => {
                parse_snr_db(s).map_err(|a| invalid("noise.snr_db", format!("\"{s}\""), a))?
            }
            Some(other) => {
                return Err(invalid(
                    "noise.snr_db",
                    other.to_string(),
                    "allowed: a number of dB, or \"inf\" for no noise".into(),
                ));
            }
        };
        cfg.snr_db = if noise.enabled.unwrap_or(true) {
            snr
        } else {
            None
        };
        if let Some(seed) = noise.seed {
            if seed < 0 {
                return Err(invalid(
                    "noise.seed",
                    format!("{:?}", seed),
                    "allowed: 0 to 2^63−1".into(),
                ));
            }
            cfg.seed = seed as u64;
        }
        for (k, f) in raw.faults.iter().enumerate() {
            let discs = f.discs.unwrap_or(1);
            if discs < 1 || discs > i64::from(drive.discs) {
                return Err(invalid(
                    &format!("faults[{k}].discs"),
                    format!("{:?}", discs),
                    format!("allowed: 1 to Z_D = {}", drive.discs),
                ));
            }
            let key = FaultSpec::position_key(f.kind);
            let mut position = 1;
            for (name, v) in [("pin", f.pin), ("lobe", f.lobe), ("roller", f.roller)] {
                let Some(v) = v else { continue };
                let parts = drive.part_count(f.kind);
                if name != key {
                    return Err(invalid(
                        &format!("faults[{k}].{name}"),
                        format!("{v}"),
                        format!("a {} fault is placed with `{key}`", f.kind),
                    ));
                }
                if v < 1 || v > i64::from(parts) {
                    return Err(invalid(
                        &format!("faults[{k}].{name}"),
                        format!("{v}"),
                        format!("allowed: 1 to {parts} (the drive's {name}s)"),
                    ));
                }
                position = v as u32;
            }
            cfg.faults.push(FaultSpec {
                kind: f.kind,
                discs: discs as u32,
                severity: f.severity.unwrap_or(1.0),
                onset_s: f.onset_s.unwrap_or(0.0),
                position,
            });
        }
        cfg.validate(drive).map_err(|e: InvalidValue| {
            let key = match e.key {
                // Name the fault by its index.
                k if k.starts_with("faults.") => {
                    let idx = first_bad_fault(&cfg, drive).unwrap_or(0);
                    format!("faults[{idx}].{}", &k["faults.".len()..])
                }
                k => k.to_owned(),
            };
            invalid(&key, e.value, e.allowed)
        })?;
        let friction = match raw.friction {
            Some(f) => Some(
                f.resolve()
                    .map_err(|e| invalid(e.key, e.value, e.allowed))?,
            ),
            None => None,
        };
        Ok(Scenario {
            description: raw.description.unwrap_or_default(),
            drive: raw.drive.map(|d| dir.join(d)),
            config: cfg,
            friction,
        })
    }
}

fn first_bad_fault(cfg: &SimConfig, drive: &DriveGeometry) -> Option<usize> {
    cfg.faults.iter().position(|f| {
        let one = SimConfig {
            faults: vec![*f],
            ..cfg.clone()
        };
        one.validate(drive).is_err()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Scenario, ScenarioError> {
        Scenario::from_toml_str(
            text,
            Path::new("dir/s.toml"),
            &DriveGeometry::fca25g29(),
            &|p: &Path| {
                if p == Path::new("dir/prof.csv") {
                    Ok("time_s,speed_hz\n0,1\n1,3\n".into())
                } else {
                    Err(std::io::Error::new(
                        std::io::ErrorKind::NotFound,
                        "no such file",
                    ))
                }
            },
        )
    }

    fn msg(text: &str) -> String {
        let e = parse(text).unwrap_err();
        assert_eq!(e.exit_code(), ExitCode::DataErr);
        e.to_string()
    }

    #[test]
    fn defaults_are_table2_without_noise() {
        let s = parse("").unwrap();
        assert_eq!(
            s.config,
            SimConfig {
                snr_db: None,
                ..SimConfig::table2()
            }
        );
    }

    #[test]
    fn full_scenario() {
        let s = parse(
            r#"
            fs_hz = 10000.0
            seconds = 2.0
            torque_nm = 5
            families = ["mesh"]
            [profile]
            kind = "csv"
            file = "prof.csv"
            [sdof]
            natural_hz = 300.0
            sign = "paper"
            [noise]
            snr_db = "inf"
            [[faults]]
            kind = "output_roller"
            discs = 3
            severity = 0.5
            onset_s = 1.0
        "#,
        )
        .unwrap();
        let c = &s.config;
        assert_eq!(c.samples, 20_000);
        assert!(!c.families.rotation && c.families.mesh);
        assert_eq!(c.snr_db, None);
        assert_eq!(c.sdof.sign, KernelSign::Paper);
        assert_eq!(c.faults[0].discs, 3);
        assert_eq!(c.faults[0].position, 1);
        assert!((c.profile.turns(1.0) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn bad_values_name_file_key_and_range() {
        for (text, key, range) in [
            ("fs_hz = 0.0", "fs_hz", "> 0"),
            ("fs_hz = -5.0", "fs_hz", "> 0"),
            ("samples = -3", "samples", "allowed: 1 to"),
            ("filter_samples = 500000", "filter_samples", "n_s ≤ n"),
            (
                "[sdof]\ndamping_ratio = 1.0",
                "sdof.damping_ratio",
                "0 < ζ < 1",
            ),
            ("[sdof]\nnatural_hz = 10000.0", "sdof.natural_hz", "f_s/2"),
            ("[noise]\nsnr_db = \"loud\"", "noise.snr_db", "inf"),
            (
                "[[faults]]\nkind = \"housing_pin\"\ndiscs = 4",
                "faults[0].discs",
                "1 to Z_D = 3",
            ),
            (
                "[[faults]]\nkind = \"housing_pin\"\npin = 61",
                "faults[0].pin",
                "1 to 60",
            ),
            (
                "[[faults]]\nkind = \"housing_pin\"\n[[faults]]\nkind = \"output_roller\"\nlobe = 2",
                "faults[1].lobe",
                "placed with `roller`",
            ),
            (
                "[[faults]]\nkind = \"housing_pin\"\n[[faults]]\nkind = \"disc_lobe\"\nseverity = -1.0",
                "faults[1].severity",
                "0 to",
            ),
            (
                "[profile]\nkind = \"pattern\"\npoints = [[0.0, 1.0], [0.5, 2.0]]\npatterns_per_rev = 5.0",
                "profile",
                "0 to 1",
            ),
        ] {
            let m = msg(text);
            assert!(
                m.contains("dir/s.toml") && m.contains(&format!("`{key}`")) && m.contains(range),
                "{text}: {m}"
            );
        }
    }

    #[test]
    fn unknown_keys_are_errors() {
        let m = msg("speed = 4.0");
        assert!(m.contains("dir/s.toml") && m.contains("speed"), "{m}");
        let m = msg("[profile]\nkind = \"constant\"\nspeed_hz = 4.0\nrpm = 240");
        assert!(m.contains("rpm"), "{m}");
        let m = msg("[[faults]]\nkind = \"gear\"");
        assert!(m.contains("gear"), "{m}");
    }

    #[test]
    fn noise_switch_and_missing_profile_file() {
        let s = parse("[noise]\nenabled = false\nsnr_db = 0.0").unwrap();
        assert_eq!(s.config.snr_db, None);
        let m = msg("[profile]\nkind = \"csv\"\nfile = \"none.csv\"");
        assert!(m.contains("none.csv") && m.contains("profile.file"), "{m}");
    }
}
