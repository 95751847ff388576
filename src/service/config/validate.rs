//! Validation: every value of a [`RawConfig`] checked, all problems collected with their key
//! paths and allowed values, or the [`Settings`]. One validator per section, each on its raw
//! section and the shared [`Checker`]; [`validate`] runs them in the order of the file.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use crate::drive::DriveGeometry;
use crate::drive::orders::OrderOptions;
use crate::dsp::window::WindowKind;
use crate::monitor::efficiency::EfficiencySettings;
use crate::monitor::{Factor, FactorRepr, ScaleMode};
use crate::pipeline::settings::{
    AlarmSettings, AnalysisSettings, AngleSource, MachineSettings, ThresholdSettings, TorqueSource,
};

use super::Problem;
use super::raw::{
    RawAlarms, RawAnalysis, RawConfig, RawIngest, RawLogging, RawMachine, RawMetrics, RawPublish,
    RawQueues, RawState, RawThresholds, RawZenoh,
};
use super::settings::{
    AlarmEncoding, IngestSettings, LoggingSettings, MetricsSettings, PublishSettings,
    QueueSettings, Settings, StateDir, StateSettings, ZenohMode, ZenohSettings,
};

/// Checks every value of a raw configuration; all problems, or the settings.
pub fn validate(raw: &RawConfig) -> Result<Settings, Vec<Problem>> {
    let mut c = Checker::default();
    let zenoh = validate_zenoh(&raw.zenoh, &raw.base_dir, &mut c);
    let ingest = validate_ingest(&raw.ingest, &mut c);
    let analysis = validate_analysis(&raw.analysis, &mut c);
    let thresholds = validate_thresholds(&raw.thresholds, &mut c);
    let alarms = validate_alarms(&raw.alarms, &mut c);
    let queues = validate_queues(&raw.queues, &mut c);
    let publish = validate_publish(&raw.publish, &mut c);
    let metrics = validate_metrics(&raw.metrics, &mut c);
    let logging = validate_logging(&raw.logging, &mut c);
    let state = validate_state(&raw.state, &raw.base_dir, &mut c);
    if raw.machines.is_empty() {
        c.push("machines", "at least one [machines.ID] table is required");
    }
    let spr = raw.analysis.samples_per_rev;
    let machines = raw
        .machines
        .iter()
        .filter_map(|(id, m)| validate_machine(id, m, &raw.base_dir, spr, &mut c))
        .collect::<Vec<_>>();
    check_calibrations(&machines, &analysis, &mut c);
    if !c.problems.is_empty() {
        return Err(c.problems);
    }
    Ok(Settings {
        zenoh,
        ingest,
        analysis,
        thresholds,
        alarms,
        queues,
        publish,
        metrics,
        logging,
        state,
        machines,
    })
}

/// A machine's calibration file must have been made with the analysis settings in force.
fn check_calibrations(
    machines: &[MachineSettings],
    a: &crate::pipeline::AnalysisSettings,
    c: &mut Checker,
) {
    let now = crate::monitor::calibration_file::AnalysisInfo {
        samples_per_rev: a.samples_per_rev,
        revs_per_block: a.revs_per_block,
        overlap: a.overlap,
        window: a.window.as_str().to_string(),
        band_bins: a.band_bins,
        average_alpha: a.average_alpha.min(1.0),
    };
    for m in machines {
        if let Some(f) = &m.calibration
            && let Err(e) = f.check_analysis("the file", &now)
        {
            c.push(format!("machines.{}.calibration", m.id), e.to_string());
        }
    }
}

/// The problems found so far, and the checks that add to them.
#[derive(Default)]
struct Checker {
    problems: Vec<Problem>,
}

impl Checker {
    fn push(&mut self, key: impl Into<String>, message: impl Into<String>) {
        self.problems.push(Problem::new(key, message));
    }

    fn range_f64(&mut self, key: &str, v: f64, lo: f64, hi: f64, lo_incl: bool) -> f64 {
        let ok = v.is_finite() && (if lo_incl { v >= lo } else { v > lo }) && v <= hi;
        if !ok {
            let op = if lo_incl { "≤" } else { "<" };
            self.push(key, format!("{v}: allowed {lo} {op} value ≤ {hi}"));
        }
        v
    }

    fn range_u64(&mut self, key: &str, v: u64, lo: u64, hi: u64) -> u64 {
        if v < lo || v > hi {
            self.push(key, format!("{v}: allowed {lo} to {hi}"));
        }
        v
    }

    fn one_of<T: Copy>(&mut self, key: &str, v: &str, allowed: &[(&str, T)]) -> Option<T> {
        match allowed.iter().find(|(name, _)| *name == v) {
            Some((_, t)) => Some(*t),
            None => {
                let names: Vec<String> = allowed.iter().map(|(n, _)| format!("\"{n}\"")).collect();
                self.push(
                    key,
                    format!("\"{v}\": allowed values are {}", names.join(", ")),
                );
                None
            }
        }
    }
}

/// `[zenoh]`; a `zenoh_config` file is read and parsed here, relative to `base_dir`.
fn validate_zenoh(z: &RawZenoh, base_dir: &Path, c: &mut Checker) -> ZenohSettings {
    let prefix_ok = !z.prefix.is_empty()
        && z.prefix
            .split('/')
            .all(|chunk| is_chunk(chunk) && !chunk.starts_with('@'));
    if !prefix_ok {
        c.push(
            "zenoh.prefix",
            format!(
                "\"{}\": allowed: `/`-separated chunks of [A-Za-z0-9_.-], none empty or starting with `@`",
                z.prefix
            ),
        );
    }
    let modes = [ZenohMode::Peer, ZenohMode::Client].map(|m| (m.as_str(), m));
    let mode = c
        .one_of("zenoh.mode", &z.mode, &modes)
        .unwrap_or(ZenohMode::Peer);
    for (i, ep) in z.listen.iter().enumerate() {
        check_endpoint(c, &format!("zenoh.listen[{i}]"), ep);
    }
    for (i, ep) in z.connect.iter().enumerate() {
        check_endpoint(c, &format!("zenoh.connect[{i}]"), ep);
    }
    let zenoh_config = if z.zenoh_config.trim().is_empty() {
        None
    } else {
        let p = resolve(base_dir, &z.zenoh_config);
        match std::fs::read_to_string(&p) {
            Ok(text) => {
                if let Err(e) = zenoh::Config::from_json5(&text) {
                    c.push(
                        "zenoh.zenoh_config",
                        format!("{}: not a valid Zenoh configuration: {e}", p.display()),
                    );
                }
            }
            Err(e) => c.push(
                "zenoh.zenoh_config",
                format!("{}: cannot read: {e}", p.display()),
            ),
        }
        Some(p)
    };
    if zenoh_config.is_none() && mode == ZenohMode::Client && z.connect.is_empty() {
        c.push(
            "zenoh.connect",
            "empty: mode = \"client\" needs at least one router endpoint",
        );
    }
    let alarm_encoding = c
        .one_of(
            "zenoh.alarm_encoding",
            &z.alarm_encoding,
            &[
                ("protobuf", AlarmEncoding::Protobuf),
                ("json", AlarmEncoding::Json),
            ],
        )
        .unwrap_or(AlarmEncoding::Protobuf);
    if !is_chunk(&z.instance) {
        c.push(
            "zenoh.instance",
            format!("\"{}\": allowed: one chunk of [A-Za-z0-9_.-]", z.instance),
        );
    }
    ZenohSettings {
        prefix: z.prefix.clone(),
        mode,
        listen: z.listen.clone(),
        connect: z.connect.clone(),
        zenoh_config,
        alarm_encoding,
        instance: z.instance.clone(),
    }
}

fn validate_ingest(i: &RawIngest, c: &mut Checker) -> IngestSettings {
    IngestSettings {
        max_batch_samples: c.range_u64(
            "ingest.max_batch_samples",
            i.max_batch_samples,
            1,
            10_000_000,
        ) as usize,
        reject_log_interval_s: c.range_f64(
            "ingest.reject_log_interval_s",
            i.reject_log_interval_s,
            0.1,
            3600.0,
            true,
        ),
        max_future_s: c.range_f64("ingest.max_future_s", i.max_future_s, 0.001, 86_400.0, true),
    }
}

/// `[analysis]`; that `samples_per_rev` resolves every machine's orders is checked with the
/// machines ([`check_nyquist`]).
fn validate_analysis(a: &RawAnalysis, c: &mut Checker) -> AnalysisSettings {
    let spr = a.samples_per_rev;
    if !(16..=16384).contains(&spr) || !spr.is_power_of_two() {
        c.push(
            "analysis.samples_per_rev",
            format!("{spr}: allowed a power of two from 16 to 16384"),
        );
    }
    let revs = c.range_u64("analysis.revs_per_block", a.revs_per_block, 8, 4096);
    let overlap = c.range_f64("analysis.overlap", a.overlap, 0.0, 0.9, true);
    let windows = [
        WindowKind::Hann,
        WindowKind::FlatTop,
        WindowKind::Rectangular,
    ]
    .map(|w| (w.as_str(), w));
    let window = c
        .one_of("analysis.window", &a.window, &windows)
        .unwrap_or(WindowKind::Hann);
    let band_bins = c.range_u64("analysis.band_bins", a.band_bins, 0, 16);
    let average_alpha = c.range_f64("analysis.average_alpha", a.average_alpha, 0.01, 1.0, true);
    AnalysisSettings {
        samples_per_rev: spr as usize,
        revs_per_block: revs as usize,
        overlap,
        window,
        band_bins: band_bins as usize,
        average_alpha,
    }
}

fn validate_thresholds(t: &RawThresholds, c: &mut Checker) -> ThresholdSettings {
    let alert = check_factor(c, "thresholds.alert", &t.alert);
    let danger = check_factor(c, "thresholds.danger", &t.danger);
    if let (Some(al), Some(da)) = (alert, danger) {
        if da <= al {
            c.push(
                "thresholds.danger",
                format!("factor {da:.4}: must be above thresholds.alert (factor {al:.4})"),
            );
        }
    }
    let speed_bin_hz = c.range_f64("thresholds.speed_bin_hz", t.speed_bin_hz, 0.01, 100.0, true);
    let torque_bin_nm = c.range_f64(
        "thresholds.torque_bin_nm",
        t.torque_bin_nm,
        0.01,
        100_000.0,
        true,
    );
    let noise_floor_blocks = c.range_u64(
        "thresholds.noise_floor_blocks",
        t.noise_floor_blocks,
        0,
        1000,
    ) as u32;
    ThresholdSettings {
        alert_factor: alert.unwrap_or(2.0),
        danger_factor: danger.unwrap_or(4.0),
        speed_bin_hz,
        torque_bin_nm,
        noise_floor_blocks,
    }
}

/// A threshold factor: parsed, and 1 < factor ≤ 1000.
fn check_factor(c: &mut Checker, key: &str, f: &FactorRepr) -> Option<f64> {
    match parse_factor(f) {
        Ok(v) if v.is_finite() && v > 1.0 && v <= 1000.0 => Some(v),
        Ok(v) => {
            c.push(
                key,
                format!("factor {v:.4}: allowed 1 < factor ≤ 1000 (0 dB < level ≤ 60 dB)"),
            );
            None
        }
        Err(e) => {
            c.push(key, e);
            None
        }
    }
}

fn validate_alarms(al: &RawAlarms, c: &mut Checker) -> AlarmSettings {
    let on_delay = c.range_u64("alarms.on_delay_blocks", al.on_delay_blocks, 1, 1000);
    let off_delay = c.range_u64("alarms.off_delay_blocks", al.off_delay_blocks, 1, 1000);
    let hysteresis = al.hysteresis;
    if !(hysteresis.is_finite() && (0.0..1.0).contains(&hysteresis)) {
        c.push(
            "alarms.hysteresis",
            format!("{hysteresis}: allowed 0 ≤ hysteresis < 1"),
        );
    }
    let no_data = c.range_f64(
        "alarms.no_data_timeout_s",
        al.no_data_timeout_s,
        0.1,
        3600.0,
        true,
    );
    let history_len = c.range_u64("alarms.history_len", al.history_len, 1, 100_000);
    AlarmSettings {
        on_delay_blocks: on_delay as u32,
        off_delay_blocks: off_delay as u32,
        hysteresis,
        latching: al.latching,
        no_data_timeout_s: no_data,
        history_len: history_len as usize,
    }
}

fn validate_queues(q: &RawQueues, c: &mut Checker) -> QueueSettings {
    QueueSettings {
        ingest: c.range_u64("queues.ingest", q.ingest, 1, 1_000_000) as usize,
        spectrum: c.range_u64("queues.spectrum", q.spectrum, 1, 1_000_000) as usize,
        alarm: c.range_u64("queues.alarm", q.alarm, 1, 1_000_000) as usize,
    }
}

fn validate_publish(p: &RawPublish, c: &mut Checker) -> PublishSettings {
    PublishSettings {
        alarm_cache: c.range_u64("publish.alarm_cache", p.alarm_cache, 1, 1_000_000) as usize,
        alarm_heartbeat_s: c.range_f64(
            "publish.alarm_heartbeat_s",
            p.alarm_heartbeat_s,
            0.1,
            3600.0,
            true,
        ),
    }
}

fn validate_metrics(m: &RawMetrics, c: &mut Checker) -> MetricsSettings {
    let bind = match m.bind.parse::<SocketAddr>() {
        Ok(b) => b,
        Err(_) => {
            c.push(
                "metrics.bind",
                format!(
                    "\"{}\": expected an IP address and port, e.g. \"127.0.0.1:9464\"",
                    m.bind
                ),
            );
            SocketAddr::from(([127, 0, 0, 1], 9464))
        }
    };
    MetricsSettings {
        enabled: m.enabled,
        bind,
    }
}

fn validate_logging(l: &RawLogging, c: &mut Checker) -> LoggingSettings {
    let level = l.level.trim().to_string();
    if tracing_subscriber::EnvFilter::try_new(&level).is_err() || level.is_empty() {
        c.push(
            "logging.level",
            format!(
                "\"{level}\": allowed \"error\", \"warn\", \"info\", \"debug\", \"trace\" or a filter directive such as \"info,zenoh=warn\""
            ),
        );
    }
    LoggingSettings {
        level,
        json: l.json,
    }
}

fn validate_state(st: &RawState, base_dir: &Path, c: &mut Checker) -> StateSettings {
    let text = st.dir.trim();
    let dir = match text {
        "" => StateDir::FromServiceManager,
        "none" => StateDir::Off,
        _ if text.chars().any(char::is_control) => {
            c.push(
                "state.dir",
                format!(
                    "{text:?}: a directory path without control characters, \"\" (the service manager's STATE_DIRECTORY) or \"none\""
                ),
            );
            StateDir::Off
        }
        _ => StateDir::Dir(base_dir.join(text)),
    };
    StateSettings { dir }
}

/// `[machines.ID]`, with the drive file read relative to `base_dir` and the analysis'
/// `samples_per_rev` checked against the drive's orders. `None` when the drive is unusable.
fn validate_machine(
    id: &str,
    m: &RawMachine,
    base_dir: &Path,
    samples_per_rev: u64,
    c: &mut Checker,
) -> Option<MachineSettings> {
    let key = |k: &str| format!("machines.{id}.{k}");
    if !crate::service::keys::is_valid_machine_id(id) {
        c.push(
            format!("machines.{id}"),
            "machine id: allowed [a-z0-9_-], 1 to 64 characters",
        );
    }
    let drive = if m.drive == "fca25g29" {
        Some(DriveGeometry::fca25g29())
    } else {
        match crate::io::read_drive(&resolve(base_dir, &m.drive)) {
            Ok(d) => Some(d),
            Err(e) => {
                c.push(
                    key("drive"),
                    format!("{e} (allowed: \"fca25g29\" or a drive TOML file)"),
                );
                None
            }
        }
    };
    check_channels(c, id, &m.accel_channels);
    let mut tacholess_channel = 0;
    let angle_source = match m.angle_source.as_str() {
        "encoder" => AngleSource::Encoder,
        "tacho" => {
            let ppr = c.range_u64(&key("tacho_ppr"), m.tacho_ppr, 1, 10_000);
            AngleSource::Tacho {
                pulses_per_rev: ppr as u32,
            }
        }
        "tacholess" => match &m.tacholess {
            Some(t) => {
                tacholess_channel = tacholess_channel_index(c, id, t, &m.accel_channels);
                validate_tacholess(c, id, t, drive.as_ref(), m)
            }
            None => {
                c.push(
                    key("tacholess"),
                    "missing: angle_source = \"tacholess\" needs [machines.ID.tacholess] with \
                     speed_hint_hz = the input shaft's approximate speed [Hz] (optional: \
                     ref_order, speed_tolerance)",
                );
                AngleSource::Encoder
            }
        },
        other => {
            c.push(
                key("angle_source"),
                format!("\"{other}\": allowed values are \"encoder\", \"tacho\", \"tacholess\""),
            );
            AngleSource::Encoder
        }
    };
    if m.tacholess.is_some() && m.angle_source != "tacholess" {
        c.push(
            key("tacholess"),
            format!(
                "given with angle_source = \"{}\": the angle comes from one source; set \
                 angle_source = \"tacholess\" to estimate it from the vibration, or remove \
                 [machines.{id}.tacholess]",
                m.angle_source
            ),
        );
    }
    let torque = match (m.torque_stream, m.torque_nm) {
        (true, t) => {
            let t = t.unwrap_or(0.0);
            c.range_f64(&key("torque_nm"), t, 0.0, 100_000.0, true);
            TorqueSource::Stream { initial_nm: t }
        }
        (false, Some(t)) => {
            c.range_f64(&key("torque_nm"), t, 0.0, 100_000.0, true);
            TorqueSource::Fixed { nm: t }
        }
        (false, None) => {
            c.push(
                key("torque_nm"),
                "missing: required when torque_stream = false (allowed 0 to 100000 N·m)",
            );
            TorqueSource::Fixed { nm: 0.0 }
        }
    };
    let efficiency = m.efficiency.as_ref().map(|e| {
        let s = EfficiencySettings {
            output_torque_nm: e.output_torque_nm.unwrap_or(f64::NAN),
            alert_drop_points: e
                .alert_drop_points
                .unwrap_or(EfficiencySettings::DEFAULT_ALERT_DROP_POINTS),
            danger_drop_points: e
                .danger_drop_points
                .unwrap_or(EfficiencySettings::DEFAULT_DANGER_DROP_POINTS),
            steady_tolerance: e
                .steady_tolerance
                .unwrap_or(EfficiencySettings::DEFAULT_STEADY_TOLERANCE),
        };
        if e.output_torque_nm.is_none() {
            c.push(
                key("efficiency.output_torque_nm"),
                "missing: the known load on the output flange is required for efficiency \
                 monitoring (allowed above 0, up to 1e7 N·m)",
            );
        } else if let Err(err) = s.validate() {
            c.push(
                key(&err.key),
                format!("{} is not allowed (allowed: {})", err.value, err.allowed),
            );
        }
        if !m.torque_stream {
            c.push(
                key("efficiency"),
                "needs the input torque measured: set torque_stream = true (the torque \
                 stream is the input torque; the output load is efficiency.output_torque_nm)",
            );
        }
        s
    });
    let smin = m.speed_min_hz;
    let smax = m.speed_max_hz;
    if !(smin.is_finite() && smax.is_finite() && smin > 0.0 && smin < smax && smax <= 1000.0) {
        c.push(
            key("speed_min_hz"),
            format!("window {smin} to {smax} Hz: allowed 0 < speed_min_hz < speed_max_hz ≤ 1000"),
        );
    }
    if let Some(d) = &drive {
        check_nyquist(c, id, samples_per_rev, d);
    }
    let discs = drive.as_ref().map_or(1, |d| d.discs as u64);
    let pin_fault_discs = c.range_u64(&key("pin_fault_discs"), m.pin_fault_discs, 1, discs);
    let resonance_hz = m
        .resonance_hz
        .map(|f| c.range_f64(&key("resonance_hz"), f, 0.0, 1e6, false));
    if let Err(e) = crate::monitor::localise::check_pin_offset(m.pin_offset_deg) {
        c.push(key("pin_offset_deg"), e);
    }
    let calibration = m.calibration.as_ref().and_then(|p| {
        let path = resolve(base_dir, p);
        let shown = path.display().to_string();
        let file = crate::monitor::CalibrationFile::read(&path)
            .and_then(|f| f.check_machine(&shown, id).map(|()| f))
            .and_then(|f| match &drive {
                Some(d) => f.check_drive(&shown, d).map(|()| f),
                None => Ok(f),
            });
        match file {
            Ok(f) => Some((path.display().to_string(), std::sync::Arc::new(f))),
            Err(e) => {
                c.push(key("calibration"), e.to_string());
                None
            }
        }
    });
    let learn = m.learn.as_ref().and_then(|l| validate_learn(c, id, l));
    if m.learn.is_some() && m.calibration.is_some() {
        c.push(
            key("learn"),
            "with machines.ID.calibration: allowed one of them (learn makes the calibration \
             file itself; to judge against a file, remove learn)",
        );
    }
    let amplitude_scale = match m.amplitude_scale.as_str() {
        _ if calibration.is_some() => {
            if !matches!(m.amplitude_scale.as_str(), "file" | "model_units") {
                c.push(
                    key("amplitude_scale"),
                    format!(
                        "\"{}\" with a calibration file: allowed \"file\" (the file's scale)",
                        m.amplitude_scale
                    ),
                );
            }
            let (path, f) = calibration.as_ref()?;
            ScaleMode::File {
                path: path.clone(),
                scale: f.model.scale,
            }
        }
        "file" => {
            if m.calibration.is_none() {
                c.push(
                    key("amplitude_scale"),
                    "\"file\" needs machines.ID.calibration = \"FILE\" (made by `cyclomon calibrate`)",
                );
            }
            ScaleMode::ModelUnits
        }
        "model_units" => ScaleMode::ModelUnits,
        "learned" => {
            let n = c.range_u64(&key("learn_blocks"), m.learn_blocks, 1, 1000);
            ScaleMode::Learned { blocks: n as u32 }
        }
        other => {
            c.push(
                key("amplitude_scale"),
                format!("\"{other}\": allowed values are \"model_units\", \"learned\", \"file\""),
            );
            ScaleMode::ModelUnits
        }
    };
    Some(MachineSettings {
        resonance_hz,
        pin_fault_discs: pin_fault_discs as usize,
        pin_offset_deg: m.pin_offset_deg,
        amplitude_scale,
        id: id.to_string(),
        drive_name: m.drive.clone(),
        drive: drive?,
        accel_channels: m.accel_channels.clone(),
        angle_source,
        tacholess_channel,
        torque,
        speed_min_hz: smin,
        speed_max_hz: smax,
        calibration: calibration.map(|(_, f)| f),
        efficiency,
        learn,
    })
}

/// `[machines.ID.tacholess]`: `speed_hint_hz` required, > 0 and inside the machine's
/// speed window; `ref_order` > 0 (default: the drive's mesh order, its housing pins), at
/// most 1000; `speed_tolerance` in (0, 0.9) (default 0.2).
fn validate_tacholess(
    c: &mut Checker,
    id: &str,
    t: &super::raw::RawTacholess,
    drive: Option<&DriveGeometry>,
    m: &RawMachine,
) -> AngleSource {
    use crate::dsp::tacholess::{DEFAULT_TOLERANCE, TacholessSettings};
    let key = |k: &str| format!("machines.{id}.tacholess.{k}");
    let hint = match t.speed_hint_hz {
        None => {
            c.push(
                key("speed_hint_hz"),
                "missing: the input shaft's approximate speed [Hz] is required (allowed above \
                 0, within speed_min_hz to speed_max_hz)",
            );
            f64::NAN
        }
        Some(h) if !(h.is_finite() && h > 0.0) => {
            c.push(
                key("speed_hint_hz"),
                format!("{h}: allowed a speed above 0 Hz (the input shaft's approximate speed)"),
            );
            h
        }
        Some(h) if h < m.speed_min_hz || h > m.speed_max_hz => {
            c.push(
                key("speed_hint_hz"),
                format!(
                    "{h} Hz is outside the monitored window {} to {} Hz: give the speed the \
                     machine runs at, or widen speed_min_hz / speed_max_hz",
                    m.speed_min_hz, m.speed_max_hz
                ),
            );
            h
        }
        Some(h) => h,
    };
    let pins = drive.map_or(f64::NAN, |d| f64::from(d.pins));
    let ref_order = match t.ref_order {
        Some(n) if !(n.is_finite() && n > 0.0 && n <= 1000.0) => {
            c.push(
                key("ref_order"),
                format!(
                    "{n}: allowed an order above 0, up to 1000 (a strong line always present; \
                     default: the drive's mesh order {pins})"
                ),
            );
            n
        }
        Some(n) => n,
        None => pins,
    };
    let tolerance = t.speed_tolerance.unwrap_or(DEFAULT_TOLERANCE);
    if !(tolerance.is_finite() && tolerance > 0.0 && tolerance < 0.9) {
        c.push(
            key("speed_tolerance"),
            format!(
                "{tolerance}: allowed a fraction 0 < value < 0.9 (the search band around \
                 speed_hint_hz; default {DEFAULT_TOLERANCE})"
            ),
        );
    }
    AngleSource::Tacholess(TacholessSettings {
        speed_hint_hz: hint,
        ref_order,
        tolerance,
    })
}

/// `machines.ID.tacholess.channel`: the index in `accel_channels` of the channel whose
/// line the estimator tracks; absent, the first.
fn tacholess_channel_index(
    c: &mut Checker,
    id: &str,
    t: &super::raw::RawTacholess,
    channels: &[String],
) -> usize {
    let Some(name) = &t.channel else {
        return 0;
    };
    match channels.iter().position(|ch| ch == name) {
        Some(i) => i,
        None => {
            let list = channels
                .iter()
                .map(|ch| format!("\"{ch}\""))
                .collect::<Vec<_>>()
                .join(", ");
            c.push(
                format!("machines.{id}.tacholess.channel"),
                format!(
                    "\"{name}\" is not one of the machine's accel_channels: allowed {list} \
                     (default the first)"
                ),
            );
            0
        }
    }
}

/// `machines.ID.learn`: `hours` in (0, 8760], `min_blocks_per_bin` in 1 to 5000 (default
/// 200), `pfa` in (0, 0.5) (default 1e-4, as `calibrate --pfa`).
fn validate_learn(
    c: &mut Checker,
    id: &str,
    l: &super::raw::RawLearn,
) -> Option<crate::monitor::learning::LearnSettings> {
    use crate::monitor::learning::{LearnSettings, MAX_BLOCKS_PER_BIN, MAX_HOURS};
    let key = |k: &str| format!("machines.{id}.learn.{k}");
    let before = c.problems.len();
    let hours = match l.hours {
        Some(h) if h.is_finite() && h > 0.0 && h <= MAX_HOURS => h,
        Some(h) => {
            c.push(
                key("hours"),
                format!("{h}: allowed 0 < hours ≤ {MAX_HOURS} (machine time with data, fractions allowed)"),
            );
            f64::NAN
        }
        None => {
            c.push(
                key("hours"),
                "missing: give the machine time with data to learn for, e.g. learn = { hours = 24 }",
            );
            f64::NAN
        }
    };
    let need = l.min_blocks_per_bin.unwrap_or(DEFAULT_MIN_BLOCKS_PER_BIN);
    if !(1..=MAX_BLOCKS_PER_BIN as i64).contains(&need) {
        c.push(
            key("min_blocks_per_bin"),
            format!("{need}: allowed 1 to {MAX_BLOCKS_PER_BIN}"),
        );
    }
    let pfa = l.pfa.unwrap_or(DEFAULT_LEARN_PFA);
    if !(pfa.is_finite() && pfa > 0.0 && pfa < 0.5) {
        c.push(key("pfa"), format!("{pfa}: allowed 0 < pfa < 0.5"));
    }
    (c.problems.len() == before).then_some(LearnSettings {
        hours,
        min_blocks_per_bin: need as u64,
        pfa,
    })
}

/// `machines.ID.learn.min_blocks_per_bin` when not given.
pub const DEFAULT_MIN_BLOCKS_PER_BIN: i64 = 200;

/// `machines.ID.learn.pfa` when not given (`calibrate --pfa`'s default).
pub const DEFAULT_LEARN_PFA: f64 = 1e-4;

/// 1 to 256 distinct channel names of `[A-Za-z0-9_-]`.
fn check_channels(c: &mut Checker, id: &str, channels: &[String]) {
    if channels.is_empty() || channels.len() > 256 {
        c.push(
            format!("machines.{id}.accel_channels"),
            format!("{} channels: allowed 1 to 256", channels.len()),
        );
    }
    for (i, ch) in channels.iter().enumerate() {
        let ok = !ch.is_empty()
            && ch
                .chars()
                .all(|x| x.is_ascii_alphanumeric() || x == '_' || x == '-');
        if !ok {
            c.push(
                format!("machines.{id}.accel_channels[{i}]"),
                format!("\"{ch}\": allowed [A-Za-z0-9_-]"),
            );
        }
        if channels[..i].contains(ch) {
            c.push(
                format!("machines.{id}.accel_channels[{i}]"),
                format!("\"{ch}\": duplicate channel"),
            );
        }
    }
}

/// `analysis.samples_per_rev` must put the Nyquist order above 1.25 × the highest
/// characteristic order of machine `id`'s drive.
fn check_nyquist(c: &mut Checker, id: &str, spr: u64, drive: &DriveGeometry) {
    let highest = drive
        .characteristic_orders(&OrderOptions::default())
        .iter()
        .map(|o| o.order)
        .fold(0.0, f64::max);
    let nyquist = spr as f64 / 2.0;
    if spr.is_power_of_two() && nyquist < 1.25 * highest {
        c.push(
            "analysis.samples_per_rev",
            format!(
                "{spr}: its Nyquist order {nyquist} is below 1.25 × {highest}, the highest characteristic order of machine {id}; allowed: a power of two ≥ {}",
                ((2.5 * highest).ceil() as u64).next_power_of_two()
            ),
        );
    }
}

/// A path as written in the configuration: absolute, or relative to the config file's folder.
fn resolve(base_dir: &Path, path: &str) -> PathBuf {
    let p = PathBuf::from(path);
    if p.is_absolute() { p } else { base_dir.join(p) }
}

fn is_chunk(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

/// Checks a Zenoh endpoint `proto/host:port[?...][#...]` with a known protocol.
fn check_endpoint(c: &mut Checker, key: &str, ep: &str) {
    let Some((proto, rest)) = ep.split_once('/') else {
        c.push(
            key,
            format!("\"{ep}\": expected PROTO/HOST:PORT with PROTO tcp, udp or tls"),
        );
        return;
    };
    if !matches!(proto, "tcp" | "udp" | "tls") {
        c.push(
            key,
            format!("\"{ep}\": protocol \"{proto}\" not built in; allowed: tcp, udp, tls"),
        );
        return;
    }
    let port_ok = endpoint_address(rest)
        .rsplit_once(':')
        .is_some_and(|(host, port)| !host.is_empty() && port.parse::<u16>().is_ok());
    if !port_ok {
        c.push(
            key,
            format!("\"{ep}\": expected {proto}/HOST:PORT with a port 0 to 65535"),
        );
    }
}

/// The `HOST:PORT` of an endpoint's part after `proto/`, without `?metadata` or `#config`.
fn endpoint_address(rest: &str) -> &str {
    rest.split(['?', '#']).next().unwrap_or("")
}

/// Is this endpoint's host a loopback address (or `localhost`)?
pub fn endpoint_is_loopback(ep: &str) -> bool {
    let rest = ep.split_once('/').map_or(ep, |(_, r)| r);
    let addr = endpoint_address(rest);
    let host = addr.rsplit_once(':').map_or(addr, |(h, _)| h);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

/// The ratio of a factor as written: a number, or text that [`Factor`] parses (`"2.5"`,
/// `"6 dB"`, `"6dB"`: amplitude decibels, ratio 10^(dB/20)).
pub fn parse_factor(raw: &FactorRepr) -> Result<f64, String> {
    match raw {
        FactorRepr::Number(f) => Ok(*f),
        FactorRepr::Text(t) => t.parse::<Factor>().map(Factor::ratio).map_err(|_| {
            format!("\"{t}\": expected a factor such as 2.0 or decibels such as \"6 dB\"")
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factors_parse_as_numbers_or_decibels() {
        assert_eq!(parse_factor(&FactorRepr::Number(2.0)), Ok(2.0));
        let f = parse_factor(&FactorRepr::Text("20 dB".into())).expect("dB");
        assert!((f - 10.0).abs() < 1e-12);
        let f = parse_factor(&FactorRepr::Text("6dB".into())).expect("dB");
        assert!((f - 1.9952623149688795).abs() < 1e-12);
        assert!(parse_factor(&FactorRepr::Text("loud".into())).is_err());
    }

    #[test]
    fn loopback_endpoints_are_recognised() {
        assert!(endpoint_is_loopback("tcp/127.0.0.1:7447"));
        assert!(endpoint_is_loopback("tcp/[::1]:7447"));
        assert!(endpoint_is_loopback("tcp/localhost:7447"));
        assert!(!endpoint_is_loopback("tcp/0.0.0.0:7447"));
        assert!(!endpoint_is_loopback("tcp/[::]:7447"));
    }
}
